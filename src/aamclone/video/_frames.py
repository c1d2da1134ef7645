"""Frame sources: video files (PyAV), folders of images, cameras (OpenCV), all yielding RGB frames.

Every source streams: one decoded frame is held at a time, so memory does not grow with the
length of the video. Frames are ``(H, W, 3)`` uint8 RGB, C-contiguous.
"""

from __future__ import annotations

import os
import re
import time
from abc import ABC, abstractmethod
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import av
import cv2
import numpy as np

from ..errors import MediaError
from ._image import IMAGE_SUFFIXES, read_image

__all__ = [
    "Frame",
    "FrameList",
    "FrameSource",
    "count_frames",
    "open_frames",
    "read_frames",
]

#: Frame rate reported by folders of images (and cameras that report none) unless given.
DEFAULT_FPS = 25.0

# read_frames decodes through gaps up to this many frames instead of seeking (a seek lands on a
# key frame and decodes from there, so small gaps are cheaper to decode through).
_SEEK_GAP = 32


@dataclass(frozen=True)
class Frame:
    """One decoded frame.

    Attributes
    ----------
    index
        0-based position of the frame in presentation order.
    time_s
        Presentation time in seconds from the first frame (``index / fps`` for folders).
    image
        ``(H, W, 3)`` uint8 RGB.
    """

    index: int
    time_s: float
    image: np.ndarray


class FrameSource(ABC):
    """An iterable of :class:`Frame`; use as a context manager or call :meth:`close`.

    Attributes
    ----------
    path
        The file or folder (``Path``), or the camera index (``int``).
    fps
        Frames per second (float).
    size
        ``(width, height)`` in pixels.
    n_frames
        Number of frames, or None when unknown (cameras).
    has_audio
        Whether the source has an audio stream (video files only).
    """

    path: Path | int
    fps: float
    size: tuple[int, int]
    n_frames: int | None
    has_audio: bool = False

    @abstractmethod
    def __iter__(self) -> Iterator[Frame]:
        """Yield the frames from the first, each iteration starting again."""

    def read(self, indices: Sequence[int]) -> list[Frame]:
        """Return the frames at ``indices`` (any order, repeats allowed), in that order."""
        raise MediaError(f"{self.path}: this source does not support random access")

    def count(self) -> int:
        """Return the exact number of frames."""
        if self.n_frames is None:
            raise MediaError(f"{self.path}: the number of frames of this source is unknown")
        return self.n_frames

    def close(self) -> None:  # noqa: B027 - most sources hold nothing open between iterations
        """Release the source."""

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return (f"{type(self).__name__}({str(self.path)!r}, fps={self.fps:g}, size={self.size}, "
                f"n_frames={self.n_frames})")

    def _check_indices(self, indices: Iterable[int]) -> list[int]:
        wanted = [int(i) for i in indices]
        n = self.count()
        bad = [i for i in wanted if not 0 <= i < n]
        if bad:
            raise MediaError(f"{self.path}: frame {bad[0]} requested but it has {n} frames")
        return wanted


# --- video files ------------------------------------------------------------------------------


def _open_container(path: Path) -> av.container.InputContainer:
    if not path.exists():
        raise MediaError(f"video {path}: no such file")
    try:
        container = av.open(str(path), mode="r")
    except (av.FFmpegError, OSError, ValueError) as exc:
        raise MediaError(f"video {path}: cannot be opened ({exc})") from None
    if not container.streams.video:
        container.close()
        raise MediaError(f"video {path}: has no video stream")
    return container


