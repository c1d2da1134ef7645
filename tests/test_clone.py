"""Parameter mapping (Eq. 3), residual recovery (Eq. 4), substitution, gains, head motion.

Models are built from real video frames (``../shared/data/videos``) with dlib landmarks (a
detector's pseudo-labels, not ground truth): lp_d18 (the source; it opens the mouth wide) and two
other people, lp_d10 (a woman) and lp_d0 (a man), on the source's reference frame.
"""

from __future__ import annotations

import copy
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from aamclone.clone import (
    GAIN_REGIONS_68,
    MOUTH_SIZE_GAIN,
    ONE_PERSON,
    OPENING_REGIONS_68,
    HeadMotion,
    Mapping,
    check_compatible,
    one_person,
    portrait_distance,
    shut_mouth_width,
)
from aamclone.clone._mapping import (
    CORNERS_AT_REST,
    SHUT_REFERENCE,
    _mouth_widths_at,
    corner_drop,
)
from aamclone.errors import IncompatibleModelsError
from aamclone.landmarks import (
    IBUG68_INNER_LIP_PAIRS,
    DlibLandmarker,
    eye_opening,
    ibug68_reference,
    interocular_distance,
    mouth_opening,
    mouth_width,
)
from aamclone.model import AAM, apply_transform, build_aam, fit_similarity
from aamclone.render import TargetScene
from aamclone.session import CloneSession
from conftest import clip_frames, clip_length

VIDEOS = Path(__file__).resolve().parents[2] / "shared" / "data" / "videos"
pytestmark = pytest.mark.skipif(not VIDEOS.is_dir(), reason="shared video data not available")

N_TRAIN = 14


def landmarked(name: str, indices, lm) -> tuple[list[np.ndarray], list[np.ndarray]]:
    images, points = [], []
    for frame in clip_frames(name, indices):
        found = lm(frame)
        if found is not None:
            images.append(frame)
            points.append(found.points)
    return images, points


def build(images, points, frame=None) -> AAM:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # fewer than the recommended 15 images
        if frame is None:
            return build_aam(images, points, triangles=ibug68_reference()["triangles"],
                             scheme="ibug68", info={"landmarker": "dlib"})
        return build_aam(images, points, frame=frame, scheme="ibug68",
                         info={"landmarker": "dlib"})


def make_data() -> dict:
    """The source model, its widest-open and most shut mouth frames, and two target models
    on its frame."""
    lm = DlibLandmarker()
    # Source: every 4th frame of lp_d18, to find its widest-open mouth.
    s_img, s_pts = landmarked("lp_d18", range(0, clip_length("lp_d18"), 4), lm)
    openings = np.array([mouth_opening(p) for p in s_pts])
    pick = np.linspace(0, len(s_img) - 1, N_TRAIN).round().astype(int)
    source = build([s_img[i] for i in pick], [s_pts[i] for i in pick])
    best = int(np.argmax(openings))
    shut = int(np.argmin(openings))
    targets = {}
    for name in ("lp_d10", "lp_d0"):
        idx = np.linspace(0, clip_length(name) - 1, N_TRAIN).round().astype(int)
        t_img, t_pts = landmarked(name, idx, lm)
        targets[name] = (build(t_img, t_pts, frame=source.frame), t_img, t_pts)
    return {
        "lm": lm,
        "source": source,
        "best_image": s_img[best],
        "best_points": s_pts[best],
        "best_opening": float(openings[best]),
        "shut_image": s_img[shut],
        "shut_points": s_pts[shut],
        "targets": targets,
    }


@pytest.fixture(scope="module")
def data():
    return make_data()


# -- the mapping's algebra ------------------------------------------------------------------------
def test_self_mapping_is_identity(data):
    src = data["source"]
    params = src.project(data["best_image"], data["best_points"])
    for method in ("map", "map-residual"):
        m = Mapping.between(src, src, method, k=None)
        np.testing.assert_allclose(m.shape_R, np.eye(src.shape_model.n_params), atol=1e-10)
        np.testing.assert_allclose(m.appearance_R, np.eye(src.appearance_model.n_params),
                                   atol=1e-5)
        assert m.scale == pytest.approx(1.0) and np.allclose(m.rotation, np.eye(2))
        np.testing.assert_allclose(m.shape_residual, 0, atol=1e-10)
        shape, lam = m.apply(params.p, params.lam)
        np.testing.assert_allclose(shape, src.shape_model.instance(params.p), atol=1e-9)
        np.testing.assert_allclose(lam, params.lam, rtol=1e-4, atol=1e-3)
        assert m.appearance_model is src.appearance_model


def test_target_reference_maps_the_targets_base_expression_onto_its_mean(data):
    """With reference="target", displacements are measured from the source's rendition of the
    target's base expression: that expression maps onto the target's mean shape, and a source
    frame moves the target by its displacement from there."""
    src = data["source"]
    zeros = np.zeros(src.appearance_model.n_params)
    p = src.project(data["best_image"], data["best_points"]).p
    for tgt, _, _ in data["targets"].values():
        m = Mapping.between(src, tgt, "map-residual", k=None, reference="target")
        assert np.abs(m.reference_p).max() > 0
        assert np.all(np.abs(m.reference_p - src.shape_model.param_mean)
                      <= 2 * src.shape_model.param_std + 1e-9)
        base, _ = m.apply(m.reference_p, zeros)
        np.testing.assert_allclose(base, tgt.shape_model.mean, atol=1e-9)
        mean = Mapping.between(src, tgt, "map-residual", k=None, reference="mean")
        shape, _ = m.apply(p, zeros)
        shifted, _ = mean.apply(p - m.reference_p, zeros)
        np.testing.assert_allclose(shape, shifted, atol=1e-9)
    same = Mapping.between(src, src, "map-residual", k=None, reference="target")
    np.testing.assert_allclose(same.reference_p, 0, atol=1e-9)


def _centred_heights(displacement: np.ndarray) -> np.ndarray:
    """The vertical displacement of each opening's points about their mean."""
    return np.concatenate([displacement[idx, 1] - displacement[idx, 1].mean()
                           for idx in OPENING_REGIONS_68])


def test_openings_reference_takes_the_targets_openings_and_not_its_face_shape(data):
    """The "openings" reference is the source's rendition of the target's mouth and
    eye openings only: its displacement from the source's mean opens or closes them as the
    target-mean rendition does, but moves the rest of the face (jaw, nose, brows: the target's
    face shape and pose) much less."""
    src = data["source"]
    s_s = src.shape_model.components
    rest = np.concatenate([GAIN_REGIONS_68[r] for r in ("jaw", "nose", "brows")])
    for tgt, _, _ in data["targets"].values():
        m = Mapping.between(src, tgt, "map-residual", k=None, reference="openings")
        assert np.all(np.abs(m.reference_p - src.shape_model.param_mean)
                      <= 2 * src.shape_model.param_std + 1e-9)
        whole = Mapping.between(src, tgt, "map-residual", k=None, reference="target")
        d_open = (m.reference_p @ s_s).reshape(-1, 2)
        d_whole = (whole.reference_p @ s_s).reshape(-1, 2)
        rms = [float(np.sqrt((d[rest] ** 2).sum(axis=1).mean())) for d in (d_open, d_whole)]
        assert rms[0] < 0.5 * rms[1], rms
        assert np.corrcoef(_centred_heights(d_open), _centred_heights(d_whole))[0, 1] > 0.8
    same = Mapping.between(src, src, "map-residual", k=None, reference="openings")
    np.testing.assert_allclose(same.reference_p, 0, atol=1e-9)
    with pytest.raises(ValueError, match="reference must be one of"):
        Mapping.between(src, src, "map", reference="portrait")


