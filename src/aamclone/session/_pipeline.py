"""The live loop as a library object: frames in (file, folder, camera, pushed), clones out (sinks).

``ClonePipeline`` wraps a :class:`~aamclone.session.CloneSession`: :meth:`ClonePipeline.run`
streams a source through it (decoding in a thread ahead, targets rendered by the session's pool
while the next frame is tracked); :meth:`ClonePipeline.push` clones one frame given by a caller
(a browser). Every result goes to the pipeline's sinks. Settings (method, gains, head motion,
clamp, active targets) and sinks can be changed from any thread while it runs.

Convention: frames are RGB uint8 ``(H, W, 3)``; points ``(n, 2)`` float ``(x, y)`` pixels.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import math
import os
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from .._threads import single_threaded_libraries
from ..fit import LOST, TrackStatus
from ..render import grid
from ..video import Frame, FrameSource, Prefetch, ThreadedWriter, VideoWriter, open_frames
from ._session import CloneFrame, CloneSession
from ._settings import CloneSettings

__all__ = [
    "ClonePipeline",
    "FrameHub",
    "PipelineStats",
    "Sink",
    "TargetSink",
    "VideoSink",
    "compose_layout",
    "output_paths",
]


class Sink(Protocol):
    """Where a pipeline's results go: ``write`` is called once per source frame, in order."""

    def write(self, image: np.ndarray, result: CloneFrame) -> None:
        """``image``: the source frame; ``result.outputs``: one frame per target (the session's
        buffers, valid only during the call: copy what is kept)."""

    def close(self) -> None:
        """Finish (flush files); called once."""


class TargetSink(Sink, Protocol):
    """A sink that can take each target's output on its own, as soon as it is rendered.

    A pipeline given such a sink when it is made (and ``per_target`` true) calls
    ``write_target(index, output)`` from the rendering threads instead of ``write``: one call
    per target and source frame, a target's in frame order, different targets at once.
    """

    per_target: bool

    def write_target(self, index: int, output: np.ndarray) -> None: ...


@dataclass
class PipelineStats:
    """What a run (or the pushes so far) did."""

    frames: int = 0
    counts: dict[str, int] = field(
        default_factory=TrackStatus.counts)
    elapsed_s: float = 0.0
    #: When the first frame went to the sinks (``time.time()``; None before it).
    first_frame_at: float | None = None

    @property
    def fps(self) -> float:
        return self.frames / self.elapsed_s if self.elapsed_s > 0 else 0.0

    def summary(self, started: float | None = None) -> str:
        """One line; with ``started`` (``time.time()`` when the command began), how long
        after it the first frame came out."""
        c = self.counts
        first = ""
        if started is not None and self.first_frame_at is not None:
            first = f"; the first frame {self.first_frame_at - started:.2f} s after the start"
        return (f"{self.frames} frames in {self.elapsed_s:.1f} s ({self.fps:.1f} fps): "
                f"{c['tracked']} tracked, {c['redetected']} redetected, {c['lost']} lost{first}")


