"""Choosing the real frames a clone's mouth, eyes and face are drawn from (no drawing here).

For each region (the mouth, each eye) the candidates are the base (row 0) and the target's
exemplars; :class:`ExemplarChoice` measures how far each is from the clone (shape, appearance,
where the eyes look, how far their lids would stretch), keeps one winner at a time with
hysteresis and smoothing over frames, and says how much of the driving frame's own mouth to
show. It also chooses, for one person, the real frame the whole face is drawn from
(:meth:`ExemplarChoice.choose_base`). :class:`~aamclone.render.RealTexture` draws what it
chooses; see its module for the reasons.

Convention: model shapes are ``(n, 2)`` float ``(x, y)`` in the model's reference-frame pixels;
candidates are shapes centred on their mean, flattened and over the inter-ocular distance.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..landmarks import eye_openings

#: Softness of the choice. A candidate's squared distance to the clone, per region, is its
#: shape distance (RMS point distance, inter-ocular distances) over SHAPE_SCALE plus its
#: appearance distance (RMS, grey levels) over APPEARANCE_SCALE, squared; one unit farther than
#: the nearest candidate gives weight exp(-1/2).
SHAPE_SCALE = 0.01
APPEARANCE_SCALE = 6.0
#: A region changes exemplar only when another candidate is nearer by this much (squared
#: distance units): no flicker between near-equals.
SWITCH_MARGIN = 2.0
#: Weights are smoothed over frames (exponentially, this much of the new frame's): a change
#: of mouth is a cross-fade over about three frames.
SMOOTHING = 0.6
#: ... but the eyes change at once: two eyes cross-faded show two irises where the gaze moved
#: (lp_d10's driven by her own second half were mid-fade in 32-40% of frames, doubled), and
#: real gaze moves in jumps. The clone's eyes change from frame to frame no more than the real
#: eyes do (95th percentile of the mean change in the eye boxes, lp_d10: 17.7 grey levels,
#: real 23.6; lp_d6: 16.4, real 18.6).
REGION_SMOOTHING = {"right_eye": 1.0, "left_eye": 1.0}
#: Regions chosen together, by their mean distance: both eyes come from one exemplar, since
#: gaze and lids move together (chosen apart, one eye looked ahead for two frames while the
#: other looked aside with the real ones: lp_d10, frames 303-304).
COUPLED = {"right_eye": "left_eye", "left_eye": "right_eye"}
#: When even the nearest exemplar's mouth is this far from the clone's (shape distance in
#: SHAPE_SCALE units), the inside of the mouth starts to come from the driving frame; beyond
#: the second value it comes from there alone.
SOURCE_MOUTH = (3.0, 6.0)
#: ... and also when the clone's mouth opens wider than the mouth drawn (the openings of the
#: chosen exemplars, by their weights) by the first value (inner-lip gap in IODs), fully from
#: the second: a half-open mouth stretched open shows no more teeth, only taller lips
#: (lp_d19's broad smiles, 0.18 IOD open, were rendered 0.11 open, by dlib, from his widest
#: exemplar, 0.14).
OPEN_DEFICIT = (0.01, 0.04)
#: The eyes' distance also counts where they look: the driving face's horizontal iris
#: positions (:func:`~aamclone.landmarks.iris_positions`, eye widths) against each
#: candidate's, less GAZE_TOLERANCE (about the estimate's noise from frame to frame), over
#: GAZE_SCALE, squared. Landmarks do not show gaze, and the appearance model, a PCA of the
#: whole face, shows little of it (self-reenactment, gaze correlation with the real frames:
#: franck 0.15 -> 0.86, lp_d3 0.24 -> 0.88, lp_d6 0.51 -> 0.82). The vertical position is
#: left out: it moves with the lids, which the shape distance already weighs (with it, eye
#: opening followed less: lp_d18 r 0.78 -> 0.61). A candidate whose iris is not found (lids
#: narrowed onto it) counts as GAZE_MISSING eye widths away (0.04 let franck's narrow-eyed
#: exemplars in whatever the gaze: his clones' gaze r 0.93 -> 0.36). The gaze costs some of
#: the lids' say: cross-person, eye-opening r fell (median 0.77 -> 0.67) as the gaze r rose
#: (0.36 -> 0.76). Capping the term at 9 units traded back (lp_d10's five pairs: eye-opening
#: r 0.66 -> 0.73, gaze r 0.90 -> 0.71): a clone that looks elsewhere is the worse miss.
GAZE_SCALE = 0.02
GAZE_TOLERANCE = 0.01
GAZE_MISSING = 0.1
#: An eye is drawn from a candidate whose lids are open about as far as the clone's: one
#: opened or shut by more than EYE_STRETCH (lid gap over eye width; about 0.3 open, under 0.1
#: shut) costs ((difference - EYE_STRETCH) / EYE_STRETCH_SCALE) squared. Without it, between two
#: people the appearance term chose vr5's blink (opening 0.20) for every frame of
#: cap13_edit2's open eyes (0.33): warped open, its shut lids smeared into a dark blur with no
#: iris behind her glasses.
EYE_STRETCH = 0.05
EYE_STRETCH_SCALE = 0.01


#: With :attr:`RealTexture.base_choice` (one person: the target is the driver), the face
#: itself, not only its mouth and eyes, comes from the target's real frame (the portrait or an
#: exemplar) whose whole shape is nearest the clone's: the cheeks and folds of a smile, the
#: foreshortening of a turned head. It changes only when another frame is nearer by BASE_MARGIN
#: (squared distance units, as SWITCH_MARGIN), cross-faded over about five frames
#: (BASE_SMOOTHING); a change at once was a pop, the face changing 2.6 times as much as between
#: other frames (lp_d19). Only frames at least BASE_SHARPNESS as sharp as the portrait in the
#: face (Laplacian variance, less the mouth and eyes) take part: lp_d9's soft frames closed more
#: of its gap but left its clone 0.62 as sharp as the real frames.
BASE_MARGIN = 20.0
BASE_SMOOTHING = 0.45
BASE_SHARPNESS = 0.9

@njit(cache=True, nogil=True, inline="always")
def _mean_of(points, idx):
    """The mean ``(x, y)`` of ``points[idx]``."""
    mx, my = 0.0, 0.0
    for i in range(idx.shape[0]):
        mx += points[idx[i], 0]
        my += points[idx[i], 1]
    return mx / idx.shape[0], my / idx.shape[0]


@njit(cache=True, nogil=True)
def _candidate_d2(candidates, sel, shape, unit, norms, cross, gram, lam, n_app, out):
    """Squared distances ``out`` (K + 1,) of the clone to a region's candidates: the shape
    part, the mean squared distance in SHAPE_SCALE units of ``shape[sel]`` centred and over
    ``unit`` to the ``(K + 1, 2 m)`` ``candidates`` (made by :func:`_centred`), plus, if
    ``n_app`` > 0, the appearance part of :meth:`RealTexture.distances` (``norms - 2 cross lam
    + lam gram lam`` over ``n_app`` values). One compiled pass, in place of a dozen small
    numpy calls a region and frame."""
    m = sel.shape[0]
    mx, my = _mean_of(shape, sel)
    shape_norm = m * SHAPE_SCALE * SHAPE_SCALE
    for k in range(candidates.shape[0]):
        acc = 0.0
        for i in range(m):
            dx = candidates[k, 2 * i] - (shape[sel[i], 0] - mx) / unit
            dy = candidates[k, 2 * i + 1] - (shape[sel[i], 1] - my) / unit
            acc += dx * dx + dy * dy
        out[k] = acc / shape_norm
    if n_app > 0:
        n_lam = lam.shape[0]
        quad = 0.0
        for a in range(n_lam):
            row = 0.0
            for b in range(n_lam):
                row += gram[a, b] * lam[b]
            quad += lam[a] * row
        app_norm = n_app * APPEARANCE_SCALE * APPEARANCE_SCALE
        for k in range(candidates.shape[0]):
            dot = 0.0
            for a in range(n_lam):
                dot += cross[k, a] * lam[a]
            out[k] += max(norms[k] - 2.0 * dot + quad, 0.0) / app_norm


@njit(cache=True, nogil=True)
def _smoothed_choice(d2, winner, previous, weights, smoothing, margin):
    """The winner of the candidates at squared distances ``d2`` (hysteresis: the current
    ``winner``, -1 for none, stays unless another is nearer by ``margin``), and into
    ``weights`` the one-hot choice smoothed with ``previous`` (empty: none; ``smoothing`` of
    the new frame's), weights under 0.06 dropped, normalised. Returns the winner."""
    best = 0
    for k in range(1, d2.shape[0]):
        if d2[k] < d2[best]:
            best = k
    if winner >= 0 and d2[winner] <= d2[best] + margin:
        best = winner
    total = 0.0
    for k in range(d2.shape[0]):
        w = 1.0 if k == best else 0.0
        if previous.shape[0] > 0:
            w = smoothing * w + (1.0 - smoothing) * previous[k]
        if w < 0.06:
            w = 0.0
        weights[k] = w
        total += w
    for k in range(d2.shape[0]):
        weights[k] /= total
    return best


def _centred(shapes: np.ndarray, unit: float) -> np.ndarray:
    """Shapes ``(K, m, 2)`` centred on their mean and flattened, in IODs: ``(K, 2 m)``."""
    return (shapes - shapes.mean(axis=1, keepdims=True)).reshape(len(shapes), -1) / unit


#: No appearance part for _candidate_d2 (norms, cross, gram, n, lam); no previous weights.
_NO_APP = (np.zeros(0), np.zeros((0, 0)), np.zeros((0, 0)), 0, np.zeros(0))
_NO_WEIGHTS = np.zeros(0)
#: choose_base's answer without a choice: the portrait, whole.
_PORTRAIT = (np.zeros(1, dtype=np.int64), np.ones(1))


#: The regions that are eyes, and which row of :func:`~aamclone.landmarks.iris_positions` each
#: is.
_EYE_REGIONS = {"right_eye": 0, "left_eye": 1}


def sharp_enough(sharpness: np.ndarray) -> np.ndarray:
    """(K + 1,) bool: which bases, of ``sharpness`` (K + 1,) (the portrait first), are sharp
    enough to be chosen (BASE_SHARPNESS of the portrait's)."""
    return sharpness >= BASE_SHARPNESS * sharpness[0]


def appearance_parts(values: np.ndarray, mean: np.ndarray, components: np.ndarray,
                     index: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """A region's appearance part of :meth:`ExemplarChoice.distances`: the candidates' real
    ``values`` (K + 1, len(index)) at ``index`` of the appearance vectors, against the basis
    ``mean`` (N * 3,) and ``components`` (l, N * 3), as their squared norms about the mean, their
    products with the components, the components' Gram matrix and the number of values."""
    # |c - (m + lam A)|^2 = |c - m|^2 - 2 lam . (c - m) A^T + lam A A^T lam over
    # the region's pixels: per frame O(K l + l^2) instead of O((K + l) pixels).
    a = components[:, index]
    centred = values.astype(np.float64) - mean[index]
    return (np.ascontiguousarray((centred**2).sum(axis=1)),
            np.ascontiguousarray(centred @ a.T), np.ascontiguousarray(a @ a.T), len(index))


@dataclass
class RegionCandidates:
    """One region's candidates and its choice over frames.

    Attributes
    ----------
    name : str
        The region (``"mouth"``, ``"right_eye"``, ``"left_eye"`` or another).
    choose : (m,) int
        The landmarks that choose the exemplar.
    candidates : (K + 1, 2 m)
        The candidates' shapes there, centred and over the IOD (row 0: the base).
    weights : (K + 1,), optional
        The last frame's smoothed weights.
    winner : int, optional
        The candidate the weights move towards.
    """

    name: str
    choose: np.ndarray
    candidates: np.ndarray
    weights: np.ndarray | None = None
    winner: int | None = None


class ExemplarChoice:
    """Which candidates a clone's regions, and its face, are drawn from; state over frames.

    Parameters
    ----------
    regions : sequence of RegionCandidates
        The regions, each with its candidates (the base first); their ``weights`` and
        ``winner`` are updated by :meth:`choose`.
    unit : float
        Model-frame pixels per inter-ocular distance.
    base_shapes : (K + 1, 2 n), optional
        The bases' whole shapes, centred and over ``unit`` (the portrait first), for
        :meth:`choose_base`.
    irises : (K + 1, 2, 2), optional
        Where the candidates' eyes look (NaN: not found), for :meth:`add_gaze`.
    eye_openings : (K + 1, 2), optional
        The candidates' eye openings, for :meth:`add_eye_stretch`.
    mouth : (landmarks, candidates), optional
        The mouths that the clone's is compared with (centred, as ``regions``' candidates), and
    openings : (K + 1,), optional
        their openings, for :meth:`update_source_mouth`.
    """

    def __init__(self, regions: Sequence[RegionCandidates], unit: float,
                 base_shapes: np.ndarray | None = None, irises: np.ndarray | None = None,
                 eye_openings: np.ndarray | None = None,
                 mouth: tuple[np.ndarray, np.ndarray] | None = None,
                 openings: np.ndarray | None = None) -> None:
        self.regions = list(regions)
        self.unit = unit
        self.base_shapes = np.zeros((0, 0)) if base_shapes is None else base_shapes
        self.irises = np.zeros((0, 2, 2)) if irises is None else irises
        self.eye_openings = eye_openings
        self.mouth = mouth
        self.openings = openings
        names = [r.name for r in self.regions]
        self.partner = [names.index(COUPLED[r.name]) if COUPLED.get(r.name) in names else None
                        for r in self.regions]
        self.eye_of = [_EYE_REGIONS.get(r.name) for r in self.regions]
        #: Per region, :func:`appearance_parts` (empty: choose by shape alone).
        self.app_parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, int]] = []
        self.base_winner: int | None = None
        self.base_weights: np.ndarray | None = None
        self.source_mouth: float | None = None  # weight of the driving frame's inner mouth

    @property
    def uses_gaze(self) -> bool:
        """Whether the driving face's irises choose anything (there are eye regions)."""
        return any(e is not None for e in self.eye_of)

    def reset(self) -> None:
        """Forget the smoothing over frames (an unrelated stream of frames follows)."""
        for r in self.regions:
            r.weights = None
            r.winner = None
        self.source_mouth = None
        self.base_winner = self.base_weights = None

    def copy(self, regions: Sequence[RegionCandidates]) -> ExemplarChoice:
        """The same candidates with their own, fresh state, over ``regions`` (copies of these
        regions' candidates)."""
        other = object.__new__(ExemplarChoice)
        other.__dict__.update(self.__dict__)
        other.regions = list(regions)
        other.source_mouth = None
        other.base_winner = other.base_weights = None
        return other

    def d2(self, candidates: np.ndarray, sel: np.ndarray, shape: np.ndarray,
           *appearance) -> np.ndarray:
        """:func:`_candidate_d2` of ``shape`` (n, 2) to ``candidates``, with the appearance
        part ``(norms, cross, gram, n, lam)`` if given."""
        norms, cross, gram, n, lam = appearance or _NO_APP
        out = np.empty(len(candidates))
        _candidate_d2(candidates, sel, np.ascontiguousarray(shape, dtype=np.float64),
                      self.unit, norms, cross, gram, lam, n, out)
        return out

    def distances(self, k: int, shape: np.ndarray, lam: np.ndarray | None) -> np.ndarray:
        """Squared distances (K + 1,) of region ``k``'s candidates (base first) to the clone."""
        r = self.regions[k]
        if lam is None or not self.app_parts:
            return self.d2(r.candidates, r.choose, shape)
        norms, cross, gram, n = self.app_parts[k]
        return self.d2(r.candidates, r.choose, shape, norms, cross, gram, n,
                       np.ascontiguousarray(lam, dtype=np.float64))

    def region_distances(self, shape: np.ndarray, lam: np.ndarray | None,
                         gaze: np.ndarray | None = None) -> list[np.ndarray]:
        """Every region's :meth:`distances`, with where the driving eyes look (``gaze``, as
        :func:`~aamclone.landmarks.iris_positions` gives it, if given) and the stretch of
        the candidates' lids added to the eyes'."""
        d2 = [self.distances(k, shape, lam) for k in range(len(self.regions))]
        if gaze is not None:
            self.add_gaze(d2, gaze)
        if self.eye_openings is not None:
            self.add_eye_stretch(d2, shape)
        return d2

    def add_gaze(self, d2: list[np.ndarray], irises: np.ndarray) -> None:
        """Add to each eye region's distances ``d2`` how far its candidates' irises are from
        the driving face's ``irises`` (2, 2) (GAZE_SCALE)."""
        for k, eye in enumerate(self.eye_of):
            if eye is None or not np.isfinite(irises[eye, 0]):
                continue  # a closed eye: its lids say enough
            off = np.abs(self.irises[:, eye, 0] - irises[eye, 0])
            off = np.where(np.isfinite(off), np.maximum(off - GAZE_TOLERANCE, 0.0),
                           GAZE_MISSING)
            d2[k] += (off / GAZE_SCALE) ** 2

    def add_eye_stretch(self, d2: list[np.ndarray], shape: np.ndarray) -> None:
        """Add to each eye region's distances ``d2`` the cost of stretching its candidates'
        lids to the clone's ``shape`` (see EYE_STRETCH)."""
        clone = eye_openings(shape)
        for k, eye in enumerate(self.eye_of):
            if eye is None:
                continue
            off = np.abs(self.eye_openings[:, eye] - clone[eye]) - EYE_STRETCH
            d2[k] += (np.maximum(off, 0.0) / EYE_STRETCH_SCALE) ** 2

    def choose(self, k: int, d2: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, float]:
        """Exemplar indices and weights for region ``k``, and the base's weight (smoothed),
        given every region's :meth:`distances` ``d2`` (coupled regions use their mean).

        One winner at a time (a blend of two different eyes or mouths is a blurred ghost):
        the nearest candidate, but the current one is kept unless another is clearly nearer
        (hysteresis, SWITCH_MARGIN); the smoothing over frames (REGION_SMOOTHING) turns a
        change of mouth into a short cross-fade.
        """
        r = self.regions[k]
        partner = self.partner[k]
        # (Coupled, both regions make the same choice, frame by frame.)
        d = d2[k] if partner is None else 0.5 * (d2[k] + d2[partner])
        w = np.empty(len(d))
        r.winner = int(_smoothed_choice(d, -1 if r.winner is None else r.winner,
                                        _NO_WEIGHTS if r.weights is None else r.weights, w,
                                        REGION_SMOOTHING.get(r.name, SMOOTHING),
                                        SWITCH_MARGIN))
        r.weights = w
        nz = np.flatnonzero(w[1:])
        return nz, w[1:][nz], float(w[0])

    def choose_base(self, shape: np.ndarray, sharp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The bases the face is drawn from, as indices (0 the portrait) and weights (summing
        to 1), for a clone of ``shape`` (n, 2), among those ``sharp`` (K + 1,) bool (see
        BASE_MARGIN). Updates the smoothing."""
        d2 = self.d2(self.base_shapes, np.arange(self.base_shapes.shape[1] // 2), shape)
        d2[~sharp] = np.inf
        w = np.empty(len(d2))
        self.base_winner = int(_smoothed_choice(
            d2, -1 if self.base_winner is None else self.base_winner,
            _NO_WEIGHTS if self.base_weights is None else self.base_weights, w,
            BASE_SMOOTHING, BASE_MARGIN))
        self.base_weights = w
        nz = np.flatnonzero(w)
        return nz, w[nz]

    def update_source_mouth(self, shape: np.ndarray, opening: float) -> float:
        """The driving mouth's weight (smoothed over frames) for the clone's ``shape``, whose
        mouth opens ``opening`` (:func:`~aamclone.landmarks.mouth_opening`): how far its mouth
        is from the nearest of the base's and the exemplars' (SOURCE_MOUTH), or how much wider
        it opens than the mouth drawn (the mouth region's weights of the candidates' openings;
        OPEN_DEFICIT), whichever asks more. Returns it."""
        # The mouth drawn: the base's, or the mouth region's choice (smoothed weights).
        mouth = next((r.weights for r in self.regions if r.name == "mouth"), None)
        drawn = float(self.openings[0] if mouth is None else mouth @ self.openings)
        idx, cand = self.mouth
        d2 = self.d2(cand, idx, shape)
        lo, hi = SOURCE_MOUTH
        # (min/max: np.clip on a scalar costs 40 us)
        target = min(max((float(d2.min()) ** 0.5 - lo) / (hi - lo), 0.0), 1.0)
        lo, hi = OPEN_DEFICIT
        deficit = opening - drawn
        target = max(target, min(max((deficit - lo) / (hi - lo), 0.0), 1.0))
        prev = self.source_mouth
        self.source_mouth = target if prev is None else (
            SMOOTHING * target + (1 - SMOOTHING) * prev)
        return self.source_mouth
