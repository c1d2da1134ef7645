"""Self-reenactment: does a clone look like real video of the person?

A model is built from the first part of a person's clip (the target) and driven by the rest of
the same clip (the source, with its own model, as ``aamclone clone`` does). Each clone frame
should reproduce the real frame that drove it, so it is compared with that frame, side by side
with two references measured the same way:

* a **still photo** of the person (the clip's first frame): what a clone that does nothing scores;
* the **next real frame**: what real video scores against itself.

Every image is similarity-aligned onto the real frame on its own eye corners and nose (dlib
landmarks on the image itself), and compared by SSIM (grey, Gaussian window sigma 1.5) inside the
real face's outline (the hull of its 68 points). ``gap_closed = (clone - still) / (next - still)``
on the mean SSIMs: 0 is no better than a photo, 1 is as good as real video. Also: the sharpness
ratio (variance of the Laplacian in the face, clone over real) and the correlation over time of
the expression features (mouth opening, eye opening, brow height) and of the gaze (the irises'
position between the eye landmarks) between clone and real frames; and the flicker ratio: how
much the clone's face changes from frame to frame beyond smooth motion (the mean absolute second
difference over time, grey levels, in the real face's outline), over the real video's own.

Convention: images are RGB uint8 ``(H, W, 3)``; landmarks ``(68, 2)`` float ``(x, y)`` pixels.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..errors import AamcloneError, TrainingDataError
from ..fit import default_tracker
from ..landmarks import default_landmarker
from ..model import AAM
from ..session import CloneSession, CloneSettings
from ..training import build_from_media
from ..video import open_frames, read_frames
from ._evaluate import FEATURES, GAZE, _agreement, face_features, face_gaze, face_hull_sharpness

__all__ = ["ReenactmentResult", "align_face", "face_ssim", "format_reenactment",
           "self_reenactment"]

#: Spreads (std over the real frames) under which a feature counts as still, and its
#: correlation is marked: the mouth opening (IODs; dlib's inner lips on a closed mouth move
#: about 0.007 IOD from frame to frame, a pixel on a 150-pixel face), the eye opening (eye
#: widths) and the gaze (eye widths).
STILL = {"mouth_opening": 0.02, "eye_opening": 0.02, GAZE: 0.03}

#: Landmarks the alignment uses: eye corners and the nose (iBUG 68).
ALIGN_POINTS = (36, 39, 42, 45, 27, 28, 29, 30, 31, 33, 35)


def face_ssim(a: np.ndarray, b: np.ndarray, mask: np.ndarray, sigma: float = 1.5) -> float:
    """Mean SSIM of grey images ``a`` and ``b`` (same size) over the pixels where ``mask``."""
    a = a.astype(np.float32)
    b = b.astype(np.float32)
    c1, c2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2

    def blur(x: np.ndarray) -> np.ndarray:
        return cv2.GaussianBlur(x, (0, 0), sigma)

    ma, mb = blur(a), blur(b)
    va = blur(a * a) - ma * ma
    vb = blur(b * b) - mb * mb
    cov = blur(a * b) - ma * mb
    s = ((2 * ma * mb + c1) * (2 * cov + c2)) / ((ma * ma + mb * mb + c1) * (va + vb + c2))
    m = mask.astype(bool)
    return float(s[m].mean()) if m.any() else float("nan")


def align_similarity(points: np.ndarray, onto: np.ndarray,
                     method: int = cv2.LMEDS) -> np.ndarray:
    """The similarity (2, 3) taking the eye corners and nose of ``points`` onto ``onto``'s
    (robust ``method`` of ``cv2.estimateAffinePartial2D``; the identity if it fails)."""
    idx = list(ALIGN_POINTS)
    m, _ = cv2.estimateAffinePartial2D(np.asarray(points, np.float32)[idx],
                                       np.asarray(onto, np.float32)[idx], method=method)
    return np.array([[1.0, 0, 0], [0, 1.0, 0]]) if m is None else m


def align_face(image: np.ndarray, points: np.ndarray, onto: np.ndarray,
               size: tuple[int, int]) -> np.ndarray:
    """``image`` warped by the similarity that takes its eye corners and nose onto ``onto``'s.

    ``size`` is the ``(height, width)`` of the result; uncovered pixels are black.
    """
    m = align_similarity(points, onto)
    h, w = size
    return cv2.warpAffine(image, m, (w, h), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT)


def face_mask(points: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """The face compared by :func:`face_ssim`: the convex hull of ``points`` (n, 2), as a
    ``(height, width) = size`` uint8 mask (1 inside)."""
    mask = np.zeros(size, dtype=np.uint8)
    hull = cv2.convexHull(np.round(points).astype(np.int32))
    cv2.fillConvexPoly(mask, hull, 1)
    return mask


def _grey(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)


@dataclass
class ReenactmentResult:
    """What :func:`self_reenactment` measured on one clip.

    Attributes
    ----------
    name : str
    split : int
        First frame of the driving part (frames before it built the target model).
    frames : list of int
        The evaluated frames (clip indices).
    ssim_clone, ssim_still, ssim_next : float
        Mean face SSIM against the real frames.
    gap_closed : float
        ``(ssim_clone - ssim_still) / (ssim_next - ssim_still)``.
    sharpness_ratio : float
        Mean clone face sharpness / mean real face sharpness.
    flicker_ratio : float
        Mean clone flicker / mean real flicker (1: as steady as real video; above: the clone
        shimmers or shakes; below: steadier than real video, 0 for a still image), the flicker
        of frame ``t`` being the mean of
        ``|g(t + 1) - 2 g(t) + g(t - 1)|`` (grey) over the real face's outline at ``t``: the
        change from frame to frame that is not smooth motion. NaN when no evaluated frame has
        both neighbours in the driving part.
    correlations : dict
        Feature name (those of :data:`~aamclone.evaluate.FEATURES`, and ``"gaze"``) ->
        correlation over time of the clone's and the real frames' feature.
    amplitudes : dict
        Feature name -> ``std(clone) / std(real)``.
    spreads : dict
        Feature name -> ``std(real)``: a correlation over a feature that hardly moves (a mouth
        that never opens, eyes that look ahead throughout) measures the landmarks' noise, and
        the table marks it (:data:`STILL`).
    no_face : int
        Evaluated clone frames in which no face was found (left out of the means).
    fps : float
        Tracking + cloning speed of the run (frames a second, this machine).
    one_person : float
        How surely the two halves' models were judged one person from their portraits
        (:attr:`~aamclone.clone.Mapping.one_person`): the weight of the whole target
        reference, of the widened shape limits and of the appearance residuals. Below 1 the
        clip is cloned partly as between two people.
    per_frame : dict
        ``ssim`` (T, 3) clone / still / next; ``sharpness`` (T, 2) clone / real; ``features``
        (T, 2, 4) clone / real; ``gaze`` (T, 2) clone / real; ``flicker`` (T, 2) clone /
        real (NaN where a neighbour is missing).
    sheet : (H, W, 3) uint8
        Rows: real / clone / still photo (aligned), a few frames across the driving part.
    """

    name: str
    split: int
    frames: list[int]
    ssim_clone: float
    ssim_still: float
    ssim_next: float
    gap_closed: float
    sharpness_ratio: float
    flicker_ratio: float
    correlations: dict[str, float]
    amplitudes: dict[str, float]
    spreads: dict[str, float]
    no_face: int
    fps: float
    one_person: float
    per_frame: dict[str, np.ndarray] = field(repr=False)
    sheet: np.ndarray = field(repr=False)

    def as_dict(self) -> dict:
        """Plain JSON-friendly numbers."""
        return {k: v for k, v in vars(self).items() if k not in ("per_frame", "sheet")}


def self_reenactment(
    video: str | os.PathLike,
    *,
    split: float = 0.5,
    every: int = 3,
    max_frames: int = 300,
    settings: CloneSettings | None = None,
    landmarker: Callable | None = None,
    sheet_frames: int = 6,
    on_frame: Callable[[int, int | None], None] | None = None,
) -> ReenactmentResult:
    """Build from the first ``split`` of ``video``, drive with the rest, compare with real frames.

    Parameters
    ----------
    video : path
        A clip of one person.
    split : float in (0, 1)
        Fraction of the clip that builds the target model.
    every : int
        Evaluate every ``every``-th driving frame (each needs the landmarker on four images).
    max_frames : int
        Drive with at most this many frames after the split.
    settings : CloneSettings, optional
        The clone's settings (default ``CloneSettings()``), as for
        :class:`~aamclone.session.CloneSession`.
    landmarker : callable, optional
        ``image -> Landmarks or None`` (default: the dlib landmarker, detector on every image).
    sheet_frames : int
        Columns of the sheet.
    on_frame : callable, optional
        Progress: ``on_frame(done, total)``.
    """
    if not 0.1 <= split <= 0.9:
        raise ValueError(f"split must be in [0.1, 0.9], got {split}")
    video = Path(video)
    cut, stop, target, source = _split_models(video, split, max_frames)
    find = landmarker or default_landmarker()

    def points(image: np.ndarray) -> np.ndarray | None:
        found = find(image)
        return None if found is None else getattr(found, "points", found)

    wanted = set(range(cut, stop - 1, max(1, every)))
    real, clones, around, fps, one = _drive(
        video, source, target, cut, stop, wanted, on_frame, settings)
    if not clones:
        raise AamcloneError(f"{video}: nothing was cloned")

    still = read_frames(video, [0])[0].image
    still_pts = points(still)
    if still_pts is None:
        raise AamcloneError(f"{video}: no face in the first frame (the still photo)")
    measured = _measure(real, clones, around, still, still_pts, points)
    if not measured.frames:
        raise AamcloneError(f"{video}: no evaluable frame (no face found in the clones)")
    return _result(video.stem, cut, measured, fps, one, sheet_frames)


def _split_models(video: Path, split: float, max_frames: int
                  ) -> tuple[int, int, AAM, AAM]:
    """Where ``video`` is cut (its first ``split`` builds the target) and where the driving
    part stops (at most ``max_frames`` after the cut), and the target's and the source's
    models, built from the two parts."""
    with open_frames(video) as frames:
        n = frames.count()
    cut = int(round(n * split))
    if cut < 20 or n - cut < 20:
        raise TrainingDataError(f"{video}: {n} frames is too short to split for self-reenactment")
    stop = min(n, cut + max_frames)
    target, _, _ = build_from_media(video, frame_range=(0, cut))
    source, _, _ = build_from_media(video, frame=target.frame, frame_range=(cut, n))
    return cut, stop, target, source


def _drive(video: Path, source: AAM, target: AAM, cut: int, stop: int, wanted: set[int],
           on_frame: Callable[[int, int | None], None] | None, settings: CloneSettings | None
           ) -> tuple[dict[int, np.ndarray], dict[int, np.ndarray],
                      dict[int, tuple[np.ndarray, np.ndarray]], float, float]:
    """Clone ``video``'s frames ``cut`` to ``stop`` onto ``target`` (a session with
    ``settings``); returns the real frames of the ``wanted`` ones and of their next
    frames, the clones of the ``wanted`` ones, the grey neighbours (clone, real) of the
    ``wanted`` ones, for the flicker, the frames a second, and the mapping's one-person
    weight."""
    real: dict[int, np.ndarray] = {}
    clones: dict[int, np.ndarray] = {}
    # Grey neighbours of the evaluated frames (clone, real), for the flicker.
    around: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    t0 = time.perf_counter()
    done = 0
    with CloneSession(source, [(video.stem, target)], default_tracker(source),
                      settings, workers=0) as session, open_frames(video) as frames:
        one = float(session.targets[0].mapping.one_person)
        for frame in frames:
            if frame.index < cut:
                continue
            if frame.index >= stop:
                break
            res = session.process(frame.image, frame.time_s)
            if frame.index in wanted or frame.index - 1 in wanted:
                real[frame.index] = frame.image
            if frame.index in wanted:
                clones[frame.index] = res.outputs[0].copy()
            if frame.index - 1 in wanted or frame.index + 1 in wanted:
                around[frame.index] = (_grey(res.outputs[0]), _grey(frame.image))
            done += 1
            if on_frame is not None:
                on_frame(done, stop - cut)
    fps = done / max(time.perf_counter() - t0, 1e-9)
    return real, clones, around, fps, one


@dataclass
class _Measures:
    """Per evaluated frame (clip index in ``frames``), what :func:`_measure` found."""

    frames: list[int] = field(default_factory=list)
    ssim: list = field(default_factory=list)  # clone / still / next
    sharp: list = field(default_factory=list)  # clone / real
    feats: list = field(default_factory=list)  # clone / real
    gazes: list = field(default_factory=list)  # clone / real
    flicker: list = field(default_factory=list)  # clone / real
    sheet_cols: list = field(default_factory=list)  # (index, real, clone, still, real points)
    no_face: int = 0  # clones in which no face was found


def _measure(real: dict[int, np.ndarray], clones: dict[int, np.ndarray],
             around: dict[int, tuple[np.ndarray, np.ndarray]], still: np.ndarray,
             still_pts: np.ndarray, points: Callable[[np.ndarray], np.ndarray | None]
             ) -> _Measures:
    """Compare each clone with its real frame, side by side with the ``still`` photo (its
    landmarks ``still_pts``) and the next real frame, each aligned onto the real frame on its
    own landmarks (found by ``points``)."""
    out = _Measures()
    for i in sorted(clones):
        if i + 1 not in real:
            continue
        r_pts = points(real[i])
        n_pts = points(real[i + 1])
        c_pts = points(clones[i])
        if r_pts is None or n_pts is None:
            continue  # the reference itself has no face: not the clone's fault
        if c_pts is None:
            out.no_face += 1
            continue
        size = real[i].shape[:2]
        mask = face_mask(r_pts, size)
        g_real = _grey(real[i])
        aligned = [align_face(im, p, r_pts, size)
                   for im, p in ((clones[i], c_pts), (still, still_pts), (real[i + 1], n_pts))]
        out.ssim.append([face_ssim(_grey(a), g_real, mask) for a in aligned])
        # Sharpness on each image as it is (aligning resamples, which blurs).
        out.sharp.append([face_hull_sharpness(clones[i], c_pts),
                          face_hull_sharpness(real[i], r_pts)])
        out.feats.append([face_features(c_pts), face_features(r_pts)])
        out.gazes.append(face_gaze([clones[i], real[i]], [c_pts, r_pts]))
        out.flicker.append(_flicker(around.get(i - 1), (_grey(clones[i]), g_real),
                                    around.get(i + 1), mask))
        out.frames.append(i)
        out.sheet_cols.append((i, real[i], aligned[0], aligned[1], r_pts))
    return out


def _result(name: str, cut: int, m: _Measures, fps: float, one: float,
            sheet_frames: int) -> ReenactmentResult:
    """The means, ratios and correlations of the measures ``m`` of clip ``name``, and its
    sheet of ``sheet_frames`` columns."""
    ssim_a = np.array(m.ssim)
    sharp_a = np.array(m.sharp)
    feat_a = np.array(m.feats)
    m_clone, m_still, m_next = (float(v) for v in ssim_a.mean(axis=0))
    gap = (m_clone - m_still) / (m_next - m_still) if m_next > m_still else float("nan")
    flicker_a = np.array(m.flicker, dtype=np.float64).reshape(-1, 2)
    ok = np.isfinite(flicker_a).all(axis=1)
    flicker_ratio = (float(flicker_a[ok, 0].mean() / max(flicker_a[ok, 1].mean(), 1e-9))
                     if ok.any() else float("nan"))
    # How each feature of the clone follows the real frames (the real ones are the reference).
    agree = {f: _agreement(feat_a[:, 1, k], feat_a[:, 0, k]) for k, f in enumerate(FEATURES)}
    gaze_a = np.array(m.gazes)
    agree[GAZE] = _agreement(gaze_a[:, 1], gaze_a[:, 0])
    cols = m.sheet_cols
    picks = np.unique(np.linspace(0, len(cols) - 1, min(sheet_frames, len(cols)))
                      .round().astype(int))
    return ReenactmentResult(
        name=name,
        split=cut,
        frames=m.frames,
        ssim_clone=m_clone,
        ssim_still=m_still,
        ssim_next=m_next,
        gap_closed=float(gap),
        sharpness_ratio=float(np.nanmean(sharp_a[:, 0]) / max(np.nanmean(sharp_a[:, 1]), 1e-9)),
        flicker_ratio=flicker_ratio,
        correlations={f: a.correlation for f, a in agree.items()},
        amplitudes={f: a.amplitude_ratio for f, a in agree.items()},
        spreads={f: a.source_std for f, a in agree.items()},
        no_face=m.no_face,
        fps=fps,
        one_person=one,
        per_frame={"ssim": ssim_a, "sharpness": sharp_a, "features": feat_a, "gaze": gaze_a,
                   "flicker": flicker_a},
        sheet=_sheet([cols[k] for k in picks], name, ssim_a[picks]),
    )


def _flicker(before, now, after, mask: np.ndarray) -> tuple[float, float]:
    """Mean ``|g(t + 1) - 2 g(t) + g(t - 1)|`` of the clone and of the real frame inside
    ``mask``, each of ``before``, ``now``, ``after`` a (clone, real) pair of grey frames (NaN
    without both neighbours)."""
    if before is None or after is None or not mask.any():
        return math.nan, math.nan
    m = mask.astype(bool)
    return tuple(second_difference(before[k], now[k], after[k], m) for k in range(2))


def second_difference(before: np.ndarray, now: np.ndarray, after: np.ndarray,
                      mask: np.ndarray) -> float:
    """Mean ``|g(t + 1) - 2 g(t) + g(t - 1)|`` of three grey frames inside the boolean
    ``mask``: a frame's change beyond smooth motion (the flicker measures' own unit)."""
    second = (after[mask].astype(np.float32) - 2.0 * now[mask].astype(np.float32)
              + before[mask].astype(np.float32))
    return float(np.abs(second).mean())


def _sheet(cols, name: str, ssim: np.ndarray, tile: int = 220) -> np.ndarray:
    """Rows real / clone / still, one column per frame, cropped around the real face."""
    rows: list[list[np.ndarray]] = [[], [], []]
    for (i, real, clone, still, pts), s in zip(cols, ssim, strict=True):
        c = pts.mean(axis=0)
        half = 0.75 * max(np.ptp(pts[:, 0]), np.ptp(pts[:, 1]))
        box = np.array([[c[0] - half, c[1] - half * 1.05], [c[0] + half, c[1] + half * 0.95]])
        m = cv2.getAffineTransform(
            np.float32([box[0], [box[1][0], box[0][1]], [box[0][0], box[1][1]]]),
            np.float32([[0, 0], [tile, 0], [0, tile]]))
        for r, (im, label) in enumerate(((real, f"real {i}"), (clone, f"clone {s[0]:.3f}"),
                                         (still, f"still {s[1]:.3f}"))):
            t = cv2.warpAffine(im, m, (tile, tile), flags=cv2.INTER_AREA)
            cv2.putText(t, label, (6, tile - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3,
                        cv2.LINE_AA)
            cv2.putText(t, label, (6, tile - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                        (255, 255, 255), 1, cv2.LINE_AA)
            rows[r].append(t)
    body = np.vstack([np.hstack(r) for r in rows])
    bar = np.full((28, body.shape[1], 3), 255, np.uint8)
    cv2.putText(bar, f"{name}: rows real / clone / still photo (SSIM in the face)", (6, 19),
                cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    return np.vstack([bar, body])


def _num(x: float, digits: int = 3) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def format_reenactment(results: list[ReenactmentResult]) -> str:
    """A table, one row per clip and a median row; a correlation over a feature that hardly
    moves in the real frames (:data:`STILL`) is marked ``*``, with a note under the table."""
    head = (f"{'clip':<14}{'frames':>7}{'SSIM clone':>11}{'still':>7}{'next':>7}{'gap':>7}"
            f"{'sharp':>7}{'flicker':>8}{'mouth r':>9}{'mouth amp':>10}{'eyes r':>8}{'gaze r':>8}"
            f"{'brows r':>8}{'no face':>8}{'fps':>6}")
    lines = [head]

    def row(name, n, r, mark=None):
        mark = mark or {f: " " for f in STILL}
        return (f"{name:<14}{n:>7}{_num(r['ssim_clone']):>11}{_num(r['ssim_still']):>7}"
                f"{_num(r['ssim_next']):>7}{_num(r['gap_closed'], 2):>7}"
                f"{_num(r['sharpness_ratio'], 2):>7}{_num(r['flicker_ratio'], 2):>8}"
                f"{_num(r['mouth_r'], 2) + mark['mouth_opening']:>9}"
                f"{_num(r['mouth_amp'], 2):>10}{_num(r['eyes_r'], 2) + mark['eye_opening']:>8}"
                f"{_num(r['gaze_r'], 2) + mark[GAZE]:>8}"
                f"{_num(r['brows_r'], 2):>8}{r['no_face']:>8}{_num(r['fps'], 0):>6}")

    table = []
    still = False
    for res in results:
        d = dict(ssim_clone=res.ssim_clone, ssim_still=res.ssim_still, ssim_next=res.ssim_next,
                 gap_closed=res.gap_closed, sharpness_ratio=res.sharpness_ratio,
                 flicker_ratio=res.flicker_ratio,
                 mouth_r=res.correlations["mouth_opening"],
                 mouth_amp=res.amplitudes["mouth_opening"],
                 eyes_r=res.correlations["eye_opening"], gaze_r=res.correlations[GAZE],
                 brows_r=res.correlations["brow_height"], no_face=str(res.no_face), fps=res.fps)
        table.append(d)
        marks = {f: "*" if res.spreads.get(f, math.inf) < lim else " "
                 for f, lim in STILL.items()}
        still = still or "*" in marks.values()
        lines.append(row(res.name, len(res.frames), d, marks))
    if len(results) > 1:
        med = {k: float(np.nanmedian([d[k] for d in table])) for k in table[0]
               if k != "no_face"}
        med["no_face"] = str(sum(r.no_face for r in results))
        lines.append(row("median", sum(len(r.frames) for r in results), med))
    if still:
        lines.append(f"*: the real frames hardly move it (std under {STILL['mouth_opening']} IOD "
                     f"for the mouth opening, {STILL['eye_opening']} eye widths for the eye "
                     f"opening, {STILL[GAZE]} for the gaze), so its correlation mostly measures "
                     "the landmarks' noise")
    return "\n".join(lines)