class ClonePipeline:
    """Track a source, clone it onto every target, hand each result to the sinks.

    Parameters
    ----------
    session : CloneSession
        The models, mappings and target scenes (its settings are :meth:`update`'s).
    sinks : iterable of Sink
        Initial sinks (more with :meth:`add_sink`).

    Examples
    --------
    >>> sink = VideoSink.for_session(session, "out.mp4", 30)     # doctest: +SKIP
    >>> with ClonePipeline(session, [sink]) as pipeline:          # doctest: +SKIP
    ...     pipeline.run("source.mp4")
    """

    def __init__(self, session: CloneSession, sinks: Iterable[Sink] = (),
                 limit_threads: bool = True, decode_ahead: bool = True) -> None:
        self.session = session
        self._sinks: list[Sink] = list(sinks)
        # Sinks written target by target by the rendering threads (each encoder then reads a
        # frame its core has just drawn, with no copy and no thread of its own: six H.264
        # files, back to back on a busy machine, 19.1 -> 22.6 fps). Only those given here: one
        # added while frames are in flight would get some targets of a frame and not others.
        self._per_target: list[Sink] = [s for s in self._sinks if getattr(s, "per_target", False)]
        self._lock = threading.Lock()
        self.stats = PipelineStats()
        # push() holds BLAS and OpenCV to one thread each per call (0.7 ms); a server that
        # holds them for its whole life passes False.
        self.limit_threads = bool(limit_threads)
        # A thread decodes the next frames while this one clones (False: a job held to one
        # thread decodes in turn).
        self.decode_ahead = bool(decode_ahead)

    # -- settings and sinks (any thread) -------------------------------------------------------
    def update(self, **changes) -> CloneSettings:
        """Change settings between frames, from any thread (see ``CloneSession.update``)."""
        return self.session.update(**changes)

    @property
    def settings(self) -> CloneSettings:
        """The session's settings (``CloneSession.settings``)."""
        return self.session.settings

    def add_sink(self, sink: Sink) -> None:
        with self._lock:
            self._sinks.append(sink)

    def remove_sink(self, sink: Sink, close: bool = True) -> None:
        """Stop sending to ``sink`` (closed unless ``close=False``); a no-op if it is not here.

        Sinks written by the rendering threads (given when the pipeline was made) are closed
        with the pipeline only: ``ValueError``."""
        if sink in self._per_target:
            raise ValueError("this sink is written by the rendering threads: it is closed with "
                             "the pipeline")
        with self._lock:
            if sink not in self._sinks:
                return
            self._sinks.remove(sink)
        if close:
            sink.close()

    def _emit(self, image: np.ndarray, result: CloneFrame) -> None:
        if self.stats.first_frame_at is None:
            self.stats.first_frame_at = time.time()
        self.stats.frames += 1
        self.stats.counts[result.status] = self.stats.counts.get(result.status, 0) + 1
        with self._lock:
            sinks = list(self._sinks)
        for sink in sinks:
            if sink not in self._per_target:
                sink.write(image, result)

    def _write_targets(self, index: int, output: np.ndarray) -> None:
        for sink in self._per_target:
            sink.write_target(index, output)

    # -- running -------------------------------------------------------------------------------
    def frames(self, source: str | os.PathLike | int | FrameSource | Iterable[Frame],
               max_frames: int | None = None, stop: threading.Event | None = None,
               realtime: bool = False, loop: bool = False) -> Iterator[tuple[Frame, CloneFrame]]:
        """Clone ``source`` frame by frame, yielding ``(frame, result)`` after the sinks had it.

        ``source`` is a path or camera index (opened with ``open_frames``), an open
        FrameSource, or any iterable of Frame. ``stop`` ends it between frames; ``realtime``
        paces a file to its frame rate (a camera paces itself) and ``loop`` plays it again at
        its end, as a live source would.
        """
        own = not isinstance(source, FrameSource) and isinstance(source, str | os.PathLike | int)
        frames = open_frames(source) if own else source
        try:
            items: Iterable[Frame] = frames
            if loop:
                items = _looped(frames)
            if realtime and getattr(frames, "n_frames", None) is not None:
                items = _paced(items, float(getattr(frames, "fps", 25.0)))
            if stop is not None:
                items = itertools.takewhile(lambda _: not stop.is_set(), items)
            if max_frames:
                items = itertools.islice(items, max_frames)
            t0 = time.perf_counter()
            ahead = Prefetch(items) if self.decode_ahead else contextlib.nullcontext(items)
            with ahead as decoded:
                each = self._write_targets if self._per_target else None
                for frame, result in self.session.stream(decoded, each=each):
                    self._emit(frame.image, result)
                    self.stats.elapsed_s = time.perf_counter() - t0
                    yield frame, result
        finally:
            if own:
                frames.close()

    def run(self, source, max_frames: int | None = None, stop: threading.Event | None = None,
            on_frame: Callable[[Frame, CloneFrame], None] | None = None,
            realtime: bool = False, loop: bool = False) -> PipelineStats:
        """Clone the whole of ``source`` (see :meth:`frames`); returns the run's statistics."""
        for frame, result in self.frames(source, max_frames, stop, realtime, loop):
            if on_frame is not None:
                on_frame(frame, result)
        return self.stats

    def push(self, image: np.ndarray, time_s: float | None = None, post=None) -> CloneFrame:
        """Clone one frame now (e.g. from a browser) and send it to the sinks.

        Tracking and the targets' rendering run before it returns; the outputs stay valid until
        the next push. ``post(output)`` of each target (e.g. a JPEG encoder) runs in the
        rendering threads; its results are ``result.extras``.
        """
        with single_threaded_libraries() if self.limit_threads else contextlib.nullcontext():
            result = self.session.process(image, time_s, post)
        for i, out in enumerate(result.outputs):
            self._write_targets(i, out)
        self._emit(image, result)
        return result

    def close(self) -> None:
        """Close every sink (finishing their files) and the session's threads."""
        with self._lock:
            sinks, self._sinks = self._sinks, []
        # The rendering threads first: a frame still in flight (the run was interrupted) may be
        # writing to a sink.
        self.session.close()
        errors = []
        for sink in sinks:
            try:
                sink.close()
            except Exception as exc:  # close the rest; report the first
                errors.append(exc)
        self._per_target = []
        if errors:
            raise errors[0]

    def __enter__(self) -> ClonePipeline:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _looped(frames: FrameSource) -> Iterator[Frame]:
    offset, index = 0.0, 0
    while True:
        last = None
        for f in frames:
            last = f
            yield Frame(index, offset + f.time_s, f.image)
            index += 1
        if last is None:
            return
        offset += last.time_s + 1.0 / max(float(frames.fps), 1.0)


