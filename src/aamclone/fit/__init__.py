"""AAM fitting (inverse compositional, after Matthews & Baker 2004) and video tracking.

``ProjectOutFitter`` and ``SimultaneousFitter`` fit an :class:`~aamclone.model.AAM` to an image
from a starting shape and return a :class:`FitResult`; ``Tracker`` follows a face through video
frames, (re)initialising from a landmarker.

Convention: points are ``(n, 2)`` float ``(x, y)`` pixels, x right, y down, ``(0, 0)`` at the
centre of the top-left pixel; images are RGB uint8 ``(H, W, 3)`` or grey ``(H, W)``.
"""

from ._lk import FitResult, LucasKanadeFitter, ProjectOutFitter, SimultaneousFitter, to_grey
from ._tracker import (
    ANCHOR_FREE,
    IBUG68_ANCHOR,
    LOST,
    REDETECTED,
    TRACKED,
    OneEuroFilter,
    ReplayTracker,
    Tracker,
    Tracking,
    TrackResult,
    TrackStatus,
    built_from_landmarker,
    default_tracker,
)

__all__ = [
    "ANCHOR_FREE",
    "IBUG68_ANCHOR",
    "LOST",
    "REDETECTED",
    "TRACKED",
    "Tracking",
    "TrackStatus",
    "FitResult",
    "LucasKanadeFitter",
    "OneEuroFilter",
    "ProjectOutFitter",
    "ReplayTracker",
    "SimultaneousFitter",
    "TrackResult",
    "Tracker",
    "built_from_landmarker",
    "default_tracker",
    "to_grey",
]
