"""Decode-ahead and encode-behind threads: early exits are safe, errors reach the caller."""

from __future__ import annotations

import numpy as np
import pytest

from aamclone.errors import MediaError
from aamclone.video import Prefetch, ThreadedWriter, VideoWriter, count_frames, open_frames


def test_prefetch_stops_cleanly_before_the_source_closes(data_dir):
    # Leaving early must not close the container under the decoding thread (it used to crash).
    for _ in range(3):
        with open_frames(data_dir / "videos" / "lp_d3.mp4") as frames, Prefetch(frames) as it:
            got = []
            for f in it:
                got.append(f.index)
                if len(got) == 7:
                    break
        assert got == list(range(7))


def test_prefetch_passes_on_errors():
    def items():
        yield 1
        raise MediaError("broken stream")

    with Prefetch(items()) as it, pytest.raises(MediaError, match="broken stream"):
        list(it)


def test_threaded_writer_writes_copies_in_order(tmp_path):
    path = tmp_path / "t.mp4"
    buf = np.zeros((64, 64, 3), np.uint8)
    with VideoWriter(path, 25, (64, 64), crf=0) as vw:
        w = ThreadedWriter(vw)
        for i in range(10):
            buf[:] = i * 20  # the caller reuses its buffer
            w.write(buf)
        w.close()
    with open_frames(path) as frames:
        means = [f.image.mean() for f in frames]
    assert count_frames(path) == 10
    assert np.allclose(means, np.arange(10) * 20, atol=2)


def test_threaded_writer_reports_worker_errors():
    class Failing:
        def write(self, frame):
            raise MediaError("disk full")

    w = ThreadedWriter(Failing())
    w.write(np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(MediaError, match="disk full"):
        w.close()


def test_a_job_queued_after_another_runs_when_that_is_done_and_shares_its_failure():
    """CloneSession's per-target chaining: the next frame's job of a target is queued only
    once its previous job is done, so no rendering thread sits waiting inside a job."""
    import threading
    import time
    from concurrent.futures import Future

    from aamclone.session import HelpingPool

    order: list[str] = []
    gate = threading.Event()
    pool = HelpingPool(1)  # one thread: a job waiting inside it would deadlock
    try:
        first = pool.submit(lambda: (gate.wait(5), order.append("first")))
        second = pool.submit_after(first, lambda: order.append("second") or 2)
        other = pool.submit(lambda: order.append("other"))  # queued before second can run
        time.sleep(0.05)
        assert not second.done()
        gate.set()
        assert second.result(timeout=5) == 2 and other.result(timeout=5) is None
        assert order == ["first", "other", "second"]
        # Already done: runs at once; no predecessor: runs at once.
        assert pool.submit_after(second, lambda: 3).result(timeout=5) == 3
        assert pool.submit_after(None, lambda: 4).result(timeout=5) == 4
        # A failed predecessor fails its successor without running it.
        failed: Future = Future()
        failed.set_exception(ValueError("frame 7"))
        ran = []
        after = pool.submit_after(failed, lambda: ran.append(1))
        with pytest.raises(ValueError, match="frame 7"):
            after.result(timeout=5)
        assert not ran
    finally:
        pool.shutdown()


def test_the_caller_runs_queued_jobs_while_it_waits_and_shutdown_runs_what_is_queued():
    """HelpingPool: while its one thread is busy, help_until runs the queued jobs on the
    calling thread, in order, and returns once the awaited ones are done (whoever ran them);
    a job's error is its future's; shutdown lets queued jobs run and refuses new ones."""
    import threading
    import time

    from aamclone.session import HelpingPool

    with pytest.raises(ValueError, match="at least one thread"):
        HelpingPool(0)
    pool = HelpingPool(1, "test")
    gate = threading.Event()
    ran_on: list[tuple[str, str]] = []

    def job(name: str) -> str:
        ran_on.append((name, threading.current_thread().name))
        return name

    blocker = pool.submit(gate.wait, 5)  # holds the pool's thread
    while not blocker.running():
        time.sleep(0.001)
    jobs = [pool.submit(job, f"j{i}") for i in range(3)]
    failing = pool.submit(lambda: 1 / 0)
    pool.help_until(jobs + [failing])
    me = threading.current_thread().name
    assert ran_on == [("j0", me), ("j1", me), ("j2", me)]
    assert [j.result() for j in jobs] == ["j0", "j1", "j2"]
    with pytest.raises(ZeroDivisionError):
        failing.result()
    assert not blocker.done()
    # Waiting for a job the pool's thread runs: nothing is queued, the caller only waits.
    gate.set()
    pool.help_until([blocker])
    assert blocker.result() is True
    # Queued at shutdown: still run, on the pool's thread.
    gate.clear()
    blocker = pool.submit(gate.wait, 5)
    late = pool.submit(job, "late")
    threading.Timer(0.05, gate.set).start()
    pool.shutdown()
    assert late.result(timeout=0) == "late" and ran_on[-1] == ("late", "test-0")
    with pytest.raises(RuntimeError, match="shutdown"):
        pool.submit(job, "refused")
