"""What runs on a batch worker: a target's model built once, and one job (a source and all its
targets) cloned as ``aamclone clone`` clones it.

These functions need no Dask: :func:`run_job` runs a job in this process, and the Dask tasks of
``_run`` are thin wrappers of it.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import hashlib
import json
import os
import resource
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import psutil
from distributed import WorkerPlugin

from .. import __version__
from .._atomic import remove_partial
from .._threads import hold_threads
from ..clone import check_compatible
from ..errors import AamcloneError
from ..evaluate import FaceMemo, evaluate_clone, target_real_frames
from ..fit import ReplayTracker, default_tracker
from ..model import load_aam
from ..session import ClonePipeline, CloneSession, CloneSettings, VideoSink
from ..training import build_from_media, model_from, save_model
from ..video import count_frames, open_frames
from ._jobs import Job, JobRow, clear_partial, input_stamp, write_record


@dataclass(frozen=True)
class BatchOptions:
    """The options of every row that does not set its own (``aamclone clone``'s options).

    ``settings`` are the clone's (a row may set its own ``method``, ``gain`` and
    ``head_motion``: :data:`~aamclone.batch.ROW_SETTINGS`), ``tracking``
    :func:`~aamclone.fit.default_tracker`'s options. ``threads`` is what each job may use;
    ``evaluate`` measures every output with :func:`~aamclone.evaluate.evaluate_clone` on about
    ``evaluate_frames`` of its frames.
    """

    settings: CloneSettings = field(default_factory=CloneSettings)
    tracking: dict = field(default_factory=dict)
    max_frames: int | None = None
    crf: int = 20
    preset: str = "ultrafast"
    threads: int = 1
    evaluate: bool = False
    evaluate_frames: int = 60

    def clone_settings(self, row: JobRow) -> CloneSettings:
        """The clone's settings of ``row``: the batch's, with those the row sets."""
        return self.settings.replace(**row.settings())

    def row_settings(self, row: JobRow) -> dict:
        """Everything that decides ``row``'s output, as plain JSON values (its record's;
        ``clone``: :meth:`clone_settings` as :meth:`CloneSettings.as_dict` gives them)."""
        settings = {"clone": self.clone_settings(row).as_dict(), "tracking": self.tracking,
                    "max_frames": self.max_frames, "crf": self.crf, "preset": self.preset}
        return json.loads(json.dumps(settings))


@dataclass
class OutputResult:
    """What became of one row: ``status`` is ``done``, ``skipped`` (done by an earlier run) or
    ``failed`` (with ``reason``)."""

    row: JobRow
    status: str
    reason: str = ""
    frames: int = 0
    evaluation: dict | None = None


@dataclass
class JobResult:
    """One job's outcome: small figures, never frames (they travel back to the client)."""

    source: Path
    outputs: list[OutputResult]
    frames: int = 0
    fps: float = float("nan")  # while streaming (as ``aamclone clone`` prints it)
    build_s: float = 0.0  # loading and building the models
    clone_s: float = 0.0  # cloning, setting up and finishing the files included
    worker: str = ""
    rss_mb: float = float("nan")  # the worker's resident memory after the job
    peak_rss_mb: float = float("nan")  # its peak since it started

    @property
    def wall_s(self) -> float:
        return self.build_s + self.clone_s


# -- the worker process --------------------------------------------------------------------

#: glibc's mallopt parameters.
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3


def relax_malloc_trim() -> bool:
    """Undo a small ``MALLOC_TRIM_THRESHOLD_`` in this process (glibc only).

    ``distributed``'s nanny sets ``MALLOC_TRIM_THRESHOLD_=65536`` for its workers, so that freed
    memory returns to the system. Setting it also fixes glibc's mmap threshold at 128 KiB:
    every array above that is mapped and unmapped, its pages faulted in again on each use
    (a numpy loop on 300x400x3 arrays ran 2.4x slower here). This fixes the thresholds at the
    values glibc's own adaptation tops out at (mmap 32 MiB, trim twice that). Returns whether it
    changed anything.
    """
    if not sys.platform.startswith("linux") or "MALLOC_TRIM_THRESHOLD_" not in os.environ:
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return False
    ok = libc.mallopt(_M_MMAP_THRESHOLD, 32 << 20) == 1
    return bool(ok and libc.mallopt(_M_TRIM_THRESHOLD, 64 << 20) == 1)


class WorkerSetup(WorkerPlugin):
    """A Dask worker plugin: relax the worker's malloc trimming (see :func:`relax_malloc_trim`)
    before any job runs. (Each task holds the libraries to its own threads.)"""

    name = "aamclone-batch-setup"

    def setup(self, worker=None) -> None:
        relax_malloc_trim()


def memory_mb() -> tuple[float, float]:
    """This process's resident memory now and at its peak, in MiB."""
    rss = psutil.Process().memory_info().rss / 2**20
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    return rss, peak


# -- targets -------------------------------------------------------------------------------