def test_openings_reference_parts_the_lips_as_the_target_and_maps_shut_onto_shut(data):
    """The source's rendition of the target's openings has the target's mean mouth opening
    (the projection onto the source's few modes alone misses by up to 0.05 IOD), so the
    source's shut mouth maps onto a shut mouth, not onto crossed lips, and its widest
    opening onto as wide a one."""
    src = data["source"]
    zeros = np.zeros(src.appearance_model.n_params)
    shut = src.project(data["shut_image"], data["shut_points"]).p
    wide = src.project(data["best_image"], data["best_points"]).p

    def signed_gaps(points):  # lower inner lip below the upper one: positive
        iod = interocular_distance(points)
        return [(points[lo, 1] - points[up, 1]) / iod for up, lo in IBUG68_INNER_LIP_PAIRS]

    for name, (tgt, _, _) in data["targets"].items():
        m = Mapping.between(src, tgt, "map-residual", k=None)
        assert m.one_person == 0.0
        rendition = src.shape_model.instance(m.reference_p)
        assert mouth_opening(rendition) == pytest.approx(
            mouth_opening(tgt.shape_model.mean.reshape(-1, 2)), abs=0.005), name
        # The source's shut lips press together (its gaps -0.003 to -0.006 IOD); without the
        # correction lp_d10's crossed by 0.03-0.04.
        closed = m.apply(shut, zeros)[0]
        gaps = np.array([signed_gaps(x) for x in (closed, src.shape_model.instance(shut))])
        assert np.abs(gaps[0] - gaps[1]).max() < 0.02, (name, gaps)
        opened = mouth_opening(m.apply(wide, zeros)[0])
        assert opened == pytest.approx(mouth_opening(src.shape_model.instance(wide)),
                                       rel=0.2), name


@pytest.fixture(scope="module")
def again(data):
    """A second model of the source's person, from other frames of its clip."""
    idx = range(2, clip_length("lp_d18"), 6)
    return build(*landmarked("lp_d18", idx, data["lm"]), frame=data["source"].frame)


def test_auto_reference_is_the_whole_face_for_one_person_and_the_openings_for_two(data, again):
    """The default reference, "auto", measures from the rendition of the target's whole mean
    between two models of one person (their means differ in expression and pose only) and
    from its openings between two people; which is which comes from the portraits."""
    src = data["source"]
    assert portrait_distance(src, src) == 0.0
    assert portrait_distance(src, again) < ONE_PERSON[0] and one_person(src, again) == 1.0
    auto = Mapping.between(src, again, "map-residual", k=None)
    assert auto.reference == "auto" and auto.one_person == 1.0
    whole = Mapping.between(src, again, "map-residual", k=None, reference="target")
    np.testing.assert_allclose(auto.reference_p, whole.reference_p, atol=1e-12)
    assert np.abs(auto.reference_p).max() > 0
    # One person: a source frame maps onto its own shape, moved into the target's frame
    # (what "target" leaves of the target's mean that the source cannot render is taken off).
    p = src.project(data["best_image"], data["best_points"]).p
    zeros = np.zeros(src.appearance_model.n_params)
    sim = fit_similarity(again.shape_model.mean, src.shape_model.mean)
    inverse = np.linalg.inv(np.vstack([sim, [0, 0, 1]]))[:2]
    own = apply_transform(inverse, src.shape_model.instance(p))
    np.testing.assert_allclose(auto.apply(p, zeros)[0], own, atol=1e-9)
    assert np.abs(whole.apply(p, zeros)[0] - own).max() > 0.1  # "target" leaves some out
    # ... however far beyond the target's data it goes: the paper's 3 sigma limit holds the
    # target's shape parameters only between two people (a source's own expression is its).
    far = src.shape_model.param_mean + 2.9 * src.shape_model.param_std * np.sign(
        np.arange(src.shape_model.n_params) % 2 - 0.5)
    one = Mapping.between(src, again, "map-residual", k=3.0)
    np.testing.assert_allclose(one.apply(far, zeros)[0],
                               Mapping.between(src, again, "map-residual", k=None)
                               .apply(far, zeros)[0], atol=1e-9)
    held = 0
    for tgt, _, _ in data["targets"].values():
        assert portrait_distance(src, tgt) > ONE_PERSON[1]
        auto = Mapping.between(src, tgt, "map-residual", k=None)
        assert auto.one_person == 0.0
        openings = Mapping.between(src, tgt, "map-residual", k=None, reference="openings")
        np.testing.assert_allclose(auto.reference_p, openings.reference_p, atol=1e-12)
        clamped = Mapping.between(src, tgt, "map-residual", k=3.0).apply(far, zeros)[0]
        held += np.abs(clamped - auto.apply(far, zeros)[0]).max() > 0.5
    assert held > 0


def test_two_peoples_mouths_are_mapped_in_proportion_to_their_widths(data, again):
    """Between two people the mouth's displacements are scaled by the target's shut mouth's
    width over the source's, so that a round mouth keeps its roundness on a wider one; not
    for one person, and nothing else moves."""
    src = data["source"]
    assert Mapping.between(src, again).mouth_size_gain == 1.0
    params = src.project(data["best_image"], data["best_points"])
    mouth = GAIN_REGIONS_68["mouth"]
    rest = np.setdiff1d(np.arange(68), mouth)
    for name, (tgt, _, _) in data["targets"].items():
        m = _linear(Mapping.between(src, tgt, "map-residual", k=None))
        # In inter-ocular distances, on faces mapped at their size (the means' similarity).
        sizes = (m.scale * interocular_distance(tgt.shape_model.mean)
                 / interocular_distance(src.shape_model.mean))
        ratio = shut_mouth_width(tgt) / shut_mouth_width(src) * sizes
        assert m.mouth_size_gain == pytest.approx(np.clip(ratio, *MOUTH_SIZE_GAIN))
        print(f"{name}: shut mouth {shut_mouth_width(tgt):.3f} IOD wide against the source's "
              f"{shut_mouth_width(src):.3f}, gain {m.mouth_size_gain:.3f}")
        unscaled = _linear(m.replace(region_gains={"mouth": 1.0 / m.mouth_size_gain}))
        # (Each with its own corners' offset: test_two_peoples_mouths_rest_as_their_portraits.)
        d = m.apply(params.p, params.lam)[0] - tgt.shape_model.mean - _rest(m)
        d0 = unscaled.apply(params.p, params.lam)[0] - tgt.shape_model.mean - _rest(unscaled)
        np.testing.assert_allclose(d[mouth, 0], m.mouth_size_gain * d0[mouth, 0], atol=1e-9)
        # Down the face, besides the philtrum's hold (test_philtrum): each lowers the mouth
        # rigidly (its corners half as far) and the chin with it, by what its lip lacks.
        lowered = d[mouth, 1] - m.mouth_size_gain * d0[mouth, 1]
        corners = np.isin(mouth, [48, 54, 60, 64])
        np.testing.assert_allclose(lowered[~corners], lowered[~corners][0], atol=1e-9)
        np.testing.assert_allclose(lowered[corners], lowered[~corners][0] / 2, atol=1e-9)
        jaw = np.arange(5, 12)
        still = np.setdiff1d(rest, jaw)
        np.testing.assert_allclose(d[still], d0[still], atol=1e-9)
        np.testing.assert_allclose(d[jaw, 0], d0[jaw, 0], atol=1e-9)
    # The width of a shut mouth, from the exemplars whose lips meet.
    shapes = src.exemplars.shapes
    shut = [s for s in shapes if mouth_opening(s) <= 0.05]
    assert shut and shut_mouth_width(src) == pytest.approx(np.median(
        [np.linalg.norm(s[54] - s[48]) / interocular_distance(s) for s in shut]))


