"""``aamclone live``'s web server: one page, a WebSocket per tab, MJPEG streams per target.

Protocol of ``/ws`` (one WebSocket per browser tab):

- binary, page -> server: a camera frame, ``[u32 n][n bytes JSON header][JPEG]``; the header
  is ``{"t": client_ms, "id": n}``. The page sends a frame only when the previous reply has come
  (one in flight); the server keeps only the newest unprocessed frame anyway (latest wins), so
  latency cannot build up.
- binary, server -> page: ``[u32 n][JSON][JPEG per target]``; the header has ``t`` and ``id``
  echoed, ``status``, ``points`` (the source's landmarks in the sent frame's pixels),
  ``work_ms``, ``names`` and ``sizes`` (bytes of each JPEG).
- text JSON either way for everything else: page -> server ``{"type": "settings", ...}``,
  ``{"type": "calibrate"}``, ``{"type": "record", "on": bool}``; server -> page ``hello``,
  ``calibrating`` (prompt, progress), ``building``, ``calibrated``, ``settings``,
  ``recorded``, ``error``.

A tab that closes frees its session (its recording, if any, is finished and kept).

Who may connect is ``_guard``'s (Host, Origin, token). Each client is held to limits that keep
it from hurting the others: a frame message of at most ``MAX_MESSAGE_BYTES`` (a text message
``MAX_TEXT_BYTES``), ``LiveConfig.max_fps`` frames a second (the rest are dropped unprocessed),
``LiveConfig.max_clients`` pages and ``LiveConfig.max_streams`` MJPEG streams at once. A client
sending frames too fast is read no faster than its rate (held back at its socket) and served
at ``FLOOD_FPS`` while it does. Each overrun is one error message to that client (at most one
a second), never a closed server.
"""


import asyncio
import contextlib
import json
import struct
import threading
import time
import warnings
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..clone import GAIN_REGIONS_68, METHODS
from ..errors import AamcloneError
from ..fit import LOST, default_tracker
from ..model import AAM
from ..session import (
    ClonePipeline,
    CloneSession,
    CloneSettings,
    FrameHub,
    VideoSink,
    decode_jpeg,
    encode_jpeg,
    single_threaded_libraries,
)
from ._calibrate import PROMPTS, Calibration, Prompt, load_cached
from ._guard import Guard, GuardMiddleware

if TYPE_CHECKING:  # FastAPI is imported when an app is made
    from fastapi import FastAPI

__all__ = ["MAX_MESSAGE_BYTES", "LiveConfig", "LiveServer", "create_app", "fake_camera_args",
           "serving"]

#: Frame rate written into recordings of a browser session (its real rate varies).
RECORD_FPS = 25.0


@dataclass
class LiveConfig:
    """What ``aamclone live`` serves.

    ``source_model`` None: each page calibrates (or the cached model at ``cache_path`` is
    used). ``source``: a server-side video or camera drives the clones instead of the page's
    camera. ``settings``: every session's to start with (each page then changes its own).
    ``echo``: no cloning, every target shows the frame sent (the benchmark's baseline).
    """

    targets: list[tuple[str, AAM]]
    source_model: AAM | None = None
    source: str | int | None = None
    cache_path: Path | None = None
    record_dir: Path = Path(".")
    settings: CloneSettings = field(default_factory=CloneSettings)
    echo: bool = False
    jpeg_quality: int = 80
    prompts: tuple[Prompt, ...] = PROMPTS  # the calibration's
    guard: Guard = field(default_factory=Guard)  # who may connect (no token by default)
    max_clients: int = 8  # pages at once
    max_fps: float = 30.0  # frames a second one page may send
    max_streams: int = 16  # MJPEG streams at once


def _pack(header: dict, payloads: list[bytes]) -> bytes:
    head = json.dumps(header).encode()
    return b"".join([struct.pack("<I", len(head)), head, *payloads])


