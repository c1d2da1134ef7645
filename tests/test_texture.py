"""Real-texture rendering (render/_texture), exemplars in models, self-reenactment
(evaluate/_reenact).

Real data: models of lp_d10 and lp_d0 built from their videos with dlib landmarks (pseudo-labels,
not ground truth), and lp_d18 / lp_d0 clips for self-reenactment.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from aamclone.cli import main
from aamclone.evaluate import face_hull_sharpness, face_ssim, format_reenactment, self_reenactment
from aamclone.landmarks import IBUG68_EYE_LIDS, get_landmarker, iris_positions, mouth_opening
from aamclone.model import apply_transform, fit_similarity, load_aam, save_aam
from aamclone.render import (
    LIP_REACH,
    SWITCH_MARGIN,
    DrivingFrame,
    ExemplarChoice,
    RegionCandidates,
    TargetScene,
    driving_mouth_polygon,
    eye_whites,
    mouth_gain,
)

#: Each eye's lid points, upper and lower paired across the eye (the landmarks' eye table).
LID_PAIRS = tuple(pair for _, _, lids in IBUG68_EYE_LIDS for pair in lids)


@pytest.fixture(scope="module")
def target(clone_models):
    return clone_models["d10"][1]


@pytest.fixture(scope="module")
def london_137(data_dir):
    """London 137_03 (a dark-skinned face) and its one-photo model (built once here: the
    photo tests below only read it)."""
    from aamclone.training import build_one_shot
    from aamclone.video import read_image

    photo = read_image(data_dir / "london" / "neutral" / "137_03.jpg")
    return photo, build_one_shot(photo, name="137_03")


@pytest.fixture(scope="module")
def london_135(data_dir):
    """London 135_03 (dark eyeliner along her upper lids) and her one-photo model."""
    from aamclone.training import build_one_shot
    from aamclone.video import read_image

    photo = read_image(data_dir / "london" / "neutral" / "135_03.jpg")
    return photo, build_one_shot(photo, name="135_03")


def own_shape(model, points):
    """The landmarks ``points`` aligned into the model's reference frame."""
    return apply_transform(fit_similarity(points, model.frame.points), points)


def face_box(points, pad=0.15):
    lo, hi = points.min(axis=0), points.max(axis=0)
    d = (hi - lo) * pad
    (x0, y0), (x1, y1) = np.floor(lo - d).astype(int), np.ceil(hi + d).astype(int)
    return slice(max(y0, 0), y1), slice(max(x0, 0), x1)


def widest_opened(exemplars, by):
    """The exemplar whose mouth opens widest, and its shape with the jaw and lower lip moved
    down by ``by`` inter-ocular distances."""
    from aamclone.landmarks import interocular_distance

    k = int(np.argmax([mouth_opening(s) for s in exemplars.shapes]))
    wide = exemplars.shapes[k].copy()
    wide[np.r_[5:12, 55:60, 64:68], 1] += by * interocular_distance(wide)
    return k, wide


def open_driving_mouth(videos):
    """A driving frame with an open mouth, and its landmarks: lp_d18's widest of a few."""
    from aamclone.video import read_frames

    lm = get_landmarker("dlib")
    frames = read_frames(videos / "lp_d18.mp4", list(range(60, 160, 8)))
    found = [(f.image, lm(f.image)) for f in frames]
    image, landmarks = max(found, key=lambda x: mouth_opening(x[1].points))
    # Looking where it looks at rest: a photo's irises stay as they are (IRIS_TURN).
    irises = iris_positions(image, landmarks.points)
    return DrivingFrame(image, landmarks.points, irises=irises, rest_irises=irises)


def test_exemplars_are_the_training_frames_at_native_resolution(target, tmp_path):
    ex = target.exemplars
    assert ex is not None and len(ex) == target.info["n_images"]
    image, points = target.portrait
    face_w = np.ptp(points[:, 0])
    # Crops keep the footage's pixels: the face is as wide in the crop as in the frame.
    crop_w = np.ptp(ex.points[:, :, 0], axis=1)
    assert np.all(crop_w > 0.8 * face_w)
    assert np.all(ex.points.min(axis=(0, 1)) >= 0)
    assert np.all(ex.points[..., 0].max() < ex.images.shape[2])
    assert np.all(ex.points[..., 1].max() < ex.images.shape[1])
    # One exemplar is the portrait itself, pixel for pixel (a whole-pixel crop).
    ys, xs = face_box(points, pad=0.0)
    k = target.info["portrait"]
    shift = np.round(ex.points[k] - points).astype(int)
    assert np.abs(ex.points[k] - points - shift[0]).max() < 1e-9
    dx, dy = shift[0]
    crop = ex.images[k][ys.start + dy: ys.stop + dy, xs.start + dx: xs.stop + dx]
    assert np.array_equal(crop, image[ys, xs])
    # They survive the model file bit for bit.
    path = save_aam(target, tmp_path / "t.aam")
    back = load_aam(path).exemplars
    assert np.array_equal(back.images, ex.images)
    np.testing.assert_array_equal(back.points, ex.points)
    np.testing.assert_array_equal(back.shapes, ex.shapes)


def test_texture_renderer_keeps_the_portraits_detail(target):
    image, points = target.portrait
    shape = own_shape(target, points)
    lam = target.project(image, points).lam
    real = face_hull_sharpness(image, points)
    textured = TargetScene.from_image(target, image, points)
    aam = TargetScene.from_image(target, image, points, renderer="aam")
    assert textured.renderer == "texture" and aam.renderer == "aam"
    a = textured.render(shape, lam)
    b = aam.render(shape, lam)
    sharp_texture, sharp_aam = face_hull_sharpness(a, points), face_hull_sharpness(b, points)
    print(f"face sharpness: real {real:.0f}, texture {sharp_texture:.0f}, aam {sharp_aam:.0f}")
    assert sharp_texture > 0.85 * real
    assert sharp_aam < 0.75 * real
    ys, xs = face_box(points, pad=0.0)
    diff = np.abs(a[ys, xs].astype(int) - image[ys, xs]).mean()
    assert diff < 3.0  # the frame redrawn at its own shape is the frame
    # Nearest to its own shape, the base is used as it is: no exemplar region is blended in.
    assert all(not v for v in textured.texture.last_choice.values())


def test_an_open_mouth_comes_from_the_targets_own_exemplar(target):
    image, points = target.portrait
    ex = target.exemplars
    opening = [mouth_opening(s) for s in ex.shapes]
    wide = int(np.argmax(opening))
    assert opening[wide] > mouth_opening(points) + 0.1
    scene = TargetScene.from_image(target, image, points)
    frame = None
    for _ in range(4):  # the choice is smoothed over frames: let it settle
        frame = scene.render(ex.shapes[wide], np.zeros(target.appearance_model.n_params))
    chosen = scene.texture.last_choice["mouth"]
    assert chosen and max(w for _, w in chosen) > 0.5
    found = get_landmarker("dlib")(frame)
    assert found is not None
    on_render = mouth_opening(found.points)
    print(f"mouth opening: exemplar {opening[wide]:.3f}, rendered {on_render:.3f}")
    assert on_render > 0.6 * opening[wide]


def test_a_mouth_wider_than_any_exemplar_opens_onto_the_driving_mouth(clone_models, videos):
    target = clone_models["d0"][1]
    image, points = target.portrait
    scene = TargetScene.from_image(target, image, points)
    # The target's widest exemplar mouth, opened a good deal further.
    ex = target.exemplars
    _, wide = widest_opened(ex, 0.45)
    source = open_driving_mouth(videos)
    lam = np.zeros(target.appearance_model.n_params)
    for _ in range(4):
        without = scene.render(wide, lam).copy()
    scene.texture.reset()
    for _ in range(4):
        with_source = scene.render(wide, lam, source=source)
    face = apply_transform(scene.pose, wide)
    import cv2

    def filled(polygon, grow=0):
        mask = np.zeros(image.shape[:2], np.uint8)
        cv2.fillPoly(mask, [np.round(polygon).astype(np.int32)], 1)
        return cv2.dilate(mask, np.ones((2 * grow + 1,) * 2, np.uint8)) > 0 if grow else mask > 0

    diff = np.abs(with_source.astype(int) - without).mean(axis=2)
    inner = filled(face[60:68])
    # The inner half of the lips is drawn from the driving frame too (its teeth's edges) ...
    drawn = filled(driving_mouth_polygon(face))
    lip_half = drawn & ~filled(face[60:68], grow=2)
    # ... and the outer half, and the rest of the face, are the target's (less the feather).
    outside = ~filled(driving_mouth_polygon(face), grow=4)
    print(f"changed: inner mouth {diff[inner].mean():.1f} grey levels, inner half of the lips "
          f"{diff[lip_half].mean():.1f}, outside {diff[outside].mean():.2f}")
    assert diff[inner].mean() > 10 and diff[lip_half].mean() > 3 and diff[outside].mean() < 0.5


