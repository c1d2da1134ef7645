"""Per-frame piecewise affine warps of whole images: a mesh over a frame, and meshes into boxes.

Two jobs of the cloning renderer live here, beside the warp between images and the reference
frame (``_impl``):

* :class:`GridWarp` moves a whole frame with a mesh laid over it (the face, a ring around it and
  fixed points on the background and border): computed on a coarse grid and interpolated, only
  the part that moves is resampled;
* :func:`rasterise` and :func:`sample_mesh` draw an image's mesh at new vertex positions into a
  box of a destination, in one resampling (any ``cv2`` interpolation), with caller-owned buffers
  so that nothing is allocated per frame.

Convention: points are ``(n, 2)`` float ``(x, y)`` pixels, x right, y down, ``(0, 0)`` at the
centre of the top-left pixel; images are indexed ``[y, x]`` (or ``[y, x, c]``).
"""

from __future__ import annotations

import cv2
import numpy as np
from numba import njit

from . import _kernels

__all__ = ["GridWarp", "rasterise", "sample_mesh"]


def rasterise(points: np.ndarray, triangles: np.ndarray, x0: int, y0: int,
              tri: np.ndarray) -> np.ndarray:
    """The triangle covering each pixel of a box (-1 where none), into ``tri``.

    ``tri`` (h, w) int32 is the box whose top-left pixel is ``(x0, y0)`` of the image in which
    ``points`` (n, 2) live; ``triangles`` (t, 3) index them. Returns ``tri``.
    """
    tri.fill(-1)
    _kernels.scan_triangles(points, triangles, int(x0), int(y0), tri)
    return tri


def sample_mesh(
    image: np.ndarray,
    src_points: np.ndarray,
    dst_points: np.ndarray,
    triangles: np.ndarray,
    tri: np.ndarray,
    x0: int,
    y0: int,
    out: np.ndarray,
    affines: np.ndarray,
    map_x: np.ndarray,
    map_y: np.ndarray,
    interpolation: int = cv2.INTER_LINEAR,
    border: int = cv2.BORDER_CONSTANT,
) -> np.ndarray:
    """Draw ``image``'s mesh (vertices ``src_points``) at ``dst_points`` into a box.

    Parameters
    ----------
    image : (H, W, C) uint8 or float32
        The source; its mesh has vertices ``src_points`` (n, 2) in its pixels.
    dst_points : (n, 2)
        Where the vertices go, in the pixels of the destination image.
    triangles : (t, 3) int32
    tri : (h, w) int32
        :func:`rasterise` of ``dst_points`` over the box at ``(x0, y0)``.
    out : (h, w, C)
        The box of the destination, written in place (uncovered pixels: 0 with the constant
        border).
    affines : (t, 2, 3) float64; map_x, map_y : (h, w) float32
        Scratch buffers.
    interpolation, border : int
        ``cv2.remap``'s flags (bicubic keeps more of a real image's detail than bilinear).
    """
    _kernels.triangle_affines_into(dst_points, src_points, triangles, affines)
    _kernels.affine_map(tri, affines, int(x0), int(y0), map_x, map_y)
    cv2.remap(image, map_x, map_y, interpolation, dst=out, borderMode=border)
    return out


@njit(cache=True, nogil=True)
def _coarse_displacement(tri_index, affines, step, eps, disp):
    """Displacement of the piecewise affine warp at the coarse pixels; their moving box.

    Coarse pixel ``(c, r)`` sits at full-resolution ``(s c + (s - 1) / 2, s r + (s - 1) / 2)``
    (cv2.resize's pixel-centre convention); ``affines`` (t, 2, 3) map a full-resolution
    destination position to its source position. ``disp[r, c] = source - destination`` (0 where
    no triangle covers the pixel). Returns the inclusive box ``(r0, r1, c0, c1)`` of the pixels
    that move by more than ``eps`` (``r0 > r1`` when nothing moves).
    """
    h, w = tri_index.shape
    half = (step - 1) / 2.0
    r0, r1, c0, c1 = h, -1, w, -1
    for r in range(h):
        y = step * r + half
        for c in range(w):
            t = tri_index[r, c]
            if t < 0:
                disp[r, c, 0] = 0.0
                disp[r, c, 1] = 0.0
                continue
            x = step * c + half
            dx = affines[t, 0, 0] * x + affines[t, 0, 1] * y + affines[t, 0, 2] - x
            dy = affines[t, 1, 0] * x + affines[t, 1, 1] * y + affines[t, 1, 2] - y
            disp[r, c, 0] = dx
            disp[r, c, 1] = dy
            if abs(dx) > eps or abs(dy) > eps:
                r0 = min(r0, r)
                r1 = max(r1, r)
                c0 = min(c0, c)
                c1 = max(c1, c)
    return r0, r1, c0, c1


