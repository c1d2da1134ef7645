"""Real-texture faces: the target's own pixels warped to the cloned shape, real mouths and eyes.

The paper renders ``A0 + A lam`` (Eq. 2). That PCA image is soft and, where the linearity
assumption fails (eyes, teeth, glasses), doubled. A scene with real texture renders a clone from
real pixels of the target instead, at native resolution and in one resampling (bilinear, of a
copy upsampled with Lanczos, :class:`~aamclone.warp.FineImage`):

* the **base** is the scene's own frame (the target's portrait), warped piecewise-affinely from its
  landmarks to the cloned shape: skin, glasses and hair keep their detail, and the face meets the
  warped background without a seam, since both are the same image. For one person
  (:attr:`RealTexture.base_choice`) it is the target's sharp real frame, the portrait or an
  exemplar, whose whole shape is nearest the clone's (see BASE_MARGIN);
* the **mouth** and each **eye** come from the target's exemplars (its real training frames,
  :class:`~aamclone.model.Exemplars`) nearest the clone in that region, each warped straight from
  its own pixels by its own landmarks: a mouth opens onto the target's own teeth, a blink closes
  the target's own lids, the eyes look where the driving eyes look. Nearness adds the
  region's shape distance and its appearance distance (the candidate's real pixels against the
  appearance model's ``A0 + A lam`` there), so teeth count, which landmarks do not show; the
  eyes' adds where the driving eyes look (their irises, found in the driving frame), so the
  clone looks where the driver looks.
  One exemplar is used at a time per region, changed only when another is clearly nearer: the
  mouth with a short cross-fade over frames, the eyes at once and both from one exemplar (a
  blend of two different eyes is a ghost, real gaze moves in jumps, and the two eyes move
  together); each exemplar is colour-matched to the base around the region, whose mask is
  feathered. Each is placed by its own landmarks only: registering it to the base where the
  masks meet (the translation, up to 0.035 IODs, that best matched the two there; they were
  0.7-2.6 px apart at 79 px between the eyes) moved the eyes with the brows and rims around
  them, and lowered self-reenactment on 8 of 11 clips (gaze r: lp_d18 0.46 -> 0.19).
  Where the base itself is nearest, it is used unchanged (in the eyes, its own pixels
  without the appearance model's change); a mouth unlike any exemplar's, or opened
  wider than the exemplar drawn, takes its inside (teeth, tongue) and the inner half of its
  lips from the driving frame, colour-matched to the clone's lips.

Convention: points are ``(n, 2)`` float ``(x, y)`` pixels, ``(0, 0)`` at the centre of the top-left
pixel; model shapes are in the model's reference-frame pixels; images RGB uint8.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import cv2
import numpy as np
from numba import njit

from ..landmarks import (
    IBUG68_REGIONS,
    eye_openings,
    interocular_distance,
    iris_positions,
    is_ibug68,
    mouth_opening,
)
from ..model import Exemplars, apply_transform, fit_similarity, prepare_image, similarity_scale
from ..warp import FineImage, LazyFineImage, ReferenceFrame, sample_mesh, warp_to_frame


@dataclass(frozen=True, eq=False)
class DrivingFrame:
    """The driving frame a clone is drawn from: its image (RGB uint8), its landmarks ``(n, 2)``
    and, when already found, where its eyes look (``irises``, as
    :func:`~aamclone.landmarks.iris_positions` gives them; found from the image otherwise)."""

    image: np.ndarray
    points: np.ndarray
    irises: np.ndarray | None = None

    def gaze(self) -> np.ndarray:
        """Where the driving eyes look, ``(2, 2)`` (NaN for an eye not found)."""
        return self.irises if self.irises is not None else iris_positions(self.image,
                                                                             self.points)


# The mouth's exemplar is chosen by both lips, its mask drawn around the outer.
_LIPS = (*IBUG68_REGIONS["outer_lips"].tolist(), *IBUG68_REGIONS["inner_lips"].tolist())
#: Regions of the iBUG 68-point scheme taken from exemplars: (landmarks that choose the
#: exemplar, landmarks the mask is drawn around, horizontal and vertical growth of that polygon
#: about its centre, feather as a fraction of the inter-ocular distance). Eyes are chosen by the
#: lids (and the appearance): the brows move skin above the mask, which the base follows.
EXEMPLAR_REGIONS = {
    "mouth": (_LIPS, tuple(IBUG68_REGIONS["outer_lips"].tolist()), 1.3, 1.5, 0.06),
    **{eye: (tuple(IBUG68_REGIONS[eye].tolist()), tuple(IBUG68_REGIONS[eye].tolist()), 1.5, 2.7,
             0.05) for eye in ("right_eye", "left_eye")},
}

#: Softness of the choice. A candidate's squared distance to the clone, per region, is its
#: shape distance (RMS point distance, inter-ocular distances) over SHAPE_SCALE plus its
#: appearance distance (RMS, grey levels) over APPEARANCE_SCALE, squared; one unit farther than
#: the nearest candidate gives weight exp(-1/2).
SHAPE_SCALE = 0.01
APPEARANCE_SCALE = 6.0
#: A region changes exemplar only when another candidate is nearer by this much (squared
#: distance units): no flicker between near-equals.
SWITCH_MARGIN = 2.0
#: Weights are smoothed over frames (exponentially, this much of the new frame's): a change
#: of mouth is a cross-fade over about three frames.
SMOOTHING = 0.6
#: ... but the eyes change at once: two eyes cross-faded show two irises where the gaze moved
#: (lp_d10's driven by her own second half were mid-fade in 32-40% of frames, doubled), and
#: real gaze moves in jumps. The clone's eyes change from frame to frame no more than the real
#: eyes do (95th percentile of the mean change in the eye boxes, lp_d10: 17.7 grey levels,
#: real 23.6; lp_d6: 16.4, real 18.6).
REGION_SMOOTHING = {"right_eye": 1.0, "left_eye": 1.0}
#: Regions chosen together, by their mean distance: both eyes come from one exemplar, since
#: gaze and lids move together (chosen apart, one eye looked ahead for two frames while the
#: other looked aside with the real ones: lp_d10, frames 303-304).
COUPLED = {"right_eye": "left_eye", "left_eye": "right_eye"}
#: When even the nearest exemplar's mouth is this far from the clone's (shape distance in
#: SHAPE_SCALE units), the inside of the mouth starts to come from the driving frame; beyond
#: the second value it comes from there alone.
SOURCE_MOUTH = (3.0, 6.0)
#: ... and also when the clone's mouth opens wider than the mouth drawn (the openings of the
#: chosen exemplars, by their weights) by the first value (inner-lip gap in IODs), fully from
#: the second: a half-open mouth stretched open shows no more teeth, only taller lips
#: (lp_d19's broad smiles, 0.18 IOD open, were rendered 0.11 open, by dlib, from his widest
#: exemplar, 0.14).
OPEN_DEFICIT = (0.01, 0.04)
#: The eyes' distance also counts where they look: the driving face's horizontal iris
#: positions (:func:`~aamclone.landmarks.iris_positions`, eye widths) against each
#: candidate's, less GAZE_TOLERANCE (about the estimate's noise from frame to frame), over
#: GAZE_SCALE, squared. Landmarks do not show gaze, and the appearance model, a PCA of the
#: whole face, shows little of it (self-reenactment, gaze correlation with the real frames:
#: franck 0.15 -> 0.86, lp_d3 0.24 -> 0.88, lp_d6 0.51 -> 0.82). The vertical position is
#: left out: it moves with the lids, which the shape distance already weighs (with it, eye
#: opening followed less: lp_d18 r 0.78 -> 0.61). A candidate whose iris is not found (lids
#: narrowed onto it) counts as GAZE_MISSING eye widths away (0.04 let franck's narrow-eyed
#: exemplars in whatever the gaze: his clones' gaze r 0.93 -> 0.36). The gaze costs some of
#: the lids' say: cross-person, eye-opening r fell (median 0.77 -> 0.67) as the gaze r rose
#: (0.36 -> 0.76). Capping the term at 9 units traded back (lp_d10's five pairs: eye-opening
#: r 0.66 -> 0.73, gaze r 0.90 -> 0.71): a clone that looks elsewhere is the worse miss.
GAZE_SCALE = 0.02
GAZE_TOLERANCE = 0.01
GAZE_MISSING = 0.1
#: Regions where the base, when it is chosen, is drawn from its own pixels over the face
#: (which has the appearance model's change added, see ``TargetScene``): that change, a PCA
#: of the whole face, moves an iris as a ghost, half here and half there.
BASE_REAL = ("right_eye", "left_eye")
#: Real pixels (the base and the exemplars) are resampled bilinearly from copies upsampled
#: this many times (:class:`~aamclone.warp.FineImage`): more faithful than bicubic resampling
#: of the originals, at the same sharpness, and a quarter of its cost per frame.
SUPERSAMPLE = 3
#: With :attr:`RealTexture.base_choice` (one person: the target is the driver), the face
#: itself, not only its mouth and eyes, comes from the target's real frame (the portrait or an
#: exemplar) whose whole shape is nearest the clone's: the cheeks and folds of a smile, the
#: foreshortening of a turned head. It changes only when another frame is nearer by BASE_MARGIN
#: (squared distance units, as SWITCH_MARGIN), cross-faded over about five frames
#: (BASE_SMOOTHING); a change at once was a pop, the face changing 2.6 times as much as between
#: other frames (lp_d19). Only frames at least BASE_SHARPNESS as sharp as the portrait in the
#: face (Laplacian variance, less the mouth and eyes) take part: lp_d9's soft frames closed more
#: of its gap but left its clone 0.62 as sharp as the real frames.
BASE_MARGIN = 20.0
BASE_SMOOTHING = 0.45
BASE_SHARPNESS = 0.9
#: A face's width in inter-ocular distances: the unit of a model without iBUG 68 eyes.
FACE_WIDTH_IODS = 2.5
#: Each region's ring (where an exemplar's colour is matched to the base's, and its
#: sharpness measured) reaches this much further out than the region.
RING_GROWTH = 1.35
#: Those colour gains (per channel, exemplar to base) are held to this range.
RING_GAIN = (0.7, 1.4)
#: A region whose base weight is above this is the base alone: not drawn.
BASE_ALONE = 0.98
#: A region's box reaches this many feather sigmas past its outline (the feather's tail).
FEATHER_REACH = 2.5

#: iBUG 68 inner lips, the polygon of the mouth's inside.
_INNER_LIPS = np.arange(60, 68)
#: How far into the lips the driving mouth is drawn (0: inside the inner lips only; 1: out to
#: the outer lips). dlib reads a lip over shown teeth at the teeth's outer edge: the inner
#: half of a driver's lips holds the edges of its teeth and the wet inside of its lips, which
#: the target's shut lips, stretched open, do not have (lp_d6's teeth and tongue showed as
#: tongue between two swollen lips). With half the lips the driver's, colour-matched, the
#: target keeps its lips' outline and colour. 30 London photos x lp_d18, lp_d6, lp_d3 (with
#: MOUTH_SIZE_GAIN): pairs meeting the mouth-amplitude goal 48 -> 63, mouth shape 27 -> 36,
#: every goal 18 -> 28, sharpness 83 -> 77 (median 0.86 both: the driving video's lips are
#: softer than a photo's). 56 video pairs: mouth amplitude 48 -> 54, shape 41 -> 49.
LIP_REACH = 0.5


def _lip_pairs() -> np.ndarray:
    """``(12, 68)``: each of the outer lips' 12 points (48-59) paired with the point of the
    inner lips (60-67) as far along the upper or the lower lip (corners with corners)."""
    w = np.zeros((12, 68))
    for ks, inner in ((range(0, 7), (60, 61, 62, 63, 64)), (range(6, 13), (64, 65, 66, 67, 60))):
        for j, k in enumerate(ks):
            t = j * (len(inner) - 1) / (len(ks) - 1)
            i = min(int(t), len(inner) - 2)
            row = w[k % 12]
            row[:] = 0.0
            row[inner[i]] += 1.0 - (t - i)
            row[inner[i + 1]] += t - i
    return w


_LIP_PAIRS = _lip_pairs()


def driving_mouth_polygon(face: np.ndarray, reach: float = LIP_REACH) -> np.ndarray:
    """The polygon ``(12, 2)`` that the driving mouth is drawn in, for iBUG 68 points ``face``
    ``(68+, 2)``: ``reach`` of the way from the inner lips (0) to the outer lips (1)."""
    return (1.0 - reach) * (_LIP_PAIRS @ face[:68]) + reach * face[48:60]


#: The regions that are eyes, and which row of :func:`iris_positions` each is.
_EYE_REGIONS = {"right_eye": 0, "left_eye": 1}
#: An eye is drawn from a candidate whose lids are open about as far as the clone's: one
#: opened or shut by more than EYE_STRETCH (lid gap over eye width; about 0.3 open, under 0.1
#: shut) costs ((difference - EYE_STRETCH) / EYE_STRETCH_SCALE) squared. Without it, between two
#: people the appearance term chose vr5's blink (opening 0.20) for every frame of
#: cap13_edit2's open eyes (0.33): warped open, its shut lids smeared into a dark blur with no
#: iris behind her glasses.
EYE_STRETCH = 0.05
EYE_STRETCH_SCALE = 0.01


@dataclass
class _Region:
    name: str
    outline: np.ndarray  # landmarks the mask is drawn around
    growth: tuple[float, float]
    feather: float  # fraction of the IOD
    choose: np.ndarray  # landmarks that choose the exemplar
    candidates: np.ndarray  # (K + 1, 2 * len(choose)) centred shapes / IOD; row 0 = the base
    app_index: np.ndarray  # indices into appearance vectors of the region's frame pixels
    app_candidates: np.ndarray  # (K + 1, len(app_index)) the candidates' real values there
    gains: np.ndarray  # (K, 3) colour gain of each exemplar to the base around the region
    weights: np.ndarray | None = None  # (K + 1,) last frame's smoothed weights
    winner: int | None = None  # the candidate the weights move towards


@njit(cache=True, nogil=True)
def _accumulate(acc, patch, tri, gain):
    """``acc += gain * patch`` where a triangle covers the pixel (``gain`` (3,))."""
    h, w = tri.shape
    for y in range(h):
        for x in range(w):
            if tri[y, x] < 0:
                continue
            for c in range(3):
                acc[y, x, c] += gain[c] * patch[y, x, c]


@njit(cache=True, nogil=True)
def _finish(dst, acc, alpha, tri, total):
    """``dst = dst (1 - a total) + a acc`` with ``a = alpha / 255`` where covered (in place)."""
    h, w = tri.shape
    for y in range(h):
        for x in range(w):
            a = alpha[y, x] / 255.0
            if a <= 0.0 or tri[y, x] < 0:
                continue
            keep = 1.0 - a * total
            for c in range(3):
                v = dst[y, x, c] * keep + a * acc[y, x, c]
                dst[y, x, c] = np.uint8(min(max(v + 0.5, 0.0), 255.0))


@njit(cache=True, nogil=True)
def _lip_means(clone, source, lips, inner, tri):
    """Where ``lips`` > 128, ``inner`` < 128 and a triangle covers: the number of pixels and
    the mean colours (3,) of ``clone`` and ``source`` there."""
    a = np.zeros(3)
    b = np.zeros(3)
    n = 0
    for y in range(tri.shape[0]):
        for x in range(tri.shape[1]):
            if lips[y, x] > 128 and inner[y, x] < 128 and tri[y, x] >= 0:
                n += 1
                for c in range(3):
                    a[c] += clone[y, x, c]
                    b[c] += source[y, x, c]
    if n > 0:
        a /= n
        b /= n
    return n, a, b


#: The driving mouth's colour is made the clone's from lips to lips: a brightness gain (luma
#: ratio) held to MOUTH_LIGHT and a tint per channel (each channel's ratio over the brightness
#: gain) held to MOUTH_TINT, the brightness faded out on bright pixels, the tint on the
#: mouth's teeth, its brightest (see ``_blend_faded``). lp_d6
#: (pale lips in white light) onto lp_d3 (brown lips, orange light): per-channel ratios (0.69,
#: 0.56, 0.38). Each held to 0.7 on its own and faded like the brightness, as before, they
#: were a grey 0.7 that her pale tongue hardly took: a cold lavender tongue in a warm face.
#: With the tint on teeth as well, lp_d18's cream teeth turned mint green on a pale-lipped
#: photo (130_03); faded out by grey alone, lp_d3's dim teeth still did on vr4.
MOUTH_LIGHT = (0.5, 1.6)
MOUTH_TINT = (0.75, 1.33)
_LUMA = np.array([0.299, 0.587, 0.114])


def _teeth_greys(patch: np.ndarray, inner: np.ndarray) -> tuple[float, float]:
    """``(lo, hi)`` greys (0-1) of the inner mouth ``patch`` (where ``inner`` > 128) from which
    a pixel starts to count as its teeth and fully does: its median and 95th percentile (the
    teeth are the brightest of a mouth, whatever the light)."""
    grey = patch[inner > 128].mean(axis=1) / 255.0
    if grey.size < 8:
        return 1.0, 2.0
    lo, hi = np.percentile(grey, [50, 95])
    return float(lo), float(max(hi, lo + 0.05))


def mouth_gain(lips_clone: np.ndarray, lips_source: np.ndarray) -> tuple[float, np.ndarray]:
    """``(light, tint (3,))`` that make the driving frame's mouth colours the clone's, from
    the mean RGB colours ``(3,)`` of the two faces' lips (see MOUTH_LIGHT, MOUTH_TINT)."""
    clone = np.asarray(lips_clone, dtype=np.float64)
    source = np.maximum(np.asarray(lips_source, dtype=np.float64), 1.0)
    light = float(_LUMA @ clone) / max(float(_LUMA @ source), 1.0)
    tint = np.clip(clone / source / max(light, 1e-6), *MOUTH_TINT)
    return min(max(light, MOUTH_LIGHT[0]), MOUTH_LIGHT[1]), tint