def test_the_driving_mouths_inside_takes_the_light_of_the_eyes_not_the_lips(videos, london_137):
    """A one-photo target with darker lips (its photo's lips darkened to 45%, the same eyes):
    the inner half of the lips darkens with them, the inside of the driving mouth (teeth,
    tongue) keeps the light measured on the eyes' whites, as bright as onto the photo as it
    is. Measured (mean grey inside): matched to the lips 95.5 on the photo, 84.3 with its
    lips darker; by the eyes' whites 128.1 both (111.6 and 111.7 with the teeth in the whites'
    tint too, WHITES_OVER_LIPS)."""
    import cv2

    from aamclone.training import build_one_shot

    photo, target = london_137
    points = target.portrait[1]
    source = open_driving_mouth(videos)
    # The target's mean shape with the mouth opened as the driving frame's.
    shape = target.shape_model.mean.copy()
    own = own_shape(target, source.points)
    shape[48:68] = own[48:68] - own[48:68].mean(axis=0) + shape[48:68].mean(axis=0)
    lam = np.zeros(target.appearance_model.n_params)
    dark = photo.copy()
    lips = np.zeros(photo.shape[:2], np.uint8)
    cv2.fillPoly(lips, [np.round(points[48:60]).astype(np.int32)], 1)
    dark[lips > 0] = (dark[lips > 0] * 0.45).astype(np.uint8)
    means = []
    for model, portrait in ((target, photo),
                            (build_one_shot(dark, points, name="137_03 darker"), dark)):
        scene = TargetScene.from_image(model, portrait, points)
        for _ in range(4):
            out = scene.render(shape, lam, source=source)
        face = apply_transform(scene.pose, shape)
        inner = np.zeros(photo.shape[:2], np.uint8)
        cv2.fillPoly(inner, [np.round(face[60:68]).astype(np.int32)], 1)
        core = cv2.erode(inner, np.ones((7, 7), np.uint8)) > 0
        drawn = np.zeros(photo.shape[:2], np.uint8)
        cv2.fillPoly(drawn, [np.round(driving_mouth_polygon(face)).astype(np.int32)], 1)
        band = (drawn > 0) & ~(cv2.dilate(inner, np.ones((9, 9), np.uint8)) > 0)
        grey = out.astype(float).mean(axis=2)
        means.append((grey[core].mean(), grey[band].mean()))
    (inside, band), (inside_dark, band_dark) = means
    print(f"inside {inside:.1f} -> {inside_dark:.1f}, lips' inner half {band:.1f} -> "
          f"{band_dark:.1f} grey levels")
    assert inside_dark > 0.9 * inside
    assert band_dark < 0.9 * band


def test_a_barely_parted_driving_mouth_takes_the_lips_colour_throughout(videos, london_137,
                                                                       monkeypatch):
    """A driving mouth parted by a line (the clone's inner lips 0.05 IODs apart, where
    SHUT_MOUTH has let the driving mouth in) in orange light (its blue halved) onto a photo:
    what is drawn of it is the photo's lips' colour, the line between the lips too
    (INSIDE_OPENING); with the inside's gains there, the lips along it counted as teeth and
    kept the orange."""
    import cv2

    from aamclone.landmarks import interocular_distance
    from aamclone.render import _texture

    photo, target = london_137
    points = target.portrait[1]
    source = open_driving_mouth(videos)
    orange = source.image.copy()
    orange[..., 2] //= 2
    source = DrivingFrame(orange, source.points)
    shape = target.shape_model.mean.copy()
    from aamclone.render._texture import SHUT_MOUTH

    gap = SHUT_MOUTH[1] * interocular_distance(shape)
    middle = 0.5 * (shape[61:64, 1] + shape[[67, 66, 65], 1])
    shape[61:64, 1], shape[[67, 66, 65], 1] = middle - gap / 2, middle + gap / 2
    lam = np.zeros(target.appearance_model.n_params)
    lips = np.zeros(photo.shape[:2], np.uint8)
    cv2.fillPoly(lips, [np.round(points[48:60]).astype(np.int32)], 1)
    want = photo[lips > 0].astype(float).mean(axis=0)

    def blue_over_red(inside_opening) -> float:
        monkeypatch.setattr(_texture, "INSIDE_OPENING", inside_opening)
        scene = TargetScene.from_image(target, photo, points)
        for _ in range(4):
            out = scene.render(shape, lam, source=source)
        face = apply_transform(scene.pose, shape)
        line = np.zeros(photo.shape[:2], np.uint8)  # the line and the lips along it
        cv2.fillPoly(line, [np.round(face[60:68]).astype(np.int32)], 1)
        line = cv2.dilate(line, np.ones((5, 5), np.uint8))
        rgb = out[line > 0].astype(float).mean(axis=0)
        return float(rgb[2] / rgb[0])

    gated, ungated = blue_over_red((0.05, 0.15)), blue_over_red((-2.0, -1.0))
    print(f"blue over red along the line {gated:.3f} (the inside's gains: {ungated:.3f}), "
          f"the photo's lips {want[2] / want[0]:.3f}")
    assert abs(gated - want[2] / want[0]) < abs(ungated - want[2] / want[0])
    assert abs(gated - want[2] / want[0]) < 0.1


def test_a_shut_mouth_keeps_the_photos_own_lips(videos, london_137):
    """Lips shut (0.01 IODs apart), but thinner than the photo's (a driver's pressed lips):
    far in shape from the photo's mouth, yet with no inside to show; the lips are the photo's
    own, stretched, not the driving frame's inner lips (SHUT_MOUTH), and so the same frame as
    with no driving frame at all. Parted, the driving mouth comes in."""
    from aamclone.landmarks import interocular_distance
    from aamclone.render._texture import SHUT_MOUTH

    photo, target = london_137
    points = target.portrait[1]
    source = open_driving_mouth(videos)
    lam = np.zeros(target.appearance_model.n_params)

    def lips(gap):
        shape = target.shape_model.mean.copy()
        middle = 0.5 * (shape[61:64, 1] + shape[[67, 66, 65], 1])
        iod = interocular_distance(shape)
        shape[61:64, 1], shape[[67, 66, 65], 1] = middle - gap * iod / 2, middle + gap * iod / 2
        # thinner lips: the outer lips halfway to the inner ones
        shape[49:54, 1] = 0.5 * (shape[49:54, 1] + shape[[61, 61, 62, 63, 63], 1])
        shape[55:60, 1] = 0.5 * (shape[55:60, 1] + shape[[65, 65, 66, 67, 67], 1])
        return shape

    def render(shape, with_source):
        scene = TargetScene.from_image(target, photo, points)
        for _ in range(4):
            out = scene.render(shape, lam, source=source if with_source else None)
        return out, scene.texture.source_mouth_weight

    shut = lips(0.01)
    out, weight = render(shut, True)
    assert weight == 0.0
    np.testing.assert_array_equal(out, render(shut, False)[0])
    assert render(lips(SHUT_MOUTH[1]), True)[1] > 0.9


def test_a_photos_appearance_detail_is_shading_in_its_own_colour(clone_models, london_137,
                                                                  monkeypatch):
    """A one-photo target borrows the driver's appearance modes; the change they add to the
    photo is their grey change in the photo's own face colour (each channel in proportion to
    the face's mean colour), not the driver's hues. Measured on London 137_03 (dark skin)
    under lp_d18's first mode at 2 sigma: per-channel slopes of the change against its grey
    (R, G, B) against the face's proportions."""
    from aamclone.clone import Mapping
    from aamclone.render import _composite

    driver = clone_models["d18"][1]
    photo, target = london_137
    points = target.portrait[1]
    mapping = Mapping.between(driver, target)
    shape = target.shape_model.mean
    lam = np.zeros(mapping.appearance_model.n_params)
    changed = lam.copy()
    changed[0] = 2.0 * driver.appearance_model.param_std[0]

    def slopes() -> tuple[np.ndarray, np.ndarray]:
        scene = TargetScene.from_image(target, photo, points,
                                       appearance_model=mapping.appearance_model)
        still = scene.render(shape, lam).astype(np.float64)
        diff = scene.render(shape, changed).astype(np.float64) - still
        face = apply_transform(scene.pose, shape)
        rows, cols = face_box(face, pad=-0.1)
        d = diff[rows, cols].reshape(-1, 3)
        grey = d.mean(axis=1)
        keep = np.abs(grey) > 3
        assert keep.sum() > 200
        fit = (d[keep] * grey[keep, None]).sum(axis=0) / (grey[keep] ** 2).sum()
        colour = photo[rows, cols].reshape(-1, 3).astype(np.float64).mean(axis=0)
        return fit, colour / colour.mean()

    own, proportion = slopes()
    monkeypatch.setattr(_composite, "_in_own_colour", lambda comps, face: comps)
    borrowed, _ = slopes()
    print(f"slopes {np.round(own, 3)} in the photo's colour, {np.round(borrowed, 3)} in the "
          f"driver's; the face's proportions {np.round(proportion, 3)}")
    np.testing.assert_allclose(own, proportion, atol=0.02)
    assert np.abs(borrowed - proportion).max() > 2 * np.abs(own - proportion).max()


