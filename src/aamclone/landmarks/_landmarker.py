"""The landmarker interface: face boxes, fitted landmarks, and a registry of implementations."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..errors import NoFaceError

__all__ = [
    "DEFAULT_LANDMARKER",
    "Box",
    "Embedder",
    "Landmarker",
    "Landmarks",
    "available_landmarkers",
    "default_embedder",
    "default_landmarker",
    "get_landmarker",
    "register_landmarker",
]


@dataclass(frozen=True)
class Box:
    """An axis-aligned face box in the package's pixel convention (pixel centres on integers).

    Attributes
    ----------
    left, top, right, bottom
        Edges in pixels; ``right``/``bottom`` are the coordinates of the last pixel inside, as in
        dlib (so a box covering pixels 10..89 has ``left=10, right=89``).
    score
        The detector's confidence for this box, or None if the box did not come from a detector
        run on the current image (e.g. one derived from points).
    """

    left: float
    top: float
    right: float
    bottom: float
    score: float | None = None

    @property
    def width(self) -> float:
        return self.right - self.left

    @property
    def height(self) -> float:
        return self.bottom - self.top

    @property
    def centre(self) -> tuple[float, float]:
        return (0.5 * (self.left + self.right), 0.5 * (self.top + self.bottom))

    @property
    def area(self) -> float:
        return max(self.width, 0.0) * max(self.height, 0.0)

    @classmethod
    def from_points(cls, points: np.ndarray, margin: float = 0.0,
                    score: float | None = None) -> Box:
        """The bounding box of ``(n, 2)`` points, grown by ``margin`` x its size on each side."""
        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 2 or not len(points):
            raise ValueError(f"expected (n, 2) points, got shape {points.shape}")
        (x0, y0), (x1, y1) = points.min(axis=0), points.max(axis=0)
        dx, dy = margin * (x1 - x0), margin * (y1 - y0)
        return cls(float(x0 - dx), float(y0 - dy), float(x1 + dx), float(y1 + dy), score)

    def scaled(self, factor: float) -> Box:
        """The box in an image resized by ``factor`` (centre convention: ``x' = (x+.5)f - .5``)."""
        f = float(factor)
        return Box((self.left + 0.5) * f - 0.5, (self.top + 0.5) * f - 0.5,
                   (self.right + 0.5) * f - 0.5, (self.bottom + 0.5) * f - 0.5, self.score)

    def iou(self, other: Box) -> float:
        """Intersection over union with another box (0 when disjoint)."""
        w = min(self.right, other.right) - max(self.left, other.left)
        h = min(self.bottom, other.bottom) - max(self.top, other.top)
        inter = max(w, 0.0) * max(h, 0.0)
        union = self.area + other.area - inter
        return inter / union if union > 0 else 0.0

    def as_array(self) -> np.ndarray:
        """``[left, top, right, bottom]`` as float64."""
        return np.array([self.left, self.top, self.right, self.bottom], dtype=np.float64)


@dataclass(frozen=True, eq=False)  # eq would compare arrays elementwise
class Landmarks:
    """Landmarks fitted to one face.

    Attributes
    ----------
    points
        ``(n, 2)`` float64 ``(x, y)`` pixels, ``(0, 0)`` at the centre of the top-left pixel.
    box
        A box re-derived from ``points`` the way the landmarker's detector would draw it; pass it
        as ``previous_box`` to follow the face into the next frame.
    quality
        Confidence in ``[0, 1]`` that a face is where the points are (see the landmarker), or
        None if the landmarker cannot tell.
    scheme
        Landmark scheme name, e.g. ``"ibug68"``.
    """

    points: np.ndarray
    box: Box
    quality: float | None
    scheme: str = "ibug68"


class Landmarker(ABC):
    """Automatic landmarks: find faces, fit points in a face box, follow a face through video.

    Implementations set :attr:`scheme` and :attr:`n_points` and implement :meth:`detect` and
    :meth:`fit`; :meth:`__call__` combines them. Images are ``(H, W, 3)`` RGB or ``(H, W)`` grey
    uint8 arrays.
    """

    scheme: str = "ibug68"
    n_points: int = 68
    #: Below this quality a tracked fit (``previous_box`` given) is rejected and the detector runs.
    min_quality: float = 0.5

    @abstractmethod
    def detect(self, image: np.ndarray) -> list[Box]:
        """Face boxes (with ``score``), best first; empty if there is no face."""

    @abstractmethod
    def fit(self, image: np.ndarray, box: Box) -> Landmarks:
        """Fit the landmarks to the face in ``box`` (a detector box or :meth:`box_from_points`)."""

    def load(self) -> None:
        """Load the model files now (otherwise on first use: e.g. before a process is forked
        that will use them, so that each child does not load them again). Default: nothing."""
        return None

    def box_from_points(self, points: np.ndarray) -> Box:
        """A box for :meth:`fit` from landmarks of the same scheme (default: their bounds)."""
        return Box.from_points(points)

    def __call__(self, image: np.ndarray, previous_box: Box | None = None) -> Landmarks | None:
        """Landmarks of the best face, or None if there is no face.

        With ``previous_box`` (e.g. ``previous.box`` from the last frame) the points are fitted
        in that box without running the detector; if that fit's quality is below
        :attr:`min_quality` (the face was lost), the detector runs on the whole image.
        """
        if previous_box is not None:
            tracked = self.fit(image, previous_box)
            if tracked.quality is None or tracked.quality >= self.min_quality:
                return tracked
        boxes = self.detect(image)
        return self.fit(image, boxes[0]) if boxes else None

    def require(self, image: np.ndarray, what: str = "the image") -> Landmarks:
        """Like ``self(image)`` but raise :class:`~aamclone.errors.NoFaceError` if no face."""
        found = self(image)
        if found is None:
            raise NoFaceError(f"no face found in {what}")
        return found


_REGISTRY: dict[str, Callable[..., Landmarker]] = {}


def register_landmarker(name: str, factory: Callable[..., Landmarker]) -> None:
    """Make ``get_landmarker(name, **kwargs)`` return ``factory(**kwargs)``."""
    _REGISTRY[name.lower()] = factory


def available_landmarkers() -> list[str]:
    """Names accepted by :func:`get_landmarker`."""
    return sorted(_REGISTRY)


#: The landmarker the package uses wherever none is given (models, tracking, evaluation).
DEFAULT_LANDMARKER = "dlib"


class Embedder(Protocol):
    """A face identity embedding: faces of one person lie near each other (the dlib
    landmarker is one: 128-d, same person under :data:`~aamclone.clone.DLIB_SAME_PERSON`)."""

    def embedding(self, image: np.ndarray, points: np.ndarray) -> np.ndarray:
        """The face's descriptor (d,) float64, from its landmarks ``points`` (n, 2)."""


def default_landmarker(**kwargs) -> Landmarker:
    """``get_landmarker(DEFAULT_LANDMARKER, **kwargs)``."""
    return get_landmarker(DEFAULT_LANDMARKER, **kwargs)


def default_embedder() -> Embedder:
    """The embedding the package's identity measures use (dlib's face recogniser)."""
    return default_landmarker()


def get_landmarker(name: str = DEFAULT_LANDMARKER, **kwargs) -> Landmarker:
    """Create a landmarker by name (``"dlib"``; others via :func:`register_landmarker`).

    Raises
    ------
    ValueError
        Unknown name.
    """
    try:
        factory = _REGISTRY[name.lower()]
    except KeyError:
        raise ValueError(f"unknown landmarker {name!r} (available: "
                         f"{', '.join(available_landmarkers())})") from None
    return factory(**kwargs)