@njit(cache=True, nogil=True)
def _blend_faded(dst, patch, alpha, tri, light, tint, weight, teeth):
    """Blend ``patch`` into ``dst`` with ``alpha / 255 * weight`` where covered, its colour
    multiplied by ``light`` faded out towards white, ``1 + (light - 1) (1 - grey)`` (grey in
    [0, 1]), and by ``tint`` (3,) faded out over ``teeth`` = (lo, hi), the greys from which a
    pixel of this mouth starts to be, and is, its brightest (its teeth): teeth keep their
    colour (the lips' difference in colour is the lips' own pigment as much as the light's),
    the tongue takes the target's warmth, however pale it is."""
    lo, hi = teeth
    for y in range(tri.shape[0]):
        for x in range(tri.shape[1]):
            a = alpha[y, x] / 255.0 * weight
            if a <= 0.0 or tri[y, x] < 0:
                continue
            grey = (np.float64(patch[y, x, 0]) + patch[y, x, 1] + patch[y, x, 2]) / 765.0
            g = 1.0 + (light - 1.0) * (1.0 - grey)
            fade = 1.0 - min(max((grey - lo) / (hi - lo), 0.0), 1.0)  # the tint's share
            for c in range(3):
                v = patch[y, x, c] * g * (1.0 + (tint[c] - 1.0) * fade)
                v = min(max(v + 0.5, 0.0), 255.0)
                v = np.floor(v)  # the colour is a uint8 image, then blended
                d = dst[y, x, c] * (1.0 - a) + a * v
                dst[y, x, c] = np.uint8(min(max(d + 0.5, 0.0), 255.0))


