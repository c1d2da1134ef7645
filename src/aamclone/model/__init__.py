"""Active Appearance Models: shape (Eq. 1), appearance (Eq. 2), the AAM, ``.aam`` files.

What a model is; building one from media is :mod:`aamclone.training`.

Convention: points are ``(n, 2)`` float ``(x, y)`` pixels, x right, y down, ``(0, 0)`` at the
centre of the top-left pixel. Model shapes live in reference-frame pixels; a ``(2, 3)`` similarity
takes them into an image.
"""

from ._aam import (
    AAM,
    MIN_IMAGES,
    PORTRAIT_CACHE,
    RECOMMENDED_MIN_IMAGES,
    AAMParams,
    build_aam,
    prepare_image,
)
from ._appearance import AppearanceModel, build_appearance_model
from ._exemplars import Exemplars, build_exemplars
from ._io import arrays_digest, load_aam, save_aam
from ._procrustes import (
    apply_transform,
    compose,
    fit_similarity,
    generalized_procrustes,
    invert_similarity,
    similarity_about,
    similarity_basis,
    similarity_scale,
)
from ._shape import ShapeModel, build_shape_model, clamp_params

__all__ = [
    "AAM",
    "MIN_IMAGES",
    "PORTRAIT_CACHE",
    "RECOMMENDED_MIN_IMAGES",
    "AAMParams",
    "AppearanceModel",
    "Exemplars",
    "ShapeModel",
    "apply_transform",
    "arrays_digest",
    "build_aam",
    "build_appearance_model",
    "build_exemplars",
    "build_shape_model",
    "clamp_params",
    "compose",
    "fit_similarity",
    "generalized_procrustes",
    "invert_similarity",
    "load_aam",
    "prepare_image",
    "save_aam",
    "similarity_about",
    "similarity_basis",
    "similarity_scale",
]