def test_a_photos_detail_leaves_its_mesh_outline_and_the_make_up_beside_its_eyes(
        clone_models, london_137, monkeypatch):
    """A one-photo target's detail is the driver's modes: at the mesh's outline they carry the
    driver's hair and background moving in and out of her mesh, beside her eyes her make-up.
    The photo's detail fades in from the outline (PHOTO_DETAIL_OUTLINE) and the eyes' fade
    reaches across over the make-up (PHOTO_EYE_DETAIL_GROWTH). Measured on the scene's detail
    modes (London 137_03 under lp_d18): their mean size within 0.1 inter-ocular distances of
    the outline over that deeper inside, with and without the fade."""
    import cv2

    from aamclone.clone import Mapping
    from aamclone.landmarks import IBUG68_REGIONS, interocular_distance
    from aamclone.render import _composite

    driver = clone_models["d18"][1]
    photo, target = london_137
    mapping = Mapping.between(driver, target)
    frame = target.frame
    dist = cv2.distanceTransform(np.pad(frame.mask.astype(np.uint8), 1), cv2.DIST_L2, 5)
    dist = dist[1:-1, 1:-1] / interocular_distance(frame.points)
    rim, deep = frame.mask & (dist < 0.1), dist > 0.4

    def rim_over_deep() -> tuple[float, TargetScene]:
        scene = TargetScene.from_image(target, photo, target.portrait[1],
                                       appearance_model=mapping.appearance_model)
        size = np.abs(scene._detail_components.astype(np.float64)).reshape(
            len(scene._detail_components), *frame.shape, 3).mean(axis=(0, 3))
        return float(size[rim].mean() / size[deep].mean()), scene

    faded, scene = rim_over_deep()
    monkeypatch.setattr(_composite, "_faded_at_outline", lambda comps, frame, c: comps)
    unfaded, _ = rim_over_deep()
    print(f"detail at the outline over inside: {faded:.3f} faded, {unfaded:.3f} not")
    assert faded < 0.15 and unfaded > 0.5
    # Half an eye width beyond each eye's outer corner (her eyeliner's wing), the detail fades.
    w = frame.shape[1]
    for (idx, weight), eye, corner in zip(scene._eye_detail, ("right_eye", "left_eye"),
                                          (0, 3), strict=True):
        q = frame.points[IBUG68_REGIONS[eye]]
        wing = q[corner] + 0.5 * (q[corner] - q[3 - corner])
        x, y = np.round(wing).astype(int)
        at = np.flatnonzero(idx == y * w + x)
        assert at.size == 1 and weight[at[0]] > 0.5, eye


def test_eye_whites_are_measured_on_open_eyes_only(target):
    import cv2

    image, points = target.portrait
    # Eyes painted white with a dark iris in the middle: the whites are the white.
    painted = np.full_like(image, 120)
    for eye in (range(36, 42), range(42, 48)):
        poly = np.round(points[list(eye)]).astype(np.int32)
        cv2.fillPoly(painted, [poly], (230, 225, 215))
        centre = np.round(points[list(eye)].mean(axis=0)).astype(int)
        cv2.circle(painted, tuple(int(v) for v in centre),
                   int(0.35 * np.ptp(points[list(eye), 1])) + 1, (40, 30, 20), -1)
    np.testing.assert_allclose(eye_whites(painted, points), (230, 225, 215), atol=8)
    whites = eye_whites(image, points)
    assert whites is not None and whites.shape == (3,) and np.all((whites > 30) & (whites < 256))
    shut = points.copy()
    for upper, lower in LID_PAIRS:
        shut[[upper, lower], 1] = (points[upper, 1] + points[lower, 1]) / 2
    assert eye_whites(image, shut) is None
    assert eye_whites(image, points[:60]) is None


def test_a_photos_shut_eye_shows_no_slit_of_white_between_its_lids(london_137, monkeypatch):
    """A one-photo target's eyes shut by the mapped shape: the photo's open eye, warped
    shut, squeezes its white into a bright line between the lids; filled in from the lids
    around it (LID_GAP), the line is as dark as they are. (Between a photo's lids the eye is
    also drawn uncovered, turned down with the lids, which leaves no such line: that is left
    out here, to see the filling on its own.)"""
    from aamclone.render import _texture

    monkeypatch.setattr(_texture, "_uncover_eye", lambda *args: None)

    photo, target = london_137
    points = target.portrait[1]
    shape = target.shape_model.mean.copy()
    for upper, lower in LID_PAIRS:
        middle = (shape[upper, 1] + shape[lower, 1]) / 2
        shape[upper, 1], shape[lower, 1] = middle - 0.4, middle + 0.4
    lam = np.zeros(target.appearance_model.n_params)

    def slit_contrast() -> float:
        scene = TargetScene.from_image(target, photo, points)
        grey = scene.render(shape, lam).astype(float).mean(axis=2)
        face = apply_transform(scene.pose, shape)
        contrast = []
        for eye in (range(36, 42), range(42, 48)):
            p = face[list(eye)]
            xs = np.arange(int(p[0, 0]) + 3, int(p[3, 0]) - 2)
            ys = np.interp(xs, [p[0, 0], (p[1, 0] + p[5, 0]) / 2, (p[2, 0] + p[4, 0]) / 2,
                                p[3, 0]],
                           [p[0, 1], (p[1, 1] + p[5, 1]) / 2, (p[2, 1] + p[4, 1]) / 2, p[3, 1]])
            line = grey[np.round(ys).astype(int), xs]
            lids = np.concatenate([grey[np.round(ys).astype(int) + d, xs] for d in (-4, 4)])
            contrast.append(line.mean() - lids.mean())
        return float(np.mean(contrast))

    filled = slit_contrast()
    monkeypatch.setattr(_texture, "_close_lid_gaps", lambda *args: None)
    slit = slit_contrast()
    print(f"the line between the lids against the lids: {slit:.1f} grey levels, filled "
          f"{filled:.1f}")
    assert slit > 10 and filled < 0.5 * slit


def test_a_shut_eyes_catchlight_is_filled_in_and_its_lashes_kept():
    """Between a shut eye's lids, a dark line of lashes with a catchlight in it (the photo's
    iris squeezed shut): the catchlight goes, the lashes stay (pixel by pixel, not by the
    gap's mean, which the lashes keep darker than the lids around them)."""
    from aamclone.render._texture import _close_lid_gaps

    out = np.full((40, 60, 3), 150, np.uint8)
    face = np.zeros((68, 2))
    face[36:42] = [(10, 20), (18, 17), (26, 17), (34, 20), (26, 23), (18, 23)]
    face[42:48] = face[36:42] + (100, 0)  # the other eye outside the box
    out[19:22, 10:35] = 40  # the lashes
    out[20, 22:24] = 250  # the catchlight
    _close_lid_gaps(face, np.array([0.05, 1.0]), 0, 0, out)
    assert out[20, 22:24].mean() < 120  # no brighter than the lashes around it and the lids
    assert out[20, 13:19].mean() < 60 and out[20, 28:32].mean() < 60  # the lashes are kept


def test_a_turned_iris_moves_whole_and_the_eyes_corners_stay():
    """An iris turned along its eye (IRIS_TURN) moves by the turn, whole (its width kept);
    the white between it and the corners is stretched or squeezed, the corners, the lids'
    line and everything outside the eye stay."""
    import cv2

    from aamclone.render._texture import _turn_iris

    out = np.full((60, 100, 3), 170, np.uint8)
    face = np.zeros((68, 2))
    face[36:42] = [(20, 30), (35, 22), (65, 22), (80, 30), (65, 38), (35, 38)]
    face[42:48] = face[36:42] + (200, 0)  # the other eye outside the box
    eye = np.zeros((60, 100), np.uint8)
    cv2.fillPoly(eye, [np.round(face[36:42]).astype(np.int32)], 1)
    out[eye > 0] = 235  # the white
    cv2.circle(out, (50, 30), 7, (40, 40, 40), -1)  # the iris, at the eye's middle
    before = out.copy()

    def iris(image):
        dark = image[..., 0] < 100
        xs = np.nonzero(dark)[1]
        return xs.mean(), np.ptp(xs)

    _turn_iris(face, 0, 0.1, 0.0, 0, 0, out)  # a tenth of the eye's 60 px to the right
    (x_before, w_before), (x_after, w_after) = iris(before), iris(out)
    assert x_after - x_before == pytest.approx(6.0, abs=0.6)
    assert abs(w_after - w_before) <= 1
    outside = cv2.dilate(eye, np.ones((3, 3), np.uint8)) == 0
    np.testing.assert_array_equal(out[outside], before[outside])
    for x in (22, 78):  # by the corners, nothing moves (no skin drawn into the white)
        np.testing.assert_array_equal(out[27:34, x - 2:x + 3], before[27:34, x - 2:x + 3])
    # No turn beyond what the white can take: an iris already by the corner stays put.
    out = before.copy()
    _turn_iris(face, 0, 0.1, 0.3, 0, 0, out)
    np.testing.assert_array_equal(out, before)
    out = before.copy()
    _turn_iris(face, 0, 0.3, 0.0, 0, 0, out)  # as far as it can: 0.6 (0.42 - 0.22) = 0.12
    assert iris(out)[0] - x_before == pytest.approx(7.2, abs=0.6)


