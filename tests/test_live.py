"""The live pipeline, its sinks (H.264, frame hub, virtual camera, y4m), calibration and the web
server (WebSocket protocol, MJPEG, bad input), on real clips."""

from __future__ import annotations

import itertools
import json
import os
import signal
import socket
import struct
import threading
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from aamclone.fit import default_tracker
from aamclone.live import LiveConfig, Prompt, RecordingBackend, VirtualCamera, create_app, letterbox
from aamclone.session import (
    ClonePipeline,
    CloneSession,
    FrameHub,
    TrackingProcess,
    VideoSink,
    can_fork,
    encode_jpeg,
)
from aamclone.video import Frame, Y4MWriter, open_frames, read_frames
from conftest import live_client


@pytest.fixture(scope="module")
def models(clone_models):
    """Source d18, targets d10 and d0 (the shared command-line test models)."""
    return clone_models["d18"][1], [("d10", clone_models["d10"][1]),
                                    ("d0", clone_models["d0"][1])]


@pytest.fixture(scope="module")
def source_frames(videos):
    return [f.image for f in read_frames(videos / "lp_d18.mp4", list(range(40)))]


def _session(models, **kw) -> CloneSession:
    source, targets = models
    return CloneSession(source, targets, default_tracker(source, init="landmarker"), **kw)


def test_pipeline_run_equals_frame_by_frame(models, videos):
    """The overlapped run (decode ahead, render while tracking) gives the very frames that
    pushing them one by one does."""
    run_out = []
    with ClonePipeline(_session(models)) as p:
        p.run(videos / "lp_d18.mp4", max_frames=25,
              on_frame=lambda f, r: run_out.append([o.copy() for o in r.outputs]))
        assert p.stats.frames == 25 and p.stats.counts["lost"] == 0
    pushed = []
    with ClonePipeline(_session(models, workers=0)) as p, \
            open_frames(videos / "lp_d18.mp4") as frames:
        for f in itertools.islice(frames, 25):
            pushed.append([o.copy() for o in p.push(f.image, f.time_s).outputs])
    for a, b in zip(run_out, pushed, strict=True):
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)


needs_fork = pytest.mark.skipif(not can_fork(alone=False),
                                reason="a tracking process needs a fork and two cores")


@needs_fork
def test_tracking_process_gives_the_frames_of_tracking_here(models, videos):
    """Streams tracked by a process of their own give the very results (points, parameters,
    frames) of those tracked in this one, and the process ends with the session."""
    runs = {}
    for way in ("early", "forked", "here"):
        if way == "early":  # forked before the session, which attaches it (aamclone clone)
            early = _early()
            assert not early.attached
            session = _session(models, track_process=early)
            assert session.tracking is early and early.attached
        else:
            session = _session(models, track_process=way == "forked")
        assert session.track_process is (way != "here")
        process = session.tracking.process if way != "here" else None
        got = runs[way] = []
        with ClonePipeline(session) as p:
            for _, r in p.frames(videos / "lp_d18.mp4", max_frames=20):
                got.append((r.track.points.copy(), r.p.copy(), r.source_irises,
                            [o.copy() for o in r.outputs]))
        if process is not None:
            assert not process.is_alive()
    for way in ("early", "forked"):
        for (pa, qa, ia, oa), (pb, qb, ib, ob) in zip(runs[way], runs["here"], strict=True):
            np.testing.assert_array_equal(pa, pb)
            np.testing.assert_array_equal(qa, qb)
            np.testing.assert_array_equal(ia, ib)
            for x, y in zip(oa, ob, strict=True):
                np.testing.assert_array_equal(x, y)


def _early() -> TrackingProcess:
    """What :meth:`TrackingProcess.early` makes, made whether or not other threads run (the
    earlier tests' may: ``early`` then declines, see below)."""
    from aamclone.session._tracking_process import _load_landmarker

    return TrackingProcess(None, load=_load_landmarker)


@needs_fork
def test_an_early_tracking_process_unused_or_never_attached_is_closed(models):
    """A tracking process forked early is closed by a session with no use for one (no
    rendering threads), and closes cleanly with no session at all; none is forked early
    beside another thread (a fork keeps only the calling thread)."""
    release = threading.Event()
    other = threading.Thread(target=release.wait)
    other.start()
    try:
        assert TrackingProcess.early() is None
    finally:
        release.set()
        other.join()
    early = _early()
    session = _session(models, track_process=early, workers=0)
    assert not session.track_process
    early.process.join(5)
    assert not early.process.is_alive()
    session.close()
    lone = _early()
    with pytest.raises(ValueError, match="no session yet"):
        lone.analyse(np.zeros((8, 8, 3), np.uint8), 0.0)
    lone.close()
    assert not lone.process.is_alive()


