"""Ordinary footage: HD frames with a small face, a turned head, relative frame choice.

The HD clips are made from lp_d3.mp4 by ``scripts/make_hd_clip.py`` (1920x1080, the clip at a
third of the frame height on a still background with straight lines; the turned one warped by a
25-degree card rotation). Landmarks are dlib's (pseudo-labels, not ground truth).
"""

from __future__ import annotations

import warnings

import cv2
import numpy as np
import pytest

from aamclone.cli import main
from aamclone.errors import TrainingDataError
from aamclone.fit import default_tracker
from aamclone.render import beside_and_above_head
from aamclone.training import FrameStats, build_from_media, choose_frames, head_turn
from aamclone.video import open_frames


def stats_with_turns(turns, seed=0):
    rng = np.random.default_rng(seed)
    from aamclone.landmarks import ibug68_reference

    ref = ibug68_reference()["points"] * 100 + 200
    out = []
    for i, t in enumerate(turns):
        pts = ref + rng.normal(0, 1.0, ref.shape)
        out.append(FrameStats(index=3 * i, points=pts, quality=0.95, sharpness=100.0, turn=t,
                              descriptor=rng.normal(size=50)))
    return out


def test_head_turn_limit_follows_the_persons_own_frontal_range():
    # A clip whose most frontal frames read 0.28 (a face turned 15-20 degrees throughout):
    # the fixed limit of 0.35 refused every frame; the relative one keeps most.
    turns = np.linspace(0.28, 0.48, 60)
    picks, rejected = choose_frames(stats_with_turns(turns), 18)
    assert len(picks) == 18
    assert rejected["head turned"] < 20
    # A frontal clip keeps the old limit: strong turns are still left out.
    turns = np.r_[np.full(50, 0.05), np.full(10, 0.6)]
    picks, rejected = choose_frames(stats_with_turns(turns), 18)
    assert rejected["head turned"] == 10
    # A profile is never a training frame.
    turns = np.full(30, 0.85)
    picks, rejected = choose_frames(stats_with_turns(turns), 18)
    assert picks == [] and rejected["head turned"] == 30


def test_models_from_hd_clips_with_a_small_and_a_turned_face(hd_clips):
    for name, path in hd_clips.items():
        with open_frames(path) as f:
            assert f.size == (1920, 1080)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model, sel, _ = build_from_media(path)
        face_h = np.ptp(model.portrait[1][:, 1])
        print(name, sel.rejected, f"face {face_h:.0f} px tall")
        assert len(sel.chosen) >= 15, (name, sel.rejected)
        assert face_h < 0.2 * 1080  # a small face in a large frame
        turns = [head_turn(s.points) for s in sel.stats]
        if name == "hd_yaw":
            assert np.median(turns) > 0.1  # the turned clip's chosen frames are turned


def test_tracking_an_hd_clip_loses_nothing(hd_clips):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model, _, _ = build_from_media(hd_clips["hd_yaw"])
    tracker = default_tracker(model)
    statuses, ms = [], []
    with open_frames(hd_clips["hd_yaw"]) as frames:
        for frame in frames:
            res = tracker.track(frame.image, frame.time_s)
            statuses.append(res.status)
            ms.append(res.track_ms)
    print(f"{len(statuses)} frames: {statuses.count('lost')} lost, "
          f"{statuses.count('redetected')} redetected, median {np.median(ms):.1f} ms")
    assert statuses.count("lost") == 0
    assert statuses.count("redetected") <= 2


def test_a_clip_without_a_usable_face_says_what_to_try(tmp_path, videos):
    # Three frames of a face are too few; the message says what the clip lacks.
    from aamclone.video import VideoWriter, read_frames

    frames = read_frames(videos / "lp_d3.mp4", [0, 1])
    path = tmp_path / "short.mp4"
    with VideoWriter(path, 25, frames[0].image.shape[1::-1]) as w:
        for f in frames:
            w.write(f.image)
        w.write(np.full_like(frames[0].image, 128))
    with pytest.raises(TrainingDataError, match="a model needs at least 3"):
        build_from_media(path)
    grey = tmp_path / "grey.mp4"
    with VideoWriter(grey, 25, (320, 240)) as w:
        for _ in range(5):
            w.write(np.full((240, 320, 3), 128, np.uint8))
    code = main(["build", str(grey), "-o", str(tmp_path / "g.aam")])
    assert code == 1
    assert not (tmp_path / "g.aam").exists()


def strip_edge(frame: np.ndarray) -> np.ndarray:
    """Per row, the x of the left padding strip's edge (first column brighter than 40)."""
    grey = frame.mean(axis=2)
    return np.argmax(grey[:, :200] > 40, axis=1).astype(np.float64)


