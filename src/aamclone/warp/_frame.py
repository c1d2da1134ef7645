"""The reference frame: a triangulated base mesh and the pixels inside it.

Every appearance vector is a list of the values of the reference frame's pixels, in the row-major
order of ``frame.pixels``. Models that share a reference frame therefore have appearance vectors
of the same length in the same space, which the parameter mapping (Eq. 3) needs.

Convention: ``points`` are ``(n, 2)`` ``(x, y)`` pixels of the frame image, ``(0, 0)`` at the centre
of its top-left pixel; ``frame.shape`` is ``(height, width)``.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from . import _kernels


def delaunay_triangles(points: np.ndarray) -> np.ndarray:
    """Delaunay triangulation of ``points`` (n, 2), as an int32 ``(t, 3)`` array, counter-clockwise.

    Counter-clockwise here means a positive signed area in (x right, y down) coordinates, i.e. the
    vertices run clockwise as seen on screen.
    """
    # Imported here: scipy.spatial takes 0.3 s to import, which a clone's start-up would wait
    # for before its tracking process can start (a scene's set-up needs it only after).
    from scipy.spatial import Delaunay

    points = np.asarray(points, dtype=np.float64)
    tri = Delaunay(points).simplices.astype(np.int32)
    return orient_triangles(points, tri)


def orient_triangles(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Reorder each triangle's vertices so its signed area on ``points`` is positive."""
    triangles = np.array(triangles, dtype=np.int32, copy=True)
    p = points[triangles]
    area = (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 1, 1] - p[:, 0, 1]) * (
        p[:, 2, 0] - p[:, 0, 0]
    )
    flip = area < 0
    triangles[flip] = triangles[flip][:, [0, 2, 1]]
    return triangles


def triangle_areas(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Signed areas (t,) of ``triangles`` on ``points`` (positive: the module's orientation)."""
    p = np.asarray(points, dtype=np.float64)[triangles]
    return 0.5 * (
        (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1])
        - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0])
    )


def barycentric(
    points: np.ndarray, triangles: np.ndarray, tri: np.ndarray, xs: np.ndarray, ys: np.ndarray
) -> np.ndarray:
    """Barycentric coordinates (k, 3) of pixels ``(xs, ys)`` in their triangles ``tri`` (k,)."""
    p = points[triangles[tri]]  # (k, 3, 2)
    v0 = p[:, 1] - p[:, 0]
    v1 = p[:, 2] - p[:, 0]
    v2 = np.stack([xs, ys], axis=1) - p[:, 0]
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    wb = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
    wc = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
    return np.stack([1.0 - wb - wc, wb, wc], axis=1)


