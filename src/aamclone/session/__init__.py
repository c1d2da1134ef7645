"""A cloning session, the runtime: track a source, map each frame onto every target, composite
the targets; and the pipeline that runs sources through it into sinks.

- :class:`CloneSettings` holds every option of a session (the mapping's, the head motion, the
  renderer and background, the pose smoothing), each named, checked and documented once.
- :class:`CloneSession` clones a tracked source face onto several :class:`Target` s, frame by
  frame (:class:`CloneFrame`: what one frame produced); its targets render on a
  :class:`HelpingPool`, and its tracking may run in a :class:`TrackingProcess` of its own.
- :class:`ClonePipeline` streams a source (file, folder, camera, or frames pushed one by one)
  through a session into sinks; its settings can be changed from any thread while it runs.
- Sinks: :class:`VideoSink` (H.264 files, :func:`output_paths`, :func:`compose_layout`),
  :class:`FrameHub` (the newest frames, for a page, MJPEG streams and a virtual camera).

Convention: frames are RGB uint8 ``(H, W, 3)``; points ``(n, 2)`` float ``(x, y)`` pixels.
"""

from .._threads import HelpingPool  # the sessions' rendering pool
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
from ._session import (
    CloneFrame,
    CloneSession,
    GazeRest,
    Target,
    rest_irises,
    single_threaded_libraries,
)
from ._settings import BACKGROUNDS, GAIN_RANGE, POSE_SMOOTHING, CloneSettings
from ._tracking_process import TrackingProcess, TrackingProcessError, can_fork

__all__ = [
    "BACKGROUNDS",
    "GAIN_RANGE",
    "POSE_SMOOTHING",
    "CloneFrame",
    "ClonePipeline",
    "CloneSession",
    "CloneSettings",
    "FrameHub",
    "GazeRest",
    "HelpingPool",
    "PipelineStats",
    "Sink",
    "Target",
    "TargetSink",
    "TrackingProcess",
    "TrackingProcessError",
    "VideoSink",
    "can_fork",
    "compose_layout",
    "decode_jpeg",
    "encode_jpeg",
    "output_paths",
    "rest_irises",
    "single_threaded_libraries",
]
