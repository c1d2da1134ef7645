"""Building a person's model from media: landmark every frame, choose 15-20 that cover the
person's range of expression, build the AAM (``model.build_aam``) on a shared reference frame.

``build_from_media`` does it for a video, a folder of photos or frames in memory with automatic
landmarks; ``load_labelled`` collects hand-labelled images. This package sits above ``model``
(what a model is), ``landmarks`` and ``video``: the model core imports none of them.

Convention: points are ``(n, 2)`` float ``(x, y)`` pixels, x right, y down.
"""

from .._sampling import farthest_point_sample
from ._select import (
    CANONICAL_PIXELS,
    TURN_HARD_LIMIT,
    TURN_SPREAD,
    FrameStats,
    Selection,
    build_from_media,
    canonical_frame,
    choose_frames,
    face_box_sharpness,
    head_turn,
    normalised_shape,
    scan_frames,
)
from ._training import list_images, load_labelled

__all__ = [
    "CANONICAL_PIXELS",
    "TURN_HARD_LIMIT",
    "TURN_SPREAD",
    "FrameStats",
    "Selection",
    "build_from_media",
    "canonical_frame",
    "choose_frames",
    "face_box_sharpness",
    "farthest_point_sample",
    "head_turn",
    "list_images",
    "load_labelled",
    "normalised_shape",
    "scan_frames",
]
