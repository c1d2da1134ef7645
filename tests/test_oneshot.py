"""One-shot targets: a model from one photo, cloned onto from video, measured against real
smiles (the London Set's held-out half)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from aamclone.cli import main
from aamclone.errors import NoFaceError
from aamclone.evaluate import photo_ground_truth, photo_pairs
from aamclone.fit import default_tracker
from aamclone.landmarks import eye_openings, get_landmarker, mouth_opening
from aamclone.model import load_aam, save_aam
from aamclone.session import CloneSession
from aamclone.training import build_one_shot, load_expression_basis, one_shot_face
from aamclone.video import read_image
from conftest import clip_frames


@pytest.fixture(scope="module")
def london(data_dir):
    pairs = photo_pairs(data_dir / "london")
    assert len(pairs) == 102
    return pairs


def test_the_packaged_basis_says_where_it_came_from(london):
    basis = load_expression_basis()
    prov = basis.provenance
    assert 6 <= len(basis.eigenvalues) <= 16 and np.all(np.diff(basis.eigenvalues) <= 0)
    np.testing.assert_allclose(basis.components @ basis.components.T,
                               np.eye(len(basis.eigenvalues)), atol=1e-8)
    licences = {s["licence"] for s in prov["sources"]}
    assert licences == {"CC BY 4.0", "MIT"}
    # Built from the London Set's first half only: the second half is held out for evaluation.
    used = set(prov["sources"][0]["people"])
    assert used and used.isdisjoint({p for p, _, _ in london[51:]})


def test_one_shot_model_of_a_photo(london, tmp_path):
    person, neutral, _ = london[60]
    image = read_image(neutral)
    model = build_one_shot(image, name=str(neutral))
    basis = load_expression_basis()
    assert model.info["one_shot"] and model.info["expression_basis"] == basis.provenance["name"]
    assert model.shape_model.n_params == len(basis.eigenvalues)
    assert model.appearance_model.n_params == 0
    # The base shape is the photo's own (in frame pixels), the texture its own pixels.
    points = model.portrait[1]
    np.testing.assert_allclose(model.shape_model.fit(points)[1], 0, atol=1e-6)
    assert model.portrait[0].shape == image.shape
    # Saved and loaded like any model.
    back = load_aam(save_aam(model, tmp_path / "p.aam"))
    np.testing.assert_array_equal(back.shape_model.components, model.shape_model.components)
    assert back.info["one_shot"]


def test_faces_in_a_photo_are_chosen_or_refused(london, data_dir):
    image = read_image(london[0][1])
    with pytest.raises(NoFaceError, match="--face 2"):
        one_shot_face(image, face=2, name="one.jpg")
    blank = np.full((300, 300, 3), 128, np.uint8)
    with pytest.raises(NoFaceError, match="blank.jpg: no face"):
        one_shot_face(blank, name="blank.jpg")
    two = np.concatenate([image, image[:, ::-1]], axis=1)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        pts = one_shot_face(two, name="two.jpg")
    assert any("2 faces" in str(w.message) for w in seen)
    second = one_shot_face(two, face=1, name="two.jpg")
    assert abs(pts[:, 0].mean() - second[:, 0].mean()) > image.shape[1] / 2


def test_build_command_makes_a_one_shot_model(london, tmp_path, capsys):
    out = tmp_path / "one.aam"
    assert main(["build", str(london[70][1]), "-o", str(out)]) == 0
    assert "one-shot model" in capsys.readouterr().out
    assert load_aam(out).info["one_shot"]
    blank = tmp_path / "blank.png"
    from aamclone.video import write_image

    write_image(blank, np.full((200, 200, 3), 90, np.uint8))
    assert main(["build", str(blank), "-o", str(tmp_path / "b.aam")]) == 1
    err = capsys.readouterr().err
    assert "blank.png: no face" in err and len(err.strip().splitlines()) == 1


def test_video_source_drives_a_one_shot_target(london, clone_models):
    """The clone's mouth follows the source's (landmarks found on the rendered frames)."""
    source = clone_models["d18"][1]
    _, neutral, _ = london[80]
    target = build_one_shot(read_image(neutral), name=str(neutral))
    frames = clip_frames("lp_d18", range(0, 200, 4))
    lm = get_landmarker("dlib")
    src_open, clone_open = [], []
    with CloneSession(source, [("photo", target)], default_tracker(source),
                      workers=0) as session:
        for i, image in enumerate(frames):
            res = session.process(image, i / 7.5)
            found = lm(res.outputs[0])
            if found is None or res.status == "lost":
                continue
            src_open.append(mouth_opening(res.source_points))
            clone_open.append(mouth_opening(found.points))
    assert len(clone_open) > 0.9 * len(frames)
    r = np.corrcoef(src_open, clone_open)[0, 1]
    amp = np.std(clone_open) / np.std(src_open)
    print(f"one-shot target: mouth-opening r {r:.2f}, amplitude {amp:.2f}")
    assert r > 0.8 and 0.5 < amp < 1.6


def test_wide_open_mouth_on_a_photo_shows_the_drivers_inner_mouth(london, clone_models):
    """A photo's closed lips have no inside: a mouth opened wide takes its teeth and tongue from
    the driving frame, not from the lips stretched into vertical streaks."""
    import cv2

    from aamclone.clone import Mapping
    from aamclone.model import apply_transform
    from aamclone.render import DrivingFrame, TargetScene

    source = clone_models["d18"][1]
    _, neutral, _ = london[80]
    photo = read_image(neutral)
    target = build_one_shot(photo, name=str(neutral))
    driver = clip_frames("lp_d18", [122])[0]  # mouth wide open, upper teeth showing
    d_pts = get_landmarker("dlib")(driver).points
    mapping = Mapping.between(source, target)
    _, p_s = source.shape_model.fit(d_pts, iterations=2)
    lam_s = source.appearance_model.project(source.sample(driver, d_pts))
    shape, lam = mapping.apply(p_s, lam_s)
    renders = []
    for given in (DrivingFrame(driver, d_pts), None):
        scene = TargetScene.from_image(target, photo, target.portrait[1],
                                       appearance_model=mapping.appearance_model)
        renders.append(scene.render(shape, lam, source=given).astype(np.float64))
    inner = np.zeros(photo.shape[:2], np.uint8)
    cv2.fillPoly(inner, [np.round(apply_transform(scene.pose, shape)[60:68]).astype(np.int32)], 1)
    with_driver, lips_only = (r[inner > 0] for r in renders)
    assert inner.sum() > 500  # the clone's mouth is open
    # The inside differs from the stretched lips, and has the driver's dark-to-bright range
    # (teeth over a dark mouth), which stretched lips do not.
    assert np.abs(with_driver - lips_only).mean() > 15
    lo, hi = np.percentile(with_driver.mean(axis=1), [5, 95])
    lo_lips, hi_lips = np.percentile(lips_only.mean(axis=1), [5, 95])
    print(f"inner mouth grey 5-95%: with the driver's {lo:.0f}-{hi:.0f}, "
          f"stretched lips {lo_lips:.0f}-{hi_lips:.0f}")
    assert lo < 70 and hi > 170  # a dark mouth and bright teeth


def test_photo_ground_truth_on_held_out_people(london):
    """Fifty-one held-out people, each driven by another's smile: the clones' mouths are nearer
    the real smiles than the neutral photos' are, in the median (all 68 points are not:
    median ratio 0.96, mouth only 0.83-0.88); each clone is recognised as its person and stays
    nearly as sharp as the photo.

    Over fewer people the median is noise: dlib's mouth points on a clone move with small
    changes of its pixels (the one-photo texture's sharpening changed the error by over 10%
    for 27 of all 102 people, either way: per person new over old, median 1.000), and the median
    of the last sixteen went 0.94 -> 1.03 while the 102 people's went 0.864 -> 0.857 (and a
    sub-pixel change of the background warp's map had moved it 0.89 -> 0.95 before)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # one neutral photo has its mouth open: it says so
        results, images = photo_ground_truth(london[-51:], keep_images=2)
    assert len(results) == 51 and len(images) == 2
    assert all(r.driver != r.person for r in results)
    mouth = np.array([r.mouth_ratio for r in results])
    print("mouth ratios", np.round(mouth, 2))
    assert np.median(mouth) < 1.0
    # The reference: the neutral photo with its mouth points counted as exactly the real
    # smile's (on all 102 people: median ratio 0.59, <= 0.7 for 82%, at most 0.92).
    perfect = np.array([r.perfect_mouth_ratio for r in results])
    print("perfect-mouth ratios", np.round(perfect, 2))
    assert np.median(perfect) < 0.8 and np.all(perfect < 1.0)
    assert all(r.identity_distance < 0.6 for r in results)
    assert np.median([r.sharpness_ratio for r in results]) > 0.75


