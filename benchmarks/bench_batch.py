"""Benchmark: ``aamclone batch`` on a LocalCluster against the ``clone`` commands run one after
another.

Run: ``python benchmarks/bench_batch.py [--max-frames 150] [--repeat 1]``.

Eight shared clips (cap12, cap13, lp_d18, lp_d19, lp_d20, lp_d3, lp_d6, lp_d9), their first
``--max-frames`` frames each, onto two targets (lp_d10, lp_d0). The models are built once before
timing (sources from their clips, targets likewise) and given as ``.aam`` files to every
configuration, so what is timed is the jobs: tracking, cloning onto two targets, H.264.

- **serial** (the baseline): ``aamclone clone SRC --source-model S --target T1 --target T2
  --threads 1`` for each clip, one process after another.
- **batch 1x1**: ``run_batch`` with one worker process of one thread (cluster start included).
- **batch 2x1**: two single-threaded workers.

Also: the resident memory of each worker after each of its jobs, and the size of what the
workers send back (pickled results); and ``distributed``'s nanny environment
(``MALLOC_TRIM_THRESHOLD_=65536``) against the batch's own, on a numpy loop run in a worker.

Goals (issue 12): batch 1x1 wall <= 1.1 x serial; batch 2x1 >= 1.6 x faster than batch 1x1;
memory per worker flat over its jobs; results small.
"""

from __future__ import annotations

import argparse
import csv
import os
import pickle
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

from _common import DATA, print_table
from aamclone.batch import BatchOptions, read_jobs, run_batch
from aamclone.model import save_aam
from aamclone.training import build_from_media

SOURCES = ["cap12_edit", "cap13_edit2", "lp_d18", "lp_d19", "lp_d20", "lp_d3", "lp_d6",
           "lp_d9"]
TARGETS = ["lp_d10", "lp_d0"]


def build_models(folder: Path) -> dict[str, Path]:
    paths = {}
    folder.mkdir(parents=True, exist_ok=True)
    for name in SOURCES + TARGETS:
        path = folder / f"{name}.aam"
        paths[name] = path
        if path.is_file():
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model, _, _ = build_from_media(DATA / "videos" / f"{name}.mp4")
        save_aam(model, path)
    return paths


def serial(models: dict[str, Path], out: Path, max_frames: int) -> float:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
           "MKL_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
    t0 = time.perf_counter()
    for name in SOURCES:
        cmd = [sys.executable, "-m", "aamclone", "clone", str(DATA / "videos" / f"{name}.mp4"),
               "--source-model", str(models[name]), "--max-frames", str(max_frames),
               "--threads", "1", "-o", str(out / f"{name}.mp4")]
        for t in TARGETS:
            cmd += ["--target", str(models[t])]
        subprocess.run(cmd, check=True, env=env, capture_output=True)
    return time.perf_counter() - t0


def job_file(models: dict[str, Path], path: Path) -> Path:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["source", "target", "source_model"])
        for name in SOURCES:
            for t in TARGETS:
                w.writerow([DATA / "videos" / f"{name}.mp4", models[t], models[name]])
    return path


def batch(jobs_csv: Path, out: Path, workers: int, max_frames: int):
    t0 = time.perf_counter()
    report = run_batch(read_jobs(jobs_csv, out), out, BatchOptions(max_frames=max_frames),
                       workers=workers, force=True, show_progress=False)
    wall = time.perf_counter() - t0
    if report.count("done") != len(SOURCES) * len(TARGETS):
        raise SystemExit(f"batch failed: {[o.reason for o in report.outputs if o.reason]}")
    return wall, report


def _numpy_loop() -> float:
    """A numpy loop on frame-sized arrays (the allocation pattern of rendering), in seconds."""
    import numpy as np

    a = np.random.default_rng(0).random((300, 400, 3))
    t0 = time.perf_counter()
    for _ in range(300):
        b = a * 1.5 + 2.0
        c = np.sqrt(b) - a
        c.astype(np.float32)
    return time.perf_counter() - t0