def target_cache_path(target: Path, cache_dir: Path) -> Path:
    """Where the model built from ``target`` is kept, named by what it was built from."""
    key = json.dumps([input_stamp(target), __version__], sort_keys=True)
    digest = hashlib.sha1(key.encode()).hexdigest()[:12]
    stem = target.stem if target.suffix else target.name
    return cache_dir / f"{stem}-{digest}.aam"


def build_target(target: Path, cache: Path, threads: int = 1) -> tuple[str, str]:
    """Build ``target``'s model into ``cache`` (unless it is there): ``("ok", path)``, or
    ``("failed", reason)`` for an expected failure (no face, unreadable file)."""

    if cache.is_file():
        return "ok", str(cache)
    hold_threads(threads)
    remove_partial(cache)
    try:
        save_model(model_from(target), cache)
    except AamcloneError as exc:
        return "failed", f"target: {exc}"
    except Exception as exc:  # noqa: BLE001 - one target's bug must not stop the batch
        return "failed", f"target: unexpected {type(exc).__name__}: {exc}"
    return "ok", str(cache)


# -- one job -------------------------------------------------------------------------------

class _Follower:
    """A sink that clones each frame again with other settings, replaying the tracker's result
    (rows of one source with another method, gain or head motion)."""

    def __init__(self, session, replay, sink) -> None:
        self.session, self.replay, self.sink = session, replay, sink
        self.last_outputs: list[np.ndarray] = []

    def write(self, image: np.ndarray, result) -> None:
        self.replay.result = result.track
        cloned = self.session.process(image)
        self.last_outputs = cloned.outputs
        self.sink.write(image, cloned)

    def close(self) -> None:
        try:
            self.sink.close()
        finally:
            self.session.close()

    def abort(self) -> None:
        self.sink.abort()
        self.session.close()


def _failed(rows: list[JobRow], reason: str) -> list[OutputResult]:
    return [OutputResult(r, "failed", reason) for r in rows]


def run_job(job: Job, targets: dict[Path, tuple[str, str]], options: BatchOptions,
            rows: list[JobRow] | None = None,
            on_frames: Callable[[int], None] | None = None) -> JobResult:
    """Clone ``job``'s source onto the targets of ``rows`` (default all its rows).

    ``targets`` maps each row's target to ``("ok", model path)`` or ``("failed", reason)`` (as
    :func:`build_target` returns; ``.aam`` targets may be left out). Expected failures (no face,
    unreadable media, incompatible models) fail their rows, with the reason, and never raise.
    ``on_frames(n)`` is told every few frames how many were cloned since its last call.
    """

    rows = list(job.rows if rows is None else rows)
    result = JobResult(job.source, [])
    result.worker = f"{os.uname().nodename}:{os.getpid()}"
    workers = hold_threads(options.threads)
    t0 = time.perf_counter()
    try:
        for row in rows:
            clear_partial(row)
        if job.source_model is not None:
            source_model = load_aam(job.source_model)
        else:
            source_model, _, _ = build_from_media(job.source)
    except AamcloneError as exc:
        result.outputs = _failed(rows, f"source: {exc}")
        result.build_s = time.perf_counter() - t0
        return _finish(result)
    runnable: list[tuple[JobRow, object]] = []
    for row in rows:
        state, value = targets.get(row.target, ("ok", str(row.target)))
        if state != "ok":
            result.outputs.append(OutputResult(row, "failed", value))
            continue
        try:
            model = _load_target(Path(value))
            check_compatible(source_model, model)
        except AamcloneError as exc:
            result.outputs.append(OutputResult(row, "failed", f"target {row.target}: {exc}"))
            continue
        runnable.append((row, model))
    result.build_s = time.perf_counter() - t0
    if runnable:
        t1 = time.perf_counter()
        try:
            done, result.fps = _clone(job, runnable, source_model, options, workers,
                                      on_frames)
        except AamcloneError as exc:
            result.outputs += _failed([r for r, _ in runnable], f"source: {exc}")
        except Exception as exc:  # noqa: BLE001 - a bug in one job must not stop the batch
            detail = traceback.format_exception_only(type(exc), exc)[-1].strip()
            result.outputs += _failed([r for r, _ in runnable], f"unexpected error: {detail}")
        else:
            result.frames = done[0].frames if done else 0
            result.outputs += done
        result.clone_s = time.perf_counter() - t1
    result.outputs.sort(key=lambda o: o.row.line)
    return _finish(result)


def _load_target(path: Path):
    """A target's model, loaded once per worker (jobs that share it reuse it; models are not
    changed by cloning). A file changed on disk is loaded again."""
    st = path.stat() if path.exists() else None
    key = (str(path), st.st_size, st.st_mtime_ns) if st else None
    if key is None:
        return load_aam(path)  # its own error message
    return _load_target_at(*key)


@functools.lru_cache(maxsize=16)
def _load_target_at(path: str, size: int, mtime_ns: int):
    return load_aam(path)


def _finish(result: JobResult) -> JobResult:
    result.rss_mb, result.peak_rss_mb = memory_mb()
    return result


