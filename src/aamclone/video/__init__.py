"""Video and image input/output.

``open_frames(source)`` reads a video file (PyAV, threaded decoding), a folder of images or a
camera as a stream of :class:`Frame` (RGB uint8 ``(H, W, 3)``); ``read_frames`` fetches specific
frames; ``VideoWriter`` writes H.264 (libx264, yuv420p), atomically, optionally keeping a source's
audio; ``Y4MWriter`` writes raw ``.y4m`` (a browser's fake camera); ``read_image`` /
``write_image`` handle stills. Failures raise
:class:`~aamclone.errors.MediaError` naming the file.
"""

from ._frames import (
    DEFAULT_FPS,
    Frame,
    FrameList,
    FrameSource,
    count_frames,
    open_frames,
    read_frames,
)
from ._image import IMAGE_SUFFIXES, image_size, read_image, write_image
from ._threaded import FrameWriter, Prefetch, ThreadedWriter
from ._writer import VideoWriter
from ._y4m import Y4MWriter

__all__ = [
    "DEFAULT_FPS",
    "IMAGE_SUFFIXES",
    "Prefetch",
    "ThreadedWriter",
    "Frame",
    "FrameWriter",
    "FrameList",
    "FrameSource",
    "VideoWriter",
    "Y4MWriter",
    "count_frames",
    "image_size",
    "open_frames",
    "read_frames",
    "read_image",
    "write_image",
]
