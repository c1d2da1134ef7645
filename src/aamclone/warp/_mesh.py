"""Per-frame piecewise affine warps of whole images: a mesh over a frame, and meshes into boxes.

Two jobs of the cloning renderer live here, beside the warp between images and the reference
frame (``_impl``):

* :class:`GridWarp` moves a whole frame with a mesh laid over it (the face, a ring around it and
  fixed points on the background and border): computed on a coarse grid and interpolated, only
  the part that moves is resampled; :meth:`GridWarp.over` moves a layer with a coverage channel
  (a person) the same way and composites it over a still plate, resampling only the bands of
  rows the layer can reach;
* :func:`rasterise` and :func:`sample_mesh` draw an image's mesh at new vertex positions into a
  box of a destination, in one resampling (any ``cv2`` interpolation), with caller-owned buffers
  so that nothing is allocated per frame.

Convention: points are ``(n, 2)`` float ``(x, y)`` pixels, x right, y down, ``(0, 0)`` at the
centre of the top-left pixel; images are indexed ``[y, x]`` (or ``[y, x, c]``).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numba import njit

from . import _kernels

__all__ = ["FineImage", "GridWarp", "rasterise", "row_extents", "sample_mesh"]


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
    border_value: float = 0.0,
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
        The box of the destination, written in place (uncovered pixels: ``border_value``
        with the constant border).
    affines : (t, 2, 3) float64; map_x, map_y : (h, w) float32
        Scratch buffers.
    interpolation, border : int
        ``cv2.remap``'s flags (bilinear is done in 1/32-pixel fixed point: twice as fast as
        OpenCV 5's floating-point bilinear; for a real image's detail, sample a
        :class:`FineImage` bilinearly rather than the image itself bicubically). A numba
        kernel that samples straight from the affines, without the maps, gives the same bytes
        but took 1.1 ms for a 265 x 248 face against 0.5 ms for this: cv2.remap's SIMD wins.
    """
    _kernels.triangle_affines_into(dst_points, src_points, triangles, affines)
    _kernels.affine_map(tri, affines, int(x0), int(y0), map_x, map_y)
    maps = (map_x, map_y)
    if interpolation == cv2.INTER_LINEAR:
        # Bilinear in fixed point (1/32 pixel), twice as fast as from float maps, which
        # OpenCV 5 interpolates in floating point; the conversion costs a tenth of that.
        maps = cv2.convertMaps(map_x, map_y, cv2.CV_16SC2)
    cv2.remap(image, *maps, interpolation, dst=out, borderMode=border,
              borderValue=(border_value,) * 4)
    return out


@dataclass(frozen=True, eq=False)
class FineImage:
    """A box of an image upsampled ``factor`` times (Lanczos), to be resampled bilinearly.

    Resampling a real image with a small warp softens it (bilinear) or rings (bicubic). Bilinear
    sampling of a copy upsampled 3x with Lanczos is more faithful than either: against the
    same faces resampled from 3x higher-resolution originals (six London Set photos, random
    similarities), the RMS error is 2.20 grey levels (bicubic 2.29, Lanczos 2.27, bilinear
    2.83, 2x upsampled 2.21) and the sharpness (Laplacian variance against the truth) 0.93
    (bicubic 0.91, 2x 0.83). It is also several times cheaper per frame than bicubic
    resampling: the upsampling is paid once.

    Bilinear sampling between its pixels still softens a little: at a half-pixel shift it
    averages two neighbours. ``sharpen`` (an unsharp mask of the fine copy, over half an
    original pixel) makes up for it, at the cost of a copy a little sharper than the
    original where it is sampled exactly at its pixels. On the same six photos' faces, 2x
    downsampled and moved by random similarities (up to 3 degrees, 3%, any sub-pixel shift)
    against the truth from the 2x originals, the Laplacian variance over the truth's, median,
    is 0.83 unsharpened, 0.91 at ``sharpen`` 0.15 and 0.95 at 0.2, with the RMS error 1.43,
    1.43 and 1.44 grey levels; the copy sampled at its own pixels reads 1.00, 1.12 and 1.17.

    Build it with :meth:`of`; :meth:`points` maps points of the original image into it.
    """

    image: np.ndarray  # (factor h, factor w, C) uint8
    factor: int
    x0: int  # the box's top-left pixel in the original image
    y0: int

    @classmethod
    def of(cls, image: np.ndarray, factor: int = 3, points: np.ndarray | None = None,
           margin: int = 4, sharpen: float = 0.0) -> FineImage:
        """``image`` upsampled, only the box around ``points`` (n, 2) grown by ``margin``
        pixels when given (a mesh over the image samples only inside its points' hull),
        and sharpened by ``sharpen`` (0: the original pixels kept exactly, see above)."""
        x0, y0, x1, y1 = _fine_box(image.shape, factor, points, margin)
        box = np.ascontiguousarray(image[y0:y1, x0:x1])
        fine = box if factor == 1 else cv2.resize(
            box, ((x1 - x0) * factor, (y1 - y0) * factor), interpolation=cv2.INTER_LANCZOS4)
        if sharpen > 0:
            if fine is box:
                fine = box.copy()
            blurred = cv2.GaussianBlur(fine, (0, 0), 0.5 * factor)
            cv2.addWeighted(fine, 1.0 + sharpen, blurred, -sharpen, 0.0, dst=fine)
        fine.setflags(write=False)
        return cls(fine, int(factor), x0, y0)

    def points(self, points: np.ndarray) -> np.ndarray:
        """Points (n, 2) of the original image in the fine image's pixels (pixel centres:
        ``x' = f (x - x0) + (f - 1) / 2``)."""
        f = self.factor
        return (np.asarray(points, dtype=np.float64) - (self.x0, self.y0)) * f + (f - 1) / 2.0


