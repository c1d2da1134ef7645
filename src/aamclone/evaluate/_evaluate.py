"""Evaluate clones from the *rendered frames*: expression transfer, identity, image quality.

Everything is measured by running the dlib 68-point landmarker (and dlib's face-recognition
embedding) on the frames themselves, not from model parameters, so a mapping that looks right in
parameter space but renders a face the detector cannot read scores badly.

Per frame, scale-free expression features from the 68 landmarks:

``mouth_opening``  inner-lip gap (mean of the three vertical inner-lip distances) / IOD
``mouth_width``    mouth-corner distance (48-54) / IOD
``eye_opening``    eyelid gap / eye width, mean of both eyes
``brow_height``    brow centre to eye centre distance / IOD, mean of both sides

and, from the images between the eye landmarks, ``gaze``: the horizontal iris position in eye
widths, mean of both eyes (:func:`~aamclone.landmarks.gaze`).

(IOD: inter-ocular distance between the eye centres.) Over a sequence, per feature: the Pearson
correlation between source and clone over time and the amplitude ratio ``std(clone) /
std(source)``. Identity: mean embedding distance of each clone frame to the target's real frames
and to the source's frames, and the fraction of clone frames recognised as the target (closer to
the target than to the source and within dlib's 0.6). Quality: sharpness (variance of the
Laplacian inside the face's landmark hull) of the clones relative to the target's real frames, and
the frames where no face was found in the clone.

Convention: images are RGB uint8 ``(H, W, 3)``; landmarks are ``(68, 2)`` ``(x, y)`` pixels.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from .._sampling import farthest_point_sample
from ..clone import DLIB_SAME_PERSON
from ..errors import AamcloneError, MediaError
from ..landmarks import (
    default_embedder,
    default_landmarker,
    eye_opening,
    gaze,
    interocular_distance,
    is_ibug68,
    mouth_opening_and_width,
)

__all__ = [
    "FEATURES",
    "GAZE",
    "CloneEvaluation",
    "FeatureAgreement",
    "evaluate_clone",
    "face_features",
    "face_gaze",
    "face_hull_sharpness",
    "pick_expression_frames",
    "format_evaluation",
]

#: The expression features, in report order.
FEATURES = ("mouth_opening", "mouth_width", "eye_opening", "brow_height")


def face_features(points: np.ndarray) -> np.ndarray:
    """The expression features :data:`FEATURES` of one face, as a ``(4,)`` float64 array.

    Parameters
    ----------
    points : (68, 2)
        iBUG 68-point landmarks (any position, scale and in-plane rotation: the features are
        ratios of distances).
    """
    p = np.asarray(points, dtype=np.float64)
    if not is_ibug68(p):
        raise ValueError(f"expected (68, 2) iBUG landmarks, got {p.shape}")
    iod = interocular_distance(p)
    if not iod > 0:
        return np.full(len(FEATURES), np.nan)

    brows = [
        np.hypot(*(p[17:22].mean(axis=0) - p[36:42].mean(axis=0))),
        np.hypot(*(p[22:27].mean(axis=0) - p[42:48].mean(axis=0))),
    ]
    return np.array([*mouth_opening_and_width(p), eye_opening(p), np.mean(brows) / iod])


#: The feature measured in the images, not the landmarks: where the eyes look (the mean of
#: both eyes' horizontal iris positions, eye widths; :func:`~aamclone.landmarks.gaze`).
GAZE = "gaze"


def face_gaze(images: Sequence[np.ndarray], points: Sequence[np.ndarray | None]) -> np.ndarray:
    """The horizontal gaze of each face (``(T,)``, eye widths, NaN where no face or iris)."""
    return np.array([np.nan if p is None else gaze(im, p)[0]
                     for im, p in zip(images, points, strict=True)])


#: Weights of the features (mouth opening and width, eye opening, brow height) in
#: :func:`pick_expression_frames`.
_PICK_WEIGHTS = np.array([1.0, 1.0, 0.5, 0.5])


def pick_expression_frames(features: dict[int, np.ndarray], n: int, min_gap: int = 15) -> list[int]:
    """Up to ``n`` frame indices whose expressions differ most, in frame order.

    ``features`` maps a frame index to its :data:`~aamclone.evaluate.FEATURES` vector (mouth
    opening, mouth width, eye opening, brow height). Features are scaled by their spread over
    the frames and weighted (mouth 1, eyes and brows 0.5); farthest-point sampling starts from
    the frame nearest the median (the most ordinary expression) and never takes a frame within
    ``min_gap`` frames of one already taken.
    """
    idx = np.array(sorted(i for i, f in features.items() if np.all(np.isfinite(f))))
    if len(idx) == 0 or n <= 0:
        return []
    x = np.stack([features[i] for i in idx])
    spread = x.std(axis=0)
    x = (x - np.median(x, axis=0)) / np.where(spread > 0, spread, 1.0) * _PICK_WEIGHTS
    chosen = farthest_point_sample(x, n, int(np.argmin(np.linalg.norm(x, axis=1))), idx,
                                   min_gap, distinct=False)
    return sorted(int(idx[c]) for c in chosen)


def face_hull_sharpness(image: np.ndarray, points: np.ndarray, shrink: float = 0.1) -> float:
    """Variance of the Laplacian of the grey image inside the face's landmark hull, at its
    native resolution (the clone-vs-real sharpness of ``evaluate`` and ``reenact``).

    The hull is shrunk towards its centroid by ``shrink`` (a fraction) so that the face's
    outline (and a compositing seam) does not count as detail.
    """
    grey = image if image.ndim == 2 else cv2.cvtColor(np.ascontiguousarray(image),
                                                      cv2.COLOR_RGB2GRAY)
    p = np.asarray(points, dtype=np.float64)
    c = p.mean(axis=0)
    hull = cv2.convexHull(((p - c) * (1.0 - shrink) + c).astype(np.float32)).astype(np.int32)
    mask = np.zeros(grey.shape, dtype=np.uint8)
    cv2.fillConvexPoly(mask, hull, 1)
    lap = cv2.Laplacian(grey, cv2.CV_32F, ksize=3)
    values = lap[mask > 0]
    return float(values.var()) if values.size > 1 else float("nan")


@dataclass(frozen=True)
class FeatureAgreement:
    """How one expression feature of the clone follows the source over time.

    Attributes
    ----------
    correlation : float
        Pearson correlation of the source's and the clone's feature over the frames where both
        faces were found (NaN if fewer than 3 such frames or a constant series).
    amplitude_ratio : float
        ``std(clone) / std(source)``: 1 is the source's range of motion, < 1 under-articulated.
    source_std, clone_std : float
    n_frames : int
        Frames used.
    """

    correlation: float
    amplitude_ratio: float
    source_std: float
    clone_std: float
    n_frames: int


@dataclass(frozen=True)
class CloneEvaluation:
    """The result of :func:`evaluate_clone` (format it with :func:`format_evaluation`).

    Attributes
    ----------
    features : dict
        Feature name -> :class:`FeatureAgreement`: those of :data:`FEATURES`, and
        :data:`GAZE`.
    n_frames : int
        Clone (= source) frames evaluated.
    no_face_frames : list of int
        Indices of clone frames in which no face was found.
    source_missing : list of int
        Indices of source frames in which no face was found.
    distance_to_target, distance_to_source : float
        Mean over clone frames of the mean embedding distance to the target's real frames and
        to the source's frames (NaN without embeddings).
    recognised_as_target : float
        Fraction of the clone frames with a face that are closer to the target than to the source
        and within ``threshold`` of the target; where source and target are one person
        (:attr:`same_person`), within ``threshold`` of the target alone.
    target_self_distance : float
        Mean distance between the target's real frames (the spread to compare with).
    source_target_distance : float
        Mean distance between the source's real frames and the target's.
    sharpness_ratio : float
        Mean face sharpness of the clones / that of the target's real frames.
    clone_sharpness, target_sharpness : float
    threshold : float
    per_frame : dict
        Arrays: ``source_features`` and ``clone_features`` ``(T, 4)`` (NaN where no face),
        ``source_gaze`` and ``clone_gaze``, ``distance_to_target``, ``distance_to_source``,
        ``sharpness`` ``(T,)``.
    """

    features: dict[str, FeatureAgreement]
    n_frames: int
    no_face_frames: list[int]
    source_missing: list[int]
    distance_to_target: float
    distance_to_source: float
    recognised_as_target: float
    target_self_distance: float
    sharpness_ratio: float
    clone_sharpness: float
    target_sharpness: float
    threshold: float
    per_frame: dict[str, np.ndarray] = field(repr=False)
    source_target_distance: float = float("nan")

    @property
    def same_person(self) -> bool:
        """Whether the source's real frames and the target's are one person (their mean
        embedding distance under :attr:`threshold`): a clone cannot then be told nearer one."""
        return bool(self.source_target_distance < self.threshold)

    def as_dict(self) -> dict:
        """Plain JSON-friendly numbers (no per-frame arrays)."""
        return {
            "features": {k: vars(v) for k, v in self.features.items()},
            "n_frames": self.n_frames,
            "no_face_frames": list(self.no_face_frames),
            "source_missing": list(self.source_missing),
            "distance_to_target": self.distance_to_target,
            "distance_to_source": self.distance_to_source,
            "recognised_as_target": self.recognised_as_target,
            "target_self_distance": self.target_self_distance,
            "source_target_distance": self.source_target_distance,
            "sharpness_ratio": self.sharpness_ratio,
            "clone_sharpness": self.clone_sharpness,
            "target_sharpness": self.target_sharpness,
            "threshold": self.threshold,
        }


Landmark = Callable[[np.ndarray], "np.ndarray | None"]
Embed = Callable[[np.ndarray, np.ndarray], np.ndarray]


def _embedder_of(landmarker):
    """The landmarker's own embedding when it has one (dlib's: its models are loaded), else
    the package's default embedder."""
    return landmarker if hasattr(landmarker, "embedding") else default_embedder()


