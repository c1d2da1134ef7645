"""Where the eyes look: the iris's position between each eye's landmarks.

Landmarks place the lids and the corners, not the iris, so a landmark shape does not say where
a face looks. :func:`iris_positions` finds the iris in the image: each eye is resampled into a
small patch aligned with its corners, and the iris is the darkest band of columns inside the
lids (sclera is bright; lashes and liner lie along the lids, which the patch's mask leaves out).

Convention: points are iBUG 68 ``(68, 2)`` float ``(x, y)`` pixels, x right, y down. An iris
position is ``(x, y)`` in eye widths (the corner-to-corner distance) in the eye's own axes: x along
the corners from the midpoint between them, towards the image's right (+0.5 is the corner on the
image's right), y at right angles to it, down, from the middle of the lids.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["gaze", "iris_positions"]

# The eye patch: PATCH_W x PATCH_H pixels over +-PATCH_X eye widths along the corners and
# +-PATCH_Y across them (enough for wide-open lids).
PATCH_W, PATCH_H = 40, 24
PATCH_X, PATCH_Y = 0.6, 0.36
#: The iris's band, in eye widths (an iris is about 0.4 to 0.5 eye widths across).
IRIS_BAND = 0.35
#: Eyes narrower than this (pixels), lids closer than this (eye widths) or with a contrast
#: inside the lids under this (grey levels, 10th to 90th percentile) give no position.
MIN_WIDTH = 6.0
MIN_OPENING = 0.12
MIN_CONTRAST = 15.0
# Each eye's landmarks, the corner on the image's left first: (corners), lid points.
_EYES = (((36, 39), slice(36, 42)), ((42, 45), slice(42, 48)))


def _patch_transform(left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, float]:
    """The (2, 3) patch -> image affine of the eye with corners ``left`` and ``right`` (image
    left and right), and the eye's width."""
    width = float(np.hypot(*(right - left)))
    u = (right - left) / max(width, 1e-9)
    v = np.array([-u[1], u[0]])  # down, for an upright face
    sx, sy = 2 * PATCH_X * width / PATCH_W, 2 * PATCH_Y * width / PATCH_H
    a = np.empty((2, 3))
    a[:, 0], a[:, 1] = u * sx, v * sy
    a[:, 2] = 0.5 * (left + right) - a[:, 0] * (PATCH_W / 2 - 0.5) - a[:, 1] * (PATCH_H / 2 - 0.5)
    return a, width


def iris_positions(image: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Each eye's iris position (see the module's convention).

    Parameters
    ----------
    image : (H, W, 3) RGB or (H, W) grey uint8
    points : (68, 2)
        The face's iBUG 68 landmarks in ``image``'s pixels.

    Returns
    -------
    (2, 2) float64
        Rows: the subject's right eye (on the image's left), then the left eye; NaN for an eye
        that is closed, too small or without an iris to see.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.shape != (68, 2):
        raise ValueError(f"expected (68, 2) iBUG landmarks, got {p.shape}")
    out = np.full((2, 2), np.nan)
    for e, ((i, j), lids) in enumerate(_EYES):
        a, width = _patch_transform(p[i], p[j])
        if not width >= MIN_WIDTH:
            continue
        # The eye's points in patch pixels; a closed eye has no iris to find.
        q = np.linalg.solve(a[:, :2], (p[lids] - a[:, 2]).T).T
        # (Lid pairs: points 1 and 5, 2 and 4 of each eye's six.)
        opening = 0.5 * ((q[5, 1] - q[1, 1]) + (q[4, 1] - q[2, 1])) * 2 * PATCH_Y / PATCH_H
        if not opening >= MIN_OPENING:
            continue
        patch = cv2.warpAffine(image, a, (PATCH_W, PATCH_H),
                               flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                               borderMode=cv2.BORDER_REPLICATE)
        if patch.ndim == 3:
            patch = cv2.cvtColor(patch, cv2.COLOR_RGB2GRAY)
        patch = patch.astype(np.float32)
        mask = np.zeros((PATCH_H, PATCH_W), np.uint8)
        cv2.fillConvexPoly(mask, np.round(q * 4).astype(np.int32), 1, cv2.LINE_8, 2)
        # One pixel in from the lids: their lashes and liner are as dark as an iris.
        inside = cv2.erode(mask, np.ones((3, 3), np.uint8)).astype(bool)
        if inside.sum() < 12:
            continue
        lo, hi = np.percentile(patch[inside], (10, 90))
        if hi - lo < MIN_CONTRAST:
            continue
        dark = np.clip((hi - patch) / (hi - lo), 0.0, 1.0) ** 2 * inside
        columns = dark.sum(axis=0)
        band = max(3, round(IRIS_BAND / (2 * PATCH_X) * PATCH_W))
        centre = int(np.argmax(np.convolve(columns, np.ones(band), "same")))
        c0, c1 = max(0, centre - band), min(PATCH_W, centre + band + 1)
        cols = columns[c0:c1]
        rows = dark[:, c0:c1].sum(axis=1)
        if cols.sum() <= 0 or rows.sum() <= 0:
            continue
        jx = float(np.arange(c0, c1) @ cols / cols.sum())
        iy = float(np.arange(PATCH_H) @ rows / rows.sum())
        out[e, 0] = ((jx + 0.5) / PATCH_W * 2 - 1) * PATCH_X
        out[e, 1] = (iy - float(q[:, 1].mean())) / PATCH_H * 2 * PATCH_Y
    return out


def gaze(image: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The face's gaze: the mean iris position of its eyes (``(2,)``, eye widths; see the
    module's convention), NaN when neither eye shows an iris."""
    pos = iris_positions(image, points)
    ok = np.isfinite(pos[:, 0])
    return pos[ok].mean(axis=0) if ok.any() else np.full(2, np.nan)
