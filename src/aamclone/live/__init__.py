"""Live cloning: the decode-track-map-render-encode loop as an object, its sinks, a web page.

- :class:`ClonePipeline` runs a source (file, folder, camera, or frames pushed one by one)
  through a :class:`~aamclone.clone.CloneSession` into sinks; its settings can be changed from
  any thread while it runs.
- Sinks: :class:`VideoSink` (H.264 files), :class:`FrameHub` (the newest frames, for a page,
  MJPEG streams and the virtual camera), :class:`VirtualCamera` (pyvirtualcam).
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
from ._pipeline import (
    ClonePipeline,
    FrameHub,
    PipelineStats,
    Sink,
    TargetSink,
    VideoSink,
    compose_layout,
    decode_jpeg,
    encode_jpeg,
    output_paths,
)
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
    "ClonePipeline",
    "FrameHub",
    "Guard",
    "LiveConfig",
    "LiveServer",
    "PipelineStats",
    "RecordingBackend",
    "Prompt",
    "Sink",
    "TargetSink",
    "VideoSink",
    "VirtualCamera",
    "cached_model_path",
    "calibrate_camera",
    "load_cached",
    "compose_layout",
    "create_app",
    "decode_jpeg",
    "encode_jpeg",
    "fake_camera_args",
    "is_loopback",
    "is_wildcard",
    "letterbox",
    "new_token",
    "output_paths",
    "serving",
]
