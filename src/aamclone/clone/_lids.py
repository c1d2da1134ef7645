"""Eyelids mapped from the driver's landmarks, in each eye's own proportions (68-point models).

A person's AAM keeps the few shape modes that explain most of its training shapes' variance:
head pose, jaw and mouth. An eye opens by a few pixels, and its modes are the first to go (lp_d6's
10 modes: her lids projected onto them follow dlib's with r 0.68), and the tracker's fit, held
only lightly to the landmarker around the eyes, closed her lids onto the iris where she opened
them wide (r 0.17). Mapped through Eq. 3 that gave lids that sank while the driver's eyes
widened: on a one-photo target a squint with a doubled upper lid.

So the lids are transferred on their own: where each pair of lid points meets (the middle of
their heights across the eye's corner line, in eye widths) moves as the driver's does, from the
target's mean; how far apart they are is the target's mean opening in the proportion of the
driver's, counted from the driver's shut eye (:attr:`LidTransfer.source_shut`: dlib reads a shut
eye as 0.08-0.16 eye widths open; just above it the eye is still shut, see SHUT_MARGIN), as far
as the eye closes (opening wider, and a still eye's jitter, go as the driver's change, in
proportion to the two eyes' ranges where the target's is the smaller), so that
the driver's blink shuts a wider eye too (the driver's change added to the target's mean left
lp_d3's and lp_d18's blinks a slit on London photos whose eyes are wider: eye-opening amplitude
0.59-0.90, 0.83-1.07 in proportion). It is held to what the target's eye can do (never crossed,
never opened wider than the target's widest training eye, or for one photo a little over the
photo's own). The two eyes shut together unless the driver's differ by more than its reading's
noise (EYES_APART): a wink is kept, a blink read a little unevenly is not made one. The corners,
and where along the eye each lid point sits, stay the mapped shape's.

Convention: points are iBUG 68 ``(68, 2)`` ``(x, y)``, y down; heights are positive downwards.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from ..landmarks import IBUG68_EYE_LIDS

__all__ = ["LID_POINTS", "LidTransfer", "lid_heights", "with_lid_heights"]

#: Per eye: (corner on the image's left, corner on its right, upper lid points, lower lid
#: points), from the landmarks' eye table; the upper and lower points are paired column by
#: column.
EYES_68 = tuple((left, right, tuple(a for a, _ in lids), tuple(b for _, b in lids))
                for left, right, lids in IBUG68_EYE_LIDS)
#: Every lid point, in the order of :func:`lid_heights`'s columns (per eye: upper, lower).
LID_POINTS = np.array([i for _, _, up, low in EYES_68 for i in (*up, *low)])
#: A one-photo target's eye opens at most this much wider than the photo's (its texture has no
#: more eye to show: beyond it the iris is stretched).
PHOTO_EYE_OPENING = 1.3
#: A video target's eye opens at most this much wider than its widest training eye.
VIDEO_EYE_OPENING = 1.1
#: The driver's eye counts as shut at its narrowest training eye, but at no more than this
#: share of its mean opening (a clip without a blink: its narrowest eye is a squint).
SHUT_AT_MOST = 0.5
#: ... and as shut up to the first of these shares of the way from there to its mean opening,
#: going over to the proportion at the second: the narrowest of a few training eyes reads lower
#: than the driver's blinks do (dlib reads a shut eye as 0.08-0.16 eye widths open), and
#: without it lp_d18's blinks (at 0.09-0.13 of that way) left London 135_03's eyes 15-20% open,
#: a slit with the iris and its catchlight in it. (Rescaling the whole way from 0.15 instead,
#: lp_d3's lids lowered looking down, at 0.2-0.5, closed further too: brows r on her 14 video
#: pairs, median, 0.56 -> 0.53.)
SHUT_MARGIN = (0.12, 0.3)
#: The two eyes close together where the driver's differ from each other by less
#: than the first of these (eye widths, each eye's change from its mean opening), apart in
#: full from the second: dlib reads two eyes that shut together up to 0.03 apart (lp_d3's 90
#: narrowest frames: median 0.014, 90th percentile 0.028, most 0.044), and closing in
#: proportion (SHUT_MARGIN's ramp) magnified that into one shut eye beside one a quarter open
#: on London 135_03 (0.02 and 0.17 eye widths, lp_d3's frame 59, her readings 0.151 and 0.180);
#: her winks differ by 0.05-0.09.
EYES_APART = (0.03, 0.06)


@njit(cache=True, nogil=True)
def across_eye_lines(p, points, corners, in_iods, move_to, out):
    """Heights across each eye's corner line: per eye ``e`` (``corners[e]`` its two corner
    points of ``p`` (68, 2), the image's left first), each of ``points[e]``'s signed distance
    from the line (positive downwards for an upright face), in the eye's width or, with
    ``in_iods``, in inter-ocular distances (between the eye centres), into ``out``; with
    ``move_to`` (as ``out``) non-empty, each of those points of ``p`` is moved across the line
    to its height there instead (in place), its place along the line kept. One compiled pass
    (in numpy, two dozen calls on arrays this small cost 25-40 us a frame and target)."""
    iod = 1.0
    if in_iods:
        cx, cy = 0.0, 0.0
        for i in range(36, 42):
            cx += p[i + 6, 0] - p[i, 0]
            cy += p[i + 6, 1] - p[i, 1]
        iod = max(np.sqrt(cx * cx + cy * cy) / 6.0, 1e-9)
    for e in range(points.shape[0]):
        a, b = corners[e, 0], corners[e, 1]
        dx, dy = p[b, 0] - p[a, 0], p[b, 1] - p[a, 1]
        w = max(np.sqrt(dx * dx + dy * dy), 1e-9)
        vx, vy = -dy / w, dx / w  # down for an upright face
        mx, my = 0.5 * (p[a, 0] + p[b, 0]), 0.5 * (p[a, 1] + p[b, 1])
        unit = iod if in_iods else w
        for k in range(points.shape[1]):
            i = points[e, k]
            now = (p[i, 0] - mx) * vx + (p[i, 1] - my) * vy
            if move_to.shape[0] == 0:
                out[e, k] = now / unit
            else:
                step = move_to[e, k] * unit - now
                p[i, 0] += step * vx
                p[i, 1] += step * vy


def heights_across(points: np.ndarray, index: np.ndarray, corners: np.ndarray,
                   in_iods: bool) -> np.ndarray:
    """:func:`across_eye_lines`' heights of ``points`` (68, 2) at ``index`` (2, k), per eye
    of ``corners`` (2, 2): ``(2, k)``."""
    out = np.empty(index.shape)
    across_eye_lines(np.ascontiguousarray(points, dtype=np.float64), index, corners, in_iods,
                     np.zeros((0, index.shape[1])), out)
    return out


def moved_across(points: np.ndarray, heights: np.ndarray, index: np.ndarray,
                 corners: np.ndarray, in_iods: bool) -> np.ndarray:
    """``points`` (a copy) with those at ``index`` moved across their eyes' corner lines to
    ``heights`` (as :func:`heights_across` gives them)."""
    p = np.array(points, dtype=np.float64)
    across_eye_lines(p, index, corners, in_iods, np.ascontiguousarray(heights, np.float64),
                     np.zeros((0, index.shape[1])))
    return p


#: Per eye, its lid points in :func:`lid_heights`'s column order, and its corners.
_LID_INDEX = np.array([(*up, *low) for _, _, up, low in EYES_68])
_EYE_CORNERS = np.array([(left, right) for left, right, _, _ in EYES_68])


def lid_heights(points: np.ndarray) -> np.ndarray:
    """Each lid point's signed distance from its eye's corner line, in eye widths.

    Returns
    -------
    (2, 4) float64
        Per eye (image left first): upper lid points, then lower (paired columns 0-2, 1-3).
    """
    return heights_across(points, _LID_INDEX, _EYE_CORNERS, False)


def with_lid_heights(points: np.ndarray, heights: np.ndarray) -> np.ndarray:
    """``points`` (a copy) with each lid point moved across its eye's corner line to
    ``heights`` (as :func:`lid_heights` gives them), its place along the eye kept."""
    return moved_across(points, heights, _LID_INDEX, _EYE_CORNERS, False)


def _openings(heights: np.ndarray) -> np.ndarray:
    """(2, 2) lower minus upper height per column pair."""
    return heights[:, 2:] - heights[:, :2]


@dataclass(frozen=True)
class LidTransfer:
    """The lids of one source -> target mapping (see the module docstring).

    Attributes
    ----------
    source_mean, target_mean : (2, 4)
        The lid heights of the two models' mean shapes (the target's as mapped: its base).
    max_opening : (2, 2)
        The widest each column pair of the target's lids may open.
    source_shut : (2, 2)
        Each column pair's opening at which the driver's eye counts as shut (see
        SHUT_AT_MOST).
    gains : (2, 4)
        The expression gain at each lid point (the mapping's gain and its eyes' region gain).
    weight : float
        How much of the transferred heights replace the mapped shape's (1 between two people).
    widening : float
        The share of the driver's widening (beyond its mean opening) that the target's lids
        take, one for every column pair: at most 1, less where the target's eye has less room
        above its rest than the driver's above its mean (see :meth:`of`).
    """

    source_mean: np.ndarray
    target_mean: np.ndarray
    max_opening: np.ndarray
    gains: np.ndarray
    weight: float
    source_shut: np.ndarray
    widening: float

    @classmethod
    def of(cls, source_mean: np.ndarray, target_mean: np.ndarray,
           target_shapes: np.ndarray | None, one_shot: bool, gains: np.ndarray,
           weight: float, source_shapes: np.ndarray | None = None) -> LidTransfer:
        """``source_mean``, ``target_mean`` (68, 2); ``target_shapes`` and ``source_shapes``
        (k, 68, 2) the two models' real training shapes (None: their means only); ``gains``
        (68,) per-vertex gains.

        Opening wider than its mean, the driver's eye goes up its own range (to its widest
        training eye); a video target's goes up its own in that proportion where that range,
        from the target's rest, is the smaller (never more than the driver's change: a driver
        whose eyes hardly move in its clip, vr2's 0.03 eye widths, would have its reading's
        noise scaled up). lp_d3's widest eyes, 0.39 eye widths (her mean 0.28, widest 0.42),
        the change added, opened lp_d9's from his portrait's 0.28 to 0.38 (his widest 0.36): a
        stare, white above both irises. A photo's range is not its person's (one eye's
        opening), and keeps the driver's change."""
        s_mean = lid_heights(source_mean)
        shut = SHUT_AT_MOST * _openings(s_mean)
        s_openings = None
        if source_shapes is not None and len(source_shapes):
            s_openings = np.array([_openings(lid_heights(s)) for s in source_shapes])
            shut = np.minimum(shut, np.maximum(s_openings.min(axis=0), 0.0))
        # One shut opening for all four column pairs: each one's narrowest training eye is a
        # single reading, up to 0.03 eye widths from the others' (lp_d3's: 0.111-0.140), and
        # closing in proportion near shut turned that into lids that sank unevenly (one eye's
        # inner half shut beside the other's outer half a third open).
        shut = np.full_like(shut, shut.mean())
        t_mean = lid_heights(target_mean)
        widest = _openings(t_mean)
        factor = PHOTO_EYE_OPENING if one_shot else VIDEO_EYE_OPENING
        if target_shapes is not None and len(target_shapes):
            widest = np.max([_openings(lid_heights(s)) for s in target_shapes], axis=0)
            widest = np.maximum(widest, _openings(t_mean))
        g = np.asarray(gains, dtype=np.float64)[LID_POINTS].reshape(2, 4)
        widening = 1.0
        if s_openings is not None and target_shapes is not None and len(target_shapes) \
                and not one_shot:
            # One share for all four column pairs, as the shut opening (each one's widest
            # training eye is a single reading: shares apart would widen the eyes unevenly).
            s_room = float(np.mean(s_openings.max(axis=0) - _openings(s_mean)))
            t_room = float(np.mean(np.maximum(widest - _openings(t_mean), 0.0)))
            widening = min(1.0, t_room / s_room) if s_room > 0 else 1.0
        return cls(s_mean, t_mean, widest * factor, g, float(weight), shut, widening)

    def heights(self, source_points: np.ndarray) -> np.ndarray:
        """The target's lid heights for the driver's landmarks ``source_points`` (68, 2)."""
        src = lid_heights(source_points)
        h = self.target_mean + self.gains * (src - self.source_mean)
        centre = 0.5 * (h[:, :2] + h[:, 2:])
        # Closing, the opening goes in proportion, from the driver's shut eye (and the margin
        # above it) to its mean, as far as the eye closes (a still eye's jitter is not scaled
        # up); opening wider, as the driver's change. The gains act on the change from the
        # target's mean.
        shut, t_open = self.source_shut, _openings(self.target_mean)
        s_open, s_mean = _openings(src), _openings(self.source_mean)
        span = np.maximum(s_mean - shut, 1e-6)
        ratio = together(np.maximum(s_open - shut, 0.0) / span, s_open - s_mean)
        lo, hi = SHUT_MARGIN
        ratio = ratio * np.clip((ratio - lo) / (hi - lo), 0.0, 1.0)
        closing = np.clip(1.0 - ratio, 0.0, 1.0)
        g = 0.5 * (self.gains[:, :2] + self.gains[:, 2:])
        wider = s_open - s_mean
        wider = np.where(wider > 0.0, self.widening * wider, wider)
        change = (1.0 - closing) * wider + closing * (ratio - 1.0) * t_open
        half = 0.5 * np.clip(t_open + g * change, 0.0, self.max_opening)
        return np.concatenate([centre - half, centre + half], axis=1)

    def apply(self, shape: np.ndarray, source_points: np.ndarray | None) -> np.ndarray:
        """The mapped ``shape`` (68, 2) with its lids from ``source_points`` (unchanged
        without them, or at weight 0)."""
        return transferred(shape, source_points, self.weight, self.heights, lid_heights,
                           with_lid_heights)


