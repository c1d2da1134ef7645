"""The shape model of Eq. 1: ``s = s0 + sum_i p_i s_i``, with the similarity pose kept apart.

Convention: shapes are ``(n, 2)`` ``(x, y)`` pixel arrays; shape vectors interleave them as
``(x1, y1, ..., xn, yn)``. The model lives in reference-frame pixels; a similarity ``transform``
``(2, 3)`` takes a model shape into an image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._pca import pca
from ._procrustes import apply_transform, fit_similarity, similarity_basis


@dataclass(frozen=True, eq=False)
class ShapeModel:
    """A PCA shape model in reference-frame coordinates.

    Attributes
    ----------
    mean : (n, 2)
        The base shape ``s0`` (the training mean, or a chosen training sample).
    components : (m, 2n)
        Orthonormal rows ``s_i``, orthogonal to the similarity motions of ``s0``.
    eigenvalues : (m,)
        Variance of the training data along each component.
    param_mean, param_std : (m,)
        Mean and standard deviation of the training shapes' parameters (the ``±kσ`` limits are
        ``param_mean ± k * param_std``; for a mean-based model ``param_mean`` is 0).
    """

    mean: np.ndarray
    components: np.ndarray
    eigenvalues: np.ndarray
    param_mean: np.ndarray
    param_std: np.ndarray

    @property
    def n_points(self) -> int:
        return int(self.mean.shape[0])

    @property
    def n_params(self) -> int:
        return int(self.components.shape[0])

    def instance(self, p: np.ndarray | None = None) -> np.ndarray:
        """The shape ``s0 + S p`` (n, 2) in reference-frame coordinates."""
        if p is None or self.n_params == 0:
            return self.mean.copy()
        p = np.asarray(p, dtype=np.float64)
        return self.mean + (p @ self.components).reshape(-1, 2)

    def project(self, shape: np.ndarray) -> np.ndarray:
        """Parameters ``p`` (m,) of a shape already in reference-frame coordinates."""
        return self.components @ (np.asarray(shape, dtype=np.float64) - self.mean).ravel()

    def fit(self, points: np.ndarray, iterations: int = 4) -> tuple[np.ndarray, np.ndarray]:
        """Pose and parameters of a shape in an image: ``points ≈ T(s0 + S p)``.

        Returns
        -------
        transform : (2, 3)
            Similarity from reference-frame to image coordinates.
        p : (m,)
        """
        points = np.asarray(points, dtype=np.float64)
        if points.shape != self.mean.shape:
            raise ValueError(f"points must be {self.mean.shape}, got {points.shape}")
        p = np.zeros(self.n_params)
        for _ in range(iterations):
            target = self.instance(p)
            to_frame = fit_similarity(points, target)
            p = self.project(apply_transform(to_frame, points))
        return fit_similarity(self.instance(p), points), p

    def clamp(self, p: np.ndarray, k: float = 3.0, ellipsoid: bool = False) -> np.ndarray:
        """Hold ``p`` within ``±k`` standard deviations of the training data.

        ``ellipsoid=False`` clips each parameter to its box; ``ellipsoid=True`` scales the whole
        deviation back onto the ellipsoid of Mahalanobis radius ``k`` when it lies outside.
        """
        return clamp_params(p, self.param_mean, self.param_std, k, ellipsoid)

    def similarity_basis(self) -> np.ndarray:
        """Orthonormal (2n, 4) basis of the similarity motions of the base shape."""
        return similarity_basis(self.mean)


def clamp_params(
    p: np.ndarray, mean: np.ndarray, std: np.ndarray, k: float, ellipsoid: bool = False
) -> np.ndarray:
    """Clamp parameters to ``mean ± k std`` (box) or to Mahalanobis radius ``k`` (ellipsoid)."""
    p = np.asarray(p, dtype=np.float64)
    if k <= 0:
        raise ValueError(f"k must be positive, got {k}")
    safe = np.where(std > 0, std, 1.0)
    if ellipsoid:
        z = (p - mean) / safe
        r = np.sqrt((z**2).sum(axis=-1, keepdims=True))
        scale = np.where(r > k, k / np.maximum(r, 1e-300), 1.0)
        return mean + z * scale * safe
    return np.clip(p, mean - k * std, mean + k * std)


def build_shape_model(
    aligned: np.ndarray,
    base: np.ndarray | None = None,
    variance: float = 0.98,
    n_components: int | None = None,
) -> ShapeModel:
    """PCA shape model from Procrustes-aligned shapes ``aligned`` (k, n, 2).

    ``base`` (n, 2) is the base shape ``s0`` (default: the mean). The similarity motions of the
    base are projected out of the data first, so that pose stays in the global transform and the
    components are pure deformation.
    """
    aligned = np.asarray(aligned, dtype=np.float64)
    k, n, _ = aligned.shape
    base = aligned.mean(axis=0) if base is None else np.asarray(base, dtype=np.float64)
    dev = (aligned - base).reshape(k, 2 * n)
    q = similarity_basis(base)
    dev = dev - (dev @ q) @ q.T
    components, eig, params = pca(dev, variance, n_components)
    return ShapeModel(
        mean=base,
        components=components,
        eigenvalues=eig,
        param_mean=params.mean(axis=0),
        param_std=params.std(axis=0, ddof=1) if k > 1 else np.zeros(len(eig)),
    )