def test_a_photos_shape_limits_are_wider_than_the_basis_three_sigma(london, clone_models):
    """A photo has no data of its own: its shape limits are ONE_SHOT_SHAPE_WIDEN times those of
    a model with the same spread that has (a far expression is cut less; a near one not at
    all)."""
    import dataclasses

    from aamclone.clone import Mapping

    source = clone_models["d18"][1]
    _, neutral, _ = london[80]
    photo = build_one_shot(read_image(neutral), name=str(neutral), frame=source.frame)
    # (No portrait: as a video's model, its mouth's corners would rest as its portrait's,
    # CORNERS_AT_REST.)
    plain = dataclasses.replace(photo, info={**photo.info, "one_shot": False}, portrait=None)
    onto_photo, onto_plain = Mapping.between(source, photo), Mapping.between(source, plain)
    sm = source.shape_model
    near = sm.param_mean + 0.5 * sm.param_std
    assert np.allclose(onto_photo.apply_shape(near), onto_plain.apply_shape(near))
    far = sm.param_mean + 5 * sm.param_std
    mean = photo.shape_model.mean.reshape(-1, 2)
    moved = [np.abs(m.apply_shape(far) - mean).sum() for m in (onto_photo, onto_plain)]
    assert moved[0] > 1.05 * moved[1]



