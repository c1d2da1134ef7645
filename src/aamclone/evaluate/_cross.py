"""Cross-person evaluation: a matrix of sources cloned onto targets, measured on the rendered
frames (``aamclone evaluate --matrix``).

Each source is tracked once and cloned onto all its targets; every ``every``-th frame of the
first ``max_frames`` is measured with the landmarker run *with its detector on every frame*
(a box carried over from the last frame misplaces the points on a moving head), the source's
frame and each clone's alike. Per pair:

- per expression feature (:data:`~aamclone.evaluate.FEATURES` and gaze), the correlation with the
  source over time and the amplitude ratio (:func:`~aamclone.evaluate.evaluate_clone`);
- the *mouth shape*: mouth opening over mouth width at the source's ``shape_frames`` widest-open
  frames, the clone's mean over the source's (1: the driver's round "oh" stays round; under 1:
  stretched into a wide gape); and the same of the shapes the mapping asked for (the *mesh
  shape*, 68-point models): where it is near 1 and the clone's is not, the shape was lost
  between the mesh and what the landmarker reads on the rendered frame;
- identity and sharpness against the target's real frames;
- flicker: the clone's mean absolute second difference over time inside its face, over the
  source video's inside the source's face (1: as steady as the driving video);
- the source's own *retest* correlation per feature (:func:`source_retest`): the landmarks
  read twice on the same source frames, in the detector's box and in the box drawn from the
  first reading's points. A feature the source hardly moves is mostly the landmarker's noise
  (lp_d6's eyes over her first 150 frames, no blink among them: retest r 0.33), and no clone,
  however faithful, correlates with noise above that: the table marks such a correlation ``~``
  (not measurable in this window) instead of ``!``.

And per target, a sheet at full size: the source's most expressive frames (widest mouth, widest
eyes, brows up, looking down, turned) beside the clone.

Convention: images are RGB uint8 ``(H, W, 3)``; landmarks are iBUG 68 ``(68, 2)`` ``(x, y)``
pixels.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..landmarks import iris_positions, is_ibug68, mouth_opening_and_width
from ._evaluate import (
    FEATURES,
    GAZE,
    CloneEvaluation,
    FaceMemo,
    evaluate_clone,
    face_features,
)
from ._reenact import _grey, face_mask, second_difference

__all__ = [
    "PairEvaluation",
    "SHEET_EXPRESSIONS",
    "clone_frames",
    "evaluate_pair",
    "expressive_frames",
    "format_matrix",
    "matrix_sheet",
    "mouth_shape",
    "source_retest",
]

#: Expressions a sheet shows, in its order (see :func:`expressive_frames` for how each is
#: scored).
SHEET_EXPRESSIONS = ("widest mouth", "widest eyes", "brows up", "looking down", "turned")


def mouth_shape(features: np.ndarray, widest: int = 20,
                order: np.ndarray | None = None) -> tuple[float, np.ndarray]:
    """Mean mouth opening over mouth width at the widest-open frames.

    Parameters
    ----------
    features : (T, 4)
        Per-frame :data:`~aamclone.evaluate.FEATURES` (NaN rows where no face); only the
        first two columns (mouth opening and width) are read.
    widest : int
        How many of the widest-open frames count.
    order : (T,) int, optional
        Frame indices to use in this order instead of this series' own widest-open frames
        (the clone is measured at the *source's* widest-open frames).

    Returns
    -------
    ratio : float
        NaN if none of the frames has a face.
    frames : (k,) int
        The frames used.
    """
    f = np.asarray(features, dtype=np.float64)
    if order is None:
        opening = np.where(np.isfinite(f[:, 0]), f[:, 0], -np.inf)
        order = np.argsort(-opening, kind="stable")[:widest]
        order = order[np.isfinite(opening[order])]
    order = np.asarray(order, dtype=int)
    if len(order) == 0:
        return float("nan"), order
    r = f[order, 0] / f[order, 1]
    r = r[np.isfinite(r)]
    return (float(r.mean()) if r.size else float("nan")), order


def head_yaw(points: np.ndarray) -> float:
    """How far the head is turned: the nose tip's offset from the middle of the jaw's ends,
    over the jaw's width (0 frontal, about +-0.25 at a half profile; sign: to the image's
    right)."""
    p = np.asarray(points, dtype=np.float64)
    mid = 0.5 * (p[0] + p[16])
    width = float(np.hypot(*(p[16] - p[0])))
    return float((p[30, 0] - mid[0]) / width) if width > 0 else float("nan")


def expressive_frames(features: np.ndarray, gaze_down: np.ndarray, yaw: np.ndarray
                      ) -> list[tuple[str, int]]:
    """The frame that shows each of :data:`SHEET_EXPRESSIONS` most, as ``(label, index)``
    (an expression whose measure is missing on every frame is left out; a frame may serve
    twice).

    ``features`` (T, 4) :data:`~aamclone.evaluate.FEATURES`; ``gaze_down`` (T,) the irises'
    vertical position (eye widths, down positive); ``yaw`` (T,) :func:`head_yaw`.
    """
    f = np.asarray(features, dtype=np.float64)
    scores = (f[:, 0], f[:, 2], f[:, 3], np.asarray(gaze_down, dtype=np.float64),
              np.abs(np.asarray(yaw, dtype=np.float64)))
    out = []
    for label, s in zip(SHEET_EXPRESSIONS, scores, strict=True):
        if np.isfinite(s).any():
            out.append((label, int(np.nanargmax(s))))
    return out


@dataclass
class PairEvaluation:
    """One source onto one target (see the module docstring).

    Attributes
    ----------
    source, target : str
        Names.
    kind : str
        What the target was made from: ``"video"``, ``"photos"`` (a folder), ``"photo"``
        (one-shot) or ``"model"``.
    evaluation : CloneEvaluation
        Features, identity and sharpness.
    mouth_shape_source, mouth_shape_clone : float
        Opening over width at the source's widest-open frames.
    flicker_source, flicker_clone : float
        Mean absolute second difference of grey levels inside the face.
    frames : list of int
        The video frame of each evaluated frame.
    source_retest : dict
        Per feature, :func:`source_retest` of the source's frames (empty: not measured).
    mouth_shape_mapped : float
        Opening over width of the mapped shapes (the mesh drawn) at the source's widest-open
        frames (NaN: not recorded, or not a 68-point model).
    """

    source: str
    target: str
    kind: str
    evaluation: CloneEvaluation
    mouth_shape_source: float
    mouth_shape_clone: float
    flicker_source: float
    flicker_clone: float
    frames: list[int] = field(default_factory=list)
    source_retest: dict[str, float] = field(default_factory=dict)
    mouth_shape_mapped: float = float("nan")

    @property
    def mouth_shape_ratio(self) -> float:
        """Clone's mouth shape over the source's (1: the same shape)."""
        s, c = self.mouth_shape_source, self.mouth_shape_clone
        return c / s if s > 0 and math.isfinite(c) else float("nan")

    @property
    def mouth_shape_mapped_ratio(self) -> float:
        """The mapped shapes' mouth shape over the source's."""
        s, m = self.mouth_shape_source, self.mouth_shape_mapped
        return m / s if s > 0 and math.isfinite(m) else float("nan")

    @property
    def flicker_ratio(self) -> float:
        """Clone's flicker over the source video's (1: as steady as the driving video)."""
        s, c = self.flicker_source, self.flicker_clone
        return c / s if s > 0 and math.isfinite(c) else float("nan")

    def as_dict(self) -> dict:
        """JSON-friendly numbers."""
        return {"source": self.source, "target": self.target, "kind": self.kind,
                "mouth_shape_source": self.mouth_shape_source,
                "mouth_shape_clone": self.mouth_shape_clone,
                "mouth_shape_ratio": self.mouth_shape_ratio,
                "mouth_shape_mapped": self.mouth_shape_mapped,
                "mouth_shape_mapped_ratio": self.mouth_shape_mapped_ratio,
                "flicker_source": self.flicker_source, "flicker_clone": self.flicker_clone,
                "flicker_ratio": self.flicker_ratio, "frames": list(self.frames),
                "source_retest": dict(self.source_retest), **self.evaluation.as_dict()}


@dataclass
class ClonedFrames:
    """What :func:`clone_frames` kept: the evaluated source frames, each target's clones of
    them, and grey neighbours (frame before and after) of both, for the flicker."""

    indices: list[int]
    source: list[np.ndarray]
    clones: list[list[np.ndarray]]  # [target][k]
    #: Each target's mapped shape at each kept frame ([target][k], None where not rendered).
    mapped: list[list[np.ndarray | None]]
    source_around: list[tuple[np.ndarray | None, np.ndarray | None]]
    clones_around: list[list[tuple[np.ndarray | None, np.ndarray | None]]]
    counts: dict
    #: The driving frames' flicker, measured by the first :func:`evaluate_pair` (the same for
    #: every target).
    source_flicker: float | None = None
    #: The driving frames' :func:`source_retest`, measured by the first :func:`evaluate_pair`.
    source_retest: dict[str, float] | None = None


def clone_frames(frames, tracker, session, n_targets: int, max_frames: int, every: int,
                 on_frame: Callable[[str], None] | None = None) -> ClonedFrames:
    """Run ``session`` (a :class:`~aamclone.session.CloneSession` driven by ``tracker``, a
    :class:`~aamclone.fit.ReplayTracker`) over the first ``max_frames`` of ``frames`` and keep
    every ``every``-th frame with its neighbours."""
    from ..fit import LOST, TrackStatus

    keep: list[int] = []
    src: list[np.ndarray] = []
    clones: list[list[np.ndarray]] = [[] for _ in range(n_targets)]
    mapped: list[list[np.ndarray | None]] = [[] for _ in range(n_targets)]
    greys: dict[int, tuple[np.ndarray, list[np.ndarray]]] = {}
    counts = TrackStatus.counts()
    for n, frame in enumerate(frames):
        if n >= max_frames:
            break
        tracker.result = tracker.tracker.track(frame.image, frame.time_s)
        counts[tracker.result.status] += 1
        outputs = session.process(frame.image, frame.time_s).outputs
        if n % every == 0:
            keep.append(n)
            src.append(np.array(frame.image))
            for k, o in enumerate(outputs):
                clones[k].append(o.copy())  # sessions reuse their buffers
                shape = session.targets[k].shape if tracker.result.status != LOST else None
                mapped[k].append(None if shape is None else np.array(shape))
        if (n - 1) % every == 0 or (n + 1) % every == 0:  # beside a kept frame
            greys[n] = (_grey(frame.image), [_grey(o) for o in outputs])
        if on_frame is not None:
            on_frame(tracker.result.status)
    src_around = [((greys[i - 1][0] if i - 1 in greys else None),
                   (greys[i + 1][0] if i + 1 in greys else None)) for i in keep]
    cln_around = [[((greys[i - 1][1][k] if i - 1 in greys else None),
                    (greys[i + 1][1][k] if i + 1 in greys else None)) for i in keep]
                  for k in range(n_targets)]
    return ClonedFrames(keep, src, clones, mapped, src_around, cln_around, counts)


def _flicker(frames: Sequence[np.ndarray], around, points: Sequence[np.ndarray | None]
             ) -> float:
    """Mean :func:`second_difference` inside each frame's face hull, over the frames with both
    neighbours and a face."""
    values = []
    for im, (before, after), p in zip(frames, around, points, strict=True):
        if before is None or after is None or p is None:
            continue
        m = face_mask(p, im.shape[:2]).astype(bool)
        if m.any():
            values.append(second_difference(before, _grey(im), after, m))
    return float(np.mean(values)) if values else float("nan")


def source_retest(frames: Sequence[np.ndarray], memo: FaceMemo) -> dict[str, float]:
    """Per feature (:data:`~aamclone.evaluate.FEATURES`), the correlation over ``frames`` between
    the landmarks as ``memo`` reads them (the detector's box) and as the landmarker reads them
    again in the box drawn from those points: how much of the feature's change over these
    frames is the face's rather than the landmarker's (NaN with fewer than three faces).

    A clone's correlation with the source is measured by the same landmarker on both, so it
    can hardly exceed this.
    """
    lm = memo.landmarker
    first, again = [], []
    for f in frames:
        p = memo.points(f)
        if p is None:
            continue
        first.append(face_features(p))
        again.append(face_features(lm.fit(f, lm.box_from_points(p)).points))
    out = {}
    a, b = np.array(first).reshape(-1, len(FEATURES)), np.array(again).reshape(-1, len(FEATURES))
    for j, name in enumerate(FEATURES):
        ok = np.isfinite(a[:, j]) & np.isfinite(b[:, j])
        x, y = a[ok, j], b[ok, j]
        out[name] = (float(np.corrcoef(x, y)[0, 1]) if ok.sum() >= 3 and x.std() > 0
                     and y.std() > 0 else float("nan"))
    return out


def evaluate_pair(source: str, target: str, kind: str, cloned: ClonedFrames, k: int,
                  target_frames: Sequence[np.ndarray], memo: FaceMemo, *,
                  identity: bool = True, shape_frames: int = 20) -> PairEvaluation:
    """Measure target ``k`` of ``cloned`` (see :func:`clone_frames`)."""
    ev = evaluate_clone(cloned.source, cloned.clones[k], target_frames, landmarker=memo.points,
                        embedder=memo.embedding, identity=identity)
    src_f = ev.per_frame["source_features"]
    cln_f = ev.per_frame["clone_features"]
    s_shape, widest = mouth_shape(src_f, shape_frames)
    c_shape, _ = mouth_shape(cln_f, order=widest)
    mapped = [cloned.mapped[k][i] for i in widest]
    m_features = np.array([mouth_opening_and_width(m) if m is not None and is_ibug68(m)
                           else (np.nan, np.nan) for m in mapped]).reshape(-1, 2)
    m_shape = mouth_shape(m_features, order=np.arange(len(mapped)))[0]
    if cloned.source_flicker is None:
        cloned.source_flicker = _flicker(cloned.source, cloned.source_around,
                                         [memo.points(f) for f in cloned.source])
    if cloned.source_retest is None:
        cloned.source_retest = source_retest(cloned.source, memo)
    cln_pts = [memo.points(f) for f in cloned.clones[k]]
    return PairEvaluation(
        source=source, target=target, kind=kind, evaluation=ev,
        mouth_shape_source=s_shape, mouth_shape_clone=c_shape,
        flicker_source=cloned.source_flicker,
        flicker_clone=_flicker(cloned.clones[k], cloned.clones_around[k], cln_pts),
        frames=list(cloned.indices), source_retest=dict(cloned.source_retest),
        mouth_shape_mapped=m_shape)


def _face_crop(image: np.ndarray, points: np.ndarray, size: int) -> np.ndarray:
    """A square crop about the face at the image's own resolution (``size`` pixels across;
    the face's box is about 0.6 of it), padded with grey beyond the image."""
    c = points.mean(axis=0)
    half = size / 2
    m = np.float32([[1, 0, half - c[0]], [0, 1, half - c[1] + 0.05 * size]])
    return cv2.warpAffine(image, m, (size, size), flags=cv2.INTER_NEAREST,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=(128, 128, 128))


def matrix_sheet(source_name: str, cloned: ClonedFrames, targets: Sequence[tuple[str, int]],
                 memo: FaceMemo, max_size: int = 420) -> dict[str, np.ndarray]:
    """Per target, a sheet of the source's most expressive frames (one column each: widest
    mouth, widest eyes, brows up, looking down, turned) above the clone's, at full size: the
    crops are the frames' own pixels, not resized (faces over ``max_size`` pixels across are
    shown in a ``max_size`` crop of their middle).

    ``targets`` is ``(name, k)`` with ``k`` the target's index in ``cloned``. Returns
    ``{target name: RGB sheet}``.
    """
    from ..render import grid, label_tile

    pts = [memo.points(f) for f in cloned.source]
    nan4 = np.full(len(FEATURES), np.nan)
    feats = np.stack([nan4 if p is None else face_features(p) for p in pts])
    down = np.array([np.nan if p is None else _iris_down(f, p)
                     for f, p in zip(cloned.source, pts, strict=True)])
    yaw = np.array([np.nan if p is None else head_yaw(p) for p in pts])
    picks = expressive_frames(feats, down, yaw)
    sheets = {}
    for name, k in targets:
        top, bottom = [], []
        for label, i in picks:
            src = _face_crop(cloned.source[i], pts[i], _crop_size(pts[i], max_size))
            cp = memo.points(cloned.clones[k][i])
            clone = cloned.clones[k][i]
            if cp is None:  # no face found: the middle of the frame
                crop = _face_crop(clone, np.array([[clone.shape[1] / 2, clone.shape[0] / 2]]),
                                  min(max_size, *clone.shape[:2]))
            else:
                crop = _face_crop(clone, cp, _crop_size(cp, max_size))
            frame = cloned.indices[i]
            top.append(label_tile(src, f"{source_name} {frame}: {label}"))
            bottom.append(label_tile(crop, f"{name}" + ("" if cp is not None else " (no face)")))
        if top:
            sheets[name] = grid([top, bottom])
    return sheets


def _iris_down(image: np.ndarray, points: np.ndarray) -> float:
    """The irises' mean vertical position (eye widths, down positive; NaN if none found)."""
    y = iris_positions(image, points)[:, 1]
    return float(np.nanmean(y)) if np.isfinite(y).any() else float("nan")


def _crop_size(points: np.ndarray, max_size: int) -> int:
    """A crop about 1.7 times the face's extent, at most ``max_size``."""
    return int(min(max_size, max(96, round(1.7 * float(np.ptp(points, axis=0).max())))))


#: The matrix table's columns: (heading, value of a PairEvaluation as a number, digits).
_COLUMNS = (
    ("mouth r", lambda p: p.evaluation.features["mouth_opening"].correlation, 2),
    ("mouth amp", lambda p: p.evaluation.features["mouth_opening"].amplitude_ratio, 2),
    ("width r", lambda p: p.evaluation.features["mouth_width"].correlation, 2),
    ("width amp", lambda p: p.evaluation.features["mouth_width"].amplitude_ratio, 2),
    ("shape", lambda p: p.mouth_shape_ratio, 2),
    ("mesh shape", lambda p: p.mouth_shape_mapped_ratio, 2),
    ("eyes r", lambda p: p.evaluation.features["eye_opening"].correlation, 2),
    ("eyes amp", lambda p: p.evaluation.features["eye_opening"].amplitude_ratio, 2),
    ("brows r", lambda p: p.evaluation.features["brow_height"].correlation, 2),
    ("brows amp", lambda p: p.evaluation.features["brow_height"].amplitude_ratio, 2),
    ("gaze r", lambda p: p.evaluation.features[GAZE].correlation, 2),
    ("as target", lambda p: 100 * p.evaluation.recognised_as_target, 0),
    ("sharp", lambda p: p.evaluation.sharpness_ratio, 2),
    ("flicker", lambda p: p.flicker_ratio, 2),
)

#: The issue's goals per column: (lowest, highest) or None.
GOALS = {"mouth r": (0.9, None), "mouth amp": (0.8, 1.25), "shape": (0.8, 1.25),
         "eyes r": (0.7, None), "eyes amp": (0.7, 1.4), "brows r": (0.5, None),
         "as target": (100, None), "sharp": (0.8, None)}


#: The correlation columns, by the feature whose source retest can make them unmeasurable.
_RETESTED = {"mouth r": "mouth_opening", "eyes r": "eye_opening", "brows r": "brow_height"}


def _meets(head: str, x: float) -> bool:
    lo, hi = GOALS.get(head, (None, None))
    return math.isfinite(x) and (lo is None or x >= lo - 1e-9) and (hi is None or x <= hi)


def _unmeasurable(head: str, p: PairEvaluation) -> bool:
    """Whether the source's own retest correlation of this column's feature is under the
    column's goal (no clone could be seen to meet it in this window)."""
    feature = _RETESTED.get(head)
    if feature is None or feature not in p.source_retest:
        return False
    retest = p.source_retest[feature]
    return not math.isfinite(retest) or retest < GOALS[head][0]


def _short(feature: str) -> str:
    return {"mouth_opening": "mouth", "mouth_width": "width", "eye_opening": "eyes",
            "brow_height": "brows"}.get(feature, feature)


def format_matrix(pairs: Sequence[PairEvaluation]) -> str:
    """A plain-text table, one row per pair; a ``!`` marks a value outside its goal
    (:data:`GOALS`), a ``~`` a correlation outside its goal where the source's own retest
    correlation (:func:`source_retest`, printed per source below the table) is under the
    goal too; the last lines count the pairs meeting each goal and every goal, and every
    goal where the unmeasurable correlations are left out."""
    ws = max([6] + [len(p.source) for p in pairs]) + 2
    wt = max([6] + [len(p.target) for p in pairs]) + 2
    head = (f"{'source':<{ws}}{'target':<{wt}}{'kind':<8}"
            + "".join(f"{h:>{max(len(h), 5) + 2}}" for h, _, _ in _COLUMNS))
    lines = [head, "-" * len(head)]
    met = {h: 0 for h, _, _ in _COLUMNS if h in GOALS}
    unmeasured = dict.fromkeys(_RETESTED, 0)
    every = every_measurable = 0
    for p in pairs:
        cells, ok_all, ok_measurable = [], True, True
        for h, f, d in _COLUMNS:
            x = float(f(p))
            text = "-" if not math.isfinite(x) else f"{x:.{d}f}"
            if h in GOALS:
                ok = _meets(h, x)
                met[h] += ok
                ok_all &= ok
                if not ok and _unmeasurable(h, p):
                    unmeasured[h] += 1
                    text += "~"
                else:
                    ok_measurable &= ok
                    text += " " if ok else "!"
            else:
                text += " "
            cells.append(f"{text:>{max(len(h), 5) + 2}}")
        every += ok_all
        every_measurable += ok_measurable
        lines.append(f"{p.source:<{ws}}{p.target:<{wt}}{p.kind:<8}" + "".join(cells))
    lines.append("-" * len(head))
    lines.append(f"{len(pairs)} pairs; meeting each goal: "
                 + ", ".join(f"{h} {n}" + (f" (~ {unmeasured[h]})" if unmeasured.get(h) else "")
                             for h, n in met.items())
                 + f"; every goal: {every}; every measurable goal: {every_measurable}")
    lines.append("goals: " + ", ".join(
        f"{h} {'>= ' + format(lo, 'g') if hi is None else f'{lo:g}-{hi:g}'}"
        for h, (lo, hi) in GOALS.items()) + "  (! outside; ~ outside where the source's own "
        "retest r is under the goal: not measurable in this window)")
    same = [f"{p.source} -> {p.target}" for p in pairs if p.evaluation.same_person]
    if same:
        lines.append("one person in source and target (as target: within the threshold of the "
                     "target alone): " + ", ".join(same))
    retests = {p.source: p.source_retest for p in pairs if p.source_retest}
    if retests:
        lines.append("source retest r (the landmarks read again on the same frames, in the box "
                     "of their own points):")
        lines += [f"  {s:<{ws}}" + ", ".join(f"{_short(k)} {v:.2f}" for k, v in r.items())
                  for s, r in retests.items()]
    return "\n".join(lines)