def _unpack(data: bytes) -> tuple[dict, bytes]:
    """Header and payload of a binary frame message; ValueError on anything malformed."""
    if len(data) < 4:
        raise ValueError("message too short")
    (n,) = struct.unpack_from("<I", data)
    if n > 4096 or 4 + n > len(data):
        raise ValueError("bad header length")
    try:
        header = json.loads(data[4 : 4 + n])
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"header is not JSON ({exc})") from None
    if not isinstance(header, dict):
        raise ValueError("header is not a JSON object")
    return header, data[4 + n :]


#: Largest frame a page may send (pixels).
MAX_PIXELS = 1920 * 1080
#: Largest binary message: the header and a raw RGBA frame of ``MAX_PIXELS``.
MAX_MESSAGE_BYTES = 4 + 4096 + 4 * MAX_PIXELS
#: Largest text (control) message.
MAX_TEXT_BYTES = 64 * 1024
#: What uvicorn itself takes in one WebSocket message: a larger one closes the connection
#: (1009) before it is read whole; between MAX_MESSAGE_BYTES and this, the client is told.
WS_MAX_SIZE = 2 * MAX_MESSAGE_BYTES
#: uvicorn's settings for this app: the message size above; a stream still open at shutdown is
#: cut after 2 s (it would otherwise keep the server up until the viewer leaves).
UVICORN_OPTIONS = {"ws_max_size": WS_MAX_SIZE, "timeout_graceful_shutdown": 2}
#: Frames a page may send at once above its rate (a camera's jitter).
FRAME_BURST = 5
#: Frames a second a client is served at while it sends faster than max_fps.
FLOOD_FPS = 5.0
#: Control messages a client may send a second (a slider dragged sends about 60), and at once.
CONTROL_RATE, CONTROL_BURST = 100, 20
#: Seconds between two error messages about the same kind of overrun.
OVERRUN_NOTICE_S = 1.0


def _settings_doc(session: CloneSession) -> dict:
    """What a page is told of a session's settings: every one
    (:meth:`~aamclone.session.CloneSettings.as_dict`, as :meth:`CloneSession.update` left
    them) and ``active``, the targets rendered."""
    return {**session.settings.as_dict(), "active": session.active}


def _decode_frame(header: dict, payload: bytes) -> np.ndarray:
    """The RGB image of a frame message: ``format`` "rgba" (with ``width``, ``height``) or
    "jpeg" (also PNG); ValueError saying what is wrong."""
    fmt = header.get("format", "jpeg")
    if fmt == "rgba":
        try:
            w, h = int(header["width"]), int(header["height"])
        except (KeyError, TypeError, ValueError):
            raise ValueError("an rgba frame needs integer width and height") from None
        if not (16 <= w and 16 <= h and w * h <= MAX_PIXELS):
            raise ValueError(f"bad rgba frame size {w}x{h}")
        if len(payload) != w * h * 4:
            raise ValueError(f"rgba {w}x{h} needs {w * h * 4} bytes, got {len(payload)}")
        return np.ascontiguousarray(np.frombuffer(payload, np.uint8).reshape(h, w, 4)[:, :, :3])
    if fmt != "jpeg":
        raise ValueError(f"unknown frame format {fmt!r} (rgba or jpeg)")
    image = decode_jpeg(payload)
    if image is None:
        raise ValueError(f"not a JPEG or PNG image ({len(payload)} bytes)")
    if image.shape[0] * image.shape[1] > MAX_PIXELS:
        raise ValueError(f"frame too large ({image.shape[1]}x{image.shape[0]})")
    return image


