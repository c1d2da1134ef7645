"""Threads: holding a process's numerical libraries to a number of them (or to one while a
session's own threads run), and a pool whose callers work while they wait."""

from __future__ import annotations

import collections
import contextlib
import threading
from concurrent.futures import Future


def hold_threads(n: int) -> int:
    """Hold BLAS and OpenMP (threadpoolctl), OpenCV and numba to ``n`` threads, process-wide.

    Returns the rendering workers a :class:`~aamclone.session.CloneSession` should have to stay
    within ``n`` threads: ``n``, or 0 for one thread (the targets then render on the thread
    that tracks).
    """
    if n < 1:
        raise ValueError(f"threads must be at least 1, got {n}")
    import cv2
    import numba
    from threadpoolctl import threadpool_limits

    cv2.setNumThreads(n)
    numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))  # loads its threading layer
    threadpool_limits(limits=n)  # last: it limits the libraries loaded so far
    return n if n > 1 else 0


@contextlib.contextmanager
def single_threaded_libraries():
    """Keep BLAS and OpenCV on one thread each while the session's own threads run.

    BLAS's spinning worker threads and OpenCV's pool would take the cores that the rendering
    threads need (measured on 2 cores, 6 targets: 33 -> 27 ms a frame for BLAS alone).
    """
    import cv2
    from threadpoolctl import threadpool_limits

    cv_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        with threadpool_limits(limits=1, user_api="blas"):
            yield
    finally:
        cv2.setNumThreads(cv_threads)


def _run_into(future: Future, fn, args: tuple) -> None:
    """Run ``fn(*args)`` for ``future``: its result or its error (nothing if cancelled)."""
    if not future.set_running_or_notify_cancel():
        return
    try:
        future.set_result(fn(*args))
    except BaseException as exc:
        future.set_exception(exc)


class HelpingPool:
    """A pool of threads whose callers run queued jobs while they wait (:meth:`help_until`).

    A session's caller tracks the next frame, then waits for the targets of the last: with a
    thread per core besides it, three threads would compete for two cores, and the operating
    system would preempt threads that hold the GIL while the others wait on it. With one
    thread fewer and a caller that renders whenever it would wait, the cores stay as busy
    with no such preemption (measured on 2 cores, 6 targets with H.264: 3.9% more frames a
    second than a ThreadPoolExecutor, median of 7 back-to-back pairs).

    ``submit`` and ``shutdown`` as :class:`concurrent.futures.ThreadPoolExecutor`'s (and
    :meth:`put`, for a future made beforehand); jobs run in the order they were queued, and
    those queued at shutdown still run.
    """

    def __init__(self, threads: int, name: str = "aamclone") -> None:
        if threads < 1:
            raise ValueError(f"a pool needs at least one thread, got {threads}")
        self._jobs: collections.deque = collections.deque()
        self._cv = threading.Condition()
        self._closed = False
        self._threads = [threading.Thread(target=self._work, name=f"{name}-{i}", daemon=True)
                         for i in range(threads)]
        for t in self._threads:
            t.start()

    def submit(self, fn, *args) -> Future:
        """Queue ``fn(*args)``; its future."""
        future: Future = Future()
        self.put(future, fn, args)
        return future

    def submit_after(self, prev: Future | None, fn, *args) -> Future:
        """Queue ``fn(*args)`` once ``prev`` is done (at once without it); its future.

        The job is queued only when it can run: a job that waited inside a rendering thread
        for another would keep a core idle at the end of every frame (six targets on two
        cores: 5-12% more frames a second without that wait). If ``prev`` failed, so does
        this job, with the same error.
        """
        out: Future = Future()

        def start(done: Future | None = None) -> None:
            if done is not None and done.exception() is not None:
                out.set_exception(done.exception())
                return
            try:
                self.put(out, fn, args)
            except RuntimeError as exc:  # the pool was shut down meanwhile
                out.set_exception(exc)

        if prev is None:
            start()
        else:
            prev.add_done_callback(start)  # runs now if prev is already done
        return out

    def put(self, future: Future, fn, args: tuple) -> None:
        """Queue ``fn(*args)`` to give ``future`` its result (or error)."""
        with self._cv:
            if self._closed:
                raise RuntimeError("cannot schedule new jobs after shutdown")
            self._jobs.append((future, fn, args))
            self._cv.notify_all()  # a worker or a caller in help_until

    def _work(self) -> None:
        while True:
            with self._cv:
                while not self._jobs and not self._closed:
                    self._cv.wait()
                if not self._jobs:
                    return  # shut down, and nothing left to run
                job = self._jobs.popleft()
            _run_into(*job)

    def _wake(self, _future: Future | None = None) -> None:
        with self._cv:
            self._cv.notify_all()

    def help_until(self, futures) -> None:
        """Run queued jobs on the calling thread until all of ``futures`` are done (whoever
        runs them)."""
        pending = [f for f in futures if not f.done()]
        for f in pending:
            f.add_done_callback(self._wake)
        while True:
            with self._cv:
                while not self._jobs and not all(f.done() for f in pending):
                    self._cv.wait()
                if all(f.done() for f in pending):
                    return
                job = self._jobs.popleft()
            _run_into(*job)

    def shutdown(self, wait: bool = True) -> None:
        """Stop taking jobs; with ``wait``, return once the queued ones have run."""
        with self._cv:
            self._closed = True
            self._cv.notify_all()
        if wait:
            for t in self._threads:
                t.join()
