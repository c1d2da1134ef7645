"""aamclone: real-time expression cloning with Active Appearance Models.

The pipeline, one sub-package a stage:

``landmarks``  read/write landmark files; automatic 68-point landmarks (dlib)
``model``      shape model (Eq. 1), appearance model (Eq. 2), the AAM, ``.aam`` files
``warp``       the piecewise affine warp, image -> reference frame and back
``fit``        AAM fitting (inverse compositional) and video tracking
``clone``      parameter mapping between models (Eq. 3), residual recovery (Eq. 4), substitution
``session``    the cloning session and the pipeline that runs sources through it into sinks
``evaluate``   evaluation of clones on the rendered frames, self-reenactment
``render``     rendering faces into frames, compositing, figures
``video``      reading frames (file, folder, camera) and writing H.264
``cli``        the ``aamclone`` command

Convention (used everywhere, stated once): images are ``(H, W)`` or ``(H, W, C)`` arrays, indexed
``image[y, x]``; points are ``(n, 2)`` float arrays of ``(x, y)`` in pixels, x to the right, y down,
with ``(0, 0)`` at the *centre* of the top-left pixel. Colour images are RGB (converted from
OpenCV's BGR at the edges of the program). File formats with other conventions are converted on
read and write.
"""

import os as _os

# Compiled kernels are cached on disk so that no one waits for numba compilation twice. The
# package directory may not be writable (system installs), so default to a per-user cache.
_os.environ.setdefault(
    "NUMBA_CACHE_DIR",
    _os.path.join(_os.path.expanduser("~"), ".cache", "aamclone", "numba"),
)

from .errors import AamcloneError  # noqa: E402

__version__ = "0.1.0"
__all__ = ["AamcloneError", "__version__"]
