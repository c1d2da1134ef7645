"""Similarity transforms and generalised Procrustes alignment.

Convention: shapes are ``(n, 2)`` float ``(x, y)`` pixel arrays. A similarity is a ``(2, 3)``
matrix ``[[a, -b, tx], [b, a, ty]]`` acting on column vectors ``(x, y, 1)``.
"""

from __future__ import annotations

import numpy as np


def apply_transform(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a ``(2, 3)`` affine/similarity ``transform`` to ``(..., n, 2)`` ``points``.

    Examples
    --------
    >>> import numpy as np
    >>> double_then_shift = np.array([[2.0, 0.0, 10.0], [0.0, 2.0, 5.0]])
    >>> apply_transform(double_then_shift, np.array([[1.0, 1.0], [0.0, 3.0]])).tolist()
    [[12.0, 7.0], [10.0, 11.0]]
    """
    return points @ transform[:, :2].T + transform[:, 2]


def fit_similarity(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Least-squares similarity ``T`` (2, 3) minimising ``|T(source) - target|^2``.

    >>> import numpy as np
    >>> square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    >>> (np.round(fit_similarity(square, 3 * square + 1), 6) + 0.0).tolist()
    [[3.0, 0.0, 1.0], [0.0, 3.0, 1.0]]
    """
    source = np.asarray(source, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    ms, mt = source.mean(axis=0), target.mean(axis=0)
    s, t = source - ms, target - mt
    norm = (s**2).sum()
    if norm <= 0:
        raise ValueError("cannot align a shape whose points all coincide")
    a = (s * t).sum() / norm
    b = (s[:, 0] * t[:, 1] - s[:, 1] * t[:, 0]).sum() / norm
    rot = np.array([[a, -b], [b, a]])
    return np.hstack([rot, (mt - rot @ ms)[:, None]])


def invert_similarity(transform: np.ndarray) -> np.ndarray:
    """Inverse of a ``(2, 3)`` similarity (or any invertible affine)."""
    lin = np.linalg.inv(transform[:, :2])
    return np.hstack([lin, (-lin @ transform[:, 2])[:, None]])


def compose(outer: np.ndarray, inner: np.ndarray) -> np.ndarray:
    """The transform ``outer(inner(x))`` as a ``(2, 3)`` matrix."""
    lin = outer[:, :2] @ inner[:, :2]
    return np.hstack([lin, (outer[:, :2] @ inner[:, 2] + outer[:, 2])[:, None]])


def similarity_about(
    centre: np.ndarray, scale: float, angle: float, shift: np.ndarray
) -> np.ndarray:
    """The similarity ``x -> c + scale * R(angle) (x - c) + shift`` as a ``(2, 3)`` matrix.

    ``angle`` in radians, positive from x towards y (clockwise on screen, y down).
    """
    c = np.asarray(centre, dtype=np.float64)
    ca, sa = scale * np.cos(angle), scale * np.sin(angle)
    lin = np.array([[ca, -sa], [sa, ca]])
    t = c - lin @ c + np.asarray(shift, dtype=np.float64)
    return np.hstack([lin, t[:, None]])


def similarity_scale(transform: np.ndarray) -> float:
    """The isotropic scale of a similarity (the root of its linear part's determinant).

    >>> import numpy as np
    >>> similarity_scale(np.array([[1.2, -1.6, 5.0], [1.6, 1.2, -2.0]]))  # 2, turned 53 deg
    2.0
    """
    (a, b), (c, d) = transform[0, :2], transform[1, :2]
    return float(abs(float(a) * float(d) - float(b) * float(c)) ** 0.5)  # np.linalg.det: 15 us


def generalized_procrustes(
    shapes: np.ndarray,
    reference: np.ndarray | None = None,
    iterations: int = 20,
    tol: float = 1e-10,
) -> tuple[np.ndarray, np.ndarray]:
    """Align ``shapes`` (k, n, 2) to their common mean by similarity transforms.

    The mean is kept at the scale, rotation and position of ``reference`` (default: the first
    shape), so the aligned shapes live in that shape's coordinates.

    Returns
    -------
    aligned : (k, n, 2)
    mean : (n, 2)
    """
    shapes = np.asarray(shapes, dtype=np.float64)
    if shapes.ndim != 3 or shapes.shape[2] != 2:
        raise ValueError(f"shapes must be (k, n, 2), got {shapes.shape}")
    anchor = shapes[0] if reference is None else np.asarray(reference, dtype=np.float64)
    mean = anchor.copy()
    aligned = shapes.copy()
    for _ in range(iterations):
        aligned = np.stack([apply_transform(fit_similarity(s, mean), s) for s in shapes])
        new_mean = aligned.mean(axis=0)
        # Re-anchor the mean so the iteration cannot shrink or drift.
        new_mean = apply_transform(fit_similarity(new_mean, anchor), new_mean)
        change = np.abs(new_mean - mean).max()
        mean = new_mean
        if change < tol * max(1.0, np.abs(anchor).max()):
            break
    aligned = np.stack([apply_transform(fit_similarity(s, mean), s) for s in shapes])
    return aligned, mean


def similarity_basis(shape: np.ndarray) -> np.ndarray:
    """Orthonormal basis (2n, 4) of the similarity motions of ``shape`` (n, 2) about itself.

    The four directions are scale, in-plane rotation, x and y translation (Matthews & Baker's
    global shape normalising transform), orthonormalised. Vectors are interleaved
    ``(x1, y1, x2, y2, ...)`` as in Eq. 1.
    """
    centred = shape - shape.mean(axis=0)
    rot = np.stack([-centred[:, 1], centred[:, 0]], axis=1)
    tx = np.tile([1.0, 0.0], (len(shape), 1))
    ty = np.tile([0.0, 1.0], (len(shape), 1))
    basis = np.stack([centred.ravel(), rot.ravel(), tx.ravel(), ty.ravel()], axis=1)
    q, _ = np.linalg.qr(basis)
    return q