@njit(cache=True, nogil=True, inline="always")
def _mean_of(points, idx):
    """The mean ``(x, y)`` of ``points[idx]``."""
    mx, my = 0.0, 0.0
    for i in range(idx.shape[0]):
        mx += points[idx[i], 0]
        my += points[idx[i], 1]
    return mx / idx.shape[0], my / idx.shape[0]


@njit(cache=True, nogil=True)
def _candidate_d2(candidates, sel, shape, unit, norms, cross, gram, lam, n_app, out):
    """Squared distances ``out`` (K + 1,) of the clone to a region's candidates: the shape
    part, the mean squared distance in SHAPE_SCALE units of ``shape[sel]`` centred and over
    ``unit`` to the ``(K + 1, 2 m)`` ``candidates`` (made by :func:`_centred`), plus, if
    ``n_app`` > 0, the appearance part of :meth:`RealTexture.distances` (``norms - 2 cross lam
    + lam gram lam`` over ``n_app`` values). One compiled pass, in place of a dozen small
    numpy calls a region and frame."""
    m = sel.shape[0]
    mx, my = _mean_of(shape, sel)
    shape_norm = m * SHAPE_SCALE * SHAPE_SCALE
    for k in range(candidates.shape[0]):
        acc = 0.0
        for i in range(m):
            dx = candidates[k, 2 * i] - (shape[sel[i], 0] - mx) / unit
            dy = candidates[k, 2 * i + 1] - (shape[sel[i], 1] - my) / unit
            acc += dx * dx + dy * dy
        out[k] = acc / shape_norm
    if n_app > 0:
        n_lam = lam.shape[0]
        quad = 0.0
        for a in range(n_lam):
            row = 0.0
            for b in range(n_lam):
                row += gram[a, b] * lam[b]
            quad += lam[a] * row
        app_norm = n_app * APPEARANCE_SCALE * APPEARANCE_SCALE
        for k in range(candidates.shape[0]):
            dot = 0.0
            for a in range(n_lam):
                dot += cross[k, a] * lam[a]
            out[k] += max(norms[k] - 2.0 * dot + quad, 0.0) / app_norm


