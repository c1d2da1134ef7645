"""Active Appearance Models: shape (Eq. 1), appearance (Eq. 2), building, ``.aam`` files.

Convention: points are ``(n, 2)`` float ``(x, y)`` pixels, x right, y down, ``(0, 0)`` at the
centre of the top-left pixel. Model shapes live in reference-frame pixels; a ``(2, 3)`` similarity
takes them into an image.
"""

from ._aam import AAM, MIN_IMAGES, RECOMMENDED_MIN_IMAGES, AAMParams, build_aam, prepare_image
from ._appearance import AppearanceModel, build_appearance_model
from ._exemplars import Exemplars, build_exemplars
from ._io import load_aam, save_aam
from ._procrustes import (
    apply_transform,
    compose,
    fit_similarity,
    generalized_procrustes,
    invert_similarity,
    similarity_basis,
    similarity_scale,
)
from ._shape import ShapeModel, build_shape_model, clamp_params

__all__ = [
    "AAM",
    "MIN_IMAGES",
    "RECOMMENDED_MIN_IMAGES",
    "AAMParams",
    "CANONICAL_PIXELS",
    "AppearanceModel",
    "Exemplars",
    "FrameStats",
    "ShapeModel",
    "apply_transform",
    "build_aam",
    "build_appearance_model",
    "build_exemplars",
    "build_from_media",
    "canonical_frame",
    "choose_frames",
    "build_shape_model",
    "clamp_params",
    "compose",
    "fit_similarity",
    "generalized_procrustes",
    "head_turn",
    "invert_similarity",
    "load_aam",
    "prepare_image",
    "save_aam",
    "scan_frames",
    "similarity_basis",
    "similarity_scale",
]


# Building from media needs the landmarker and video readers (dlib, PyAV): import them only when
# asked for, so the model core stays light.
_LAZY = {"CANONICAL_PIXELS", "FrameStats", "build_from_media", "canonical_frame", "choose_frames",
         "head_turn", "scan_frames"}


def __getattr__(name: str):
    if name in _LAZY:
        from . import _select

        return getattr(_select, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
