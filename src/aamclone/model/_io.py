"""``.aam`` model files: an ``.npz`` of plain arrays plus JSON metadata, loaded without pickle.

Layout (format version 1): arrays ``frame_points``, ``frame_triangles``, ``frame_shape``,
``shape_mean``, ``shape_components``, ``shape_eigenvalues``, ``shape_param_mean``,
``shape_param_std``, ``app_mean``, ``app_components``, ``app_eigenvalues``, ``app_param_mean``,
``app_param_std``, optionally ``portrait_image`` (uint8 (H, W, 3)) and ``portrait_points``,
optionally ``exemplar_images`` (uint8 (k, H, W, 3)), ``exemplar_points`` and ``exemplar_shapes``
((k, n, 2)), optionally the portrait cache ``portrait_matte``, ``portrait_plate`` and
``portrait_embedding`` (see :data:`~aamclone.model.PORTRAIT_CACHE`; files without them load,
and readers that do not know them ignore them), and ``meta``: UTF-8 JSON bytes with
``format``, ``version``, ``scheme``, ``channels``, ``info`` and ``sha256``, a digest of every
array, so that a tampered file is refused.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from pathlib import Path

import numpy as np

from .._atomic import atomic_output
from ..errors import ModelFileError
from ..warp import ReferenceFrame
from ._aam import AAM, PORTRAIT_CACHE, portrait_cache_problem
from ._appearance import AppearanceModel
from ._exemplars import Exemplars
from ._shape import ShapeModel

FORMAT = "aamclone-model"
VERSION = 1

_FLOAT_ARRAYS = {
    "frame_points": 2,
    "shape_mean": 2,
    "shape_components": 2,
    "shape_eigenvalues": 1,
    "shape_param_mean": 1,
    "shape_param_std": 1,
    "app_mean": 1,
    "app_components": 2,
    "app_eigenvalues": 1,
    "app_param_mean": 1,
    "app_param_std": 1,
}
_INT_ARRAYS = {"frame_triangles": 2, "frame_shape": 1}
_EXEMPLARS = ("exemplar_images", "exemplar_points", "exemplar_shapes")
_CACHE = {f"portrait_{k}": k for k in PORTRAIT_CACHE}
_OPTIONAL = ("portrait_image", "portrait_points", *_EXEMPLARS, *_CACHE)


def arrays_digest(arrays: dict[str, np.ndarray]) -> str:
    """The checksum an ``.aam`` file stores in its metadata (``sha256``): SHA-256 over every
    array but ``meta``, by name, dtype, shape and bytes, in name order."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(name.encode())
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _to_arrays(model: AAM) -> dict[str, np.ndarray]:
    sm, am, fr = model.shape_model, model.appearance_model, model.frame
    return {
        "frame_points": fr.points,
        "frame_triangles": fr.triangles.astype(np.int32),
        "frame_shape": np.asarray(fr.shape, dtype=np.int64),
        "shape_mean": sm.mean,
        "shape_components": sm.components,
        "shape_eigenvalues": sm.eigenvalues,
        "shape_param_mean": sm.param_mean,
        "shape_param_std": sm.param_std,
        "app_mean": am.mean,
        "app_components": am.components,
        "app_eigenvalues": am.eigenvalues,
        "app_param_mean": am.param_mean,
        "app_param_std": am.param_std,
    } | (
        {}
        if model.portrait is None
        else {"portrait_image": model.portrait[0], "portrait_points": model.portrait[1]}
    ) | (
        {}
        if model.exemplars is None
        else {
            "exemplar_images": model.exemplars.images,
            "exemplar_points": model.exemplars.points,
            "exemplar_shapes": model.exemplars.shapes,
        }
    ) | {f"portrait_{k}": v for k, v in (model.portrait_cache or {}).items()}


def save_aam(model: AAM, path: str | os.PathLike) -> Path:
    """Write ``model`` to ``path`` (conventionally ``*.aam``), atomically."""
    path = Path(path)
    arrays = _to_arrays(model)
    meta = {
        "format": FORMAT,
        "version": VERSION,
        "scheme": model.scheme,
        "channels": model.channels,
        "n_points": model.n_points,
        "frame_key": model.frame.key,
        "info": model.info,
        "sha256": arrays_digest(arrays),
    }
    payload = dict(arrays)
    payload["meta"] = np.frombuffer(json.dumps(meta).encode("utf-8"), dtype=np.uint8)
    with atomic_output(path) as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, **payload)
    return path


def load_aam(path: str | os.PathLike) -> AAM:
    """Read and validate an ``.aam`` file. Never executes code (``allow_pickle=False``).

    Raises
    ------
    ModelFileError
        The file is missing, not a model, truncated, tampered with, or of another version.
    """
    path = Path(path)

    def bad(problem: str) -> ModelFileError:
        return ModelFileError(f"{path}: {problem}")

    arrays, meta = _read_checked(path, bad)
    _check_types(arrays, bad)
    portrait, exemplars = _extras(arrays, bad)
    cache = {k: arrays[name] for name, k in _CACHE.items() if name in arrays} or None
    if cache:
        problem = portrait_cache_problem(cache, portrait)
        if problem:
            raise bad(problem)
    return _assemble(arrays, meta, portrait, exemplars, bad, cache)


