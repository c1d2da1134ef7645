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

Which candidate each region (and, for one person, the face) is drawn from, and with what weight,
is chosen by :class:`~aamclone.render.ExemplarChoice` (``_choice``, with the constants that tune
it); :class:`RealTexture` draws what it chooses.

Convention: points are ``(n, 2)`` float ``(x, y)`` pixels, ``(0, 0)`` at the centre of the top-left
pixel; model shapes are in the model's reference-frame pixels; images RGB uint8.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np
from numba import njit

from ..clone import lid_heights
from ..landmarks import (
    IBUG68_EYE_LIDS,
    IBUG68_REGIONS,
    eye_openings,
    interocular_distance,
    iris_positions,
    is_ibug68,
    mouth_opening,
)
from ..model import Exemplars, apply_transform, fit_similarity, prepare_image, similarity_scale
from ..warp import (
    FineImage,
    LazyFineImage,
    ReferenceFrame,
    copy_covered,
    rasterise,
    sample_mesh,
    through_mesh,
    warp_to_frame,
)
from ._blend import alpha_blend
from ._choice import (
    _PORTRAIT,
    ExemplarChoice,
    RegionCandidates,
    _centred,
    _mean_of,
    appearance_parts,
    sharp_enough,
)


@dataclass(frozen=True, eq=False)
class DrivingFrame:
    """The driving frame a clone is drawn from: its image (RGB uint8), its landmarks ``(n, 2)``
    and, when already found, where its eyes look (``irises``, as
    :func:`~aamclone.landmarks.iris_positions` gives them; else ``find_irises()`` if given,
    called only by a scene that uses the gaze; else found from the image). One a frame, for
    every target: what it measures (:attr:`whites`) is measured once."""

    image: np.ndarray
    points: np.ndarray
    irises: np.ndarray | None = None
    find_irises: Callable[[], np.ndarray | None] | None = None
    #: Where the driving eyes look at rest (``(2, 2)``, as ``irises``; a session follows it,
    #: :class:`~aamclone.session.GazeRest`), the origin of a one-photo clone's iris motion
    #: (:data:`IRIS_TURN`); None: where the photo's own eyes look.
    rest_irises: np.ndarray | None = None

    def gaze(self) -> np.ndarray:
        """Where the driving eyes look, ``(2, 2)`` (NaN for an eye not found)."""
        irises = self.irises
        if irises is None and self.find_irises is not None:
            irises = self.find_irises()
        return irises if irises is not None else iris_positions(self.image, self.points)

    @cached_property
    def whites(self) -> np.ndarray | None:
        """The colour of the driving eyes' whites (:func:`eye_whites`), once a frame."""
        return eye_whites(self.image, self.points)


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

#: Regions where the base, when it is chosen, is drawn from its own pixels over the face
#: (which has the appearance model's change added, see ``TargetScene``): that change, a PCA
#: of the whole face, moves an iris as a ghost, half here and half there.
BASE_REAL = ("right_eye", "left_eye")
#: Real pixels (the base and the exemplars) are resampled bilinearly from copies upsampled
#: this many times (:class:`~aamclone.warp.FineImage`): more faithful than bicubic resampling
#: of the originals, at the same sharpness, and a quarter of its cost per frame.
SUPERSAMPLE = 3
#: ... and, for a one-photo target, sharpened this much (FineImage's ``sharpen``), as far as
#: keeps its error against the truth no larger: bilinear sampling between the copy's pixels
#: left a moved face 0.83 as sharp as the truth (Laplacian variance), and one-photo clones
#: 0.73-0.80 as sharp as their photos on 21 of 60 pairs (a half-pixel shift of London 129_03
#: alone: 0.76); sharpened, 3 of 60. The clones' mouths against the 102 London people's real
#: smiles (photo_ground_truth) alike: error over the neutral photo's, median 0.864 -> 0.857,
#: per person new over old median 1.000 (better on 51), sharpness median 0.92 -> 0.98. Not a
#: video target's: its frames' compression noise sharpened too, self-reenactment's SSIM fell
#: on 4 of 15 clips (gap closed, lp_d0 0.84 -> 0.81, lp_d19 0.65 -> 0.63; the median 0.69).
FINE_SHARPEN = 0.15
#: A face's width in inter-ocular distances: the unit of a model without iBUG 68 eyes.
FACE_WIDTH_IODS = 2.5
#: Each region's ring (where an exemplar's colour is matched to the base's, and its
#: sharpness measured) reaches this much further out than the region.
RING_GROWTH = 1.35
#: Those colour gains (per channel, exemplar to base) are held to this range.
RING_GAIN = (0.7, 1.4)
#: A region whose base weight is above this is the base alone: not drawn.
BASE_ALONE = 0.98
#: A clone's eye shut much further than the eye it is drawn from (a photo's open eye, the only
#: one a one-photo target has) compresses that eye's white into a bright slit between the
#: lids: a yellow line across London 137_03's shut eyes under lp_d18's blinks. From the first
#: to the second of these fractions of the drawn eye's opening, the gap between the clone's
#: lids is filled in from the lids around it (inpainting), wholly at the first. An exemplar
#: as shut as the clone (a video target's blink) is drawn as it is.
LID_GAP = (0.15, 0.35)
#: ... and from the first to the second of these grey levels that a pixel of the gap is
#: brighter than the lids around it would fill it: a dark line of lashes is a shut eye already
#: (filled in, the light-skinned London photos' shut eyes under lp_d3's squints lost their
#: lashes' edges: sharpness ratio 0.91 -> 0.86, median of 30), a catchlight in it is not (a
#: white dot in London 126_03's shut eyes under lp_d18's blinks, the gap's mean no brighter
#: than the lids).
LID_GAP_BRIGHT = (5.0, 20.0)
#: The driving mouth comes from a video frame, most often softer than the target's (a photo's
#: above all): drawn as it is, lp_d18's open mouths were a soft patch in the London photos'
#: sharp faces. It is sharpened (an unsharp mask of this sigma, pixels) as far as its lips are
#: softer than the clone's lips as drawn, with a gain of at most the second value.
MOUTH_SHARPEN = (1.0, 0.8)
#: An eye is the ball behind the lids: the lids cover it as they close, they do not squash it.
#: Warped with the lids, a photo's iris was squashed towards the lid that moved: lp_d18's
#: squints (lower lids raised) onto London 143_03 and 137_03 drew irises rolled up under the
#: upper lid over a band of white. So between a one-photo clone's lids the eye is the photo's
#: eye moved by the similarity of its corners: wholly where the clone's eye opens at most the
#: first of these times as wide as the photo's, not at all from the second on (the photo has
#: no more eye to show; the lids' stretch draws it). An upper lid lower than the photo's is a
#: look down: the eye turns down with it (held still, lp_d3's downward looks onto London
#: 135_03 showed whites under a hidden iris). 90 photo pairs: eye amplitude 59 -> 62 pairs in
#: the goal, eyes r 58 -> 59, but sharpness 70 -> 61 (median 0.85 -> 0.82): a squashed eye's
#: compressed lashes and lid lines had counted as detail (lp_d3 onto 135_03, the Laplacian's
#: variance 1568 -> 1334 over the face, 617 -> 613 with the eyes blurred away). A video
#: target's eyes, real eyes of its exemplars nearly as open, are left so (drawn so too, 56
#: video pairs: eye amplitude 34 -> 35, every goal 6 -> 4 at the sharpness and brows goals).
UNCOVERED_EYE = (1.0, 1.15)
#: A photo has one gaze, and a one-photo clone stared ahead while its driver looked aside or
#: crossed her eyes (gaze amplitude, clone over driver, median 0.14 under lp_d6, 0.29 under
#: lp_d3 onto 30 London photos). So its irises turn with the driver's: each iris moves along
#: its eye's corner line by as much as the driver's has from where it looks at rest (its
#: recent median, :class:`~aamclone.session.GazeRest`), in eye widths, at most the first of
#: these; within the second (eye widths
#: either side of the iris's centre) the eye moves whole, and from there to the fourth (eye
#: widths from the corners' midpoint) the white is stretched or squeezed; beyond it, by the
#: corners, nothing moves (pulled from beyond a corner, the skin came into the white). The
#: third: the share of the way to the driver's position it goes each frame (iris positions
#: jitter by about 0.01 eye widths from frame to frame).
IRIS_TURN = (0.18, 0.22, 0.5, 0.42)
#: Eyes whose lids part less than this (eye widths) are not turned: no iris to see.
IRIS_TURN_OPENING = 0.12
#: A clone's upper lid carries its margin with it (drawn from a photo, a base or an eye's
#: exemplar): what lies within the first of these (eye widths) above the lid's points (lashes,
#: eyeliner, the lid's rim) moves as the lid moves, and the lid's skin above it stretches up to
#: the second (the fraction of the way from the lid to the brow), where the strips meet the
#: mesh's own warp; the lid's line is smooth (Catmull-Rom through its points) and reaches the
#: third (eye widths) past its corners. Warped with the mesh alone, whose triangles run from
#: the lid's points to the brow's, the margin's band above the points stretched with the lid's
#: skin: London 135_03's eyeliner under lp_d3's downward looks and shut eyes was a tall grey
#: smear above a second dark line (a doubled lid). 90 photo pairs: sharpness ratio -0.001
#: (median; blended into the mesh's warp over the skin instead, the two warps a little apart
#: blurred it: -0.01, lower in 89 of 90 pairs); eye amplitude nearer the driver's onto photos
#: from lp_d18 (median 0.91 -> 0.99) and lp_d6, further over it from lp_d3 (1.11 -> 1.22):
#: dlib follows a lid that carries its dark margin.
LID_MARGIN = (0.16, 0.6, 0.25)
#: ... where the lid has moved by at least this much (eye widths) from where it is in the
#: frame it is drawn from: less, the mesh stretches the margin by a few percent.
LID_MARGIN_STILL = 0.02
#: An eye region's mask, grown about the eye's outline, is no shorter than it would be about
#: the base's eye (its vertical growth times the base's opening over the clone's, up to this
#: many times): shut, the eye's outline is a thin lens, and the base's open lids and lashes
#: above and below it, stretched shut by the mesh, showed around the shut exemplar drawn in
#: it (lp_d6's mascara a fuzzy band over her shut eyes as a target of lp_d3's blinks).
EYE_MASK_REACH = 6.0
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