def _default_tools() -> tuple[Landmark, Embed]:
    lm = default_landmarker()

    def find(image: np.ndarray) -> np.ndarray | None:
        found = lm(image)
        return None if found is None else found.points

    return find, _embedder_of(lm).embedding


def _agreement(src: np.ndarray, cln: np.ndarray) -> FeatureAgreement:
    ok = np.isfinite(src) & np.isfinite(cln)
    s, c = src[ok], cln[ok]
    n = int(ok.sum())
    s_std = float(s.std()) if n > 1 else float("nan")
    c_std = float(c.std()) if n > 1 else float("nan")
    corr = float("nan")
    if n >= 3 and s_std > 0 and c_std > 0:
        corr = float(np.corrcoef(s, c)[0, 1])
    ratio = c_std / s_std if n > 1 and s_std > 0 else float("nan")
    return FeatureAgreement(corr, ratio, s_std, c_std, n)


def _nanmean(x) -> float:
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else float("nan")


class FaceMemo:
    """dlib landmarks and embeddings, computed once per image (by identity) and reused: pass
    :meth:`points` and :meth:`embedding` to :func:`evaluate_clone` as its ``landmarker`` and
    ``embedder`` when the same source frames and real target frames are measured against
    several clones. The images are kept referenced so that their ids stay unique.
    """

    def __init__(self, landmarker=None, embedder=None) -> None:
        self.landmarker = landmarker or default_landmarker()
        self.embedder = embedder or _embedder_of(self.landmarker)
        self._points: dict[int, tuple[np.ndarray, np.ndarray | None]] = {}
        self._embeddings: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def points(self, image: np.ndarray) -> np.ndarray | None:
        hit = self._points.get(id(image))
        if hit is None or hit[0] is not image:
            found = self.landmarker(image)
            hit = (image, None if found is None else found.points)
            self._points[id(image)] = hit
        return hit[1]

    def embedding(self, image: np.ndarray, points: np.ndarray) -> np.ndarray:
        hit = self._embeddings.get(id(image))
        if hit is None or hit[0] is not image:
            hit = (image, self.embedder.embedding(image, points))
            self._embeddings[id(image)] = hit
        return hit[1]


