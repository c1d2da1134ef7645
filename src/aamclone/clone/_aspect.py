"""An open mouth in the driver's shape: its opening over its width (68-point models).

Between two people the mouth's displacements are the source's, scaled by the two mouths'
widths, from the target's own mouth at rest. Onto a face whose mouth at rest is wider than the
driver's, the driver's round "oh" opened as tall but stayed as wide as the target's rest: a
wide gape. lp_d6 (mouth 0.74 inter-ocular distances wide) onto lp_d0 (0.93): at her 20
widest-open mouths, opening over width 0.39 for her, 0.30 for the mapped shape (0.76 of hers),
and dlib read the clone the same.

So, as the mouth opens (MOUTH_ASPECT: from a mouth that hardly parts to one open wide), its
width goes over to the one that gives it the driver's opening over width at its own opening
where that is narrower (:class:`MouthAspect`): the lips draw in for the driver's "oh" (a
pucker), by at most a share of the mapped width. A mouth the driver opens flatter than the
mapped one keeps the mapped width: a smile's width is its person's own. (Spread to the
driver's flatter shape too, 4 of 16 held-out London people's clones, each driven by another's
smile, had their mouths further from their own real smiles, the median error over the neutral
photo's 0.95 -> 1.01; drawn in only, one of them 3.26 -> 1.15 and the others unchanged.) A
shut mouth stays as mapped.

Convention: shapes are iBUG 68 ``(68, 2)`` ``(x, y)`` in their model's reference frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..landmarks import mouth_opening_and_width

__all__ = ["MOUTH_ASPECT", "MouthAspect"]

#: The mapped mouth's opening (inner-lip gap, inter-ocular distances) from which its width
#: starts to go over to the driver's proportion, that at which it fully has, and the most
#: the width narrows, as a share of the mapped width. (cap13_edit2's talking mouth opens
#: 0.13 at most, lp_d6's "oh" 0.29, lp_d3's grin 0.09 with her teeth together.)
MOUTH_ASPECT = (0.08, 0.2, 0.25)
#: The mouth's points: outer and inner lips.
_MOUTH = np.arange(48, 68)


@dataclass(frozen=True)
class MouthAspect:
    """Give a mapped shape's open mouth the driver's opening over width.

    Attributes
    ----------
    source_mean : (68, 2)
        The source model's mean shape.
    source_components : (r, 136)
        Its shape components (the source's shape at parameters ``p`` is the mean plus
        ``p @ components``).
    reference_p : (r,)
        The source parameters the mapping's displacements are measured from.
    weight : float
        How far it applies (between two people 1; see ``_two_people_weight``).
    """

    source_mean: np.ndarray
    source_components: np.ndarray
    reference_p: np.ndarray
    weight: float

    @classmethod
    def of(cls, source_mean: np.ndarray, source_components: np.ndarray,
           reference_p: np.ndarray, weight: float) -> MouthAspect | None:
        """The aspect transfer of a source model (its mean ``(68, 2)``, components ``(r,
        136)``), displacements measured from ``reference_p`` ``(r,)``; None at weight 0."""
        if weight <= 0:
            return None
        mean = np.array(source_mean, dtype=np.float64)
        comps = np.array(source_components, dtype=np.float64)
        ref = np.array(reference_p, dtype=np.float64)
        for a in (mean, comps, ref):
            a.setflags(write=False)
        return cls(mean, comps, ref, float(weight))

    def _width_wanted(self, c_open: float, c_width: float, dp: np.ndarray) -> float:
        """The width (inter-ocular distances) a mapped mouth ``c_open`` open and ``c_width``
        wide takes, for source parameters ``reference_p + dp``: the mapped width where the
        mouth hardly parts, going over to the driver's opening over width (at the mapped
        opening) as it opens, where that is narrower."""
        lo, hi, most = MOUTH_ASPECT
        if not c_open > lo:
            return c_width  # (the source's shape is not needed)
        source = self.source_mean + ((self.reference_p + dp) @ self.source_components
                                     ).reshape(-1, 2)
        s_open, s_width = mouth_opening_and_width(source)
        share = min(max((c_open - lo) / (hi - lo), 0.0), 1.0) * self.weight
        if not (share > 0 and s_open > 0 and c_width > 0 and s_width > 0):
            return c_width
        want = min(max(c_open * s_width / s_open, (1 - most) * c_width), c_width)
        return c_width + share * (want - c_width)

    def apply(self, shape: np.ndarray, dp: np.ndarray) -> np.ndarray:
        """``shape`` (the mapped target shape ``(68, 2)``) with its mouth's points moved along
        the line of its corners, about their middle, to the width it takes
        (``_width_wanted``; a copy), or ``shape`` itself where that is its width."""
        shape = np.asarray(shape, dtype=np.float64)
        c_open, c_width = mouth_opening_and_width(shape)
        want = self._width_wanted(c_open, c_width, dp)
        if not (c_width > 0) or abs(want - c_width) < 1e-9:
            return shape
        out = np.array(shape, dtype=np.float64)
        left, right = out[48], out[54]
        centre = 0.5 * (left + right)
        along = (right - left) / max(float(np.linalg.norm(right - left)), 1e-9)
        d = out[_MOUTH] - centre
        t = d @ along
        out[_MOUTH] += ((want / c_width - 1.0) * t)[:, None] * along
        return out