@dataclass(kw_only=True)
class _Region(RegionCandidates):
    """A region's candidates (chosen by :class:`ExemplarChoice`) and how it is drawn."""

    outline: np.ndarray  # landmarks the mask is drawn around
    growth: tuple[float, float]
    feather: float  # fraction of the IOD
    app_index: np.ndarray  # indices into appearance vectors of the region's frame pixels
    app_candidates: np.ndarray  # (K + 1, len(app_index)) the candidates' real values there
    gains: np.ndarray  # (K, 3) colour gain of each exemplar to the base around the region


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
#: mouth's teeth, of its brighter half and paler than its lips (see ``_blend_faded``).
#: lp_d6 (pale lips in white light) onto lp_d3 (brown lips, orange light): per-channel ratios
#: (0.69, 0.56, 0.38). Each held to 0.7 on its own and faded like the brightness, as before,
#: they were a grey 0.7 that her pale tongue hardly took: a cold lavender tongue in a warm face.
#: With the tint on teeth as well, lp_d18's cream teeth turned mint green on a pale-lipped
#: photo (130_03); faded out by grey alone, lp_d3's dim teeth still did on vr4.
MOUTH_LIGHT = (0.5, 1.6)
MOUTH_TINT = (0.75, 1.33)
#: ... and the inner half of the lips drawn from it (LIP_REACH), outside the inside, to these:
#: beside the clone's own lips, they are to be their colour. Held to MOUTH_LIGHT and
#: MOUTH_TINT, lp_d3's lips (mean RGB 101, 47, 35 in her orange light) stayed an orange band
#: on London 128_03's and 137_03's lips (147, 95, 103: blue wanted 1.84 x the brightness
#: gain, held to 1.33) and on vr4's and lp_d18's.
LIPS_LIGHT = (0.3, 3.0)
LIPS_TINT = (0.4, 2.5)
_LUMA = np.array([0.299, 0.587, 0.114])
#: The inside of the driving mouth (teeth, tongue, its darkness) is darkened no further than
#: the light on the whites of the eyes says (:func:`eye_whites`; brightened by the lips alone):
#: the lips' colour is their pigment as much as the light, and no one's tongue is as dark as
#: dark lips. lp_d18's open "oh" onto a photo of a man with dark lips (London 137_03): matched
#: to his lips (gain 0.5, a blue tint) his tongue was lavender grey and his lower teeth gone
#: in shadow, dlib read the opening 0.24-0.40 where the mapped shape's was 0.53-0.59; by the
#: eyes' whites, a pink tongue and both rows of teeth, 0.40-0.46. Brightened by the whites too
#: (lp_d18's dim whites against a lit photo's: gains up to 1.6), the dark of her mouth paled
#: and dlib read her 20 widest-open mouths flatter on the 30 London photos (shape ratio,
#: median, 0.76 -> 0.70). The inner half of the lips (LIP_REACH) keeps the lips' match. An eye
#: whose lids part less than this much of its width has no whites to measure (a blink: the
#: last open frame's whites hold).
WHITES_MIN_OPENING = 0.2
#: Where both faces' whites are known, the inside's tint is the whites' (the light's, where the
#: lips' is their pigment as much), and the teeth take it too, to white and not past it: a
#: channel the driving pixel has under another stays under it. With the lips' tint, faded
#: out on teeth, cap13_edit2's cream-orange teeth were yellow-green on vr1 (his lips 133, 57,
#: 41 in warm light, vr1's 110, 81, 76); with the whites', ivory. Whites darker than this
#: much of their face's lips (luma) are no whites: lp_d3's deep-set eyes in her orange light
#: read 55, 32, 23 (her lips 101, 47, 35), and took her teeth to mint green on London 117_03
#: (lp_d18's shadowed whites are 0.98 of his lips).
WHITES_OVER_LIPS = 0.75
#: ... and, so tinted, no pixel of the inside is bluer than it is green, or greener than it is
#: red, whatever the driving pixel was: a video's dark mouth is often bluer
#: than green (vr2's shadows: 52% of the lower half of his mouth onto lp_d9), and in the
#: whites' tint it drew a lavender-grey mouth on lp_d9 (still a dusky grey-red, 65, 44, 44).
#: Where the driving face has no whites to go by (dark, or not yet seen open), its teeth stand
#: in for them: the mean colour of the inside's pixels between its 75th and 95th percentiles of
#: grey that are paler than the first of these shares of the lips' saturation (a tongue is as
#: saturated as lips), at least the second of these pixels and the third share of the inside,
#: each channel over the fourth (teeth read redder than whites in one light: their mean
#: colour's red over green is 1.21, 1.11 and 1.16 times the whites' in cap13_edit2's, lp_d6's
#: and lp_d18's open mouths, blue over green 0.92-1.02), followed over frames a fifth of the
#: way each (a mouth shows its teeth a few frames at a time). Kept to the driver's colour,
#: lp_d3's teeth in her orange lamplight (121, 79, 58) were olive-yellow in vr1's white light
#: and on the London photos; with her teeth's, ivory (30 photos: mouth amplitude 28 -> 29 of
#: her pairs in the goal, mouth shape 20 -> 22; her 14 video pairs unchanged).
TEETH_AS_WHITES = (0.85, 24, 0.1, np.array([1.16, 1.0, 1.0]), 0.2)
#: Where the driving face shows both, its teeth (as TEETH_AS_WHITES reads them) take over from
#: its whites as far as the whites are the more saturated, fully at this much more: both are
#: white things in the same light, and what colours one more than the other is what is
#: mixed into it (lids, lashes and skin about a small or half-shut eye). vr2's eyes, small in a
#: dim studio, read 74, 53, 50 (saturation 0.32, red over green 1.41) and his teeth 80, 75, 73
#: (0.09): his whites' tint took the red out of his tongue, grey on lp_d19 (0.88, 1.08, 1.04;
#: by his teeth 1.05, 0.99, 0.92). Whites over teeth, saturation: franck looking down 0.40 /
#: 0.26, lp_d18 0.22 / 0.17, vr1 0.15 / 0.09, lp_d6 0.11 / 0.10, lp_d0 0.09 / 0.09.
#: Between two people only (``base_choice`` off): within one person the target's whites are
#: the same eyes read the same way, their error cancels, and the teeth on the driver's side
#: alone lost self-reenactment (median gap closed 0.69 -> 0.68; lp_d19 0.65 -> 0.62).
WHITES_OR_TEETH = 0.1
#: ... and the target's whites more saturated than this are no whites to match to (between two
#: people only, as WHITES_OR_TEETH): lp_d20's half-shut eyes in warm shade read 118, 73, 67
#: (saturation 0.44; cap12_edit's 0.56), mostly lid and skin, and tinted lp_d6's white teeth
#: salmon-orange on him (tint 1.28, 0.88, 0.80); the lips' match, faded out on teeth, keeps
#: them white. Whites of the other shared clips' portraits 0.09-0.33, of the 102 London
#: photos at most 0.27.
WHITES_MOST_SATURATED = 0.4
#: A mouth opened under the first of these inner-lip gaps (inter-ocular distances) has no
#: inside to show, only the line where its lips meet: it is drawn with the lips' colour match
#: throughout, the inside's light and teeth coming in up to the second. With the inside's, the
#: lips along that line, brighter than its dark middle, counted as teeth and kept the driver's
#: colour (a red-orange line between the lips of London photos under lp_d3's parted lips).
INSIDE_OPENING = (0.05, 0.15)
#: ... and a mouth shut under the first of these (inner-lip gaps, inter-ocular distances)
#: takes nothing from the driving mouth, which comes in up to the second: shut lips unlike the
#: target's (a driver's thin lips pressed, onto a photo's full ones) were the driver's inner
#: lips, colour-matched (LIP_REACH), softer than a photo's and without its own lips' sheen
#: (London 126_03 under lp_d18's shut mouth, her first 150 frames: sharpness ratio, median,
#: 0.63 -> 0.71; the closed third 0.62 -> 0.74).
SHUT_MOUTH = (0.02, 0.05)


