"""A target from a single photo: its own shape and texture, expression modes borrowed.

One photo cannot show how its face moves. A one-shot model takes the photo's shape as the base
shape and its texture as the base appearance (at the photo's resolution, through the real-
texture renderer's portrait), and borrows its shape modes from an **expression basis**: the
principal displacements of faces from their own neutral, learned from other people in the shared
canonical frame (``data/expression_basis.npz``, made by ``scripts/make_expression_basis.py``
from data whose licence allows it; its provenance is stored in it). Eq. 3 then maps any source
onto it unchanged. It has no appearance modes of its own: a mapping onto it borrows the source's
(the driver's appearance change, added to the photo).

Convention: points are ``(n, 2)`` float ``(x, y)`` pixels, x right, y down.
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path

import numpy as np

from ..errors import ModelFileError, NoFaceError
from ..landmarks import Landmarker, default_landmarker, mouth_opening
from ..model import (
    AAM,
    AppearanceModel,
    ShapeModel,
    apply_transform,
    build_exemplars,
    fit_similarity,
    similarity_basis,
)
from ..model import prepare_image as _prepare
from ..video import IMAGE_SUFFIXES, read_image
from ..warp import ReferenceFrame, warp_to_frame
from ._select import canonical_frame, head_turn

__all__ = [
    "ExpressionBasis", "build_one_shot", "is_photo", "load_expression_basis", "one_shot_face",
    "one_shot_from_file",
]

#: Faces smaller than this (pixels between the outer eye corners) give a warning.
MIN_EYE_DISTANCE = 30.0


@dataclass(frozen=True)
class ExpressionBasis:
    """Principal expression displacements in the canonical 68-point frame.

    Attributes
    ----------
    mean : (n, 2)
        The neutral shape the displacements were measured about (frame pixels).
    components : (m, 2n)
        Orthonormal displacement directions (interleaved x, y), similarity motion removed.
    eigenvalues : (m,)
        Variance along each, in frame pixels squared.
    provenance : dict
        What it was made from (data sets, licences, counts, the script).
    """

    mean: np.ndarray
    components: np.ndarray
    eigenvalues: np.ndarray
    provenance: dict

    def save(self, path: str | os.PathLike) -> None:
        np.savez(path, mean=self.mean, components=self.components,
                 eigenvalues=self.eigenvalues,
                 provenance=np.frombuffer(json.dumps(self.provenance).encode(), np.uint8))


def load_expression_basis(path: str | os.PathLike | None = None) -> ExpressionBasis:
    """The package's expression basis, or the one at ``path`` (validated; no pickle)."""
    if path is None:
        return _packaged_basis()
    return _read_basis(Path(path))


@lru_cache(maxsize=1)
def _packaged_basis() -> ExpressionBasis:
    ref = resources.files("aamclone").joinpath("data/expression_basis.npz")
    with resources.as_file(ref) as p:
        return _read_basis(Path(p))


def _read_basis(path: Path) -> ExpressionBasis:
    try:
        with np.load(path, allow_pickle=False) as z:
            mean, comps, eig = z["mean"], z["components"], z["eigenvalues"]
            prov = json.loads(z["provenance"].tobytes().decode())
    except (OSError, KeyError, ValueError, UnicodeDecodeError) as exc:
        raise ModelFileError(f"{path}: not an expression basis ({exc})") from None
    n = mean.shape[0] if mean.ndim == 2 else -1
    if (mean.shape != (n, 2) or comps.ndim != 2 or comps.shape[1] != 2 * n
            or eig.shape != (comps.shape[0],) or not all(np.all(np.isfinite(a))
                                                         for a in (mean, comps, eig))):
        raise ModelFileError(f"{path}: the expression basis arrays are malformed")
    return ExpressionBasis(mean.astype(np.float64), comps.astype(np.float64),
                           eig.astype(np.float64), prov if isinstance(prov, dict) else {})


def one_shot_face(image: np.ndarray, landmarker: Landmarker | None = None,
                  face: int | None = None, name: str = "the photo") -> np.ndarray:
    """The 68 landmarks of face ``face`` of ``image`` (faces numbered by size, largest 0;
    default the largest). Raises NoFaceError naming ``name`` when there is none (or too few)."""
    landmarker = landmarker or default_landmarker()
    boxes = sorted(landmarker.detect(image), key=lambda b: -b.area)
    if not boxes:
        raise NoFaceError(f"{name}: no face found")
    if face is None and len(boxes) > 1:
        warnings.warn(f"{name}: {len(boxes)} faces; using the largest (choose another with "
                      "--face N, 0 the largest)", stacklevel=2)
    k = 0 if face is None else int(face)
    if not 0 <= k < len(boxes):
        raise NoFaceError(f"{name}: --face {k} asked for, but it has {len(boxes)} face(s)")
    return landmarker.fit(image, boxes[k]).points


