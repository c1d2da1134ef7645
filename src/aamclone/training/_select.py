"""Building a person's model from their own video or photos: landmark, filter, choose, build.

The training set is chosen automatically: every usable frame is landmarked, frames with no face,
a doubtful fit, motion blur or a strong head turn are skipped, and 15-20 frames covering the
person's range of expression are picked by farthest-point sampling in a joint space of aligned
shape and shape-normalised appearance.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from .._sampling import farthest_point_sample
from ..errors import NoFaceError, TrainingDataError
from ..landmarks import (
    Landmarker,
    default_landmarker,
    eye_opening,
    ibug68_reference,
    interocular_distance,
    is_ibug68,
    mouth_opening,
)
from ..model import AAM, MIN_IMAGES, apply_transform, build_aam, fit_similarity
from ..video import FrameSource, open_frames, read_frames
from ..warp import ReferenceFrame, warp_to_frame

#: Pixels of the canonical 68-point reference frame every auto-built model shares by default.
CANONICAL_PIXELS = 25_000


@lru_cache(maxsize=4)
def canonical_frame(n_pixels: int = CANONICAL_PIXELS) -> ReferenceFrame:
    """The package's canonical iBUG-68 reference frame (the same for every model built with it)."""
    ref = ibug68_reference()
    return ReferenceFrame.from_shape(ref["points"], ref["triangles"], n_pixels=n_pixels)


@lru_cache(maxsize=2)
def _descriptor_frame() -> ReferenceFrame:
    # A small frame for comparing appearances cheaply during selection.
    return canonical_frame(1_500)


@dataclass
class FrameStats:
    """What selection knows about one candidate frame."""

    index: int
    points: np.ndarray
    quality: float
    sharpness: float
    turn: float
    descriptor: np.ndarray


@dataclass
class Selection:
    """The outcome of training-set selection."""

    chosen: list[int]
    stats: list[FrameStats]
    n_seen: int
    rejected: dict[str, int] = field(default_factory=dict)


def head_turn(points: np.ndarray) -> float:
    """How far the head is turned left/right: 0 frontal, ~0.5 profile (68-point scheme).

    The nose tip's position between the two jaw ends, |0.5 - t| scaled to [0, 1].
    """
    left, right, nose = points[0], points[16], points[30]
    axis = right - left
    t = float(np.dot(nose - left, axis) / max(np.dot(axis, axis), 1e-9))
    return abs(t - 0.5) * 2.0


def face_box_sharpness(grey: np.ndarray, points: np.ndarray) -> float:
    """Variance of the Laplacian of the face's box resampled to 96x96 (comparable across face
    sizes; blur makes it small): the blur score of frame choice."""
    box = cv2.boundingRect(np.round(points).astype(np.int32))
    x, y, w, h = box
    if w < 8 or h < 8:
        return 0.0
    crop = grey[max(y, 0) : y + h, max(x, 0) : x + w]
    if crop.size == 0:
        return 0.0
    crop = cv2.resize(crop, (96, 96), interpolation=cv2.INTER_AREA)
    return float(cv2.Laplacian(crop, cv2.CV_32F).var())


def _descriptor(grey: np.ndarray, points: np.ndarray) -> np.ndarray:
    v = warp_to_frame(grey, points, _descriptor_frame()).ravel()
    return (v - v.mean()) / (v.std() + 1e-6)


def normalised_shape(points: np.ndarray) -> np.ndarray:
    ref = canonical_frame().points
    aligned = apply_transform(fit_similarity(points, ref), points)
    return (aligned / interocular_distance(ref)).ravel()