def _teeth_greys(patch: np.ndarray, inner: np.ndarray) -> tuple[float, float]:
    """``(lo, hi)`` greys (0-1) of the inner mouth ``patch`` (where ``inner`` > 128) from which
    a pixel starts to count as its teeth and fully does (if it is paler than the lips, see
    ``_blend_faded``): its 25th and 50th percentiles. The teeth are the brighter half of a
    mouth, whatever the light; the dark gaps and shadow are the rest. From the median and the
    95th percentile, the half of a grimace's teeth below its median (a mouth of teeth, lp_d3's
    in her orange light) took the tint of the lips' colours (London 130_03's and vr1's pink
    over her orange: red 0.76, blue 1.33) and her cream teeth turned mint green."""
    lo, hi = _grey_percentiles(patch, inner, 0.25, 0.5)
    return float(lo), float(max(hi, lo + 0.05))


@njit(cache=True, nogil=True)
def _grey_percentiles(patch, inner, q0, q1):
    """``np.percentile(grey, (100 q0, 100 q1))`` (linear, as numpy computes it) of the greys
    ``(r + g + b) / 3 / 255`` of ``patch`` where ``inner`` > 128, or ``(1, 2)`` with under 8.

    A grey is one of 766 sums, so the order statistics come from their histogram, without
    the masked copy and the sort (numpy's percentile cost 0.16 ms a mouth)."""
    hist = np.zeros(766, np.int64)
    n = 0
    for y in range(inner.shape[0]):
        for x in range(inner.shape[1]):
            if inner[y, x] > 128:
                hist[np.int64(patch[y, x, 0]) + patch[y, x, 1] + patch[y, x, 2]] += 1
                n += 1
    if n < 8:
        return 1.0, 2.0
    return _percentile_of(hist, n, q0), _percentile_of(hist, n, q1)


@njit(cache=True, nogil=True)
def _percentile_of(hist, n, q):
    """numpy's linear percentile ``q`` (0-1) of the greys whose sums ``hist`` counts (``n``)."""
    virtual = (n - 1) * q  # numpy's virtual index (method 'linear')
    prev = np.floor(virtual)
    t = virtual - prev
    i0 = min(max(np.int64(prev), 0), n - 1)
    i1 = min(max(np.int64(prev) + 1, 0), n - 1)
    a = b = 0.0
    seen = 0
    for v in range(hist.shape[0]):
        c = hist[v]
        if c == 0:
            continue
        if seen <= i0 < seen + c:
            a = (v / 3.0) / 255.0  # as np.mean over the channels, then / 255
        if seen <= i1 < seen + c:
            b = (v / 3.0) / 255.0
            break
        seen += c
    d = b - a
    return b - d * (1.0 - t) if t >= 0.5 else a + d * t


def _teeth_colour(patch: np.ndarray, inner: np.ndarray, lips_sat: float) -> np.ndarray | None:
    """The colour ``(3,)`` the whites of the eyes would have in the driving mouth's light, from
    its teeth (``patch`` (h, w, 3) uint8 where ``inner`` > 128, see TEETH_AS_WHITES), or None
    where too few pixels are teeth."""
    pale, least, share, over_whites, _ = TEETH_AS_WHITES
    lo, hi = _grey_percentiles(patch, inner, 0.75, 0.95)
    n, total, found = _pale_mean(patch, inner, lo, hi, pale * lips_sat)
    if n < least or n < share * total:
        return None
    return found / over_whites


@njit(cache=True, nogil=True)
def _pale_mean(patch, inner, lo, hi, most_sat):
    """Over ``patch`` where ``inner`` > 128: how many pixels have a grey ``(r + g + b) / 765``
    in ``[lo, hi]`` and a saturation (:func:`_saturation_of`) under ``most_sat``, how many
    pixels there are, and those pixels' mean colour (3,) (one pass: numpy's masks cost 0.5 ms
    a mouth)."""
    acc = np.zeros(3)
    n = 0
    total = 0
    for y in range(inner.shape[0]):
        for x in range(inner.shape[1]):
            if inner[y, x] <= 128:
                continue
            total += 1
            r, g, b = patch[y, x, 0], patch[y, x, 1], patch[y, x, 2]
            grey = (np.float64(r) + g + b) / 765.0
            if lo <= grey <= hi and _saturation_of(r, g, b) < most_sat:
                n += 1
                acc[0] += r
                acc[1] += g
                acc[2] += b
    if n > 0:
        acc /= n
    return n, total, acc


def _whites_usable(whites: np.ndarray | None, lips: np.ndarray) -> bool:
    """Whether a face's eyes' whites (mean RGB ``(3,)``, or None) are whites to go by: brighter
    than WHITES_OVER_LIPS of its lips' (``(3,)``) luma."""
    return whites is not None and bool(_LUMA @ whites > WHITES_OVER_LIPS * (_LUMA @ lips))


def white_reference(whites: np.ndarray | None, teeth: np.ndarray | None,
                    lips: np.ndarray) -> np.ndarray | None:
    """The colour ``(3,)`` of white in a driving face's light, from the mean RGB colours
    ``(3,)`` of its eyes' whites (:func:`eye_whites`, or None), of its teeth (as
    :func:`_teeth_colour` reads them, or None) and of its lips: the whites, as far as they are
    no more saturated than the teeth (WHITES_OR_TEETH); the teeth where the whites are missing
    or darker than WHITES_OVER_LIPS of the lips (TEETH_AS_WHITES); None without either."""
    if not _whites_usable(whites, lips):
        return teeth
    if teeth is None:
        return whites
    share = min(max((_saturation(whites) - _saturation(teeth)) / WHITES_OR_TEETH, 0.0), 1.0)
    return whites + share * (teeth - whites)


def eye_whites(image: np.ndarray, points: np.ndarray) -> np.ndarray | None:
    """The mean RGB colour ``(3,)`` of the whites of a face's open eyes: inside each eye's
    six points (68-point scheme), the pixels between the 75th and the 95th percentile of grey
    (above the iris and lashes, below reflections in glasses); None when neither eye is open
    (see WHITES_MIN_OPENING) and six pixels wide or more."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) != 68:
        return None
    h, w = image.shape[:2]
    found = []
    for eye, opening in zip(("right_eye", "left_eye"), eye_openings(points), strict=True):
        poly = np.round(points[IBUG68_REGIONS[eye]]).astype(np.int32)
        x0, y0 = np.maximum(poly.min(axis=0), 0)
        x1, y1 = np.minimum(poly.max(axis=0) + 1, (w, h))
        if not opening >= WHITES_MIN_OPENING or x1 - x0 < 6 or y1 - y0 < 2:
            continue
        mask = np.zeros((y1 - y0, x1 - x0), dtype=np.uint8)
        cv2.fillPoly(mask, [poly - (x0, y0)], 255)
        pixels = image[y0:y1, x0:x1][mask > 0].astype(np.float64)
        if len(pixels) < 6:
            continue
        grey = pixels.mean(axis=1)
        lo, hi = np.percentile(grey, [75, 95])
        found.append(pixels[(grey >= lo) & (grey <= hi)])
    return np.concatenate(found).mean(axis=0) if found else None


@njit(cache=True, nogil=True, inline="always")
def _saturation_of(r, g, b):
    """``(max - min) / max`` of one colour's channels (max at least 1)."""
    hi = max(np.float64(r), np.float64(g), np.float64(b))
    lo = min(np.float64(r), np.float64(g), np.float64(b))
    return (hi - lo) / max(hi, 1.0)


def _saturation(rgb: np.ndarray) -> float:
    """``(max - min) / max`` of a colour ``(3,)`` (:func:`_saturation_of`)."""
    c = np.asarray(rgb, dtype=np.float64)
    return float(_saturation_of(c[0], c[1], c[2]))