@njit(cache=True, nogil=True)
def _smoothed_choice(d2, winner, previous, weights, smoothing, margin):
    """The winner of the candidates at squared distances ``d2`` (hysteresis: the current
    ``winner``, -1 for none, stays unless another is nearer by ``margin``), and into
    ``weights`` the one-hot choice smoothed with ``previous`` (empty: none; ``smoothing`` of
    the new frame's), weights under 0.06 dropped, normalised. Returns the winner."""
    best = 0
    for k in range(1, d2.shape[0]):
        if d2[k] < d2[best]:
            best = k
    if winner >= 0 and d2[winner] <= d2[best] + margin:
        best = winner
    total = 0.0
    for k in range(d2.shape[0]):
        w = 1.0 if k == best else 0.0
        if previous.shape[0] > 0:
            w = smoothing * w + (1.0 - smoothing) * previous[k]
        if w < 0.06:
            w = 0.0
        weights[k] = w
        total += w
    for k in range(d2.shape[0]):
        weights[k] /= total
    return best


@njit(cache=True, nogil=True)
def _bounds(xs, ys, pad, x0, y0, h, w):
    """The bounds ``(by0, by1, bx0, bx1)`` of the points ``(xs, ys)`` grown by ``pad``, relative
    to the box at ``(x0, y0)`` of size ``(h, w)`` and clipped to it (empty when ``by1 <= by0``
    or ``bx1 <= bx0``)."""
    bx0 = max(int(np.floor(xs.min() - pad)) - x0, 0)
    by0 = max(int(np.floor(ys.min() - pad)) - y0, 0)
    bx1 = min(int(np.ceil(xs.max() + pad)) - x0 + 1, w)
    by1 = min(int(np.ceil(ys.max() + pad)) - y0 + 1, h)
    return by0, by1, bx0, bx1


@njit(cache=True, nogil=True)
def _shift16(xs, ys, ox, oy, shifted):
    """``shifted`` (m, 2) int32: the points relative to ``(ox, oy)`` in 1/16 px, rounded (for
    cv2's polygons with ``shift=4``)."""
    for i in range(xs.shape[0]):
        shifted[i, 0] = np.int32(np.rint((xs[i] - ox) * 16.0))
        shifted[i, 1] = np.int32(np.rint((ys[i] - oy) * 16.0))


@njit(cache=True, nogil=True)
def _region_outline(shape, outline, gx, gy, pose, pad, x0, y0, h, w, shifted):
    """A region's outline in the face's box: ``shape[outline]`` grown ``(gx, gy)`` about its
    mean, through ``pose``; returns its :func:`_bounds` grown by ``pad``, and writes into
    ``shifted`` (m, 2) int32 the outline relative to their corner (:func:`_shift16`)."""
    m = outline.shape[0]
    cx, cy = _mean_of(shape, outline)
    px = np.empty(m)
    py = np.empty(m)
    for i in range(m):
        gxv = (shape[outline[i], 0] - cx) * gx + cx
        gyv = (shape[outline[i], 1] - cy) * gy + cy
        px[i] = pose[0, 0] * gxv + pose[0, 1] * gyv + pose[0, 2]
        py[i] = pose[1, 0] * gxv + pose[1, 1] * gyv + pose[1, 2]
    by0, by1, bx0, bx1 = _bounds(px, py, pad, x0, y0, h, w)
    _shift16(px, py, x0 + bx0, y0 + by0, shifted)
    return by0, by1, bx0, bx1


def _centred(shapes: np.ndarray, unit: float) -> np.ndarray:
    """Shapes ``(K, m, 2)`` centred on their mean and flattened, in IODs: ``(K, 2 m)``."""
    return (shapes - shapes.mean(axis=1, keepdims=True)).reshape(len(shapes), -1) / unit


#: No appearance part for _candidate_d2 (norms, cross, gram, n, lam); no previous weights.
_NO_APP = (np.zeros(0), np.zeros((0, 0)), np.zeros((0, 0)), 0, np.zeros(0))
_NO_WEIGHTS = np.zeros(0)
#: choose_base's answer without a choice: the portrait, whole.
_PORTRAIT = (np.zeros(1, dtype=np.int64), np.ones(1))