class LiveServer:
    """The state behind the app: the models, the server-side source and the frame hub."""

    def __init__(self, config: LiveConfig) -> None:
        self.config = config
        self.names = [n for n, _ in config.targets]
        self.hub = FrameHub(self.names)
        self._model_lock = threading.Lock()
        self.source_model = config.source_model
        if self.source_model is None and config.cache_path is not None:
            self.source_model = load_cached(config.cache_path)
        self.pipeline: ClonePipeline | None = None  # the server-side source's
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.source_error: str | None = None
        self.clients = 0

    # -- sessions ------------------------------------------------------------------------------
    def new_session(self) -> CloneSession:
        with self._model_lock:
            model = self.source_model
        if model is None:
            raise AamcloneError("no source model yet: calibrate first")
        tracker = default_tracker(model, init="landmarker")
        return CloneSession(model, self.config.targets, tracker, self.config.settings)

    def set_source_model(self, model: AAM) -> None:
        with self._model_lock:
            self.source_model = model

    # -- the server-side source ------------------------------------------------------------------
    def start_source(self) -> None:
        if self.config.source is None:
            return
        self.pipeline = ClonePipeline(self.new_session(), [self.hub])
        self._thread = threading.Thread(target=self._run_source, name="live-source",
                                        daemon=True)
        self._thread.start()

    def _run_source(self) -> None:
        assert self.pipeline is not None
        try:
            self.pipeline.run(self.config.source, stop=self._stop, realtime=True, loop=True)
            if not self._stop.is_set():
                self.source_error = f"source {self.config.source}: no more frames (it stopped)"
        except AamcloneError as exc:
            self.source_error = str(exc)
        except Exception as exc:  # keep the server up for the pages; say what happened
            self.source_error = f"source {self.config.source}: {type(exc).__name__}: {exc}"
        if self.source_error:
            warnings.warn(self.source_error, stacklevel=1)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
        if self.pipeline is not None:
            self.pipeline.close()
        self.hub.close()

    def state(self) -> dict:
        p = self.pipeline
        return {
            "targets": self.names,
            "mode": "server" if self.config.source is not None else "browser",
            "calibrated": self.source_model is not None or self.config.echo,
            "settings": _settings_doc(p.session) if p is not None else None,
            "frames": p.stats.frames if p is not None else None,
            "fps": round(p.stats.fps, 2) if p is not None else None,
            "source_error": self.source_error,
            "clients": self.clients,
        }


class _Bucket:
    """A token bucket: ``burst`` messages at once, refilled at ``rate`` a second."""

    def __init__(self, rate: float, burst: int) -> None:
        self.rate, self.burst = rate, float(burst)
        self.tokens, self.at = float(burst), time.monotonic()

    def take(self) -> float:
        """0 if a message may go now (and takes its token), else the seconds until one may."""
        now = time.monotonic()
        self.tokens = min(self.burst, self.tokens + (now - self.at) * self.rate)
        self.at = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return 0.0
        return (1.0 - self.tokens) / self.rate


