"""The piecewise affine warp: agreement with scikit-image, round trips, no cracks or seams."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from skimage.transform import PiecewiseAffineTransform, warp

from aamclone.warp import (
    FineImage,
    LazyFineImage,
    ReferenceFrame,
    _kernels,
    delaunay_triangles,
    render_from_frame,
    through_mesh,
    triangle_areas,
    warp_to_frame,
)


@pytest.fixture(scope="module")
def face(imm1):
    images, shapes = imm1
    return images[0], shapes[0]


def _estimate(src: np.ndarray, dst: np.ndarray) -> PiecewiseAffineTransform:
    if hasattr(PiecewiseAffineTransform, "from_estimate"):  # scikit-image >= 0.26
        return PiecewiseAffineTransform.from_estimate(src, dst)
    tform = PiecewiseAffineTransform()
    assert tform.estimate(src, dst)
    return tform


def _interior(mask: np.ndarray, pixels: int = 2) -> np.ndarray:
    import cv2

    return cv2.erode(mask.astype(np.uint8), np.ones((2 * pixels + 1,) * 2, np.uint8)) > 0


def test_sampling_agrees_with_scikit_image(face):
    image, points = face
    frame = ReferenceFrame.from_shape(points, n_pixels=25_000)
    ours = frame.to_image(warp_to_frame(image, points, frame))
    tform = _estimate(frame.points, points)  # output (frame) coords -> input (image) coords
    theirs = warp(image, tform, output_shape=frame.shape, order=1, preserve_range=True)
    inside = _interior(frame.mask)
    diff = np.abs(ours[inside] - theirs[inside])
    # cv2.remap interpolates with 1/32-pixel weights: differences are interpolation error only.
    assert diff.mean() < 0.5, diff.mean()
    assert np.percentile(diff, 99) < 3.0


def test_rendering_agrees_with_scikit_image(face):
    image, points = face
    frame = ReferenceFrame.from_shape(points, n_pixels=25_000)
    appearance = frame.to_image(warp_to_frame(image, points, frame))
    out = np.zeros(image.shape, np.float32)
    coverage = render_from_frame(appearance, frame, points, out)
    tform = _estimate(points, frame.points)  # image coords -> frame coords
    theirs = warp(appearance, tform, output_shape=image.shape[:2], order=1, preserve_range=True)
    inside = _interior(coverage > 0, 3)
    assert inside.sum() > 30_000
    diff = np.abs(out[inside] - theirs[inside])
    assert diff.mean() < 0.5, diff.mean()
    assert np.percentile(diff, 99) < 3.0


def test_there_and_back_is_near_identity(face):
    image, points = face
    # A frame at the face's own scale, so the round trip loses only interpolation.
    area = np.abs(triangle_areas(points, delaunay_triangles(points))).sum()
    frame = ReferenceFrame.from_shape(points, n_pixels=int(area * 1.5))
    vec = warp_to_frame(image, points, frame)
    out = image.copy()
    out[:] = 0
    coverage = render_from_frame(frame.to_image(vec), frame, points, out)
    inside = _interior(coverage > 0, 3)
    err = np.abs(out[inside].astype(float) - image[inside])
    assert err.mean() < 2.0, err.mean()
    # Outside the mesh nothing was drawn.
    assert not out[coverage == 0].any()


def test_uint8_and_float_sampling_match(face):
    image, points = face
    frame = ReferenceFrame.from_shape(points, n_pixels=10_000)
    a = warp_to_frame(image, points, frame)
    b = warp_to_frame(image.astype(np.float32), points, frame)
    assert a.shape == (frame.n_pixels, 3)
    assert np.abs(a - b).max() <= 1.0  # uint8 remap rounds to whole levels


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_every_pixel_drawn_exactly_once(seed):
    rng = np.random.default_rng(seed)
    # A jittered grid whose vertices often sit exactly on pixel centres (ties on edges).
    g = np.stack(np.meshgrid(np.arange(6), np.arange(6)), axis=-1).reshape(-1, 2) * 10.0 + 5
    jitter = rng.integers(-3, 4, g.shape) * (rng.random(g.shape) < 0.5)
    points = g + jitter + (seed == 2) * rng.random(g.shape) * 0.5
    tris = delaunay_triangles(points)
    h, w = 70, 70
    counts = np.zeros((h, w), int)
    for t in range(len(tris)):
        idx = np.full((h, w), -1, np.int32)
        _kernels.scan_triangles(points, tris[t : t + 1], 0, 0, idx)
        counts += idx >= 0
    # Union of all triangles, rasterised at once, must have the same pixels.
    union = np.full((h, w), -1, np.int32)
    _kernels.scan_triangles(points, tris, 0, 0, union)
    assert counts.max() == 1, "a pixel was drawn by two triangles"
    assert np.array_equal(counts == 1, union >= 0)
    # No cracks: every pixel centre strictly inside the hull (margin 0.5 px) is covered.
    from scipy.spatial import Delaunay

    hull = Delaunay(points)
    ys, xs = np.mgrid[0:h, 0:w]
    centres = np.stack([xs.ravel(), ys.ravel()], axis=1).astype(float)
    inside = np.ones(len(centres), bool)
    for dx, dy in [(-0.5, 0), (0.5, 0), (0, -0.5), (0, 0.5)]:
        inside &= hull.find_simplex(centres + (dx, dy)) >= 0
    assert (counts.ravel()[inside] == 1).all(), "crack: a pixel inside the mesh was not drawn"


def test_frame_pixels_and_barycentric_are_consistent(imm1_model):
    frame = imm1_model.frame
    n = frame.n_pixels
    assert frame.pixels.shape == (n, 2)
    assert np.allclose(frame.pixel_barycentric.sum(axis=1), 1.0)
    assert (frame.pixel_barycentric > -1e-9).all()
    # Barycentric combinations of the triangle vertices give back the pixel positions.
    tri = frame.triangles[frame.pixel_triangles]
    pos = (frame.points[tri] * frame.pixel_barycentric[:, :, None]).sum(axis=1)
    assert np.allclose(pos, frame.pixels, atol=1e-9)
    vec = np.arange(n * 3, dtype=np.float32)
    assert np.array_equal(frame.to_vector(frame.to_image(vec, 3)).ravel(), vec)


def test_bad_inputs_raise_value_errors(imm1_model):
    frame = imm1_model.frame
    img = np.zeros((50, 50, 3), np.uint8)
    with pytest.raises(ValueError, match="points must be"):
        warp_to_frame(img, np.zeros((5, 2)), frame)
    with pytest.raises(ValueError, match="image must be"):
        warp_to_frame(np.zeros((2, 2, 2, 2)), frame.points, frame)
    with pytest.raises(ValueError, match="triangle vertex index"):
        ReferenceFrame(np.zeros((3, 2)), np.array([[0, 1, 5]]), (10, 10))


# -- a layer over a plate (GridWarp.over) --------------------------------------------------------
def _over_reference(layer, plate, frame, warped):
    """What GridWarp.over must give: the full-frame warp of the layer, composited in numpy."""
    c = plate.shape[2]
    out = frame.copy()
    moved = (warped != layer).any(axis=2)
    a = warped[..., c:].astype(np.int64)
    blend = (warped[..., :c].astype(np.int64) * a + plate.astype(np.int64) * (255 - a) + 127) // 255
    out[moved] = blend[moved]
    return out


def test_grid_warp_over_matches_full_warp_and_composite():
    from aamclone.warp import GridWarp, row_extents

    rng = np.random.default_rng(3)
    h, w = 160, 200  # multiples of the step: the banded maps equal the full-frame ones
    frame = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
    cov = np.zeros((h, w), np.uint8)
    yy, xx = np.mgrid[0:h, 0:w]
    cov[((xx - 100) / 45.0) ** 2 + ((yy - 90) / 60.0) ** 2 < 1] = 255
    cov[150:, 40:160] = 255  # shoulders to the bottom edge
    cov = np.where(cov > 0, 255, 0).astype(np.uint8)
    layer = np.dstack([frame, cov])
    plate = frame.copy()
    plate[cov > 0] = 90  # the background behind the person, where the person was
    # A face mesh (a ring of points) in the middle, the border fixed.
    t = np.linspace(0, 2 * np.pi, 10, endpoint=False)
    ring = np.stack([100 + 40 * np.cos(t), 90 + 50 * np.sin(t)], axis=1)
    inner = np.stack([100 + 15 * np.cos(t), 90 + 20 * np.sin(t)], axis=1)
    border = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1], [100, 0], [100, h - 1],
                       [0, 80], [w - 1, 80]], float)
    points = np.vstack([inner, ring, border])
    tri = delaunay_triangles(points)
    g = GridWarp(points, tri, (h, w), 4, eps=0.25)
    moved = points.copy()
    moved[:10] += (3.3, -2.2)  # the face moves ...
    moved[10:20] += (1.4, -0.9)  # ... the ring partly
    full = np.empty_like(layer)
    g(layer, moved, full)
    want = _over_reference(layer, plate, frame, full)

    extent = row_extents(cov > 0)
    out = frame.copy()
    n = g.over(layer, plate, moved, out, extent, np.empty_like(layer))
    assert 0 < n < h * w  # the background far from the person is not resampled
    assert np.array_equal(out, want)

    # Pixels an opaque box covers are left as they were (drawn over afterwards).
    alpha = np.zeros((30, 40), np.uint8)
    alpha[5:25, 5:35] = 255
    out2 = frame.copy()
    g.over(layer, plate, moved, out2, extent, np.empty_like(layer), (alpha, 75, 80))
    skipped = np.zeros((h, w), bool)
    skipped[80:100, 85:115] = True  # alpha rows 5:25, columns 5:35 at y0 = 75, x0 = 80
    assert np.array_equal(out2[skipped], frame[skipped])
    assert np.array_equal(out2[~skipped], want[~skipped])

    # Pinned at the background (coverage 0): every background pixel stays the frame's exactly,
    # while the person away from its edge still moves (as far as without the pins).
    background = cov == 0
    pins = g.pinned(background)
    assert pins.shape == (h // 4, w // 4) and set(np.unique(pins)) == {0.0, 1.0}
    out4 = frame.copy()
    assert g.over(layer, plate, moved, out4, extent, np.empty_like(layer), pinned=pins) > 0
    assert np.array_equal(out4[background], frame[background])
    assert not np.array_equal(want[background], frame[background])  # without: it changes
    inside = cv2.erode(cov, np.ones((21, 21), np.uint8)) > 0  # 10 px in from the edge
    assert np.array_equal(out4[inside], want[inside])
    with pytest.raises(ValueError, match="mask"):
        g.pinned(background[1:])

    # Nothing moves: nothing is touched.
    out3 = frame.copy()
    assert g.over(layer, plate, points, out3, extent, np.empty_like(layer)) == 0
    assert np.array_equal(out3, frame)
    with pytest.raises(ValueError, match="layer"):
        g.over(layer[..., :3], plate, moved, out3, extent, np.empty_like(layer))


def test_fine_image_keeps_the_pixels_and_resamples_closer_to_the_truth(data_dir):
    """A FineImage holds the original pixels at ``points(p)`` and, sampled bilinearly, is nearer
    than bicubic resampling to a real face resampled from 3x its resolution."""
    import cv2

    photo = cv2.imread(str(sorted((data_dir / "london" / "neutral").glob("*.jpg"))[0]))
    hi = np.ascontiguousarray(photo[100:580, 100:580, ::-1])  # 480 px of a real face
    lo = cv2.resize(hi, (160, 160), interpolation=cv2.INTER_AREA)
    pts = np.array([[30.2, 40.7], [120.5, 35.0], [80.0, 130.9]])
    fine = FineImage.of(lo, 3, pts, margin=4)
    assert (fine.x0, fine.y0) == (26, 31) and fine.image.shape == (3 * 105, 3 * 100, 3)
    assert not fine.image.flags.writeable
    # Pixel centres map onto pixel centres: the original pixels are kept (Lanczos at phase 0).
    crop = lo[31:136, 26:126].astype(int)
    assert np.abs(fine.image[1::3, 1::3].astype(int) - crop).max() <= 1
    np.testing.assert_allclose(fine.points(pts), (pts - (26, 31)) * 3 + 1)
    whole = FineImage.of(lo, 1)
    assert whole.image.shape == lo.shape and (whole.x0, whole.y0) == (0, 0)
    with pytest.raises(ValueError, match="factor"):
        FineImage.of(lo, 0)
    # Made on first use: the same box and points at once, the same pixels when drawn.
    lazy = LazyFineImage(lo, 3, pts, margin=4)
    assert (lazy.x0, lazy.y0, lazy.factor) == (26, 31, 3)
    np.testing.assert_allclose(lazy.points(pts), fine.points(pts))
    np.testing.assert_array_equal(lazy.image, fine.image)
    assert lazy.image is lazy.image  # made once

    # A small similarity (about 5 degrees, 5% scale, a fractional shift): the truth samples the
    # 3x original and averages each 3x3 block (what the camera's pixels would have been).
    ang, sc, tx, ty = 0.09, 1.05, 1.3, -0.6
    c, s_ = np.cos(ang) * sc, np.sin(ang) * sc
    ys, xs = np.mgrid[0:100, 0:100].astype(np.float64) + 30

    def where(x, y):
        return c * (x - 80) - s_ * (y - 80) + 80 + tx, s_ * (x - 80) + c * (y - 80) + 80 + ty

    truth = np.zeros((100, 100, 3))
    for oy in range(3):
        for ox in range(3):
            mx, my = where(xs + (ox - 1) / 3, ys + (oy - 1) / 3)
            truth += cv2.remap(hi, (mx * 3 + 1).astype(np.float32), (my * 3 + 1).astype(np.float32),
                               cv2.INTER_LINEAR)
    truth /= 9
    mx, my = (m.astype(np.float32) for m in where(xs, ys))
    whole3 = FineImage.of(lo, 3)
    fx, fy = (m * 3 + 1 for m in (mx, my))

    def rmse(img):
        return float(np.sqrt(((img.astype(float) - truth) ** 2).mean()))

    bicubic = rmse(cv2.remap(lo, mx, my, cv2.INTER_CUBIC))
    bilinear = rmse(cv2.remap(lo, mx, my, cv2.INTER_LINEAR))
    fine_bilinear = rmse(cv2.remap(whole3.image, fx, fy, cv2.INTER_LINEAR))
    assert fine_bilinear < bicubic < bilinear



def test_a_sharpened_fine_image_moves_a_face_as_sharp_and_as_near_the_truth(data_dir):
    """Bilinear sampling between a FineImage's pixels softens a moved face (at a half-pixel
    shift it averages two); ``sharpen`` makes up for it without moving further from the
    truth: a real face 2x downsampled, moved by small similarities, against the same moves of
    the 2x original (Lanczos), area-downsampled (what the camera's pixels would have been)."""
    import cv2

    photo = cv2.imread(str(sorted((data_dir / "london" / "neutral").glob("*.jpg"))[3]))
    hi = np.ascontiguousarray(photo[120:600, 100:580, ::-1])  # 480 px of a real face
    lo = cv2.resize(hi, (240, 240), interpolation=cv2.INTER_AREA)
    inner = (slice(40, 200), slice(40, 200))
    to_hi = np.array([[2.0, 0.0, 0.5], [0.0, 2.0, 0.5], [0.0, 0.0, 1.0]])  # lo -> hi pixels

    def sharpness(img):
        grey = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY)
        return float(cv2.Laplacian(grey, cv2.CV_32F)[inner].var())

    fines = {k: FineImage.of(lo, 3, sharpen=k).image for k in (0.0, 0.15)}
    rng = np.random.default_rng(5)
    ratios, errors = {k: [] for k in fines}, {k: [] for k in fines}
    ys, xs = np.mgrid[0:240, 0:240].astype(np.float64)
    for _ in range(6):
        m = cv2.getRotationMatrix2D((120, 120), rng.uniform(-3, 3), rng.uniform(0.97, 1.03))
        m[:, 2] += rng.uniform(0, 1, 2)
        m_hi = (to_hi @ np.vstack([m, [0, 0, 1]]) @ np.linalg.inv(to_hi))[:2]
        truth = cv2.resize(cv2.warpAffine(hi, m_hi, (480, 480), flags=cv2.INTER_LANCZOS4,
                                          borderMode=cv2.BORDER_REFLECT),
                           (240, 240), interpolation=cv2.INTER_AREA)
        back = cv2.invertAffineTransform(m)
        fx = ((back[0, 0] * xs + back[0, 1] * ys + back[0, 2]) * 3 + 1).astype(np.float32)
        fy = ((back[1, 0] * xs + back[1, 1] * ys + back[1, 2]) * 3 + 1).astype(np.float32)
        for k, fine in fines.items():
            moved = cv2.remap(fine, fx, fy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            ratios[k].append(sharpness(moved) / sharpness(truth))
            errors[k].append(np.sqrt(((moved[inner].astype(float) - truth[inner]) ** 2).mean()))
    plain, sharp = np.median(ratios[0.0]), np.median(ratios[0.15])
    assert plain < 0.92 and abs(sharp - 1.0) < abs(plain - 1.0)
    assert np.mean(errors[0.15]) <= 1.01 * np.mean(errors[0.0])
    # Sampled at its own pixels, the sharpened copy is a little sharper than the original.
    at_rest = fines[0.15][1::3, 1::3]
    assert 1.0 < sharpness(at_rest) / sharpness(lo) < 1.25


def test_through_mesh_maps_points_as_the_warp_samples_them():
    """A point inside the mesh goes where its triangle's affine map takes it (a mesh moved by
    one affine map takes every point by it, outside points too, extrapolated); a mesh bent at
    one vertex moves only the points of the triangles around it."""
    rng = np.random.default_rng(3)
    dst = np.array([[0.0, 0.0], [40.0, 0.0], [0.0, 30.0], [40.0, 30.0], [20.0, 15.0]])
    triangles = np.array([[0, 1, 4], [1, 3, 4], [3, 2, 4], [2, 0, 4]], np.int32)
    affine = np.array([[1.1, 0.2, 5.0], [-0.1, 0.9, -3.0]])
    src = dst @ affine[:, :2].T + affine[:, 2]
    queries = np.vstack([rng.uniform([0, 0], [40, 30], (50, 2)), [[-10.0, 5.0], [55.0, 40.0]]])
    out = np.empty_like(queries)
    through_mesh(queries, dst, src, triangles, out)
    np.testing.assert_allclose(out, queries @ affine[:, :2].T + affine[:, 2], atol=1e-9)
    bent = dst.copy()
    bent[4] += (3.0, -2.0)
    through_mesh(queries[:50], dst, bent, triangles, out[:50])
    moved = np.linalg.norm(out[:50] - queries[:50], axis=1)
    centre = np.linalg.norm(queries[:50] - dst[4], axis=1)
    assert moved.max() <= np.hypot(3.0, 2.0) + 1e-9
    np.testing.assert_allclose(moved[centre < 1e-9], np.hypot(3.0, 2.0))
    # At a corner of the rectangle nothing moves; the displacement falls off linearly.
    corner = np.array([[0.0, 0.0]])
    through_mesh(corner, dst, bent, triangles, out[:1])
    np.testing.assert_allclose(out[:1], corner, atol=1e-12)
