"""Holding a process's numerical libraries to a number of threads."""

from __future__ import annotations


def hold_threads(n: int) -> int:
    """Hold BLAS and OpenMP (threadpoolctl), OpenCV and numba to ``n`` threads, process-wide.

    Returns the rendering workers a :class:`~aamclone.clone.CloneSession` should have to stay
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