def _clone(job: Job, runnable, source_model, options: BatchOptions, workers: int,
           on_frames) -> tuple[list[OutputResult], float]:
    """Track the source once and clone it onto every runnable row: one CloneSession per
    distinct clone settings (method, gain, head motion), the first driven by the tracker, the
    others by its results. Returns the rows' results (their outputs and records are in place)
    and the streaming frame rate."""

    groups: dict[str, list[tuple[JobRow, object]]] = {}
    settings = {row.line: options.row_settings(row) for row, _ in runnable}
    for row, model in runnable:
        key = json.dumps(settings[row.line]["clone"], sort_keys=True)
        groups.setdefault(key, []).append((row, model))
    with contextlib.ExitStack() as stack:
        frames = stack.enter_context(open_frames(job.source))
        tracker = default_tracker(source_model, **options.tracking, fps=frames.fps)
        audio = frames.path if frames.path is not None and frames.has_audio else None
        sessions, sinks = [], []
        try:  # on any failure, no file is left and every rendering thread is stopped
            for k, members in enumerate(groups.values()):
                drive = tracker if k == 0 else ReplayTracker(tracker)
                session = CloneSession(source_model, [(r.output.stem, m) for r, m in members],
                                       drive, options.clone_settings(members[0][0]),
                                       workers=workers)
                sessions.append(session)
                sink = VideoSink([r.output for r, _ in members], frames.fps,
                                 [t.scene.image.shape[1::-1] for t in session.targets],
                                 audio_from=audio, crf=options.crf, preset=options.preset,
                                 threaded=options.threads > 1)
                sinks.append(sink if k == 0 else _Follower(session, drive, sink))
            extra = []
            sampler = None
            if options.evaluate:
                n = frames.n_frames or count_frames(job.source)
                if options.max_frames:
                    n = min(n, options.max_frames)
                every = max(1, -(-n // max(1, options.evaluate_frames)))
                sampler = _EvalSink(every, sessions, sinks)
                extra.append(sampler)
            pipeline = ClonePipeline(sessions[0], [*sinks, *extra],
                                     decode_ahead=options.threads > 1)
            counter = _Counter(on_frames)
            pipeline.run(frames, max_frames=options.max_frames,
                         on_frame=lambda _f, _r: counter.tick())
        except BaseException:
            for s in sessions:  # first: their rendering threads may be writing to the sinks
                s.close()
            for s in sinks:
                s.abort()
            raise
        pipeline.close()  # finishes the files (each renamed into place)
        counter.flush()
    n_frames = pipeline.stats.frames
    rows = [r for members in groups.values() for r, _ in members]
    models = [m for members in groups.values() for _, m in members]
    evaluations = _evaluate(sampler, models) if sampler is not None else [None] * len(rows)
    out = []
    for row, ev in zip(rows, evaluations, strict=True):
        figures = {"frames": n_frames, "fps": round(pipeline.stats.fps, 2)}
        if ev is not None:
            figures["evaluation"] = ev
        write_record(row, settings[row.line], figures)
        out.append(OutputResult(row, "done", frames=n_frames, evaluation=ev))
    return out, pipeline.stats.fps


class _Counter:
    """Calls ``report(n)`` with the frames cloned since its last call, every 10 frames."""

    def __init__(self, report) -> None:
        self.report, self.pending = report, 0

    def tick(self) -> None:
        self.pending += 1
        if self.pending >= 10:
            self.flush()

    def flush(self) -> None:
        if self.report is not None and self.pending:
            self.report(self.pending)
        self.pending = 0


class _EvalSink:
    """Keeps every ``every``-th source frame and the clones of every session (the followers
    have rendered the frame before this sink sees it: it comes after them)."""

    def __init__(self, every: int, sessions, sinks) -> None:
        self.every, self.n = every, 0
        self.followers = [s for s in sinks if isinstance(s, _Follower)]
        self.sources: list[np.ndarray] = []
        self.clones: list[list[np.ndarray]] = [[] for s in sessions for _ in s.targets]

    def write(self, image: np.ndarray, result) -> None:
        if self.n % self.every == 0:
            self.sources.append(np.array(image))
            outputs = list(result.outputs)
            for f in self.followers:
                outputs += f.last_outputs
            for k, o in enumerate(outputs):
                self.clones[k].append(o.copy())
        self.n += 1

    def close(self) -> None:
        pass


def _evaluate(sampler: _EvalSink, models) -> list[dict]:
    """``evaluate``'s figures of every output, against its target's real frames."""

    out = []
    memo = FaceMemo()  # the source frames are measured once for all the outputs
    for clones, model in zip(sampler.clones, models, strict=True):
        reference, _ = target_real_frames(model)
        ev = evaluate_clone(sampler.sources, clones, reference, landmarker=memo.points,
                            embedder=memo.embedding)
        out.append({"mouth_open_r": ev.features["mouth_opening"].correlation,
                    "mouth_open_amp": ev.features["mouth_opening"].amplitude_ratio,
                    "recognised_as_target": ev.recognised_as_target,
                    "sharpness": ev.sharpness_ratio,
                    "no_face": len(ev.no_face_frames), "evaluated": ev.n_frames})
    return out