def mouth_gain(lips_clone: np.ndarray, lips_source: np.ndarray,
               light_range: tuple[float, float] = MOUTH_LIGHT,
               tint_range: tuple[float, float] = MOUTH_TINT) -> tuple[float, np.ndarray]:
    """``(light, tint (3,))`` that make the driving frame's mouth colours the clone's, from
    the mean RGB colours ``(3,)`` of the two faces' lips (or of their eyes' whites, see
    WHITES_MIN_OPENING), held to ``light_range`` and ``tint_range`` (MOUTH_LIGHT,
    MOUTH_TINT; LIPS_LIGHT, LIPS_TINT for the lips)."""
    clone = np.asarray(lips_clone, dtype=np.float64)
    source = np.maximum(np.asarray(lips_source, dtype=np.float64), 1.0)
    light = float(_LUMA @ clone) / max(float(_LUMA @ source), 1.0)
    tint = np.clip(clone / source / max(light, 1e-6), *tint_range)
    return min(max(light, light_range[0]), light_range[1]), tint


@njit(cache=True, nogil=True)
def _blend_faded(dst, patch, alpha, tri, light, tint, weight, teeth, inside, light_in,
                 tint_in, lips_sat, tint_teeth):
    """Blend ``patch`` into ``dst`` with ``alpha / 255 * weight`` where covered, its colour
    multiplied by ``light`` faded out towards white, ``1 + (light - 1) (1 - grey)`` (grey in
    [0, 1]), and by ``tint`` (3,). Where ``inside`` (uint8) is 255 the gains are ``light_in``
    and ``tint_in`` instead (blended between), and the tint fades out over ``teeth`` = (lo,
    hi), the greys from which a pixel of the mouth starts to be, and is, of its brighter half
    (its teeth, see ``_teeth_greys``), as far as it is paler than the lips (under half their
    saturation ``lips_sat``: wholly; as saturated: not at all): teeth keep their colour (the
    lips' difference in colour is the lips' own pigment as much as the light's), the tongue
    takes the target's warmth, however pale it is. The lips keep all of their tint: brighter
    than a shut mouth's dark inside, they had counted as its teeth and kept the driver's colour
    (lp_d3's orange lower lip on London photos, and the lower lip's inner edge below her
    teeth). A tooth drawn in the lips' band, or between lips hardly parted, is the inside's all
    the same."""
    lo, hi = teeth
    for y in range(tri.shape[0]):
        for x in range(tri.shape[1]):
            a = alpha[y, x] / 255.0 * weight
            if a <= 0.0 or tri[y, x] < 0:
                continue
            grey = (np.float64(patch[y, x, 0]) + patch[y, x, 1] + patch[y, x, 2]) / 765.0
            # The teeth's share: bright, and paler than the lips (a lip as bright is no tooth).
            sat = _saturation_of(patch[y, x, 0], patch[y, x, 1], patch[y, x, 2])
            pale = min(max((lips_sat - sat) / (0.5 * lips_sat + 1e-6), 0.0), 1.0)
            tooth = pale * min(max((grey - lo) / (hi - lo), 0.0), 1.0)
            # A tooth is the inside's wherever it is drawn: between lips hardly parted (the
            # inside's share low, INSIDE_OPENING) a grimace's teeth took the lips' match.
            m = max(inside[y, x] / 255.0, tooth)
            g = 1.0 + (light + m * (light_in - light) - 1.0) * (1.0 - grey)
            fade = 1.0 if tint_teeth else 1.0 - tooth  # the tint's share
            p0, p1, p2 = patch[y, x, 0], patch[y, x, 1], patch[y, x, 2]
            r = _tinted(p0, g, tint[0] + m * (tint_in[0] - tint[0]), fade)
            gr = _tinted(p1, g, tint[1] + m * (tint_in[1] - tint[1]), fade)
            b = _tinted(p2, g, tint[2] + m * (tint_in[2] - tint[2]), fade)
            if tint_teeth and m > 0.0:
                # The whites' tint takes warm teeth to white, not past it, and the inside
                # no bluer than it is green, nor greener than red (see WHITES_OVER_LIPS).
                g2 = min(gr, r)
                b2 = min(b, g2)
                gr += m * (g2 - gr)
                b += m * (b2 - b)
            for c, v in ((0, r), (1, gr), (2, b)):
                v = np.floor(min(max(v + 0.5, 0.0), 255.0))  # a uint8 colour, then blended
                d = dst[y, x, c] * (1.0 - a) + a * v
                dst[y, x, c] = np.uint8(min(max(d + 0.5, 0.0), 255.0))


@njit(cache=True, nogil=True, inline="always")
def _tinted(value, gain, tint, fade):
    """One channel ``value`` of the driving mouth times ``gain`` and ``tint`` (its share
    ``fade``), see ``_blend_faded``."""
    return value * gain * (1.0 + (tint - 1.0) * fade)


def _sharpen_to(patch: np.ndarray, region: np.ndarray, lips: np.ndarray) -> None:
    """Sharpen ``patch`` (the driving mouth, (h, w, 3) uint8, in place) as far as its lips
    (``lips``, (h, w) bool) are softer than the clone's lips in ``region`` (as drawn, the
    same box): an unsharp mask of gain their Laplacians' spread over its own less one, held
    to MOUTH_SHARPEN."""
    if lips.sum() < 16:
        return
    def spread(image: np.ndarray) -> float:
        grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
        return float(cv2.Laplacian(grey, cv2.CV_32F)[lips].std())
    sigma, most = MOUTH_SHARPEN
    gain = min(max(spread(region) / max(spread(patch), 1e-6) - 1.0, 0.0), most)
    if gain < 0.02:
        return
    blurred = cv2.GaussianBlur(patch, (0, 0), sigma)
    cv2.addWeighted(patch, 1.0 + gain, blurred, -gain, 0.0, dst=patch)


def _uncover_weight(ratio: float) -> float:
    """How much of an eye :func:`_uncover_eye` draws, for the clone's eye opening over the
    photo's ``ratio`` (UNCOVERED_EYE)."""
    full, none = UNCOVERED_EYE
    return min(max((none - ratio) / (none - full), 0.0), 1.0)