def test_a_photos_irises_turn_with_the_drivers_from_its_rest(london_135):
    """A one-photo target's irises follow where the driving eyes turn from their rest
    (DrivingFrame.rest_irises), smoothed over frames, at most IRIS_TURN's first value; without
    a turn, its eyes are the photo's."""
    from aamclone.landmarks import iris_positions
    from aamclone.render import IRIS_TURN

    photo, target = london_135
    points = target.portrait[1]
    scene = TargetScene.from_image(target, photo, points)
    shape = target.shape_model.mean
    lam = np.zeros(target.appearance_model.n_params)
    face = apply_transform(scene.pose, shape)
    own = iris_positions(photo, points)
    assert scene.turns_irises and np.isfinite(own[:, 0]).all()

    def driven(turn: float, frames: int = 8) -> np.ndarray:
        rest = np.zeros((2, 2))
        looks = rest + (turn, 0.0)
        scene.texture.reset()
        for _ in range(frames):
            out = scene.render(shape, lam, source=DrivingFrame(
                photo, points, irises=looks, rest_irises=rest))
        return out

    still = driven(0.0)
    inside = between_the_lids(photo.shape[:2], face[36:42])
    plain = scene.render(shape, lam)  # no driving frame: nothing turns
    np.testing.assert_array_equal(still, plain)
    left = iris_positions(driven(-0.08), face)[:, 0] - iris_positions(still, face)[:, 0]
    right = iris_positions(driven(0.08), face)[:, 0] - iris_positions(still, face)[:, 0]
    far = iris_positions(driven(0.5), face)[:, 0] - iris_positions(still, face)[:, 0]
    print(f"irises moved {left.round(3)} for a turn of -0.08, {right.round(3)} for +0.08, "
          f"{far.round(3)} for 0.5 (held to {IRIS_TURN[0]})")
    assert np.all((left < -0.05) & (left > -0.11)) and np.all((right > 0.05) & (right < 0.11))
    assert np.all((far > 0.05) & (far < IRIS_TURN[0] + 0.03))
    assert inside.sum() > 30


def between_the_lids(size: tuple[int, int], eye: np.ndarray) -> np.ndarray:
    """(H, W) bool: inside the eye's six points, a pixel in from them."""
    import cv2

    inside = np.zeros(size, np.uint8)
    cv2.fillPoly(inside, [np.round(eye).astype(np.int32)], 1)
    return cv2.erode(inside, np.ones((3, 3), np.uint8)) > 0


def test_a_photos_lids_cover_its_eyes_without_squashing_them(london_137, monkeypatch):
    """A one-photo target's lower lids raised (a squint): between the lids the eye is the
    photo's own, where it was (the lids cover the iris and whites, UNCOVERED_EYE); warped with
    the lids, it was squashed up towards the upper lid."""
    from aamclone.render import _texture

    photo, target = london_137
    points = target.portrait[1]
    shape = target.shape_model.mean.copy()
    for upper, lower in LID_PAIRS:
        shape[lower, 1] -= 0.45 * (shape[lower, 1] - shape[upper, 1])
    lam = np.zeros(target.appearance_model.n_params)

    def difference_from_the_photo() -> float:
        scene = TargetScene.from_image(target, photo, points)
        out = scene.render(shape, lam).astype(float)
        face = apply_transform(scene.pose, shape)
        diffs = []
        for eye in (range(36, 42), range(42, 48)):
            inside = between_the_lids(photo.shape[:2], face[list(eye)])
            assert inside.sum() > 30
            diffs.append(np.abs(out[inside] - photo[inside].astype(float)).mean())
        return float(np.mean(diffs))

    covered = difference_from_the_photo()
    monkeypatch.setattr(_texture, "_uncover_eye", lambda *args: None)
    squashed = difference_from_the_photo()
    print(f"between the lids, against the photo's own eye: {covered:.1f} grey levels, warped "
          f"with the lids {squashed:.1f}")
    assert covered < 3.0 and squashed > 3 * covered
    monkeypatch.undo()
    # The upper lids lowered instead (a look down): the eye turns down with them, its iris
    # (the darkest quarter between the lids) as far as the lids came down (3.5 of 3.9 px).
    shape = target.shape_model.mean.copy()
    for upper, lower in LID_PAIRS:
        shape[upper, 1] += 0.3 * (shape[lower, 1] - shape[upper, 1])
    scene = TargetScene.from_image(target, photo, points)
    out = scene.render(shape, lam)
    face = apply_transform(scene.pose, shape)

    def iris_y(image, at):
        inside = between_the_lids(image.shape[:2], at[36:42])
        ys = np.nonzero(inside)[0]
        grey = image.astype(float).mean(axis=2)[inside]
        return ys[grey <= np.percentile(grey, 25)].mean()

    lid = face[[37, 38], 1].mean() - points[[37, 38], 1].mean()
    moved = iris_y(out, face) - iris_y(photo, points)
    print(f"upper lids {lid:.2f} px lower: the iris {moved:.2f} px")
    assert lid > 2 and 0.6 * lid < moved < 1.3 * lid


def test_a_photos_lowered_lid_carries_its_eyeliner_without_stretching_it(london_135,
                                                                          monkeypatch):
    """A one-photo target's upper lids lowered most of the way (a look down, a blink): the
    eyeliner along them comes down with them as it was (LID_MARGIN), the grey above each of
    the lid's points as in the photo. Warped with the mesh alone (the lid's skin stretched from
    the lid to the brow) the liner's soft upper edge was drawn out into a grey band: a smear
    above a second dark line."""
    from aamclone.render import _texture

    photo, target = london_135
    points = target.portrait[1]
    shape = target.shape_model.mean.copy()
    for upper, lower in LID_PAIRS:
        shape[upper, 1] += 0.6 * (shape[lower, 1] - shape[upper, 1])
    lam = np.zeros(target.appearance_model.n_params)

    def above_the_lids(image, at) -> np.ndarray:
        """The grey above each upper lid point (37, 38, 43, 44), 0.3 eye widths up."""
        grey = image.astype(float).mean(axis=2)
        reach = np.arange(int(0.3 * np.hypot(*(points[39] - points[36]))))
        return np.array([grey[np.round(at[k, 1] - reach).astype(int),
                              int(round(at[k, 0])) - 1:int(round(at[k, 0])) + 2].mean(axis=1)
                         for k in (37, 38, 43, 44)])

    def from_the_photo() -> float:
        scene = TargetScene.from_image(target, photo, points)
        clone = above_the_lids(scene.render(shape, lam), apply_transform(scene.pose, shape))
        return float(np.abs(clone - above_the_lids(photo, points)).mean())

    carried = from_the_photo()
    monkeypatch.setattr(_texture, "_slide_upper_lid", lambda *args: None)
    stretched = from_the_photo()
    print(f"above the lids, against the photo: carried {carried:.1f} grey levels, stretched "
          f"{stretched:.1f}")
    assert carried < 8.0 and stretched > 2 * carried


def test_a_shut_eye_is_drawn_from_its_exemplar_over_the_bases_lids(target, monkeypatch):
    """The clone's eyes shut further than any exemplar's: just above and below the shut lids
    the eye region still draws the exemplar it chose (its lids' skin, EYE_MASK_REACH). Grown
    about the shut eye's thin outline alone, the region left there the base's open lids and
    lashes stretched shut (lp_d6's mascara a fuzzy band over her shut eyes)."""
    from aamclone.landmarks import eye_openings
    from aamclone.render import _texture

    image, points = target.portrait
    ex = target.exemplars
    lam = np.zeros(target.appearance_model.n_params)
    shape = ex.shapes[int(np.argmin([eye_openings(s).mean() for s in ex.shapes]))].copy()
    for upper, lower in LID_PAIRS:
        middle = (shape[upper, 1] + shape[lower, 1]) / 2
        shape[upper, 1], shape[lower, 1] = middle - 0.2, middle + 0.2

    def render(reach: float) -> tuple[np.ndarray, np.ndarray]:
        monkeypatch.setattr(_texture, "EYE_MASK_REACH", reach)
        scene = TargetScene.from_image(target, image, points)
        scene.texture.reset()
        return scene.render(shape, lam).astype(float), apply_transform(scene.pose, shape)

    def beside_the_lids(out, face) -> np.ndarray:
        """The pixels 0.05-0.2 eye widths above and below each eye's two middle lid points."""
        width = np.hypot(*(face[39] - face[36]))
        offsets = np.arange(round(0.05 * width), round(0.2 * width) + 1)
        return np.concatenate([
            out[np.round(face[k, 1] + sign * offsets).astype(int), int(round(face[k, 0]))]
            for k in (37, 38, 43, 44) for sign in (-1, 1)])

    wide, face = render(100.0)  # the exemplar well beyond the lids
    exemplar = beside_the_lids(wide, face)
    reached = np.abs(beside_the_lids(*render(_texture.EYE_MASK_REACH)) - exemplar).mean()
    outline_only = np.abs(beside_the_lids(*render(1.0)) - exemplar).mean()
    print(f"beside the shut lids, against the exemplar: {reached:.1f} grey levels, grown about "
          f"the shut outline alone {outline_only:.1f}")
    assert outline_only > 3.0 and reached < 0.3 * outline_only


