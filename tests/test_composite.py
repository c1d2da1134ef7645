"""Compositing a rendered face into a full frame of the target (render/_composite, _blend).

Real data: a model of lp_d10 (512x512) from 14 frames with dlib landmarks (pseudo-labels, not
ground truth); the target's own open-mouth expression is rendered into its closed-mouth frame.
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from aamclone.clone import HeadMotion, Mapping
from aamclone.landmarks import (
    DlibLandmarker,
    ibug68_reference,
    mouth_opening,
)
from aamclone.model import apply_transform, build_aam
from aamclone.render import TargetScene, alpha_blend, feather_mask
from conftest import clip_frames

VIDEOS = Path(__file__).resolve().parents[2] / "shared" / "data" / "videos"

PNG = Path("/tmp/aamclone_composite.png")


def hull_mask(points: np.ndarray, shape, grow: int = 0) -> np.ndarray:
    mask = np.zeros(shape[:2], dtype=np.uint8)
    cv2.fillConvexPoly(mask, cv2.convexHull(points.astype(np.float32)).astype(np.int32), 255)
    if grow > 0:
        mask = cv2.dilate(mask, np.ones((2 * grow + 1,) * 2, np.uint8))
    return mask > 0


def gradient(image: np.ndarray) -> np.ndarray:
    grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32)
    return np.hypot(cv2.Sobel(grey, cv2.CV_32F, 1, 0), cv2.Sobel(grey, cv2.CV_32F, 0, 1))


@pytest.fixture(scope="module")
def setup():
    lm = DlibLandmarker()
    frames = clip_frames("lp_d10", np.linspace(0, 447, 14).round())
    found = [(f, lm(f)) for f in frames]
    images = [f for f, p in found if p is not None]
    points = [p.points for f, p in found if p is not None]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        aam = build_aam(images, points, triangles=ibug68_reference()["triangles"],
                        scheme="ibug68", info={"landmarker": "dlib"})
    openings = [mouth_opening(p) for p in points]
    closed, wide = int(np.argmin(openings)), int(np.argmax(openings))
    scene = TargetScene.from_image(aam, images[closed], points[closed])
    expr = aam.project(images[wide], points[wide])  # the target's own open mouth
    return {"lm": lm, "aam": aam, "scene": scene, "images": images, "points": points,
            "closed": closed, "wide": wide, "expr": expr}


def test_composite_size_face_changed_background_still(setup):
    scene, expr, aam = setup["scene"], setup["expr"], setup["aam"]
    real = scene.image
    shape = aam.shape_model.instance(expr.p)
    out = scene.render(shape, expr.lam)
    assert out.shape == real.shape and out.dtype == np.uint8
    face = hull_mask(setup["points"][setup["closed"]], real.shape)
    diff = np.abs(out.astype(np.int16) - real).max(axis=2)
    assert diff[face].mean() > 10  # the face changed (the mouth opened)
    # The far background (the top corners, away from the head) stays still.
    for corner in (diff[:48, :48], diff[:48, -48:]):
        assert corner.mean() < 0.5
    # The mouth opening moves the chin (and the neck below it) down.
    pts = setup["points"][setup["closed"]]
    chin = pts[8].round().astype(int)
    below = (slice(chin[1] + 5, min(chin[1] + 40, real.shape[0])),
             slice(chin[0] - 30, chin[0] + 30))
    assert diff[below].mean() > 3
    # Pixels that the warp does not move are bit-identical: the top rows above the hair.
    assert np.array_equal(out[:3], real[:3])


def test_reconstruction_matches_the_real_frame(setup):
    scene = setup["scene"]
    real = scene.image
    rec = scene.reconstruct()
    face = hull_mask(setup["points"][setup["closed"]], real.shape)
    diff = np.abs(rec.astype(np.int16) - real).mean(axis=2)
    assert diff[face].mean() < 8  # the AAM reconstruction of a training frame is close
    assert diff[~hull_mask(setup["points"][setup["closed"]], real.shape, grow=30)].mean() < 1.0


def test_no_visible_seam(setup):
    scene, expr, aam = setup["scene"], setup["expr"], setup["aam"]
    real = scene.image
    shape = aam.shape_model.instance(expr.p)
    soft = scene.render(shape, expr.lam)
    hard_scene = TargetScene.from_image(aam, real, setup["points"][setup["closed"]],
                                        feather=0.0, colour_match=False, renderer="aam")
    hard = hard_scene.render(shape, expr.lam)
    # The border of the pasted face: a 2 px band around the outline of its mesh; compared with
    # the same band around the real face's outline in the real frame (the jaw line is a real
    # edge, so the real frame's gradient there is the level to match).
    def band(points):
        inside = hull_mask(points, real.shape).astype(np.uint8)
        k = np.ones((5, 5), np.uint8)
        return (cv2.dilate(inside, k) - cv2.erode(inside, k)) > 0

    new_band = band(apply_transform(scene.pose, shape))
    g_real = gradient(real)[band(setup["points"][setup["closed"]])].mean()
    g_soft = gradient(soft)[new_band].mean()
    g_hard = gradient(hard)[new_band].mean()
    print(f"seam gradient: real {g_real:.1f}, feathered {g_soft:.1f}, hard {g_hard:.1f}")
    assert g_soft < 1.3 * g_real
    assert g_soft < g_hard
    # Save for a look: real frame | composite | hard paste | reconstruction.
    grid = np.hstack([real, soft, hard, scene.reconstruct()])
    cv2.imwrite(str(PNG), grid[:, :, ::-1])
    assert PNG.is_file()


def test_grid_warp_matches_exact_warp(setup):
    scene, expr, aam = setup["scene"], setup["expr"], setup["aam"]
    # The paper's renderer: a smooth face, so that the difference is the background warp's.
    scene = TargetScene.from_image(aam, scene.image, setup["points"][setup["closed"]],
                                   renderer="aam", background="warp")
    exact = TargetScene.from_image(aam, scene.image, setup["points"][setup["closed"]],
                                   warp_step=1, renderer="aam", background="warp")
    shape = aam.shape_model.instance(expr.p)
    a = scene.render(shape, expr.lam).astype(np.int16)
    b = exact.render(shape, expr.lam).astype(np.int16)
    d = np.abs(a - b).max(axis=2)
    assert d.mean() < 0.5 and np.mean(d > 8) < 0.01


def test_head_motion_moves_the_face(setup):
    scene, expr, aam, lm = setup["scene"], setup["expr"], setup["aam"], setup["lm"]
    shape = aam.shape_model.instance(expr.p)
    centre = aam.frame.points.mean(axis=0)
    motion = HeadMotion(centre, follow=0.5)
    ref = np.array([[1.0, 0, 100.0], [0, 1.0, 80.0]])
    motion.relative(ref)
    moved_src = ref.copy()
    moved_src[0, 2] += 20.0  # the source moves 20 frame px to the right
    pose = motion.target_pose(moved_src, scene.pose)
    a = lm(scene.render(shape, expr.lam))
    b = lm(scene.render(shape, expr.lam, pose=pose))
    shift = (b.points - a.points).mean(axis=0)
    expected = 0.5 * 20.0 * np.hypot(*scene.pose[:, 0])  # damped, in image px
    assert shift[0] == pytest.approx(expected, abs=3.0)
    assert abs(shift[1]) < 3.0


def _outer_areas(scene, moved):
    """Signed areas of the scene mesh's triangles that have a point beyond the face."""
    t = scene.mesh.triangles[(scene.mesh.triangles >= len(scene.points)).any(axis=1)]
    a, b, c = moved[t[:, 0]], moved[t[:, 1]], moved[t[:, 2]]
    return (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])