class _VideoFile(FrameSource):
    """A video file decoded with PyAV (threaded decoding)."""

    def __init__(self, path: Path, fps: float | None = None) -> None:
        self.path = path
        self._open: list[av.container.InputContainer] = []
        self._pts: list[int] | None = None
        with _open_container(path) as container:
            stream = container.streams.video[0]
            rate = stream.average_rate or stream.guessed_rate or stream.base_rate
            if fps is None and not rate:
                raise MediaError(f"video {path}: frame rate unknown; pass fps")
            self._fixed_fps = fps is not None
            self.fps = float(fps if fps is not None else rate)
            self.size = (stream.codec_context.width, stream.codec_context.height)
            self.n_frames = int(stream.frames) if stream.frames else None
            self.has_audio = bool(container.streams.audio)
            self._time_base = stream.time_base
            self._start = stream.start_time or 0

    def _container(self) -> tuple[av.container.InputContainer, av.video.stream.VideoStream]:
        container = _open_container(self.path)
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"  # frame + slice threads; decoding keeps up with several streams
        self._open.append(container)
        return container, stream

    def _release(self, container: av.container.InputContainer) -> None:
        if container in self._open:
            self._open.remove(container)
        container.close()

    def _frame(self, index: int, frame: av.VideoFrame) -> Frame:
        # to_ndarray keeps FFmpeg's padded line stride; dlib and numba kernels need contiguous rows.
        image = np.ascontiguousarray(frame.to_ndarray(format="rgb24"))
        if self._fixed_fps or frame.pts is None:
            t = index / self.fps
        else:
            t = float((frame.pts - self._start) * self._time_base)
        return Frame(index, t, image)

    def _decode(self, container, stream) -> Iterator[av.VideoFrame]:
        try:
            yield from container.decode(stream)
        except av.FFmpegError as exc:
            raise MediaError(f"video {self.path}: decoding failed ({exc})") from None

    def __iter__(self) -> Iterator[Frame]:
        container, stream = self._container()
        try:
            for index, frame in enumerate(self._decode(container, stream)):
                yield self._frame(index, frame)
        finally:
            self._release(container)

    def _pts_table(self) -> list[int]:
        """Presentation timestamps of every frame in order, from demuxing (no decoding)."""
        if self._pts is None:
            container, stream = self._container()
            try:
                pts = [p.pts for p in container.demux(stream) if p.size and p.pts is not None]
            except av.FFmpegError as exc:
                raise MediaError(f"video {self.path}: reading packets failed ({exc})") from None
            finally:
                self._release(container)
            self._pts = sorted(pts)
        return self._pts

    def count(self) -> int:
        return len(self._pts_table())

    def read(self, indices: Sequence[int]) -> list[Frame]:
        wanted = self._check_indices(indices)
        table = self._pts_table()
        index_of = {pts: i for i, pts in enumerate(table)}
        targets = sorted(set(wanted))
        got: dict[int, Frame] = {}
        container, stream = self._container()
        try:
            frames = None
            position = None  # index of the next frame the decoder will deliver, if known
            for target in targets:
                if frames is None or position is None or not 0 <= target - position <= _SEEK_GAP:
                    container.seek(table[target], stream=stream, backward=True, any_frame=False)
                    frames = self._decode(container, stream)
                    position = None
                for frame in frames:
                    index = index_of.get(frame.pts)
                    if index is None:  # no usable timestamps: decode through from the start
                        return self._read_through(wanted)
                    position = index + 1
                    if index == target:
                        got[target] = self._frame(index, frame)
                        break
                    if index > target:  # the seek overshot (should not happen): start over
                        return self._read_through(wanted)
                else:
                    return self._read_through(wanted)
        finally:
            self._release(container)
        return [got[i] for i in wanted]

    def _read_through(self, wanted: list[int]) -> list[Frame]:
        targets = set(wanted)
        last = max(targets)
        got = {}
        for frame in self:
            if frame.index in targets:
                got[frame.index] = frame
            if frame.index >= last:
                break
        return [got[i] for i in wanted]

    def close(self) -> None:
        for container in list(self._open):
            self._release(container)


# --- folders of images ------------------------------------------------------------------------


def _natural_key(path: Path) -> list:
    # "frame2" before "frame10"; zero-padded names sort the same as plain sorting.
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", path.name)]


class _ImageFiles(FrameSource):
    """Images in a folder (or a single image), in natural name order."""

    def __init__(self, path: Path, files: list[Path], fps: float | None) -> None:
        if not files:
            raise MediaError(f"folder {path}: no images ({', '.join(IMAGE_SUFFIXES)})")
        self.path = path
        self.files: tuple[Path, ...] = tuple(files)  # in frame order
        self.fps = float(fps) if fps else DEFAULT_FPS
        first = read_image(files[0])  # the size comes from the first image
        self.size = (first.shape[1], first.shape[0])
        self.n_frames = len(files)

    def _load(self, index: int) -> Frame:
        image = read_image(self.files[index])
        if (image.shape[1], image.shape[0]) != self.size:
            raise MediaError(f"image {self.files[index]}: size {image.shape[1]}x{image.shape[0]}"
                             f" differs from the first image's {self.size[0]}x{self.size[1]}")
        return Frame(index, index / self.fps, image)

    def __iter__(self) -> Iterator[Frame]:
        for index in range(len(self.files)):
            yield self._load(index)

    def read(self, indices: Sequence[int]) -> list[Frame]:
        return [self._load(i) for i in self._check_indices(indices)]