@needs_fork
def test_tracking_process_that_dies_or_fails(models, source_frames):
    """A tracking process killed mid-stream: a warning, and the stream goes on tracking here
    (the face found again); an error in the process (a float frame) is raised here."""
    frames = [Frame(i, i / 30, im) for i, im in enumerate(source_frames[:12])]

    def killed_after_four():
        for f in frames:
            if f.index == 4:
                os.kill(session.tracking.process.pid, signal.SIGKILL)
            yield f

    with _session(models, track_process=True) as session:
        with pytest.warns(RuntimeWarning, match="tracking in this process from here on"):
            results = [r for _, r in session.stream(killed_after_four())]
        assert not session.track_process
        assert [r.status for r in results][3:6] == ["tracked", "redetected", "tracked"]
        assert all(np.all(np.isfinite(r.source_points)) for r in results)
    with _session(models, track_process=True) as session:
        bad = Frame(0, 0.0, source_frames[0].astype(np.float32))
        with pytest.raises(ValueError, match="uint8"):
            list(session.stream([bad]))
        assert session.track_process  # an error of the frame, not of the process


def test_settings_change_between_frames_from_another_thread(models, source_frames):
    with ClonePipeline(_session(models)) as p:
        for im in source_frames[:10]:
            p.push(im)
        before = p.settings
        # Bad values are refused in the caller's thread and change nothing.
        for bad in ({"gain": -1}, {"method": "magic"}, {"active": ["nobody"]},
                    {"head_motion": 2}, {"colour": 1}, {"renderer": "aam"}):
            with pytest.raises(ValueError):
                p.update(**bad)
        p.push(source_frames[10])
        assert p.settings == before and p.session.active == ["d10", "d0"]
        # From another thread, while frames are being pushed.
        errors = []

        def hammer():
            try:
                for i in range(30):
                    p.update(gain=1.0 + 0.02 * (i % 5), region_gains={"mouth": 1.2})
            except Exception as exc:  # pragma: no cover - reported below
                errors.append(exc)

        t = threading.Thread(target=hammer)
        t.start()
        for im in source_frames[11:25]:
            p.push(im)
        t.join()
        assert not errors
        p.update(gain=2.0, active=["d10"], head_motion=0.0)
        frozen = p.push(source_frames[25]).outputs[1].copy()  # d0 inactive: its last frame
        out = p.push(source_frames[30])
        np.testing.assert_array_equal(out.outputs[1], frozen)
        s = p.settings
        assert s.gain == 2.0 and p.session.active == ["d10"] and s.head_motion == 0.0
        assert s.region_gains == {"mouth": 1.2}
        exaggerated = out.outputs[0].copy()
        p.update(gain=1.0, method="substitute")
        plain = p.push(source_frames[30]).outputs[0]
        assert p.settings.method == "substitute"
        assert np.abs(plain.astype(int) - exaggerated.astype(int)).mean() > 0.2


def test_video_sink_writes_every_target_atomically(models, videos, tmp_path):
    session = _session(models)
    sink = VideoSink.for_session(session, tmp_path / "out.mp4", 30.0)
    assert [p.name for p in sink.paths] == ["out_d10.mp4", "out_d0.mp4"]
    with ClonePipeline(session, [sink]) as p:
        p.run(videos / "lp_d18.mp4", max_frames=12)
        assert not sink.paths[0].exists()  # not before it is complete
    for path in sink.paths:
        with open_frames(path) as f:
            assert f.count() == 12
    assert sink.n_written == 12  # still told once closed (the page's "recorded" message)
    # A sink dropped before its end leaves nothing behind.
    other = VideoSink.for_session(_session(models), tmp_path / "gone.mp4", 30.0)
    other.abort()
    assert not list(tmp_path.glob("gone*")) and not list(tmp_path.glob(".gone*"))


