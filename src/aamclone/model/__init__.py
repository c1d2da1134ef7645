"""Active Appearance Models: shape (Eq. 1), appearance (Eq. 2), building, ``.aam`` files.

Convention: points are ``(n, 2)`` float ``(x, y)`` pixels, x right, y down, ``(0, 0)`` at the
centre of the top-left pixel. Model shapes live in reference-frame pixels; a ``(2, 3)`` similarity
takes them into an image.
"""

from ._aam import AAM, MIN_IMAGES, RECOMMENDED_MIN_IMAGES, AAMParams, build_aam, prepare_image
from ._appearance import AppearanceModel, build_appearance_model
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
    "AppearanceModel",
    "ShapeModel",
    "apply_transform",
    "build_aam",
    "build_appearance_model",
    "build_shape_model",
    "clamp_params",
    "compose",
    "fit_similarity",
    "generalized_procrustes",
    "invert_similarity",
    "load_aam",
    "prepare_image",
    "save_aam",
    "similarity_basis",
    "similarity_scale",
]
