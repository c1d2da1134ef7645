"""Write H.264 video (libx264, yuv420p) with PyAV, optionally carrying over a source's audio."""

from __future__ import annotations

import contextlib
import os
from fractions import Fraction
from pathlib import Path
from types import TracebackType

import av
import cv2
import numpy as np

from .._atomic import atomic_output
from ..errors import MediaError

__all__ = ["VideoWriter"]


class _AudioCopy:
    """Feeds a source's audio into the output: remuxed packets, or re-encoded to AAC.

    Audio is muxed as the video advances (up to the time of the last written frame), so the file
    is interleaved and nothing is buffered; it is cut at the end of the video. Source timestamps
    are taken relative to the start of the source's video stream, keeping lip sync.
    """

    def __init__(self, source: Path, output: av.container.OutputContainer) -> None:
        self.source = source
        try:
            self._input = av.open(str(source))
        except (av.FFmpegError, OSError) as exc:
            raise MediaError(f"audio source {source}: cannot be opened ({exc})") from None
        self._in = self._input.streams.audio[0]
        video = self._input.streams.video
        start = video[0].start_time if video and video[0].start_time is not None else 0
        # Offset (in audio time base) of the source's first video frame.
        self._origin = (
            int(round(start * video[0].time_base / self._in.time_base)) if video else 0
        )
        self._packets = None
        self._pending = None
        self.reencode = self._in.codec_context.name not in output.supported_codecs
        if self.reencode:
            self._out = self._add_aac(output)
        else:
            self._out = output.add_stream_from_template(self._in)

    def _add_aac(self, output: av.container.OutputContainer):
        ctx = self._in.codec_context
        stream = output.add_stream("aac", rate=ctx.sample_rate or 48000)
        stream.layout = ctx.layout.name if ctx.layout and ctx.layout.nb_channels <= 2 else "stereo"
        stream.bit_rate = 160_000
        self._resampler = av.AudioResampler(format="fltp", layout=stream.layout.name,
                                            rate=stream.rate)
        return stream

    @classmethod
    def probe(cls, source: str | os.PathLike) -> bool:
        """Whether ``source`` has an audio stream."""
        try:
            with av.open(str(source)) as container:
                return bool(container.streams.audio)
        except (av.FFmpegError, OSError) as exc:
            raise MediaError(f"audio source {source}: cannot be opened ({exc})") from None

    def switch_to_aac(self, output: av.container.OutputContainer) -> None:
        """Re-encode instead (the container refused the codec); ``output`` is a fresh container."""
        self.reencode = True
        self._out = self._add_aac(output)

    def _source_packets(self):
        for packet in self._input.demux(self._in):
            if packet.dts is None or packet.pts is None:
                continue
            yield packet

    def pump(self, until_s: float | None) -> None:
        """Mux source audio up to ``until_s`` seconds of output time (None: flush the encoder)."""
        if self._packets is None:
            self._packets = self._source_packets()
        container = self._out.container
        while True:
            packet = self._pending or next(self._packets, None)
            self._pending = None
            if packet is None:
                break
            t = float((packet.pts - self._origin) * self._in.time_base)
            if until_s is not None and t >= until_s:
                self._pending = packet
                return
            if self.reencode:
                for frame in packet.decode():
                    frame.pts = None  # let the encoder count samples from 0
                    for resampled in self._resampler.resample(frame):
                        for out in self._out.encode(resampled):
                            container.mux(out)
            else:
                packet.pts -= self._origin
                packet.dts -= self._origin
                packet.stream = self._out
                container.mux(packet)
        if until_s is None and self.reencode:
            for out in self._out.encode(None):
                container.mux(out)

    def finish(self, end_s: float) -> None:
        """Mux the audio that plays during the video (up to ``end_s``) and flush."""
        self.pump(end_s)
        self._pending = None
        self._packets = iter(())
        self.pump(None)

    def close(self) -> None:
        self._input.close()


def _exact_rate(fps: float | Fraction) -> Fraction:
    """The frame rate as a fraction; NTSC-style rates (29.97, 23.976, 59.94) become n*1000/1001."""
    if isinstance(fps, Fraction):
        return fps
    ntsc = round(fps * 1.001)
    if abs(fps - round(fps)) > 1e-3 and abs(fps - ntsc * 1000 / 1001) < 2e-3:
        return Fraction(ntsc * 1000, 1001)
    return Fraction(fps).limit_denominator(1001)