def _rest(m: Mapping) -> np.ndarray | float:
    """A mapping's corners' offset (CORNERS_AT_REST), 0 without one."""
    return 0.0 if m.corner_offset is None else m.corner_offset


def _linear(m: Mapping) -> Mapping:
    """``m`` without its open mouth's aspect (test_aspect: the width of an open mouth moved to
    the driver's opening over width): the mapping's displacement algebra alone."""
    out = copy.copy(m)
    object.__setattr__(out, "_aspect", None)
    return out


def test_two_peoples_mouths_rest_as_their_portraits(data, again):
    """Between two people the target's base mouth has its corners moved so that the source's
    portrait maps onto the corners of the target's portrait (a model's mean is its training
    frames', which cover its smiles) to within CORNERS_AT_REST's first value (a portrait's
    reading), the corners in full and the mouth's middle not at all, nothing outside the
    mouth; not for one person, nor with the paper's reference."""
    src = data["source"]
    least, most = CORNERS_AT_REST
    _, p_rest = src.shape_model.fit(src.portrait[1])
    assert Mapping.between(src, again).corner_offset is None
    assert Mapping.between(src, src).corner_offset is None
    moved_any = False
    for tgt, _, _ in data["targets"].values():
        assert Mapping.between(src, tgt, reference="mean").corner_offset is None
        m = Mapping.between(src, tgt, "map-residual", k=None)
        offset = m.corner_offset
        rest = m.apply_shape(p_rest)
        want = corner_drop(tgt.portrait[1])
        before = corner_drop(rest if offset is None else rest - offset)
        print(f"the portrait's corners {before:+.3f} IOD, the target portrait's {want:+.3f}")
        if abs(want - before) <= least:
            assert offset is None
            continue
        moved_any = True
        mouth = GAIN_REGIONS_68["mouth"]
        assert np.abs(np.delete(offset, mouth, axis=0)).max() == 0.0
        moved = corner_drop(rest) - before
        assert abs(moved) == pytest.approx(min(abs(want - before) - least, most), abs=2e-3)
        assert np.sign(moved) == np.sign(want - before)
        if abs(want - before) < least + most:
            assert abs(corner_drop(rest) - want) == pytest.approx(least, abs=2e-3)
        iod = interocular_distance(tgt.shape_model.mean)
        assert np.linalg.norm(offset[[48, 54]], axis=1) == pytest.approx(abs(moved) * iod,
                                                                         rel=0.05, abs=1e-6)
        middle = np.linalg.norm(offset[[51, 57, 62, 66]], axis=1).max()
        assert middle < 0.05 * abs(moved) * iod + 1e-9
    assert moved_any


def test_two_peoples_mouths_are_measured_from_the_sources_own_width(data, data_dir):
    """Between two people, onto a target whose mean mouth is shut (a photo), the reference's
    mouth is as wide as the source's own mouths are at that opening (its exemplars'), whatever
    the source's modes did to the corners in shutting its lips: the reference maps onto a mouth
    narrower (or wider) than the target's by what it lacks of that width, mapped (the gain, at
    the faces' sizes), and the correction moves the mouth's points only, along the line of its
    corners. Onto a talking target's open mean (SHUT_REFERENCE) nothing is corrected."""
    from aamclone.training import build_one_shot
    from aamclone.video import read_image

    src = data["source"]
    ss = src.shape_model
    photo = build_one_shot(read_image(data_dir / "london" / "neutral" / "135_03.jpg"),
                           frame=src.frame)
    targets = [tgt for tgt, _, _ in data["targets"].values()]
    assert all(mouth_opening(t.shape_model.mean) > SHUT_REFERENCE[1] for t in targets)
    assert mouth_opening(photo.shape_model.mean) < SHUT_REFERENCE[0]
    for tgt in [photo, *targets]:
        m = _linear(Mapping.between(src, tgt, "map-residual", k=None))
        ref = ss.instance(m.reference_p)
        aligned = apply_transform(fit_similarity(tgt.shape_model.mean, ss.mean),
                                  tgt.shape_model.mean)
        own = _mouth_widths_at(src, mouth_opening(aligned))
        sizes = (m.scale * interocular_distance(tgt.shape_model.mean)
                 / interocular_distance(ss.mean))
        lacks = own[0] - mouth_width(ref) if tgt is photo else 0.0
        mapped = mouth_width(m.apply_shape(m.reference_p)) - mouth_width(tgt.shape_model.mean)
        # (In inter-ocular distances: the gain over the faces' sizes, the widths' ratio.)
        assert mapped == pytest.approx(-m.mouth_size_gain / sizes * lacks, abs=1e-3), lacks
        base = m._mean.reshape(-1, 2) - tgt.shape_model.mean
        if m.corner_offset is not None:  # (test_two_peoples_mouths_rest_as_their_portraits)
            assert tgt is not photo
            base = base - m.corner_offset
        moved = np.flatnonzero(np.abs(base).max(axis=1) > 1e-9)
        if tgt is not photo:
            assert len(moved) == 0
            continue
        assert abs(lacks) > 0.005  # (lp_d18's mean, shut by his modes: this much narrower)
        assert np.all(np.isin(moved, GAIN_REGIONS_68["mouth"]))
        # Along the corners' line (the target's base is upright: mostly x).
        assert np.abs(base[moved, 1]).max() < 0.2 * np.abs(base[moved, 0]).max()
    # The source's width at an opening: its exemplars' near that opening.
    widest = max(src.exemplars.shapes, key=mouth_opening)
    at = _mouth_widths_at(src, mouth_opening(widest) + 1.0)  # beyond all: the widest's
    assert at[0] == pytest.approx(mouth_width(widest))