def _paced(items: Iterable[Frame], fps: float) -> Iterator[Frame]:
    """Hand out frames no faster than ``fps`` (a file played as if it were a camera)."""
    period = 1.0 / max(fps, 1.0)
    due = time.monotonic()
    for f in items:
        now = time.monotonic()
        if now < due:
            time.sleep(due - now)
        due = max(due + period, time.monotonic() - period)
        yield f


# -- sinks ------------------------------------------------------------------------------------
def output_paths(output: Path, names: list[str], layout: str) -> list[Path]:
    """Where each target's video goes (one path for combined layouts or a single target)."""
    if layout != "separate" or len(names) == 1:
        return [output]
    return [output.with_name(f"{output.stem}_{n}{output.suffix or '.mp4'}") for n in names]


def _even(x: int) -> int:
    return x + (x % 2)


def compose_layout(source: np.ndarray, outputs: list[np.ndarray], layout: str,
                   height: int) -> np.ndarray:
    """The source and the targets in one frame (side by side, or a grid), all ``height`` tall."""
    tiles = [source, *outputs]
    tiles = [cv2.resize(t, (int(round(t.shape[1] * height / t.shape[0])), height),
                        interpolation=cv2.INTER_AREA) for t in tiles]
    if layout == "side-by-side":
        return np.concatenate(tiles, axis=1)
    ncol = math.ceil(math.sqrt(len(tiles)))
    return grid([tiles[i : i + ncol] for i in range(0, len(tiles), ncol)], gap=0)