def target_real_frames(model, name: str | None = None) -> tuple[list[np.ndarray], str]:
    """Real images of a target, the reference of its clones' identity and sharpness: its
    model's training frames when the model records a readable source, else its portrait.
    Returns ``(images, what they are)``."""
    from ..video import read_frames

    info = model.info or {}
    where, indices = info.get("source"), info.get("frames")
    if where and indices and Path(where).exists():
        try:
            frames = read_frames(where, indices)
            return [f.image for f in frames], f"{len(frames)} training frames of {where}"
        except MediaError as exc:
            label = f"target {name}: " if name else ""
            warnings.warn(f"{label}{exc}; using its portrait instead", stacklevel=2)
    if model.portrait is None:
        raise AamcloneError(f"target {name or ''}: the model has no real frame to compare with")
    return [model.portrait[0]], "the model's portrait"


def evaluate_clone(
    source_frames: Sequence[np.ndarray],
    clone_frames: Sequence[np.ndarray],
    target_frames: Sequence[np.ndarray],
    *,
    landmarker: Landmark | None = None,
    embedder: Embed | None = None,
    identity: bool = True,
    threshold: float = DLIB_SAME_PERSON,
) -> CloneEvaluation:
    """Measure a cloned sequence against its source and the target's real frames.

    Parameters
    ----------
    source_frames : sequence of (H, W, 3) uint8
        The source's frames that drove the clone.
    clone_frames : sequence of (H', W', 3) uint8
        The rendered clone frames, one per source frame.
    target_frames : sequence of (H'', W'', 3) uint8
        Real frames of the target (identity and sharpness reference); at least one.
    landmarker : callable, optional
        ``image -> (68, 2) points or None`` (a :class:`~aamclone.landmarks.Landmarker`, which
        returns ``Landmarks``, works too); default the dlib landmarker, detector on every frame,
        so a frame where the clone has no recognisable face is flagged.
    embedder : callable, optional
        ``(image, points) -> (128,)`` face descriptor; default dlib's ResNet embedding.
    identity : bool
        Compute embeddings (the slow part, ~0.1 s a face); False leaves identity numbers NaN.
    threshold : float
        Embedding distance under which two faces count as the same person (dlib: 0.6).
    """
    if len(source_frames) != len(clone_frames):
        raise ValueError(
            f"{len(source_frames)} source frames but {len(clone_frames)} clone frames"
        )
    if len(target_frames) == 0:
        raise ValueError("at least one real target frame is needed")
    if landmarker is None or (identity and embedder is None):
        default_lm, default_emb = _default_tools()
        landmarker = landmarker or default_lm
        embedder = embedder or default_emb

    n = len(clone_frames)
    src_pts = [_found_points(landmarker, f) for f in source_frames]
    cln_pts = [_found_points(landmarker, f) for f in clone_frames]
    tgt_pts = [_found_points(landmarker, f) for f in target_frames]
    features, per_frame = _expression_agreement(source_frames, src_pts, clone_frames, cln_pts)
    sharp, tgt_sharp = _sharpness(clone_frames, cln_pts, target_frames, tgt_pts)

    d_t, d_s = np.full(n, np.nan), np.full(n, np.nan)
    self_dist = cross_dist = float("nan")
    if identity:
        d_t, d_s, self_dist, cross_dist = _identity_distances(
            embedder, source_frames, src_pts, clone_frames, cln_pts, target_frames, tgt_pts)
    found = np.array([p is not None for p in cln_pts])
    # One person driving another clip of himself: nearer the target than the source means
    # nothing then, so within the threshold of the target is enough.
    one_person = cross_dist < threshold
    recognised = (d_t < threshold) & ((d_t < d_s) | ~np.isfinite(d_s) | one_person)
    frac = float(recognised[found].mean()) if identity and found.any() else float("nan")

    clone_sharp = _nanmean(sharp)
    return CloneEvaluation(
        features=features,
        n_frames=n,
        no_face_frames=[i for i, p in enumerate(cln_pts) if p is None],
        source_missing=[i for i, p in enumerate(src_pts) if p is None],
        distance_to_target=_nanmean(d_t),
        distance_to_source=_nanmean(d_s),
        recognised_as_target=frac,
        target_self_distance=self_dist,
        sharpness_ratio=clone_sharp / tgt_sharp if tgt_sharp > 0 else float("nan"),
        clone_sharpness=clone_sharp,
        target_sharpness=tgt_sharp,
        threshold=float(threshold),
        source_target_distance=cross_dist,
        per_frame={
            **per_frame,
            "distance_to_target": d_t,
            "distance_to_source": d_s,
            "sharpness": sharp,
        },
    )