class _Client:
    """One page's WebSocket: its own session, pipeline, calibration and recording."""

    def __init__(self, server: LiveServer, ws) -> None:
        self.server, self.ws = server, ws
        self.pipeline: ClonePipeline | None = None
        self.calibration: Calibration | None = None
        self.recording: VideoSink | None = None
        self.slot: tuple[dict, bytes] | None = None  # the newest unprocessed frame
        self.wake = asyncio.Event()
        self.building = False
        self._busy = threading.Lock()  # held while a frame is processed in a worker thread
        self.frame_rate = _Bucket(server.config.max_fps, FRAME_BURST)
        self.flooding_until = -1e9  # served at FLOOD_FPS until then
        self.control_rate = _Bucket(CONTROL_RATE, CONTROL_BURST)
        self._noticed: dict[str, float] = {}  # overrun kind -> when it was last said

    async def overrun(self, kind: str, message: str, frame_id=None) -> None:
        """Refuse one message, saying so to the client at most once a second for each
        ``kind`` (a flood is not answered message by message)."""
        now = time.monotonic()
        if now - self._noticed.get(kind, -1e9) < OVERRUN_NOTICE_S:
            return
        self._noticed[kind] = now
        await self.send_json({"type": "error", "id": frame_id, "limit": kind,
                              "message": message})

    async def send_json(self, obj: dict) -> None:
        await self.ws.send_text(json.dumps(obj))

    async def start_pipeline(self) -> None:
        session = await asyncio.to_thread(self.server.new_session)
        self.pipeline = ClonePipeline(session, [self.server.hub], limit_threads=False)
        await self.send_json({"type": "settings", "settings": _settings_doc(session)})

    # -- control messages --------------------------------------------------------------------
    async def on_text(self, text: str) -> float:
        """Act on a control message; the seconds to wait before reading the next (0 unless
        the client sends them too fast)."""
        if len(text) > MAX_TEXT_BYTES:
            await self.overrun("text-size", f"control message of {len(text)} characters: the "
                               f"most is {MAX_TEXT_BYTES}")
            return 0.0
        wait = self.control_rate.take()
        if wait:
            await self.overrun("control-rate", f"more than {CONTROL_RATE} control messages a "
                               "second; the extra ones are dropped")
            return wait
        await self._on_control(text)
        return 0.0

    async def _on_control(self, text: str) -> None:
        try:
            msg = json.loads(text)
            kind = msg.get("type") if isinstance(msg, dict) else None
        except json.JSONDecodeError:
            kind = None
        if kind == "settings":
            target = self.server.pipeline if self.server.config.source is not None \
                else self.pipeline
            options = {k: v for k, v in msg.items() if k != "type"}
            if target is None:
                await self.send_json({"type": "error", "message": "nothing to configure yet"})
                return
            try:
                target.update(**options)
            except (ValueError, TypeError) as exc:
                await self.send_json({"type": "error", "message": f"settings: {exc}"})
                return
            await self.send_json({"type": "settings", "settings": _settings_doc(target.session)})
        elif kind == "calibrate":
            if self.server.config.source is not None:
                await self.send_json({"type": "error", "message":
                                      "calibration is for the page's camera; this server "
                                      "clones its --source"})
                return
            await self.stop_recording()
            self.calibration = Calibration(self.server.config.prompts)
            await self.send_json({"type": "calibrating",
                                  "prompt": self.server.config.prompts[0].text,
                                  "progress": 0.0})
        elif kind == "record":
            if msg.get("on"):
                await self.start_recording()
            else:
                await self.stop_recording()
        else:
            await self.send_json({"type": "error", "message":
                                  f"unknown message {text[:60]!r}"})

    async def start_recording(self) -> None:
        if self.pipeline is None or self.recording is not None:
            return
        stamp = time.strftime("%Y%m%d-%H%M%S")
        path = self.server.config.record_dir / f"live-{stamp}.mp4"
        try:
            sink = await asyncio.to_thread(VideoSink.for_session, self.pipeline.session, path,
                                           RECORD_FPS)
        except AamcloneError as exc:
            await self.send_json({"type": "error", "message": f"recording: {exc}"})
            return
        self.recording = sink
        self.pipeline.add_sink(sink)
        await self.send_json({"type": "recording", "paths": [str(p) for p in sink.paths]})

    async def stop_recording(self) -> None:
        sink, self.recording = self.recording, None
        if sink is None or self.pipeline is None:
            return
        await asyncio.to_thread(self.pipeline.remove_sink, sink)
        with contextlib.suppress(Exception):
            await self.send_json({"type": "recorded", "paths": [str(p) for p in sink.paths],
                                  "frames": sink.n_written})

    # -- frames ------------------------------------------------------------------------------
    def process(self, header: dict, payload: bytes) -> tuple[dict, list[bytes]]:
        """Decode, clone (or calibrate), encode: runs in a worker thread."""
        with self._busy:
            return self._process(header, payload)

    def _process(self, header: dict, payload: bytes) -> tuple[dict, list[bytes]]:
        t0 = time.perf_counter()
        reply = {"type": "frame", "t": header.get("t"), "id": header.get("id")}
        try:
            image = _decode_frame(header, payload)
        except ValueError as exc:
            return {**reply, "type": "error",
                    "message": f"frame {header.get('id')}: {exc}"}, []
        q = self.server.config.jpeg_quality
        if self.server.config.echo:
            data = encode_jpeg(image, q)
            return {**reply, "status": "echo", "points": [], "names": self.server.names,
                    "sizes": [len(data)] * len(self.server.names),
                    "work_ms": (time.perf_counter() - t0) * 1e3}, [data] * len(self.server.names)
        if self.building:
            return {**reply, "type": "building"}, []
        if self.calibration is not None:
            prompt = self.calibration.add(image, time.monotonic())
            if prompt is not None:
                return {**reply, "type": "calibrating", "prompt": prompt.text,
                        "progress": self.calibration.progress()}, []
            self.building = True
            return {**reply, "type": "calibration-done"}, []
        if self.pipeline is None:
            return {**reply, "type": "error", "message": "no source model: calibrate first"}, []
        t1 = time.perf_counter()
        # The targets' JPEGs are encoded by their rendering threads, in parallel.
        result = self.pipeline.push(image, None, post=lambda out: encode_jpeg(out, q))
        clone_ms = (time.perf_counter() - t1) * 1e3
        blobs = result.extras
        return {**reply, "status": result.status,
                "points": np.round(np.asarray(result.source_points), 1).tolist()
                if result.status != LOST else [],
                "names": self.server.names, "sizes": [len(b) for b in blobs],
                "clone_ms": clone_ms, "work_ms": (time.perf_counter() - t0) * 1e3}, blobs

    async def finish_calibration(self, reply: dict) -> None:
        calibration, self.calibration = self.calibration, None
        await self.send_json({**reply, "type": "building", "frames": len(calibration.images)})
        try:
            model = await asyncio.to_thread(calibration.build, self.server.config.cache_path)
        except AamcloneError as exc:
            self.building = False
            await self.send_json({"type": "error", "message": f"calibration failed: {exc}; "
                                  "try again with the face well lit, facing the camera"})
            return
        self.server.set_source_model(model)
        if self.pipeline is not None:
            await asyncio.to_thread(self.pipeline.close)
            self.pipeline = None
        await self.start_pipeline()
        self.building = False
        await self.send_json({"type": "calibrated", "frames": len(calibration.images)})

    async def worker(self) -> None:
        last = -1e9
        while True:
            await self.wake.wait()
            # A client that sent frames too fast in the last second is served at FLOOD_FPS:
            # its frames always wait in the slot, so it would take more than its share.
            wait = last + 1.0 / FLOOD_FPS - time.monotonic()
            if time.monotonic() < self.flooding_until and wait > 0:
                await asyncio.sleep(wait)
            self.wake.clear()
            item, self.slot = self.slot, None
            if item is None:
                continue
            header, payload = item
            last = time.monotonic()
            reply, blobs = await asyncio.to_thread(self.process, header, payload)
            if reply["type"] == "calibration-done":
                await self.finish_calibration(reply)
                continue
            if reply["type"] == "frame":
                await self.ws.send_bytes(_pack(reply, blobs))
            else:
                await self.send_json(reply)

    async def receive(self, data: bytes) -> float:
        """Take a frame message; the seconds to wait before reading the next (0 unless the
        client sends frames faster than max_fps). Not reading meanwhile holds a flooding
        client back at its socket, where it costs the server nothing."""
        if len(data) > MAX_MESSAGE_BYTES:
            await self.overrun("message-size", f"frame message of {len(data)} bytes: the most "
                               f"is {MAX_MESSAGE_BYTES} (a {MAX_PIXELS}-pixel RGBA frame)")
            return 0.0
        try:
            header, payload = _unpack(data)
        except ValueError as exc:
            await self.send_json({"type": "error", "message": f"bad frame message: {exc}"})
            return 0.0
        wait = self.frame_rate.take()
        if wait:
            self.flooding_until = time.monotonic() + 1.0
            fps = self.server.config.max_fps
            await self.overrun("rate", f"frame {header.get('id')}: more than {fps:g} frames a "
                               "second; the extra frames are dropped", header.get("id"))
            return wait
        self.slot = (header, payload)  # latest wins: an unprocessed older frame is dropped
        self.wake.set()
        return 0.0

    async def close(self) -> None:
        """Finish the recording and free the session (in a thread: x264 flushes)."""
        await asyncio.to_thread(self.close_now)

    def close_now(self) -> None:
        """The same, blocking (when the event loop is being torn down)."""
        # A frame may still be in its worker thread: wait for it before closing its pipeline.
        with self._busy:
            sink, self.recording = self.recording, None
            pipeline, self.pipeline = self.pipeline, None
        if pipeline is not None:
            if sink is not None:
                pipeline.remove_sink(sink)
            pipeline.close()