def test_the_driving_mouth_is_drawn_into_the_inner_half_of_the_lips():
    rng = np.random.default_rng(3)
    face = rng.normal(size=(68, 2)) * 3 + 100
    face[48:60] = [(0, 0), (10, -8), (20, -12), (30, -10), (40, -12), (50, -8), (60, 0),
                   (50, 14), (40, 18), (30, 20), (20, 18), (10, 14)]
    face[60:68] = [(4, 0), (20, -4), (30, -4), (40, -4), (56, 0), (40, 6), (30, 6), (20, 6)]
    inner = driving_mouth_polygon(face, 0.0)
    outer = driving_mouth_polygon(face, 1.0)
    np.testing.assert_allclose(outer, face[48:60])
    # At 0 the polygon is the inner lips' (corners and middles at their points) ...
    np.testing.assert_allclose(inner[[0, 3, 6, 9]], face[[60, 62, 64, 66]])
    # ... and half way, half way between them, point for point.
    np.testing.assert_allclose(driving_mouth_polygon(face, 0.5), (inner + outer) / 2)
    assert 0 < LIP_REACH < 1


def test_face_ssim_is_one_for_equal_images_and_lower_for_a_shift(target):
    import cv2

    image, points = target.portrait
    grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    mask = np.zeros(grey.shape, np.uint8)
    cv2.fillConvexPoly(mask, cv2.convexHull(points.astype(np.int32)), 1)
    assert face_ssim(grey, grey, mask) == pytest.approx(1.0)
    shifted = np.roll(grey, 3, axis=1)
    assert face_ssim(grey, shifted, mask) < 0.9


def test_flicker_counts_only_what_smooth_motion_does_not_explain():
    from aamclone.evaluate import second_difference

    rng = np.random.default_rng(0)
    mask = np.zeros((40, 40), bool)
    mask[10:30, 10:30] = True
    base = rng.integers(0, 200, (40, 40)).astype(np.uint8)
    assert second_difference(base, base, base, mask) == 0.0
    # Brightening at a steady rate is smooth motion: no second difference.
    assert second_difference(base, base + 5, base + 10, mask) == 0.0
    # A frame that jumps back and forth flickers.
    assert second_difference(base, base + 6, base, mask) == 12.0


def test_self_reenactment_beats_a_still_photo(videos):
    res = self_reenactment(videos / "lp_d18.mp4", max_frames=90, every=6)
    print(res.as_dict())
    assert len(res.frames) >= 10 and res.no_face == 0
    assert res.ssim_next > res.ssim_clone > res.ssim_still
    assert res.as_dict()["one_person"] == 1.0  # its two halves are one person
    assert 0 < res.gap_closed < 1
    assert res.correlations["mouth_opening"] > 0.8
    assert 0.4 < res.sharpness_ratio < 1.5
    assert res.sheet.ndim == 3 and res.sheet.shape[0] > 3 * 200
    assert res.per_frame["ssim"].shape == (len(res.frames), 3)
    assert res.per_frame["gaze"].shape == (len(res.frames), 2)
    # Every evaluated frame but the first has both neighbours in the driving part; the clone
    # flickers about as much as real video (0.92 here), not several times as much or as little.
    assert res.per_frame["flicker"].shape == (len(res.frames), 2)
    assert np.isfinite(res.per_frame["flicker"][1:]).all()
    assert 0.5 < res.flicker_ratio < 5
    assert "flicker" in format_reenactment([res])
    assert np.isfinite(res.correlations["gaze"])
    # A feature the real frames hardly move is marked: its correlation is the landmarks' noise.
    assert res.spreads["mouth_opening"] > 0.02
    moving = dataclasses.replace(res, spreads={"mouth_opening": 0.1, "eye_opening": 0.1,
                                               "gaze": 0.1})
    assert "*" not in format_reenactment([moving])
    still = dataclasses.replace(res, spreads={"mouth_opening": 0.005, "eye_opening": 0.1,
                                              "gaze": 0.1})
    table = format_reenactment([still])
    assert table.splitlines()[1].count("*") == 1 and "hardly move" in table


def test_reenact_command(videos, tmp_path, capsys):
    out = tmp_path / "sheets"
    js = tmp_path / "r.json"
    code = main(["reenact", str(videos / "lp_d0.mp4"), "--max-frames", "40", "--every", "8",
                 "--sheets", str(out), "--json", str(js)])
    text = capsys.readouterr().out
    assert code == 0, text
    assert "SSIM clone" in text and "lp_d0" in text
    assert (out / "lp_d0_reenact.png").is_file()
    data = json.loads(js.read_text())
    assert data["results"][0]["name"] == "lp_d0"
    assert data["results"][0]["ssim_clone"] > data["results"][0]["ssim_still"]


def test_reenact_reports_a_missing_clip(tmp_path, capsys):
    code = main(["reenact", str(tmp_path / "nope.mp4")])
    captured = capsys.readouterr()
    assert code == 1
    assert "nope.mp4" in captured.out + captured.err
    assert "Traceback" not in captured.err


def test_a_mouth_a_little_wider_than_the_widest_exemplar_opens_onto_the_driving_mouth(
        clone_models, videos):
    """Stretched open by 0.05 IOD past the target's widest exemplar, a mouth is still near it in
    shape, but the stretched lips show no more teeth: its inside comes from the driving frame
    (lp_d19's broad smiles were rendered 0.11 IOD open for 0.18)."""
    target = clone_models["d0"][1]
    image, points = target.portrait
    scene = TargetScene.from_image(target, image, points)
    ex = target.exemplars
    k, wide = widest_opened(ex, 0.05)
    assert mouth_opening(wide) == pytest.approx(mouth_opening(ex.shapes[k]) + 0.05, abs=0.01)
    source = open_driving_mouth(videos)
    lam = np.zeros(target.appearance_model.n_params)
    for _ in range(5):
        scene.render(wide, lam, source=source)
    # The shape alone would not ask for it: the nearest mouth is within SOURCE_MOUTH's start.
    from aamclone.render import SOURCE_MOUTH

    mouth = scene.texture.regions[0]
    assert mouth.name == "mouth"
    assert scene.texture.shape_distances(0, wide).min() ** 0.5 < SOURCE_MOUTH[0]
    print(f"driving mouth's weight {scene.texture.source_mouth_weight:.2f}")
    assert scene.texture.source_mouth_weight > 0.9
    # ... and an exemplar's own opening keeps the target's mouth.
    scene.texture.reset()
    for _ in range(5):
        scene.render(ex.shapes[k], lam, source=source)
    assert scene.texture.source_mouth_weight < 0.02


def test_eyes_change_exemplar_at_once_and_the_mouth_cross_fades(target):
    """Two eyes cross-faded show two irises (lp_d10's self-reenactment was mid-fade in a third
    of its frames): an eye region's weights are one exemplar's in every frame."""
    from aamclone.landmarks import eye_opening

    image, points = target.portrait
    scene = TargetScene.from_image(target, image, points)
    ex = target.exemplars
    lam = np.zeros(target.appearance_model.n_params)
    regions = {r.name: r for r in scene.texture.regions}

    def run(feature):
        # From the exemplar where the feature is most closed to the one where it is most open.
        values = [feature(s) for s in ex.shapes]
        scene.texture.reset()
        seen = {name: [] for name in regions}
        for shape in [ex.shapes[int(np.argmin(values))]] * 4 + [
                ex.shapes[int(np.argmax(values))]] * 4:
            scene.render(shape, lam)
            for name, r in regions.items():
                seen[name].append((r.winner, float(r.weights.max())))
        return seen

    eyes, mouth = run(eye_opening), run(mouth_opening)
    for name, seen in (("right_eye", eyes), ("left_eye", eyes), ("mouth", mouth)):
        assert seen[name][3][0] != seen[name][-1][0], f"{name} did not change exemplar"
    for name in ("right_eye", "left_eye"):
        assert all(top == 1.0 for _, top in eyes[name]), eyes[name]
    assert min(top for _, top in mouth["mouth"][4:]) < 0.9  # a cross-fade