def test_two_peoples_appearance_is_measured_from_their_portraits(data, again):
    """Between two people the source's appearance change from its portrait, mapped, is added
    to the target portrait's parameters (not Eq. 3's change from the source's mean onto the
    target's mean): the source's portrait maps onto the target's; one person, Eq. 3 alone."""
    src = data["source"]
    lam_src = src.project(*src.portrait).lam
    params = src.project(data["best_image"], data["best_points"])
    assert Mapping.between(src, again).appearance_offset is None
    assert Mapping.between(src, src).appearance_offset is None
    for tgt, _, _ in data["targets"].values():
        m = Mapping.between(src, tgt, "map-residual", k=None)
        lam_tgt = tgt.project(*tgt.portrait).lam
        np.testing.assert_allclose(m.apply_appearance(lam_src), lam_tgt, atol=1e-9)
        change = m.apply_appearance(params.lam) - lam_tgt
        np.testing.assert_allclose(change, m.appearance_R @ (params.lam - lam_src), atol=1e-9)
        # The gain scales the change from the portrait.
        twice = m.replace(appearance_gain=2.0)
        np.testing.assert_allclose(twice.apply_appearance(params.lam) - lam_tgt, 2 * change,
                                   atol=1e-9)
        # The paper's reference, and substitution, measure from the means as Eq. 3 does.
        for other in (Mapping.between(src, tgt, "map", reference="mean", k=None),
                      Mapping.between(src, tgt, "substitute", k=None)):
            assert other.appearance_offset is None
        plain = Mapping.between(src, tgt, "map", reference="mean", k=None)
        np.testing.assert_allclose(plain.apply_appearance(params.lam),
                                   plain.appearance_R @ params.lam, atol=1e-9)


def test_residual_weight_one_reproduces_normalised_displacement(data):
    src = data["source"]
    p = src.project(data["best_image"], data["best_points"]).p
    d_src = (src.shape_model.instance(p) - src.shape_model.mean)
    for tgt, _, _ in data["targets"].values():
        m = Mapping.between(src, tgt, "map-residual", residual_weight=1.0, k=None,
                            reference="mean")
        shape, _ = m.apply(p, np.zeros(src.appearance_model.n_params))
        # The source's displacement, in the target's orientation and relative to its size.
        sim = fit_similarity(tgt.shape_model.mean, src.shape_model.mean)
        lin = sim[:, :2]
        expected = d_src @ np.linalg.inv(lin).T
        np.testing.assert_allclose(shape - tgt.shape_model.mean, expected, atol=1e-9)
        # Eq. 3 alone loses some of it; the residual is what the target space cannot express.
        plain, _ = m.replace(method="map").apply(p, np.zeros(src.appearance_model.n_params))
        lost = np.linalg.norm(expected - (plain - tgt.shape_model.mean))
        assert lost > 1e-3
        # Residuals are orthogonal to the target's (rotated) vectors.
        rot_res = (m.shape_residual.reshape(len(p), -1, 2) @ m.rotation.T).reshape(len(p), -1)
        s_t_rot = (tgt.shape_model.components.reshape(-1, 68, 2) @ m.rotation.T).reshape(
            tgt.shape_model.n_params, -1)
        np.testing.assert_allclose(s_t_rot @ rot_res.T, 0, atol=1e-9)


#: The points the philtrum's hold may lower, in y only (see test_philtrum): the mouth and chin.
HELD = np.r_[5:12, 48:68]
NOT_HELD = np.setdiff1d(np.arange(68), HELD)


def assert_alike_but_the_hold(a: np.ndarray, b: np.ndarray) -> None:
    """Two (68, 2) shapes equal but for the philtrum's hold: every x, and y off HELD."""
    np.testing.assert_allclose(a[:, 0], b[:, 0], atol=1e-9)
    np.testing.assert_allclose(a[NOT_HELD], b[NOT_HELD], atol=1e-9)


def test_residual_weight_interpolates(data):
    src = data["source"]
    tgt = data["targets"]["lp_d0"][0]
    p = src.project(data["best_image"], data["best_points"]).p
    lam = np.zeros(src.appearance_model.n_params)

    def mapped(method, **options):
        # Less the corners' offset, measured on each mapping (CORNERS_AT_REST).
        m = _linear(Mapping.between(src, tgt, method, k=None, **options))
        return m.apply(p, lam)[0] - _rest(m)

    s0 = mapped("map-residual", residual_weight=0.0)
    s1 = mapped("map-residual", residual_weight=1.0)
    sh = mapped("map-residual", residual_weight=0.5)
    eq3 = mapped("map")
    np.testing.assert_allclose(s0, eq3, atol=1e-12)
    assert_alike_but_the_hold(sh, 0.5 * (s0 + s1))


def test_substitute_uses_target_means_and_source_vectors(data):
    src = data["source"]
    tgt = data["targets"]["lp_d10"][0]
    params = src.project(data["best_image"], data["best_points"])
    m = Mapping.between(src, tgt, "substitute", k=None, reference="mean")
    shape, lam = m.apply(params.p, params.lam)
    app = m.appearance_model
    assert app.mean is tgt.appearance_model.mean
    assert app.components is src.appearance_model.components
    np.testing.assert_allclose(lam, params.lam)
    expected = (src.shape_model.instance(params.p) - src.shape_model.mean) @ np.linalg.inv(
        fit_similarity(tgt.shape_model.mean, src.shape_model.mean)[:, :2]).T
    np.testing.assert_allclose(shape - tgt.shape_model.mean, expected, atol=1e-9)


def test_appearance_residual_recovers_source_appearance_displacement(data):
    src = data["source"]
    tgt = data["targets"]["lp_d10"][0]
    lam_s = src.project(data["best_image"], data["best_points"]).lam
    m = Mapping.between(src, tgt, "map-residual", appearance_residual=1.0, k=None)
    _, lam = m.apply(np.zeros(src.shape_model.n_params), lam_s)
    app = m.appearance_model
    assert app.n_params > tgt.appearance_model.n_params
    # Two people: the change from the source's portrait, added to the target's portrait.
    lam_src, lam_tgt = src.project(*src.portrait).lam, tgt.project(*tgt.portrait).lam
    got = app.instance(lam).astype(np.float64) - tgt.appearance_model.instance(lam_tgt)
    want = (lam_s - lam_src) @ src.appearance_model.components.astype(np.float64)
    np.testing.assert_allclose(got, want, atol=1e-2 * np.abs(want).max())