class _TargetRecorder:
    """A TargetSink that keeps what it is given, and by which thread."""

    per_target = True

    def __init__(self) -> None:
        self.frames: dict[int, list[np.ndarray]] = {}
        self.threads: set[str] = set()
        self.writes = 0
        self.closed = False

    def write_target(self, index, output):
        self.frames.setdefault(index, []).append(output.copy())
        self.threads.add(threading.current_thread().name)

    def write(self, image, result):
        self.writes += 1

    def close(self):
        self.closed = True


def test_per_target_sinks_get_every_frame_in_order_from_the_rendering_threads(models, videos):
    """A sink given when the pipeline is made gets each target's frames from the threads that
    rendered them (the session's pool, and the caller, which renders while it waits), in order,
    the same as the frames the pipeline yields; one added later gets whole frames through
    ``write``."""
    recorder, later = _TargetRecorder(), _TargetRecorder()
    later.per_target = False
    yielded = []
    with ClonePipeline(_session(models), [recorder]) as p:
        p.add_sink(later)
        for _, result in p.frames(videos / "lp_d18.mp4", max_frames=15):
            yielded.append([o.copy() for o in result.outputs])
        with pytest.raises(ValueError, match="rendering threads"):
            p.remove_sink(recorder)
    assert recorder.closed and recorder.writes == 0 and later.writes == 15
    assert sorted(recorder.frames) == [0, 1]
    for i in (0, 1):
        assert len(recorder.frames[i]) == 15
        for got, want in zip(recorder.frames[i], yielded, strict=True):
            np.testing.assert_array_equal(got, want[i])
    assert any(name.startswith("aamclone-render") for name in recorder.threads)
    # Pushed frames (one at a time) reach it too, in the caller's thread.
    pushed = _TargetRecorder()
    with ClonePipeline(_session(models), [pushed]) as p, \
            open_frames(videos / "lp_d18.mp4") as frames:
        outs = [[o.copy() for o in p.push(f.image, f.time_s).outputs]
                for f in itertools.islice(frames, 3)]
    for i in (0, 1):
        for got, want in zip(pushed.frames[i], outs, strict=True):
            np.testing.assert_array_equal(got, want[i])


def test_y4m_round_trip(tmp_path, source_frames):
    path = tmp_path / "cam.y4m"
    with Y4MWriter(path, 30, (source_frames[0].shape[1], source_frames[0].shape[0])) as w:
        for im in source_frames[:5]:
            w.write(im)
    with open_frames(path) as f:  # FFmpeg reads it back
        back = [fr.image for fr in f]
    assert len(back) == 5
    assert np.abs(back[2].astype(int) - source_frames[2].astype(int)).mean() < 4
    with pytest.raises(Exception, match="even"):
        Y4MWriter(tmp_path / "odd.y4m", 30, (101, 100))


def test_virtual_camera_sends_the_clones(models, source_frames, tmp_path):
    hub = FrameHub(["d10", "d0"])
    y4m = tmp_path / "vcam.y4m"
    with ClonePipeline(_session(models), [hub]) as p:
        cam = VirtualCamera(hub, "d0", (320, 240), 30.0, backend="record", y4m=y4m)
        assert cam.device == "record"
        clones = []
        for im in source_frames[:20]:
            clones.append(p.push(im).outputs[1].copy())
            threading.Event().wait(0.05)  # slower than the camera: frames get repeated
        n = cam.sent
        while cam.sent < n + 3:  # the last clone goes out on a coming tick
            threading.Event().wait(0.01)
        cam.close()
    sent = list(RecordingBackend.frames)
    assert len(sent) == cam.sent > 20 and cam.repeated > 0
    # Every frame sent is a clone (letterboxed), in order; black only before the first one.
    boxes = [letterbox(c, (320, 240)) for c in clones]
    matched = [next((i for i, b in enumerate(boxes) if np.array_equal(f, b)), None)
               for f in sent]
    first = next(i for i, m in enumerate(matched) if m is not None)
    assert all(not f.any() for f in sent[:first])
    later = matched[first:]
    assert None not in later and later == sorted(later) and later[-1] == len(clones) - 1
    # The y4m file holds the same frames (through 4:2:0).
    with open_frames(y4m) as f:
        back = [fr.image for fr in f]
    assert len(back) == len(sent)
    assert np.abs(back[-1].astype(int) - sent[-1].astype(int)).mean() < 4


def test_virtual_camera_without_backend_says_what_to_install():
    from aamclone.errors import AamcloneError

    hub = FrameHub(["a"])
    with pytest.raises(AamcloneError, match="pyvirtualcam"):
        VirtualCamera(hub, "a", backend="no-such-backend")
    with pytest.raises(AamcloneError, match="no such target"):
        VirtualCamera(hub, "b")