def create_app(config: LiveConfig, server: LiveServer | None = None):
    """The FastAPI app of ``aamclone live`` (``server`` to share state with the caller).

    ``config.guard`` says who may use it: by default only this machine's loopback names, on any
    port, without a token (``aamclone live`` gives its port and a token; see ``Guard``)."""
    from fastapi import FastAPI

    server = server or LiveServer(config)

    @contextlib.asynccontextmanager
    async def lifespan(app):
        # BLAS and OpenCV on one thread each while it serves: the sessions' own rendering
        # threads take the cores (set once, not per frame).
        with single_threaded_libraries():
            await asyncio.to_thread(server.start_source)
            yield
            await asyncio.to_thread(server.close)

    app = FastAPI(title="aamclone live", lifespan=lifespan)
    app.add_middleware(GuardMiddleware, guard=config.guard)
    app.state.live = server
    _add_page_and_api(app, server)
    _add_mjpeg(app, server)
    _add_websocket(app, server)
    return app


def _add_page_and_api(app: "FastAPI", server: LiveServer) -> None:
    """The page (``/``) and the JSON API (``/api/...``) of :func:`create_app`'s app."""
    from fastapi.responses import HTMLResponse, JSONResponse

    page = resources.files("aamclone.live").joinpath("page.html").read_text(encoding="utf-8")

    @app.get("/", response_class=HTMLResponse)
    def index() -> str:
        return page

    @app.get("/api/state")
    def state() -> dict:
        return server.state()

    @app.get("/api/options")
    def options() -> dict:
        return {"methods": list(METHODS), "regions": list(GAIN_REGIONS_68),
                "prompts": [p.text for p in server.config.prompts]}

    @app.post("/api/settings")
    async def settings(body: dict):
        if server.pipeline is None:
            return JSONResponse({"error": "no --source: settings belong to each page"}, 409)
        try:
            server.pipeline.update(**body)
        except (ValueError, TypeError) as exc:
            return JSONResponse({"error": str(exc)}, 400)
        return _settings_doc(server.pipeline.session)