def test_appearance_residuals_are_added_for_one_person_only(data, again):
    """By default (None) map-residual adds the appearance residuals with the weight of one
    person: between two models of one person the source's appearance change comes through
    whole (what the target's vectors miss included); between two people, none of it."""
    src = data["source"]
    lam_s = src.project(data["best_image"], data["best_points"]).lam
    want = lam_s @ src.appearance_model.components.astype(np.float64)
    m = Mapping.between(src, again, "map-residual", k=None)
    assert m.appearance_residual is None and m.appearance_weight == 1.0 == m.one_person
    assert m.appearance_model.n_params > again.appearance_model.n_params
    lam = m.apply(np.zeros(src.shape_model.n_params), lam_s)[1]
    got = m.appearance_model.instance(lam).astype(np.float64) - again.appearance_model.mean
    np.testing.assert_allclose(got, want, atol=1e-2 * np.abs(want).max())
    # Without them the target's vectors lose part of it.
    own = Mapping.between(src, again, "map-residual", k=None, appearance_residual=0.0)
    assert own.appearance_weight == 0.0 and own.appearance_model is again.appearance_model
    lost = own.appearance_model.instance(own.apply_appearance(lam_s)).astype(np.float64)
    assert np.abs(lost - again.appearance_model.mean - want).max() > 0.05 * np.abs(want).max()
    # Eq. 3 alone, the paper's reference, a model and itself: none to add.
    assert Mapping.between(src, again, "map").appearance_weight == 0.0
    assert Mapping.between(src, again, "map-residual", reference="mean").appearance_weight == 0
    itself = Mapping.between(src, src, "map-residual")
    assert itself.appearance_model is src.appearance_model
    for tgt, _, _ in data["targets"].values():
        two = Mapping.between(src, tgt, "map-residual")
        assert two.appearance_weight == 0.0 and two.appearance_model is tgt.appearance_model
        assert len(two.apply_appearance(lam_s)) == tgt.appearance_model.n_params
    with pytest.raises(ValueError, match="appearance_residual"):
        Mapping.between(src, again, appearance_residual=1.5)


@pytest.mark.parametrize("ellipsoid", [False, True])
def test_clamping_holds(data, ellipsoid):
    src = data["source"]
    tgt = data["targets"]["lp_d0"][0]
    params = src.project(data["best_image"], data["best_points"])
    p = params.p * 4.0  # well beyond the training range
    lam = params.lam * 4.0
    k = 2.0
    m = Mapping.between(src, tgt, "map", k=k, ellipsoid=ellipsoid)
    # Gains apply after the clamp: undo the mouth's (two people's mouth widths) to compare.
    m = _linear(m.replace(region_gains={"mouth": 1.0 / m.mouth_size_gain}))
    free = Mapping.between(src, tgt, "map", k=None)
    free = _linear(free.replace(region_gains={"mouth": 1.0 / free.mouth_size_gain}))
    shape, lam_t = m.apply(p, lam)
    sm, am = tgt.shape_model, tgt.appearance_model
    # ... and the base's own move (the mouth's width, see
    # test_two_peoples_mouths_are_measured_from_the_sources_own_width), not a parameter.
    q = sm.project(shape - (m._mean.reshape(-1, 2) - sm.mean))
    q_free = sm.project(free.apply(p, lam)[0] - (free._mean.reshape(-1, 2) - sm.mean))
    # Exactly the models' own clamp of the unclamped mapping.
    np.testing.assert_allclose(q, sm.clamp(q_free, k, ellipsoid), atol=1e-9)
    np.testing.assert_allclose(lam_t, am.clamp(free.apply(p, lam)[1], k, ellipsoid), atol=1e-9)
    for x, model in ((q, sm), (lam_t, am)):
        z = (x - model.param_mean) / model.param_std
        if ellipsoid:
            assert np.sqrt((z**2).sum()) <= k + 1e-9
        else:
            assert np.all(np.abs(z) <= k + 1e-9)
    assert not np.allclose(q, q_free)  # the clamp did something


def test_mismatched_models_raise(data):
    src = data["source"]
    _, t_img, t_pts = data["targets"]["lp_d10"]
    own_frame = build(t_img, t_pts)  # its own reference frame
    with pytest.raises(IncompatibleModelsError, match="reference frame"):
        Mapping.between(src, own_frame)
    keep = np.r_[17:68]  # no jaw: 51 points
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fewer = build_aam(t_img, [p[keep] for p in t_pts], scheme="ibug68")
    with pytest.raises(IncompatibleModelsError, match="number of points 68 vs 51"):
        Mapping.between(src, fewer)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        grey = build_aam(t_img, t_pts, frame=src.frame, grey=True, scheme="ibug68")
    with pytest.raises(IncompatibleModelsError, match="colour channels 3 vs 1"):
        check_compatible(src, grey)
    with pytest.raises(ValueError, match="unknown mapping method"):
        Mapping.between(src, data["targets"]["lp_d10"][0], "copy")


def test_region_and_global_gains(data):
    src = data["source"]
    tgt = data["targets"]["lp_d10"][0]
    params = src.project(data["best_image"], data["best_points"])
    base = Mapping.between(src, tgt, "map-residual")
    s1, lam1 = _linear(base).apply(params.p, params.lam)
    # (Less the corners' offset, measured on each mapping: CORNERS_AT_REST.)
    d1 = s1 - tgt.shape_model.mean - _rest(base)
    gained = base.replace(gain=0.5, region_gains={"mouth": 3.0}, appearance_gain=2.0)
    s2, lam2 = _linear(gained).apply(params.p, params.lam)
    d2 = s2 - tgt.shape_model.mean - _rest(gained)
    mouth = GAIN_REGIONS_68["mouth"]
    rest = np.setdiff1d(np.arange(68), mouth)
    gained_d1 = d1.copy()
    gained_d1[mouth] *= 1.5
    gained_d1[rest] *= 0.5
    assert_alike_but_the_hold(d2, gained_d1)
    # Two people: the appearance gain scales the change from the target's portrait.
    centre = base.apply_appearance(src.project(*src.portrait).lam)
    np.testing.assert_allclose(lam2 - centre, 2.0 * (lam1 - centre), atol=1e-9)
    with pytest.raises(ValueError, match="unknown region"):
        base.replace(region_gains={"ears": 2.0})


def test_region_gains_need_68_points(data):
    _, t_img, t_pts = data["targets"]["lp_d10"]
    keep = np.r_[17:68]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a = build_aam(t_img, [p[keep] for p in t_pts])
        b = build_aam(t_img[::-1], [p[keep] for p in t_pts[::-1]], frame=a.frame)
    Mapping.between(a, b, gain=1.5)  # a global gain is fine
    with pytest.raises(ValueError, match="68-point"):
        Mapping.between(a, b, region_gains={"mouth": 2.0})


def test_mapping_reuses_its_operators(data):
    """Per frame the mapping is products with precomputed operators: the same inputs give the
    same outputs, call after call. (Its speed, 4-8 us a frame, is benchmarks/bench_clone.py's.)"""
    src = data["source"]
    tgt = data["targets"]["lp_d10"][0]
    params = src.project(data["best_image"], data["best_points"])
    m = Mapping.between(src, tgt, "map-residual")
    first = m.apply(params.p, params.lam)
    for _ in range(3):
        again = m.apply(params.p, params.lam)
        np.testing.assert_array_equal(again[0], first[0])
        np.testing.assert_array_equal(again[1], first[1])


