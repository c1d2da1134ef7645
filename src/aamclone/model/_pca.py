"""PCA shared by the shape and appearance models."""

from __future__ import annotations

import numpy as np


def pca(
    deviations: np.ndarray, variance: float = 0.98, n_components: int | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Principal components of ``deviations`` (k, d): rows are samples minus the base vector.

    Keeps ``n_components`` components if given, else the fewest that explain ``variance`` of the
    total. Signs are fixed so that each component's largest-magnitude entry is positive
    (reproducible models; the mapping of Eq. 3 does not care about signs).

    Returns
    -------
    components : (m, d) orthonormal rows
    eigenvalues : (m,) variance along each component (second moment about the base, / (k - 1))
    params : (k, m) the training samples' coordinates along the components
    """
    k = deviations.shape[0]
    if k < 2:
        raise ValueError("PCA needs at least 2 samples")
    # Economy SVD on the small side (k << d for images).
    u, s, vt = np.linalg.svd(deviations, full_matrices=False)
    eig = s**2 / (k - 1)
    keep = eig > eig.max() * 1e-10 if eig.size and eig.max() > 0 else np.zeros_like(eig, bool)
    eig, vt = eig[keep], vt[keep]
    if n_components is None:
        if not 0 < variance <= 1:
            raise ValueError(f"variance must be in (0, 1], got {variance}")
        frac = np.cumsum(eig) / eig.sum() if eig.size else np.zeros(0)
        m = int(np.searchsorted(frac, variance - 1e-12) + 1) if eig.size else 0
    else:
        if n_components < 0:
            raise ValueError(f"n_components must be >= 0, got {n_components}")
        m = int(n_components)
    m = min(m, len(eig))
    vt = vt[:m]
    flip = np.sign(vt[np.arange(m), np.abs(vt).argmax(axis=1)])
    vt = vt * flip[:, None]
    return vt, eig[:m], deviations @ vt.T