class FrameList(FrameSource):
    """Frames held in memory (e.g. collected from a camera or a browser), as a source.

    ``name`` stands in for a path in messages; every image must be ``(H, W, 3)`` uint8 of one
    size.
    """

    def __init__(self, images: Sequence[np.ndarray], fps: float = DEFAULT_FPS,
                 name: str = "captured frames") -> None:
        if not images:
            raise MediaError(f"{name}: no frames")
        first = np.asarray(images[0])
        if first.ndim != 3 or first.shape[2] != 3 or first.dtype != np.uint8:
            raise MediaError(f"{name}: frames must be (H, W, 3) uint8, got {first.dtype} "
                             f"{first.shape}")
        self.images = [np.ascontiguousarray(im) for im in images]
        if any(im.shape != first.shape for im in self.images):
            raise MediaError(f"{name}: the frames differ in size")
        self.path = Path(name)
        self.fps = float(fps)
        self.size = (first.shape[1], first.shape[0])
        self.n_frames = len(self.images)

    def __iter__(self) -> Iterator[Frame]:
        for i, image in enumerate(self.images):
            yield Frame(i, i / self.fps, image)

    def read(self, indices: Sequence[int]) -> list[Frame]:
        return [Frame(i, i / self.fps, self.images[i]) for i in self._check_indices(indices)]


# --- cameras ----------------------------------------------------------------------------------


class _Camera(FrameSource):
    """A camera through OpenCV; frames are timed by the clock from the first frame."""

    def __init__(self, index: int, fps: float | None) -> None:
        self.path = index
        self._cap = cv2.VideoCapture(index)
        if not self._cap.isOpened():
            self._cap.release()
            raise MediaError(f"camera {index}: cannot be opened")
        reported = self._cap.get(cv2.CAP_PROP_FPS)
        self.fps = float(fps or reported or DEFAULT_FPS)
        self.size = (int(self._cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
                     int(self._cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        self.n_frames = None

    def __iter__(self) -> Iterator[Frame]:
        start = None
        index = 0
        while self._cap.isOpened():
            ok, bgr = self._cap.read()
            if not ok:
                return
            now = time.monotonic()
            start = now if start is None else start
            yield Frame(index, now - start, np.ascontiguousarray(bgr[:, :, ::-1]))
            index += 1

    def close(self) -> None:
        self._cap.release()


# --- public -----------------------------------------------------------------------------------


def open_frames(source: str | os.PathLike | int | FrameSource,
                fps: float | None = None) -> FrameSource:
    """Open a video file, a folder of images, a single image, or a camera.

    Parameters
    ----------
    source
        A video file (any format FFmpeg reads), a folder of images (``.jpg``, ``.png``, ``.ppm``,
        ``.bmp``, ``.tif``, ...; natural name order, so ``f2`` precedes ``f10``), an image file
        (one frame), or a camera index as an int or digit string (an existing file or folder of
        that name wins). A FrameSource is returned as is.
    fps
        Frame rate to assume. Folders and images default to 25; cameras to what they report.
        For a video file it overrides the stream's rate, and ``time_s`` becomes ``index / fps``.

    Returns
    -------
    FrameSource
        Iterable of :class:`Frame` (RGB uint8), with ``fps``, ``size``, ``n_frames``, ``path``,
        ``has_audio`` and ``close()``.

    Raises
    ------
    MediaError
        Missing or unreadable file, a folder with no images, or a camera that cannot open.
    """
    if isinstance(source, FrameSource):
        return source
    if isinstance(source, int) and not isinstance(source, bool):
        return _Camera(source, fps)
    path = Path(source)
    if path.is_dir():
        files = sorted((p for p in path.iterdir()
                        if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES
                        and not p.name.startswith(".")), key=_natural_key)
        return _ImageFiles(path, files, fps)
    if path.is_file():
        if path.suffix.lower() in IMAGE_SUFFIXES:
            return _ImageFiles(path, [path], fps)
        return _VideoFile(path, fps)
    if isinstance(source, str) and source.strip().isdigit():
        return _Camera(int(source), fps)
    raise MediaError(f"{path}: no such file or folder")


def read_frames(source: str | os.PathLike | FrameSource,
                indices: Iterable[int]) -> list[Frame]:
    """Return specific frames, in the order of ``indices`` (repeats allowed).

    Video files seek to the key frame before each wanted frame and decode from there (frames
    are identified by their timestamps, so the result equals a sequential decode); gaps of up
    to 32 frames are decoded through instead.

    Raises
    ------
    MediaError
        An index outside ``0 .. n - 1``, a camera, or an unreadable source.
    """
    indices = list(indices)
    if isinstance(source, FrameSource):
        return source.read(indices)
    with open_frames(source) as frames:
        return frames.read(indices)


def count_frames(source: str | os.PathLike | FrameSource) -> int:
    """Return the exact number of frames (video files: by demuxing packets, without decoding).

    Raises
    ------
    MediaError
        An unreadable source, or a camera.
    """
    if isinstance(source, FrameSource):
        return source.count()
    with open_frames(source) as frames:
        return frames.count()
