"""Benchmark the AAM fitters against menpofit, and tracking against dlib, on real data.

Run: ``python benchmarks/bench_fit.py`` (from the repository root; ``--quick`` for fewer cases,
``--no-menpo`` to skip menpofit).

1. Fitting (IMM frontal faces): for each of the first persons, a model from 9 images; the 10th
   image is fitted from its true shape perturbed by fixed-seed similarities. Our fitters and
   menpofit 0.7.1's ``LucasKanadeAAMFitter`` (project-out IC, alternating IC, Wiberg IC) on a
   ``HolisticAAM`` of the same grey images and landmarks, with the same numbers of shape and
   appearance components and a reference frame of about the same pixel count, single scale,
   from the same starts. menpofit runs in its own venv (``benchmarks/.venv-menpo``, created on
   first use: ``menpofit==0.7.1 menpo numpy<2 scipy<1.14``), fed through a temporary ``.npz``,
   answering in JSON. Errors are mean point errors in pixels against the IMM annotation.
2. Tracking (``lp_d6.mp4``): a model from 15 frames outside the tracked range, 150 frames
   tracked with each fitter and start (``init``), error against dlib's landmarks detected
   independently on every frame (a pseudo-ground truth, not human annotation), normalised by the
   inter-ocular distance; and dlib's own time.
3. Tracking against **ground truth** (``--truth``, or with the rest): the same model of lp_d6,
   each of the same 150 frames rendered by the model itself at the parameters that project
   dlib's points on that frame (real motion, real surroundings; the face is the model's, so its
   68 points are known exactly). Tracked with and without the landmarker anchor and the HOG
   verification, from the landmarker or from the previous fit, and dlib alone (detector and
   predictor on every frame). NME: mean point error over the distance between the outer eye
   corners (the ground truth's). Cost: median milliseconds a frame, and over dlib's shape
   predictor alone in dlib's boxes, timed on each frame just before the tracker's step (the
   median of the frames' ratios; issue 33's goal: <= 1.3). Last, issue 33's *automatic*
   models: a new model of the rendered face from dlib's points on 15 other rendered frames
   (as ``aamclone build`` makes one from video), tracking the same frames, held and unheld;
   and that model rebuilt once from its own fits of its 15 frames (self-training; the goal:
   NME <= 0.9 x dlib's).

Which numbers are what: table 1 is against human annotation (IMM), table 2 against dlib's own
points (pseudo-labels: a tracker that agrees with dlib scores well whether or not dlib is
right), table 3 against exact points (the rendered faces').
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import cv2
import numpy as np

from aamclone.fit import ProjectOutFitter, SimultaneousFitter, Tracker
from aamclone.landmarks import read_landmarks
from aamclone.model import build_aam
from aamclone.video import read_image

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
VENV = ROOT / "benchmarks" / ".venv-menpo"
MENPO_PKGS = ["menpofit==0.7.1", "menpo", "numpy<2", "scipy<1.14"]


def load_imm(name: str) -> tuple[np.ndarray, np.ndarray]:
    d = DATA / "imm_frontal"
    return read_image(d / "images" / f"{name}.jpg"), read_landmarks(d / "asf" / f"{name}.asf")


def perturb(points: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    c = points.mean(axis=0)
    a = np.deg2rad(rng.uniform(-4, 4))
    s = 1 + rng.uniform(-0.04, 0.04)
    rot = s * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return (points - c) @ rot.T + c + rng.uniform(-1, 1, 2) * 0.05 * np.ptp(points[:, 0])


def ensure_menpo() -> Path | None:
    python = VENV / "bin" / "python"
    if not python.exists():
        print(f"creating {VENV} (menpofit 0.7.1) ...", flush=True)
        subprocess.run([sys.executable, "-m", "venv", str(VENV)], check=True)
        r = subprocess.run([str(python), "-m", "pip", "install", "-q", *MENPO_PKGS])
        if r.returncode != 0:
            print("menpofit could not be installed; skipping it")
            return None
    r = subprocess.run([str(python), "-c", "import menpofit"], capture_output=True)
    return python if r.returncode == 0 else None


def fitting_benchmark(persons: list[int], starts: int, use_menpo: bool, max_iters: int) -> None:
    warnings.simplefilter("ignore")
    n_pixels = 10_000
    rng = np.random.default_rng(0)
    cases = []
    for person in persons:
        data = [load_imm(f"{person:02d}_{i:02d}") for i in range(1, 11)]
        aam = build_aam([d[0] for d in data[:9]], [d[1] for d in data[:9]], grey=True)
        image, truth = data[9]
        inits = np.stack([perturb(truth, rng) for _ in range(starts)])
        cases.append((aam, data, image, truth, inits))
    ours = {}
    variants = [
        ("project-out", ProjectOutFitter, None),
        ("simultaneous (alternating)", SimultaneousFitter, None),
        ("project-out, coarse-to-fine", ProjectOutFitter, 0.5),
        ("simultaneous, coarse-to-fine", SimultaneousFitter, 0.5),
    ]
    for name, cls, coarse in variants:
        ms, err, start_err = [], [], []
        for aam, _, image, truth, inits in cases:
            fitter = cls(aam, n_pixels=n_pixels, coarse=coarse)
            fitter.fit(image, inits[0], max_iters=max_iters)  # warm (numba, caches)
            for init in inits:
                r = fitter.fit(image, init, max_iters=max_iters)
                ms.append(r.fit_ms)
                err.append(np.linalg.norm(r.points - truth, axis=1).mean())
                start_err.append(np.linalg.norm(init - truth, axis=1).mean())
        ours[name] = (np.median(ms), np.mean(err), np.median(err), np.mean(start_err))

    menpo = None
    if use_menpo:
        python = ensure_menpo()
        if python is not None:
            with tempfile.TemporaryDirectory() as tmp:
                arrays = {"n_cases": len(cases), "max_iters": max_iters}
                a0 = cases[0][0]
                arrays["n_shape"] = a0.shape_model.n_params
                arrays["n_appearance"] = a0.appearance_model.n_params
                # menpofit scales the reference shape to this diagonal; pick the one giving
                # about ``n_pixels`` pixels inside the mesh, as our frame has.
                box = np.ptp(a0.frame.points, axis=0)
                arrays["diagonal"] = int(np.hypot(*box) * np.sqrt(n_pixels / a0.frame.n_pixels))
                for k, (_, data, image, truth, inits) in enumerate(cases):
                    grey = [cv2.cvtColor(d[0], cv2.COLOR_RGB2GRAY) for d in data[:9]]
                    arrays[f"train_images_{k}"] = np.stack(grey)
                    arrays[f"train_shapes_{k}"] = np.stack([d[1] for d in data[:9]])
                    arrays[f"test_image_{k}"] = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
                    arrays[f"test_truth_{k}"] = truth
                    arrays[f"inits_{k}"] = inits
                inp, out = os.path.join(tmp, "in.npz"), os.path.join(tmp, "out.json")
                np.savez(inp, **arrays)
                script = ROOT / "benchmarks" / "menpo_fit.py"
                r = subprocess.run([str(python), str(script), inp, out])
                if r.returncode == 0:
                    with open(out) as f:
                        menpo = json.load(f)
    print(
        f"\n== Fitting: IMM persons {persons}, {starts} perturbed starts each, "
        f"{n_pixels} px frame, max {max_iters} iterations =="
    )
    print(f"start error: mean {np.mean([v[3] for v in ours.values()]):.2f} px")
    print(
        f"{'algorithm':34s} {'median ms':>10s} {'mean err':>9s} {'median err':>10s} "
        f"{'x faster vs menpofit':>21s}"
    )
    match = {
        "project-out": "project-out",
        "simultaneous (alternating)": "alternating",
        "project-out, coarse-to-fine": "project-out",
        "simultaneous, coarse-to-fine": "alternating",
    }
    for name, (ms, mean_err, med_err, _) in ours.items():
        ratio = ""
        if menpo is not None:
            ratio = f"{np.median(menpo[match[name]]['ms']) / ms:.0f}x vs {match[name]}"
        print(f"ours: {name:28s} {ms:10.2f} {mean_err:9.2f} {med_err:10.2f} {ratio:>21s}")
    if menpo is not None:
        for name in ("project-out", "alternating", "wiberg"):
            v = menpo[name]
            print(
                f"menpofit: {name + ' IC':24s} {np.median(v['ms']):10.2f} "
                f"{np.mean(v['err']):9.2f} {np.median(v['err']):10.2f}"
            )
    else:
        print("menpofit: not run")


TRACK_VIDEO = DATA / "videos" / "lp_d6.mp4"
TRACK_START = 400


def tracking_model(count: int):
    """lp_d6's model from 15 frames outside the tracked range (dlib's points, so held to the
    landmarker like any model built from video), and the landmarker."""
    from aamclone.landmarks import DlibLandmarker
    from aamclone.video import read_frames

    lm = DlibLandmarker(verify=False)
    outside = [i for i in range(1000) if not TRACK_START - 10 <= i < TRACK_START + count + 10]
    train_idx = [outside[int(k)] for k in np.linspace(0, len(outside) - 1, 15)]
    train = read_frames(TRACK_VIDEO, train_idx)
    warnings.simplefilter("ignore")
    aam = build_aam([f.image for f in train], [lm.require(f.image).points for f in train],
                    info={"landmarker": "dlib"})
    return aam, lm


def tracking_benchmark(count: int) -> None:
    from aamclone.landmarks import interocular_distance
    from aamclone.video import read_frames

    video, start = TRACK_VIDEO, TRACK_START
    aam, lm = tracking_model(count)
    frames = [f.image for f in read_frames(video, list(range(start, start + count)))]
    truth, det_ms, pred_ms = [], [], []
    for image in frames:
        t0 = time.perf_counter()
        found = lm(image)
        det_ms.append((time.perf_counter() - t0) * 1e3)
        truth.append(found.points)
        t0 = time.perf_counter()
        lm(image, found.box)
        pred_ms.append((time.perf_counter() - t0) * 1e3)
    truth = np.stack(truth)
    iod = interocular_distance(truth)
    print(
        f"\n== Tracking: lp_d6.mp4 frames {start}-{start + count - 1}, error vs dlib "
        "(pseudo-ground truth) / inter-ocular distance =="
    )
    print(
        f"dlib: detect + predict median {np.median(det_ms):.1f} ms, predictor in a box "
        f"{np.median(pred_ms):.2f} ms"
    )
    print(
        f"{'fitter':14s} {'init':11s} {'median err':>10s} {'p95 err':>8s} {'median ms':>10s} "
        f"{'p95 ms':>7s} {'redetections':>13s}"
    )
    for fitter in ("project-out", "simultaneous"):
        for init in ("previous", "landmarker"):
            tracker = Tracker(aam, lm, fitter=fitter, init=init)
            res = [tracker.track(im) for im in frames]
            err = (
                np.array(
                    [
                        np.linalg.norm(r.points - t, axis=1).mean()
                        for r, t in zip(res, truth, strict=False)
                    ]
                )
                / iod
            )
            ms = np.array([r.track_ms for r in res[1:]])
            redet = sum(r.status == "redetected" for r in res)
            print(
                f"{fitter:14s} {init:11s} {np.median(err):10.4f} "
                f"{np.percentile(err, 95):8.4f} {np.median(ms):10.2f} "
                f"{np.percentile(ms, 95):7.2f} {redet:13d}"
            )


def ground_truth_benchmark(count: int) -> None:
    from aamclone.landmarks import DlibLandmarker

    start = TRACK_START
    aam, lm = tracking_model(count)
    frames, truth = rendered(aam, lm, list(range(start, start + count)))
    truth = np.stack(truth)
    corners = np.linalg.norm(truth[:, 36] - truth[:, 45], axis=1)

    def nme(points: np.ndarray) -> np.ndarray:
        return np.linalg.norm(points - truth, axis=2).mean(axis=1) / corners

    dlib_pts, boxes = [], []
    for image in frames:
        found = lm(image)
        dlib_pts.append(found.points if found is not None else np.full((68, 2), np.nan))
        boxes.append(None if found is None else found.box)
    timed = _TimedAgainstPredictor(lm, frames, boxes)
    rows = [("dlib alone (detect + predict)", nme(np.stack(dlib_pts)), None)]
    for init, anchor, verify in (("landmarker", None, False), ("landmarker", None, True),
                                 ("landmarker", 0.0, False), ("landmarker", 0.0, True),
                                 ("previous", 0.0, False)):
        tracker = Tracker(aam, DlibLandmarker(verify=verify), init=init, anchor=anchor)
        label = f"init={init}, anchor {'default' if anchor is None else f'{anchor:g}'}"
        rows.append((f"{label}, verify {'on' if verify else 'off'}", *timed(tracker, nme)))
    rows += automatic_model_rows(aam, lm, start, frames, nme, timed)
    print(f"\n== Tracking against ground truth: lp_d6's model rendering itself on frames "
          f"{start}-{start + count - 1} ({len(frames)} frames); NME over the outer eye corners ==")
    print(f"dlib's shape predictor alone in dlib's boxes: median {timed.median_ms():.2f} ms "
          "(timed on each frame just before the tracker, in every row)")
    print(f"{'tracker':52s} {'median NME':>10s} {'mean NME':>9s} {'p95 NME':>8s} "
          f"{'median ms':>10s} {'x predictor':>11s}")
    for label, err, ms in rows:
        # The ratio frame by frame (each frame's two costs in the same state), its median.
        tail = (f"{np.median(ms[0]):10.2f} {np.median(ms[0] / ms[1]):11.2f}"
                if ms is not None else f"{'':10s} {'':11s}")
        print(f"{label:52s} {np.nanmedian(err):10.4f} {np.nanmean(err):9.4f} "
              f"{np.nanpercentile(err, 95):8.4f} {tail}")


def rendered(aam, lm, indices: list[int]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Frames of TRACK_VIDEO with ``aam``'s face rendered at the parameters projecting dlib's
    points on each (real motion and surroundings), and the rendered faces' exact points."""
    from aamclone.model import AAMParams
    from aamclone.video import read_frames

    frames, truth = [], []
    for f in read_frames(TRACK_VIDEO, indices):
        found = lm(f.image)
        if found is None:
            continue
        params = aam.project(f.image, found.points)
        image = f.image.copy()
        aam.render(AAMParams(params.pose, params.p, params.lam), image)
        frames.append(image)
        truth.append(aam.shape_in_image(params))
    return frames, truth