def test_both_eyes_come_from_one_exemplar(target):
    """Gaze and lids move together: with each eye nearest a different exemplar, both still come
    from one (chosen apart, one eye looked ahead while the other looked aside)."""
    from aamclone.landmarks import eye_opening

    image, points = target.portrait
    scene = TargetScene.from_image(target, image, points)
    ex = target.exemplars
    openings = [eye_opening(s) for s in ex.shapes]
    a, b = int(np.argmin(openings)), int(np.argmax(openings))
    mixed = ex.shapes[a].copy()  # the right eye of the most closed, the left of the most open
    left = np.arange(42, 48)
    mixed[left] = ex.shapes[b][left] - ex.shapes[b][left].mean(axis=0) + mixed[left].mean(axis=0)
    texture = scene.texture
    k = {r.name: i for i, r in enumerate(texture.regions)}
    apart = [int(np.argmin(texture.shape_distances(k[eye], mixed)))
             for eye in ("right_eye", "left_eye")]
    assert apart[0] != apart[1]  # each eye alone is nearest a different candidate
    lam = np.zeros(target.appearance_model.n_params)
    for _ in range(3):
        scene.render(mixed, lam)
        right, left_eye = (texture.regions[k[e]] for e in ("right_eye", "left_eye"))
        assert right.winner == left_eye.winner
        np.testing.assert_array_equal(right.weights, left_eye.weights)


def test_the_clones_eyes_look_where_the_driving_eyes_look(target, videos):
    """Landmarks do not show gaze: the eyes are chosen by the driving face's irises too, and a
    base chosen for them is drawn from its own pixels (the appearance model's change would move
    its iris as a ghost). lp_d10 looks left in frame 300 and right in 264 (irises -0.23 and
    +0.23 eye widths); her clone at one and the same neutral shape follows each."""
    from aamclone.landmarks import gaze
    from aamclone.video import read_frames

    lm = get_landmarker("dlib")
    image, points = target.portrait
    scene = TargetScene.from_image(target, image, points)
    shape = own_shape(target, points)
    lam = np.zeros(target.appearance_model.n_params)
    looks = {}
    for frame in read_frames(videos / "lp_d10.mp4", [264, 300]):
        driving = lm(frame.image).points
        scene.texture.reset()
        clone = scene.render(shape, lam, source=DrivingFrame(frame.image, driving))
        looks[frame.index] = (gaze(frame.image, driving)[0], gaze(clone, lm(clone).points)[0])
    # Measured: 0.23 and -0.17 (with her neutral portrait, one training frame of the 12
    # differs; the old portrait's set gave both within 0.06). The base looks ahead (0.00).
    for i, (driver, clone) in looks.items():
        assert clone == pytest.approx(driver, abs=0.08), (i, looks)
    assert looks[264][1] - looks[300][1] > 0.3, looks


def test_the_face_can_come_from_the_nearest_sharp_real_frame(target):
    """With base_choice (one person), the face is drawn from the target's real frame whose
    whole shape is nearest the clone's, cross-faded over a few frames; a soft frame never
    takes part. Without it, the portrait."""
    import cv2

    from aamclone.model import Exemplars
    from aamclone.render import RealTexture

    image, points = target.portrait
    scene = TargetScene.from_image(target, image, points)
    tex = scene.texture
    ex = target.exemplars
    lam = np.zeros(target.appearance_model.n_params)
    # Of the sharp exemplars, the one whose shape is farthest from the portrait's.
    portrait = own_shape(target, points)
    far = [(np.abs(ex.shapes[e] - portrait).max(), c) for c, e in enumerate(tex.base_exemplars)
           if e >= 0 and tex.base_sharp[c]]
    c = max(far)[1]
    shape = ex.shapes[tex.base_exemplars[c]]
    assert not tex.base_choice
    scene.render(shape, lam)
    assert tex.choose_base(shape)[0].tolist() == [0] and tex.base_weights is None
    tex.base_choice = True
    scene.render(portrait, lam)  # the portrait's own shape: the portrait
    assert tex.base_weights[0] == 1.0
    seen = []
    # That frame's own appearance, so that no appearance change is added to its pixels.
    own = target.appearance_model.project(tex.base_faces[c])
    for _ in range(8):
        out = scene.render(shape, own)
        seen.append(tex.base_weights.copy())
    assert seen[0][0] > 0 and seen[0][c] > 0  # a cross-fade from the portrait ...
    assert seen[-1][c] == 1.0  # ... to the frame of the clone's shape
    # The face drawn is that frame's, not the portrait's (both laid on the reference frame).
    drawn = target.sample(out, apply_transform(scene.pose, shape))
    d_chosen = np.abs(drawn - tex.base_faces[c]).mean()
    d_portrait = np.abs(drawn - tex.base_faces[0]).mean()
    print(f"drawn face against its frame {d_chosen:.2f}, against the portrait {d_portrait:.2f}")
    assert d_chosen < 0.8 * d_portrait
    tex.reset()
    assert tex.base_weights is None
    # A soft copy of that frame never becomes the base, however near its shape.
    soft = ex.images.copy()
    soft[tex.base_exemplars[c]] = cv2.GaussianBlur(soft[tex.base_exemplars[c]], (0, 0), 2.5)
    blurred = RealTexture(target.frame, Exemplars(soft, ex.points, ex.shapes), image, points)
    np.testing.assert_array_equal(blurred.base_exemplars, tex.base_exemplars)
    assert not blurred.base_sharp[c] and blurred.base_sharp.sum() == tex.base_sharp.sum() - 1
    blurred.base_choice = True
    for _ in range(6):
        assert c not in blurred.choose_base(shape)[0].tolist()


def test_mouth_gain_keeps_the_targets_light_colour():
    """The driving mouth takes the target's brightness and its light's colour: pale lips in white
    light onto brown lips in orange light darken it and warm it (red kept over blue), instead
    of the grey that holding each channel on its own gave; alike lips change nothing."""
    light, tint = mouth_gain([96, 45, 30], [139, 81, 79])  # lp_d3's lips, lp_d6's
    assert 0.55 < light < 0.65
    assert tint[0] > 1.1 > tint[1] > tint[2] >= 0.75  # warmer: red up, blue down (held)
    light, tint = mouth_gain([130, 80, 80], [130, 80, 80])
    assert light == pytest.approx(1.0) and np.allclose(tint, 1.0)
    light, tint = mouth_gain([250, 250, 250], [20, 20, 20])  # held to MOUTH_LIGHT
    assert light == pytest.approx(1.6) and np.allclose(tint, 1.0)



def test_the_driving_lips_take_the_clones_lip_colour():
    """The inner half of the lips drawn from the driving frame becomes the clone's lips'
    colour, however far apart the two are (lp_d3's orange lips in orange light onto London
    128_03's pink ones) and however bright the lips are against a shut mouth's dark inside:
    they are not its teeth. A bright pixel paler than the lips (a tooth) keeps its colour,
    inside or in the lips' band (a grimace's teeth between lips hardly parted); one as
    saturated as the lips takes their tint."""
    from aamclone.render._texture import LIPS_LIGHT, LIPS_TINT, _blend_faded, _saturation

    clone_lips, source_lips = np.array([147.0, 95, 103]), np.array([101.0, 47, 35])
    tooth = np.array([200.0, 180, 150])
    light, tint = mouth_gain(clone_lips, source_lips, LIPS_LIGHT, LIPS_TINT)
    tri = np.zeros((6, 8), np.int32)
    alpha = np.full((6, 8), 255, np.uint8)
    dark_inside = (0.1, 0.2)  # the greys of a shut mouth's inside: lips and teeth are brighter

    def drawn(colour, inside):
        patch = np.tile(colour.astype(np.uint8), (6, 8, 1))
        dst = np.zeros_like(patch)
        _blend_faded(dst, patch, alpha, tri, light, tint, 1.0, dark_inside,
                     np.full((6, 8), inside, np.uint8), 1.0, tint, _saturation(source_lips),
                     False)
        return dst[0, 0].astype(float)

    # The lips: the clone's colour, within the fade of the light towards white.
    grey = source_lips.mean() / 255
    want = clone_lips * (1 + (light - 1) * (1 - grey)) / light
    assert np.abs(drawn(source_lips, 0) - want).max() < 6.0
    assert drawn(source_lips, 0)[2] > 1.8 * source_lips[2]  # no longer orange
    # Inside: a tooth keeps its colour, a lip's colour takes the tint however bright; in the
    # lips' band a tooth is the inside's too.
    assert np.abs(drawn(tooth, 255) - tooth).max() <= 1
    assert np.abs(drawn(tooth, 0) - tooth).max() <= 1
    assert np.abs(drawn(source_lips, 255) - source_lips * tint).max() <= 1


