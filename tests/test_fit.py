"""AAM fitting on real faces (IMM frontal database, person-specific models).

A model is built from 9 of a person's 10 images; the 10th (held out) and a training image are
fitted from their true shape perturbed by a similarity (scale +-4 %, rotation +-4 degrees, shift
+-5 % of the face width; fixed seed). Measured when written (person 01, 800x600 images, face about
300 px wide, 10 000-pixel fitting frame, coarse-to-fine with a 2 500-pixel first level): start
10.1 px mean point error over 5 starts; held-out ends 0.96 px (project-out) and 1.06 px
(simultaneous), max 0.99 / 1.07; training image 0.15 px. Single-scale project-out fails from the
farthest start (14.8 px -> 12.9 px), hence the coarse level here.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from aamclone.fit import FitResult, ProjectOutFitter, SimultaneousFitter
from aamclone.landmarks import read_landmarks
from aamclone.model import build_aam
from aamclone.video import read_image

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "imm_frontal"
pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason="shared IMM data not available")


def load(name: str) -> tuple[np.ndarray, np.ndarray]:
    image = read_image(DATA / "images" / f"{name}.jpg")
    return image, read_landmarks(DATA / "asf" / f"{name}.asf")


def perturb(points: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    centre = points.mean(axis=0)
    width = np.ptp(points[:, 0])
    angle = np.deg2rad(rng.uniform(-4, 4))
    scale = 1 + rng.uniform(-0.04, 0.04)
    rot = scale * np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    return (points - centre) @ rot.T + centre + rng.uniform(-1, 1, 2) * 0.05 * width


def mean_error(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b, axis=1).mean())


@pytest.fixture(scope="module")
def person():
    data = [load(f"01_{i:02d}") for i in range(1, 11)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # fewer than 15 images: a warning, expected here
        aam = build_aam([d[0] for d in data[:9]], [d[1] for d in data[:9]])
    return aam, data


@pytest.mark.parametrize("cls", [ProjectOutFitter, SimultaneousFitter])
def test_held_out_image_converges(person, cls):
    aam, data = person
    fitter = cls(aam, n_pixels=10_000, coarse=0.5)
    image, truth = data[9]
    rng = np.random.default_rng(0)
    before, after = [], []
    for _ in range(5):
        start = perturb(truth, rng)
        result = fitter.fit(image, start, max_iters=50)
        assert isinstance(result, FitResult)
        assert result.points.shape == truth.shape
        before.append(mean_error(start, truth))
        after.append(mean_error(result.points, truth))
        assert result.converged
        assert 0.6 < result.quality <= 1.0
        assert result.lam.shape == (fitter.n_appearance,)
    print(
        f"{cls.algorithm}: held-out mean point error {np.mean(before):.2f} -> "
        f"{np.mean(after):.2f} px (max {np.max(after):.2f})"
    )
    assert np.mean(before) > 6.0
    assert np.mean(after) < 0.25 * np.mean(before)
    assert max(after) < 1.5


@pytest.mark.parametrize("cls", [ProjectOutFitter, SimultaneousFitter])
def test_training_image_recovers_truth(person, cls):
    aam, data = person
    fitter = cls(aam, n_pixels=10_000)
    image, truth = data[0]
    start = perturb(truth, np.random.default_rng(1))
    result = fitter.fit(image, start, max_iters=50)
    # The truth is a training shape, so the model reproduces it up to the shape model's 98 %.
    floor = mean_error(aam.shape_in_image(aam.project(image, truth)), truth)
    print(
        f"{cls.algorithm}: training image {mean_error(start, truth):.2f} -> "
        f"{mean_error(result.points, truth):.2f} px (model floor {floor:.2f})"
    )
    assert mean_error(result.points, truth) < max(0.5, 2 * floor)
    assert result.residual < 6.0


def test_lost_start_scores_low_quality(person):
    aam, data = person
    fitter = ProjectOutFitter(aam, n_pixels=10_000)
    image, truth = data[9]
    good = fitter.fit(image, perturb(truth, np.random.default_rng(2)))
    far = fitter.fit(image, truth + (0.6 * np.ptp(truth[:, 0]), 0.0))
    blank = fitter.fit(np.zeros_like(image), truth)
    assert good.quality > 0.6
    assert far.quality < 0.35 and blank.quality < 0.35


def test_fit_reports_its_work_and_validates(person):
    """Speed is measured by benchmarks/bench_fit.py (about 1.1-1.5 ms here), not asserted."""
    aam, data = person
    fitter = ProjectOutFitter(aam, n_pixels=10_000)
    image, truth = data[9]
    result = fitter.fit(image, truth, max_iters=5, tol=0)
    assert result.n_iterations == 5 and result.fit_ms > 0
    with pytest.raises(ValueError):
        fitter.fit(image, truth[:10])


@pytest.mark.parametrize("cls", [ProjectOutFitter, SimultaneousFitter])
def test_anchor_draws_the_fit_to_its_points(person, cls):
    """``anchor`` adds the squared distance to given points to what the fit minimises: held
    hard, the fit ends on them (their nearest model shape), unheld on the face, and between
    for a moderate weight. The anchor here is the truth shifted 6 px right."""
    aam, data = person
    fitter = cls(aam, n_pixels=10_000)
    image, truth = data[9]
    start = perturb(truth, np.random.default_rng(3))
    anchor = truth + (6.0, 0.0)
    anchor_model = fitter.fit(image, anchor, max_iters=0).points  # its projection, unrefined
    ends = {w: fitter.fit(image, start, max_iters=50, anchor=anchor, anchor_weight=w).points
            for w in (0.0, 0.3, 1e4)}
    to_truth = {w: mean_error(e, truth) for w, e in ends.items()}
    to_anchor = {w: mean_error(e, anchor_model) for w, e in ends.items()}
    print(f"{cls.algorithm}: to the truth {to_truth}, to the anchor {to_anchor}")
    assert to_truth[0.0] < 1.5
    assert to_anchor[1e4] < 0.3
    assert to_truth[0.0] < to_truth[0.3] < to_truth[1e4]
    assert to_anchor[1e4] < to_anchor[0.3] < to_anchor[0.0]
    with pytest.raises(ValueError):
        fitter.fit(image, start, anchor=anchor[:10], anchor_weight=1.0)


def test_the_anchored_step_kernel_is_the_closed_form():
    """The compiled anchored step equals its closed form in numpy: ``step_h dq + step_b (w r)``
    with ``r`` the mesh's offset from the anchor through the inverse of the pose's linear part,
    and ``(w r) . r``; per-point weights, a rotated and scaled pose."""
    from aamclone.fit import _kernels

    rng = np.random.default_rng(3)
    q, n = 12, 68
    dq, points = rng.normal(size=q), rng.normal(size=(n, 2)) * 40
    anchor = points + rng.normal(size=(n, 2))
    pose = np.array([[1.7, -0.2, 3.0], [0.3, 1.6, -4.0]])
    w = rng.uniform(0.1, 2.0, n)
    step_h, step_b = rng.normal(size=(q, q)), rng.normal(size=(q, 2 * n))
    out = np.empty(q)
    wrr = _kernels.anchored_step(dq, points, anchor, pose, w, step_h, step_b, out)
    r = (points - anchor) @ np.linalg.inv(pose[:, :2]).T
    wr = (w[:, None] * r).ravel()
    np.testing.assert_allclose(out, step_h @ dq + step_b @ wr, rtol=1e-12, atol=1e-12)
    assert wrr == pytest.approx(float(wr @ r.ravel()), rel=1e-12)


def test_no_iterations_evaluates_the_start(person):
    """``max_iters=0``: the start's projection onto the model, with its residual and quality."""
    aam, data = person
    fitter = ProjectOutFitter(aam, n_pixels=10_000)
    image, truth = data[9]
    result = fitter.fit(image, truth, max_iters=0)
    _, p = fitter.project_shape(truth, iterations=4)
    assert result.n_iterations == 0 and result.converged
    np.testing.assert_allclose(result.p, p, atol=1e-9)
    assert mean_error(result.points, truth) < 2.0 and result.quality > 0.6
    assert fitter.fit(np.zeros_like(image), truth, max_iters=0).quality < 0.35