# -- real video: mouth opening transfers ----------------------------------------------------------
def test_wide_open_mouth_transfers(data):
    src, lm = data["source"], data["lm"]
    params = src.project(data["best_image"], data["best_points"])
    assert data["best_opening"] > 0.4  # the source really opens wide
    report = {}
    rows = []
    for name, (tgt, t_img, t_pts) in data["targets"].items():
        base = mouth_opening(tgt.shape_model.mean)
        # Composite into the target frame whose mouth is most closed.
        j = int(np.argmin([mouth_opening(p) for p in t_pts]))
        scene = TargetScene.from_image(tgt, t_img[j], t_pts[j])
        got = {}
        row = [t_img[j]]
        for method in ("substitute", "map", "map-residual"):
            m = Mapping.between(src, tgt, method)
            shape, lam = m.apply(params.p, params.lam)
            frame = scene.with_appearance(m.appearance_model).render(shape, lam)
            row.append(frame)
            if method == "substitute":
                continue
            found = lm(frame)
            assert found is not None, f"{name} {method}: no face in the composite"
            got[method] = (mouth_opening(shape), mouth_opening(found.points))
        rows.append(np.hstack([cv2.resize(im, (320, 320)) for im in row]))
        report[name] = (base, mouth_opening(t_pts[j]), got)
    print(report)
    # The paper's Figure 4: target frame | (A) substitute | (B) map | (C) map-residual, and the
    # source frame that drove them.
    src_tile = cv2.resize(data["best_image"], (320, 320))
    figure = np.vstack(rows + [np.hstack([src_tile] + [np.zeros_like(src_tile)] * 3)])
    cv2.imwrite("/tmp/aamclone_figure4.png", figure[:, :, ::-1])
    for name, (base, closed, got) in report.items():
        for method, (on_shape, on_render) in got.items():
            assert on_shape > base + 0.15, (name, method, base, on_shape)
            # The rendered mouth (read by dlib off the pixels) shows most of that opening.
            assert on_render > closed + 0.25, (name, method, closed, on_render)
            assert on_render > 0.65 * on_shape, (name, method, on_shape, on_render)
        assert got["map-residual"][0] > got["map"][0]
        # Rendered, both open as far as the target's widest real mouth (its exemplar) shows:
        # the residual's extra opening is in the shape, the pixels differ by dlib's noise.
        assert got["map-residual"][1] > got["map"][1] - 0.03


# -- head motion ------------------------------------------------------------------------------
def _pose(scale, angle, tx, ty):
    c, s = scale * np.cos(angle), scale * np.sin(angle)
    return np.array([[c, -s, tx], [s, c, ty]])


def test_head_motion_followed_in_part():
    centre = np.array([80.0, 90.0])
    ref = _pose(2.0, 0.1, 100.0, 50.0)
    moved = _pose(2.2, 0.3, 130.0, 40.0)
    target = _pose(1.5, -0.05, 20.0, 30.0)
    full = HeadMotion(centre, 1.0)
    full.relative(ref)  # the first pose becomes the reference
    d = full.relative(moved)
    np.testing.assert_allclose(ref[:, :2] @ d[:, :2], moved[:, :2], atol=1e-12)
    np.testing.assert_allclose(ref[:, :2] @ d[:, 2] + ref[:, 2], moved[:, 2], atol=1e-9)
    still = HeadMotion(centre, 0.0, reference=ref)
    np.testing.assert_allclose(still.target_pose(moved, target), target, atol=1e-12)
    half = HeadMotion(centre, 0.5, reference=ref)
    dh = half.relative(moved)
    angle = np.arctan2(d[1, 0], d[0, 0])
    scale = np.hypot(d[0, 0], d[1, 0])
    assert np.arctan2(dh[1, 0], dh[0, 0]) == pytest.approx(0.5 * angle)
    assert np.hypot(dh[0, 0], dh[1, 0]) == pytest.approx(1 + 0.5 * (scale - 1))
    # The centre's shift is halved too.
    shift_full = d[:, :2] @ centre + d[:, 2] - centre
    shift_half = dh[:, :2] @ centre + dh[:, 2] - centre
    np.testing.assert_allclose(shift_half, 0.5 * shift_full, atol=1e-9)
    # Transfer to the target: its own pose moved by the same face-relative motion.
    np.testing.assert_allclose(full.target_pose(moved, target)[:, :2],
                               target[:, :2] @ d[:, :2], atol=1e-12)
    with pytest.raises(ValueError):
        HeadMotion(centre, 1.5)


def test_pose_smoothing_steadies_jitter_and_follows_a_turn(data):
    """The head pose the targets follow is smoothed (One-Euro, ``pose_smoothing`` Hz at rest):
    a pose jittering by a pixel either way from frame to frame moves the targets much less,
    and a steady move is followed with little lag."""
    from aamclone.fit import TrackResult
    from aamclone.session import CloneSession, CloneSettings

    src = data["source"]
    image, points = data["best_image"], data["best_points"]

    class Scripted:  # a tracker that reports the given points
        def __init__(self, offsets):
            self.offsets = iter(offsets)

        def track(self, image, time_s=None):
            return TrackResult("tracked", points + next(self.offsets), None, 0.0)

        def reset(self):
            pass

    n = 30
    jitter = [np.array([(-1.0) ** k, 0.0]) for k in range(n)]
    ramp = [np.array([4.0 * k, 0.0]) for k in range(n)]  # 120 px/s at 30 fps
    shifts = {}
    for smoothing in (None, 1.0):
        for name, offsets in (("jitter", jitter), ("ramp", ramp)):
            session = CloneSession(src, [], Scripted(offsets),
                                   CloneSettings(pose_smoothing=smoothing), workers=0)
            poses = [session.analyse(image, k / 30).pose for k in range(n)]
            shifts[smoothing, name] = np.array([p[0, 2] for p in poses]) - poses[0][0, 2]
    raw_jitter = np.ptp(shifts[None, "jitter"][10:])
    smooth_jitter = np.ptp(shifts[1.0, "jitter"][10:])
    lag = shifts[None, "ramp"][-1] - shifts[1.0, "ramp"][-1]
    print(f"jitter {raw_jitter:.2f} -> {smooth_jitter:.2f} px; lag on the ramp {lag:.2f} px")
    assert raw_jitter > 1.5
    assert smooth_jitter < 0.35 * raw_jitter
    assert abs(lag) < 4.0  # under a frame's move


def test_one_person_targets_draw_the_face_from_their_nearest_real_frame(data, again):
    """Between two models of one person, the face itself comes from the target's real frame
    nearest the clone (RealTexture.base_choice); between two people, from the portrait."""

    class Still:  # a tracker the session never calls here
        def track(self, image, time_s=None):
            raise AssertionError("not tracked")

        def reset(self):
            pass

    src = data["source"]
    tgt = data["targets"]["lp_d0"][0]
    with CloneSession(src, [("again", again), ("d0", tgt)], Still(), workers=0,
                      track_process=False) as session:
        one, two = (t.scene.texture for t in session.targets)
        assert one is not None and two is not None
        assert one.base_choice and not two.base_choice