class _TimedAgainstPredictor:
    """Tracks ``frames`` with a tracker, timing on each frame dlib's shape predictor alone in
    dlib's own box (``boxes``) just before the tracker's step: the two costs are measured in the
    same state of the machine (its speed drifts by tens of percent within a run, as other work
    comes and goes), and their ratio is issue 33's cost goal."""

    def __init__(self, lm, frames: list[np.ndarray], boxes: list) -> None:
        self.lm, self.frames, self.boxes = lm, frames, boxes
        self.all_ms: list[float] = []

    def __call__(self, tracker, nme) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
        """(NME a frame, (tracker ms, predictor ms) a frame after the first)."""
        points, track_ms, pred_ms = [], [], []
        for k, (image, box) in enumerate(zip(self.frames, self.boxes, strict=True)):
            if box is not None:
                t0 = time.perf_counter()
                self.lm.fit(image, box)
                ms = (time.perf_counter() - t0) * 1e3
            result = tracker.track(image)
            points.append(result.points)
            if k and box is not None:
                pred_ms.append(ms)
                track_ms.append(result.track_ms)
        self.all_ms += pred_ms
        return nme(np.stack(points)), (np.array(track_ms), np.array(pred_ms))

    def median_ms(self) -> float:
        return float(np.median(self.all_ms))


