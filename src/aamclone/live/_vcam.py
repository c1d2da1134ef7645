"""A virtual camera (``pyvirtualcam``): one target's clone as a webcam for video-call programs.

Frames are sent at a fixed rate by a thread of their own, the newest clone each time (the last
one again when cloning is late), letterboxed to the camera's size. pyvirtualcam is an optional
extra (``pip install "aamclone[vcam]"``) with a backend per system: v4l2loopback on Linux, OBS's
virtual camera on Windows and macOS.
"""

from __future__ import annotations

import sys
import threading
import time
from collections import deque

import cv2
import numpy as np

from ..errors import AamcloneError
from ..session import FrameHub
from ..video import Y4MWriter

__all__ = ["RecordingBackend", "VirtualCamera", "letterbox"]

_INSTALL = ("the virtual camera needs pyvirtualcam and a backend: pip install "
            "'aamclone[vcam]', then on Linux v4l2loopback (sudo apt install v4l2loopback-dkms; "
            "sudo modprobe v4l2loopback exclusive_caps=1), on Windows or macOS OBS Studio")


def letterbox(rgb: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``rgb`` scaled to fit ``size = (width, height)``, centred on black.

    >>> import numpy as np
    >>> out = letterbox(np.full((100, 50, 3), 255, np.uint8), (200, 100))
    >>> out.shape, int(out[:, :75].max()), int(out[:, 75:125].min())
    ((100, 200, 3), 0, 255)
    """
    w, h = size
    ih, iw = rgb.shape[:2]
    s = min(w / iw, h / ih)
    nw, nh = max(1, int(round(iw * s))), max(1, int(round(ih * s)))
    out = np.zeros((h, w, 3), dtype=np.uint8)
    x0, y0 = (w - nw) // 2, (h - nh) // 2
    out[y0 : y0 + nh, x0 : x0 + nw] = cv2.resize(
        rgb, (nw, nh), interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    return out


class RecordingBackend:
    """A pyvirtualcam backend that keeps what it is sent (``frames``, ``times``) instead of
    showing it: for tests, benchmarks and dry runs (``--vcam-backend record``). Only the last
    :attr:`KEEP` frames are kept, so a long dry run does not fill the memory."""

    KEEP = 900  # 30 s at 30 fps
    frames: deque[np.ndarray] = deque(maxlen=KEEP)  # of the last camera opened, (H, W, 3) RGB
    times: deque[float] = deque(maxlen=KEEP)  # perf_counter() of each send

    def __init__(self, *, width: int, height: int, fps: float, fourcc: int, device, **kw):
        self.shape = (int(height), int(width), 3)
        type(self).frames, type(self).times = deque(maxlen=self.KEEP), deque(maxlen=self.KEEP)

    def send(self, frame: np.ndarray) -> None:
        type(self).times.append(time.perf_counter())
        type(self).frames.append(frame.reshape(self.shape).copy())

    def close(self) -> None:
        pass

    def device(self) -> str:
        return "record"

    def native_fourcc(self):
        return None


class VirtualCamera:
    """Send target ``target`` of ``hub`` to a virtual camera at ``fps``.

    Parameters
    ----------
    hub : FrameHub
        Where the clones arrive (a pipeline's sink).
    target : str
        The target's name.
    size : (width, height)
    fps : float
    backend : str, optional
        A pyvirtualcam backend name (default: the system's).
    y4m : path, optional
        Also write every frame sent to this ``.y4m`` file (a browser can use it as a camera).

    Raises
    ------
    AamcloneError
        pyvirtualcam is missing or no virtual camera device exists (the message says what to
        install).
    """

    def __init__(self, hub: FrameHub, target: str, size: tuple[int, int] = (1280, 720),
                 fps: float = 30.0, backend: str | None = None, y4m=None) -> None:
        try:
            import pyvirtualcam
        except ImportError:
            raise AamcloneError(_INSTALL) from None
        pyvirtualcam.register_backend("record", RecordingBackend)
        if target not in hub.names:
            raise AamcloneError(f"--vcam-target {target}: no such target "
                                f"(targets: {', '.join(hub.names)})")
        self.hub, self.target = hub, target
        self.size, self.fps = (int(size[0]), int(size[1])), float(fps)
        try:
            self._cam = pyvirtualcam.Camera(self.size[0], self.size[1], self.fps,
                                            backend=backend, print_fps=False)
        except Exception as exc:  # pyvirtualcam raises RuntimeError with the backend's reason
            raise AamcloneError(f"no virtual camera: {exc}; {_INSTALL}") from None
        self.device = self._cam.device
        self._y4m = Y4MWriter(y4m, self.fps, self.size) if y4m is not None else None
        self.sent = 0
        self.repeated = 0  # frames sent again because no newer clone had arrived
        self._stop = threading.Event()
        # The sending thread must wake on time although the cloning threads hold the GIL for
        # up to the switch interval (5 ms by default): 1 ms while the camera runs.
        self._switch = sys.getswitchinterval()
        sys.setswitchinterval(min(self._switch, 0.001))
        self._thread = threading.Thread(target=self._run, name="vcam", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        period = 1.0 / self.fps
        frame = np.zeros((self.size[1], self.size[0], 3), dtype=np.uint8)
        seen = self.hub.seq
        latest = self.hub.latest(self.target)
        if latest is not None:  # black only until the first clone
            frame = letterbox(latest, self.size)
        next_t = time.perf_counter()
        while not self._stop.is_set():
            # Send first, on the tick; then prepare the next frame in the time left, so that
            # the letterboxing (slower when the cores are busy cloning) adds no jitter.
            self._cam.send(frame)
            if self._y4m is not None:
                self._y4m.write(frame)
            self.sent += 1
            seq = self.hub.seq
            if seq != seen:
                latest = self.hub.latest(self.target)
                if latest is not None:
                    frame = letterbox(latest, self.size)
                seen = seq
            else:
                self.repeated += 1
            # Fixed rate: sleep to the next tick (not 1/fps after this send), skipping ticks
            # missed by more than a period rather than bursting to catch up.
            next_t += period
            now = time.perf_counter()
            if next_t < now - period:
                next_t = now
            if next_t > now:
                time.sleep(next_t - now)

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        sys.setswitchinterval(self._switch)
        self._cam.close()
        if self._y4m is not None:
            self._y4m.close()
