"""Exemplars: a person's real training frames, kept at the resolution their face had.

An AAM's appearance model is a PCA average: good for fitting and for the paper's rendering, but
eyes, teeth and glasses come out soft or doubled. A clone looks like real video of the target when
its detail comes from the target's real frames. The exemplars are those frames, cropped to the
face at native resolution, with their landmarks; the renderer (``aamclone.render``) takes the mouth
and the eyes of a clone from the exemplars whose shape and appearance are nearest the cloned ones,
warping each straight from its own pixels (one resampling, no upsampling).

Convention: ``points`` are ``(n, 2)`` float ``(x, y)`` pixels of each crop; ``shapes`` are the same
landmarks aligned into the model's reference frame; images are RGB uint8.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: Margin around the largest face box, as a fraction of its size, in every crop.
CROP_MARGIN = 0.12
#: Crops are at most this many pixels on a side (larger faces are scaled down).
MAX_SIDE = 640


@dataclass(frozen=True, eq=False)
class Exemplars:
    """Real face crops of a person, at native resolution.

    Attributes
    ----------
    images : (k, H, W, 3) uint8
        RGB crops around the face, one per exemplar (all the same size).
    points : (k, n, 2) float64
        Each crop's landmarks, in its pixels.
    shapes : (k, n, 2) float64
        The same landmarks aligned into the model's reference frame.
    """

    images: np.ndarray
    points: np.ndarray
    shapes: np.ndarray

    def __post_init__(self) -> None:
        im, p, s = self.images, self.points, self.shapes
        if im.dtype != np.uint8 or im.ndim != 4 or im.shape[3] != 3 or len(im) == 0:
            raise ValueError(f"exemplar images must be (k, H, W, 3) uint8, got {im.dtype} "
                             f"{im.shape}")
        for name, a in (("points", p), ("shapes", s)):
            if a.ndim != 3 or a.shape[2] != 2 or len(a) != len(im) or not np.all(np.isfinite(a)):
                raise ValueError(f"exemplar {name} must be finite (k, n, 2), got {a.shape}")
        if p.shape != s.shape:
            raise ValueError(f"exemplar points {p.shape} and shapes {s.shape} differ")

    def __len__(self) -> int:
        return len(self.images)

    @property
    def n_points(self) -> int:
        return int(self.points.shape[1])


def build_exemplars(
    images: Sequence[np.ndarray],
    image_points: Sequence[np.ndarray],
    frame_shapes: np.ndarray,
) -> Exemplars:
    """Crop ``images`` (RGB uint8, face at ``image_points``) around the face at native size.

    Every crop has the size of the largest face box plus :data:`CROP_MARGIN` (scaled down only
    beyond :data:`MAX_SIDE` pixels); parts outside an image are filled by its edge pixels.

    Parameters
    ----------
    images : sequence of (H, W, 3) uint8
    image_points : sequence of (n, 2)
        Each image's landmarks, in its pixels.
    frame_shapes : (k, n, 2)
        The same landmarks aligned into the model's reference frame.
    """
    import cv2

    pts = [np.asarray(p, dtype=np.float64) for p in image_points]
    sizes = np.array([np.ptp(p, axis=0) for p in pts])
    side = (1 + 2 * CROP_MARGIN) * sizes.max(axis=0)  # (w, h) of every crop
    shrink = min(1.0, MAX_SIDE / float(side.max()))
    cw, ch = (int(np.ceil(v * shrink)) + 1 for v in side)
    crops = np.empty((len(pts), ch, cw, 3), dtype=np.uint8)
    local = np.empty((len(pts), pts[0].shape[0], 2))
    for i, (im, p) in enumerate(zip(images, pts, strict=True)):
        im = np.asarray(im)
        if im.ndim == 2:
            im = np.repeat(im[:, :, None], 3, axis=2)
        centre = (p.min(axis=0) + p.max(axis=0)) / 2
        # crop pixel c <- image pixel (c - (cw - 1) / 2) / shrink + centre
        t = np.array([(cw - 1) / 2, (ch - 1) / 2]) - shrink * centre
        if shrink == 1:
            t = np.round(t)  # a whole-pixel shift: the crop is the image's pixels, unresampled
        m = np.array([[shrink, 0, t[0]], [0, shrink, t[1]]])
        crops[i] = cv2.warpAffine(np.ascontiguousarray(im[:, :, :3]), m, (cw, ch),
                                  flags=cv2.INTER_AREA if shrink < 1 else cv2.INTER_NEAREST,
                                  borderMode=cv2.BORDER_REPLICATE)
        local[i] = p @ m[:, :2].T + m[:, 2]
    return Exemplars(crops, local, np.asarray(frame_shapes, dtype=np.float64).copy())