def _found_points(landmarker: Landmark, image: np.ndarray) -> np.ndarray | None:
    """The landmarks ``landmarker`` finds on ``image`` (None: no face)."""
    found = landmarker(image)
    # Accept a Landmarker too (it returns Landmarks objects).
    return getattr(found, "points", found)


def _expression_agreement(source_frames: Sequence[np.ndarray],
                          src_pts: list[np.ndarray | None],
                          clone_frames: Sequence[np.ndarray], cln_pts: list[np.ndarray | None]
                          ) -> tuple[dict[str, FeatureAgreement], dict[str, np.ndarray]]:
    """How each expression feature (and the gaze) of the clone frames follows the source's,
    by name, and the features per frame (NaN where no face was found)."""
    nan4 = np.full(len(FEATURES), np.nan)
    src_feat = np.stack([nan4 if p is None else face_features(p) for p in src_pts])
    cln_feat = np.stack([nan4 if p is None else face_features(p) for p in cln_pts])
    features = {
        name: _agreement(src_feat[:, i], cln_feat[:, i]) for i, name in enumerate(FEATURES)
    }
    src_gaze = face_gaze(source_frames, src_pts)
    cln_gaze = face_gaze(clone_frames, cln_pts)
    features[GAZE] = _agreement(src_gaze, cln_gaze)
    return features, {"source_features": src_feat, "clone_features": cln_feat,
                      "source_gaze": src_gaze, "clone_gaze": cln_gaze}


