"""A session's tracking in a process of its own, so that it does not hold up the rendering.

dlib's landmarker holds Python's GIL for the whole of its call (2.5 ms a frame here; two
threads calling it take 2.3 times as long as one), and the tracker's Gauss-Newton steps are
many small NumPy calls: while a frame is tracked, the threads that render the previous one
wait for the GIL more than they run. Measured on 2 cores, one target (lp_d6 -> lp_d10, H.264):
the tracking thread and the rendering thread together ran at 17.2 ms a frame where the
rendering alone takes 12.7 (tracking 7.8); the whole loop ran at 42 fps, and at 64 fps with
the tracking taken off it.

:class:`TrackingProcess` forks the session's process when the session is made, before its
rendering threads start (so the tracker, its models and its state are the child's without
being serialised, and no other thread's state is torn in the child), and runs
:meth:`CloneSession.analyse` there. Each frame goes through shared memory; the answer (the
tracker's result, the source's parameters, where its eyes look) comes back through a pipe. The
parent waits for it in a system call, which releases the GIL, and renders meanwhile.
``aamclone clone`` forks it earlier still, before the models are loaded
(:meth:`TrackingProcess.early`), and the session then sends it what its analysis uses.

Convention: frames are RGB uint8 ``(H, W, 3)``; points ``(n, 2)`` float ``(x, y)`` pixels.
"""

from __future__ import annotations

import contextlib
import gc
import mmap
import multiprocessing
import os
import sys
import threading
import traceback
import warnings
from multiprocessing.reduction import ForkingPickler

import numpy as np

from .._threads import single_threaded_libraries

__all__ = ["TrackingProcess", "TrackingProcessError", "can_fork"]

#: The shared frame buffer (bytes; anonymous memory, only what frames use is ever touched): a
#: 4K RGB frame fits. Larger frames go through the pipe.
BUFFER_BYTES = 32 << 20
#: How long (seconds) the child gets to finish on :meth:`TrackingProcess.close` before it is
#: killed.
CLOSE_TIMEOUT_S = 2.0


def can_fork(alone: bool = True) -> bool:
    """Whether a tracking process can be made here and now: a fork (Linux; macOS's system
    libraries are not safe to use in a forked child), more than one core to run it on and,
    with ``alone``, no thread besides this one. (A fork keeps only the calling thread: the
    objects the others hold are freed in the child, and a video decoder freed there waits
    for ever on its own worker threads.)"""
    return (sys.platform.startswith("linux") and hasattr(os, "fork")
            and (os.cpu_count() or 1) > 1 and (not alone or threading.active_count() == 1))


class TrackingProcessError(RuntimeError):
    """The tracking process ended without answering (killed, or out of memory)."""