def scan_frames(
    source: str | os.PathLike,
    landmarker: Landmarker,
    max_frames: int = 1500,
    on_frame: Callable[[int, int | None], None] | None = None,
    frame_range: tuple[int, int] | None = None,
) -> tuple[list[FrameStats], int, dict[str, int]]:
    """Landmark the frames of a video or image folder (streaming; at most ``max_frames`` visited).

    ``frame_range = (start, stop)`` limits the scan to frames ``start <= index < stop``.

    Returns the statistics of every frame with a face, the number of frames visited, and counts
    of frames rejected for having no face.
    """
    stats: list[FrameStats] = []
    rejected = {"no face": 0}
    lo, hi = (0, None) if frame_range is None else (int(frame_range[0]), int(frame_range[1]))
    with open_frames(source) as frames:
        total = frames.n_frames
        if total and frame_range is not None:
            total = max(0, min(total, hi) - lo)
        stride = max(1, math.ceil(total / max_frames)) if total else 1
        previous = None
        seen = 0
        for frame in frames:
            if frame.index < lo:
                continue
            if hi is not None and frame.index >= hi:
                break
            if (frame.index - lo) % stride:
                continue
            seen += 1
            found = landmarker(frame.image, previous.box if previous is not None else None)
            if on_frame is not None:
                on_frame(seen, None if not total else math.ceil(total / stride))
            if found is None:
                rejected["no face"] += 1
                previous = None
                continue
            previous = found if stride == 1 else None
            grey = cv2.cvtColor(frame.image, cv2.COLOR_RGB2GRAY)
            stats.append(
                FrameStats(
                    index=frame.index,
                    points=found.points,
                    quality=1.0 if found.quality is None else float(found.quality),
                    sharpness=face_box_sharpness(grey, found.points),
                    turn=head_turn(found.points),
                    descriptor=_descriptor(grey, found.points),
                )
            )
    return stats, seen, rejected


#: Head turn beyond the person's own most frontal range (the 20th percentile of the clip's
#: turns) that a training frame may have; and the turn no training frame may exceed.
TURN_SPREAD = 0.2
TURN_HARD_LIMIT = 0.7


def usable_frames(stats: list[FrameStats], min_quality: float = 0.6,
                  max_turn: float | None = None) -> tuple[list[int], dict[str, int]]:
    """The frames (indices into ``stats``) fit to train on, and counts of those refused by
    reason: see :func:`choose_frames` for the limits."""
    rejected = {"poor landmark fit": 0, "head turned": 0, "blurred": 0}
    if not stats:
        return [], rejected
    sharp_floor = 0.5 * float(np.median([s.sharpness for s in stats]))
    quality_floor = min(min_quality, 0.7 * float(np.median([s.quality for s in stats])))
    if max_turn is None:
        frontal = float(np.percentile([s.turn for s in stats], 20))
        max_turn = min(TURN_HARD_LIMIT, max(0.35, frontal + TURN_SPREAD))
    ok = []
    for i, s in enumerate(stats):
        if s.quality < quality_floor:
            rejected["poor landmark fit"] += 1
        elif s.turn > max_turn:
            rejected["head turned"] += 1
        elif s.sharpness < sharp_floor:
            rejected["blurred"] += 1
        else:
            ok.append(i)
    return ok, rejected