# -- the server ---------------------------------------------------------------------------------
def _frame_message(image: np.ndarray, i: int) -> bytes:
    head = json.dumps({"t": float(i), "id": i}).encode()
    return struct.pack("<I", len(head)) + head + encode_jpeg(image, 90)


def _reply(data: bytes) -> tuple[dict, list[np.ndarray]]:
    (n,) = struct.unpack_from("<I", data)
    head = json.loads(data[4 : 4 + n])
    off, images = 4 + n, []
    for size in head["sizes"]:
        buf = np.frombuffer(data[off : off + size], np.uint8)
        images.append(cv2.imdecode(buf, cv2.IMREAD_COLOR)[:, :, ::-1])
        off += size
    return head, images


def _receive(ws) -> tuple[dict, list[np.ndarray]]:
    msg = ws.receive()
    if msg.get("text") is not None:
        return json.loads(msg["text"]), []
    return _reply(msg["bytes"])


def test_server_round_trip_controls_recording_and_bad_input(models, source_frames, tmp_path):
    source, targets = models
    config = LiveConfig(targets, source, record_dir=tmp_path, max_fps=1000)  # no rate limit
    with live_client(create_app(config)) as client:
        assert client.get("/").text.startswith("<!doctype html>")
        r = client.get("/mjpeg/nobody")
        assert r.status_code == 404 and "d10" in r.json()["error"]
        with client.websocket_connect("/ws") as ws:
            hello = json.loads(ws.receive_text())
            assert hello["type"] == "hello" and hello["targets"] == ["d10", "d0"]
            assert json.loads(ws.receive_text())["type"] == "settings"
            outs = []
            for i, im in enumerate(source_frames[:6]):
                ws.send_bytes(_frame_message(im, i))
                head, images = _receive(ws)
                assert head["type"] == "frame" and head["id"] == i
                assert head["status"] in ("tracked", "redetected") and len(head["points"]) == 68
                outs.append(images)
            assert outs[-1][0].shape == targets[0][1].portrait[0].shape
            # Raw RGBA frames are taken too.
            im = source_frames[6]
            h, w = im.shape[:2]
            rgba = np.dstack([im, np.full((h, w), 255, np.uint8)]).tobytes()
            head = json.dumps({"t": 6.0, "id": 6, "format": "rgba", "width": w,
                               "height": h}).encode()
            ws.send_bytes(struct.pack("<I", len(head)) + head + rgba)
            assert _receive(ws)[0]["status"] in ("tracked", "redetected")
            head = json.dumps({"id": 7, "format": "rgba", "width": w, "height": h}).encode()
            ws.send_bytes(struct.pack("<I", len(head)) + head + rgba[:-4])
            assert "needs" in _receive(ws)[0]["message"]
            # Garbage: one error each, and the session goes on.
            ws.send_bytes(b"\x00\x01")
            assert "bad frame message" in _receive(ws)[0]["message"]
            head = json.dumps({"t": 0, "id": 99}).encode()
            ws.send_bytes(struct.pack("<I", len(head)) + head + b"not a jpeg")
            err = _receive(ws)[0]
            assert err["type"] == "error" and "frame 99: not a JPEG" in err["message"]
            ws.send_text("{nonsense")
            assert _receive(ws)[0]["type"] == "error"
            ws.send_text(json.dumps({"type": "settings", "gain": "lots"}))
            assert "settings" in _receive(ws)[0]["message"]
            # A control changes the output.
            ws.send_text(json.dumps({"type": "settings", "gain": 2.0}))
            assert _receive(ws)[0]["settings"]["gain"] == 2.0
            ws.send_text(json.dumps({"type": "record", "on": True}))
            rec = _receive(ws)[0]
            assert rec["type"] == "recording"
            for i, im in enumerate(source_frames[6:10], start=6):
                ws.send_bytes(_frame_message(im, i))
                head, images = _receive(ws)
            diff = np.abs(images[0].astype(int) - outs[-1][0].astype(int)).mean()
            assert diff > 0.5
            # The tab closes while recording: the recording is finished and kept.
        paths = [Path(p) for p in rec["paths"]]
        for _ in range(100):
            if all(p.exists() for p in paths):
                break
            threading.Event().wait(0.05)
        for p in paths:
            with open_frames(p) as f:
                assert f.count() == 4
        assert client.get("/api/state").json()["clients"] == 0