class TrackingProcess:
    """``session.analyse`` run in a forked child process, one frame at a time.

    Parameters
    ----------
    session : CloneSession or None
        Forked as it is now: the child analyses with its tracker, source model and pose filter,
        and their state continues there (the parent's copies are left as they are). Fork it
        before the session starts threads of its own. None: forked now, before there is a
        session (see :meth:`early`); :meth:`attach` sends it what it analyses with.
    load : callable, optional
        With no ``session``: what the child runs at once while it waits for :meth:`attach`
        (loading the landmarker's files).
    """

    def __init__(self, session, load=None) -> None:
        self._buf = mmap.mmap(-1, BUFFER_BYTES)  # anonymous and shared: the child has it too
        ctx = multiprocessing.get_context("fork")
        self._conn, child = ctx.Pipe()
        self._attached = session is not None
        self._sending: threading.Thread | None = None
        self._process = ctx.Process(target=_serve, args=(session, child, self._buf, load),
                                    name="aamclone-tracking", daemon=True)
        # Forked with OpenCV and BLAS held to one thread, which the child keeps: their pools'
        # threads do not exist in a child, and reconfiguring OpenCV's there waits on them for
        # ever.
        with warnings.catch_warnings(), single_threaded_libraries():
            # Python 3.12+ warns on forking a process with threads (native ones, here).
            warnings.simplefilter("ignore", DeprecationWarning)
            self._process.start()
        child.close()
        self._closed = False

    @classmethod
    def early(cls) -> TrackingProcess | None:
        """A tracking process forked before the session is made, which loads dlib's files
        (0.6 s, the longest wait of a start-up) while this process loads the models and
        prepares the targets; :meth:`attach` gives it the session. None where no tracking
        process can be made (see :func:`can_fork`).

        Numba's first use (its registries: 0.25 s) comes before the fork, which both
        processes need: the child's first fit would otherwise wait for it."""
        if not can_fork():
            return None
        _first_use_of_numba()
        return cls(None, load=_load_landmarker)

    @property
    def attached(self) -> bool:
        """Whether the child has its session (forked with it, or sent by :meth:`attach`)."""
        return self._attached

    def attach(self, session) -> None:
        """Send an :meth:`early` child what ``session.analyse`` uses (its tracker, source
        model and filters, pickled through the pipe: 18 MB), in their state now.

        Sent by a thread of its own: the child reads it only once dlib's files are loaded,
        and until then the pipe would hold this process up (0.3 s) instead of its targets'
        preparation. The first frame waits for it."""
        if self._attached:
            raise ValueError("the tracking process already has its session")
        # Pickled here, as the state is now (15 ms); the child's recv unpickles it.
        payload = ForkingPickler.dumps(("attach", _analysis_of(session)))
        self._sending = threading.Thread(target=self._send_quietly, args=(payload,),
                                         name="aamclone-attach", daemon=True)
        self._sending.start()
        self._attached = True

    def _send_quietly(self, payload) -> None:
        with contextlib.suppress(OSError, ValueError):  # a dead child: analyse says so
            self._conn.send_bytes(payload)

    def _sent(self, timeout: float | None = None) -> None:
        """Wait for :meth:`attach`'s message to be sent (at most ``timeout`` seconds)."""
        sending, self._sending = self._sending, None
        if sending is not None:
            sending.join(timeout)

    @property
    def process(self):
        """The child process (a :class:`multiprocessing.Process`)."""
        return self._process

    def analyse(self, image: np.ndarray, time_s: float | None, gaze: bool = False):
        """The child's ``(track, p, lam, pose, irises)`` for ``image`` (its error re-raised);
        ``irises`` is None unless ``gaze`` asks for where the eyes look."""
        if self._closed:
            raise TrackingProcessError("the tracking process is closed")
        if not self._attached:
            raise ValueError("the tracking process has no session yet (see attach)")
        self._sent()
        image = np.asarray(image)
        if image.dtype == np.uint8 and image.nbytes <= BUFFER_BYTES:
            np.copyto(np.frombuffer(self._buf, np.uint8, image.size).reshape(image.shape),
                      image)
            message = (image.shape, time_s, gaze)
        else:
            message = (np.ascontiguousarray(image), time_s, gaze)
        try:
            self._conn.send(message)
            ok, answer = self._conn.recv()
        except (EOFError, OSError) as exc:
            self._closed = True
            raise TrackingProcessError(
                f"the tracking process ended without answering (exit code "
                f"{self._process.exitcode})") from exc
        if not ok:
            raise answer
        return answer

    def close(self) -> None:
        """End the child (killed if it does not finish within CLOSE_TIMEOUT_S)."""
        if not self._closed:
            self._closed = True
            self._sent(CLOSE_TIMEOUT_S)
            with contextlib.suppress(OSError):
                self._conn.send(None)
        self._process.join(CLOSE_TIMEOUT_S)
        if self._process.is_alive():
            self._process.kill()
            self._process.join()
        self._conn.close()
        self._buf.close()

    def __enter__(self) -> TrackingProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _first_use_of_numba() -> None:
    """Numba's registries loaded, by the first call of one of the package's kernels (a
    one-triangle frame's mask)."""
    from ..warp import ReferenceFrame

    _ = ReferenceFrame(np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 3.0]]),
                       np.array([[0, 1, 2]], np.int32), (4, 4)).mask


def _load_landmarker() -> None:
    """The default landmarker's files (see :func:`aamclone.fit.default_tracker`)."""
    from ..landmarks import default_landmarker

    default_landmarker(verify=False).load()


def _analysis_of(session):
    """A session with only what its :meth:`~aamclone.session.CloneSession.analyse` uses (to
    pickle: no targets, threads or locks)."""
    shell = object.__new__(type(session))
    shell.__dict__.update({k: session.__dict__[k] for k in ANALYSIS_STATE})
    return shell


#: The attributes of a session that its ``analyse`` reads and updates.
ANALYSIS_STATE = ("source", "tracker", "_pose_points", "_pose_filter", "_lid_filter",
                  "_analysed")


def _serve(session, conn, buf: mmap.mmap, load=None) -> None:
    """The child's loop: analyse each frame sent until ``None``; with no ``session``, run
    ``load`` and take the session from the first message (:meth:`TrackingProcess.attach`)."""
    # What the parent made is never collected here: a decoder freed in a forked child can wait
    # for ever on its worker threads (which the child does not have), and collecting would
    # copy pages the child only reads.
    gc.freeze()
    # The landmarker's files (0.5 s), loaded at once: the parent prepares its targets meanwhile
    # (or they were loaded before the fork, and this costs nothing).
    if load is None and session is not None:
        load = getattr(session.tracker, "load", None)
    if load is not None:
        try:
            load()
        except Exception:  # noqa: S110 -- the first frame's analysis raises it, to the parent
            pass
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return  # the parent is gone
        if message is None:
            return
        if isinstance(message[0], str):  # ("attach", session)
            session = message[1]
            continue
        frame, time_s, gaze = message
        try:
            if isinstance(frame, tuple):
                # A copy: the tracker may keep the frame, and the parent reuses the buffer.
                frame = np.frombuffer(buf, np.uint8, int(np.prod(frame))).reshape(frame).copy()
            result = session.analyse(frame, time_s)
            irises = result.source_irises if gaze and result.p is not None else None
            answer = (True, (result.track, result.p, result.lam, result.pose, irises))
        except Exception as exc:  # handed to the parent, which raises it
            answer = (False, exc)
        try:
            conn.send(answer)
        except Exception:  # an error that cannot be pickled: its text instead
            conn.send((False, RuntimeError("".join(traceback.format_exception(answer[1])))))