def _sharpness(frame: ReferenceFrame, faces: np.ndarray, regions: list) -> np.ndarray:
    """Sharpness (K,) of faces laid on ``frame`` (K, N * 3): the variance of the Laplacian of
    their grey values inside the frame, less a margin and the ``regions`` (outline indices,
    horizontal and vertical growth), whose teeth and lashes vary with the expression."""
    fp = frame.points
    keep = cv2.erode(frame.mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    for outline, gx, gy in regions:
        keep &= ~RealTexture._mask(fp, outline, gx, gy, frame.shape)
    out = np.empty(len(faces))
    for k, v in enumerate(faces):
        grey = cv2.cvtColor(frame.to_image(v, 3).astype(np.float32), cv2.COLOR_RGB2GRAY)
        out[k] = float(cv2.Laplacian(grey, cv2.CV_32F)[keep].var())
    return out


def _soften(mask: np.ndarray, sigma: float) -> None:
    """Blur a uint8 mask in place, about like a Gaussian of ``sigma`` (two box blurs: O(1) a
    pixel, several times faster than ``cv2.GaussianBlur`` for these radii)."""
    if sigma <= 0.3:
        return
    half = max(int(round(sigma * 0.9)), 1)
    box = (2 * half + 1, 2 * half + 1)
    cv2.blur(mask, box, dst=mask)
    cv2.blur(mask, box, dst=mask)


def _distinct_exemplars(frame: ReferenceFrame, exemplars: Exemplars, image: np.ndarray,
                        points: np.ndarray, base_shape: np.ndarray, unit: float
                        ) -> tuple[list[int], np.ndarray]:
    """The exemplars that are not the base frame (``image``, ``points``; ``base_shape`` on
    ``frame``, ``unit`` frame pixels per IOD) itself, and the faces (K + 1, N * 3) of the base
    and of those exemplars laid on ``frame``."""
    base_low = warp_to_frame(prepare_image(image, 3), points, frame).reshape(-1)
    lows = [warp_to_frame(exemplars.images[k], exemplars.points[k], frame).reshape(-1)
            for k in range(len(exemplars))]
    # An exemplar that is the base frame itself (the portrait is a training frame) adds
    # nothing; drop it.
    keep = [k for k in range(len(exemplars))
            if np.abs(exemplars.shapes[k] - base_shape).max() > 0.02 * unit
            or np.abs(lows[k] - base_low).mean() > 1.0]
    return keep, np.stack([base_low] + [lows[k] for k in keep])


def _exemplar_region(frame: ReferenceFrame, name: str, spec: tuple, low: np.ndarray,
                     base_shape: np.ndarray, shapes: np.ndarray, unit: float) -> _Region:
    """The region ``name`` of ``spec`` (as :data:`EXEMPLAR_REGIONS`'s) on ``frame``, its
    candidates the base (``base_shape``) and the kept exemplars (``shapes``), with their
    faces ``low`` (K + 1, N * 3) on the frame; ``unit`` frame pixels per IOD."""
    choose, outline, gx, gy, feather = spec
    fp, px = frame.points, frame.pixels
    inner = RealTexture._mask(fp, np.asarray(outline), gx, gy, frame.shape)
    outer = RealTexture._mask(fp, np.asarray(outline), gx * RING_GROWTH, gy * RING_GROWTH,
                              frame.shape)
    inside = inner[px[:, 1], px[:, 0]]
    ring = outer[px[:, 1], px[:, 0]] & ~inside
    # Every other pixel of the region is enough to compare appearances (and twice as
    # fast per frame).
    app_index = (np.flatnonzero(inside)[::2, None] * 3 + np.arange(3)).ravel()
    gains = np.ones((len(shapes), 3))
    if ring.sum() > 10:
        ring_index = (np.flatnonzero(ring)[:, None] * 3 + np.arange(3)).ravel()
        ring_vals = low[:, ring_index].reshape(len(low), -1, 3).mean(axis=1)
        gains = np.clip(ring_vals[0] / np.maximum(ring_vals[1:], 1.0), *RING_GAIN)
    idx = np.asarray(choose)
    cand = _centred(np.concatenate([base_shape[None, idx], shapes[:, idx]]), unit)
    return _Region(name, np.asarray(outline), (gx, gy), feather, idx, cand, app_index,
                   np.ascontiguousarray(low[:, app_index]), gains)


class RealTexture:
    """Exemplar mouths and eyes for one scene; see the module docstring.

    Parameters
    ----------
    frame : ReferenceFrame
        The model's reference frame.
    exemplars : Exemplars
        The target's exemplars.
    image : (H, W, 3) uint8
        The scene's frame (the base).
    points : (n, 2)
        Its landmarks.
    appearance : (mean, components), optional
        The RGB appearance basis of the parameters given to :meth:`draw` ((N * 3,) and
        (l, N * 3) over ``frame``'s pixels); without it exemplars are chosen by shape alone.
    regions : dict, optional
        Region definitions (default :data:`EXEMPLAR_REGIONS` for 68-point models; other schemes
        get the base only).
    base : FineImage, optional
        The scene's upsampled copy of ``image`` (made here if not given), drawn where the base
        is chosen in the regions :data:`BASE_REAL`.

    Attributes
    ----------
    base_choice : bool
        Draw the face itself from the real frame nearest the clone (:meth:`choose_base`), not
        always the portrait: for a target of the driver's own person (``CloneSession`` sets it
        where ``Mapping.one_person`` is at least 0.5). Off by default: between two people the
        measures went both ways (lp_d6 onto six others: eye-opening r lp_d10 0.69 -> 0.59,
        lp_d19 0.29 -> 0.53; lp_d19's sharpness ratio 0.78 -> 0.69, under the 0.7 goal).
    """

    def __init__(self, frame: ReferenceFrame, exemplars: Exemplars, image: np.ndarray,
                 points: np.ndarray, appearance: tuple[np.ndarray, np.ndarray] | None = None,
                 regions: dict | None = None, base: FineImage | None = None) -> None:
        n = len(frame.points)
        if exemplars.n_points != n:
            raise ValueError(f"exemplars have {exemplars.n_points} points, the frame {n}")
        if regions is None:
            regions = EXEMPLAR_REGIONS if is_ibug68(n) else {}
        self.frame = frame
        fp = frame.points
        self._unit = (interocular_distance(fp) if is_ibug68(n)
                      else float(np.ptp(fp[:, 0])) / FACE_WIDTH_IODS)  # frame pixels per IOD
        base_shape = apply_transform(fit_similarity(points, fp), points)
        keep, low = _distinct_exemplars(frame, exemplars, image, points, base_shape,
                                        self._unit)
        # The exemplars kept are resampled bilinearly from upsampled copies (see FineImage),
        # each cropped to its face, made when first drawn.
        self._fine = [LazyFineImage(exemplars.images[k], SUPERSAMPLE, exemplars.points[k])
                      for k in keep]
        self._fine_points = [f.points(exemplars.points[k]) for f, k in zip(self._fine, keep,
                                                                            strict=True)]
        shapes = exemplars.shapes[keep]
        self._base_fine = base if base is not None else FineImage.of(image, SUPERSAMPLE, points)
        self._base_fine_points = self._base_fine.points(points)
        # (Whole values, from uint8 images: kept as uint8 for the bases' appearance parameters.)
        self._low = low.astype(np.uint8)
        self.regions: list[_Region] = [
            _exemplar_region(frame, name, spec, low, base_shape, shapes, self._unit)
            for name, spec in regions.items()] if keep else []
        # (K + 1, 2, 2) where the base's and the exemplars' eyes look (NaN: not found), and
        # which eye (0 right, 1 left) each region is, if any.
        self._irises = np.stack([iris_positions(image, points)]
                                + [iris_positions(exemplars.images[k], exemplars.points[k])
                                   for k in keep]) if self.regions else np.zeros((0, 2, 2))
        self._eye_of = [_EYE_REGIONS.get(r.name) for r in self.regions]
        # The faces the base can be drawn from (see BASE_MARGIN): the portrait's and the
        # exemplars' whole shapes, and which are sharp enough.
        self.base_choice = False
        self._base_exemplars = np.array([-1] + list(keep), dtype=np.int64)
        self._base_shapes = _centred(np.concatenate([base_shape[None], shapes]), self._unit)
        # Which are sharp enough is found when first asked (see base_sharp): 20 ms a scene
        # that a target of another person never uses.
        self._base_sharp: np.ndarray | None = None
        self._sharp_regions = [(np.asarray(o), gx * RING_GROWTH, gy * RING_GROWTH)
                               for _, o, gx, gy, _ in regions.values()] if self.regions else []
        self._base_winner: int | None = None
        self._base_weights: np.ndarray | None = None
        names = [r.name for r in self.regions]
        self._partner = [names.index(COUPLED[r.name]) if COUPLED.get(r.name) in names else None
                         for r in self.regions]
        # Per region: the candidates' squared norms about the mean, their products with
        # the components, the components' Gram matrix, the number of values (see distances).
        self._app_parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, int]] = []
        self.set_appearance(appearance)
        self._affines = np.zeros((len(frame.triangles), 2, 3))
        self.last_choice: dict[str, list[tuple[int, float]]] = {}
        self._source_mouth: float | None = None  # weight of the driving frame's inner mouth
        self._has_mouth = is_ibug68(n)
        # The mouths the clone's is compared with to decide how much of the driving frame's
        # inner mouth to show: the base's and the exemplars' (a one-shot target has only the
        # base, and no exemplar regions).
        self._mouth_candidates = None
        self._eye_openings: np.ndarray | None = None
        if self._has_mouth:
            idx = np.asarray(EXEMPLAR_REGIONS["mouth"][0])
            self._mouth_candidates = (idx, _centred(
                np.concatenate([base_shape[None, idx], shapes[:, idx]]), self._unit))
            # (K + 1,) the base's and the exemplars' mouth openings.
            self._openings = np.array([mouth_opening(base_shape)]
                                      + [mouth_opening(q) for q in shapes])
            # (K + 1, 2) the base's and the exemplars' eye openings (see EYE_STRETCH).
            self._eye_openings = np.array([eye_openings(q) for q in [base_shape, *shapes]])

    @staticmethod
    def _mask(points, outline, gx, gy, shape) -> np.ndarray:
        poly = points[outline]
        c = poly.mean(axis=0)
        poly = (poly - c) * (gx, gy) + c
        m = np.zeros(shape, dtype=np.uint8)
        cv2.fillConvexPoly(m, cv2.convexHull(np.round(poly).astype(np.int32)), 1)
        return m.astype(bool)

    @property
    def uses_gaze(self) -> bool:
        """Whether the driving face's irises choose anything here (the scene has eye regions)."""
        return any(e is not None for e in self._eye_of)

    def set_appearance(self, appearance: tuple[np.ndarray, np.ndarray] | None) -> None:
        """Use this appearance basis ``(mean, components)`` for the parameters of :meth:`draw`."""
        self._app_parts = []
        self._base_lams = None
        if appearance is not None:
            mean = np.asarray(appearance[0], np.float64)
            comps = np.asarray(appearance[1], np.float64)
            # (K + 1, l) the portrait's and the exemplars' own parameters (as project gives).
            self._base_lams = ((self._low - mean) @ comps.T).astype(np.float32)
            for r in self.regions:
                # |c - (m + lam A)|^2 = |c - m|^2 - 2 lam . (c - m) A^T + lam A A^T lam over
                # the region's pixels: per frame O(K l + l^2) instead of O((K + l) pixels).
                a = comps[:, r.app_index]
                centred = r.app_candidates.astype(np.float64) - mean[r.app_index]
                self._app_parts.append((np.ascontiguousarray((centred**2).sum(axis=1)),
                                        np.ascontiguousarray(centred @ a.T),
                                        np.ascontiguousarray(a @ a.T), len(r.app_index)))

    def copy(self, appearance: tuple[np.ndarray, np.ndarray] | None = None) -> RealTexture:
        """The same precomputation with its own state (for another scene or thread), with
        another appearance basis if given."""
        other = object.__new__(RealTexture)
        other.__dict__.update(self.__dict__)
        other.regions = [dataclasses.replace(r, weights=None, winner=None) for r in self.regions]
        other._affines = np.zeros_like(self._affines)
        other.last_choice = {}
        other._source_mouth = None
        other._base_winner = other._base_weights = None
        if appearance is not None:
            other.set_appearance(appearance)
        return other

    @property
    def source_mouth_weight(self) -> float:
        """How much of the last drawn mouth's inside came from the driving frame (0 to 1;
        smoothed over frames, see SOURCE_MOUTH and OPEN_DEFICIT)."""
        return float(self._source_mouth or 0.0)

    def reset(self) -> None:
        """Forget the smoothing over frames (an unrelated stream of frames follows)."""
        for r in self.regions:
            r.weights = None
            r.winner = None
        self._source_mouth = None
        self._base_winner = self._base_weights = None

    # -- choosing ----------------------------------------------------------------------------
    def shape_distances(self, k: int, shape: np.ndarray) -> np.ndarray:
        """Squared shape distances (K + 1,) of region ``k``'s candidates (base first), in
        SHAPE_SCALE units."""
        return self.distances(k, shape, None)

    def distances(self, k: int, shape: np.ndarray, lam: np.ndarray | None) -> np.ndarray:
        """Squared distances (K + 1,) of region ``k``'s candidates (base first) to the clone."""
        r = self.regions[k]
        if lam is None or not self._app_parts:
            return self._d2(r.candidates, r.choose, shape)
        norms, cross, gram, n = self._app_parts[k]
        return self._d2(r.candidates, r.choose, shape, norms, cross, gram, n,
                        np.ascontiguousarray(lam, dtype=np.float64))

    def _d2(self, candidates, sel, shape, *appearance) -> np.ndarray:
        """:func:`_candidate_d2` of ``shape`` (n, 2) to ``candidates``, with the appearance
        part ``(norms, cross, gram, n, lam)`` if given."""
        norms, cross, gram, n, lam = appearance or _NO_APP
        out = np.empty(len(candidates))
        _candidate_d2(candidates, sel, np.ascontiguousarray(shape, dtype=np.float64),
                      self._unit, norms, cross, gram, lam, n, out)
        return out

    def choose(self, k: int, d2: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, float]:
        """Exemplar indices and weights for region ``k``, and the base's weight (smoothed),
        given every region's :meth:`distances` ``d2`` (coupled regions use their mean).

        One winner at a time (a blend of two different eyes or mouths is a blurred ghost):
        the nearest candidate, but the current one is kept unless another is clearly nearer
        (hysteresis, SWITCH_MARGIN); the smoothing over frames (REGION_SMOOTHING) turns a
        change of mouth into a short cross-fade.
        """
        r = self.regions[k]
        partner = self._partner[k]
        # (Coupled, both regions make the same choice, frame by frame.)
        d = d2[k] if partner is None else 0.5 * (d2[k] + d2[partner])
        w = np.empty(len(d))
        r.winner = int(_smoothed_choice(d, -1 if r.winner is None else r.winner,
                                        _NO_WEIGHTS if r.weights is None else r.weights, w,
                                        REGION_SMOOTHING.get(r.name, SMOOTHING),
                                        SWITCH_MARGIN))
        r.weights = w
        nz = np.flatnonzero(w[1:])
        return nz, w[1:][nz], float(w[0])

    def choose_base(self, shape: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The frames the face is drawn from, as indices (0 the portrait, ``k + 1`` exemplar
        ``k``) and weights (summing to 1), for a clone of ``shape`` (n, 2, model frame): the
        portrait alone unless :attr:`base_choice` (see BASE_MARGIN). Updates the smoothing."""
        if not self.base_choice or len(self._base_shapes) < 2:
            return _PORTRAIT
        d2 = self._d2(self._base_shapes, np.arange(len(self.frame.points)), shape)
        d2[~self.base_sharp] = np.inf
        w = np.empty(len(d2))
        self._base_winner = int(_smoothed_choice(
            d2, -1 if self._base_winner is None else self._base_winner,
            _NO_WEIGHTS if self._base_weights is None else self._base_weights, w,
            BASE_SMOOTHING, BASE_MARGIN))
        self._base_weights = w
        nz = np.flatnonzero(w)
        return nz, w[nz]

    @property
    def base_exemplars(self) -> np.ndarray:
        """(K + 1,) int: the exemplar each of :meth:`choose_base`'s bases is (-1: the
        portrait)."""
        return self._base_exemplars

    @property
    def base_sharp(self) -> np.ndarray:
        """(K + 1,) bool: the bases sharp enough to be chosen (BASE_SHARPNESS)."""
        if self._base_sharp is None:
            sharp = np.ones(len(self._low), dtype=bool)
            if self._sharp_regions:
                measured = _sharpness(self.frame, self._low, self._sharp_regions)
                sharp = measured >= BASE_SHARPNESS * measured[0]
            self._base_sharp = sharp
        return self._base_sharp

    @property
    def base_weights(self) -> np.ndarray | None:
        """(K + 1,) the bases' weights in the last frame (None before one, or when
        :attr:`base_choice` is off)."""
        return self._base_weights

    @property
    def base_faces(self) -> np.ndarray:
        """(K + 1, N * 3) uint8: each base laid on the reference frame by its landmarks."""
        return self._low

    def base_frame(self, index: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Base ``index`` of :meth:`choose_base`: its upsampled image, its landmarks in it, and
        its parameters in the appearance basis (None without one)."""
        lam = None if self._base_lams is None else self._base_lams[index]
        if index == 0:
            return self._base_fine.image, self._base_fine_points, lam
        return self._fine[index - 1].image, self._fine_points[index - 1], lam

    # -- drawing -----------------------------------------------------------------------------
    def draw(self, face: np.ndarray, shape: np.ndarray, lam: np.ndarray | None,
             pose: np.ndarray, tri: np.ndarray, x0: int, y0: int, out: np.ndarray,
             source: DrivingFrame | None = None) -> None:
        """Blend the exemplar regions into ``out``, the face's box at ``(x0, y0)`` of the frame.

        ``face`` (n, 2) is the clone's shape in frame pixels, ``shape`` the same in the model
        frame, ``pose`` the similarity between them, ``tri`` the face's triangle index over the
        box (from ``scan_triangles``); ``source`` is the driving frame: its inner mouth is
        used when no exemplar's mouth is near the clone's, and its gaze chooses the eyes.
        """
        h, w = tri.shape
        scale = similarity_scale(pose)
        d2 = [self.distances(k, shape, lam) for k in range(len(self.regions))]
        if source is not None and self.uses_gaze:
            self._add_gaze(d2, source)
        if self._eye_openings is not None:
            self._add_eye_stretch(d2, shape)
        for k, r in enumerate(self.regions):
            idx, wts, base_w = self.choose(k, d2)
            self.last_choice[r.name] = [(int(i), float(v)) for i, v in zip(idx, wts, strict=True)]
            real_base = r.name in BASE_REAL and base_w > 0.0
            if not real_base and (len(idx) == 0 or base_w > BASE_ALONE):
                continue
            sigma = r.feather * self._unit * scale
            shifted = np.empty((len(r.outline), 2), np.int32)
            by0, by1, bx0, bx1 = _region_outline(shape, r.outline, r.growth[0], r.growth[1],
                                                 pose, FEATHER_REACH * sigma + 2, x0, y0, h, w,
                                                 shifted)
            if bx1 <= bx0 or by1 <= by0:
                continue
            bh, bw = by1 - by0, bx1 - bx0
            sub = tri[by0:by1, bx0:bx1]
            alpha = np.zeros((bh, bw), dtype=np.uint8)
            cv2.fillConvexPoly(alpha, cv2.convexHull(shifted), 255, cv2.LINE_AA, 4)
            _soften(alpha, sigma)
            acc = np.zeros((bh, bw, 3), dtype=np.float32)
            mx = np.empty((bh, bw), dtype=np.float32)
            my = np.empty((bh, bw), dtype=np.float32)
            patch = np.empty((bh, bw, 3), dtype=np.uint8)
            for j, wt in zip(idx, wts, strict=True):
                sample_mesh(self._fine[j].image, self._fine_points[j], face,
                            self.frame.triangles, sub, x0 + bx0, y0 + by0, patch, self._affines,
                            mx, my, cv2.INTER_LINEAR, cv2.BORDER_REPLICATE)
                _accumulate(acc, patch, sub, (wt * r.gains[j]).astype(np.float32))
            total = float(wts.sum())
            if real_base:
                sample_mesh(self._base_fine.image, self._base_fine_points, face,
                            self.frame.triangles, sub, x0 + bx0, y0 + by0, patch, self._affines,
                            mx, my, cv2.INTER_LINEAR, cv2.BORDER_REPLICATE)
                _accumulate(acc, patch, sub, np.full(3, base_w, np.float32))
                total += base_w
            _finish(out[by0:by1, bx0:bx1], acc, alpha, sub, total)
        if self._has_mouth:
            # The mouth drawn: the base's, or the mouth region's choice (smoothed weights).
            mouth = next((r.weights for r in self.regions if r.name == "mouth"), None)
            drawn = float(self._openings[0] if mouth is None else mouth @ self._openings)
            self._update_source_mouth(shape, drawn)
        if source is not None and self._has_mouth and (self._source_mouth or 0.0) > 0.02:
            self._draw_source_mouth(face, pose, tri, x0, y0, out, source, self._source_mouth)

    def _add_gaze(self, d2: list[np.ndarray], source: DrivingFrame) -> None:
        """Add to each eye region's distances ``d2`` how far its candidates' irises are from
        the driving face's (GAZE_SCALE)."""
        irises = source.gaze()
        for k, eye in enumerate(self._eye_of):
            if eye is None or not np.isfinite(irises[eye, 0]):
                continue  # a closed eye: its lids say enough
            off = np.abs(self._irises[:, eye, 0] - irises[eye, 0])
            off = np.where(np.isfinite(off), np.maximum(off - GAZE_TOLERANCE, 0.0),
                           GAZE_MISSING)
            d2[k] += (off / GAZE_SCALE) ** 2

    def _add_eye_stretch(self, d2: list[np.ndarray], shape: np.ndarray) -> None:
        """Add to each eye region's distances ``d2`` the cost of stretching its candidates'
        lids to the clone's ``shape`` (see EYE_STRETCH)."""
        clone = eye_openings(shape)
        for k, eye in enumerate(self._eye_of):
            if eye is None:
                continue
            off = np.abs(self._eye_openings[:, eye] - clone[eye]) - EYE_STRETCH
            d2[k] += (np.maximum(off, 0.0) / EYE_STRETCH_SCALE) ** 2

    def _update_source_mouth(self, shape: np.ndarray, drawn: float) -> None:
        """The driving mouth's weight (smoothed over frames) for the clone's ``shape``: how far
        its mouth is from the nearest of the base's and the exemplars' (SOURCE_MOUTH), or how
        much wider it opens than the mouth ``drawn`` (OPEN_DEFICIT), whichever asks more."""
        idx, cand = self._mouth_candidates
        d2 = self._d2(cand, idx, shape)
        lo, hi = SOURCE_MOUTH
        # (min/max: np.clip on a scalar costs 40 us)
        target = min(max((float(d2.min()) ** 0.5 - lo) / (hi - lo), 0.0), 1.0)
        lo, hi = OPEN_DEFICIT
        deficit = mouth_opening(shape) - drawn
        target = max(target, min(max((deficit - lo) / (hi - lo), 0.0), 1.0))
        prev = self._source_mouth
        self._source_mouth = target if prev is None else (
            SMOOTHING * target + (1 - SMOOTHING) * prev)

    def _draw_source_mouth(self, face, pose, tri, x0, y0, out, source, weight) -> None:
        """The driving frame's mouth (inside the clone's inner lips and over the inner part of
        its lips, see LIP_REACH), colour-matched to the clone's lips, blended in with
        ``weight``."""
        image, points = source.image, source.points
        h, w = tri.shape
        poly = face[_INNER_LIPS]
        drawn = driving_mouth_polygon(face)
        scale = similarity_scale(pose)
        sigma = 0.02 * self._unit * scale
        lips = face[48:60]
        by0, by1, bx0, bx1 = _bounds(lips[:, 0], lips[:, 1], 3 * sigma + 3, x0, y0, h, w)
        if bx1 - bx0 < 3 or by1 - by0 < 3:
            return
        bh, bw = by1 - by0, bx1 - bx0
        sub = tri[by0:by1, bx0:bx1]
        inner = np.zeros((bh, bw), dtype=np.uint8)
        shifted = np.empty((len(poly), 2), np.int32)
        _shift16(poly[:, 0], poly[:, 1], x0 + bx0, y0 + by0, shifted)
        cv2.fillPoly(inner, [shifted], 255, cv2.LINE_AA, 4)
        if inner.max() == 0:
            return
        # Drawn into the inner half of the lips too (LIP_REACH); the colour is matched, and
        # the teeth found, from the lips and inside of the mouth as they are.
        paste = np.zeros((bh, bw), dtype=np.uint8)
        drawn_px = np.empty((len(drawn), 2), np.int32)
        _shift16(drawn[:, 0], drawn[:, 1], x0 + bx0, y0 + by0, drawn_px)
        cv2.fillPoly(paste, [drawn_px], 255, cv2.LINE_AA, 4)
        patch = np.empty((bh, bw, 3), dtype=np.uint8)
        mx = np.empty((bh, bw), dtype=np.float32)
        my = np.empty((bh, bw), dtype=np.float32)
        # Bicubic: as sharp as the exemplars' upsampled copies (see FineImage) for a patch this
        # small, without upsampling the driving frame every frame (0.9 ms).
        sample_mesh(prepare_image(image, 3), np.asarray(points, np.float64), face,
                    self.frame.triangles, sub, x0 + bx0, y0 + by0, patch, self._affines, mx,
                    my, cv2.INTER_CUBIC, cv2.BORDER_REPLICATE)
        # Colour: the source's lips against the clone's (already drawn) lips.
        lip_mask = np.zeros((bh, bw), dtype=np.uint8)
        lip_poly = np.empty((len(lips), 2), np.int32)
        _shift16(lips[:, 0], lips[:, 1], x0 + bx0, y0 + by0, lip_poly)
        cv2.fillPoly(lip_mask, [lip_poly], 255, cv2.LINE_AA, 4)
        region = out[by0:by1, bx0:bx1]
        light, tint = 1.0, np.ones(3)
        n, lips_clone, lips_source = _lip_means(region, patch, lip_mask, inner, sub)
        if n > 8:
            light, tint = mouth_gain(lips_clone, lips_source)
        _soften(paste, sigma)
        _blend_faded(region, patch, paste, sub, light, tint, float(weight),
                     _teeth_greys(patch, inner))