class VideoSink:
    """H.264 files of the clones: one per target (``"separate"``) or all in one frame.

    Files are written atomically: each appears at its path, complete, on :meth:`close`. Build
    it with :meth:`for_session`. x264 runs with one thread per file. In the separate layout
    the sink is a :class:`TargetSink`: a pipeline given it when made encodes each target's
    frame in the thread that rendered it. Frames passed to :meth:`write` are encoded by a
    thread per file (``threaded=False``: by the caller's thread, for a job held to one thread).
    """

    LAYOUTS = ("separate", "side-by-side", "grid")

    def __init__(self, paths: list[Path], fps: float, sizes: list[tuple[int, int]],
                 layout: str = "separate", tile_height: int = 512,
                 audio_from: str | os.PathLike | None = None, crf: int = 20,
                 preset: str = "ultrafast", threads: int = 1,
                 targets: list[int] | None = None, threaded: bool = True) -> None:
        if layout not in self.LAYOUTS:
            raise ValueError(f"layout must be one of {self.LAYOUTS}, got {layout!r}")
        self.paths, self.layout, self.tile_height = list(paths), layout, int(tile_height)
        self.targets = targets  # the indices of the outputs written (separate layout)
        self._threaded = bool(threaded)
        self._raw: list[VideoWriter] = []
        self._closed_written = 0
        self._writers: list[ThreadedWriter | VideoWriter] = []  # made by the first write()
        self._by_target: dict[int, VideoWriter] = {}
        try:
            for path, size in zip(self.paths, sizes, strict=True):
                self._raw.append(VideoWriter(path, fps, tuple(size), audio_from=audio_from,
                                             crf=crf, preset=preset, threads=threads))
        except BaseException:
            self.abort()
            raise
        if layout == "separate":
            chosen = range(len(self._raw)) if targets is None else targets
            self._by_target = dict(zip(chosen, self._raw, strict=True))

    @property
    def per_target(self) -> bool:
        """Whether each target's frames can be written on their own (the separate layout)."""
        return self.layout == "separate"

    def write_target(self, index: int, output: np.ndarray) -> None:
        """Encode the output of the session's target ``index`` now, in the caller's thread
        (nothing if that target is not written; different targets may be written at once)."""
        vw = self._by_target.get(index)
        if vw is not None:
            vw.write(output)

    @classmethod
    def for_session(cls, session: CloneSession, output: str | os.PathLike, fps: float,
                    layout: str = "separate", source_size: tuple[int, int] | None = None,
                    targets: list[str] | None = None, **kwargs) -> VideoSink:
        """A sink for ``session``'s targets (all, or those named in ``targets``); combined
        layouts need the source frame's ``(width, height)``."""
        names = [t.name for t in session.targets]
        chosen = list(range(len(names))) if targets is None else [names.index(n)
                                                                   for n in targets]
        paths = output_paths(Path(output), [names[i] for i in chosen], layout)
        images = [session.targets[i].scene.image for i in chosen]
        tile_h = _even(min(source_size[1], 512)) if source_size else 512
        if layout == "separate":
            sizes = [im.shape[1::-1] for im in images]
        else:
            if source_size is None:
                raise ValueError(f"layout {layout!r} needs source_size")
            probe = compose_layout(np.zeros((source_size[1], source_size[0], 3), np.uint8),
                                   images, layout, tile_h)
            sizes = [probe.shape[1::-1]]
        return cls(paths, fps, sizes, layout, tile_h, targets=chosen, **kwargs)

    def write(self, image: np.ndarray, result: CloneFrame) -> None:
        if not self._writers:
            self._writers = [ThreadedWriter(vw) if self._threaded else vw for vw in self._raw]
        outputs = [result.outputs[i] for i in self.targets] if self.targets is not None \
            else result.outputs
        if self.layout == "separate":
            for w, img in zip(self._writers, outputs, strict=True):
                w.write(img)
        else:
            self._writers[0].write(compose_layout(image, outputs, self.layout,
                                                  self.tile_height))

    @property
    def n_written(self) -> int:
        """Frames written to every file (still told once the files are closed)."""
        if not self._raw:
            return self._closed_written
        return min(vw.n_written for vw in self._raw)

    def close(self) -> None:
        """Finish every file (each renamed to its path when complete)."""
        errors = []
        for w in self._writers:
            if not isinstance(w, ThreadedWriter):
                continue
            try:
                w.close()
            except Exception as exc:
                errors.append(exc)
        self._closed_written = self.n_written  # every queued frame is in its file now
        for vw in self._raw:
            try:
                vw.close()
            except Exception as exc:
                errors.append(exc)
        self._writers, self._raw, self._by_target = [], [], {}
        if errors:
            raise errors[0]

    def abort(self) -> None:
        """Drop the files (nothing is left at the paths)."""
        for vw in self._raw:
            vw.__exit__(RuntimeError, RuntimeError("aborted"), None)
        self._writers, self._raw, self._by_target = [], [], {}


