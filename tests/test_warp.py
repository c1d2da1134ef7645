"""The piecewise affine warp: agreement with scikit-image, round trips, no cracks or seams."""

from __future__ import annotations

import numpy as np
import pytest
from skimage.transform import PiecewiseAffineTransform, warp

from aamclone.warp import (
    ReferenceFrame,
    _kernels,
    delaunay_triangles,
    render_from_frame,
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