def together(ratio: np.ndarray, change: np.ndarray) -> np.ndarray:
    """How far open each of the driver's eyes is, ``ratio`` (2, 2) (per eye, its column
    pairs'), with the two eyes' difference (in their columns' mean) taken out where their
    ``change`` (2, 2) from their mean openings, in eye widths, differs by less than
    EYES_APART (a reading's noise, not a wink), in part up to its second value; each eye's
    own shape along it (its columns' difference) kept."""
    c, r = change.mean(axis=1), ratio.mean(axis=1)
    lo, hi = EYES_APART
    apart = np.clip((abs(c[0] - c[1]) - lo) / (hi - lo), 0.0, 1.0)
    return ratio - ((1.0 - apart) * (r - r.mean()))[:, None]


def transferred(shape: np.ndarray, source_points: np.ndarray | None, weight: float,
                heights, measure, move) -> np.ndarray:
    """``shape`` (68, 2) with the ``heights(source_points)`` a transfer wants, blended by
    ``weight`` with its own (``measure(shape)``), set by ``move(shape, heights)``; ``shape``
    itself without ``source_points`` (or with some not finite), or at weight 0."""
    if source_points is None or weight <= 0 or not np.all(np.isfinite(source_points)):
        return shape
    want = heights(source_points)
    if weight < 1:
        want = weight * want + (1 - weight) * measure(shape)
    return move(shape, want)
