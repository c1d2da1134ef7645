"""Pipelining: decode ahead and encode behind in threads, so the live loop only tracks and renders.

PyAV releases the GIL while FFmpeg decodes and encodes, so on a 2-core machine decoding and
encoding overlap with the (numba/OpenCV) tracking and rendering of the main thread. Queues are
bounded: memory does not grow with the length of the video.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterable, Iterator
from typing import Protocol, TypeVar

import numpy as np

T = TypeVar("T")
_DONE = object()


class Prefetch:
    """Iterate over ``items`` produced by a background thread, ``depth`` items ahead.

    Use it as a context manager, inside the ``with`` of the source it reads: leaving the block
    stops the producer and waits for it, so the source is never closed under a decoding
    thread. Exceptions raised by the producer are re-raised in the consumer.
    """

    def __init__(self, items: Iterable[T], depth: int = 4) -> None:
        self._items = items
        self._q: queue.Queue = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._produce, daemon=True)
        self._thread.start()

    def _produce(self) -> None:
        try:
            for item in self._items:
                while not self._stop.is_set():
                    try:
                        self._q.put(item, timeout=0.05)
                        break
                    except queue.Full:
                        continue
                if self._stop.is_set():
                    return
            self._q.put(_DONE)
        except BaseException as exc:  # handed to the consumer
            self._q.put(exc)

    def __iter__(self) -> Iterator[T]:
        while True:
            item = self._q.get()
            if item is _DONE:
                return
            if isinstance(item, BaseException):
                raise item
            yield item

    def close(self) -> None:
        """Stop the producer and wait until it has let go of the source."""
        self._stop.set()
        while self._thread.is_alive():
            try:  # unblock a producer waiting on a full queue
                self._q.get_nowait()
            except queue.Empty:
                pass
            self._thread.join(timeout=0.05)

    def __enter__(self) -> Prefetch:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class FrameWriter(Protocol):
    """Anything frames are written to (``VideoWriter``, ``Y4MWriter``, a virtual camera)."""

    def write(self, frame: np.ndarray) -> None: ...

    def close(self) -> None: ...


class ThreadedWriter:
    """Wrap a writer (anything with ``write(frame)``) so frames are written by a worker thread.

    ``write`` copies the frame (callers may reuse their buffer) and returns at once unless
    ``depth`` frames are already waiting. ``close`` waits for the queue to drain and re-raises a
    worker error; the wrapped writer is not closed here.
    """

    def __init__(self, writer: FrameWriter, depth: int = 6) -> None:
        self.writer = writer
        self._q: queue.Queue = queue.Queue(maxsize=depth)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            frame = self._q.get()
            if frame is _DONE:
                return
            if self._error is None:
                try:
                    self.writer.write(frame)
                except BaseException as exc:
                    self._error = exc

    def write(self, frame: np.ndarray) -> None:
        if self._error is not None:
            raise self._error
        self._q.put(np.array(frame, copy=True))

    def close(self) -> None:
        self._q.put(_DONE)
        self._thread.join()
        if self._error is not None:
            raise self._error
