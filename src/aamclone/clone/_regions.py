"""Facial regions of the 68-point iBUG scheme used for per-region expression gain.

The regions are unions of :data:`aamclone.landmarks.IBUG68_REGIONS` (0-based: jaw 0-16,
brows 17-26, nose 27-35, eyes 36-47, outer lips 48-59, inner lips 60-67).
"""

from __future__ import annotations

import numpy as np

from ..landmarks import IBUG68_REGIONS, is_ibug68

_R = IBUG68_REGIONS

#: Gain region name -> vertex indices, for models of 68 points.
GAIN_REGIONS_68: dict[str, np.ndarray] = {
    "jaw": np.asarray(_R["jaw"]),
    "brows": np.concatenate([_R["right_brow"], _R["left_brow"]]),
    "nose": np.asarray(_R["nose"]),
    "eyes": np.concatenate([_R["right_eye"], _R["left_eye"]]),
    "mouth": np.concatenate([_R["outer_lips"], _R["inner_lips"]]),
}

#: The openings of a 68-point face (the mouth, each eye), vertex indices each.
OPENING_REGIONS_68: tuple[np.ndarray, ...] = (
    GAIN_REGIONS_68["mouth"], np.asarray(_R["right_eye"]), np.asarray(_R["left_eye"]))


def vertex_gains(n_points: int, gain: float, region_gains: dict[str, float] | None) -> np.ndarray:
    """Per-vertex gain ``(n,)``: the global ``gain`` times the gain of the vertex's region.

    Parameters
    ----------
    n_points : int
        Number of model points (region gains need 68).
    gain : float
        Global gain.
    region_gains : dict, optional
        Region name (a key of :data:`GAIN_REGIONS_68`) -> gain.

    Raises
    ------
    ValueError
        A region gain for a model that is not a 68-point one, or an unknown region name.
    """
    g = np.full(n_points, float(gain))
    if not region_gains:
        return g
    if not is_ibug68(n_points):
        raise ValueError(
            f"per-region gains need a 68-point (iBUG) model; this one has {n_points} points "
            "(use the global gain)"
        )
    for name, value in region_gains.items():
        if name not in GAIN_REGIONS_68:
            raise ValueError(
                f"unknown region {name!r} (known: {', '.join(sorted(GAIN_REGIONS_68))})"
            )
        g[GAIN_REGIONS_68[name]] *= float(value)
    return g