def background_change(frames: list[np.ndarray], points: np.ndarray, threshold: float = 12,
                      grow: float = 1.6) -> np.ndarray:
    """Per frame, the share of background pixels that differ from the first frame's.

    The background is what lies beside and above the head: outside the head's outline grown
    ``grow`` times about its centre, and above the chin (so that shoulders may move). The head's
    outline is the hull of the first frame's 68 face ``points`` and of a forehead dome above the
    brows (the jaw line mirrored about the brows, at 0.6 of its depth), so that hair counts as
    head. A pixel counts as changed when its grey level differs from the first frame's by more
    than ``threshold``.

    Returns
    -------
    (T,) float64, 0 for the first frame.
    """
    first = cv2.cvtColor(np.ascontiguousarray(frames[0]), cv2.COLOR_RGB2GRAY).astype(np.int16)
    region = beside_and_above_head(points, first.shape, grow)
    n = max(int(region.sum()), 1)
    out = np.zeros(len(frames))
    for i, f in enumerate(frames):
        g = cv2.cvtColor(np.ascontiguousarray(f), cv2.COLOR_RGB2GRAY).astype(np.int16)
        out[i] = float((np.abs(g - first)[region] > threshold).sum()) / n
    return out


def test_the_background_stays_still_while_the_head_moves(hd_clips, videos, clone_models):
    from aamclone.session import CloneSession, CloneSettings
    from aamclone.video import read_frames

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        target, _, _ = build_from_media(hd_clips["hd"])
    source = clone_models["d18"][1]
    frames = [f.image for f in read_frames(videos / "lp_d18.mp4", list(range(0, 200, 4)))]
    results = {}
    for motion in (1.0, None):
        outs = []
        with CloneSession(source, [("hd", target)], default_tracker(source),
                          CloneSettings(head_motion=motion), workers=0) as session:
            for i, img in enumerate(frames):
                res = session.process(img, i / 7.5)
                outs.append(res.outputs[0].copy())
            scene = session.targets[0].scene
            # Where the source's eyes look is found once a frame, for every target.
            assert res.source_irises.shape == (2, 2) and np.isfinite(res.source_irises).all()
        results[motion] = outs
    pts = target.portrait[1]
    moving = background_change(results[1.0], pts)
    still = background_change(results[None], pts)
    print(f"background changed: head motion on max {moving.max():.4%}, off max {still.max():.4%}")
    assert moving.max() < 0.01
    # Without head motion only the face's deformation moves the person layer: the ring around
    # the face follows it below the chin only, and the warp is pinned at the background and at
    # the hair beyond 1.6 x the head's outline (above the chin). Not one of those pixels
    # changes (measured before the pins: 0.033% of them, hair beside the jaw; 0.095% when the
    # whole ring followed the jaw).
    assert still.max() == 0.0
    # ... and what the matte calls background is the portrait's own pixels, every one
    # (measured before the pins: up to 208 of 1.77 million pixels, under hair edges that the
    # jaw moved; 16,492 when the inpainted plate showed through around the person).
    background = scene.person_matte == 0
    changed = [int(((out != scene.image).any(axis=2) & background).sum())
               for out in results[None]]
    print(f"head still: background pixels unlike the portrait, at most {max(changed)} of "
          f"{int(background.sum())}")
    assert max(changed) == 0
    # The padding strip's edge is straight in every frame.
    for out in results[1.0]:
        edge = strip_edge(out)
        assert np.ptp(edge) <= 1.0


def test_a_head_turned_target_follows_the_mouth_and_stays_itself(tmp_path, videos, capsys):
    """Issue 9's goal on the target whose head turns (franck, the FGNet talking face), as a
    user runs it: ``aamclone evaluate lp_d6.mp4 --target franck.mp4``. Measured: mouth
    opening r 0.91, amplitude 0.88, recognised as franck in 29 of 30 frames, mean embedding
    distance 0.50 (with the appearance measured from the models' means, not the portraits:
    0.96, 1.04, 30 of 30 and 0.46, the clone drawn towards his average, smiling face, a smile
    on her neutral frames; with the mapping from the target's whole mean shape, before the
    "auto" reference: 0.91, 0.67 and 28 of 30)."""
    import json

    out = tmp_path / "eval.json"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["evaluate", str(videos / "lp_d6.mp4"), "--target", str(videos / "franck.mp4"),
                     "--method", "map-residual", "--json", str(out)]) == 0
    print(capsys.readouterr().out[-700:])
    result = json.loads(out.read_text())["results"]["franck"]["map-residual"]
    mouth = result["features"]["mouth_opening"]
    assert result["n_frames"] == 30 and result["no_face_frames"] == []
    assert mouth["correlation"] >= 0.85
    assert 0.7 <= mouth["amplitude_ratio"] <= 1.4
    assert result["recognised_as_target"] >= 29 / 30
    assert result["distance_to_target"] < 0.55 < result["distance_to_source"]