def test_a_mouth_of_teeth_keeps_the_colour_of_its_teeth_below_its_median_grey():
    """A grimace shows a mouth of teeth (lp_d3's, cream in her orange light): the teeth are the
    brighter half of the mouth, its dark gaps the rest, so a tooth a little brighter than the
    mouth's median keeps its colour under the inside's tint (from the median up, half of such a
    mouth's teeth took the tint of the lips' colours and turned mint green)."""
    from aamclone.render._texture import _blend_faded, _saturation, _teeth_greys

    rng = np.random.default_rng(3)
    cream = np.array([200.0, 180.0, 150.0])
    # 70% teeth (cream at 45-100% brightness), 30% dark gaps.
    scale = np.where(rng.random((20, 20)) < 0.7, rng.uniform(0.45, 1.0, (20, 20)),
                     rng.uniform(0.05, 0.2, (20, 20)))
    patch = (cream * scale[..., None]).astype(np.uint8)
    inner = np.full((20, 20), 255, np.uint8)
    lo, hi = _teeth_greys(patch, inner)
    grey = patch.astype(float).mean(axis=2) / 255
    assert lo < np.median(grey) <= hi + 1e-9
    # The tooth just above the median, tinted as the inside of lp_d3's mouth onto a pink one.
    tooth = np.tile(cream * (np.median(grey) * 255 / cream.mean() + 0.02), (4, 4, 1))
    tooth = tooth.astype(np.uint8)
    tint = np.array([0.76, 1.16, 1.33])
    dst = np.zeros_like(tooth)
    _blend_faded(dst, tooth, np.full((4, 4), 255, np.uint8), np.zeros((4, 4), np.int32), 1.0,
                 tint, 1.0, (lo, hi), np.full((4, 4), 255, np.uint8), 1.0, tint,
                 _saturation(np.array([101.0, 47, 35])), False)
    assert np.abs(dst[0, 0].astype(float) - tooth[0, 0]).max() <= 2, (dst[0, 0], tooth[0, 0])


def test_teeth_take_the_whites_tint_to_white_and_not_past_it():
    """Where both faces' whites are known (WHITES_OVER_LIPS), the inside's tint is the whites' and
    teeth take it too: cream-orange teeth in orange light onto neutral whites come out paler
    and less orange (cap13_edit2's were yellow-green on vr1 with the lips' tint); a tint past
    neutral (a cold photo's whites) takes warm teeth to a grey-white, not to mint or lavender;
    the lips' band keeps the lips' tint."""
    from aamclone.render._texture import _blend_faded

    def drawn(colour, tint_in, inside=255, teeth=True):
        patch = np.tile(np.array(colour, np.uint8), (4, 4, 1))
        dst = np.zeros_like(patch)
        _blend_faded(dst, patch, np.full((4, 4), 255, np.uint8), np.zeros((4, 4), np.int32),
                     1.0, np.array([0.8, 1.1, 1.2]), 1.0, (0.2, 0.3),
                     np.full((4, 4), inside, np.uint8), 1.0, np.array(tint_in), 0.6, teeth)
        return dst[0, 0].astype(float)

    orange_tooth = (190, 140, 110)
    warm = drawn(orange_tooth, (0.85, 1.05, 1.2))
    assert warm[0] > warm[1] > warm[2]  # still a warm white
    assert warm[0] / warm[2] < 0.8 * orange_tooth[0] / orange_tooth[2]  # less orange
    cold = drawn(orange_tooth, (0.75, 1.33, 1.33))  # would be (142, 186, 146): mint
    assert cold[1] <= cold[0] + 1 and cold[2] <= cold[1] + 1
    # A video's dark mouth bluer than green (vr2's shadows) is no bluer than green, nor
    # greener than red, in the whites' tint: not lavender on a warm face.
    for dark in ((40, 25, 28), (30, 34, 30)):
        r, g, b = drawn(dark, (0.9, 1.06, 1.1))
        assert b <= g + 0.5 and g <= r + 0.5
    assert np.abs(drawn((120, 60, 50), (0.75, 1.33, 1.33), inside=0)
                  - np.array([120, 60, 50]) * (0.8, 1.1, 1.2)).max() <= 1  # a lip in the band


def test_the_driving_mouth_is_sharpened_as_far_as_its_lips_are_softer():
    """A driving mouth softer than the clone's lips is sharpened towards them (their
    Laplacians' spread), at most by MOUTH_SHARPEN's gain; one as sharp, or sharper, is left."""
    import cv2

    from aamclone.render._texture import MOUTH_SHARPEN, _sharpen_to

    rng = np.random.default_rng(0)
    sharp = np.clip(rng.normal(128, 30, (40, 60, 3)), 0, 255).astype(np.uint8)
    sharp = cv2.GaussianBlur(sharp, (0, 0), 0.7)
    lips = np.zeros((40, 60), bool)
    lips[5:35, 5:55] = True

    def spread(image):
        return cv2.Laplacian(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY), cv2.CV_32F)[lips].std()

    soft = cv2.GaussianBlur(sharp, (0, 0), 0.8)
    patch = soft.copy()
    _sharpen_to(patch, sharp, lips)
    print(f"Laplacian spread: lips {spread(sharp):.1f}, driving mouth {spread(soft):.1f} -> "
          f"{spread(patch):.1f}")
    assert spread(soft) < spread(patch) <= 1.05 * spread(sharp) + 1.0
    assert spread(patch) <= (1.0 + MOUTH_SHARPEN[1]) * 1.3 * spread(soft)
    for same in (sharp.copy(), cv2.GaussianBlur(sharp, (0, 0), 0.3)):
        kept = same.copy()
        _sharpen_to(kept, soft, lips)  # the clone's lips the softer
        np.testing.assert_array_equal(kept, same)


def test_exemplar_choice_keeps_its_winner_until_another_is_nearer_by_the_margin():
    """The choice alone, on synthetic candidates (no drawing): the nearest shape wins, and
    stays the winner until another candidate is nearer by SWITCH_MARGIN."""
    rng = np.random.default_rng(0)
    shapes = rng.normal(size=(4, 6, 2))  # the base and three exemplars, six points each
    cand = (shapes - shapes.mean(axis=1, keepdims=True)).reshape(4, -1)
    # An eye alone: chosen at once, no cross-fade (REGION_SMOOTHING).
    choice = ExemplarChoice([RegionCandidates("right_eye", np.arange(6), cand)], unit=1.0)
    d2 = choice.distances(0, shapes[2] + 5.0, None)  # exemplar 1's shape, moved
    assert d2.argmin() == 2 and d2[2] < 1e-18

    def chosen(d):
        idx, wts, base = choice.choose(0, [np.asarray(d, dtype=float)])
        assert wts.tolist() == [1.0] and base == 0.0
        return idx.tolist()

    m = SWITCH_MARGIN
    assert chosen(d2) == [1]
    assert chosen([9.0, 1.0 - m + 0.1, 1.0, 9.0]) == [1]  # another nearer, not by the margin
    assert chosen([9.0, 9.0, 1.0, 1.0 - m - 0.1]) == [2]  # nearer by more: a switch
    assert chosen([9.0, 9.0, 0.5, 1.0]) == [2]
    choice.reset()
    assert chosen([9.0, 9.0, 0.5, 1.0]) == [1]


def test_a_photos_detail_keeps_the_drivers_creases_and_not_her_light(clone_models, london_137,
                                                                      monkeypatch):
    """A one-photo target's detail is the driver's modes, which carry her light as much as her
    face (lp_d3's sneer, her cheek lifted into her lamp, drew a pale patch on London 135_03's
    cheek). Away from the eyes and the mouth the photo's detail loses its broad part
    (PHOTO_DETAIL_SHADING) and keeps its fine part (creases). Measured on the scene's detail
    modes (London 137_03 under lp_d18) over the cheeks: each mode's blur over 0.15 IODs (a patch
    of light), and what is left of it less its blur over 0.03 (the creases), with and without."""
    import cv2

    from aamclone.clone import Mapping
    from aamclone.landmarks import interocular_distance
    from aamclone.render import _composite

    driver = clone_models["d18"][1]
    photo, target = london_137
    mapping = Mapping.between(driver, target)
    frame = target.frame
    fp = frame.points
    iod = interocular_distance(fp)
    cheeks = np.zeros(frame.shape, np.uint8)
    for eye, corner in ((36, 48), (45, 54)):  # below each eye, beside the mouth
        centre = 0.5 * (fp[eye] + fp[corner])
        cv2.circle(cheeks, tuple(np.round(centre).astype(int)), int(0.12 * iod), 1, -1)
    cheeks = cheeks.astype(bool) & frame.mask

    def measured() -> tuple[np.ndarray, np.ndarray]:
        scene = TargetScene.from_image(target, photo, target.portrait[1],
                                       appearance_model=mapping.appearance_model)
        comps = scene._detail_components.astype(np.float64).reshape(
            len(scene._detail_components), *frame.shape, 3).mean(axis=3)
        fine = np.array([c - cv2.GaussianBlur(c, (0, 0), 0.03 * iod) for c in comps])
        broad = np.array([cv2.GaussianBlur(c, (0, 0), 0.15 * iod) for c in comps])
        return np.abs(broad[:, cheeks]).mean(axis=1), np.abs(fine[:, cheeks]).mean(axis=1)

    light, creases = measured()
    monkeypatch.setattr(_composite, "_without_shading", lambda comps, frame, c: comps)
    light_before, creases_before = measured()
    print(f"over the cheeks, the modes' light {light.mean():.3f} against {light_before.mean():.3f}"
          f" before; their creases {creases.mean():.3f} against {creases_before.mean():.3f}")
    assert light.mean() < 0.3 * light_before.mean()
    np.testing.assert_allclose(creases.mean(), creases_before.mean(), rtol=0.15)


