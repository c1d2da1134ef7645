"""``aamclone batch``: clone many sources onto many targets from a job file, on Dask."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import AamcloneError
from ._common import add_mapping_options, add_tracking_options, clone_settings, tracking_kwargs


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "batch",
        help="clone many videos onto many targets from a job file, on Dask",
        description=(
            "Run a job file: a CSV with a header and one row per source-target pair, columns "
            "source and target (a video, a folder of photos, a photo or an .aam), optional "
            "method, gain, head_motion, output (default OUT_DIR/<source stem>_<target "
            "stem>.mp4) and source_model. Relative paths are taken from the job file's folder "
            "(output from OUT_DIR). Rows that share a source make one job: the source is "
            "tracked once. Target models are built once and shared. Without --scheduler a "
            "LocalCluster runs on this machine. Finished outputs are skipped on a rerun; rows "
            "that fail are written to OUT_DIR/failed.csv with their reason (a job file: run it "
            "again once fixed) and the command exits 1. Every row of this run is in "
            "OUT_DIR/summary.csv."
        ),
    )
    p.add_argument("jobs", metavar="JOBS.csv", help="the job file")
    p.add_argument("-o", "--output", required=True, metavar="OUT_DIR",
                   help="folder of the outputs")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="an existing Dask scheduler (e.g. tcp://host:8786; default: a "
                   "LocalCluster here)")
    p.add_argument("--workers", type=int,
                   help="LocalCluster worker processes (default: one per core)")
    p.add_argument("--threads", type=int, default=1,
                   help="threads each job may use (BLAS, OpenCV, numba, rendering; default 1)")
    p.add_argument("--force", action="store_true", help="redo rows that are done")
    p.add_argument("--evaluate", action="store_true",
                   help="measure every output as 'aamclone evaluate' does (mouth-opening "
                   "correlation and amplitude, identity, sharpness) on about 60 of its frames")
    add_mapping_options(p)
    p.add_argument("--max-frames", type=int, help="clone at most this many frames of a source")
    p.add_argument("--crf", type=int, default=20, help="H.264 quality (lower is better; 20)")
    p.add_argument("--preset", default="ultrafast", help="x264 preset (default ultrafast)")
    add_tracking_options(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from ..batch import BatchOptions, format_report, read_jobs, run_batch

    if args.workers is not None and args.workers < 1:
        raise AamcloneError(f"--workers must be at least 1, got {args.workers}")
    if args.threads < 1:
        raise AamcloneError(f"--threads must be at least 1, got {args.threads}")
    jobs = read_jobs(args.jobs, args.output)
    options = BatchOptions(settings=clone_settings(args), tracking=tracking_kwargs(args),
                           max_frames=args.max_frames, crf=args.crf, preset=args.preset,
                           threads=args.threads, evaluate=args.evaluate)
    n_rows = sum(len(j.rows) for j in jobs)
    where = args.scheduler or "a LocalCluster"
    print(f"{args.jobs}: {n_rows} outputs from {len(jobs)} sources; running on {where}")
    report = run_batch(jobs, Path(args.output), options, scheduler=args.scheduler,
                       workers=args.workers, force=args.force)
    print(format_report(report, evaluate=args.evaluate))
    done, skipped, failed = (report.count(s) for s in ("done", "skipped", "failed"))
    print(f"\n{done} written, {skipped} already done (skipped), {failed} failed, in "
          f"{report.wall_s:.1f} s; summary: {report.summary_csv}")
    if failed:
        print(f"{failed} of {n_rows} outputs failed; their rows and reasons: "
              f"{report.failed_csv}")
        return 1
    return 0