def test_the_frame_does_not_tear_when_the_head_moves_towards_its_border(setup):
    """A head pushed most of the way to the border of a tight frame would fold the triangles
    between it and the border (the hair beside it torn into streaks, as lp_d3's was): the head
    goes only as far as the frame can follow; a small motion is kept as it is."""
    scene, expr, aam = setup["scene"], setup["expr"], setup["aam"]
    shape = aam.shape_model.instance(expr.p)
    h, w = scene.size
    room = float(scene.points[:, 0].min())  # from the face to the frame's left border
    before = _outer_areas(scene, scene.mesh.points)
    for shift, kept in ((0.05 * room, True), (0.9 * room, False)):
        pose = scene.pose.copy()
        pose[0, 2] -= shift
        free = scene.tear_free_pose(shape, pose)
        assert np.array_equal(free, pose) == kept, shift
        moved = scene.extended_points(apply_transform(free, shape), free)
        assert np.all(_outer_areas(scene, moved) / before > 0.29), shift
        if not kept:
            # It still moves towards the border, as far as the frame allows.
            assert 0.1 * room < scene.pose[0, 2] - free[0, 2] < shift
            folded = scene.extended_points(apply_transform(pose, shape), pose)
            assert np.any(_outer_areas(scene, folded) / before < 0.3)  # as asked, it tore
    out = scene.render(shape, expr.lam, pose=pose)
    assert out.shape == (h, w, 3)


