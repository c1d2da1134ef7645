"""The person in a target frame, apart from the background: a matte and a clean background plate.

When the cloned head moves, the person (head, hair, neck, shoulders) should move over a
background that stays still, its straight lines straight. A :class:`TargetScene` therefore splits
its frame once into

* a **matte**: the person, segmented by GrabCut from the face's landmarks (the face for sure;
  hair above, neck and shoulders below as probable; the frame's border as background), feathered
  by a few pixels, with the strands of hair beside the head that GrabCut's small copy misses
  (STRAND_REACH) and its small holes filled;
* a **background plate**: the frame with the person filled in from the surrounding background
  (inpainting at reduced resolution), shown where the moving person uncovers it; everywhere
  else the plate is the frame itself, pixel for pixel.

Convention: points are ``(n, 2)`` float ``(x, y)`` pixels (iBUG 68 for the face prior; other
schemes use the points' convex hull); images RGB uint8 ``(H, W, 3)``; mattes uint8 ``(H, W)``,
255 the person.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..landmarks import face_axes, is_ibug68

__all__ = ["MATTE_VERSION", "background_plate", "beside_and_above_head", "head_outline",
           "person_matte"]

#: GrabCut and inpainting run on a copy at most this many pixels on its long side.
WORK_SIDE = 360
#: Strands of hair that GrabCut leaves out at that size (a wisp a pixel or two wide, a curl's
#: tip, a scrunchie) join the matte at full size: pixels this many face widths at most beyond
#: it, above the mouth (hair and ears, not a chair's back beside the shoulders), joined to it,
#: and unlike the background there. Left in the plate, they stayed behind as the head moved
#: (London 135_03's strands beside her cheek torn from her hair, a grey smudge inpainted from
#: them), and the plate showed them again where the head uncovered it.
STRAND_REACH = 0.12
#: ... unlike the background by this RGB distance at least, and this many times the
#: background's own variation beyond them (a textured background gives no strands).
STRAND_CONTRAST = (18.0, 4.0)
#: Holes in the matte smaller than this many face widths squared are filled.
HOLE_AREA = 0.02
#: The matte's edge is as opaque as the pixels there are the person's: within this many face
#: widths of the segmentation's edge (made at WORK_SIDE, then a hard edge at full size), a
#: pixel's opacity is where its colour lies between the background's and the person's nearby.
#: Opaque, the wisps at a hair's edge (their pixels half the wall's colour) moved with the
#: head as a grey band with a jagged outline over the plate (lp_d10 as lp_d3's target).
EDGE_REACH = 0.04
#: ... where those two colours differ by this RGB distance at least, and this many times the
#: background's own variation there (fully from twice that): otherwise the edge is kept.
EDGE_CONTRAST = (30.0, 4.0)
#: The version of what :func:`person_matte` and :func:`background_plate` make: a model's
#: portrait cache made by another is made again (see ``aamclone.training.with_portrait_cache``).
MATTE_VERSION = 3


def _shrink(image: np.ndarray, side: int) -> tuple[np.ndarray, float]:
    h, w = image.shape[:2]
    s = min(1.0, side / max(h, w))
    if s == 1.0:
        return image, 1.0
    return cv2.resize(image, (max(int(round(w * s)), 2), max(int(round(h * s)), 2)),
                      interpolation=cv2.INTER_AREA), s


def head_outline(points: np.ndarray, grow: float = 1.0) -> np.ndarray:
    """The head's outline ``(k, 2)`` float64 (a convex polygon), grown ``grow`` times about its
    centre: the hull of the 68 face ``points`` and of a forehead dome above the brows (the jaw
    line mirrored about the brows at 0.6 of its depth), so that hair above the face counts as
    head."""
    p = np.asarray(points, dtype=np.float64)
    brow = p[17:27, 1].mean()
    dome = p[0:17].copy()
    dome[:, 1] = brow - 0.6 * (dome[:, 1] - brow)
    head = np.vstack([p, dome])
    c = head.mean(axis=0)
    hull = cv2.convexHull(head.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    return (hull - c) * grow + c


def beside_and_above_head(points: np.ndarray, size: tuple[int, int], grow: float) -> np.ndarray:
    """The pixels ``(H, W)`` bool of a frame of ``size`` outside :func:`head_outline` grown
    ``grow`` times and above the chin (the lowest of the 68 ``points``): background and hair
    beside and above the head, but not the shoulders below it."""
    p = np.asarray(points, dtype=np.float64)
    head = np.zeros(size, np.uint8)
    cv2.fillConvexPoly(head, np.round(head_outline(p, grow)).astype(np.int32), 1)
    region = head == 0
    region[int(np.ceil(p[:, 1].max())):] = False
    return region


def person_matte(image: np.ndarray, points: np.ndarray, feather: float = 0.004) -> np.ndarray:
    """The person in ``image`` (face at ``points``) as a feathered uint8 matte (255 inside).

    ``feather`` is the blur of the matte's edge as a fraction of the face width.
    """
    h, w = image.shape[:2]
    small, s = _shrink(np.ascontiguousarray(image[:, :, :3]), WORK_SIDE)
    p = np.asarray(points, dtype=np.float64) * s
    sh, sw = small.shape[:2]
    face_w = float(np.ptp(p[:, 0]))
    face_h = float(np.ptp(p[:, 1]))
    top, bottom = float(p[:, 1].min()), float(p[:, 1].max())
    cx = float(p[:, 0].mean())
    mask = np.full((sh, sw), cv2.GC_PR_BGD, dtype=np.uint8)
    # Probable person: the head with its hair, the neck and shoulders widening to the bottom.
    head = np.array([[cx - 0.72 * face_w, bottom], [cx - 0.7 * face_w, top - 0.25 * face_h],
                     [cx - 0.4 * face_w, top - 0.7 * face_h],
                     [cx + 0.4 * face_w, top - 0.7 * face_h],
                     [cx + 0.7 * face_w, top - 0.25 * face_h], [cx + 0.72 * face_w, bottom]])
    body = np.array([[cx - 0.55 * face_w, bottom], [cx + 0.55 * face_w, bottom],
                     [cx + 1.9 * face_w, bottom + 1.2 * face_h], [cx + 2.4 * face_w, sh + face_h],
                     [cx - 2.4 * face_w, sh + face_h], [cx - 1.9 * face_w, bottom + 1.2 * face_h]])
    for poly in (head, body):
        cv2.fillPoly(mask, [np.round(poly).astype(np.int32)], cv2.GC_PR_FGD)
    # Sure person: the face itself (its hull, a little shrunk) and the neck under the chin.
    hull = cv2.convexHull(np.round(p).astype(np.int32)).reshape(-1, 2).astype(np.float64)
    c = hull.mean(axis=0)
    cv2.fillConvexPoly(mask, np.round((hull - c) * 0.9 + c).astype(np.int32), cv2.GC_FGD)
    # ... and the neck and upper chest below the chin: a person's clothes can look like the
    # wall, and a moving head over a still chest would tear at the collar.
    chest = np.array([[cx - 0.3 * face_w, bottom - 0.05 * face_h],
                      [cx + 0.3 * face_w, bottom - 0.05 * face_h],
                      [cx + 1.2 * face_w, bottom + 1.3 * face_h],
                      [cx + 1.3 * face_w, sh + face_h], [cx - 1.3 * face_w, sh + face_h],
                      [cx - 1.2 * face_w, bottom + 1.3 * face_h]])
    cv2.fillConvexPoly(mask, np.round(chest).astype(np.int32), cv2.GC_FGD)
    # Sure background: the top and side borders (the bottom is where shoulders leave the frame).
    b = max(2, int(round(0.02 * max(sh, sw))))
    mask[:b][mask[:b] != cv2.GC_FGD] = cv2.GC_BGD
    mask[:, :b][mask[:, :b] != cv2.GC_FGD] = cv2.GC_BGD
    mask[:, -b:][mask[:, -b:] != cv2.GC_FGD] = cv2.GC_BGD
    bgd = np.zeros((1, 65), np.float64)
    fgd = np.zeros((1, 65), np.float64)
    try:
        # GrabCut seeds its colour models with k-means from OpenCV's global RNG: seeded, the
        # same frame gives the same matte in every session (and every run of a test).
        cv2.setRNGSeed(0)
        cv2.grabCut(small, mask, None, bgd, fgd, 3, cv2.GC_INIT_WITH_MASK)
    except cv2.error:
        pass  # a degenerate image (e.g. flat): keep the prior
    person = np.where((mask == cv2.GC_FGD) | (mask == cv2.GC_PR_FGD), 255, 0).astype(np.uint8)
    # Keep the part connected to the face (GrabCut can pick up look-alike patches elsewhere).
    n, labels = cv2.connectedComponents(person)
    if n > 2:
        face_label = labels[int(np.clip(c[1], 0, sh - 1)), int(np.clip(c[0], 0, sw - 1))]
        if face_label > 0:
            person = np.where(labels == face_label, 255, 0).astype(np.uint8)
    person = cv2.resize(person, (w, h), interpolation=cv2.INTER_LINEAR)
    sigma = max(0.8, feather * face_w / s)
    person = cv2.GaussianBlur(person, (0, 0), sigma)
    matte = _holes_filled(np.maximum(person, _strands(image, person, points)), face_w / s)
    return _edge_alpha(image, matte, face_w / s)


def _holes_filled(matte: np.ndarray, face_w: float) -> np.ndarray:
    """``matte`` with its small holes (under HOLE_AREA face widths squared, apart from the
    frame's border) filled: the wall seen through a scrunchie's fold that its strands closed
    around showed the plate as a pale fleck."""
    _, labels, stats, _ = cv2.connectedComponentsWithStats((matte < 128).astype(np.uint8),
                                                           connectivity=4)
    h, w = matte.shape
    x, y, bw, bh, area = (stats[:, i] for i in range(5))
    small = (area < HOLE_AREA * face_w**2) & (x > 0) & (y > 0) & (x + bw < w) & (y + bh < h)
    small[0] = False  # (label 0: the matte itself)
    if not small[1:].any():
        return matte
    out = matte.copy()
    out[small[labels]] = 255
    return out


def _strands(image: np.ndarray, matte: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The strands of hair beside the matte (see STRAND_REACH) as a uint8 matte of their own:
    each pixel's opacity grows with its colour's distance from the background's there (a
    smooth estimate from the pixels beyond the matte) from half the threshold to the whole."""
    p = np.asarray(points, dtype=np.float64)
    face_w = float(np.ptp(p[:, 0]))
    reach, sigma = STRAND_REACH * face_w, max(1.0, 0.06 * face_w)
    # "Above the mouth" across the face (a tilted head's too); other schemes: image rows.
    ibug = is_ibug68(len(p))
    down = face_axes(p)[1] if ibug else np.array([0.0, 1.0])
    mouth = p[48:68].mean(axis=0) if ibug else p.mean(axis=0)
    h, w = matte.shape
    below = ((np.arange(w, dtype=np.float32)[None, :] - mouth[0]) * down[0]
             + (np.arange(h, dtype=np.float32)[:, None] - mouth[1]) * down[1])
    above = below < 0
    person = matte >= 128
    # All of it within the box of the person above the mouth, and as far beyond as it reaches
    # and the background's estimate looks.
    box = _padded_box(person & above, int(np.ceil(2 * reach + 3 * sigma)))
    if box is None:
        return np.zeros_like(matte)
    rgb = np.ascontiguousarray(image[box][:, :, :3]).astype(np.float32)
    person, above = person[box], above[box]
    beyond = (cv2.dilate(person.astype(np.uint8), np.ones((5, 5), np.uint8)) == 0)
    # The background where the person is: its pixels around, averaged (a normalised blur of
    # 0.06 face widths: it is smooth).
    background = _spread(rgb, beyond, sigma)
    unlike = np.sqrt(((rgb - background) ** 2).sum(axis=2))
    distance = cv2.distanceTransform((~person).astype(np.uint8), cv2.DIST_L2, 5)
    near = (distance > 0) & (distance <= reach) & above
    farther = (distance > reach) & (distance <= 2 * reach) & above
    floor, times = STRAND_CONTRAST
    noise = 1.4826 * float(np.median(unlike[farther])) if farther.any() else 0.0
    threshold = max(floor, times * noise)
    found = near & (unlike > threshold)
    # Only what hangs from the person (a speck of the wall apart from it is no strand).
    _, labels = cv2.connectedComponents((found | person).astype(np.uint8), connectivity=8)
    own = np.unique(labels[person])
    found &= np.isin(labels, own[own > 0])
    alpha = np.clip((unlike - 0.5 * threshold) / (0.5 * threshold), 0.0, 1.0) * found
    out = np.zeros_like(matte)
    out[box] = np.round(255 * alpha).astype(np.uint8)
    return out


def _padded_box(mask: np.ndarray, pad: int) -> tuple[slice, slice] | None:
    """The box (rows, columns) of ``mask``'s (h, w) set pixels grown by ``pad`` pixels and
    clipped to it; None where none is set."""
    ys, xs = np.nonzero(mask)
    if len(ys) == 0:
        return None
    h, w = mask.shape
    return (slice(max(int(ys.min()) - pad, 0), min(int(ys.max()) + pad + 1, h)),
            slice(max(int(xs.min()) - pad, 0), min(int(xs.max()) + pad + 1, w)))


def _spread(values: np.ndarray, known: np.ndarray, sigma: float) -> np.ndarray:
    """``values`` (h, w) or (h, w, 3) float32 where ``known`` (h, w) bool, averaged around
    every pixel (a normalised Gaussian blur of ``sigma`` pixels, on a copy small enough that
    ``sigma`` is 3 pixels there): a smooth estimate of them where they are not known."""
    h, w = known.shape
    shrink = min(1.0, 3.0 / sigma)
    size = (max(2, round(w * shrink)), max(2, round(h * shrink)))
    weight = known.astype(np.float32)
    sums = [cv2.GaussianBlur(cv2.resize(a, size, interpolation=cv2.INTER_AREA), (0, 0),
                             sigma * shrink)
            for a in (values * (weight if values.ndim == 2 else weight[:, :, None]), weight)]
    norm = np.maximum(sums[1], 1e-3)
    out = sums[0] / (norm if values.ndim == 2 else norm[:, :, None])
    return cv2.resize(out, (w, h), interpolation=cv2.INTER_LINEAR)


def _edge_alpha(image: np.ndarray, matte: np.ndarray, face_w: float) -> np.ndarray:
    """``matte`` with its edge's opacity measured (see EDGE_REACH): within EDGE_REACH face
    widths of the edge, how far each pixel's colour lies from the background's towards the
    person's there (smooth estimates from the pixels beyond the band on either side), where
    the two differ by EDGE_CONTRAST (fully from twice the first value) and the background is
    smooth there."""
    reach = max(2.0, EDGE_REACH * face_w)
    person = matte >= 128
    outside = cv2.distanceTransform((~person).astype(np.uint8), cv2.DIST_L2, 5)
    inside = cv2.distanceTransform(person.astype(np.uint8), cv2.DIST_L2, 5)
    band = ((outside > 0) & (outside <= reach)) | ((inside > 0) & (inside <= reach))
    box = _padded_box(band, int(np.ceil(4 * reach)))
    if box is None:
        return matte
    rgb = np.ascontiguousarray(image[box][:, :, :3]).astype(np.float32)
    band, outside, inside = band[box], outside[box], inside[box]
    sigma = 1.5 * reach
    back = outside > reach
    b = _spread(rgb, back, sigma)
    f = _spread(rgb, inside > reach, sigma)
    # The background's own variation there (its pixels against their estimate): a textured
    # wall does not say what of a pixel is the person's.
    diff = rgb - b
    sq = cv2.transform(diff * diff, np.ones((1, 3), np.float32))
    noise = np.sqrt(_spread(sq, back, sigma)[band])
    # The rest only in the band, pixel by pixel: (N, 3) colours.
    x, b, d = diff[band], b[band], (f - b)[band]
    dd = np.maximum((d * d).sum(axis=1), 1e-6)
    alpha = (x * d).sum(axis=1) / dd
    # Only a colour between the two is a mix of them (one off that line, or beyond the
    # background's, is something else: a lit strand, a picture's frame).
    off = np.sqrt(((x - alpha[:, None] * d) ** 2).sum(axis=1) / dd)
    mix = np.clip((0.35 - off) / 0.1, 0.0, 1.0) * np.clip((alpha + 0.25) / 0.1, 0.0, 1.0)
    floor, times = EDGE_CONTRAST
    threshold = np.maximum(floor, times * noise)
    sure = np.clip((np.sqrt(dd) - threshold) / threshold, 0.0, 1.0) * mix
    # (a measured opacity under 5% or over 95% is the background's or the person's noise)
    alpha = np.clip((alpha - 0.05) / 0.9, 0.0, 1.0)
    # Inside, the person grows opaque over the band whatever a pixel's colour: a strand lit as
    # bright as the wall within the hair is no hole in it.
    alpha = np.maximum(alpha, np.clip(inside[band] / reach, 0.0, 1.0))
    sub = matte[box].copy()
    old = sub[band].astype(np.float32) / 255.0
    sub[band] = np.round(255.0 * (old + sure * (alpha - old))).astype(np.uint8)
    out = matte.copy()
    out[box] = sub
    return out


def background_plate(image: np.ndarray, matte: np.ndarray) -> np.ndarray:
    """``image`` with the person (``matte`` > 0, grown a little) filled in from around it.

    Outside the grown matte the plate is ``image``, pixel for pixel. Inside, it is inpainted
    from the background around it (at reduced resolution), the matte's soft edge included: an
    edge left as it was would show the person's old outline as a ghost line when they move.
    """
    h, w = image.shape[:2]
    hole = (matte > 0).astype(np.uint8) * 255
    grow = max(3, int(round(0.01 * max(h, w))))
    hole = cv2.dilate(hole, np.ones((2 * grow + 1,) * 2, np.uint8))
    small, s = _shrink(np.ascontiguousarray(image[:, :, :3]), WORK_SIDE)
    small_hole = cv2.resize(hole, small.shape[1::-1], interpolation=cv2.INTER_NEAREST)
    small_hole = cv2.dilate(small_hole, np.ones((3, 3), np.uint8))
    filled = cv2.inpaint(small, small_hole, 5, cv2.INPAINT_TELEA)
    filled = cv2.resize(filled, (w, h), interpolation=cv2.INTER_LINEAR)
    plate = image[:, :, :3].copy()
    inside = hole > 0
    plate[inside] = filled[inside]
    return plate