def triangle_affines(src: np.ndarray, dst: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Per-triangle affine maps (t, 2, 3) taking each triangle of ``src`` onto that of ``dst``."""
    ps = src[triangles]  # (t, 3, 2)
    pd = dst[triangles]
    m = np.concatenate([ps, np.ones(ps.shape[:2] + (1,))], axis=2)  # rows [x y 1]
    # Solve m @ A^T = pd for each triangle; degenerate triangles get a zero map.
    det = np.linalg.det(m)
    ok = np.abs(det) > 1e-12
    out = np.zeros((len(triangles), 2, 3))
    out[ok] = np.transpose(np.linalg.solve(m[ok], pd[ok]), (0, 2, 1))
    return out


@dataclass(frozen=True, eq=False)
class ReferenceFrame:
    """A triangulated base mesh in a frame of ``shape = (height, width)`` pixels.

    Parameters
    ----------
    points : (n, 2) float array
        Mesh vertices in frame pixels.
    triangles : (t, 3) int array
        Vertex indices of each triangle.
    shape : (int, int)
        ``(height, width)`` of the frame image.
    """

    points: np.ndarray
    triangles: np.ndarray
    shape: tuple[int, int]

    def __post_init__(self) -> None:
        points = np.ascontiguousarray(self.points, dtype=np.float64)
        triangles = np.ascontiguousarray(self.triangles, dtype=np.int32)
        if points.ndim != 2 or points.shape[1] != 2 or len(points) < 3:
            raise ValueError(f"points must be (n >= 3, 2), got {points.shape}")
        if not np.all(np.isfinite(points)):
            raise ValueError("points must be finite")
        if triangles.ndim != 2 or triangles.shape[1] != 3 or len(triangles) == 0:
            raise ValueError(f"triangles must be (t, 3), got {triangles.shape}")
        if triangles.min() < 0 or triangles.max() >= len(points):
            raise ValueError("triangle vertex index out of range")
        h, w = (int(v) for v in self.shape)
        if h < 2 or w < 2:
            raise ValueError(f"frame shape must be at least 2x2, got {self.shape}")
        object.__setattr__(self, "points", points)
        object.__setattr__(self, "triangles", triangles)
        object.__setattr__(self, "shape", (h, w))
        points.setflags(write=False)
        triangles.setflags(write=False)

    @classmethod
    def from_shape(
        cls,
        points: np.ndarray,
        triangles: np.ndarray | None = None,
        n_pixels: int = 25_000,
        margin: int = 3,
    ) -> ReferenceFrame:
        """Place a shape in a frame so that its mesh covers about ``n_pixels`` pixels.

        The shape is scaled uniformly (its aspect kept) and translated so that its bounding box
        starts ``margin`` pixels from the top-left corner. ``triangles`` defaults to the Delaunay
        triangulation of the shape.
        """
        points = np.asarray(points, dtype=np.float64)
        if triangles is None:
            triangles = delaunay_triangles(points)
        triangles = orient_triangles(points, triangles)
        area = float(np.abs(triangle_areas(points, triangles)).sum())
        if area <= 0:
            raise ValueError("the shape's mesh has no area")
        scale = np.sqrt(n_pixels / area)
        scaled = (points - points.min(axis=0)) * scale + margin
        width, height = np.ceil(scaled.max(axis=0) + margin + 1).astype(int)
        return cls(scaled, triangles, (int(height), int(width)))

    # -- derived, computed once ------------------------------------------------------------
    @cached_property
    def _raster(self) -> tuple[np.ndarray, np.ndarray]:
        h, w = self.shape
        tri_index = np.full((h, w), -1, dtype=np.int32)
        _kernels.scan_triangles(self.points, self.triangles, 0, 0, tri_index)
        ys, xs = np.nonzero(tri_index >= 0)
        bary = np.zeros((h, w, 3), dtype=np.float64)
        bary[ys, xs] = barycentric(self.points, self.triangles, tri_index[ys, xs], xs, ys)
        return tri_index, bary

    @cached_property
    def mask(self) -> np.ndarray:
        """(H, W) bool: pixels whose centre lies inside the mesh."""
        m = self._raster[0] >= 0
        m.setflags(write=False)
        return m

    @cached_property
    def pixels(self) -> np.ndarray:
        """(N, 2) int ``(x, y)`` of the pixels inside the mesh, row-major order."""
        ys, xs = np.nonzero(self.mask)
        return np.stack([xs, ys], axis=1)

    @property
    def n_pixels(self) -> int:
        """N, the number of pixels inside the mesh (appearance vector length per channel)."""
        return int(self.pixels.shape[0])

    @cached_property
    def pixel_triangles(self) -> np.ndarray:
        """(N,) int32: the triangle each pixel lies in."""
        xs, ys = self.pixels[:, 0], self.pixels[:, 1]
        return np.ascontiguousarray(self._raster[0][ys, xs])

    @cached_property
    def pixel_barycentric(self) -> np.ndarray:
        """(N, 3) float64: each pixel's barycentric coordinates in its triangle."""
        xs, ys = self.pixels[:, 0], self.pixels[:, 1]
        return np.ascontiguousarray(self._raster[1][ys, xs])

    @cached_property
    def pixel_vertices(self) -> np.ndarray:
        """(N, 3) int32: the vertices of the triangle each pixel lies in (one lookup less a
        pixel for the per-frame warps)."""
        return np.ascontiguousarray(self.triangles[self.pixel_triangles], dtype=np.int32)

    @cached_property
    def _flat_index(self) -> np.ndarray:
        return np.flatnonzero(self.mask.ravel())

    @cached_property
    def _padding(self) -> tuple[np.ndarray, np.ndarray]:
        # Pixels within 2 px outside the mesh take the value of the nearest inside pixel, so that
        # bilinear sampling at the mesh border (when rendering) never mixes in undefined values.
        import cv2

        outside = (~self.mask).astype(np.uint8)
        dist, labels = cv2.distanceTransformWithLabels(
            outside, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL
        )
        band = (dist > 0) & (dist <= 2.5)
        # labels number the zero (inside) pixels; map label -> appearance-vector index.
        inside_labels = labels[self.mask]
        lut = np.zeros(labels.max() + 1, dtype=np.int64)
        lut[inside_labels] = np.arange(self.n_pixels)
        band_flat = np.flatnonzero(band.ravel())
        return band_flat, lut[labels.ravel()[band_flat]]

    @cached_property
    def key(self) -> str:
        """A short hash of the mesh, triangles and frame size: equal keys mean the same frame."""
        h = hashlib.sha256()
        h.update(np.round(self.points, 6).tobytes())
        h.update(self.triangles.tobytes())
        h.update(np.asarray(self.shape, dtype=np.int64).tobytes())
        return h.hexdigest()[:16]

    def same_as(self, other: ReferenceFrame) -> bool:
        """True if ``other`` has the same mesh, triangles and size (so vectors are comparable)."""
        return self.key == other.key

    # -- vectors <-> images ------------------------------------------------------------------
    def to_image(self, vector: np.ndarray, channels: int | None = None) -> np.ndarray:
        """Lay an appearance vector out as a float32 ``(H, W, C)`` frame image.

        ``vector`` is ``(N * C,)`` or ``(N, C)``. Outside the mesh the image is 0, except for a
        2-pixel band that repeats the nearest inside value (for clean bilinear sampling).
        """
        vector = np.asarray(vector, dtype=np.float32)
        if channels is None:
            channels = vector.shape[1] if vector.ndim == 2 else vector.size // self.n_pixels
        values = vector.reshape(self.n_pixels, channels)
        h, w = self.shape
        image = np.zeros((h * w, channels), dtype=np.float32)
        image[self._flat_index] = values
        band, src = self._padding
        image[band] = values[src]
        return image.reshape(h, w, channels)

    def to_vector(self, image: np.ndarray) -> np.ndarray:
        """The ``(N, C)`` values of a frame image at the pixels inside the mesh."""
        image = np.asarray(image)
        if image.shape[:2] != self.shape:
            raise ValueError(f"image is {image.shape[:2]}, the frame is {self.shape}")
        flat = image.reshape(self.shape[0] * self.shape[1], -1)
        return flat[self._flat_index]
