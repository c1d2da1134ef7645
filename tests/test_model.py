"""Shape and appearance models on real faces (IMM): reconstruction of held-out images."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from aamclone.errors import TrainingDataError
from aamclone.model import (
    AAMParams,
    build_aam,
    clamp_params,
    fit_similarity,
    generalized_procrustes,
    similarity_basis,
)
from conftest import imm_person


def _face_size(points: np.ndarray) -> float:
    w, h = points.max(axis=0) - points.min(axis=0)
    return float(np.sqrt(w * h))


@pytest.mark.parametrize("person", range(1, 13))
def test_held_out_image_is_reconstructed(person):
    images, shapes = imm_person(person)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = build_aam(images[:9], shapes[:9])
    params = model.project(images[9], shapes[9])
    # Shape: the model (pose + Eq. 1) reproduces the hand-placed points of the unseen image.
    err = np.linalg.norm(model.shape_in_image(params) - shapes[9], axis=1).mean()
    assert err / _face_size(shapes[9]) < 0.007, err  # measured 0.48-1.32 px on 250-px faces
    # Appearance: Eq. 2 explains the unseen face better than the mean alone, to ~6 grey levels.
    vec = model.sample(images[9], shapes[9])
    am = model.appearance_model
    rms = np.sqrt(((am.instance(params.lam) - vec) ** 2).mean())
    rms_mean = np.sqrt(((am.mean - vec) ** 2).mean())
    assert rms < rms_mean
    assert rms < 10.0, rms  # measured 3.8-8.8


def test_training_images_are_reconstructed_well(imm1, imm1_model):
    images, shapes = imm1
    params = imm1_model.project(images[0], shapes[0])
    vec = imm1_model.sample(images[0], shapes[0])
    rms = np.sqrt(((imm1_model.appearance_model.instance(params.lam) - vec) ** 2).mean())
    assert rms < 3.0, rms


def test_bases_are_orthonormal_and_pose_free(imm1_model):
    sm, am = imm1_model.shape_model, imm1_model.appearance_model
    assert np.allclose(sm.components @ sm.components.T, np.eye(sm.n_params), atol=1e-9)
    gram = am.components.astype(np.float64) @ am.components.T.astype(np.float64)
    assert np.allclose(gram, np.eye(am.n_params), atol=1e-4)
    # Shape modes carry no similarity motion: pose lives in the global transform only.
    assert np.abs(sm.components @ similarity_basis(sm.mean)).max() < 1e-9
    assert np.all(np.diff(sm.eigenvalues) <= 0) and np.all(sm.eigenvalues > 0)
    assert np.allclose(sm.param_mean, 0, atol=1e-9)
    assert sm.mean.shape == (73, 2)


def test_pose_is_recovered(imm1, imm1_model):
    _, shapes = imm1
    theta, scale, shift = 0.3, 1.7, np.array([40.0, -25.0])
    rot = scale * np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    moved = shapes[0] @ rot.T + shift
    t0, p0 = imm1_model.shape_model.fit(shapes[0])
    t1, p1 = imm1_model.shape_model.fit(moved)
    assert np.allclose(p0, p1, atol=1e-6)  # shape parameters do not see the pose
    assert np.isclose(np.linalg.det(t1[:, :2]) / np.linalg.det(t0[:, :2]), scale**2)


def test_procrustes_recovers_a_known_similarity(imm1):
    _, shapes = imm1
    src = shapes[0]
    t = np.array([[0.8, -0.3, 12.0], [0.3, 0.8, -7.0]])
    dst = src @ t[:, :2].T + t[:, 2]
    assert np.allclose(fit_similarity(src, dst), t)
    aligned, mean = generalized_procrustes(np.stack([src, dst, src * 2.0]))
    assert np.allclose(aligned[0], aligned[1], atol=1e-6)
    assert np.allclose(aligned[0], aligned[2], atol=1e-6)


def test_base_can_be_a_training_sample(imm1):
    images, shapes = imm1
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = build_aam(images[:9], shapes[:9], base=4)
    p = model.project(images[4], shapes[4])
    assert np.allclose(p.p, 0, atol=1e-6)  # sample 4 *is* the base shape
    assert np.allclose(model.shape_model.mean, model.frame.points, atol=1e-9)
    assert np.abs(p.lam).max() < 1e-2 * np.sqrt(model.appearance_model.eigenvalues[0])


def test_models_can_share_a_reference_frame(imm1_model):
    images, shapes = imm_person(2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        other = build_aam(images, shapes, frame=imm1_model.frame)
    assert other.frame.same_as(imm1_model.frame)
    assert other.appearance_model.mean.shape == imm1_model.appearance_model.mean.shape


def test_clamping_box_and_ellipsoid():
    mean, std = np.zeros(3), np.array([1.0, 2.0, 0.5])
    p = np.array([5.0, -1.0, 10.0])
    box = clamp_params(p, mean, std, 3.0)
    assert np.allclose(box, [3.0, -1.0, 1.5])
    ell = clamp_params(p, mean, std, 3.0, ellipsoid=True)
    assert np.isclose(np.sqrt(((ell / std) ** 2).sum()), 3.0)
    inside = np.array([0.5, 0.5, 0.1])
    assert np.allclose(clamp_params(inside, mean, std, 3.0, ellipsoid=True), inside)


def test_instance_renders_the_face(imm1_model):
    image, mask = imm1_model.instance()
    assert image.dtype == np.uint8 and image.ndim == 3
    assert mask.sum() > 0.9 * imm1_model.frame.n_pixels
    assert image[mask].mean() > 60  # a face, not black
    p = np.zeros(imm1_model.shape_model.n_params)
    p[0] = 3 * np.sqrt(imm1_model.shape_model.eigenvalues[0])
    moved, _ = imm1_model.instance(p)
    assert moved.shape != image.shape or np.abs(moved.astype(int) - image).mean() > 1


def test_render_params_in_an_image(imm1, imm1_model):
    images, shapes = imm1
    params = imm1_model.project(images[0], shapes[0])
    out = np.zeros_like(images[0])
    cov = imm1_model.render(params, out)
    drawn = cov > 0
    err = np.abs(out[drawn].astype(float) - images[0][drawn]).mean()
    assert err < 8.0, err
    assert isinstance(params, AAMParams)


def test_too_few_or_mismatched_images_are_refused(imm1):
    images, shapes = imm1
    with pytest.raises(TrainingDataError, match="at least"):
        build_aam(images[:2], shapes[:2])
    with pytest.raises(TrainingDataError, match="images but"):
        build_aam(images[:5], shapes[:4])
    with pytest.warns(UserWarning, match="only 4 images"):
        model = build_aam(images[:4], shapes[:4])
    assert model.shape_model.n_params <= 3