def test_server_calibrates_a_new_face_and_caches_it(models, videos, tmp_path):
    _, targets = models
    frames = [f.image for f in read_frames(videos / "lp_d6.mp4", list(range(0, 240, 2)))]
    cache = tmp_path / "cache" / "source.aam"
    prompts = (Prompt("neutral", "Relax", 1.2), Prompt("move", "Make faces", 1.8))
    config = LiveConfig(targets, None, cache_path=cache, prompts=prompts)
    with live_client(create_app(config)) as client, client.websocket_connect("/ws") as ws:
        hello = json.loads(ws.receive_text())
        assert hello["calibrated"] is False
        ws.send_bytes(_frame_message(frames[0], 0))  # before calibrating: said so
        assert "calibrate" in _receive(ws)[0]["message"]
        ws.send_text(json.dumps({"type": "calibrate"}))
        assert _receive(ws)[0]["prompt"] == "Relax"
        seen, i = [], 0
        while True:  # frames at about 30 fps, as a camera would send them
            ws.send_bytes(_frame_message(frames[i % len(frames)], i))
            msg, images = _receive(ws)
            seen.append(msg["type"])
            i += 1
            threading.Event().wait(0.03)
            if msg["type"] == "building":
                break
        assert "Make faces" in json.dumps(seen) or "calibrating" in seen
        done = _receive(ws)[0]
        while done["type"] != "calibrated":
            assert done["type"] in ("settings", "building"), done
            done = _receive(ws)[0]
        assert cache.exists()
        head, images = _receive_frame(ws, frames[5], 1000)
        assert head["status"] in ("tracked", "redetected") and len(images) == 2
    # The next session uses the cached model.
    with live_client(create_app(LiveConfig(targets, None, cache_path=cache))) as client, \
            client.websocket_connect("/ws") as ws:
        assert json.loads(ws.receive_text())["calibrated"] is True


def _receive_frame(ws, image, i):
    ws.send_bytes(_frame_message(image, i))
    while True:
        msg, images = _receive(ws)
        if msg["type"] == "frame":
            return msg, images
        assert msg["type"] in ("settings", "building", "calibrated"), msg


def test_live_command_port_in_use_and_bad_vcam(clone_models, capsys):
    from aamclone.cli import main

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert main(["live", "--target", clone_models["d10"][0], "--port", str(port)]) == 1
    err = capsys.readouterr().err
    assert "in use" in err and len(err.strip().splitlines()) == 1
    assert main(["live", "--target", clone_models["d10"][0], "--source-model",
                 clone_models["d18"][0], "--port", "0", "--vcam", "--vcam-backend",
                 "none-here"]) == 1
    err = capsys.readouterr().err
    assert "pyvirtualcam" in err and len(err.strip().splitlines()) == 1
    assert main(["live", "--target", clone_models["d10"][0], "--vcam-size", "big"]) == 1
    assert "WIDTHxHEIGHT" in capsys.readouterr().err


def test_live_refuses_a_target_that_does_not_match(imm1_model, clone_models, tmp_path, capsys):
    from aamclone.cli import main
    from aamclone.model import save_aam

    other = tmp_path / "imm.aam"
    save_aam(imm1_model, other)  # 73 hand-placed points on its own frame
    for extra in ([], ["--source-model", clone_models["d18"][0]]):
        assert main(["live", "--target", str(other), "--port", "0", *extra]) == 1
        err = capsys.readouterr().err
        assert f"target {other}" in err and len(err.strip().splitlines()) == 1


def test_camera_without_model_says_what_to_do(clone_models, capsys, tmp_path, monkeypatch):
    """A camera that cannot open: one line, naming the option that would do instead."""
    from aamclone.cli import main

    monkeypatch.setenv("AAMCLONE_CACHE", str(tmp_path))  # no cached calibration
    assert main(["clone", "7", "--target", clone_models["d10"][0], "-o",
                 str(tmp_path / "x.mp4")]) == 1
    err = capsys.readouterr().err
    assert "camera 7" in err and "--source-model" in err and len(err.strip().splitlines()) == 1


def _browser_or_skip():
    import shutil

    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        exe = None
    if exe is None:
        pytest.skip("chromium and playwright are needed (bash scripts/setup.sh installs them)")
    return exe


