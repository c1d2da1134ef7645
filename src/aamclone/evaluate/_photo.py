"""Photo ground truth for one-shot targets: a neutral photo driven to another person's smile,
compared with the person's own real smile.

For sets with each person photographed neutral and with an expression (the London Set's
``neutral/`` and ``smiling/``): the one-shot model of person *i*'s neutral photo is driven by
person *j*'s neutral-to-smile change (*j* another person, a one-shot model of *j*'s neutral
tracking *j*'s smile), and the clone is compared with *i*'s real smile: landmark error over the
inter-ocular distance after aligning on the eye corners and nose, identity (dlib embedding
distance to *i*'s neutral photo), sharpness against the photo. The unchanged neutral photo is
the baseline: a clone that moved nothing would score its error. A second reference bounds what
any driving of the mouth can reach: the neutral photo's error with its 20 mouth points counted
as exactly the real smile's. What that leaves is mostly the
jaw line and the brows, which differ between the two photos with the head's pose as much as
with the smile.

Convention: images are RGB uint8; points ``(68, 2)`` float ``(x, y)`` pixels.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from ..clone import Mapping
from ..landmarks import default_landmarker, interocular_distance
from ..model import apply_transform
from ..render import DrivingFrame, TargetScene
from ..training import build_one_shot, load_expression_basis
from ..video import IMAGE_SUFFIXES, read_image
from ._evaluate import face_hull_sharpness
from ._reenact import align_similarity

__all__ = ["PhotoTruth", "format_photo_truth", "photo_ground_truth", "photo_pairs"]


@dataclass(frozen=True)
class PhotoTruth:
    """One person's result. Errors are mean landmark distances over the IOD."""

    person: str
    driver: str
    error_clone: float
    error_neutral: float
    mouth_error_clone: float  # the same over the 20 mouth points only
    mouth_error_neutral: float
    identity_distance: float  # clone vs the person's neutral photo (dlib; < 0.6: the same)
    sharpness_ratio: float
    error_perfect_mouth: float = float("nan")  # the neutral photo's, its mouth counted exact

    @property
    def ratio(self) -> float:
        """Clone error over neutral-photo error (< 1: the clone is nearer the real smile)."""
        return self.error_clone / self.error_neutral if self.error_neutral > 0 else float("nan")

    @property
    def perfect_mouth_ratio(self) -> float:
        """:attr:`ratio` of the neutral photo with its mouth points counted as exactly the real
        smile's: what driving the mouth perfectly (and nothing else) would reach."""
        return (self.error_perfect_mouth / self.error_neutral
                if self.error_neutral > 0 else float("nan"))

    @property
    def mouth_ratio(self) -> float:
        """The same for the mouth's points."""
        return (self.mouth_error_clone / self.mouth_error_neutral
                if self.mouth_error_neutral > 0 else float("nan"))

    def to_dict(self) -> dict:
        return {**asdict(self), "ratio": self.ratio, "mouth_ratio": self.mouth_ratio,
                "perfect_mouth_ratio": self.perfect_mouth_ratio}


def photo_pairs(folder: str | os.PathLike, neutral: str = "neutral",
                expression: str = "smiling") -> list[tuple[str, Path, Path]]:
    """``(person, neutral photo, expression photo)`` for every person with both, matched by the
    part of the file name before the first ``_`` (the London Set's ``001_03.jpg`` and
    ``001_08.jpg``)."""
    folder = Path(folder)

    def by_person(sub: str) -> dict[str, Path]:
        return {p.stem.split("_")[0]: p for p in sorted((folder / sub).iterdir())
                if p.suffix.lower() in IMAGE_SUFFIXES}

    a, b = by_person(neutral), by_person(expression)
    return [(k, a[k], b[k]) for k in sorted(set(a) & set(b))]


#: The iBUG-68 mouth points.
MOUTH = slice(48, 68)


def _error(points: np.ndarray, truth: np.ndarray, which: slice = slice(None),
           exact: slice | None = None) -> float:
    """Mean landmark distance over the IOD after a similarity on the eye corners and nose
    (of the points ``which``; the points ``exact`` counted as exactly right)."""
    moved = apply_transform(align_similarity(points, truth, cv2.RANSAC), points)
    dist = np.linalg.norm(moved - truth, axis=1)
    if exact is not None:
        dist[exact] = 0.0
    return float(dist[which].mean() / interocular_distance(truth))


