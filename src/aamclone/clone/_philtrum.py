"""The upper lip held below the nose in the target's own proportion (68-point models).

Between two people the mouth's displacements are the source's, scaled by the two mouths'
widths. A driver who lifts the upper lip as it opens the mouth (an "oh", a snarl) closes the
gap between its nose and its lip by a share of its own gap; onto a face whose gap is half as
tall, the same lift laid the lip against the nose: lp_d6 onto London 135_03 (a philtrum 0.13
inter-ocular distances tall against her 0.27), the mapped gap shrank to 0.055 IOD at her
widest-open mouths, the lip pressed under the nostrils, and dlib read the clone's upper lip
0.09 IOD lower than it was drawn.

So the gap is held to at least the target's own in the proportion the driver's has to its
reference's (:class:`PhiltrumHold`): where the mapped lip rises further, the mouth is moved
down by what is missing, and the chin with it, so that the mouth opens as wide (the jaw
drops a little further instead). A lip that rises no further than that, or comes down, is
left as mapped.

Convention: shapes are iBUG 68 ``(68, 2)`` ``(x, y)`` in their model's reference frame, y down
(upright faces: the gap is measured along y).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["NOSE_BASE", "UPPER_LIP_TOP", "PhiltrumHold", "philtrum_height"]

#: The nose's base (under the nostrils) and the top of the upper lip below it.
NOSE_BASE = (32, 33, 34)
UPPER_LIP_TOP = (50, 51, 52)

#: How far each point moves with the lip when the hold lowers it: the mouth wholly (its
#: corners half: they stay out at the cheeks), the chin and the jaw beside it less and less.
_FOLLOW = np.zeros(68)
_FOLLOW[48:68] = 1.0
_FOLLOW[[48, 54, 60, 64]] = 0.5
for _i, _w in {8: 1.0, 7: 0.8, 9: 0.8, 6: 0.5, 10: 0.5, 5: 0.25, 11: 0.25}.items():
    _FOLLOW[_i] = _w


def philtrum_height(points: np.ndarray) -> float:
    """The upper lip's top below the nose's base (mean y of :data:`UPPER_LIP_TOP` less that of
    :data:`NOSE_BASE`), in the units of ``points`` ((68, 2), upright)."""
    p = np.asarray(points, dtype=np.float64)
    return float(p[list(UPPER_LIP_TOP), 1].mean() - p[list(NOSE_BASE), 1].mean())


@dataclass(frozen=True)
class PhiltrumHold:
    """Hold a mapped shape's philtrum to the target's in the driver's proportion.

    Attributes
    ----------
    source_height : float
        The source's gap at its reference (the expression its displacements are measured
        from), in its frame's units.
    target_height : float
        The target's gap at its base, in its frame's units.
    source_rows : (r, 6) float64
        The y rows of the source's shape components at :data:`NOSE_BASE` and
        :data:`UPPER_LIP_TOP`: the source's gap from its parameters' change.
    weight : float
        How far the hold applies (between two people 1; see ``_two_people_weight``).
    """

    source_height: float
    target_height: float
    source_rows: np.ndarray
    weight: float

    @classmethod
    def of(cls, source_mean: np.ndarray, source_components: np.ndarray,
           reference_p: np.ndarray, target_base: np.ndarray,
           weight: float) -> PhiltrumHold | None:
        """The hold for a source model (its mean ``(68, 2)``, components ``(r, 136)``) measured
        from parameters ``reference_p`` ``(r,)``, onto a target whose base shape is
        ``target_base`` ``(68, 2)``; None where either gap is not positive or ``weight`` is 0."""
        comps = np.asarray(source_components, dtype=np.float64)
        ref = np.asarray(source_mean, dtype=np.float64) + (reference_p @ comps).reshape(-1, 2)
        s, t = philtrum_height(ref), philtrum_height(target_base)
        if weight <= 0 or not (s > 0 and t > 0):
            return None
        ys = 2 * np.array([*NOSE_BASE, *UPPER_LIP_TOP]) + 1
        rows = np.ascontiguousarray(comps[:, ys])
        rows.setflags(write=False)
        return cls(s, t, rows, float(weight))

    def source_gap(self, dp: np.ndarray) -> float:
        """The source's gap at parameters ``reference_p + dp``."""
        y = dp @ self.source_rows
        return self.source_height + float(y[3:].mean() - y[:3].mean())

    def apply(self, shape: np.ndarray, dp: np.ndarray) -> np.ndarray:
        """``shape`` (the mapped target shape ``(68, 2)``, for source parameters
        ``reference_p + dp``) with its mouth and chin lowered where its gap is under the
        target's in the source's proportion (a copy), else ``shape`` itself."""
        share = min(self.source_gap(dp) / self.source_height, 1.0)
        missing = (self.target_height * share - philtrum_height(shape)) * self.weight
        if not missing > 0:
            return shape
        out = np.array(shape, dtype=np.float64)
        out[:, 1] += missing * _FOLLOW
        return out