def test_page_in_a_real_browser(models, videos, tmp_path):
    """Chromium with a fake camera (a y4m of a shared clip): calibration, round trips, clones
    on the page, a control that changes them, a clean end when the tab closes."""
    exe = _browser_or_skip()
    from playwright.sync_api import sync_playwright

    from aamclone.live import Guard, fake_camera_args, serving

    cam = tmp_path / "cam.y4m"
    with open_frames(videos / "lp_d6.mp4") as f, Y4MWriter(cam, f.fps, f.size) as w:
        for fr in itertools.islice(f, 150):
            w.write(fr.image)
    _, targets = models
    prompts = (Prompt("neutral", "Relax", 1.5), Prompt("move", "Make faces", 2.5))
    # With a token, as ``aamclone live`` serves: the page passes on the one in its URL.
    config = LiveConfig(targets, None, cache_path=tmp_path / "source.aam", prompts=prompts,
                        record_dir=tmp_path, guard=Guard(token="page-test-token"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with serving(config) as (server, url), sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=exe, headless=True,
                                         args=fake_camera_args(cam))
            page = browser.new_page(viewport={"width": 1400, "height": 640})
            page.goto(url + "/?token=page-test-token")
            page.wait_for_function("aamStats.messages.includes('calibrating')", timeout=30000)
            page.wait_for_function("aamStats.messages.includes('calibrated')", timeout=90000)
            page.wait_for_function("aamStats.displayed > 15", timeout=60000)
            assert server.clients == 1 and (tmp_path / "source.aam").exists()
            # The clones are drawn on the page, at the targets' size.
            size = page.evaluate("[document.getElementById('img-d10').width, "
                                 "document.getElementById('img-d10').height]")
            assert size == list(targets[0][1].portrait[0].shape[1::-1])
            page.screenshot(path=str(tmp_path / "page.png"))
            # The gain slider: the server's settings follow it.
            page.evaluate("""() => { const g = document.getElementById('gain');
                                     g.value = '2'; g.dispatchEvent(new Event('input')); }""")
            page.wait_for_function("aamStats.messages.filter(m => m === 'settings').length > 1")
            n = page.evaluate("aamStats.displayed")
            page.wait_for_function(f"aamStats.displayed > {n + 5}", timeout=30000)
            assert page.evaluate("aamStats.errors") == []
            page.close()
            for _ in range(200):
                if server.clients == 0:
                    break
                threading.Event().wait(0.05)
            assert server.clients == 0
            browser.close()


def test_server_side_source_mjpeg_and_settings(models, videos):
    source, targets = models
    config = LiveConfig(targets, source, source=str(videos / "lp_d18.mp4"))
    with live_client(create_app(config)) as client:
        for _ in range(400):
            state = client.get("/api/state").json()
            if (state["frames"] or 0) > 5:
                break
            threading.Event().wait(0.05)
        assert state["mode"] == "server" and state["frames"] > 5 and not state["source_error"]
        with client.stream("GET", "/mjpeg/d10") as r:
            assert r.headers["content-type"].startswith("multipart/x-mixed-replace")
            data = b""
            for chunk in r.iter_bytes():
                data += chunk
                if data.count(b"--frame") >= 2:
                    break
        part = data.split(b"\r\n\r\n", 1)[1]
        jpeg = np.frombuffer(part[: part.index(b"\r\n--frame")], np.uint8)
        frame = cv2.imdecode(jpeg, cv2.IMREAD_COLOR)
        assert frame.shape == targets[0][1].portrait[0].shape
        assert client.post("/api/settings", json={"gain": 1.5}).status_code == 200
        assert client.post("/api/settings", json={"gain": "x"}).status_code == 400
        for _ in range(100):
            if client.get("/api/state").json()["settings"]["gain"] == 1.5:
                break
            threading.Event().wait(0.05)
        assert client.get("/api/state").json()["settings"]["gain"] == 1.5


def test_server_side_source_that_fails_is_reported(models, tmp_path):
    source, targets = models
    config = LiveConfig(targets, source, source=str(tmp_path / "gone.mp4"))
    with warnings.catch_warnings(), live_client(create_app(config)) as client:
        warnings.simplefilter("ignore")
        for _ in range(200):
            err = client.get("/api/state").json()["source_error"]
            if err:
                break
            threading.Event().wait(0.05)
        assert "gone.mp4" in err and "no such file" in err
        assert client.get("/").status_code == 200  # still serving