class GridWarp:
    """The whole-frame piecewise affine warp, computed on a coarse grid and interpolated.

    A piecewise affine map is linear inside each triangle, so bilinear interpolation of its
    values at every ``step``-th pixel is exact away from triangle edges and within a fraction of
    a pixel near them -- the ring triangles are tens of pixels wide. The coarse triangles are
    found with the warp's own rasteriser; the upsampled map goes straight to ``cv2.remap`` in
    fixed point. Only the bounding box of the pixels that move is resampled; the rest of the
    frame is the original, bit for bit.
    """

    #: Displacements below this (pixels) count as still; cv2.remap resolves 1/32 px.
    EPS = 1.0 / 64.0

    def __init__(self, points: np.ndarray, triangles: np.ndarray, size: tuple[int, int],
                 step: int, eps: float | None = None) -> None:
        h, w = size
        self.step, self.size = int(step), (h, w)
        if eps is not None:
            self.EPS = float(eps)  # a coarser "still" (e.g. a layer composited over a plate)
        self.points = np.ascontiguousarray(points, dtype=np.float64)  # original positions
        self.triangles = np.ascontiguousarray(triangles, dtype=np.int32)
        hc, wc = -(-h // step), -(-w // step)
        self.tri_index = np.empty((hc, wc), dtype=np.int32)
        self.affines = np.zeros((len(self.triangles), 2, 3))
        self.disp = np.empty((hc, wc, 2), dtype=np.float32)
        ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
        self.identity = np.ascontiguousarray(np.dstack([xs, ys]))
        self.map = np.empty((h, w, 2), dtype=np.float32)
        self.map_xy = np.empty((h, w, 2), dtype=np.int16)
        self.map_frac = np.empty((h, w), dtype=np.uint16)

    def __call__(self, image: np.ndarray, points: np.ndarray, out: np.ndarray,
                 copy_rest: bool = True) -> tuple[int, int, int, int] | None:
        """Warp ``image`` from the mesh's original positions to ``points`` into ``out``.

        Pixels that do not move are copied from ``image`` unchanged (with ``copy_rest=False``
        they are left as they are in ``out``). Returns the box ``(y0, y1, x0, x1)`` that was
        resampled, or None if nothing moves.
        """
        s, (h, w) = self.step, self.size
        # Destination mesh in coarse pixel coordinates (inverse of x = s c + (s - 1) / 2).
        coarse_pts = (points - (s - 1) / 2.0) / s
        rasterise(coarse_pts, self.triangles, 0, 0, self.tri_index)
        # dest -> source
        _kernels.triangle_affines_into(points, self.points, self.triangles, self.affines)
        r0, r1, c0, c1 = _coarse_displacement(self.tri_index, self.affines, s, self.EPS,
                                              self.disp)
        if r0 > r1:
            if copy_rest:
                np.copyto(out, image)
            return None
        # Interpolation reaches one coarse pixel beyond the moving ones.
        y0, y1 = max((r0 - 1) * s, 0), min((r1 + 2) * s, h)
        x0, x1 = max((c0 - 1) * s, 0), min((c1 + 2) * s, w)
        # cv2.resize has the coarse pixel-centre convention assumed above (bilinear, edges
        # replicated); the map is displacement + pixel grid, in fixed point for cv2.remap
        # (what it converts float maps to internally anyway; faster with the conversion).
        cv2.resize(self.disp, (w, h), dst=self.map, interpolation=cv2.INTER_LINEAR)
        roi = cv2.add(self.map[y0:y1, x0:x1], self.identity[y0:y1, x0:x1],
                      dst=self.map[y0:y1, x0:x1])
        m1, m2 = cv2.convertMaps(roi, None, cv2.CV_16SC2, dstmap1=self.map_xy[y0:y1, x0:x1],
                                 dstmap2=self.map_frac[y0:y1, x0:x1])
        cv2.remap(image, m1, m2, cv2.INTER_LINEAR, dst=out[y0:y1, x0:x1],
                  borderMode=cv2.BORDER_REPLICATE)
        # The still rest (often nothing: in a close-up the whole frame moves a little).
        if copy_rest:
            out[:y0] = image[:y0]
            out[y1:] = image[y1:]
            out[y0:y1, :x0] = image[y0:y1, :x0]
            out[y0:y1, x1:] = image[y0:y1, x1:]
        return int(y0), int(y1), int(x0), int(x1)
