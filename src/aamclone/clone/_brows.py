"""Brows mapped from the driver's landmarks, as the lids are (68-point models, two people).

Mapped through Eq. 3, a target's brows move only as far as its few shape modes carry them, and
those modes tie the brows to the head's pose and the mouth: lp_d3's brows (she frowns with a
squint, and raises them) came out of the mapping with r 0.74-0.77 against her own (brow height
over the eyes, dlib's on her frames; onto lp_d6, vr1, lp_d9, lp_d20), and her clones' brows,
read by dlib, followed hers with r 0.23-0.68 on her 14 video pairs (median 0.56). So, as the
lids (:mod:`._lids`), each brow point's height above its eye's corner line (in inter-ocular
distances) moves as the driver's does from its mean, from the target's (mapped) mean, with the
brows' gain; where along the eye each point sits stays the mapped shape's: mapped, her brows
then follow hers with r 0.98, and her clones' with median r 0.81 on the 14 video pairs and
0.92 on 30 London photos (0.70 before). The driver's heights are first held to its own
training shapes' range widened by BROW_MARGIN of that range on either side: a brow further
than that is the landmarker's miss (hair, glasses, a turned head), not an expression.

Convention: points are iBUG 68 ``(68, 2)`` ``(x, y)``, y down; heights are positive downwards
(a brow's are negative: above the eye).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..landmarks import IBUG68_EYE_LIDS, IBUG68_REGIONS
from ._lids import heights_across, moved_across, transferred

__all__ = ["BROW_POINTS", "BrowTransfer", "brow_heights", "with_brow_heights"]

#: Per brow: (its eye's corner on the image's left, on its right, the brow's points), the right
#: brow (17-21) over the right eye (36-41) first.
BROWS_68 = tuple((left, right, tuple(IBUG68_REGIONS[brow].tolist()))
                 for (left, right, _), brow in zip(IBUG68_EYE_LIDS, ("right_brow", "left_brow"),
                                                   strict=True))
#: Every brow point, in the order of :func:`brow_heights`'s columns.
BROW_POINTS = np.array([i for _, _, idx in BROWS_68 for i in idx])
_BROW_INDEX = BROW_POINTS.reshape(2, 5)
_CORNERS = np.array([(left, right) for left, right, _ in BROWS_68])
#: The driver's brow heights are held to its training shapes' range widened by this share of
#: the range on either side (see the module docstring).
BROW_MARGIN = 0.5


def brow_heights(points: np.ndarray) -> np.ndarray:
    """Each brow point's signed distance from its eye's corner line, in inter-ocular distances.

    Returns
    -------
    (2, 5) float64
        Per brow (the right brow, over the image's left eye, first), its points in order.
    """
    return heights_across(points, _BROW_INDEX, _CORNERS, True)


def with_brow_heights(points: np.ndarray, heights: np.ndarray) -> np.ndarray:
    """``points`` (a copy) with each brow point moved across its eye's corner line to
    ``heights`` (as :func:`brow_heights` gives them), its place along the eye kept."""
    return moved_across(points, heights, _BROW_INDEX, _CORNERS, True)


@dataclass(frozen=True)
class BrowTransfer:
    """The brows of one source -> target mapping (see the module docstring).

    Attributes
    ----------
    source_mean, target_mean : (2, 5)
        The brow heights of the two models' mean shapes (the target's as mapped: its base).
    source_range : (2, 2, 5)
        The lowest and highest heights the driver's brows are taken at (BROW_MARGIN).
    gains : (2, 5)
        The expression gain at each brow point (the mapping's gain and its brows' region gain).
    weight : float
        How much of the transferred heights replace the mapped shape's (1 between two people).
    """

    source_mean: np.ndarray
    target_mean: np.ndarray
    source_range: np.ndarray
    gains: np.ndarray
    weight: float

    @classmethod
    def of(cls, source_mean: np.ndarray, target_mean: np.ndarray, gains: np.ndarray,
           weight: float, source_shapes: np.ndarray | None = None) -> BrowTransfer:
        """``source_mean``, ``target_mean`` (68, 2); ``source_shapes`` (k, 68, 2) the source
        model's real training shapes (None: no hold); ``gains`` (68,) per-vertex gains."""
        s_mean = brow_heights(source_mean)
        if source_shapes is not None and len(source_shapes):
            seen = np.array([brow_heights(s) for s in source_shapes])
            lo, hi = np.minimum(seen.min(axis=0), s_mean), np.maximum(seen.max(axis=0), s_mean)
            span = hi - lo
            limits = np.stack([lo - BROW_MARGIN * span, hi + BROW_MARGIN * span])
        else:
            limits = np.stack([np.full((2, 5), -np.inf), np.full((2, 5), np.inf)])
        g = np.asarray(gains, dtype=np.float64)[BROW_POINTS].reshape(2, 5)
        return cls(s_mean, brow_heights(target_mean), limits, g, float(weight))

    def heights(self, source_points: np.ndarray) -> np.ndarray:
        """The target's brow heights for the driver's landmarks ``source_points`` (68, 2)."""
        # (minimum/maximum: np.clip costs several times as much on arrays this small)
        src = np.minimum(np.maximum(brow_heights(source_points), self.source_range[0]),
                         self.source_range[1])
        return self.target_mean + self.gains * (src - self.source_mean)

    def apply(self, shape: np.ndarray, source_points: np.ndarray | None) -> np.ndarray:
        """The mapped ``shape`` (68, 2) with its brows from ``source_points`` (unchanged
        without them, or at weight 0)."""
        return transferred(shape, source_points, self.weight, self.heights, brow_heights,
                           with_brow_heights)