def _sharpness(clone_frames: Sequence[np.ndarray], cln_pts: list[np.ndarray | None],
               target_frames: Sequence[np.ndarray], tgt_pts: list[np.ndarray | None]
               ) -> tuple[np.ndarray, float]:
    """The face sharpness of each clone frame (NaN where no face was found) and the mean of
    the target's real frames'."""
    sharp = np.array([
        np.nan if p is None else face_hull_sharpness(f, p)
        for f, p in zip(clone_frames, cln_pts, strict=True)
    ])
    tgt_sharp = _nanmean([
        face_hull_sharpness(f, p)
        for f, p in zip(target_frames, tgt_pts, strict=True) if p is not None
    ])
    return sharp, tgt_sharp


def _identity_distances(embedder, source_frames, src_pts, clone_frames, cln_pts,
                        target_frames, tgt_pts
                        ) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Per clone frame, the mean embedding distance to the target's real frames and to the
    source's (NaN where no face); the target frames' mean distance to each other, and the
    source frames' mean distance to the target's."""
    def embed_all(frames, pts):
        return [embedder(f, p) for f, p in zip(frames, pts, strict=True) if p is not None]

    n = len(clone_frames)
    d_t, d_s = np.full(n, np.nan), np.full(n, np.nan)
    self_dist = cross_dist = float("nan")
    e_t = embed_all(target_frames, tgt_pts)
    e_s = embed_all(source_frames, src_pts)
    e_t = np.stack(e_t) if e_t else None
    e_s = np.stack(e_s) if e_s else None
    if e_t is not None and e_s is not None:
        cross_dist = float(np.linalg.norm(e_s[:, None] - e_t[None], axis=2).mean())
    if e_t is not None and len(e_t) > 1:
        dd = np.linalg.norm(e_t[:, None] - e_t[None], axis=2)
        self_dist = float(dd[np.triu_indices(len(e_t), 1)].mean())
    for i, (f, p) in enumerate(zip(clone_frames, cln_pts, strict=True)):
        if p is None:
            continue
        e = embedder(f, p)
        if e_t is not None:
            d_t[i] = float(np.linalg.norm(e_t - e, axis=1).mean())
        if e_s is not None:
            d_s[i] = float(np.linalg.norm(e_s - e, axis=1).mean())
    return d_t, d_s, self_dist, cross_dist


def format_evaluation(ev: CloneEvaluation, title: str | None = None) -> str:
    """A plain-text table of a :class:`CloneEvaluation`."""
    lines = [] if title is None else [title, "=" * len(title)]
    lines.append(f"{'feature':<16}{'corr':>8}{'amp ratio':>11}{'src std':>10}{'clone std':>11}"
                 f"{'frames':>8}")
    for name, fa in ev.features.items():
        lines.append(f"{name:<16}{fa.correlation:>8.3f}{fa.amplitude_ratio:>11.3f}"
                     f"{fa.source_std:>10.4f}{fa.clone_std:>11.4f}{fa.n_frames:>8d}")
    lines.append("")
    lines.append(f"identity: distance to target {ev.distance_to_target:.3f} "
                 f"(target's own frames {ev.target_self_distance:.3f}), "
                 f"to source {ev.distance_to_source:.3f}; "
                 f"recognised as target {100 * ev.recognised_as_target:.0f}% "
                 f"(threshold {ev.threshold:g}"
                 + ("; source and target are one person" if ev.same_person else "") + ")")
    lines.append(f"sharpness: clone {ev.clone_sharpness:.1f} / target {ev.target_sharpness:.1f} "
                 f"= {ev.sharpness_ratio:.2f}")
    missing = ", ".join(map(str, ev.no_face_frames)) or "none"
    lines.append(f"frames: {ev.n_frames}; no face found in clone frames: {missing}")
    if ev.source_missing:
        lines.append(f"no face found in source frames: {', '.join(map(str, ev.source_missing))}")
    return "\n".join(lines)