def test_the_hair_beside_the_temples_moves_with_the_side_of_a_turned_face(setup):
    """A turned face's outline shifts sideways against its brows: the frame's mesh has a point
    at each temple (beside the brow's end, at its height) that moves as the jaw's top point
    below it, so the hair there follows the side of the head instead of stepping out at the
    ear's height; the brows alone leave it where it is. It stays outside the brow's end and
    the jaw's top, however far they move out (a triangle between them folded: a notch in the
    hair beside the eye)."""
    from aamclone.render._composite import TEMPLE_GAP, TEMPLE_OUT

    scene = setup["scene"]
    n, p = len(scene.points), scene.points
    width = float(np.ptp(p[:, 0]))
    ring = slice(n + 16, n + 18)  # after the ring's 16 points (from_image's n_ring)
    temples = scene.mesh.points[ring]
    # At the brows' ends' heights (the face is upright here), beside them.
    np.testing.assert_allclose(temples[:, 1], p[[17, 26], 1], atol=0.05 * width)
    assert temples[0, 0] < p[17, 0] and temples[1, 0] > p[26, 0]
    assert np.all(np.abs(temples[:, 0] - p[[0, 16], 0]) < 0.05 * width)

    def moved_temples(face):
        return scene.extended_points(face, scene.pose)[ring].copy()

    still = moved_temples(p.copy())
    np.testing.assert_allclose(still, temples, atol=1e-9)
    turned = p.copy()
    turned[0:17, 0] += 0.03 * width  # the outline shifted sideways, the brows not
    shift = moved_temples(turned) - temples
    np.testing.assert_allclose(shift[:, 0], scene.ring_follow * 0.03 * width, rtol=1e-9)
    np.testing.assert_allclose(shift[:, 1], 0, atol=1e-9)
    raised = p.copy()
    raised[17:27, 1] -= 0.1 * width
    np.testing.assert_allclose(moved_temples(raised), temples, atol=1e-9)
    # Turned further, the jaw's top passes where the ring would put the temple: it keeps
    # outside the jaw's top (the left temple) ...
    far = p.copy()
    far[0:17, 0] += 0.1 * width
    left = moved_temples(far)[0]
    assert left[0] <= far[0, 0] - TEMPLE_GAP * TEMPLE_OUT * width + 0.002 * width
    # ... and outside a brow's end carried outwards past it.
    out = p.copy()
    out[17, 0] = temples[0, 0] - 0.05 * width
    gap0 = p[17, 0] - temples[0, 0]
    assert moved_temples(out)[0, 0] <= out[17, 0] - TEMPLE_GAP * gap0 + 0.002 * width