def test_teeth_stand_in_for_whites_the_driver_has_none_of():
    """Where the driving face has no whites to go by (lp_d3's deep-set eyes in her orange
    lamplight), its teeth's colour stands in (TEETH_AS_WHITES): the inside's bright pixels paler
    than its lips, their red over its share; a mouth of tongue and darkness has no teeth."""
    from aamclone.render._texture import TEETH_AS_WHITES, _saturation, _teeth_colour

    inner = np.full((20, 30), 255, np.uint8)
    patch = np.empty((20, 30, 3), np.uint8)
    patch[:] = (40, 20, 15)  # the dark inside
    patch[:8] = (121, 79, 58)  # her teeth
    patch[8:12] = (150, 60, 60)  # a tongue as saturated as lips
    lips_sat = _saturation(np.array([104.0, 50.0, 34.0]))  # her lips
    np.testing.assert_allclose(_teeth_colour(patch, inner, lips_sat),
                               np.array([121, 79, 58]) / TEETH_AS_WHITES[3], atol=0.5)
    tongue = patch.copy()
    tongue[:8] = (150, 60, 60)
    assert _teeth_colour(tongue, inner, lips_sat) is None
    few = patch.copy()
    few[1:8] = (40, 20, 15)  # a row of teeth, 30 pixels of 600: under a tenth of the inside
    assert _teeth_colour(few, inner, lips_sat) is None


def test_whites_as_coloured_as_skin_give_way_to_the_teeth():
    """The driving face's white is its eyes' whites as far as they are no more saturated than
    its teeth (WHITES_OR_TEETH): vr2's small eyes in a dim studio read as his skin (74, 53, 50),
    his teeth as white (80, 75, 73 as _teeth_colour gives them), and by his whites the tint onto
    lp_d19's whites (118, 103, 94) took the red out of his tongue (a grey tongue)."""
    from aamclone.render._texture import mouth_gain, white_reference

    lips = np.array([91.0, 56.0, 56.0])
    skin_whites, teeth = np.array([74.0, 53.0, 50.0]), np.array([80.0, 75.0, 73.0])
    np.testing.assert_allclose(white_reference(skin_whites, teeth, lips), teeth)
    target_whites = np.array([118.0, 103.0, 94.0])
    by_whites = mouth_gain(target_whites, skin_whites)[1]
    by_teeth = mouth_gain(target_whites, white_reference(skin_whites, teeth, lips))[1]
    print(f"tint by the whites {by_whites.round(2)}, by the reference {by_teeth.round(2)}")
    assert by_whites[0] / by_whites[1] < 0.85 and by_teeth[0] / by_teeth[1] > 1.0
    # Whites as pale as the teeth (lp_d6's) stay nearly the whites; without teeth, the whites.
    whites, teeth = np.array([176.0, 158.0, 158.0]), np.array([165.0, 152.0, 149.0])
    found = white_reference(whites, teeth, np.array([138.0, 78.0, 74.0]))
    np.testing.assert_allclose(found, whites, atol=0.15 * np.abs(teeth - whites).max())
    np.testing.assert_array_equal(white_reference(whites, None, lips), whites)
    # No whites, or whites darker than the lips allow (WHITES_OVER_LIPS): the teeth.
    np.testing.assert_array_equal(white_reference(None, teeth, lips), teeth)
    dark = np.array([40.0, 28.0, 25.0])
    np.testing.assert_array_equal(white_reference(dark, teeth, lips), teeth)
    assert white_reference(None, None, lips) is None


def test_between_two_people_the_teeth_stand_in_for_whites_coloured_as_skin(videos, london_137):
    """The driver's eyes' whites tinted as the skin about them (as vr2's small eyes read in a
    dim studio): between two people the inside of the clone's mouth keeps the red it has by
    the driver's real whites, its teeth standing in (WHITES_OR_TEETH); for the driver's own
    person (base_choice) the whites are the light's colour as they are, and take the red out
    of the inside. Measured (red over green inside): by the real whites 1.55; by whites as
    skin, two people 1.62, one person 1.12."""
    import cv2

    photo, target = london_137
    source = open_driving_mouth(videos)
    shape = target.shape_model.mean.copy()
    own = own_shape(target, source.points)
    shape[48:68] = own[48:68] - own[48:68].mean(axis=0) + shape[48:68].mean(axis=0)
    lam = np.zeros(target.appearance_model.n_params)
    skin = source.image.copy()
    for eye in (source.points[36:42], source.points[42:48]):
        mask = np.zeros(skin.shape[:2], np.uint8)
        cv2.fillPoly(mask, [np.round(eye).astype(np.int32)], 1)
        skin[mask > 0] = np.clip(skin[mask > 0] * (1.2, 0.9, 0.85), 0, 255).astype(np.uint8)
    tinted = DrivingFrame(skin, source.points, irises=source.irises,
                          rest_irises=source.rest_irises)
    scene = TargetScene.from_image(target, photo, target.portrait[1])
    face = apply_transform(scene.pose, shape)
    inner = np.zeros(photo.shape[:2], np.uint8)
    cv2.fillPoly(inner, [np.round(face[60:68]).astype(np.int32)], 1)
    core = cv2.erode(inner, np.ones((7, 7), np.uint8)) > 0

    def red_over_green(driving, one_person):
        scene.texture.reset()
        scene.texture.base_choice = one_person
        for _ in range(4):
            out = scene.render(shape, lam, source=driving).astype(float)
        return out[core, 0].mean() / out[core, 1].mean()

    real, two, one = (red_over_green(source, False), red_over_green(tinted, False),
                      red_over_green(tinted, True))
    print(f"inside red over green: by the real whites {real:.3f}; whites as skin, two people "
          f"{two:.3f}, one person {one:.3f}")
    assert abs(two - real) < 0.5 * abs(one - real)
    assert one < two


def test_between_two_people_the_targets_whites_coloured_as_skin_do_not_tint_the_teeth(
        videos, london_137):
    """The target's eyes' whites tinted as the skin about them (as lp_d20's half-shut eyes
    read in warm shade, saturation 0.44): between two people the driver's teeth are not tinted
    by them (WHITES_MOST_SATURATED: the lips' match, faded out on teeth), and stay as white as
    by the photo's real whites; matched to those whites (one person, base_choice), they are
    tinted orange."""
    import cv2

    from aamclone.render._texture import _saturation, eye_whites

    photo, target = london_137
    source = open_driving_mouth(videos)
    shape = target.shape_model.mean.copy()
    own = own_shape(target, source.points)
    shape[48:68] = own[48:68] - own[48:68].mean(axis=0) + shape[48:68].mean(axis=0)
    lam = np.zeros(target.appearance_model.n_params)
    points = target.portrait[1]
    skin = photo.copy()
    for eye in (points[36:42], points[42:48]):
        mask = np.zeros(skin.shape[:2], np.uint8)
        cv2.fillPoly(mask, [np.round(eye).astype(np.int32)], 1)
        skin[mask > 0] = np.clip(skin[mask > 0] * (1.25, 0.8, 0.7), 0, 255).astype(np.uint8)
    assert _saturation(eye_whites(photo, points)) < 0.3 < 0.4 < _saturation(
        eye_whites(skin, points))

    def teeth_blue_over_red(image, one_person):
        scene = TargetScene.from_image(target, image, points)
        scene.texture.base_choice = one_person
        face = apply_transform(scene.pose, shape)
        inner = np.zeros(image.shape[:2], np.uint8)
        cv2.fillPoly(inner, [np.round(face[60:68]).astype(np.int32)], 1)
        for _ in range(4):
            out = scene.render(shape, lam, source=source).astype(float)
        inside = out[inner > 0]
        grey = inside.mean(axis=1)
        teeth = inside[grey >= np.percentile(grey, 80)]
        return teeth[:, 2].mean() / teeth[:, 0].mean()

    real, two, one = (teeth_blue_over_red(photo, False), teeth_blue_over_red(skin, False),
                      teeth_blue_over_red(skin, True))
    print(f"teeth blue over red: by the real whites {real:.3f}; whites as skin, two people "
          f"{two:.3f}, one person {one:.3f}")
    assert one < two
    assert abs(two - real) < 0.5 * abs(one - real)
