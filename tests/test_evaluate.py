"""Evaluation of rendered clones (evaluate/_evaluate.py) on real video frames.

Landmarks and embeddings come from dlib (pseudo-labels, not ground truth).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from aamclone.clone import Mapping
from aamclone.evaluate import (
    FEATURES,
    GAZE,
    evaluate_clone,
    face_features,
    face_hull_sharpness,
    format_evaluation,
)
from aamclone.landmarks import DlibLandmarker, ibug68_reference
from aamclone.model import build_aam
from aamclone.render import TargetScene
from conftest import clip_frames

VIDEOS = Path(__file__).resolve().parents[2] / "shared" / "data" / "videos"


@pytest.fixture(scope="module")
def lm():
    return DlibLandmarker()


@pytest.fixture(scope="module")
def clip(lm):
    """Source (lp_d18) and target (lp_d10) models on one frame, and a short cloned sequence."""
    def model(frames, frame=None):
        pts = [lm(f).points for f in frames]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if frame is None:
                return build_aam(frames, pts, triangles=ibug68_reference()["triangles"],
                                 scheme="ibug68", info={"landmarker": "dlib"}), pts
            return build_aam(frames, pts, frame=frame, scheme="ibug68",
                             info={"landmarker": "dlib"}), pts

    src_train = clip_frames("lp_d18", np.linspace(0, 215, 14).round())
    source, _ = model(src_train)
    tgt_frames = clip_frames("lp_d10", np.linspace(0, 447, 14).round())
    target, tgt_pts = model(tgt_frames, source.frame)
    # A driving sequence through a mouth opening and closing (every 6th frame of 60..168).
    drive = clip_frames("lp_d18", range(60, 169, 6))
    scene = TargetScene.from_image(target, tgt_frames[0], tgt_pts[0])
    mapping = Mapping.between(source, target, "map-residual")
    clones = []
    for f in drive:
        params = source.project(f, lm(f).points)
        shape, lam = mapping.apply(params.p, params.lam)
        clones.append(scene.render(shape, lam))
    return {"drive": drive, "clones": clones, "target_frames": tgt_frames[1:6:2]}


def test_features_are_scale_free(lm):
    frame = clip_frames("lp_d18", [100])[0]
    pts = lm(frame).points
    f = face_features(pts)
    assert f.shape == (len(FEATURES),) and np.all(np.isfinite(f))
    a = 0.4
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    moved = 2.5 * pts @ rot.T + [30.0, -12.0]
    np.testing.assert_allclose(face_features(moved), f, rtol=1e-9)
    # Opening the inner lips raises only the mouth opening.
    opened = pts.copy()
    opened[65:68, 1] += 10.0
    g = face_features(opened)
    assert g[0] > f[0] and g[1] == pytest.approx(f[1]) and g[3] == pytest.approx(f[3])
    with pytest.raises(ValueError):
        face_features(pts[:60])
    assert face_hull_sharpness(frame, pts) > 0


def test_self_evaluation_is_perfect(clip):
    frames = clip["drive"]
    ev = evaluate_clone(frames, frames, frames, identity=False, landmarker=DlibLandmarker())
    for name in FEATURES:
        assert ev.features[name].correlation == pytest.approx(1.0)
        assert ev.features[name].amplitude_ratio == pytest.approx(1.0)
    assert ev.sharpness_ratio == pytest.approx(1.0)
    assert ev.no_face_frames == [] and np.isnan(ev.distance_to_target)


def test_evaluate_real_clone(clip):
    drive, clones = clip["drive"], clip["clones"]
    frames = list(clones)
    frames[3] = np.full_like(clones[3], 128)  # a frame without a face gets flagged
    ev = evaluate_clone(drive, frames, clip["target_frames"])
    table = format_evaluation(ev, title="lp_d18 -> lp_d10, map-residual")
    print("\n" + table)
    assert ev.no_face_frames == [3]
    assert ev.n_frames == len(drive)
    mouth = ev.features["mouth_opening"]
    assert mouth.n_frames == len(drive) - 1
    assert mouth.correlation > 0.7  # the clone's mouth follows the source's
    assert mouth.amplitude_ratio > 0.3
    # The clone looks like the target, not like the source.
    assert ev.distance_to_target < ev.distance_to_source
    assert ev.recognised_as_target > 0.5
    assert 0.05 < ev.sharpness_ratio < 1.0  # AAM faces are blurrier than real ones (Section 5)
    for name in FEATURES:
        assert name in table
    d = ev.as_dict()
    assert d["no_face_frames"] == [3] and set(d["features"]) == {*FEATURES, GAZE}


def test_evaluate_checks_lengths(clip):
    with pytest.raises(ValueError, match="source frames"):
        evaluate_clone(clip["drive"], clip["clones"][:2], clip["target_frames"], identity=False)
    with pytest.raises(ValueError, match="target frame"):
        evaluate_clone(clip["drive"], clip["clones"], [], identity=False)


def test_one_person_in_source_and_target_is_recognised_by_the_target_alone():
    # cap13_edit2 and cap12_edit are webcam clips of one man: a "clone" that is his real
    # face is nearer whichever clip it was taken from, so nearer-the-target-than-the-source
    # cannot count; within dlib's threshold of the target must.
    source = clip_frames("cap13_edit2", [20, 200, 400])
    target = clip_frames("cap12_edit", [30, 300, 600])
    clones = clip_frames("cap13_edit2", [100, 300, 500])
    ev = evaluate_clone(source, clones, target)
    assert ev.same_person and ev.source_target_distance < ev.threshold
    assert ev.recognised_as_target == 1.0
    assert "one person" in format_evaluation(ev)
    # Two people stay two: lp_d18 and lp_d10 (the clip fixture's pair).
    other = evaluate_clone(source, clones, clip_frames("lp_d10", [0, 200, 400]))
    assert not other.same_person and other.recognised_as_target == 0.0