def malloc_env(repeat: int = 5) -> tuple[float, float]:
    """The numpy loop in a LocalCluster worker: the nanny's default environment, and the
    batch's (``MALLOC_TRIM_THRESHOLD_`` unset, ``relax_malloc_trim`` run)."""
    from distributed import Client, LocalCluster

    from aamclone.batch import dask_client

    with LocalCluster(n_workers=1, threads_per_worker=1, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        default = statistics.median(client.submit(_numpy_loop, pure=False).result()
                                    for _ in range(repeat))
    with dask_client(None, 1, 1) as client:  # as the batch runs: the variable unset, the plugin on
        ours = statistics.median(client.submit(_numpy_loop, pure=False).result()
                                 for _ in range(repeat))
    return default, ours


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--max-frames", type=int, default=150)
    ap.add_argument("--repeat", type=int, default=1, help="runs of each configuration (median)")
    ap.add_argument("--models", type=Path,
                    help="keep the models in this folder and reuse them (default: built anew)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        print("building the models (not timed) ...", flush=True)
        models = build_models(args.models or tmp / "models")
        jobs_csv = job_file(models, tmp / "jobs.csv")
        walls: dict[str, list[float]] = {"serial": [], "batch 1x1": [], "batch 2x1": []}
        reports = {}
        for r in range(args.repeat):
            walls["serial"].append(serial(models, tmp / f"serial{r}", args.max_frames))
            for label, n in (("batch 1x1", 1), ("batch 2x1", 2)):
                wall, reports[label] = batch(jobs_csv, tmp / f"{label[-3:]}{r}", n,
                                             args.max_frames)
                walls[label].append(wall)
        med = {k: statistics.median(v) for k, v in walls.items()}
        frames = sum(j.frames for j in reports["batch 2x1"].jobs)
        rows = [[k, len(SOURCES), frames, round(v, 1), round(frames / v, 1),
                 round(v / med["serial"], 2), round(med["batch 1x1"] / v, 2)]
                for k, v in med.items()]
        print_table(f"{len(SOURCES)} clips x {len(TARGETS)} targets, first {args.max_frames} "
                    f"frames, median of {args.repeat}; 2-core machine",
                    ["configuration", "jobs", "frames", "wall s", "frames/s",
                     "x serial", "speed-up vs 1x1"], rows)
        mem_rows = []
        for label in ("batch 1x1", "batch 2x1"):
            per: dict[str, list] = {}
            for j in reports[label].jobs:
                per.setdefault(j.worker, []).append(j)
            for w, jobs in per.items():
                mem_rows.append([label, w, len(jobs), " ".join(f"{j.rss_mb:.0f}" for j in jobs),
                                 round(max(j.peak_rss_mb for j in jobs))])
        print_table("worker memory (MiB)", ["configuration", "worker", "jobs",
                                            "RSS after each job", "peak RSS"], mem_rows)
        sizes = [len(pickle.dumps(j)) for j in reports["batch 2x1"].jobs]
        print(f"\nresult sent back per job: median {statistics.median(sizes):.0f} bytes "
              f"(max {max(sizes)})")
        default, ours = malloc_env()
        print_table("numpy loop in a worker (300 x 3 ops on 300x400x3 float64), median of 5",
                    ["worker environment", "s", "x ours"],
                    [["nanny default (MALLOC_TRIM_THRESHOLD_=65536)", round(default, 3),
                      round(default / ours, 2)],
                     ["aamclone batch (unset; relax_malloc_trim)", round(ours, 3), 1.0]])
        per_core = frames / med["batch 2x1"] / 2
        print(f"\nthroughput: {per_core:.1f} frames/s per core (2 targets each, H.264): a "
              f"{args.max_frames}-frame clip onto 2 targets every "
              f"{args.max_frames / per_core:.1f} s per core")
        ok1 = med["batch 1x1"] <= 1.1 * med["serial"]
        ok2 = med["batch 1x1"] / med["batch 2x1"] >= 1.6
        print(f"goals: batch 1x1 <= 1.1 x serial: {'ok' if ok1 else 'MISSED'}; "
              f"2x1 >= 1.6 x 1x1: {'ok' if ok2 else 'MISSED'}")


if __name__ == "__main__":
    main()