def _read_checked(path: Path, bad) -> tuple[dict[str, np.ndarray], dict]:
    """The file's arrays this version knows and its metadata, after the format, version and
    checksum checks."""
    if not path.is_file():
        raise bad("no such model file")
    try:
        with np.load(path, allow_pickle=False) as npz:
            names = set(npz.files)
            required = set(_FLOAT_ARRAYS) | set(_INT_ARRAYS) | {"meta"}
            missing = required - names
            if missing:
                raise bad(f"not an aamclone model (missing {', '.join(sorted(missing))})")
            # Every array counts in the checksum; arrays this version does not know are ignored.
            arrays = {name: npz[name] for name in names}
    except ModelFileError:
        raise
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as exc:
        raise bad(f"not a readable model file (truncated or corrupt: {exc})") from None

    try:
        meta = json.loads(arrays.pop("meta").tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise bad(f"metadata is not valid JSON ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise bad("not an aamclone model (wrong format tag)")
    if meta.get("version") != VERSION:
        raise bad(
            f"model format version {meta.get('version')!r} is not supported "
            f"(this aamclone reads version {VERSION}); rebuild the model"
        )
    if meta.get("sha256") != arrays_digest(arrays):
        raise bad("checksum mismatch: the file was modified or damaged")
    arrays = {k: v for k, v in arrays.items() if k in required or k in _OPTIONAL}

    return arrays, meta


def _check_types(arrays: dict[str, np.ndarray], bad) -> None:
    for name, ndim in {**_FLOAT_ARRAYS, **_INT_ARRAYS}.items():
        a = arrays[name]
        kind = "f" if name in _FLOAT_ARRAYS else "i"
        if a.dtype.kind != kind or a.ndim != ndim:
            raise bad(f"array {name} has dtype {a.dtype} and {a.ndim} dimensions")
        if kind == "f" and not np.all(np.isfinite(a)):
            raise bad(f"array {name} has non-finite values")



def _extras(arrays: dict[str, np.ndarray], bad):
    """The optional portrait ``(image, points)`` and exemplars, validated (None if absent)."""
    portrait = None
    if "portrait_image" in arrays or "portrait_points" in arrays:
        img, pts = arrays.get("portrait_image"), arrays.get("portrait_points")
        n_pts = len(arrays["frame_points"])
        if (
            img is None
            or pts is None
            or img.dtype != np.uint8
            or img.ndim != 3
            or img.shape[2] != 3
            or pts.shape != (n_pts, 2)
            or not np.all(np.isfinite(pts))
        ):
            raise bad("the portrait image or its points are malformed")
        portrait = (img, pts.astype(np.float64))

    exemplars = None
    if set(_EXEMPLARS) & set(arrays):
        if not set(_EXEMPLARS) <= set(arrays):
            raise bad("the exemplar arrays are incomplete")
        ims, pts, shp = (arrays[k] for k in _EXEMPLARS)
        if pts.dtype.kind != "f" or shp.dtype.kind != "f":
            raise bad("the exemplar arrays are malformed")
        try:
            exemplars = Exemplars(ims, pts.astype(np.float64), shp.astype(np.float64))
        except ValueError as exc:
            raise bad(f"the exemplars are malformed ({exc})") from None

    return portrait, exemplars


def _assemble(arrays: dict[str, np.ndarray], meta: dict, portrait, exemplars, bad,
              cache: dict | None = None) -> AAM:
    """The AAM from validated arrays, after checking that their shapes agree."""
    channels = meta.get("channels")
    if channels not in (1, 3):
        raise bad(f"channels must be 1 or 3, got {channels!r}")
    try:
        frame = ReferenceFrame(
            arrays["frame_points"], arrays["frame_triangles"], tuple(arrays["frame_shape"])
        )
        n = len(frame.points)
        m = len(arrays["shape_eigenvalues"])
        l_ = len(arrays["app_eigenvalues"])
        checks = [
            (arrays["shape_mean"].shape == (n, 2), "shape_mean"),
            (arrays["shape_components"].shape == (m, 2 * n), "shape_components"),
            (arrays["shape_param_mean"].shape == (m,), "shape_param_mean"),
            (arrays["shape_param_std"].shape == (m,), "shape_param_std"),
            (arrays["app_mean"].shape == (frame.n_pixels * channels,), "app_mean"),
            (arrays["app_components"].shape == (l_, frame.n_pixels * channels), "app_components"),
            (arrays["app_param_mean"].shape == (l_,), "app_param_mean"),
            (arrays["app_param_std"].shape == (l_,), "app_param_std"),
        ]
        for ok, name in checks:
            if not ok:
                raise bad(f"array {name} has the wrong shape for this model")
        shape_model = ShapeModel(
            arrays["shape_mean"].astype(np.float64),
            arrays["shape_components"].astype(np.float64),
            arrays["shape_eigenvalues"].astype(np.float64),
            arrays["shape_param_mean"].astype(np.float64),
            arrays["shape_param_std"].astype(np.float64),
        )
        appearance_model = AppearanceModel(
            arrays["app_mean"].astype(np.float32),
            arrays["app_components"].astype(np.float32),
            arrays["app_eigenvalues"].astype(np.float64),
            arrays["app_param_mean"].astype(np.float64),
            arrays["app_param_std"].astype(np.float64),
            int(channels),
        )
        info = meta.get("info", {})
        return AAM(
            frame,
            shape_model,
            appearance_model,
            str(meta.get("scheme", "custom")),
            info if isinstance(info, dict) else {},
            portrait,
            exemplars,
            cache,
        )
    except ModelFileError:
        raise
    except ValueError as exc:
        raise bad(f"inconsistent model ({exc})") from None