def automatic_model_rows(aam, lm, start: int, frames: list[np.ndarray], nme,
                         timed: _TimedAgainstPredictor) -> list:
    """Issue 33's automatic models on the same ground truth: a new model of the rendered face
    built from dlib's points on 15 rendered frames before the scored ones (as ``aamclone
    build`` builds from video), tracking the scored frames; and the same model rebuilt once
    from its own fits of its 15 frames (self-training)."""
    from aamclone.fit import ProjectOutFitter
    from aamclone.landmarks import DlibLandmarker

    train, _ = rendered(aam, lm, list(range(start - 150, start, 10)))
    points = [lm.require(im).points for im in train]
    rows = []
    for label in ("automatic model", "automatic model rebuilt from its fits"):
        model = build_aam(train, points, info={"landmarker": "dlib"})
        for anchor in (None, 0.0):
            tracker = Tracker(model, DlibLandmarker(verify=False), anchor=anchor)
            rows.append((f"{label}, anchor {'default' if anchor is None else f'{anchor:g}'}",
                         *timed(tracker, nme)))
        fitter = ProjectOutFitter(model, n_pixels=10000)
        points = [fitter.fit(im, q, max_iters=30).points for im, q in zip(train, points,
                                                                           strict=True)]
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer persons and frames")
    parser.add_argument("--no-menpo", action="store_true", help="skip menpofit")
    parser.add_argument("--truth", action="store_true",
                        help="only the ground-truth tracking table (3)")
    args = parser.parse_args()
    count = 60 if args.quick else 150
    if not args.truth:
        persons = [1, 2] if args.quick else [1, 2, 3, 4]
        fitting_benchmark(persons, 3 if args.quick else 5, not args.no_menpo, max_iters=30)
        tracking_benchmark(count)
    ground_truth_benchmark(count)


if __name__ == "__main__":
    main()