def test_a_drivers_wide_eyes_leave_a_photos_lids_its_own(data_dir):
    """Between two people the appearance change carries the driver's eyes: lp_d6's wide,
    made-up eyes drew dark and pale ghost lids over a London photo's own (the band under the
    brows up to 16 grey levels off the photo's, measured before this was fixed). Where the
    clone's eye is about as open as the photo's, the photo's lids stay its own (measured:
    within 8)."""
    from aamclone.training import build_from_media

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        source, _, _ = build_from_media(data_dir / "videos" / "lp_d6.mp4", n_frames=15,
                                        frame_range=(0, 300))
    photo = read_image(data_dir / "london" / "neutral" / "136_03.jpg")
    target = build_one_shot(photo)
    lm = get_landmarker("dlib")

    def lid_bands(image):
        """Per eye, the mean grey level between the upper lid and the brow (its lower part),
        and how open the eyes are (dlib's eye openings)."""
        p = lm(image).points
        grey = np.asarray(image, dtype=np.float64).mean(axis=2)
        out = []
        for lid, brow in (((37, 38), (18, 19, 20)), ((43, 44), (23, 24, 25))):
            y_lid, y_brow = p[list(lid), 1].mean(), p[list(brow), 1].mean()
            span = p[lid[1], 0] - p[lid[0], 0]
            x0, x1 = int(p[lid[0], 0] - 0.3 * span), int(p[lid[1], 0] + 0.3 * span)
            y0, y1 = int(y_brow + 0.35 * (y_lid - y_brow)), int(y_lid - 0.1 * (y_lid - y_brow))
            out.append(grey[y0:y1 + 1, x0:x1 + 1].mean())
        return np.array(out), eye_openings(p)

    own, own_open = lid_bands(photo)
    frames = clip_frames("lp_d6", range(0, 127))
    changes, opens = [], []
    with CloneSession(source, [("photo", target)], default_tracker(source),
                      workers=0) as session:
        for i, image in enumerate(frames):
            out = session.process(image, i / 30).outputs[0]
            if i >= 111 and i % 3 == 0:  # her eyes opened wide (frames 111-126)
                bands, opening = lid_bands(np.ascontiguousarray(out))
                changes.append(bands - own)
                opens.append(opening / own_open)
    print("lid bands against the photo's own:", np.round(changes, 1).tolist(),
          "eye openings over the photo's:", np.round(opens, 2).tolist())
    # Only the frames whose eyes are about as open as the photo's: at frame 123 dlib read her
    # lids lower and the clone's came down (0.89 of the photo's opening), the band is the
    # lid's own skin, 10-12 grey levels brighter (as dlib's points on the clone move by a
    # pixel when the hair beside the face changes: its eyes drawn the same). Which frames
    # count moves with it: with the matte's edge measured (EDGE_REACH) the face was the same
    # pixels and dlib read frames 114 and 126 at 1.16 and 1.12 of the photo's (1.08, 1.11
    # before): 3 of 6 frames.
    alike = np.all(np.abs(np.array(opens) - 1.0) < 0.1, axis=1)  # (frames)
    assert alike.sum() >= 3
    assert np.abs(np.array(changes)[alike]).max() < 12


def test_a_drivers_rest_gaze_is_its_own_typical_one(clone_models):
    """Where a photo's irises turn from (GazeRest): the median of the driver's recent iris
    positions, drawn towards its model's own (its exemplars' median) over the first frames;
    a look aside of a few seconds stays one; an eye not found keeps its rest."""
    from aamclone.landmarks import iris_positions
    from aamclone.session import GazeRest, rest_irises

    model = clone_models["d18"][1]
    prior = rest_irises(model)
    ex = model.exemplars
    found = np.array([iris_positions(im, p) for im, p in zip(ex.images, ex.points, strict=True)])
    np.testing.assert_allclose(prior, np.nanmedian(found, axis=0))
    assert np.isfinite(prior[:, 0]).all()
    rest = GazeRest(prior, frames=300, weight=30)
    at = np.array([[0.05, 0.0], [-0.05, 0.0]])
    first = rest.update(at)  # one frame against the prior's 30
    np.testing.assert_allclose(first[:, 0], (at[:, 0] + 30 * prior[:, 0]) / 31)
    for _ in range(299):
        now = rest.update(at)
    np.testing.assert_allclose(now[:, 0], (300 * at[:, 0] + 30 * prior[:, 0]) / 330)
    aside = at + (0.15, 0.0)
    for _ in range(90):  # three seconds looking aside: the rest hardly moves
        now = rest.update(aside)
    np.testing.assert_allclose(now[:, 0], (300 * at[:, 0] + 30 * prior[:, 0]) / 330)
    lost = rest.update(np.full((2, 2), np.nan))
    np.testing.assert_allclose(lost, now)
    assert GazeRest(None).update(None) is None
