"""The portrait cache: what every session would compute again from a model's portrait."""

from __future__ import annotations

import dataclasses
import os

import numpy as np

from ..landmarks import DEFAULT_LANDMARKER, default_embedder, is_ibug68
from ..model import AAM, save_aam
from ..render import MATTE_VERSION, background_plate, person_matte

__all__ = ["save_model", "with_portrait_cache"]


def with_portrait_cache(model: AAM) -> AAM:
    """``model`` with its :attr:`~aamclone.model.AAM.portrait_cache` filled: the person's
    matte and the background plate of its portrait (what a still background composites over),
    and the portrait's face embedding (68-point models; ``info["embedder"]`` names whose).
    A model without a portrait is returned as it is. About 0.4 s, once, instead of in every
    session that uses the model."""
    if model.portrait is None:
        return model
    image, points = model.portrait
    matte = person_matte(image, points)
    cache = {"matte": matte, "plate": np.ascontiguousarray(background_plate(image, matte))}
    info = dict(model.info)
    info["matte_version"] = MATTE_VERSION
    if is_ibug68(model.n_points):
        cache["embedding"] = np.asarray(default_embedder().embedding(image, points),
                                        dtype=np.float64)
        info["embedder"] = DEFAULT_LANDMARKER
    return dataclasses.replace(model, portrait_cache=cache, info=info)


def save_model(model: AAM, path: str | os.PathLike) -> AAM:
    """:func:`~aamclone.model.save_aam` of ``model`` with its portrait cache filled (see
    :func:`with_portrait_cache`); returns the model as saved. A model kept in a file is loaded
    by every session that uses it, one built for a single run is not: the cache is made here,
    not when models are built."""
    if model.portrait_cache is None:
        model = with_portrait_cache(model)
    save_aam(model, path)
    return model
