"""Feathered masks and in-place alpha blending of uint8 images (the compositing primitives).

Convention: images are ``(H, W, C)`` uint8 indexed ``[y, x, c]``; masks and alphas are ``(H, W)``
uint8 with 255 meaning opaque. The functions work on crops (views) so that a caller touches only
the face's bounding box of a full frame.
"""

from __future__ import annotations

import cv2
import numpy as np
from numba import njit

__all__ = ["alpha_blend", "feather_mask"]


def feather_mask(
    coverage: np.ndarray, radius: int, out: np.ndarray | None = None
) -> np.ndarray:
    """Soft alpha from a hard coverage mask: erode by ``radius`` px, then blur within ``radius``.

    The erosion (square kernel) is followed by two box blurs of half-width ``radius // 2``
    (a tent-like kernel, smoother than one box), so the alpha is 0 outside ``coverage`` -- the
    blur reaches no farther than the erosion went, and only drawn pixels are ever blended in --
    and rises smoothly to 255 about ``2 * radius`` px inside the border. Square kernels keep
    this O(1) per pixel in OpenCV.

    Parameters
    ----------
    coverage : (H, W) uint8
        255 where the foreground was drawn, 0 elsewhere.
    radius : int
        Feather half-width in pixels (0: the hard mask is returned as is).
    out : (H, W) uint8, optional
        Written in place (may be a view of a larger buffer).

    Returns
    -------
    (H, W) uint8 alpha.
    """
    if out is None:
        out = np.empty_like(coverage)
    radius = int(radius)
    if radius <= 0:
        np.copyto(out, coverage)
        return out
    kernel = np.ones((2 * radius + 1, 2 * radius + 1), dtype=np.uint8)
    # Zero border: pixels beyond the crop count as uncovered (the crop is the face's bounding box).
    cv2.erode(coverage, kernel, dst=out, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    half = max(radius // 2, 1)
    box = (2 * half + 1, 2 * half + 1)
    cv2.blur(out, box, dst=out, borderType=cv2.BORDER_CONSTANT)
    if 2 * half <= radius:
        cv2.blur(out, box, dst=out, borderType=cv2.BORDER_CONSTANT)
    return out


@njit(cache=True, nogil=True)
def _blend_kernel(dst, src, alpha, c):
    # c is passed as 1 or 3 literally by the caller's dispatch below so that the channel loop
    # has a constant trip count in each compiled variant (numba unrolls it: ~2x faster).
    h, w = alpha.shape
    for y in range(h):
        # Row views: numba then indexes contiguous rows.
        d = dst[y]
        s = src[y]
        al = alpha[y]
        for x in range(w):
            a = np.int32(al[x])
            if a == 0:
                continue
            b = 255 - a
            for k in range(c):
                # Rounded (src * a + dst * (255 - a)) / 255 in integers (exact for a = 255).
                v = np.int32(s[x, k]) * a + np.int32(d[x, k]) * b + 127
                d[x, k] = (v + (v >> 8) + 1) >> 8


@njit(cache=True, nogil=True)
def _blend3(dst, src, alpha):
    _blend_kernel(dst, src, alpha, 3)


@njit(cache=True, nogil=True)
def _blend_any(dst, src, alpha):
    _blend_kernel(dst, src, alpha, dst.shape[2])


def alpha_blend(dst: np.ndarray, src: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Blend ``src`` over ``dst`` in place: ``dst = (src * a + dst * (255 - a)) / 255``.

    Parameters
    ----------
    dst, src : (H, W, C) uint8
        Same shape; ``dst`` may be a view into a larger image.
    alpha : (H, W) uint8

    Returns
    -------
    dst
    """
    if dst.dtype != np.uint8 or src.dtype != np.uint8 or alpha.dtype != np.uint8:
        raise ValueError("alpha_blend works on uint8 images and alpha")
    if dst.shape != src.shape or dst.shape[:2] != alpha.shape or dst.ndim != 3:
        raise ValueError(
            f"shapes differ: dst {dst.shape}, src {src.shape}, alpha {alpha.shape}"
        )
    (_blend3 if dst.shape[2] == 3 else _blend_any)(dst, src, alpha)
    return dst