def choose_frames(
    stats: list[FrameStats],
    n: int = 18,
    min_quality: float = 0.6,
    max_turn: float | None = None,
    min_gap: int = 3,
) -> tuple[list[int], dict[str, int]]:
    """Pick up to ``n`` frames covering the range of expression (indices into ``stats``).

    The limits are relative to what the clip offers. A frame is skipped when its landmark
    quality is below ``min_quality`` and below 0.7 of the clip's median quality; when its head
    turn exceeds ``max_turn`` (default: the person's most frontal range -- the clip's 20th
    percentile of turn -- plus :data:`TURN_SPREAD`, at least 0.35, and never beyond
    :data:`TURN_HARD_LIMIT`); or when its sharpness is below half the median. Farthest-point
    sampling then works in a joint space of aligned, IOD-normalised shape and an appearance
    descriptor (reduced by PCA, scaled to the same total variance). (Regressing head turn and
    nod out of these features was tried and measured: it lowered cross-person mouth-opening
    correlation from 0.89-0.92 to 0.81-0.85, since expression and head motion go together.) It
    starts from the frame nearest the median shape; frames within ``min_gap`` frames of a chosen
    one are not taken (near duplicates).
    """
    ok, rejected = usable_frames(stats, min_quality, max_turn)
    if not ok:
        return [], rejected
    shapes = np.stack([normalised_shape(stats[i].points) for i in ok])
    desc = np.stack([stats[i].descriptor for i in ok])
    desc = desc - desc.mean(axis=0)
    if len(ok) > 2:
        u, s, _ = np.linalg.svd(desc, full_matrices=False)
        desc = u[:, :10] * s[:10]
    shapes = shapes - shapes.mean(axis=0)
    scale = math.sqrt((shapes**2).sum() / max((desc**2).sum(), 1e-12))
    feats = np.hstack([shapes, desc * scale])
    start = int(np.argmin(np.linalg.norm(shapes - np.median(shapes, axis=0), axis=1)))
    frame_ids = np.array([stats[i].index for i in ok])
    chosen = farthest_point_sample(feats, n, start, frame_ids, min_gap)
    return [ok[c] for c in chosen], rejected


#: What to try, by the main reason frames were refused.
_HINTS = {
    "no face": "the face may be too small (under about 80 pixels tall), dark, blurred or turned "
               "away; try a closer or brighter clip, or a folder of photos",
    "head turned": "the head is turned in almost every frame; give a clip in which the person "
                   "faces the camera at least part of the time",
    "blurred": "most frames are blurred (motion or focus); give a sharper clip",
    "poor landmark fit": "the landmarks fit the face poorly (small, occluded or in profile); "
                         "try a clip with a larger, unobstructed face",
}


def _portrait_scores(stats: list[FrameStats], scheme: str) -> list[float]:
    """Sharpness, with frames that do not look ordinary for the person ruled out.

    The portrait is the frame every clone is drawn from: it should be sharp and show the
    person's ordinary face -- eyes neither narrower nor much wider than usual, the mouth no
    more open than usual (68-point landmarks; other schemes: sharpness alone).
    """
    sharp = np.array([s.sharpness for s in stats], dtype=np.float64)
    if scheme != "ibug68":
        return sharp.tolist()
    eyes = np.array([eye_opening(s.points) for s in stats])
    mouths = np.array([mouth_opening(s.points) for s in stats])
    med_eye, med_mouth = np.nanmedian(eyes), np.nanmedian(mouths)
    ok = (eyes >= 0.9 * med_eye) & (eyes <= 1.15 * med_eye) & (mouths <= med_mouth + 0.03)
    return np.where(ok, sharp, sharp * 1e-3).tolist()


#: How far from neutral a frame's face is, per feature (IODs of the aligned shape, except the
#: eye opening, a fraction of its median, and the head turn): one unit of each costs the
#: same. See :func:`neutrality`.
NEUTRAL_SCALES = {"mouth_open": 0.02, "mouth_asymmetry": 0.02, "lips": 0.03,
                  "mouth_width": 0.05, "brows": 0.03, "eyes": 0.1, "turn": 0.05, "nod": 0.03}
#: iBUG 68 mouth points and their mirror images (left for right).
_MOUTH = np.arange(48, 68)
_MOUTH_MIRROR = np.array([54, 53, 52, 51, 50, 49, 48, 59, 58, 57, 56, 55,
                          64, 63, 62, 61, 60, 67, 66, 65])