def _add_mjpeg(app: "FastAPI", server: LiveServer) -> None:
    """The MJPEG streams (``/mjpeg/{name}``, a target's or ``source``) of :func:`create_app`'s
    app, at most ``config.max_streams`` open at once."""
    from fastapi import Request
    from fastapi.responses import JSONResponse, StreamingResponse

    streams = [0]  # MJPEG streams open now

    @app.get("/mjpeg/{name}")
    async def mjpeg(name: str, request: Request):
        if name != "source" and name not in server.names:
            return JSONResponse({"error": f"no target {name!r}; targets: "
                                 f"{', '.join(server.names)} (or 'source')"}, 404)

        if streams[0] >= server.config.max_streams:
            return JSONResponse({"error": f"too many streams open ({streams[0]}, the most is "
                                 f"{server.config.max_streams}): close one"}, 503)
        streams[0] += 1

        async def frames():
            # Async, holding no thread while it waits; it ends when the viewer goes, even if
            # no frame comes (a write to a closed socket would never be tried).
            seq = 0
            try:
                while not server.hub.closed and not await request.is_disconnected():
                    newer = await server.hub.wait_async(seq, timeout=1.0)
                    if newer == seq:
                        continue
                    seq = newer
                    # Encoded once per frame whoever watches, off the event loop.
                    data = await asyncio.to_thread(server.hub.jpeg, name)
                    if data is None:
                        continue
                    yield (b"--frame\r\nContent-Type: image/jpeg\r\nContent-Length: "
                           + str(len(data)).encode() + b"\r\n\r\n" + data + b"\r\n")
            finally:
                streams[0] -= 1

        return StreamingResponse(frames(), media_type="multipart/x-mixed-replace; boundary=frame")