def _fine_box(shape: tuple, factor: int, points: np.ndarray | None,
              margin: int) -> tuple[int, int, int, int]:
    """The box ``(x0, y0, x1, y1)`` of an image of ``shape`` that :meth:`FineImage.of`
    upsamples."""
    if factor < 1:
        raise ValueError(f"factor must be at least 1, got {factor}")
    h, w = shape[:2]
    if points is None:
        return 0, 0, w, h
    pts = np.asarray(points, dtype=np.float64)
    x0 = max(int(np.floor(pts[:, 0].min())) - margin, 0)
    y0 = max(int(np.floor(pts[:, 1].min())) - margin, 0)
    x1 = min(int(np.ceil(pts[:, 0].max())) + margin + 1, w)
    y1 = min(int(np.ceil(pts[:, 1].max())) + margin + 1, h)
    if x1 <= x0 or y1 <= y0:
        raise ValueError("the points lie outside the image")
    return x0, y0, x1, y1


class LazyFineImage:
    """A :class:`FineImage` upsampled only when its :attr:`image` is first used.

    Its box (and so :meth:`points`) is known at once. A texture's exemplars are many and each
    takes about 4 ms to upsample (six targets' at start-up: 0.47 s), while a clip draws a few
    of them in its first frames. Two threads that first use it together both upsample it
    (the same pixels); the image is kept once made.
    """

    def __init__(self, image: np.ndarray, factor: int = 3, points: np.ndarray | None = None,
                 margin: int = 4, sharpen: float = 0.0) -> None:
        self.x0, self.y0, _, _ = _fine_box(image.shape, factor, points, margin)
        self.factor = int(factor)
        self._args: tuple | None = (image, factor, points, margin, sharpen)
        self._fine: FineImage | None = None

    @property
    def image(self) -> np.ndarray:
        fine = self._fine
        if fine is None:
            args = self._args
            if args is None:  # made meanwhile by another thread (_fine is set first)
                return self._fine.image
            fine = FineImage.of(*args)
            self._fine = fine
            self._args = None  # the original is not needed any more
        return fine.image

    points = FineImage.points


