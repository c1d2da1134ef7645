"""YUV4MPEG2 (``.y4m``) files: raw 4:2:0 video that Chromium's fake camera and FFmpeg read."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from .._atomic import atomic_output
from ..errors import MediaError

__all__ = ["Y4MWriter"]


class Y4MWriter:
    """Write RGB frames as an uncompressed ``.y4m`` (I420, progressive), atomically.

    ``size`` is ``(width, height)``, both even (4:2:0). A browser started with
    ``--use-file-for-fake-video-capture=F.y4m`` shows such a file as its camera.
    """

    def __init__(self, path: str | os.PathLike, fps: float, size: tuple[int, int]) -> None:
        self.path = Path(path)
        w, h = int(size[0]), int(size[1])
        if w <= 0 or h <= 0 or w % 2 or h % 2:
            raise MediaError(f"{self.path}: y4m needs an even frame size, got {w}x{h}")
        self.size = (w, h)
        num, den = (int(round(fps * 1000)), 1000)
        self._ctx = atomic_output(self.path)
        self._tmp = self._ctx.__enter__()
        self._f = open(self._tmp, "wb")  # noqa: SIM115 - closed in close()
        self._f.write(f"YUV4MPEG2 W{w} H{h} F{num}:{den} Ip A1:1 C420jpeg\n".encode())
        self.n_written = 0

    def write(self, rgb: np.ndarray) -> None:
        if rgb.shape[1::-1] != self.size:
            rgb = cv2.resize(rgb, self.size, interpolation=cv2.INTER_AREA)
        self._f.write(b"FRAME\n")
        self._f.write(cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2YUV_I420).tobytes())
        self.n_written += 1

    def close(self) -> None:
        if self._f.closed:
            return
        self._f.close()
        self._ctx.__exit__(None, None, None)

    def __enter__(self) -> Y4MWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self._f.close()
            self._ctx.__exit__(exc_type, exc, tb)
