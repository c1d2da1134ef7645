"""The piecewise affine warp between a reference frame and images, both ways.

Convention: points are ``(n, 2)`` ``(x, y)`` pixels, ``(0, 0)`` at the centre of the top-left pixel.
"""

from __future__ import annotations

import cv2
import numpy as np

from . import _kernels
from ._frame import ReferenceFrame, triangle_affines

_ROW = 1024


def _as_hwc(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim == 2:
        image = image[:, :, None]
    if image.ndim != 3:
        raise ValueError(f"image must be (H, W) or (H, W, C), got shape {image.shape}")
    if image.dtype not in (np.uint8, np.float32):
        image = image.astype(np.float32)
    return np.ascontiguousarray(image)


def _as_points(points: np.ndarray, n: int) -> np.ndarray:
    points = np.ascontiguousarray(points, dtype=np.float64)
    if points.shape != (n, 2):
        raise ValueError(f"points must be ({n}, 2) for this mesh, got {points.shape}")
    return points


def warp_to_frame(
    image: np.ndarray, points: np.ndarray, frame: ReferenceFrame, out: np.ndarray | None = None
) -> np.ndarray:
    """Sample ``image`` into the reference frame: the shape-normalised face.

    Parameters
    ----------
    image : (H, W) or (H, W, C) array
        uint8 or float32 (other dtypes are converted to float32).
    points : (n, 2) float array
        The face's shape in ``image``, vertex for vertex with ``frame.points``.
    frame : ReferenceFrame
    out : (N, C) float32 array, optional
        Written in place if given.

    Returns
    -------
    (N, C) float32
        The value at each of ``frame.pixels``, bilinearly interpolated (clamped at image borders).
    """
    image = _as_hwc(image)
    points = _as_points(points, len(frame.points))
    n, ch = frame.n_pixels, image.shape[2]
    if out is not None and (out.shape != (n, ch) or out.dtype != np.float32):
        raise ValueError(f"out must be float32 {(n, ch)}, got {out.dtype} {out.shape}")
    # cv2.remap takes maps of at most 32767 columns: lay the pixel list out in rows of _ROW.
    rows = -(-n // _ROW)
    map_x = np.empty((rows, _ROW), dtype=np.float32)
    map_y = np.empty((rows, _ROW), dtype=np.float32)
    flat_x, flat_y = map_x.reshape(-1), map_y.reshape(-1)
    flat_x[n:] = -1.0  # the last row's tail, past the frame's pixels
    flat_y[n:] = -1.0
    _kernels.barycentric_map(frame.pixel_vertices, frame.pixel_barycentric, points, flat_x, flat_y)
    sampled = cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    sampled = sampled.reshape(rows * _ROW, ch)[:n]
    if out is None:
        return sampled.astype(np.float32)
    out[...] = sampled
    return out


def render_from_frame(
    frame_image: np.ndarray,
    frame: ReferenceFrame,
    points: np.ndarray,
    out: np.ndarray,
    coverage: np.ndarray | None = None,
    origin: tuple[int, int] = (0, 0),
) -> np.ndarray:
    """Draw a frame image (e.g. ``frame.to_image(appearance)``) into ``out`` at shape ``points``.

    Parameters
    ----------
    frame_image : (Hf, Wf, C) float32
        An image over the reference frame (see ``ReferenceFrame.to_image``).
    frame : ReferenceFrame
    points : (n, 2) float array
        Where the mesh goes, in the pixel coordinates of the full destination image.
    out : (H, W, C) uint8 or float32
        Destination, drawn into in place (uint8 values are rounded and clipped).
    coverage : (H, W) uint8, optional
        Set to 255 at every pixel drawn.
    origin : (x, y)
        The full-image pixel at ``out[0, 0]``: lets a caller render into a crop of a larger image.

    Returns
    -------
    coverage : (H, W) uint8
    """
    if frame_image.shape[:2] != frame.shape:
        raise ValueError(f"frame_image is {frame_image.shape[:2]}, the frame is {frame.shape}")
    source = _as_hwc(frame_image).astype(np.float32, copy=False)
    points = _as_points(points, len(frame.points))
    if out.ndim != 3 or out.shape[2] != source.shape[2]:
        raise ValueError(f"out must be (H, W, {source.shape[2]}), got {out.shape}")
    if coverage is None:
        coverage = np.zeros(out.shape[:2], dtype=np.uint8)
    ox, oy = int(origin[0]), int(origin[1])
    # Only the bounding box of the destination mesh (clipped to ``out``) is touched.
    lo = np.floor(points.min(axis=0)).astype(int) - (ox, oy)
    hi = np.ceil(points.max(axis=0)).astype(int) - (ox, oy)
    x0, y0 = max(lo[0], 0), max(lo[1], 0)
    x1, y1 = min(hi[0], out.shape[1] - 1), min(hi[1], out.shape[0] - 1)
    if x1 < x0 or y1 < y0:
        return coverage
    bh, bw = y1 - y0 + 1, x1 - x0 + 1
    tri_index = np.full((bh, bw), -1, dtype=np.int32)
    _kernels.scan_triangles(points, frame.triangles, ox + x0, oy + y0, tri_index)
    affines = triangle_affines(points, frame.points, frame.triangles)
    map_x = np.empty((bh, bw), dtype=np.float32)
    map_y = np.empty((bh, bw), dtype=np.float32)
    _kernels.affine_map(tri_index, affines, ox + x0, oy + y0, map_x, map_y)
    patch = cv2.remap(source, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    if patch.ndim == 2:
        patch = patch[:, :, None]
    _kernels.copy_covered(
        patch,
        tri_index,
        out[y0 : y1 + 1, x0 : x1 + 1],
        coverage[y0 : y1 + 1, x0 : x1 + 1],
        out.dtype == np.uint8,
    )
    return coverage