# -- eyelids from the driver's landmarks ----------------------------------------------------------
def test_lid_heights_round_trip_and_keep_the_corners(data):
    from aamclone.clone import lid_heights, with_lid_heights

    p = data["best_points"]
    h = lid_heights(p)
    assert h.shape == (2, 4) and np.all(h[:, :2] < 0) and np.all(h[:, 2:] > 0)  # y down
    np.testing.assert_allclose(with_lid_heights(p, h), p, atol=1e-9)
    wide = h + np.array([-0.1, -0.1, 0.05, 0.05])
    moved = with_lid_heights(p, wide)
    np.testing.assert_allclose(lid_heights(moved), wide, atol=1e-9)
    others = np.setdiff1d(np.arange(68), [37, 38, 40, 41, 43, 44, 46, 47])
    np.testing.assert_array_equal(moved[others], p[others])
    # Each lid point moved across its eye only (along the corner line it stays put).
    for left, right, idx in ((36, 39, [37, 38, 40, 41]), (42, 45, [43, 44, 46, 47])):
        u = (p[right] - p[left]) / np.linalg.norm(p[right] - p[left])
        np.testing.assert_allclose((moved[idx] - p[idx]) @ u, 0, atol=1e-9)


def test_lids_follow_the_driver_within_what_the_targets_eyes_can_do(data):
    from aamclone.clone import lid_heights, with_lid_heights
    from aamclone.clone._lids import SHUT_MARGIN

    src = data["source"]
    tgt = data["targets"]["lp_d10"][0]
    m = Mapping.between(src, tgt, "map-residual")
    shape = m.apply_shape(src.shape_model.param_mean)
    base = lid_heights(tgt.shape_model.mean)
    # The driver's landmarks, anywhere in its image: its mean shape posed, lids changed.
    pose = np.array([[1.7, -0.2, 120.0], [0.2, 1.7, 80.0]])
    mean = src.shape_model.mean
    s_mean = lid_heights(mean)

    def driven(change):
        driver = apply_transform(pose, with_lid_heights(mean, s_mean + change))
        return m.apply_landmarks(shape, driver)

    def opening(h):
        return h[:, 2:] - h[:, :2]

    def middle(h):
        return 0.5 * (h[:, 2:] + h[:, :2])

    # At the driver's mean, the target's mean lids.
    np.testing.assert_allclose(lid_heights(driven(0.0)), base, atol=1e-6)
    # A little wider: where the lids meet moves as the driver's does, and the opening grows as
    # the driver's, in eye widths, up its range (to its widest training eye); the target's
    # goes up its own in that proportion where its own range is the smaller, never further.
    widest = np.max([opening(lid_heights(s)) for s in tgt.exemplars.shapes], axis=0)
    s_room = np.max([opening(lid_heights(s)) for s in src.exemplars.shapes], axis=0)
    share = min(1.0, np.mean(widest - opening(base)) / np.mean(s_room - opening(s_mean)))
    step = np.array([-0.03, -0.03, 0.01, 0.01])
    wider = lid_heights(driven(step))
    np.testing.assert_allclose(middle(wider), middle(base) - 0.01, atol=1e-6)
    np.testing.assert_allclose(opening(wider), opening(base) + 0.04 * share, atol=1e-6)
    # Closing, the opening goes over to the driver's in proportion, counted from its shut eye
    # (its narrowest training eye, at most half its mean opening; one for all four column
    # pairs), as far as the eye closes: the driver's blink shuts the target's eye, however
    # much wider it is.
    shut = np.minimum(0.5 * opening(s_mean), np.min(
        [opening(lid_heights(q)) for q in src.exemplars.shapes], axis=0)).mean()
    span = opening(s_mean) - shut

    def closed_by(share):
        change = np.concatenate([0.5 * share * span, -0.5 * share * span], axis=1)
        return opening(lid_heights(driven(change)))

    np.testing.assert_allclose(closed_by(1.0), 0, atol=1e-6)
    # ... and so a little above it (the driver's blinks read a little wider than its
    # narrowest training eye: SHUT_MARGIN), going over to the proportion above that.
    lo, hi = SHUT_MARGIN
    np.testing.assert_allclose(closed_by(1.0 - 0.9 * lo), 0, atol=1e-6)
    assert np.all(closed_by(1.0 - 0.5 * (lo + hi)) < 0.5 * (lo + hi) * opening(base))
    half_way = opening(base) + 0.5 * (-0.5 * span) + 0.5 * (0.5 - 1.0) * opening(base)
    np.testing.assert_allclose(closed_by(0.5), half_way, atol=1e-6)
    # Shut harder than shut: the lids meet and never cross.
    harder = lid_heights(driven(np.array([0.5, 0.5, -0.2, -0.2])))
    np.testing.assert_allclose(harder[:, 2:] - harder[:, :2], 0, atol=1e-9)
    # Opened far: no wider than the target's widest training eye (and a tenth).
    wide = lid_heights(driven(np.array([-0.6, -0.6, 0.3, 0.3])))
    assert np.all(wide[:, 2:] - wide[:, :2] <= 1.1 * widest + 1e-9)
    # One person, or the paper's own reference: the mapped lids as they are.
    for same in (Mapping.between(src, src, "map-residual"),
                 Mapping.between(src, tgt, "map-residual", reference="mean")):
        out = same.apply_shape(src.shape_model.param_mean)
        assert same.apply_landmarks(out, apply_transform(pose, mean)) is out


def test_a_target_with_less_room_above_its_rest_widens_its_lids_in_proportion(data, data_dir):
    """Opening wider than its mean, the driver's eye goes up its own range (to its widest
    training eye) and a video target's up its own in that proportion where that is the smaller
    (lp_d3's widest eyes opened lp_d9's wider than his widest); never further than the
    driver's change, and a photo (whose range is not its person's) takes the change."""
    from aamclone.clone import lid_heights, with_lid_heights
    from aamclone.training import build_one_shot
    from aamclone.video import read_image

    def opening(h):
        return h[:, 2:] - h[:, :2]

    def room(model, rest):
        widest = np.max([opening(lid_heights(s)) for s in model.exemplars.shapes], axis=0)
        return np.mean(widest - opening(lid_heights(rest)))

    src = data["source"]
    lp_d10, lp_d0 = data["targets"]["lp_d10"][0], data["targets"]["lp_d0"][0]
    photo = build_one_shot(read_image(data_dir / "london" / "neutral" / "135_03.jpg"),
                           frame=src.frame)
    step = np.array([-0.02, -0.02, 0.01, 0.01])  # 0.03 eye widths wider
    shares = []
    for driver, target in ((lp_d10, src), (lp_d0, src), (lp_d0, lp_d10), (lp_d10, photo)):
        m = Mapping.between(driver, target, "map-residual")
        shape = m.apply_shape(driver.shape_model.param_mean)
        mean = driver.shape_model.mean
        wide = with_lid_heights(mean, lid_heights(mean) + step)
        grown = (opening(lid_heights(m.apply_landmarks(shape, wide)))
                 - opening(lid_heights(m.apply_landmarks(shape, mean))))
        share = 1.0
        if target is not photo:
            rest, portrait = target.shape_model.mean, target.portrait[1]
            if eye_opening(portrait) > eye_opening(rest):
                rest = portrait
            share = min(1.0, room(target, rest) / room(driver, mean))
        np.testing.assert_allclose(grown, 0.03 * share, atol=1e-6)
        shares.append(share)
    assert shares[0] < 0.8 and shares[1] < 0.8 and shares[2] == 1.0 and shares[3] == 1.0


