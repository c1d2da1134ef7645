"""Running a job file on Dask: a LocalCluster on this machine, or an existing cluster.

One task per target that must be built (its model kept under ``OUT_DIR/.aamclone/targets``,
shared by every job that clones onto it) and one task per source (tracked once, cloned onto all
its targets). What comes back to the client is small: paths and figures, never frames.
"""

from __future__ import annotations

import contextlib
import csv
import io
import logging
import math
import os
import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import dask
from distributed import Client, LocalCluster, as_completed, get_worker
from distributed.scheduler import KilledWorker

from .._atomic import atomic_output
from .._progress import Progress
from ..errors import AamcloneError
from ..video import open_frames
from ._jobs import COLUMNS, Job, JobRow, clear_partial, is_done
from ._worker import (
    BatchOptions,
    JobResult,
    OutputResult,
    WorkerSetup,
    build_target,
    run_job,
    target_cache_path,
)

FRAMES_TOPIC = "aamclone-batch-frames"


@dataclass
class BatchReport:
    """What a batch did: every row's :class:`OutputResult` (in job-file order), the jobs that
    ran, and where the failures and the summary were written."""

    outputs: list[OutputResult]
    jobs: list[JobResult] = field(default_factory=list)
    wall_s: float = 0.0
    workers: int = 0
    failed_csv: Path | None = None
    summary_csv: Path | None = None

    def count(self, status: str) -> int:
        return sum(o.status == status for o in self.outputs)


def _job_task(job: Job, rows: list[JobRow], targets: dict, options: BatchOptions) -> JobResult:
    """The task of one source on a worker (frames cloned are logged to the client's bar)."""
    worker = get_worker()
    return run_job(job, targets, options, rows,
                   on_frames=lambda n: worker.log_event(FRAMES_TOPIC, {"frames": int(n)}))


@contextlib.contextmanager
def dask_client(scheduler: str | None, workers: int, threads: int) -> Iterator[object]:
    """A client of the cluster at ``scheduler``, or of a LocalCluster of ``workers`` processes
    (one job at a time each), its workers set up by :class:`WorkerSetup`."""
    with contextlib.ExitStack() as stack:
        log = logging.getLogger("distributed")
        stack.callback(log.setLevel, log.level)
        log.setLevel(logging.ERROR)  # its INFO lines would bury the progress and the table
        if scheduler:
            try:
                client = stack.enter_context(Client(scheduler, timeout="20s"))
            except (OSError, TimeoutError) as exc:
                raise AamcloneError(f"cannot reach the Dask scheduler at {scheduler} "
                                    f"({exc})") from None
        else:
            env = "distributed.nanny.pre-spawn-environ"
            t = str(threads)
            # The nanny's MALLOC_TRIM_THRESHOLD_ slows numpy (see relax_malloc_trim); the
            # thread counts reach the libraries before they start their pools.
            stack.enter_context(dask.config.set({
                f"{env}.MALLOC_TRIM_THRESHOLD_": None, f"{env}.OMP_NUM_THREADS": t,
                f"{env}.MKL_NUM_THREADS": t, f"{env}.OPENBLAS_NUM_THREADS": t,
                f"{env}.NUMBA_NUM_THREADS": t,
            }))
            # A nanny writes these into this process's environment before it spawns its
            # worker (and again for a respawn), and leaves them: the caller's numba would then
            # refuse to compile anything ("Cannot set NUMBA_NUM_THREADS to a different value
            # once the threads have been launched"). Put them back when the workers are up,
            # and at the end.
            saved = {k: os.environ.get(k) for k in dask.config.get(env)}
            stack.callback(_restore_environ, saved)
            cluster = stack.enter_context(LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True,
                dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR))
            _restore_environ(saved)
            client = stack.enter_context(Client(cluster))
        client.register_plugin(WorkerSetup())
        yield client


def _restore_environ(saved: dict[str, str | None]) -> None:
    """Set these environment variables back to ``saved`` (None: unset)."""
    for key, value in saved.items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value


def _frames_of(job: Job, max_frames: int | None) -> int | None:
    try:
        with open_frames(job.source) as f:
            n = f.n_frames
    except (AamcloneError, OSError):
        return None
    if n is not None and max_frames:
        n = min(n, max_frames)
    return n


