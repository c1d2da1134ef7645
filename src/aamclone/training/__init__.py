"""Training a person's model from media: landmark every frame, choose 15-20 that cover the
person's range of expression, build the AAM (``model.build_aam``) on a shared reference frame
(``aamclone build`` on the command line; the package is not named ``build``, which tools take
for build output).

``build_from_media`` does it for a video, a folder of photos or frames in memory with automatic
landmarks; ``build_one_shot`` makes a model of a single photo (expression modes borrowed from
an expression basis); ``load_labelled`` collects hand-labelled images. This package sits
above ``model``
(what a model is), ``landmarks`` and ``video``: the model core imports none of them.

Convention: points are ``(n, 2)`` float ``(x, y)`` pixels, x right, y down.
"""

from .._sampling import farthest_point_sample
from ._oneshot import (
    ExpressionBasis,
    build_one_shot,
    is_photo,
    load_expression_basis,
    one_shot_face,
    one_shot_from_file,
)
from ._portrait import save_model, with_portrait_cache
from ._select import (
    CANONICAL_PIXELS,
    TURN_HARD_LIMIT,
    TURN_SPREAD,
    FrameStats,
    Selection,
    build_from_media,
    canonical_frame,
    choose_frames,
    choose_portrait,
    face_box_sharpness,
    head_turn,
    neutrality,
    normalised_shape,
    scan_frames,
    usable_frames,
)
from ._target import model_from
from ._training import list_images, load_labelled

__all__ = [
    "save_model",
    "with_portrait_cache",
    "CANONICAL_PIXELS",
    "ExpressionBasis",
    "TURN_HARD_LIMIT",
    "TURN_SPREAD",
    "FrameStats",
    "Selection",
    "build_from_media",
    "build_one_shot",
    "canonical_frame",
    "choose_frames",
    "choose_portrait",
    "face_box_sharpness",
    "farthest_point_sample",
    "head_turn",
    "is_photo",
    "list_images",
    "load_expression_basis",
    "load_labelled",
    "model_from",
    "neutrality",
    "normalised_shape",
    "one_shot_face",
    "one_shot_from_file",
    "scan_frames",
    "usable_frames",
]