def build_one_shot(
    image: np.ndarray,
    points: np.ndarray | None = None,
    *,
    basis: ExpressionBasis | None = None,
    frame: ReferenceFrame | None = None,
    landmarker: Landmarker | None = None,
    face: int | None = None,
    name: str = "the photo",
) -> AAM:
    """A model of the person in one photo (RGB uint8), on the canonical frame by default.

    ``points`` are its 68 landmarks (found with ``landmarker`` when not given; ``face`` picks
    one of several faces). Warnings say what will look wrong: a small face, an open mouth or a
    turned head (the clone's expressions are measured from this photo's).
    """
    basis = basis or load_expression_basis()
    frame = frame or canonical_frame()
    image = np.ascontiguousarray(_prepare(image, 3))
    if points is None:
        points = one_shot_face(image, landmarker, face, name)
    points = np.asarray(points, dtype=np.float64)
    if points.shape != basis.mean.shape:
        raise ValueError(f"{name}: {points.shape[0]} points; the expression basis has "
                         f"{basis.mean.shape[0]}")
    _warn_about(points, name)
    # The base shape: the photo's own, in the frame's pixels (as build_aam aligns its shapes).
    to_frame = fit_similarity(points, frame.points)
    base = apply_transform(to_frame, points)
    components, eigenvalues = _basis_about(base, basis)
    shape_model = ShapeModel(base, components, eigenvalues, np.zeros(len(eigenvalues)),
                             np.sqrt(eigenvalues))
    texture = warp_to_frame(image, points, frame).ravel().astype(np.float32)
    appearance_model = AppearanceModel(texture, np.zeros((0, texture.size), np.float32),
                                       np.zeros(0), np.zeros(0), np.zeros(0), 3)
    info = {"n_images": 1, "one_shot": True, "source": name,
            "expression_basis": basis.provenance.get("name", "custom"),
            "basis_provenance": basis.provenance, "portrait": 0, "base": 0}
    exemplars = build_exemplars([image], points[None], base[None])
    return AAM(frame, shape_model, appearance_model, "ibug68", info, (image, points.copy()),
               exemplars)


def is_photo(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a single image file (a one-shot target) rather than a video."""
    p = Path(path)
    return p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES


def one_shot_from_file(path: str | os.PathLike, *, face: int | None = None,
                       basis: str | os.PathLike | None = None,
                       frame: ReferenceFrame | None = None) -> AAM:
    """:func:`build_one_shot` of the photo at ``path`` (messages name the file)."""
    return build_one_shot(read_image(path), basis=load_expression_basis(basis), frame=frame,
                          face=face, name=str(path))


def _basis_about(base: np.ndarray, basis: ExpressionBasis) -> tuple[np.ndarray, np.ndarray]:
    """The basis's directions made orthonormal and free of similarity motion about ``base``
    (they were learned about the basis's own mean); their variances kept."""
    q = similarity_basis(base)
    c = basis.components - (basis.components @ q) @ q.T
    # Orthonormalise in order of variance (Gram-Schmidt by QR keeps the first directions').
    order = np.argsort(-basis.eigenvalues)
    qr, r = np.linalg.qr(c[order].T)
    keep = np.abs(np.diag(r)) > 1e-6
    comps = (qr[:, keep] * np.sign(np.diag(r)[keep])).T
    return comps, basis.eigenvalues[order][keep]


def _warn_about(points: np.ndarray, name: str) -> None:
    eyes = float(np.linalg.norm(points[45] - points[36]))
    if eyes < MIN_EYE_DISTANCE:
        warnings.warn(f"{name}: the face is small ({eyes:.0f} px between the eye corners); "
                      "the clone will be soft", stacklevel=3)
    if mouth_opening(points) > 0.12:
        warnings.warn(f"{name}: the mouth is open; clones will start from an open mouth and "
                      "closing it may look stretched", stacklevel=3)
    if head_turn(points) > 0.35:
        warnings.warn(f"{name}: the head is turned; expressions will be drawn on a turned "
                      "face and may look skewed", stacklevel=3)