def _uncover_eye(face: np.ndarray, eye: int, ratio: float, lower_by: float,
                 image: np.ndarray, points: np.ndarray, x0: int, y0: int,
                 out: np.ndarray, turn: tuple[float, float] = (0.0, 0.0)) -> None:
    """Draw eye ``eye``'s inside (0 the right eye, points 36-41, 1 the left; between the lids
    of ``face``, 68 points in frame pixels) as the eye of ``image`` (an upsampled copy of the
    frame it is drawn from, landmarks ``points`` there) moved by the similarity of its
    corners, and down by ``lower_by`` eye widths (how much lower the clone's upper lid is than
    its, :func:`~aamclone.clone.lid_heights`), its iris turned by ``turn`` = (shift, where the
    iris is; see :func:`_turn_field`), where the clone's eye opens no wider than it (its
    opening over that eye's, ``ratio``; see UNCOVERED_EYE), into ``out`` (the face's box at
    ``(x0, y0)``). One resampling of the upsampled copy: turned in the frame drawn, by a
    second bilinear resampling, the eyes lost their lashes' detail (face sharpness against the
    photos' own, median over 90 photo pairs, 0.834 -> 0.782)."""
    weight = _uncover_weight(ratio)
    h, w = out.shape[:2]
    idx = IBUG68_REGIONS[("right_eye", "left_eye")[eye]]
    poly = face[idx]
    by0, by1, bx0, bx1 = _bounds(poly[:, 0], poly[:, 1], 2, x0, y0, h, w)
    if weight <= 0.0 or bx1 - bx0 < 3 or by1 - by0 < 2:
        return
    corners = [idx[0], idx[3]]  # the eye's two corners
    box = np.array([x0 + bx0, y0 + by0], dtype=np.float64)
    size = (bx1 - bx0, by1 - by0)
    to_source = fit_similarity(face[corners] - box, points[corners])
    # An upper lid lower than the source's looks down: the eye turns down with it, across
    # the clone's corner line.
    if lower_by > 0:
        across = face[corners[1]] - face[corners[0]]  # an eye width long
        to_source[:, 2] -= to_source[:, :2] @ (lower_by * np.array([-across[1], across[0]]))
    field = _turn_field(face, eye, *turn, box, size)
    if field is None:
        drawn = cv2.warpAffine(image, to_source, size, flags=cv2.INTER_LINEAR
                               | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
    else:  # pulled from behind along the corner line, then into the upsampled copy
        px, py = field
        a = to_source.astype(np.float32)
        drawn = cv2.remap(image, a[0, 0] * px + a[0, 1] * py + a[0, 2],
                          a[1, 0] * px + a[1, 1] * py + a[1, 2], cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REPLICATE)
    mask = _polygon_mask(poly, box[0], box[1], (size[1], size[0]))
    alpha = mask.astype(np.float32)[..., None] * (weight / 255.0)
    roi = out[by0:by1, bx0:bx1]
    roi[:] = (roi * (1.0 - alpha) + drawn * alpha + 0.5).astype(np.uint8)


def _turn_field(face: np.ndarray, eye: int, shift: float, iris_x: float, box: np.ndarray,
                size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray] | None:
    """Where each pixel of a box (top-left ``box`` (2,) frame pixels, ``size`` (w, h)) over
    eye ``eye`` of ``face`` (68 points, frame pixels) is drawn from, ``(x, y)`` (h, w) float32
    box pixels, for its iris, at ``iris_x`` along its corner line (eye widths from the
    corners' midpoint, towards the image's right corner, as
    :func:`~aamclone.landmarks.iris_positions` gives it), to move ``shift`` eye widths along
    that line: within IRIS_TURN's reach of the iris's new centre the eye moves whole, the
    white between it and each corner stretches or squeezes, by the corners nothing moves
    (None: nothing moves at all)."""
    idx = IBUG68_REGIONS[("right_eye", "left_eye")[eye]]
    left, right = face[idx[0]], face[idx[3]]
    width = float(np.hypot(*(right - left)))
    if not width >= 4.0 or not np.isfinite(iris_x):
        return None
    reach, end = IRIS_TURN[1], IRIS_TURN[3]
    # The white ahead of the iris is squeezed at most to 40% (a warp that does not fold):
    # |shift| <= 1.5 (end - reach - |iris_x + shift|).
    ahead = np.sign(shift) * iris_x  # how far the iris is already that way
    if abs(shift) > 1.5 * (end - reach - abs(iris_x + shift)):
        shift = np.sign(shift) * max(0.6 * (end - reach - ahead), 0.0)
    if abs(shift) < 1e-3:
        return None
    centre = iris_x + shift  # where the iris goes
    u = (right - left) / width
    mid = 0.5 * (left + right) - box  # in the box's pixels
    xs = np.arange(size[0], dtype=np.float32)[None, :]
    ys = np.arange(size[1], dtype=np.float32)[:, None]
    # Eye widths along the corner line, and how much of the shift each pixel takes.
    t = (xs - np.float32(mid[0])) * np.float32(u[0] / width) \
        + (ys - np.float32(mid[1])) * np.float32(u[1] / width)
    lo, hi = centre - reach, centre + reach
    whole = np.minimum((t + np.float32(end)) * np.float32(1 / max(lo + end, 1e-6)),
                       (np.float32(end) - t) * np.float32(1 / max(end - hi, 1e-6)))
    np.clip(whole, 0.0, 1.0, out=whole)
    d = whole * np.float32(shift * width)  # pixels along the line, pulled from behind
    return xs - d * np.float32(u[0]), ys - d * np.float32(u[1])


def _turn_iris(face: np.ndarray, eye: int, shift: float, iris_x: float, x0: int, y0: int,
               out: np.ndarray) -> None:
    """Move eye ``eye``'s iris, drawn in ``out`` (the face's box at ``(x0, y0)``), by
    ``shift`` eye widths along its corner line, between its lids (:func:`_turn_field`): for an
    eye drawn from the mesh, not (only) by :func:`_uncover_eye`, which turns it as it draws.
    Resampled again, with Lanczos: bilinear, the lashes of the eyes opened wider than the
    photo's blurred (8 photo pairs under lp_d18 and lp_d6: face sharpness, median, 0.821 ->
    0.796; with Lanczos 0.821, as unturned)."""
    h, w = out.shape[:2]
    poly = face[IBUG68_REGIONS[("right_eye", "left_eye")[eye]]]
    by0, by1, bx0, bx1 = _bounds(poly[:, 0], poly[:, 1], 2, x0, y0, h, w)
    if bx1 - bx0 < 3 or by1 - by0 < 2:
        return
    box = np.array([x0 + bx0, y0 + by0], dtype=np.float64)
    field = _turn_field(face, eye, shift, iris_x, box, (bx1 - bx0, by1 - by0))
    if field is None:
        return
    roi = out[by0:by1, bx0:bx1]
    moved = cv2.remap(roi, *field, cv2.INTER_LANCZOS4, borderMode=cv2.BORDER_REPLICATE)
    alpha_blend(roi, moved, _polygon_mask(poly, box[0], box[1], roi.shape[:2]))


#: Per eye (0 the right, 1 the left): its upper lid's points from the image's left corner to
#: its right one (the landmarks' eye table), and its brow's.
_UPPER_LIDS = tuple(np.array([left, *(upper for upper, _ in lids), right])
                    for left, right, lids in IBUG68_EYE_LIDS)
_BROWS = (IBUG68_REGIONS["right_brow"], IBUG68_REGIONS["left_brow"])
#: Samples of each segment of the lid's smooth line.
_LID_SAMPLES = 4


def _catmull_rom(q: np.ndarray, k: int) -> np.ndarray:
    """The Catmull-Rom curve through the points ``q`` (m, d), ``k`` samples a segment:
    ``((m - 1) k + 1, d)``, the ends reflected for their tangents."""
    p = np.vstack([2.0 * q[0] - q[1], q, 2.0 * q[-1] - q[-2]])
    t = (np.arange(k) / k)[:, None]
    t2, t3 = t * t, t * t * t
    out = [0.5 * (2.0 * p[i] + (p[i + 1] - p[i - 1]) * t
                  + (2.0 * p[i - 1] - 5.0 * p[i] + 4.0 * p[i + 1] - p[i + 2]) * t2
                  + (3.0 * (p[i] - p[i + 1]) + p[i + 2] - p[i - 1]) * t3)
           for i in range(1, len(p) - 2)]
    return np.vstack([*out, q[-1:]])


#: The lid's smooth line is linear in its four points: this matrix (13, 4) of them.
_LID_CURVE = _catmull_rom(np.eye(4), _LID_SAMPLES)


def _lid_margin_lines(points: np.ndarray, eye: int) -> tuple[np.ndarray, float]:
    """Eye ``eye``'s three lines of :data:`LID_MARGIN` (3, m, 2): its upper lid (smooth, and
    extended past its corners along their line), the margin's band above it and the line
    where the lid's skin returns to the mesh's warp; and the eye's width."""
    band, skin, end = LID_MARGIN
    return _margin_lines(np.asarray(points, dtype=np.float64), _UPPER_LIDS[eye],
                         _BROWS[eye], _LID_CURVE, band, skin, end)


@njit(cache=True, nogil=True)
def _margin_lines(points, lid_idx, brow_idx, curve, band, skin, end):
    """:func:`_lid_margin_lines` compiled (a dozen small numpy operations cost 60 us)."""
    lid = points[lid_idx]
    ax, ay = lid[-1, 0] - lid[0, 0], lid[-1, 1] - lid[0, 1]
    width = np.hypot(ax, ay)
    ux, uy = ax / max(width, 1e-6), ay / max(width, 1e-6)
    m = curve.shape[0] + 2
    lines = np.empty((3, m, 2))
    lines[0, 0, 0], lines[0, 0, 1] = lid[0, 0] - ux * end * width, lid[0, 1] - uy * end * width
    lines[0, 1:m - 1] = curve @ lid
    lines[0, m - 1, 0] = lid[-1, 0] + ux * end * width
    lines[0, m - 1, 1] = lid[-1, 1] + uy * end * width
    brow = points[brow_idx]
    order = np.argsort(brow[:, 0])
    brow_x, brow_y = brow[order, 0].copy(), brow[order, 1].copy()
    for i in range(m):
        x, y = lines[0, i, 0], lines[0, i, 1]
        back_y = y + skin * (np.interp(x, brow_x, brow_y) - y)
        lines[2, i, 0], lines[2, i, 1] = x, back_y
        # The band above, no more than half way to that line (a lid close under its brow).
        lines[1, i, 0] = x + uy * band * width
        lines[1, i, 1] = max(y - ux * band * width, 0.5 * (y + back_y))
    return lines, width


def _strip_triangles(m: int) -> np.ndarray:
    """Triangles (4 (m - 1), 3) of two strips between three lines of ``m`` points each,
    stacked (line 0: indices 0..m-1, and so on)."""
    tris = []
    for a in (0, m):
        b = a + m
        for i in range(m - 1):
            tris += [(a + i, a + i + 1, b + i + 1), (a + i, b + i + 1, b + i)]
    return np.array(tris, dtype=np.int32)


_LID_STRIPS = _strip_triangles(3 * _LID_SAMPLES + 3)


def _slide_upper_lid(face: np.ndarray, eye: int, image: np.ndarray, points: np.ndarray,
                     triangles: np.ndarray, x0: int, y0: int, out: np.ndarray) -> None:
    """Redraw eye ``eye``'s upper lid (0 the right eye, 1 the left) of ``face`` (68 points,
    frame pixels) from ``image`` (an upsampled copy of the frame it is drawn from, landmarks
    ``points`` there; the mesh's ``triangles``) with its margin moved as the lid moved
    (:data:`LID_MARGIN`), into ``out`` (the face's box at ``(x0, y0)``).

    The lid's strips are drawn whole: along their outline, but for the lid's line between its
    corners, they sample where the mesh's own warp does (so they meet it without a seam, and
    nothing is blended from two warps a little apart: a blur on the lid's skin)."""
    dst, width = _lid_margin_lines(face, eye)
    if width < 8.0:  # too small to show a margin
        return
    if abs(_upper_lids(face)[eye] - _upper_lids(points)[eye]) < LID_MARGIN_STILL:
        return  # the mesh's warp carries it as well
    src, _ = _lid_margin_lines(points, eye)
    # The outline's points that the mesh's warp draws: the skin's line and the line's ends.
    m = dst.shape[1]
    edge = np.concatenate([dst[2], dst[:2, [0, m - 1]].reshape(-1, 2)])
    mapped = np.empty_like(edge)
    through_mesh(edge, face, points, triangles, mapped)
    src[2] = mapped[:m]
    src[:2, [0, m - 1]] = mapped[m:].reshape(2, 2, 2)
    dst, src = dst.reshape(-1, 2), src.reshape(-1, 2)
    h, w = out.shape[:2]
    by0, by1, bx0, bx1 = _bounds(dst[:, 0], dst[:, 1], 1, x0, y0, h, w)
    if bx1 - bx0 < 4 or by1 - by0 < 4:
        return
    bh, bw = by1 - by0, bx1 - bx0
    tri = rasterise(dst, _LID_STRIPS, x0 + bx0, y0 + by0, np.empty((bh, bw), np.int32))
    patch = np.empty((bh, bw, 3), dtype=np.uint8)
    sample_mesh(image, src, dst, _LID_STRIPS, tri, x0 + bx0, y0 + by0, patch,
                np.empty((len(_LID_STRIPS), 2, 3)), np.empty((bh, bw), np.float32),
                np.empty((bh, bw), np.float32), cv2.INTER_LINEAR, cv2.BORDER_REPLICATE)
    copy_covered(patch, tri, out[by0:by1, bx0:bx1], np.empty((bh, bw), np.uint8), False)


def _upper_lids(points: np.ndarray) -> np.ndarray:
    """Each eye's upper lid above its corner line, in eye widths (2,): the mean of its two
    :func:`~aamclone.clone.lid_heights`."""
    return lid_heights(points)[:, :2].mean(axis=1)


def _close_lid_gaps(face: np.ndarray, ratios: np.ndarray, x0: int, y0: int,
                    out: np.ndarray) -> None:
    """Fill in the gap between the lids of each eye of ``face`` (68 points, frame pixels)
    whose opening over that of the eye it was drawn from, ``ratios`` (2,), is under
    LID_GAP's second value, from the lids around it, in ``out`` (the face's box at
    ``(x0, y0)``)."""
    lo, hi = LID_GAP
    h, w = out.shape[:2]
    for eye, ratio in zip(("right_eye", "left_eye"), ratios, strict=True):
        weight = min(max((hi - ratio) / (hi - lo), 0.0), 1.0)
        if weight <= 0.0:
            continue
        poly = face[IBUG68_REGIONS[eye]]
        by0, by1, bx0, bx1 = _bounds(poly[:, 0], poly[:, 1], 4, x0, y0, h, w)
        if bx1 - bx0 < 4 or by1 - by0 < 3:
            continue
        roi = out[by0:by1, bx0:bx1]
        mask = _polygon_mask(poly, x0 + bx0, y0 + by0, roi.shape[:2])
        # The slit and the pixel around it (its bright edge), filled from beyond; only as
        # far as it is brighter than the lids around it (a dark line of lashes is a shut eye).
        mask = cv2.dilate(np.where(mask > 64, 255, 0).astype(np.uint8), np.ones((3, 3), np.uint8))
        if not mask.any() or mask.all():  # (an eye outside the frame: no lids around it)
            continue
        # Pixel by pixel: a catchlight in a dark line of lashes goes (to the darker of the
        # lids around and the lashes beside it), the lashes stay.
        filled = np.minimum(cv2.inpaint(roi, mask, 2, cv2.INPAINT_TELEA),
                            cv2.morphologyEx(roi, cv2.MORPH_OPEN, np.ones((5, 5), np.uint8)))
        lo_b, hi_b = LID_GAP_BRIGHT
        bright = roi.mean(axis=2) - filled.mean(axis=2)
        alpha = np.clip((bright - lo_b) / (hi_b - lo_b), 0.0, 1.0).astype(np.float32)
        alpha = (alpha * (mask > 0))[..., None] * weight  # (soft already: by brightness)
        roi[:] = (roi * (1.0 - alpha) + filled * alpha + 0.5).astype(np.uint8)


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


def _polygon_mask(poly: np.ndarray, ox: float, oy: float, size: tuple[int, int]) -> np.ndarray:
    """The polygon ``poly`` ((m, 2) frame pixels) filled in a box at ``(ox, oy)`` of ``size``
    ``(h, w)``: a uint8 mask, 255 inside, anti-aliased at 1/16 px."""
    mask = np.zeros(size, dtype=np.uint8)
    shifted = np.empty((len(poly), 2), np.int32)
    _shift16(poly[:, 0], poly[:, 1], ox, oy, shifted)
    cv2.fillPoly(mask, [shifted], 255, cv2.LINE_AA, 4)
    return mask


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
    return _Region(name, idx, cand, outline=np.asarray(outline), growth=(gx, gy),
                   feather=feather, app_index=app_index,
                   app_candidates=np.ascontiguousarray(low[:, app_index]), gains=gains)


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
    sharpen : float
        How much the upsampled copies are sharpened (:class:`~aamclone.warp.FineImage`; a
        one-photo target's :data:`FINE_SHARPEN`).

    Attributes
    ----------
    base_choice : bool
        Draw the face itself from the real frame nearest the clone (:meth:`choose_base`), not
        always the portrait: for a target of the driver's own person (``CloneSession`` sets it
        where ``Mapping.one_person`` is at least 0.5). Off by default: between two people the
        measures went both ways (lp_d6 onto six others: eye-opening r lp_d10 0.69 -> 0.59,
        lp_d19 0.29 -> 0.53; lp_d19's sharpness ratio 0.78 -> 0.69, under the 0.7 goal).
        Off, the driver's teeth also stand in for whites more saturated than they are
        (WHITES_OR_TEETH, between two people only).
    """

    def __init__(self, frame: ReferenceFrame, exemplars: Exemplars, image: np.ndarray,
                 points: np.ndarray, appearance: tuple[np.ndarray, np.ndarray] | None = None,
                 regions: dict | None = None, base: FineImage | None = None,
                 sharpen: float = 0.0) -> None:
        n = len(frame.points)
        # The eyes' whites of the scene's frame and (the last found) of the driving frames,
        # for the driving mouth's light (see WHITES_MIN_OPENING).
        self._whites = eye_whites(image, points)
        self._source_whites: np.ndarray | None = None
        self._source_teeth: np.ndarray | None = None  # (TEETH_AS_WHITES)
        self._source_mouth_drawn = 0.0  # (source_mouth_weight)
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
        self._fine = [LazyFineImage(exemplars.images[k], SUPERSAMPLE, exemplars.points[k],
                                    sharpen=sharpen)
                      for k in keep]
        self._fine_points = [f.points(exemplars.points[k]) for f, k in zip(self._fine, keep,
                                                                            strict=True)]
        shapes = exemplars.shapes[keep]
        self._base_fine = base if base is not None else FineImage.of(
            image, SUPERSAMPLE, points, sharpen=sharpen)
        self._base_fine_points = self._base_fine.points(points)
        # (The portrait's upper lids, for UNCOVERED_EYE's look down: measured once.)
        self._base_upper_lids = (_upper_lids(self._base_fine_points) if len(points) == 68
                                 else None)
        # (Whole values, from uint8 images: kept as uint8 for the bases' appearance parameters.)
        self._low = low.astype(np.uint8)
        self.regions: list[_Region] = [
            _exemplar_region(frame, name, spec, low, base_shape, shapes, self._unit)
            for name, spec in regions.items()] if keep else []
        # Where the eyes of a face without eye regions (a photo) look (IRIS_TURN; a video
        # target's eyes are its exemplars'), and how far its irises are turned now.
        self._rest_irises = (iris_positions(image, points)
                             if len(points) == 68 and not self.regions else None)
        self._iris_shift = np.zeros(2)
        # (K + 1, 2, 2) where the base's and the exemplars' eyes look (NaN: not found).
        irises = np.stack([iris_positions(image, points)]
                          + [iris_positions(exemplars.images[k], exemplars.points[k])
                             for k in keep]) if self.regions else np.zeros((0, 2, 2))
        # The faces the base can be drawn from (see BASE_MARGIN): the portrait's and the
        # exemplars' whole shapes, and which are sharp enough.
        self.base_choice = False
        self._base_exemplars = np.array([-1] + list(keep), dtype=np.int64)
        base_shapes = _centred(np.concatenate([base_shape[None], shapes]), self._unit)
        # Which are sharp enough is found when first asked (see base_sharp): 20 ms a scene
        # that a target of another person never uses.
        self._base_sharp: np.ndarray | None = None
        self._sharp_regions = [(np.asarray(o), gx * RING_GROWTH, gy * RING_GROWTH)
                               for _, o, gx, gy, _ in regions.values()] if self.regions else []
        self._affines = np.zeros((len(frame.triangles), 2, 3))
        self.last_choice: dict[str, list[tuple[int, float]]] = {}
        self._has_mouth = is_ibug68(n)
        # The mouths the clone's is compared with to decide how much of the driving frame's
        # inner mouth to show: the base's and the exemplars' (a one-shot target has only the
        # base, and no exemplar regions), their openings, and the eyes' (see EYE_STRETCH).
        mouth = openings = eye_open = None
        if self._has_mouth:
            idx = np.asarray(EXEMPLAR_REGIONS["mouth"][0])
            mouth = (idx, _centred(np.concatenate([base_shape[None, idx], shapes[:, idx]]),
                                   self._unit))
            # (K + 1,) the base's and the exemplars' mouth openings.
            openings = np.array([mouth_opening(base_shape)] + [mouth_opening(q) for q in shapes])
            # (K + 1, 2) the base's and the exemplars' eye openings (see EYE_STRETCH).
            eye_open = np.array([eye_openings(q) for q in [base_shape, *shapes]])
        self._choice = ExemplarChoice(self.regions, self._unit, base_shapes, irises, eye_open,
                                      mouth, openings)
        self.set_appearance(appearance)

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
        return self._choice.uses_gaze

    @property
    def turns_irises(self) -> bool:
        """Whether the driving face's irises turn the clone's (a photo's eyes, IRIS_TURN)."""
        return self._rest_irises is not None and bool(np.isfinite(self._rest_irises[:, 0]).any())

    def set_appearance(self, appearance: tuple[np.ndarray, np.ndarray] | None) -> None:
        """Use this appearance basis ``(mean, components)`` for the parameters of :meth:`draw`."""
        parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, int]] = []
        self._base_lams = None
        if appearance is not None:
            mean = np.asarray(appearance[0], np.float64)
            comps = np.asarray(appearance[1], np.float64)
            # (K + 1, l) the portrait's and the exemplars' own parameters (as project gives).
            self._base_lams = ((self._low - mean) @ comps.T).astype(np.float32)
            parts = [appearance_parts(r.app_candidates, mean, comps, r.app_index)
                     for r in self.regions]
        # (A new list: a copy's basis is its own.)
        self._choice.app_parts = parts

    def copy(self, appearance: tuple[np.ndarray, np.ndarray] | None = None) -> RealTexture:
        """The same precomputation with its own state (for another scene or thread), with
        another appearance basis if given."""
        other = object.__new__(RealTexture)
        other.__dict__.update(self.__dict__)
        other.regions = [dataclasses.replace(r, weights=None, winner=None) for r in self.regions]
        other._affines = np.zeros_like(self._affines)
        other.last_choice = {}
        other._source_whites = None
        other._source_teeth = None
        other._source_mouth_drawn = 0.0
        other._iris_shift = np.zeros(2)
        other._choice = self._choice.copy(other.regions)
        if appearance is not None:
            other.set_appearance(appearance)
        return other

    @property
    def source_mouth_weight(self) -> float:
        """How much of the last drawn mouth's inside came from the driving frame (0 to 1;
        smoothed over frames, see SOURCE_MOUTH and OPEN_DEFICIT; none for a shut mouth,
        SHUT_MOUTH)."""
        return self._source_mouth_drawn

    def reset(self) -> None:
        """Forget the smoothing over frames (an unrelated stream of frames follows)."""
        self._choice.reset()
        self._source_whites = None
        self._source_teeth = None
        self._source_mouth_drawn = 0.0
        self._iris_shift = np.zeros(2)

    # -- choosing ----------------------------------------------------------------------------
    def shape_distances(self, k: int, shape: np.ndarray) -> np.ndarray:
        """Squared shape distances (K + 1,) of region ``k``'s candidates (base first), in
        SHAPE_SCALE units."""
        return self._choice.distances(k, shape, None)

    def distances(self, k: int, shape: np.ndarray, lam: np.ndarray | None) -> np.ndarray:
        """Squared distances (K + 1,) of region ``k``'s candidates (base first) to the clone
        (:meth:`ExemplarChoice.distances`)."""
        return self._choice.distances(k, shape, lam)

    def choose(self, k: int, d2: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, float]:
        """Exemplar indices and weights for region ``k``, and the base's weight (smoothed),
        given every region's :meth:`distances` ``d2`` (:meth:`ExemplarChoice.choose`)."""
        return self._choice.choose(k, d2)

    def choose_base(self, shape: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The frames the face is drawn from, as indices (0 the portrait, ``k + 1`` exemplar
        ``k``) and weights (summing to 1), for a clone of ``shape`` (n, 2, model frame): the
        portrait alone unless :attr:`base_choice` (see BASE_MARGIN). Updates the smoothing."""
        if not self.base_choice or len(self._choice.base_shapes) < 2:
            return _PORTRAIT
        return self._choice.choose_base(shape, self.base_sharp)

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
                sharp = sharp_enough(measured)
            self._base_sharp = sharp
        return self._base_sharp

    @property
    def base_weights(self) -> np.ndarray | None:
        """(K + 1,) the bases' weights in the last frame (None before one, or when
        :attr:`base_choice` is off)."""
        return self._choice.base_weights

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
    def _margins_carried(self) -> bool:
        """Whether the lids carry their margins (LID_MARGIN) and a shut eye's region reaches
        as far as the base's open eye (EYE_MASK_REACH): for iBUG 68 models, between two
        people. With :attr:`base_choice` (the driver's own person) the face comes from the
        real frame nearest the clone, its eyes about as open: self-reenactment lost with
        them (gap closed, lp_d0 0.86 -> 0.82, lp_d19 0.65 -> 0.62)."""
        return self._base_upper_lids is not None and not self.base_choice

    def slide_lids(self, face: np.ndarray, image: np.ndarray, points: np.ndarray, x0: int,
                   y0: int, out: np.ndarray) -> None:
        """Redraw both upper lids of a face just drawn from ``image`` (a base's upsampled
        copy, landmarks ``points`` there) at ``face`` (frame pixels) into ``out`` (the face's
        box at ``(x0, y0)``), their margins carried with them (:data:`LID_MARGIN`; iBUG 68
        models only; not with :attr:`base_choice`, see :meth:`_margins_carried`). Where the
        eyes have regions (a video's exemplars) they are drawn in them (:meth:`draw`), always
        from real pixels and over the margin's band: not here (half the cost)."""
        if self._margins_carried() and not self.uses_gaze:
            for eye in (0, 1):
                _slide_upper_lid(face, eye, image, points, self.frame.triangles, x0, y0, out)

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
        d2 = self._choice.region_distances(
            shape, lam, source.gaze() if source is not None and self.uses_gaze else None)
        opens = self._choice.eye_openings
        # The openings of the eyes the clone's are drawn from (the base's unless an exemplar's).
        drawn_open = None if opens is None else opens[0].copy()
        carried = self._margins_carried()
        # (The clone's eyes, for EYE_MASK_REACH.)
        clone_open = eye_openings(shape) if carried and opens is not None else None
        for k, r in enumerate(self.regions):
            idx, wts, base_w = self.choose(k, d2)
            self.last_choice[r.name] = [(int(i), float(v)) for i, v in zip(idx, wts, strict=True)]
            real_base = r.name in BASE_REAL and base_w > 0.0
            if not real_base and (len(idx) == 0 or base_w > BASE_ALONE):
                continue
            eye = self._choice.eye_of[k]
            if eye is not None and drawn_open is not None:
                drawn_open[eye] = ((float(wts @ opens[1 + idx, eye]) + base_w * opens[0, eye])
                                   / max(float(wts.sum()) + base_w, 1e-9))
            sigma = r.feather * self._unit * scale
            shifted = np.empty((len(r.outline), 2), np.int32)
            grow_y = r.growth[1]
            if eye is not None and clone_open is not None:  # as over the base's eye
                shut = max(float(clone_open[eye]), 1e-3)
                grow_y *= min(max(opens[0, eye] / shut, 1.0), EYE_MASK_REACH)
            by0, by1, bx0, bx1 = _region_outline(shape, r.outline, r.growth[0], grow_y,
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
            slide = eye is not None and carried
            for j, wt in zip(idx, wts, strict=True):
                sample_mesh(self._fine[j].image, self._fine_points[j], face,
                            self.frame.triangles, sub, x0 + bx0, y0 + by0, patch, self._affines,
                            mx, my, cv2.INTER_LINEAR, cv2.BORDER_REPLICATE)
                if slide:  # (as the base's, see slide_lids)
                    _slide_upper_lid(face, eye, self._fine[j].image, self._fine_points[j],
                                     self.frame.triangles, x0 + bx0, y0 + by0, patch)
                _accumulate(acc, patch, sub, (wt * r.gains[j]).astype(np.float32))
            total = float(wts.sum())
            if real_base:
                sample_mesh(self._base_fine.image, self._base_fine_points, face,
                            self.frame.triangles, sub, x0 + bx0, y0 + by0, patch, self._affines,
                            mx, my, cv2.INTER_LINEAR, cv2.BORDER_REPLICATE)
                if slide:
                    _slide_upper_lid(face, eye, self._base_fine.image, self._base_fine_points,
                                     self.frame.triangles, x0 + bx0, y0 + by0, patch)
                _accumulate(acc, patch, sub, np.full(3, base_w, np.float32))
                total += base_w
            _finish(out[by0:by1, bx0:bx1], acc, alpha, sub, total)
        if self._has_mouth:
            opening = mouth_opening(shape)  # the clone's (IODs: the same on ``face``)
            self._choice.update_source_mouth(shape, opening)
        weight = self._choice.source_mouth
        if weight and self._has_mouth:
            lo, hi = SHUT_MOUTH
            weight *= min(max((opening - lo) / (hi - lo), 0.0), 1.0)
        self._source_mouth_drawn = 0.0
        if source is not None and self._has_mouth and (weight or 0.0) > 0.02:
            self._source_mouth_drawn = float(weight)
            self._draw_source_mouth(face, pose, tri, x0, y0, out, source, weight, opening)
        if drawn_open is not None:
            ratios = eye_openings(face) / np.maximum(drawn_open, 1e-6)
            if not self.regions:  # a photo's eyes, its portrait's (UNCOVERED_EYE)
                lowered = _upper_lids(face) - self._base_upper_lids
                turns = self._iris_turns(face, source)
                for eye, ratio in enumerate(ratios):
                    turn = (float(turns[eye]), float(self._rest_irises[eye, 0])) \
                        if turns[eye] else (0.0, 0.0)
                    if turn[0] and _uncover_weight(float(ratio)) < 1.0:
                        _turn_iris(face, eye, *turn, x0, y0, out)  # the mesh's eye, wider
                    _uncover_eye(face, eye, float(ratio), float(lowered[eye]),
                                 self._base_fine.image, self._base_fine_points, x0, y0, out,
                                 turn)
            _close_lid_gaps(face, ratios, x0, y0, out)

    def _iris_turns(self, face: np.ndarray, source: DrivingFrame | None) -> np.ndarray:
        """How far to turn each of a photo's irises (2,) (eye widths; 0: not at all), as the
        driving eyes turn from rest (IRIS_TURN), smoothed over frames."""
        if source is None or not self.turns_irises:
            return np.zeros(2)
        gaze = source.gaze()
        rest = self._rest_irises if source.rest_irises is None else source.rest_irises
        turn = gaze[:, 0] - rest[:, 0]
        # An eye not found (shut, or no iris seen) turns as the other; neither: as before.
        for eye in (0, 1):
            if not np.isfinite(turn[eye]):
                turn[eye] = turn[1 - eye]
        limit, _, rate, _ = IRIS_TURN
        turn = np.where(np.isfinite(turn), np.clip(turn, -limit, limit), self._iris_shift)
        self._iris_shift += rate * (turn - self._iris_shift)
        shown = (np.isfinite(self._rest_irises[:, 0]) & (eye_openings(face) >= IRIS_TURN_OPENING)
                 & (np.abs(self._iris_shift) > 0.005))
        return np.where(shown, self._iris_shift, 0.0)

    def _draw_source_mouth(self, face, pose, tri, x0, y0, out, source, weight,
                           opening) -> None:
        """The driving frame's mouth (inside the clone's inner lips and over the inner part of
        its lips, see LIP_REACH), colour-matched to the clone's lips, blended in with
        ``weight``; ``opening`` is the clone's mouth opening (INSIDE_OPENING)."""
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
        inner = _polygon_mask(poly, x0 + bx0, y0 + by0, (bh, bw))
        if inner.max() == 0:
            return
        # Drawn into the inner half of the lips too (LIP_REACH); the colour is matched, and
        # the teeth found, from the lips and inside of the mouth as they are.
        paste = _polygon_mask(drawn, x0 + bx0, y0 + by0, (bh, bw))
        patch = np.empty((bh, bw, 3), dtype=np.uint8)
        mx = np.empty((bh, bw), dtype=np.float32)
        my = np.empty((bh, bw), dtype=np.float32)
        # Bicubic: as sharp as the exemplars' upsampled copies (see FineImage) for a patch this
        # small, without upsampling the driving frame every frame (0.9 ms).
        sample_mesh(prepare_image(image, 3), np.asarray(points, np.float64), face,
                    self.frame.triangles, sub, x0 + bx0, y0 + by0, patch, self._affines, mx,
                    my, cv2.INTER_CUBIC, cv2.BORDER_REPLICATE)
        # Colour: the source's lips against the clone's (already drawn) lips.
        lip_mask = _polygon_mask(lips, x0 + bx0, y0 + by0, (bh, bw))
        region = out[by0:by1, bx0:bx1]
        _sharpen_to(patch, region, (lip_mask > 128) & (inner < 128))
        light, tint = lips_light, lips_tint = 1.0, np.ones(3)
        n, lips_clone, lips_source = _lip_means(region, patch, lip_mask, inner, sub)
        lips_sat = 1.0
        if n > 8:
            light, tint = mouth_gain(lips_clone, lips_source)
            lips_light, lips_tint = mouth_gain(lips_clone, lips_source, LIPS_LIGHT, LIPS_TINT)
            lips_sat = _saturation(lips_source)
        # The inside no darker than the light on the eyes' whites says (WHITES_MIN_OPENING).
        light_in, tint_in = light, tint
        whites = source.whites
        if whites is not None:
            self._source_whites = whites
        source_whites = self._source_whites
        # The teeth stand in for whites the driver has none of (TEETH_AS_WHITES) and, between
        # two people, for whites more saturated than they are (WHITES_OR_TEETH).
        if n > 8 and (not self.base_choice or not _whites_usable(source_whites, lips_source)):
            found = _teeth_colour(patch, inner, lips_sat)
            if found is not None:
                rate = TEETH_AS_WHITES[4]
                self._source_teeth = (found if self._source_teeth is None
                                      else self._source_teeth + rate * (found - self._source_teeth))
            source_whites = white_reference(source_whites, self._source_teeth, lips_source)
        by_whites = (n > 8 and _whites_usable(source_whites, lips_source)
                     and _whites_usable(self._whites, lips_clone)
                     and (self.base_choice
                          or _saturation(self._whites) <= WHITES_MOST_SATURATED))
        if by_whites:
            # ... and in the whites' colour, teeth too (WHITES_OVER_LIPS).
            light_w, tint_w = mouth_gain(self._whites, source_whites)
            light_in, tint_in = max(light, min(light_w, 1.0)), tint_w
        teeth = _teeth_greys(patch, inner)
        _soften(paste, sigma)
        # The inside's light reaches the inner lips' line (the teeth along it are the
        # inside's), fading into the lips' beyond it.
        reach = int(np.ceil(2 * sigma))
        inside = cv2.dilate(inner, np.ones((2 * reach + 1, 2 * reach + 1), np.uint8))
        _soften(inside, sigma)
        lo, hi = INSIDE_OPENING
        opened = min(max((opening - lo) / (hi - lo), 0.0), 1.0)
        if opened < 1.0:
            inside = (inside * opened + 0.5).astype(np.uint8)
        _blend_faded(region, patch, paste, sub, lips_light, lips_tint, float(weight), teeth,
                     inside, light_in, tint_in, lips_sat, by_whites)