def photo_ground_truth(
    pairs: Sequence[tuple[str, Path, Path]],
    *,
    basis=None,
    method: str = "map-residual",
    landmarker=None,
    drivers: Sequence[tuple[str, Path, Path]] | None = None,
    on_person: Callable[[int, int], None] | None = None,
    keep_images: int = 0,
) -> tuple[list[PhotoTruth], list[tuple[np.ndarray, np.ndarray, np.ndarray]]]:
    """Drive each person's one-shot model with another person's neutral-to-smile change.

    Person ``k`` of ``pairs`` is driven by driver ``k + 1`` (cyclically) of ``drivers``
    (default: ``pairs`` itself, so that the driver is always someone else). Returns the
    results and, for the first ``keep_images`` people, ``(neutral, clone, real smile)`` images.
    """
    landmarker = landmarker or default_landmarker()
    basis = basis or load_expression_basis()
    drivers = list(drivers or pairs)
    faces: dict[Path, tuple[np.ndarray, np.ndarray | None]] = {}

    def face(path: Path):
        if path not in faces:
            image = read_image(path)
            found = landmarker(image)
            faces[path] = (image, None if found is None else found.points)
        return faces[path]

    results, images = [], []
    for k, (person, neutral_path, smile_path) in enumerate(pairs):
        if on_person is not None:
            on_person(k + 1, len(pairs))
        d_person, d_neutral, d_smile = drivers[(k + 1) % len(drivers)]
        if d_person == person:
            d_person, d_neutral, d_smile = drivers[(k + 2) % len(drivers)]
        neutral, n_pts = face(neutral_path)
        smile, s_pts = face(smile_path)
        d_img_n, d_pts_n = face(d_neutral)
        d_img_s, d_pts_s = face(d_smile)
        if any(p is None for p in (n_pts, s_pts, d_pts_n, d_pts_s)):
            continue  # no face in one of the four photos: nothing to compare
        target = build_one_shot(neutral, n_pts, basis=basis, name=str(neutral_path))
        source = build_one_shot(d_img_n, d_pts_n, basis=basis, name=str(d_neutral))
        mapping = Mapping.between(source, target, method)
        scene = TargetScene.from_image(target, neutral, n_pts,
                                       appearance_model=mapping.appearance_model)
        pose_s, p_s = source.shape_model.fit(d_pts_s, iterations=2)
        lam_s = source.appearance_model.project(source.sample(d_img_s, d_pts_s))
        shape, lam_t = mapping.apply(p_s, lam_s)
        clone = scene.render(shape, lam_t, None, source=DrivingFrame(d_img_s, d_pts_s))
        found = landmarker(clone)
        c_pts = found.points if found is not None else apply_transform(scene.pose, shape)
        e = (landmarker.embedding(clone, c_pts), landmarker.embedding(neutral, n_pts))
        results.append(PhotoTruth(
            person=person,
            driver=d_person,
            error_clone=_error(c_pts, s_pts),
            error_neutral=_error(n_pts, s_pts),
            mouth_error_clone=_error(c_pts, s_pts, MOUTH),
            mouth_error_neutral=_error(n_pts, s_pts, MOUTH),
            identity_distance=float(np.linalg.norm(e[0] - e[1])),
            sharpness_ratio=face_hull_sharpness(clone, c_pts)
            / max(face_hull_sharpness(neutral, n_pts), 1e-9),
            error_perfect_mouth=_error(n_pts, s_pts, exact=MOUTH),
        ))
        if len(images) < keep_images:
            images.append((neutral, clone.copy(), smile))
    return results, images


def format_photo_truth(results: Sequence[PhotoTruth], ratio_goal: float = 0.7,
                       identity_threshold: float = 0.6) -> str:
    """A per-person table and a summary line."""
    lines = ["person  driver  err neutral  err clone  ratio  mouth ratio  perfect mouth  "
             "identity  sharpness"]
    for r in results:
        lines.append(f"{r.person:<7} {r.driver:<7} {r.error_neutral:11.4f} {r.error_clone:10.4f} "
                     f"{r.ratio:6.2f} {r.mouth_ratio:12.2f} {r.perfect_mouth_ratio:14.2f} "
                     f"{r.identity_distance:9.3f} {r.sharpness_ratio:10.2f}")
    if results:
        ratios = np.array([r.ratio for r in results])
        ident = np.array([r.identity_distance for r in results])
        sharp = np.array([r.sharpness_ratio for r in results])
        lines.append(
            f"{len(results)} people: clone error <= {ratio_goal:g} x the neutral photo's for "
            f"{100 * np.mean(ratios <= ratio_goal):.0f}% (median ratio {np.median(ratios):.2f}, "
            f"mouth only {np.median([r.mouth_ratio for r in results]):.2f}); "
            f"recognised (distance < {identity_threshold:g}) "
            f"{100 * np.mean(ident < identity_threshold):.0f}%; "
            f"median sharpness ratio {np.median(sharp):.2f}")
        perfect = np.array([r.perfect_mouth_ratio for r in results])
        lines.append(
            f"reference: the neutral photo with its mouth counted as exactly the smile's reaches "
            f"<= {ratio_goal:g} for {100 * np.mean(perfect <= ratio_goal):.0f}% (median ratio "
            f"{np.median(perfect):.2f}); what it leaves is mostly the jaw line and brows")
    return "\n".join(lines)