def neutrality(stats: list[FrameStats]) -> np.ndarray:
    """How far each frame's face is from the person's neutral face (0: neutral; 68 points).

    The sum, in units of :data:`NEUTRAL_SCALES`, of: the mouth's opening (a neutral mouth is
    closed), its asymmetry (the mean distance of its points from their mirror images about the
    nose: a lopsided mouth, a bitten lip), the lips' height beyond the opening above the
    clip's 20th percentile (a pout), and the differences from the person's median of the
    mouth's width (a smile), the brows' height over the eyes (raised or knit), the eyes'
    opening, the nose's length (a nod); plus the head's turn. Shapes are similarity-aligned,
    in IODs.
    """
    q = np.stack([normalised_shape(s.points).reshape(-1, 2) for s in stats])
    sc = NEUTRAL_SCALES
    mouth = np.array([mouth_opening(p) for p in q])
    mirrored = q[:, _MOUTH_MIRROR] * (-1.0, 1.0)
    mirrored[:, :, 0] += 2.0 * q[:, 33:34, 0]
    asym = np.linalg.norm(q[:, _MOUTH] - mirrored, axis=2).mean(axis=1)
    lips = q[:, 57, 1] - q[:, 51, 1] - mouth
    width = q[:, 54, 0] - q[:, 48, 0]
    brows = q[:, 36:48, 1].mean(axis=1) - q[:, 17:27, 1].mean(axis=1)
    eyes = np.array([eye_opening(p) for p in q])
    nose = q[:, 33, 1] - q[:, 27, 1]
    turn = np.array([s.turn for s in stats])

    def off(v: np.ndarray) -> np.ndarray:
        return np.abs(v - np.nanmedian(v))

    score = (mouth / sc["mouth_open"] + asym / sc["mouth_asymmetry"]
             + np.maximum(lips - np.nanpercentile(lips, 20), 0.0) / sc["lips"]
             + off(width) / sc["mouth_width"] + off(brows) / sc["brows"]
             + off(eyes) / (sc["eyes"] * np.nanmedian(eyes)) + turn / sc["turn"]
             + off(nose) / sc["nod"])
    return np.where(np.isfinite(score), score, np.inf)


def choose_portrait(stats: list[FrameStats], usable: list[int]) -> int | None:
    """The frame (index into ``stats``) every clone of the person is drawn from: the most
    neutral (:func:`neutrality`) of the sharper half of the ``usable`` frames (68-point
    landmarks; None otherwise; the sharpest of those as near to neutral was tried: it lowered
    the self-reenactment's median sharpness ratio, 0.84 -> 0.81).

    Chosen among the training frames instead (which cover the range of expression, and are
    not all sharp), the frame nearest the mean shape showed lp_d6 with her tongue out, lp_d3
    surprised and looking aside, franck with his eyes half shut and lp_d0 grinning, in every
    clone, wherever no exemplar was drawn over it.
    """
    if not usable or not is_ibug68(stats[usable[0]].points):
        return None
    sharp = np.array([stats[i].sharpness for i in usable])
    score = neutrality([stats[i] for i in usable])
    score = np.where(sharp >= np.median(sharp), score, np.inf)
    best = int(np.argmin(score))
    return usable[best] if np.isfinite(score[best]) else None


def _swap_in_portrait(stats: list[FrameStats], picks: list[int]) -> int | None:
    """The portrait (:func:`choose_portrait`; an index into ``stats``, or None), put into
    ``picks`` in place of the training frame most like it if it is not one of them."""
    # The portrait: the most neutral frame, in place of the training frame most like it.
    portrait = choose_portrait(stats, usable_frames(stats)[0]) if picks else None
    if portrait is not None and portrait not in picks:
        target = normalised_shape(stats[portrait].points)
        nearest = min(range(len(picks)), key=lambda k: float(np.linalg.norm(
            normalised_shape(stats[picks[k]].points) - target)))
        picks[nearest] = portrait
    return portrait


