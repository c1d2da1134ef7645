"""Live cloning: a web page and its server, a virtual camera, calibration of a new face.

The loop itself (:class:`~aamclone.session.ClonePipeline` and its sinks) is
:mod:`aamclone.session`'s; this package serves it.

- :class:`VirtualCamera` (pyvirtualcam): a target's clones, as a
  :class:`~aamclone.session.FrameHub` holds them, sent to a virtual camera.
- :class:`Calibration`: prompted frames of a new face become its model.
- :func:`create_app`: the FastAPI app of ``aamclone live``; :class:`Guard`: who may use it
  (Host allow-list, Origin check, token).

Convention: frames are RGB uint8 ``(H, W, 3)``; points ``(n, 2)`` float ``(x, y)`` pixels.
"""

from ._calibrate import (
    PROMPTS,
    Calibration,
    Prompt,
    cached_model_path,
    calibrate_camera,
    load_cached,
)
from ._guard import Guard, is_loopback, is_wildcard, new_token
from ._server import (
    MAX_MESSAGE_BYTES,
    LiveConfig,
    LiveServer,
    create_app,
    fake_camera_args,
    serving,
)
from ._vcam import RecordingBackend, VirtualCamera, letterbox

__all__ = [
    "MAX_MESSAGE_BYTES",
    "PROMPTS",
    "Calibration",
    "Guard",
    "LiveConfig",
    "LiveServer",
    "RecordingBackend",
    "Prompt",
    "VirtualCamera",
    "cached_model_path",
    "calibrate_camera",
    "load_cached",
    "create_app",
    "fake_camera_args",
    "is_loopback",
    "is_wildcard",
    "letterbox",
    "new_token",
    "serving",
]
