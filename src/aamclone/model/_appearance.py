"""The appearance model of Eq. 2: ``A(x) = A0(x) + sum_i lambda_i A_i(x)`` on reference pixels.

An appearance vector holds the ``N`` reference-frame pixels (``frame.pixels`` order) times ``C``
channels, pixel-major: ``vector.reshape(N, C)``. Values are in 0..255.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._pca import pca
from ._shape import clamp_params


@dataclass(frozen=True, eq=False)
class AppearanceModel:
    """A PCA appearance model.

    Attributes
    ----------
    mean : (N * C,) float32
        The base appearance ``A0``.
    components : (l, N * C) float32
        Orthonormal rows ``A_i``.
    eigenvalues, param_mean, param_std : (l,)
        As in :class:`~aamclone.model.ShapeModel`.
    channels : int
        1 (grey) or 3 (RGB).
    """

    mean: np.ndarray
    components: np.ndarray
    eigenvalues: np.ndarray
    param_mean: np.ndarray
    param_std: np.ndarray
    channels: int

    @property
    def n_params(self) -> int:
        return int(self.components.shape[0])

    def instance(self, lam: np.ndarray | None = None) -> np.ndarray:
        """The appearance vector ``A0 + A lambda`` (N * C,) float32."""
        if lam is None or self.n_params == 0:
            return self.mean.copy()
        return self.mean + np.asarray(lam, dtype=np.float32) @ self.components

    def project(self, vector: np.ndarray) -> np.ndarray:
        """Parameters ``lambda`` (l,) of an appearance vector (N * C,) or (N, C)."""
        v = np.asarray(vector, dtype=np.float32).ravel()
        return (self.components @ (v - self.mean)).astype(np.float64)

    def clamp(self, lam: np.ndarray, k: float = 3.0, ellipsoid: bool = False) -> np.ndarray:
        """Hold ``lam`` within ``±k`` standard deviations of the training data."""
        return clamp_params(lam, self.param_mean, self.param_std, k, ellipsoid)


def build_appearance_model(
    vectors: np.ndarray,
    channels: int,
    base: np.ndarray | None = None,
    variance: float = 0.98,
    n_components: int | None = None,
) -> AppearanceModel:
    """PCA appearance model from shape-normalised appearance vectors ``vectors`` (k, N * C)."""
    vectors = np.asarray(vectors, dtype=np.float64)
    k = vectors.shape[0]
    base = vectors.mean(axis=0) if base is None else np.asarray(base, dtype=np.float64)
    components, eig, params = pca(vectors - base, variance, n_components)
    return AppearanceModel(
        mean=base.astype(np.float32),
        components=components.astype(np.float32),
        eigenvalues=eig,
        param_mean=params.mean(axis=0),
        param_std=params.std(axis=0, ddof=1) if k > 1 else np.zeros(len(eig)),
        channels=int(channels),
    )