def _add_websocket(app: "FastAPI", server: LiveServer) -> None:
    """The WebSocket of each page (``/ws``, see the module docstring) of :func:`create_app`'s
    app, at most ``config.max_clients`` at once."""
    from fastapi import WebSocket, WebSocketDisconnect

    @app.websocket("/ws")
    async def ws_endpoint(ws: WebSocket) -> None:
        await ws.accept()
        if server.clients >= server.config.max_clients:
            await ws.send_text(json.dumps({
                "type": "error", "limit": "clients",
                "message": f"too many pages open ({server.clients}, the most is "
                           f"{server.config.max_clients}): close one and reload"}))
            await ws.close(code=1013)  # try again later
            return
        client = _Client(server, ws)
        server.clients += 1
        worker = None
        try:
            await client.send_json({"type": "hello", **server.state(),
                                    "max_fps": server.config.max_fps,
                                    "prompts": [p.text for p in server.config.prompts]})
            if server.config.source is None and server.source_model is not None \
                    and not server.config.echo:
                await client.start_pipeline()
            worker = asyncio.create_task(client.worker())
            while True:
                msg = await ws.receive()
                if msg["type"] == "websocket.disconnect":
                    break
                wait = 0.0
                if msg.get("bytes") is not None:
                    wait = await client.receive(msg["bytes"])
                elif msg.get("text") is not None:
                    wait = await client.on_text(msg["text"])
                if wait:
                    await asyncio.sleep(wait)
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            if worker is not None:
                worker.cancel()
            try:
                await client.close()
            except BaseException:  # cancelled with the loop: finish the files all the same
                client.close_now()
                raise
            finally:
                server.clients -= 1


def fake_camera_args(y4m: str | Path) -> list[str]:
    """Chromium's flags for a fake webcam playing ``y4m`` (see ``video.Y4MWriter``), allowed
    without asking: to try the page, or test it, without a camera."""
    return ["--use-fake-device-for-media-stream", "--use-fake-ui-for-media-stream",
            f"--use-file-for-fake-video-capture={y4m}", "--no-sandbox"]


@contextlib.contextmanager
def serving(config: LiveConfig, host: str = "127.0.0.1", port: int = 0):
    """Run the app in a background thread (tests, benchmarks); yields ``(server, url)``.

    ``port=0`` takes a free port. ``config.guard`` is set to the address served (its token
    kept). Leaving the block stops the server (closing its sessions).
    """
    import uvicorn

    config.guard = replace(config.guard, host=host, port=port or None)
    server = LiveServer(config)
    app = create_app(config, server)
    uv = uvicorn.Server(uvicorn.Config(app, host=host, port=port, log_level="warning",
                                       **UVICORN_OPTIONS))
    thread = threading.Thread(target=uv.run, name="live-server", daemon=True)
    thread.start()
    t0 = time.monotonic()
    while not uv.started:
        if not thread.is_alive() or time.monotonic() - t0 > 30:
            raise AamcloneError(f"the live server did not start on {host}:{port}")
        time.sleep(0.02)
    bound = uv.servers[0].sockets[0].getsockname()[1]
    config.guard.port = bound
    try:
        yield server, f"http://{host}:{bound}"
    finally:
        uv.should_exit = True
        thread.join(timeout=30)
