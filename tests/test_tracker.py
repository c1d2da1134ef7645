"""Tracking a real video with a person-specific AAM, against dlib's landmarks.

The reference points are dlib's 68 landmarks detected independently on every frame: a
*pseudo*-ground truth (no per-frame human annotation exists for these videos), so the errors
below measure agreement with dlib, not accuracy. The model is built from 15 frames of
``lp_d6.mp4`` spread over the video outside the tracked range (frames 400-549).

Measured when written (median point error / inter-ocular distance over the 150 frames,
10 000-pixel project-out fitter): 0.034 with ``init="landmarker"`` (the default), 0.043 with
``init="previous"``, and 0.026 with the landmarker's points held as the fit's ``anchor``
(now the default); median 1.4 ms a frame for ``"previous"`` (landmarker not called),
2.7-3 ms for ``"landmarker"`` (dlib's predictor included), on a shared 2-core machine.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from aamclone.fit import Tracker
from aamclone.model import build_aam

VIDEO = Path(__file__).resolve().parents[2] / "shared" / "data" / "videos" / "lp_d6.mp4"
pytestmark = pytest.mark.skipif(not VIDEO.is_file(), reason="shared video data not available")

START, COUNT = 400, 150
BLANK = range(START + 70, START + 80)


@pytest.fixture(scope="module")
def setup():
    from aamclone.landmarks import DlibLandmarker, interocular_distance
    from aamclone.video import read_frames

    lm = DlibLandmarker(verify=False)
    outside = [i for i in range(0, 1000) if not START - 10 <= i < START + COUNT + 10]
    train_idx = [outside[int(k)] for k in np.linspace(0, len(outside) - 1, 15)]
    train = read_frames(VIDEO, train_idx)
    shapes = [lm.require(f.image).points for f in train]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        aam = build_aam([f.image for f in train], shapes, info={"landmarker": "dlib"})
    frames = [f.image for f in read_frames(VIDEO, list(range(START, START + COUNT)))]
    truth = []
    for image in frames:
        found = lm(image)
        truth.append(found.points if found is not None else np.full((68, 2), np.nan))
    truth = np.stack(truth)
    iod = interocular_distance(truth)
    return aam, lm, frames, truth, iod


def run(tracker, frames, blank=()):
    out = []
    for k, image in enumerate(frames):
        out.append(tracker.track(np.zeros_like(image) if k + START in blank else image))
    return out


@pytest.mark.parametrize("init, bound", [("landmarker", 0.05), ("previous", 0.06)])
def test_tracks_locked_and_close_to_dlib(setup, init, bound):
    aam, lm, frames, truth, iod = setup
    assert np.isfinite(truth).all(), "dlib should find the face in every tracked frame"
    tracker = Tracker(aam, lm, fitter="project-out", init=init)
    results = run(tracker, frames)
    statuses = [r.status for r in results]
    assert statuses[0] == "redetected"
    assert "lost" not in statuses
    err = np.array(
        [np.linalg.norm(r.points - t, axis=1).mean() for r, t in zip(results, truth, strict=False)]
    )
    err /= iod
    ms = np.array([r.track_ms for r in results[1:]
                   if not r.landmarker_called or init != "previous"])
    print(
        f"{init}: median error {np.median(err):.4f} IOD (p95 {np.percentile(err, 95):.4f}), "
        f"median {np.median(ms):.2f} ms/frame, {statuses.count('redetected')} redetections"
    )
    assert np.median(err) < bound
    assert np.percentile(err, 95) < 3 * bound


def test_blank_frames_are_lost_then_redetected(setup):
    aam, lm, frames, truth, iod = setup
    tracker = Tracker(aam, lm, fitter="project-out")
    results = run(tracker, frames[:100], blank=BLANK)
    for k in BLANK:
        r = results[k - START]
        assert r.status == "lost"
        assert np.isnan(r.points).all() and r.quality == 0.0 and r.p is None
    after = results[BLANK[-1] + 1 - START]
    assert after.status == "redetected"
    assert np.isfinite(after.points).all()
    last = results[BLANK[-1] + 1 - START :]
    assert all(r.status != "lost" for r in last)
    err = np.linalg.norm(last[-1].points - truth[99], axis=1).mean() / iod[99]
    assert err < 0.1


def test_simultaneous_and_options(setup):
    aam, lm, frames, truth, iod = setup
    tracker = Tracker(aam, lm, fitter="simultaneous", redetect_every=20, smoothing=2.0)
    results = run(tracker, frames[:45])
    statuses = [r.status for r in results]
    assert statuses[0] == statuses[20] == statuses[40] == "redetected"
    assert "lost" not in statuses
    assert results[5].lam is not None and len(results[5].lam) == tracker.fitter.n_appearance
    err = [
        np.linalg.norm(r.points - t, axis=1).mean() for r, t in zip(results, truth, strict=False)
    ]
    assert np.median(np.array(err) / iod[:45]) < 0.07
    with pytest.raises(ValueError):
        Tracker(aam, lm, fitter="nope")


def test_mouth_held_to_the_landmarker(setup):
    """By default a 68-point fit is held to the landmarker's points, the mouth most
    (``IBUG68_ANCHOR``): the model's appearance cannot explain a tongue or a lopsided grin it
    has not seen, and the image term alone moves the lips off them. Unheld (``anchor=0``)
    the tracked mouth opening follows dlib's less; held, the points stay as steady as the
    image makes them, steadier than the landmarker's own (whole pixels).

    Measured when written (mouth-opening r with dlib, mouth error in IODs, median
    frame-to-frame acceleration of the points in IODs): held 0.80, 0.020, 0.029; unheld 0.75,
    0.032, 0.028; dlib's own points' acceleration 0.042."""
    import dataclasses

    from aamclone.fit import IBUG68_ANCHOR, built_from_landmarker
    from aamclone.landmarks import mouth_opening

    aam, lm, frames, truth, iod = setup
    ref = np.array([mouth_opening(t) for t in truth])
    stats = {}
    for name, anchor in (("held", None), ("unheld", 0.0)):
        tracker = Tracker(aam, lm, anchor=anchor)
        pts = np.stack([r.points for r in run(tracker, frames)])
        opening = np.array([mouth_opening(p) for p in pts])
        mouth_err = np.linalg.norm(pts[:, 48:] - truth[:, 48:], axis=2).mean(axis=1) / iod
        accel = np.linalg.norm(pts[2:] - 2 * pts[1:-1] + pts[:-2], axis=2).mean(axis=1) / iod[1:-1]
        stats[name] = (np.corrcoef(opening, ref)[0, 1], np.median(mouth_err), np.median(accel))
    raw = np.linalg.norm(truth[2:] - 2 * truth[1:-1] + truth[:-2], axis=2).mean(axis=1)
    stats["dlib"] = (1.0, 0.0, np.median(raw / iod[1:-1]))
    print({k: tuple(round(float(x), 4) for x in v) for k, v in stats.items()})
    np.testing.assert_array_equal(Tracker(aam, lm).anchor, IBUG68_ANCHOR)
    assert np.all(Tracker(aam, lm, init="previous").anchor == 0)
    # A model of hand-placed points (no landmarker in its info) is not held by default.
    labelled = dataclasses.replace(aam, info={})
    assert not built_from_landmarker(labelled) and built_from_landmarker(aam)
    assert np.all(Tracker(labelled, lm).anchor == 0)
    assert stats["held"][0] > stats["unheld"][0] + 0.01
    assert stats["held"][1] < stats["unheld"][1]
    assert stats["held"][2] < min(0.8 * stats["dlib"][2], 1.2 * stats["unheld"][2])
    for bad in (-1.0, np.ones(5)):
        with pytest.raises(ValueError, match="anchor"):
            Tracker(aam, lm, anchor=bad)


def test_exactly_known_faces_are_not_held_to_the_landmarker(setup, monkeypatch):
    """The model's own renderings (exactly known points, real motion and surroundings). A
    model of hand-placed points is fitted by the image alone and lands on the truth. One
    built from the landmarker is held to the landmarker only where it does not explain the
    image (``ANCHOR_FREE``): it explains its own renderings, so it lands on the truth
    too; held on every frame (as before the residual decided) it took on part of the
    landmarker's error. Real frames, which the model explains less well, stay held (see
    ``test_mouth_held_to_the_landmarker``).

    Measured when written (NME over the outer eye corners, 40 frames): unheld 0.0007, held
    on every frame 0.0059, as now 0.0007, dlib 0.0128 (benchmarks/bench_fit.py --truth, 150
    frames: 0.0007, 0.0071, 0.0007, 0.0139)."""
    import dataclasses

    import aamclone.fit._tracker as tracker_module
    from aamclone.model import AAMParams

    aam, lm, frames, truth, iod = setup
    rendered, exact = [], []
    for image, t in zip(frames[:40], truth[:40], strict=True):
        if not np.all(np.isfinite(t)):
            continue
        params = aam.project(image, t)
        out = image.copy()
        aam.render(AAMParams(params.pose, params.p, params.lam), out)
        rendered.append(out)
        exact.append(aam.shape_in_image(params))
    exact = np.stack(exact)
    corners = np.linalg.norm(exact[:, 36] - exact[:, 45], axis=1)

    def nme(points):
        return float(np.median(np.linalg.norm(points - exact, axis=2).mean(axis=1) / corners))

    def tracked(model):
        return nme(np.stack([r.points for r in run(Tracker(model, lm), rendered)]))

    labelled = dataclasses.replace(aam, info={})  # as if its points were hand-placed
    unheld = tracked(labelled)
    free = tracked(aam)
    monkeypatch.setattr(tracker_module, "ANCHOR_FREE", (0.0, 1))  # never free
    held = tracked(aam)
    dlib = nme(np.stack([lm(im).points for im in rendered]))
    print(f"rendered faces: NME unheld {unheld:.4f}, held {held:.4f}, as now {free:.4f}, "
          f"dlib {dlib:.4f}")
    assert unheld < 0.002 and unheld < 0.5 * held and held < dlib
    assert free < 0.002 and free < 0.3 * held