class FrameHub:
    """The latest result, for consumers that take frames at their own pace (a page, an MJPEG
    stream, a virtual camera). ``write`` copies the frames; readers wait for a newer one.
    """

    def __init__(self, names: list[str]) -> None:
        self.names = list(names)
        self._cond = threading.Condition()
        self.seq = 0
        self._source: np.ndarray | None = None
        self._outputs: list[np.ndarray] = []
        self._points: np.ndarray | None = None
        self.status = "waiting"
        self._jpeg_cache: dict[tuple[int, str], bytes] = {}
        self._async_waiters: list[tuple[asyncio.AbstractEventLoop, asyncio.Event]] = []
        self.closed = False

    def write(self, image: np.ndarray, result: CloneFrame) -> None:
        outputs = [o.copy() for o in result.outputs]
        with self._cond:
            self._source = image
            self._outputs = outputs
            self._points = result.source_points
            self.status = result.status
            self.seq += 1
            self._jpeg_cache.clear()
            self._wake()

    def close(self) -> None:
        with self._cond:
            self.closed = True
            self._wake()

    def _wake(self) -> None:
        """Wake every waiter, threads and event loops (called holding the lock)."""
        self._cond.notify_all()
        for loop, event in self._async_waiters:
            with contextlib.suppress(RuntimeError):  # a loop that has closed
                loop.call_soon_threadsafe(event.set)
        self._async_waiters.clear()

    async def wait_async(self, after: int, timeout: float = 1.0) -> int:
        """``wait`` for an event loop: no thread is held while waiting (an MJPEG stream)."""
        event = asyncio.Event()
        waiter = (asyncio.get_running_loop(), event)
        with self._cond:
            if self.seq > after or self.closed:
                return self.seq
            self._async_waiters.append(waiter)
        try:
            await asyncio.wait_for(event.wait(), timeout)
        except TimeoutError:
            pass
        finally:
            with self._cond, contextlib.suppress(ValueError):
                self._async_waiters.remove(waiter)
        return self.seq

    def wait(self, after: int, timeout: float = 1.0) -> int:
        """Block until a frame newer than ``after`` (or ``timeout``); the newest sequence."""
        with self._cond:
            self._cond.wait_for(lambda: self.seq > after or self.closed, timeout)
            return self.seq

    def latest(self, name: str) -> np.ndarray | None:
        """The newest frame of target ``name`` (``"source"``: the source with its landmarks)."""
        return self._latest(name)[1]

    def _latest(self, name: str) -> tuple[int, np.ndarray | None]:
        """``(sequence, frame)`` of the newest frame of ``name``, read together."""
        with self._cond:
            if name == "source":
                if self._source is None:
                    return self.seq, None
                out = self._source.copy()
                if self._points is not None and self.status != LOST:
                    for x, y in np.asarray(self._points):
                        cv2.circle(out, (int(round(x)), int(round(y))), 2, (0, 255, 0), -1,
                                   cv2.LINE_AA)
                return self.seq, out
            if name not in self.names:
                raise KeyError(name)
            i = self.names.index(name)
            return self.seq, (self._outputs[i] if i < len(self._outputs) else None)

    def jpeg(self, name: str, quality: int = 85) -> bytes | None:
        """The newest frame of ``name`` as JPEG (encoded once per frame, whoever asks)."""
        with self._cond:
            cached = self._jpeg_cache.get((self.seq, name))
        if cached is not None:
            return cached
        seq, img = self._latest(name)
        if img is None:
            return None
        data = encode_jpeg(img, quality)
        with self._cond:
            if seq == self.seq:  # still the newest: keep it for the other readers
                self._jpeg_cache[(seq, name)] = data
        return data


def encode_jpeg(rgb: np.ndarray, quality: int = 85) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def decode_jpeg(data: bytes) -> np.ndarray | None:
    """RGB uint8 of a JPEG/PNG; None if ``data`` is not an image."""
    if not data:
        return None
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        return None
    return np.ascontiguousarray(img[:, :, ::-1])