def test_lids_rest_as_the_more_open_of_the_targets_mean_and_portrait(data):
    """Between two people, at the driver's mean lids a video target's lids are those of its
    mean or of its portrait (its most neutral frame), whichever has the eyes more open: a
    mean of frames chosen to cover expressions has lowered lids where the person often looks
    down (franck's: 0.23 eye widths, his portrait's 0.35), and a portrait can be a squint."""
    from aamclone.clone import lid_heights

    src = data["source"]
    lp_d10, lp_d0 = data["targets"]["lp_d10"][0], data["targets"]["lp_d0"][0]
    pose = np.array([[1.2, 0.1, 60.0], [-0.1, 1.2, 40.0]])
    opened_any = kept_any = False
    for driver, target in ((lp_d10, src), (src, lp_d10), (src, lp_d0), (lp_d0, src)):
        m = Mapping.between(driver, target, "map-residual")
        shape = m.apply_shape(driver.shape_model.param_mean)
        lids = lid_heights(m.apply_landmarks(
            shape, apply_transform(pose, driver.shape_model.mean)))
        mean, portrait = target.shape_model.mean, target.portrait[1]
        opened = eye_opening(portrait) > eye_opening(mean)
        np.testing.assert_allclose(lids, lid_heights(portrait if opened else mean), atol=1e-6)
        opened_any |= opened
        kept_any |= not opened
    assert opened_any and kept_any


def test_both_eyes_shut_together_unless_the_driver_winks(data):
    from aamclone.clone import lid_heights, with_lid_heights
    from aamclone.clone._lids import EYES_APART

    src = data["source"]
    tgt = data["targets"]["lp_d10"][0]
    m = Mapping.between(src, tgt, "map-residual")
    shape = m.apply_shape(src.shape_model.param_mean)
    mean = src.shape_model.mean
    s_mean = lid_heights(mean)
    s_open = (s_mean[:, 2:] - s_mean[:, :2]).mean()

    def clone_openings(closed):
        """The clone's two eyes' openings when the driver's eyes close by ``closed`` (2,)
        (eye widths, each eye's upper and lower lids meeting halfway)."""
        change = np.concatenate([np.repeat(closed[:, None], 2, 1) / 2,
                                 -np.repeat(closed[:, None], 2, 1) / 2], axis=1)
        h = lid_heights(m.apply_landmarks(shape, with_lid_heights(mean, s_mean + change)))
        return (h[:, 2:] - h[:, :2]).mean(axis=1)

    # Nearly shut, one eye read a little wider than the other (dlib's noise): shut alike.
    nearly = 0.8 * s_open
    even = clone_openings(np.array([nearly, nearly]))
    uneven = clone_openings(np.array([nearly + 0.5 * EYES_APART[0], nearly - 0.5 * EYES_APART[0]]))
    np.testing.assert_allclose(uneven, even, atol=1e-9)
    # A wink (the eyes' change apart by more than the noise): one eye shut, the other open.
    wink = clone_openings(np.array([s_open, 0.0]))
    base = lid_heights(tgt.shape_model.mean)
    assert wink[0] < 0.05 * (base[0, 2:] - base[0, :2]).mean()
    np.testing.assert_allclose(wink[1], (base[1, 2:] - base[1, :2]).mean(), rtol=1e-6)


# -- brows from the driver's landmarks ------------------------------------------------------------
def test_brow_heights_round_trip_and_move_only_the_brows_across_their_eyes(data):
    from aamclone.clone import brow_heights, with_brow_heights

    p = data["best_points"]
    h = brow_heights(p)
    assert h.shape == (2, 5) and np.all(h < 0)  # above the eyes, y down
    np.testing.assert_allclose(with_brow_heights(p, h), p, atol=1e-9)
    raised = h - 0.05
    moved = with_brow_heights(p, raised)
    np.testing.assert_allclose(brow_heights(moved), raised, atol=1e-9)
    np.testing.assert_array_equal(moved[np.r_[0:17, 27:68]], p[np.r_[0:17, 27:68]])
    for (left, right), idx in (((36, 39), range(17, 22)), ((42, 45), range(22, 27))):
        u = (p[right] - p[left]) / np.linalg.norm(p[right] - p[left])
        np.testing.assert_allclose((moved[list(idx)] - p[list(idx)]) @ u, 0, atol=1e-9)


def test_brows_follow_the_driver_from_the_targets_mean_within_the_drivers_range(data):
    from aamclone.clone import brow_heights, with_brow_heights
    from aamclone.clone._brows import BROW_MARGIN

    src = data["source"]
    tgt = data["targets"]["lp_d10"][0]
    m = Mapping.between(src, tgt, "map-residual")
    shape = m.apply_shape(src.shape_model.param_mean)
    base = brow_heights(m._mean.reshape(-1, 2))
    pose = np.array([[1.7, -0.2, 120.0], [0.2, 1.7, 80.0]])  # the driver anywhere in its image
    mean = src.shape_model.mean
    s_mean = brow_heights(mean)

    def driven(change):
        driver = apply_transform(pose, with_brow_heights(mean, s_mean + change))
        return m.apply_landmarks(shape, driver)

    # At the driver's mean, the target's mean brows; raised or lowered as far as the driver's
    # (in inter-ocular distances), one brow at a time.
    np.testing.assert_allclose(brow_heights(driven(0.0)), base, atol=1e-6)
    step = np.array([[-0.03] * 5, [0.02] * 5])
    np.testing.assert_allclose(brow_heights(driven(step)), base + step, atol=1e-6)
    # A brow far beyond any of the driver's training shapes is held at their range, widened.
    seen = np.array([brow_heights(q) for q in src.exemplars.shapes])
    lo, hi = seen.min(axis=0), seen.max(axis=0)
    top = np.minimum(lo, s_mean) - BROW_MARGIN * (np.maximum(hi, s_mean) - np.minimum(lo, s_mean))
    np.testing.assert_allclose(brow_heights(driven(-1.0)), base + top - s_mean, atol=1e-6)
    # The rest of the face stays as it is (the mapped shape's, its lids the driver's).
    np.testing.assert_allclose(driven(step)[np.r_[0:17, 27:68]],
                               driven(0.0)[np.r_[0:17, 27:68]], atol=1e-9)
    # One person, or the paper's own reference: the mapped brows as they are.
    for same in (Mapping.between(src, src, "map-residual"),
                 Mapping.between(src, tgt, "map-residual", reference="mean")):
        out = same.apply_shape(src.shape_model.param_mean)
        assert same.apply_landmarks(out, apply_transform(pose, mean)) is out