def run_batch(jobs: list[Job], out_dir: str | Path, options: BatchOptions, *,
              scheduler: str | None = None, workers: int | None = None, force: bool = False,
              show_progress: bool | None = None) -> BatchReport:
    """Run ``jobs`` (from :func:`read_jobs`) into ``out_dir``.

    Rows whose output is done (a record of the same inputs and settings beside it) are skipped
    unless ``force``. Without ``scheduler`` a LocalCluster of ``workers`` processes (default:
    one per core) runs them. Writes ``out_dir/summary.csv`` and, when a row failed,
    ``out_dir/failed.csv`` (a job file of the failed rows with a ``reason`` column).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    results: dict[int, OutputResult] = {}
    pending: list[tuple[Job, list[JobRow]]] = []
    for job in jobs:
        todo = []
        for row in job.rows:
            if not force and is_done(row, options.row_settings(row)):
                results[row.line] = OutputResult(row, "skipped")
            else:
                todo.append(row)
        if todo:
            pending.append((job, todo))
    report = BatchReport([])
    if pending:
        n_workers = workers or os.cpu_count() or 1
        report.workers = n_workers
        try:
            report.jobs = _submit(pending, out_dir, options, scheduler, n_workers,
                                  show_progress)
        except BaseException:
            if not scheduler:
                # Interrupted: the LocalCluster's workers were stopped mid-write; what they
                # had written goes (an existing cluster's workers may still be writing).
                for _, rows in pending:
                    for row in rows:
                        clear_partial(row)
            raise
        for jr in report.jobs:
            for o in jr.outputs:
                results[o.row.line] = o
    report.outputs = [results[line] for line in sorted(results)]
    report.wall_s = time.perf_counter() - t0
    report.failed_csv = _write_failed(report, out_dir)
    report.summary_csv = _write_summary(report, out_dir)
    return report


def _submit(pending, out_dir: Path, options: BatchOptions, scheduler, workers: int,
            show_progress) -> list[JobResult]:
    cache_dir = out_dir / ".aamclone" / "targets"
    cache_dir.mkdir(parents=True, exist_ok=True)
    run = uuid.uuid4().hex[:8]
    total = [_frames_of(job, options.max_frames) for job, _ in pending]
    n_jobs = len(pending)
    lock = threading.Lock()
    done_jobs = [0]

    with dask_client(scheduler, workers, options.threads) as client, \
            Progress(None if None in total else sum(total), "batch",
                     enabled=show_progress) as bar:

        def note() -> str:
            return f"{done_jobs[0]}/{n_jobs} jobs"

        def on_frames(event) -> None:
            _, msg = event
            with lock:
                bar.update(int(msg.get("frames", 0)), note=note())

        client.subscribe_topic(FRAMES_TOPIC, on_frames)
        builds: dict[Path, object] = {}
        for _, rows in pending:
            for row in rows:
                t = row.target
                if t.suffix.lower() == ".aam" or t in builds:
                    continue
                cache = target_cache_path(t, cache_dir)
                builds[t] = ("ok", str(cache)) if cache.is_file() else client.submit(
                    build_target, t, cache, options.threads, pure=False,
                    key=f"aamclone-target-{cache.stem}-{run}")
        futures = {}
        for k, (job, rows) in enumerate(pending):
            targets = {r.target: builds[r.target] for r in rows if r.target in builds}
            # The longest sources first, so that no worker is left with a long one at the end.
            fut = client.submit(_job_task, job, rows, targets, options, pure=False,
                                key=f"aamclone-job-{k}-{job.source.stem}-{run}",
                                priority=(total[k] or 0) * n_jobs + n_jobs - k)
            futures[fut] = (job, rows)
        out = []
        for fut in as_completed(futures):
            job, rows = futures[fut]
            try:
                jr = fut.result()
            except Exception as exc:  # noqa: BLE001 - a job's failure is its rows' reason
                jr = JobResult(job.source, [OutputResult(r, "failed", _task_failure(exc))
                                            for r in rows])
            out.append(jr)
            with lock:
                done_jobs[0] += 1
                bar.update(0, note=note())
        client.unsubscribe_topic(FRAMES_TOPIC)
    return out


def _task_failure(exc: BaseException) -> str:
    if isinstance(exc, KilledWorker):
        return ("the workers running this job died each time it was tried (out of memory, "
                "or killed)")
    return f"{type(exc).__name__}: {exc}"


def _write_failed(report: BatchReport, out_dir: Path) -> Path | None:
    """``failed.csv``: the failed rows as a job file, with their reason (or none, removed)."""
    path = out_dir / "failed.csv"
    failed = [o for o in report.outputs if o.status == "failed"]
    if not failed:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
        return None
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=[*COLUMNS, "reason"], lineterminator="\n")
    w.writeheader()
    for o in failed:
        w.writerow({**o.row.as_csv(), "output": str(o.row.output), "reason": o.reason})
    with atomic_output(path) as tmp:
        tmp.write_text(buf.getvalue())
    return path


#: summary.csv's columns of an ``--evaluate`` run.
EVALUATION_COLUMNS = ("mouth_open_r", "mouth_open_amp", "recognised_as_target", "sharpness")


def _job_of(report: BatchReport) -> dict[int, JobResult]:
    return {o.row.line: jr for jr in report.jobs for o in jr.outputs}


def _write_summary(report: BatchReport, out_dir: Path) -> Path:
    """``summary.csv``: a line per row of this run (skipped ones too)."""
    jobs = _job_of(report)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["source", "target", "output", "status", "frames", "fps", "job_s", "worker",
                "worker_rss_mb", *EVALUATION_COLUMNS, "reason"])
    for o in report.outputs:
        jr = jobs.get(o.row.line)
        ev = o.evaluation or {}
        w.writerow([o.row.source, o.row.target, o.row.output, o.status, o.frames or "",
                    _fmt(jr.fps if jr and o.status == "done" else None, 1),
                    _fmt(jr.wall_s if jr else None, 1),
                    jr.worker if jr else "", _fmt(jr.rss_mb if jr else None, 0),
                    *[_fmt(ev.get(c), 3) for c in EVALUATION_COLUMNS], o.reason])
    path = out_dir / "summary.csv"
    with atomic_output(path) as tmp:
        tmp.write_text(buf.getvalue())
    return path


def _fmt(x, digits: int) -> str:
    return "" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def format_report(report: BatchReport, evaluate: bool = False) -> str:
    """The summary table: a line per row, then per worker its jobs and memory."""
    jobs = _job_of(report)
    head = ["source", "target", "status", "frames", "fps", "job s"]
    if evaluate:
        head += ["mouth-open r", "amp", "as target", "sharpness"]
    lines = []
    for o in report.outputs:
        jr = jobs.get(o.row.line)
        cells = [o.row.source.name, o.row.target.name, o.status, str(o.frames or "-"),
                 _fmt(jr.fps, 1) if jr and o.status == "done" else "-",
                 _fmt(jr.wall_s, 1) if jr else "-"]
        if evaluate:
            ev = o.evaluation or {}
            cells += [_fmt(ev.get("mouth_open_r"), 2) or "-",
                      _fmt(ev.get("mouth_open_amp"), 2) or "-",
                      (_fmt(100 * ev["recognised_as_target"], 0) + "%")
                      if ev.get("recognised_as_target") is not None
                      and math.isfinite(ev["recognised_as_target"]) else "-",
                      _fmt(ev.get("sharpness"), 2) or "-"]
        lines.append(cells)
    widths = [max(len(h), *(len(c[i]) for c in lines)) for i, h in enumerate(head)]
    table = ["  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True))]
    table.append("-" * len(table[0]))
    for cells, o in zip(lines, report.outputs, strict=True):
        row = "  ".join(c.ljust(w) for c, w in zip(cells, widths, strict=True))
        table.append(row + (f"  {o.reason}" if o.reason else ""))
    per_worker: dict[str, list[JobResult]] = {}
    for jr in report.jobs:
        if jr.worker:
            per_worker.setdefault(jr.worker, []).append(jr)
    if per_worker:
        table.append("")
        table.append("worker                 jobs  frames  RSS after each job (MiB)   peak RSS")
        for name, jrs in sorted(per_worker.items()):
            rss_all = [_fmt(j.rss_mb, 0) for j in jrs]
            rss = " ".join(rss_all if len(rss_all) <= 8 else [*rss_all[:3], "...", *rss_all[-3:]])
            table.append(f"{name:<22} {len(jrs):>4}  {sum(j.frames for j in jrs):>6}  "
                         f"{rss:<25}  {_fmt(max(j.peak_rss_mb for j in jrs), 0)} MiB")
    return "\n".join(table)