def test_strands_of_hair_beside_the_head_go_with_the_person(data_dir, monkeypatch):
    """London 135_03's strands of hair beside her cheek and above her ear, a pixel or two wide,
    are left out of the matte at GrabCut's size: they join it (they move with her head) and
    leave the plate (which the moving head uncovers); the matte grows nowhere else."""
    import aamclone.render._person as person
    from aamclone.render import background_plate, beside_and_above_head, person_matte
    from aamclone.video import read_image

    photo = read_image(data_dir / "london" / "neutral" / "135_03.jpg")
    points = DlibLandmarker()(photo).points
    # (the strands alone: the edge's opacity, measured after them, is another test's)
    monkeypatch.setattr(person, "_edge_alpha", lambda image, matte, face_w: matte)
    matte = person_matte(photo, points)
    with monkeypatch.context() as m:
        m.setattr(person, "_strands", lambda image, matte, points: np.zeros_like(matte))
        m.setattr(person, "_holes_filled", lambda matte, face_w: matte)
        without = person_matte(photo, points)
    grey = cv2.cvtColor(photo, cv2.COLOR_RGB2GRAY)
    beside = beside_and_above_head(points, photo.shape[:2], 1.0) & (without == 0)
    wall = float(np.median(grey[beside]))

    def dark_in_plate(m):
        plate = cv2.cvtColor(background_plate(photo, m), cv2.COLOR_RGB2GRAY)
        return int(np.count_nonzero(beside & (plate < wall - 40)))

    assert dark_in_plate(without) > 100  # her strands, left in the plate (144)
    assert dark_in_plate(matte) < 0.1 * dark_in_plate(without)  # (1)
    # Grown only near her head, above her mouth.
    grown = matte.astype(int) > without
    reach = person.STRAND_REACH * float(np.ptp(points[:, 0]))
    distance = cv2.distanceTransform((without < 128).astype(np.uint8), cv2.DIST_L2, 5)
    assert grown.any() and np.all(distance[grown] <= reach + 1)
    width = float(np.ptp(points[:, 0]))  # (above the mouth across her face, a little tilted)
    assert np.all(np.nonzero(grown)[0] < points[48:68, 1].mean() + 0.02 * width)


def test_a_hair_edge_is_as_opaque_as_its_pixels_are_the_persons():
    """Wisps at the edge of dark hair over a smooth wall (their pixels part wall, part hair)
    get the opacity their colour says, where the segmentation gave them all or nothing; a
    strand inside the hair lit as bright as the wall stays opaque; over a textured wall the
    edge is left as it was."""
    from aamclone.render._person import EDGE_REACH, _edge_alpha

    rng = np.random.default_rng(0)
    h, w, face_w = 240, 320, 200.0
    xs = np.arange(w, dtype=np.float64)[None, :].repeat(h, axis=0)
    # Hair from x = 160 on, fading out over 12 pixels to its left (the wisps).
    truth = np.clip((xs - 148.0) / 12.0, 0.0, 1.0)
    wall = np.dstack([150 + 0.1 * xs, 160 + 0.05 * xs, 175 + 0 * xs])  # a smooth gradient
    hair = np.array([45.0, 38.0, 40.0])
    image = truth[:, :, None] * hair + (1 - truth[:, :, None]) * wall
    image[100:104, 163:166] = wall[100:104, 163:166]  # a strand lit like the wall, inside
    image = np.clip(np.round(image + rng.normal(0, 1.5, image.shape)), 0, 255).astype(np.uint8)
    matte = np.where(truth > 0.5, 255, 0).astype(np.uint8)  # the segmentation's hard edge
    got = _edge_alpha(image, matte, face_w).astype(np.float64) / 255
    wisps = (truth > 0.1) & (truth < 0.9)
    assert np.abs(got[wisps] - truth[wisps]).mean() < 0.06
    assert np.abs(got[wisps] - truth[wisps]).max() < 0.25
    reach = EDGE_REACH * face_w
    far = (xs < 154 - reach) | (xs > 154 + reach)
    np.testing.assert_array_equal(got[far], matte[far] / 255)  # only the edge's band changes
    assert got[100:104, 163:166].min() > 0.5  # (the lit strand, 9-12 px inside the edge)
    # A textured wall: its variation says nothing of what is hair.
    texture = rng.normal(0, 45, (h, w, 1)).repeat(3, axis=2)
    busy = np.clip(np.round(truth[:, :, None] * hair + (1 - truth[:, :, None])
                            * (wall + texture)), 0, 255).astype(np.uint8)
    kept = _edge_alpha(busy, matte, face_w).astype(int)
    assert np.abs(kept - matte).max() <= 30