def _check_selection(label: str | os.PathLike | int, stats: list[FrameStats],
                     picks: list[int], seen: int, rejected: dict[str, int]) -> None:
    """Raise :class:`TrainingDataError` when ``picks`` are too few for a model (with why the
    others of the ``seen`` frames were ``rejected``); warn, for the caller of
    :func:`build_from_media`, when most frames were left out as turned."""
    if len(picks) < MIN_IMAGES:
        why = ", ".join(f"{v} {k}" for k, v in rejected.items() if v) or "too few frames"
        main = max(rejected, key=rejected.get) if any(rejected.values()) else None
        hint = f"; {_HINTS[main]}" if main in _HINTS else ""
        raise TrainingDataError(
            f"{label}: only {len(picks)} usable frames of {seen} ({why}); "
            f"a model needs at least {MIN_IMAGES}{hint}"
        )
    if rejected.get("head turned", 0) > 0.5 * len(stats):
        warnings.warn(
            f"{label}: the head turns a lot: {rejected['head turned']} of {len(stats)} frames "
            "were left out as turned; the model covers the more frontal ones", stacklevel=3)


def build_from_media(
    source: str | os.PathLike,
    n_frames: int = 18,
    frame: ReferenceFrame | None = None,
    landmarker: Landmarker | None = None,
    grey: bool = False,
    own_frame: bool = False,
    on_frame: Callable[[int, int | None], None] | None = None,
    frame_range: tuple[int, int] | None = None,
    **build_kwargs,
) -> tuple[AAM, Selection, list[np.ndarray]]:
    """Build a model from a video file or a folder of photos with automatic landmarks.

    The model shares ``frame`` (default: the canonical 68-point frame, so that every model
    built this way can be mapped onto every other); ``own_frame=True`` makes a frame from this
    person's base shape instead (the model then maps onto no other). ``frame_range = (start,
    stop)`` builds from those frames of a video only.

    Returns
    -------
    model : AAM
    selection : Selection
        Which frames were chosen and why others were not.
    images : list of (H, W, 3) RGB uint8
        The chosen frames, in ``selection.chosen`` order.

    Raises
    ------
    NoFaceError
        No face in any frame.
    TrainingDataError
        Fewer usable frames than a model needs.
    """
    if not isinstance(source, int | FrameSource):
        source = Path(source)
    label = source.path if isinstance(source, FrameSource) else source
    landmarker = landmarker or default_landmarker()
    stats, seen, rejected = scan_frames(source, landmarker, on_frame=on_frame,
                                        frame_range=frame_range)
    if not stats:
        raise NoFaceError(f"{label}: no face found in any of {seen} frames")
    # Neighbouring video frames are near-duplicates; neighbouring photos are not.
    min_gap = 1 if isinstance(source, Path) and source.is_dir() else 3
    picks, more = choose_frames(stats, n_frames, min_gap=min_gap)
    rejected.update(more)
    portrait = _swap_in_portrait(stats, picks)
    _check_selection(label, stats, picks, seen, rejected)
    picks = sorted(picks, key=lambda i: stats[i].index)
    indices = [stats[i].index for i in picks]
    images = [f.image for f in read_frames(source, indices)]
    shapes = [stats[i].points for i in picks]
    info = {
        "source": str(label),
        "frames": indices,
        "landmarker": type(landmarker).__name__,
        "frames_seen": seen,
        "rejected": rejected,
    }
    if own_frame and frame is not None:
        raise ValueError("give either frame or own_frame=True, not both")
    if not own_frame and frame is None:
        frame = canonical_frame()
    model = build_aam(
        images,
        shapes,
        frame=frame,
        triangles=ibug68_reference()["triangles"] if frame is None else None,
        grey=grey,
        scheme=landmarker.scheme,
        info=info,
        # (The scores choose a portrait among the training frames only where no neutral
        # frame was chosen: another scheme than iBUG 68.)
        portrait_scores=(_portrait_scores([stats[i] for i in picks], landmarker.scheme)
                         if portrait is None else None),
        portrait=None if portrait is None else picks.index(portrait),
        **build_kwargs,
    )
    return model, Selection(indices, [stats[i] for i in picks], seen, rejected), images