class VideoWriter:
    """Write RGB frames to an H.264 file, atomically.

    Frames are encoded by libx264 (its own threads) as yuv420p. The file is written under a
    temporary name and renamed on :meth:`close`; if the ``with`` block raises, nothing is left
    at ``path``.

    Parameters
    ----------
    path
        Output file; the container comes from the suffix (``.mp4``, ``.mkv``, ``.mov``).
    fps
        Frame rate: a Fraction is used as is; a float becomes the nearest fraction with
        denominator <= 1001, except that NTSC rates (29.97, 23.976, 59.94) become 30000/1001 etc.
    size
        ``(width, height)`` of the frames passed to :meth:`write`. yuv420p needs even sizes:
        an odd width or height is *padded* by one column/row repeating the edge pixels, so the
        file is ``(width + width % 2, height + height % 2)``.
    audio_from
        A video (or audio) file whose audio stream is copied into the output: packets are remuxed
        when the container accepts the codec, otherwise re-encoded to AAC. Times are kept
        relative to that file's first video frame, and the audio is cut where the video ends.
        Ignored if the file has no audio.
    crf
        libx264 constant rate factor (0 lossless ... 51; 18 is visually lossless).
    preset
        libx264 preset (``"ultrafast"`` ... ``"veryslow"``).
    threads
        libx264 threads (0: FFmpeg's choice). 1 is the cheapest per frame when several writers
        run at once, each in its own thread (see ``ThreadedWriter``).

    Examples
    --------
    >>> with VideoWriter("out.mp4", 25, (640, 480)) as w:  # doctest: +SKIP
    ...     for rgb in frames:
    ...         w.write(rgb)
    """

    def __init__(
        self,
        path: str | os.PathLike,
        fps: float,
        size: tuple[int, int],
        audio_from: str | os.PathLike | None = None,
        crf: int = 18,
        preset: str = "veryfast",
        threads: int = 0,
    ) -> None:
        self.path = Path(path)
        self.size = (int(size[0]), int(size[1]))
        if self.size[0] <= 0 or self.size[1] <= 0:
            raise MediaError(f"video {self.path}: bad frame size {size}")
        if not fps or fps <= 0:
            raise MediaError(f"video {self.path}: bad frame rate {fps}")
        self.fps = float(fps)
        self._rate = _exact_rate(fps)
        self._coded = (self.size[0] + self.size[0] % 2, self.size[1] + self.size[1] % 2)
        self._crf, self._preset, self._threads = int(crf), str(preset), int(threads)
        # The I420 frame, reused: the encoder copies it in (x264 takes its input pictures
        # into its own frames when given them), so the next frame may overwrite it.
        self._yuv = np.empty((self._coded[1] * 3 // 2, self._coded[0]), np.uint8)
        self.n_written = 0
        self._closed = False
        self._audio: _AudioCopy | None = None
        self._stack = contextlib.ExitStack()
        try:
            self._tmp = self._stack.enter_context(atomic_output(self.path))
            audio = Path(audio_from) if audio_from is not None else None
            self._container = self._open(audio)
        except BaseException as exc:
            self._stack.__exit__(type(exc), exc, exc.__traceback__)  # removes the temporary file
            raise

    def _open(self, audio: Path | None) -> av.container.OutputContainer:
        try:
            container = av.open(str(self._tmp), mode="w")
        except (av.FFmpegError, OSError, ValueError) as exc:
            raise MediaError(f"video {self.path}: cannot be created ({exc})") from None
        try:
            self._stream = self._add_video(container)
            if audio is not None and _AudioCopy.probe(audio):
                self._audio = _AudioCopy(audio, container)
            try:
                container.start_encoding()
            except av.FFmpegError:
                if self._audio is None or self._audio.reencode:
                    raise
                # The muxer refused the copied audio stream: start again with AAC.
                container.close()
                container = av.open(str(self._tmp), mode="w")
                self._stream = self._add_video(container)
                self._audio.switch_to_aac(container)
                container.start_encoding()
        except av.FFmpegError as exc:
            container.close()
            if self._audio is not None:
                self._audio.close()
            raise MediaError(f"video {self.path}: cannot start encoding ({exc})") from None
        return container

    def _add_video(self, container: av.container.OutputContainer):
        stream = container.add_stream("libx264", rate=self._rate)
        stream.width, stream.height = self._coded
        stream.pix_fmt = "yuv420p"
        stream.options = {"crf": str(self._crf), "preset": self._preset}
        stream.codec_context.time_base = 1 / self._rate
        if self._threads > 0:
            stream.codec_context.thread_count = self._threads
        return stream

    def write(self, rgb: np.ndarray) -> None:
        """Encode one ``(height, width, 3)`` uint8 RGB frame (of the writer's ``size``)."""
        if self._closed:
            raise MediaError(f"video {self.path}: write after close")
        rgb = np.asarray(rgb)
        width, height = self.size
        if rgb.shape != (height, width, 3) or rgb.dtype != np.uint8:
            raise MediaError(f"video {self.path}: expected a ({height}, {width}, 3) uint8 frame, "
                             f"got {rgb.shape} {rgb.dtype}")
        if self._coded != self.size:
            pad = ((0, self._coded[1] - height), (0, self._coded[0] - width), (0, 0))
            rgb = np.pad(rgb, pad, mode="edge")
        # OpenCV's SIMD RGB -> I420 conversion is several times cheaper than swscale's; the
        # frame wraps its buffer (from_ndarray's copy, with the GIL held, cost 0.3 ms).
        cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2YUV_I420, dst=self._yuv)
        frame = av.VideoFrame.from_numpy_buffer(self._yuv, format="yuv420p")
        frame.pts = self.n_written
        frame.time_base = 1 / self._rate
        try:
            for packet in self._stream.encode(frame):
                self._container.mux(packet)
            self.n_written += 1
            if self._audio is not None:
                self._audio.pump(self.n_written / self._rate)
        except av.FFmpegError as exc:
            raise MediaError(f"video {self.path}: encoding failed ({exc})") from None

    def close(self) -> None:
        """Flush the encoder, finish the file and move it to ``path``."""
        if self._closed:
            return
        self._closed = True
        try:
            try:
                for packet in self._stream.encode(None):
                    self._container.mux(packet)
                if self._audio is not None:
                    self._audio.finish(float(self.n_written / self._rate))
            except av.FFmpegError as exc:
                raise MediaError(f"video {self.path}: finishing failed ({exc})") from None
            finally:
                self._container.close()
                if self._audio is not None:
                    self._audio.close()
        except BaseException as exc:
            self._stack.__exit__(type(exc), exc, exc.__traceback__)
            raise
        self._stack.close()  # renames the temporary file to path

    def abort(self) -> None:
        """Stop without keeping anything: the temporary file is removed, ``path`` untouched."""
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(av.FFmpegError):
            self._container.close()
        if self._audio is not None:
            self._audio.close()
        err = MediaError("aborted")
        self._stack.__exit__(type(err), err, None)

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