def test_substitute_appearance_and_checks(setup):
    scene, aam, expr = setup["scene"], setup["aam"], setup["expr"]
    scene = TargetScene.from_image(aam, scene.image, setup["points"][setup["closed"]],
                                   renderer="aam")
    m = Mapping.between(aam, aam, "substitute", k=None)
    sub = scene.with_appearance(m.appearance_model)
    shape, lam = m.apply(expr.p, expr.lam)
    a = sub.render(shape, lam)
    b = scene.render(aam.shape_model.instance(expr.p), expr.lam)
    assert np.abs(a.astype(np.int16) - b).max() <= 1  # self-substitution is the identity
    with pytest.raises(ValueError):
        TargetScene.from_image(aam, scene.image, setup["points"][0][:60])
    with pytest.raises(ValueError):
        scene.render(shape, lam, out=np.zeros((10, 10, 3), np.uint8))


def test_composite_is_fast(setup):
    scene, expr, aam = setup["scene"], setup["expr"], setup["aam"]
    shape = aam.shape_model.instance(expr.p)
    out = np.empty_like(scene.image)
    scene.render(shape, expr.lam, out=out)
    times = []
    for _ in range(30):
        t = time.perf_counter()
        scene.render(shape, expr.lam, out=out)
        times.append(time.perf_counter() - t)
    # Goal < 3 ms on a quiet machine (benchmarks/bench_clone.py); generous on a shared one.
    assert np.median(times) < 0.03


# -- primitives -------------------------------------------------------------------------------
def test_feather_mask_stays_inside_coverage():
    cov = np.zeros((80, 90), np.uint8)
    cv2.circle(cov, (45, 40), 30, 255, -1)
    alpha = feather_mask(cov, 5)
    assert alpha.dtype == np.uint8
    assert np.all(alpha[cov == 0] == 0)
    assert alpha[40, 45] == 255
    assert 0 < alpha[40, 45 - 27] < 255  # a ramp near the border
    np.testing.assert_array_equal(feather_mask(cov, 0), cov)


def test_alpha_blend_rounds_like_float():
    rng = np.random.default_rng(0)
    dst = rng.integers(0, 256, (20, 30, 3), dtype=np.uint8)
    src = rng.integers(0, 256, (20, 30, 3), dtype=np.uint8)
    alpha = rng.integers(0, 256, (20, 30), dtype=np.uint8)
    a = alpha[:, :, None] / 255.0
    want = np.floor(src * a + dst * (1 - a) + 0.5)
    got = alpha_blend(dst.copy(), src, alpha)
    assert np.abs(got.astype(int) - want).max() <= 1
    with pytest.raises(ValueError):
        alpha_blend(dst, src[:5], alpha)


def test_face_render_matches_render_from_frame(setup):
    from aamclone.model import AAMParams
    from aamclone.warp import triangle_affines, triangle_affines_into

    scene, expr, aam = setup["scene"], setup["expr"], setup["aam"]
    frame = aam.frame
    face = apply_transform(scene.pose, aam.shape_model.instance(expr.p))
    got = np.zeros((len(frame.triangles), 2, 3))
    triangle_affines_into(face, frame.points, frame.triangles, got)
    np.testing.assert_allclose(got, triangle_affines(face, frame.points, frame.triangles),
                               atol=1e-9)
    # The scene's face (no feather, no colour gain) is AAM.render's face to within rounding.
    plain = TargetScene.from_image(aam, scene.image, setup["points"][setup["closed"]],
                                   feather=0.0, colour_match=False, renderer="aam")
    composite = plain.render(aam.shape_model.instance(expr.p), expr.lam)
    ref = np.zeros_like(scene.image)
    cov = aam.render(AAMParams(scene.pose, expr.p, expr.lam), ref)
    inside = cov > 0
    d = np.abs(composite.astype(np.int16) - ref)[inside]
    # The scene resamples bilinearly in 1/32-pixel fixed point, AAM.render in floating point:
    # measured max 3, mean 0.06, more than 2 at 2 pixels in 100,000.
    assert d.max() <= 4 and d.mean() < 0.3 and (d > 2).mean() < 1e-3