@njit(cache=True, nogil=True)
def _coarse_displacement(tri_index, affines, step, eps, disp, weights, source):
    """Displacement of the piecewise affine warp at the coarse pixels; their moving box.

    Coarse pixel ``(c, r)`` sits at full-resolution ``(s c + (s - 1) / 2, s r + (s - 1) / 2)``
    (cv2.resize's pixel-centre convention); ``affines`` (t, 2, 3) map a full-resolution
    destination position to its source position. ``disp[r, c] = source - destination`` (0 where
    no triangle covers the pixel), times ``weights[r, c]`` unless ``weights`` is empty; and
    ``source`` (h + 2, w + 2, 2), the source positions themselves with a ring of coarse pixels
    around the frame (their displacement their nearest's), so that interpolating it reaches
    every frame pixel. Returns the inclusive box ``(r0, r1, c0, c1)`` of the pixels that move
    by more than ``eps`` (``r0 > r1`` when nothing moves).
    """
    h, w = tri_index.shape
    half = (step - 1) / 2.0
    weighted = weights.shape[0] > 0
    r0, r1, c0, c1 = h, -1, w, -1
    for r in range(h):
        y = step * r + half
        for c in range(w):
            t = tri_index[r, c]
            if t < 0 or (weighted and weights[r, c] == 0.0):
                disp[r, c, 0] = 0.0
                disp[r, c, 1] = 0.0
                continue
            x = step * c + half
            dx = affines[t, 0, 0] * x + affines[t, 0, 1] * y + affines[t, 0, 2] - x
            dy = affines[t, 1, 0] * x + affines[t, 1, 1] * y + affines[t, 1, 2] - y
            if weighted:
                dx *= weights[r, c]
                dy *= weights[r, c]
            disp[r, c, 0] = dx
            disp[r, c, 1] = dy
            if abs(dx) > eps or abs(dy) > eps:
                r0 = min(r0, r)
                r1 = max(r1, r)
                c0 = min(c0, c)
                c1 = max(c1, c)
    for r in range(h + 2):
        y = step * (r - 1) + half
        rr = min(max(r - 1, 0), h - 1)
        for c in range(w + 2):
            x = step * (c - 1) + half
            cc = min(max(c - 1, 0), w - 1)
            source[r, c, 0] = x + disp[rr, cc, 0]
            source[r, c, 1] = y + disp[rr, cc, 1]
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
        self.source = np.empty((hc + 2, wc + 2, 2), dtype=np.float32)  # see _warp_block

    def pinned(self, mask: np.ndarray, fade: float = 0.0) -> np.ndarray:
        """Coarse weights ``(hc, wc)`` float32 that keep every pixel of ``mask`` (H, W) bool
        exactly still, for :meth:`over`'s ``pinned``.

        A weight is 0 at each coarse pixel that the interpolation of a masked pixel reads
        (those within ``step`` of it, by a margin) and rises linearly to 1 over ``fade`` pixels
        beyond (at once with ``fade`` 0), so that the motion ebbs away towards the mask instead
        of stopping at a seam.
        """
        h, w = self.size
        if mask.shape != (h, w):
            raise ValueError(f"mask must be {(h, w)}, got {mask.shape}")
        hc, wc = self.disp.shape[:2]
        if not mask.any():
            return np.ones((hc, wc), np.float32)
        s = self.step
        # Distance of every pixel to the mask; a coarse pixel is read within s (per axis) of
        # its centre, so within sqrt(2) (s + 1) in all.
        dist = cv2.distanceTransform(np.where(mask, 0, 255).astype(np.uint8), cv2.DIST_L2,
                                     cv2.DIST_MASK_PRECISE)
        rows = np.minimum(s * np.arange(hc) + (s - 1) // 2, h - 1)
        cols = np.minimum(s * np.arange(wc) + (s - 1) // 2, w - 1)
        d = dist[np.ix_(rows, cols)] - np.sqrt(2.0) * (s + 1)
        if fade <= 0:
            return np.ascontiguousarray(d > 0, dtype=np.float32)
        return np.ascontiguousarray(np.clip(d / fade, 0.0, 1.0), dtype=np.float32)

    def _moving_box(self, points: np.ndarray, pinned: np.ndarray | None = None
                    ) -> tuple[int, int, int, int] | None:
        """The coarse displacement for the mesh at ``points`` (into ``self.disp``; times the
        ``pinned`` weights if given) and the full-resolution box ``(y0, y1, x0, x1)`` it moves
        (None if nothing moves)."""
        s, (h, w) = self.step, self.size
        # Destination mesh in coarse pixel coordinates (inverse of x = s c + (s - 1) / 2).
        coarse_pts = (points - (s - 1) / 2.0) / s
        rasterise(coarse_pts, self.triangles, 0, 0, self.tri_index)
        # dest -> source
        _kernels.triangle_affines_into(points, self.points, self.triangles, self.affines)
        r0, r1, c0, c1 = _coarse_displacement(self.tri_index, self.affines, s, self.EPS,
                                              self.disp, _NO_WEIGHTS if pinned is None
                                              else pinned, self.source)
        if r0 > r1:
            return None
        # Interpolation reaches one coarse pixel beyond the moving ones.
        y0, y1 = max((r0 - 1) * s, 0), min((r1 + 2) * s, h)
        x0, x1 = max((c0 - 1) * s, 0), min((c1 + 2) * s, w)
        return int(y0), int(y1), int(x0), int(x1)

    def __call__(self, image: np.ndarray, points: np.ndarray, out: np.ndarray,
                 copy_rest: bool = True) -> tuple[int, int, int, int] | None:
        """Warp ``image`` from the mesh's original positions to ``points`` into ``out``.

        Pixels that do not move are copied from ``image`` unchanged (with ``copy_rest=False``
        they are left as they are in ``out``). Returns the box ``(y0, y1, x0, x1)`` that was
        resampled, or None if nothing moves.
        """
        box = self._moving_box(points)
        if box is None:
            if copy_rest:
                np.copyto(out, image)
            return None
        y0, y1, x0, x1 = box
        self._warp_block(image, y0, y1, x0, x1, out)
        # The still rest (often nothing: in a close-up the whole frame moves a little).
        if copy_rest:
            out[:y0] = image[:y0]
            out[y1:] = image[y1:]
            out[y0:y1, :x0] = image[y0:y1, :x0]
            out[y0:y1, x1:] = image[y0:y1, x1:]
        return box

    def over(self, layer: np.ndarray, plate: np.ndarray, points: np.ndarray, out: np.ndarray,
             extent: tuple[np.ndarray, np.ndarray], warped: np.ndarray,
             opaque: tuple[np.ndarray, int, int] | None = None,
             pinned: np.ndarray | None = None) -> int:
        """Warp a ``layer`` with a coverage channel from the mesh's positions to ``points`` and
        composite it over ``plate`` into ``out`` (a person over a still background).

        Where the warped layer equals the layer as it was, ``out`` is left as it is (the caller
        filled it with the original frame); elsewhere ``out = plate (1 - a) + colour a``, ``a``
        the warped coverage / 255. Only the pixels that can change are resampled: those within
        reach (the largest displacement) of the ``extent``, in bands of rows, less what
        ``opaque`` covers.

        Parameters
        ----------
        layer : (H, W, C + 1) uint8
            Colour and, last, coverage (255 opaque), at the mesh's original positions.
        plate : (H, W, C) uint8
            What shows where the layer does not cover.
        points : (M, 2)
            The mesh's new positions.
        out : (H, W, C) uint8
            Written in place.
        extent : ((H,) int32, (H,) int32)
            Per row, the columns ``[lo, hi)`` outside which the layer has no coverage and the
            plate equals ``out`` (:func:`row_extents` of coverage > 0 or plate changed).
        warped : (H, W, C + 1) uint8
            Scratch for the warped layer.
        opaque : (alpha, y0, x0), optional
            A uint8 alpha box at ``(x0, y0)`` of something drawn over ``out`` afterwards, fully
            where it is 255 (the face): those pixels are skipped.
        pinned : (hc, wc) float32, optional
            :meth:`pinned` weights: the pixels of its mask stay exactly as ``out`` has them
            (e.g. the background, with a head that keeps its pose).

        Returns
        -------
        The number of pixels resampled (0 if nothing moves).
        """
        h, w = self.size
        for name, img, ch in (("layer", layer, out.shape[2] + 1), ("plate", plate, out.shape[2]),
                              ("warped", warped, out.shape[2] + 1)):
            if img.shape != (h, w, ch) or img.dtype != np.uint8:
                raise ValueError(f"{name} must be uint8 {(h, w, ch)}, got {img.dtype} "
                                 f"{img.shape}")
        box = self._moving_box(points, pinned)
        if box is None:
            return 0
        y0, y1, x0, x1 = box
        s = self.step
        reach = int(np.ceil(np.abs(self.disp[y0 // s: -(-y1 // s), x0 // s: -(-x1 // s)]).max()))
        reach += 2  # bilinear taps and rounding
        alpha, ay, ax = (_NO_ALPHA, 0, 0) if opaque is None else opaque
        bands = _bands(extent[0], extent[1], y0, y1, x0, x1, reach, self.BAND, alpha,
                       int(ay), int(ax), self.MIN_HOLE)
        n = 0
        for ya, yb, xa, xb in bands:
            if xb > xa:
                self._warp_block(layer, ya, yb, xa, xb, warped)
                n += (yb - ya) * (xb - xa)
        _over_bands(out, plate, warped, layer, bands, alpha, int(ay), int(ax))
        return n

    #: Rows per band of :meth:`over` (each band's columns are its rows' extents).
    BAND = 48
    #: A band's columns that the opaque box covers in every row are skipped when this wide.
    MIN_HOLE = 24

    def _warp_block(self, image: np.ndarray, ya: int, yb: int, xa: int, xb: int,
                    dst: np.ndarray) -> None:
        """Resample ``image`` into ``dst[ya:yb, xa:xb]`` with the coarse source positions
        interpolated over that block only.

        The coarse block (with a margin of one cell, beyond which interpolation would replicate
        edges; :attr:`source` has a ring of cells around the frame for the blocks at its
        border) is resized by exactly ``step``: cv2.resize's pixel centres then fall where the
        coarse values were computed, ``s c + (s - 1) / 2``, whatever the frame's size (resizing
        the whole coarse grid to the frame's size would stretch it by ``ceil(w / s) s / w``).
        Bilinear interpolation of the positions is that of the displacements plus the pixel
        grid, exactly, without a full-resolution grid to add. The map goes to cv2.remap in
        fixed point (what it converts float maps to internally anyway; faster with the
        conversion)."""
        s = self.step
        # Source rows/columns (ring-padded) from the cell before ya to the one after yb - 1.
        ra, rb = ya // s, (yb - 1) // s + 3
        ca, cb = xa // s, (xb - 1) // s + 3
        block = cv2.resize(self.source[ra:rb, ca:cb], ((cb - ca) * s, (rb - ra) * s),
                           interpolation=cv2.INTER_LINEAR)
        oy, ox = ya - (ra - 1) * s, xa - (ca - 1) * s
        m1, m2 = cv2.convertMaps(block[oy: oy + yb - ya, ox: ox + xb - xa], None,
                                 cv2.CV_16SC2)
        cv2.remap(image, m1, m2, cv2.INTER_LINEAR, dst=dst[ya:yb, xa:xb],
                  borderMode=cv2.BORDER_REPLICATE)


_NO_ALPHA = np.zeros((0, 0), dtype=np.uint8)
_NO_WEIGHTS = np.zeros((0, 0), dtype=np.float32)


def row_extents(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row of a boolean ``mask`` (H, W), the columns ``[lo, hi)`` spanning its True pixels
    (``lo = hi = 0`` in an empty row), as int32 arrays (H,)."""
    mask = np.asarray(mask, dtype=bool)
    any_ = mask.any(axis=1)
    lo = np.where(any_, np.argmax(mask, axis=1), 0).astype(np.int32)
    hi = np.where(any_, mask.shape[1] - np.argmax(mask[:, ::-1], axis=1), 0).astype(np.int32)
    return lo, hi


@njit(cache=True, nogil=True)
def _bands(lo, hi, y0, y1, x0, x1, reach, band, alpha, ay0, ax0, min_hole):
    """GridWarp.over's blocks: ``(k, 4)`` int64 rows ``(ya, yb, xa, xb)``.

    Rows ``y0..y1`` in bands of ``band``; a band's columns are the extents of the rows within
    ``reach`` of it, grown by ``reach``, within ``x0..x1``. Where the ``alpha`` box is 255 over
    a run of at least ``min_hole`` columns in every row of a band (one run per row: the one
    through the middle of its 255s), the band is split in two around it. An empty band gives
    ``xa == xb``.
    """
    h = lo.shape[0]
    ah, aw = alpha.shape
    n_bands = max((y1 - y0 + band - 1) // band, 0)
    out = np.zeros((2 * n_bands, 4), dtype=np.int64)
    k = 0
    for bi in range(n_bands):
        ya = y0 + bi * band
        yb = min(ya + band, y1)
        a, b = 1 << 30, -1
        for yy in range(max(ya - reach, 0), min(yb + reach, h)):
            if hi[yy] > lo[yy]:
                a = min(a, lo[yy])
                b = max(b, hi[yy])
        xa, xb = max(a - reach, x0), min(b + reach, x1)
        if xb <= xa:
            out[k, 0], out[k, 1], out[k, 2], out[k, 3] = ya, yb, x0, x0
            k += 1
            continue
        # The run of 255s common to every row of the band, in frame columns.
        ha, hb = -(1 << 30), 1 << 30
        for y in range(ya, yb):
            r = y - ay0
            if r < 0 or r >= ah:
                ha, hb = 0, 0
                break
            first, last = -1, -1
            for c in range(aw):
                if alpha[r, c] == 255:
                    if first < 0:
                        first = c
                    last = c
            if first < 0:
                ha, hb = 0, 0
                break
            mid = (first + last) // 2
            if alpha[r, mid] != 255:
                ha, hb = 0, 0
                break
            s0 = mid
            while s0 > 0 and alpha[r, s0 - 1] == 255:
                s0 -= 1
            s1 = mid + 1
            while s1 < aw and alpha[r, s1] == 255:
                s1 += 1
            ha = max(ha, s0 + ax0)
            hb = min(hb, s1 + ax0)
        ha, hb = max(ha, xa), min(hb, xb)
        if hb - ha >= min_hole:
            out[k, 0], out[k, 1], out[k, 2], out[k, 3] = ya, yb, xa, ha
            out[k + 1, 0], out[k + 1, 1], out[k + 1, 2], out[k + 1, 3] = ya, yb, hb, xb
            k += 2
        else:
            out[k, 0], out[k, 1], out[k, 2], out[k, 3] = ya, yb, xa, xb
            k += 1
    return out[:k]


@njit(cache=True, nogil=True, inline="always")
def _over_pixel(d, p, wv, x, c):
    # Rounded (layer a + plate (255 - a)) / 255 in integers (exact at 0 and 255, which are
    # most of a matte and are copied).
    a = np.int32(wv[x, c])
    if a == 0:
        for k in range(c):
            d[x, k] = p[x, k]
    elif a == 255:
        for k in range(c):
            d[x, k] = wv[x, k]
    else:
        b = 255 - a
        for k in range(c):
            v = np.int32(wv[x, k]) * a + np.int32(p[x, k]) * b + 127
            d[x, k] = (v + (v >> 8) + 1) >> 8


@njit(cache=True, nogil=True)
def _over3(dst, plate, warped, w32, o32, bands, alpha, ay0, ax0):
    # Three colours and the coverage: a pixel of the layer is one uint32 (w32, o32), so "did
    # not move" is one comparison.
    ah, aw = alpha.shape
    for i in range(bands.shape[0]):
        ya, yb, xa, xb = bands[i, 0], bands[i, 1], bands[i, 2], bands[i, 3]
        for y in range(ya, yb):
            r = y - ay0
            in_alpha = 0 <= r < ah
            d, p, wv, wr, orow = dst[y], plate[y], warped[y], w32[y], o32[y]
            for x in range(xa, xb):
                if wr[x] == orow[x]:
                    continue  # the layer did not move here: dst keeps the frame
                q = x - ax0
                if in_alpha and 0 <= q < aw and alpha[r, q] == 255:
                    continue  # drawn over afterwards
                # _over_pixel written out: numba's inlining leaves its loops slow here (4x).
                a = np.int32(wv[x, 3])
                if a == 0:
                    d[x, 0], d[x, 1], d[x, 2] = p[x, 0], p[x, 1], p[x, 2]
                elif a == 255:
                    d[x, 0], d[x, 1], d[x, 2] = wv[x, 0], wv[x, 1], wv[x, 2]
                else:
                    b = 255 - a
                    for k in range(3):
                        v = np.int32(wv[x, k]) * a + np.int32(p[x, k]) * b + 127
                        d[x, k] = (v + (v >> 8) + 1) >> 8


@njit(cache=True, nogil=True)
def _over_any(dst, plate, warped, original, bands, alpha, ay0, ax0):
    ah, aw = alpha.shape
    c = dst.shape[2]
    for i in range(bands.shape[0]):
        ya, yb, xa, xb = bands[i, 0], bands[i, 1], bands[i, 2], bands[i, 3]
        for y in range(ya, yb):
            r = y - ay0
            in_alpha = 0 <= r < ah
            d, p, wv, o = dst[y], plate[y], warped[y], original[y]
            for x in range(xa, xb):
                q = x - ax0
                if in_alpha and 0 <= q < aw and alpha[r, q] == 255:
                    continue
                same = True
                for k in range(c + 1):
                    if wv[x, k] != o[x, k]:
                        same = False
                if not same:
                    _over_pixel(d, p, wv, x, c)


def _over_bands(dst, plate, warped, original, bands, alpha, ay0, ax0) -> None:
    """``dst = plate (1 - a) + warped[..., :C] a``, ``a = warped[..., C] / 255`` (uint8) over the
    ``bands`` blocks, except where ``warped`` equals ``original`` (there ``dst`` stays) and
    where the ``alpha`` box at ``(ax0, ay0)`` is 255."""
    if dst.shape[2] == 3 and warped.flags.c_contiguous and original.flags.c_contiguous:
        _over3(dst, plate, warped, warped.view(np.uint32)[..., 0],
               original.view(np.uint32)[..., 0], bands, alpha, ay0, ax0)
    else:
        _over_any(dst, plate, warped, original, bands, alpha, ay0, ax0)
