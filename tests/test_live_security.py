"""Who may use ``aamclone live``'s server (Host allow-list, Origin check, token) and the limits
that keep one client from hurting the others (message size, frame rate, clients, streams).

The hostile requests are the ones a web page of another site can make at a server on
127.0.0.1: a DNS-rebound name in Host, a WebSocket or POST from a foreign Origin."""

from __future__ import annotations

import json
import socket
import struct
import time

import cv2
import httpx
import pytest
from starlette.websockets import WebSocketDisconnect

from aamclone.live import MAX_MESSAGE_BYTES, Guard, LiveConfig, create_app, new_token, serving
from aamclone.video import read_frames
from conftest import LOCAL_HOST as LOCAL
from conftest import live_client

ATTACKER = "attacker.example:8000"
TOKEN = "s3cret-token-for-tests"


@pytest.fixture(scope="module")
def models(clone_models):
    return clone_models["d18"][1], [("d10", clone_models["d10"][1])]


@pytest.fixture(scope="module")
def jpeg(videos):
    image = read_frames(videos / "lp_d18.mp4", [0])[0].image
    return cv2.imencode(".jpg", image[:, :, ::-1])[1].tobytes()


def _frame(jpeg: bytes, i: int) -> bytes:
    head = json.dumps({"t": float(i), "id": i}).encode()
    return struct.pack("<I", len(head)) + head + jpeg


def _echo(models, **kw) -> LiveConfig:
    source, targets = models
    return LiveConfig(targets, source, echo=True, **kw)


def _refused_ws(client, url="/ws", **kw) -> int:
    with pytest.raises(WebSocketDisconnect) as exc, client.websocket_connect(url, **kw) as ws:
        ws.receive_text()
    return exc.value.code


# -- the rules ---------------------------------------------------------------------------------
def test_guard_hosts_origins_and_tokens():
    g = Guard("127.0.0.1", 8000)
    for ok in ("127.0.0.1:8000", "localhost:8000", "LOCALHOST:8000", "[::1]:8000"):
        assert g.check_host(ok) is None, ok
    for bad in ("attacker.example:8000", "127.0.0.1:8001", "localhost", "", None, "[::1",
                "::1:8000", "127.0.0.1:x", "127.0.0.1.attacker.example:8000"):
        assert g.check_host(bad), bad
    assert Guard("127.0.0.1", 80).check_host("localhost") is None  # port 80 may be left out
    assert Guard("127.0.0.1", None).check_host("localhost:1234") is None  # any port
    assert Guard("10.1.2.3", 8000).check_host("10.1.2.3:8000") is None  # the --host given
    assert Guard("127.0.0.1", 8000, allow_hosts=("studio.lan",)).check_host("studio.lan:8000") \
        is None
    wild = Guard("0.0.0.0", 8000)  # this machine's own names, not any name
    assert wild.check_host(f"{socket.gethostname()}:8000") is None
    assert wild.check_host(ATTACKER)

    assert g.check_origin(None, LOCAL) is None  # a program, not a page
    assert g.check_origin(f"http://{LOCAL}", LOCAL) is None
    for bad in ("https://attacker.example", f"http://{ATTACKER}", "null", "http://127.0.0.1:9",
                "file://", f"ws://{LOCAL}"):
        assert "not allowed" in g.check_origin(bad, LOCAL), bad

    assert g.check_token("", None) is None  # no token set
    t = Guard("127.0.0.1", 8000, TOKEN)
    assert t.check_token(f"token={TOKEN}", None) is None
    assert t.check_token("", f"token {TOKEN}") is None
    assert t.check_token("", f"Bearer {TOKEN}") is None
    assert "needed" in t.check_token("", None)
    assert "wrong" in t.check_token("token=guess", None)
    assert "wrong" in t.check_token("", "Bearer guess")


# -- hostile requests, refused before any handler -----------------------------------------------
def test_foreign_host_is_refused_everywhere(models):
    with live_client(create_app(_echo(models)), ATTACKER) as client:
        for path in ("/", "/api/state", "/api/options", "/mjpeg/d10", "/mjpeg/source"):
            r = client.get(path)
            assert r.status_code == 400 and "attacker.example" in r.json()["error"], path
        assert client.post("/api/settings", json={"gain": 2.5}).status_code == 400
        assert _refused_ws(client) == 1008
        # A person at a browser is told what happened in a page, not JSON.
        r = client.get("/", headers={"accept": "text/html"})
        assert r.status_code == 400 and r.text.startswith("<!doctype html>")
    with live_client(create_app(_echo(models, guard=Guard("127.0.0.1", 8001)))) as client:
        assert client.get("/api/state").status_code == 400  # the right name, another port


def test_foreign_origin_is_refused_and_changes_nothing(models, videos):
    source, targets = models
    config = LiveConfig(targets, source, source=str(videos / "lp_d18.mp4"))
    with live_client(create_app(config)) as client:
        for _ in range(400):  # the server's own source is running
            if (client.get("/api/state").json()["frames"] or 0) > 0:
                break
            time.sleep(0.05)
        foreign = {"origin": "https://attacker.example"}
        r = client.post("/api/settings", json={"gain": 2.5}, headers=foreign)
        assert r.status_code == 403 and "attacker.example" in r.json()["error"]
        assert client.get("/api/state", headers=foreign).status_code == 403
        assert _refused_ws(client, headers=foreign) == 1008
        time.sleep(0.2)
        assert client.get("/api/state").json()["settings"]["gain"] != 2.5  # not applied
        # The page's own origin, and programs that send none, are served.
        own = {"origin": f"http://{LOCAL}"}
        assert client.post("/api/settings", json={"gain": 1.5}, headers=own).status_code == 200
        with client.websocket_connect("/ws", headers=own) as ws:
            assert json.loads(ws.receive_text())["type"] == "hello"


def test_token_is_needed_by_every_route_when_set(models, jpeg):
    config = _echo(models, guard=Guard("127.0.0.1", 8000, TOKEN))
    with live_client(create_app(config)) as client:
        for path in ("/", "/api/state", "/mjpeg/d10"):
            r = client.get(path)
            assert r.status_code == 401 and "token" in r.json()["error"], path
            assert client.get(path + "?token=guess").status_code == 401
        assert client.get(f"/?token={TOKEN}").text.startswith("<!doctype html>")
        assert client.get("/api/state", headers={"authorization": f"token {TOKEN}"}) \
            .json()["targets"] == ["d10"]
        assert _refused_ws(client) == 1008
        assert _refused_ws(client, "/ws?token=guess") == 1008
        with client.websocket_connect(f"/ws?token={TOKEN}") as ws:
            assert json.loads(ws.receive_text())["type"] == "hello"
            ws.send_bytes(_frame(jpeg, 1))
            assert ws.receive_bytes()[:4]  # a frame comes back


# -- limits ------------------------------------------------------------------------------------
def test_oversized_messages_are_one_error_and_the_session_goes_on(models, jpeg):
    with live_client(create_app(_echo(models))) as client, client.websocket_connect("/ws") as ws:
        assert json.loads(ws.receive_text())["type"] == "hello"
        ws.send_bytes(b"\0" * (MAX_MESSAGE_BYTES + 1))
        err = json.loads(ws.receive_text())
        assert err["type"] == "error" and err["limit"] == "message-size"
        assert "bytes" in err["message"]
        ws.send_text("x" * 100_000)
        assert json.loads(ws.receive_text())["limit"] == "text-size"
        ws.send_bytes(_frame(jpeg, 2))
        head_len = struct.unpack("<I", (reply := ws.receive_bytes())[:4])[0]
        assert json.loads(reply[4 : 4 + head_len])["id"] == 2


def test_a_flooding_client_is_held_to_its_rate_and_others_go_on(models, jpeg):
    """One client sends 60 frames without waiting for replies: it is told once, most of its
    frames are dropped unprocessed, and it is read no faster than its rate; another client's
    round trips go on meanwhile."""
    config = _echo(models, max_fps=20.0)
    with live_client(create_app(config)) as client, client.websocket_connect("/ws") as flood, \
            client.websocket_connect("/ws") as calm:
        for ws in (flood, calm):
            assert json.loads(ws.receive_text())["type"] == "hello"
        for i in range(60):
            flood.send_bytes(_frame(jpeg, i))
        replies = []
        for i in range(5):  # the calm client, one frame in flight, at about 10 fps
            calm.send_bytes(_frame(jpeg, 1000 + i))
            replies.append(calm.receive_bytes())
            time.sleep(0.1)
        assert len(replies) == 5
        messages = []
        flood.send_text(json.dumps({"type": "record", "on": False}))  # a marker: no reply
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            msg = flood.receive()
            if msg.get("text") is not None:
                messages.append(json.loads(msg["text"]))
            else:
                messages.append({"type": "frame"})
            frames = sum(m["type"] == "frame" for m in messages)
            if any(m.get("limit") == "rate" for m in messages) and frames >= 1:
                break
        rate_errors = [m for m in messages if m.get("limit") == "rate"]
        assert len(rate_errors) == 1 and "20 frames a second" in rate_errors[0]["message"]
        assert sum(m["type"] == "frame" for m in messages) <= 10  # the rest were dropped


def test_too_many_clients_are_told_and_turned_away(models):
    with live_client(create_app(_echo(models, max_clients=2))) as client, \
            client.websocket_connect("/ws") as a, client.websocket_connect("/ws") as b:
        for ws in (a, b):
            assert json.loads(ws.receive_text())["type"] == "hello"
        with client.websocket_connect("/ws") as c:
            err = json.loads(c.receive_text())
            assert err["limit"] == "clients" and "too many" in err["message"]
            with pytest.raises(WebSocketDisconnect) as exc:
                c.receive_text()
            assert exc.value.code == 1013
        assert client.get("/api/state").json()["clients"] == 2


def test_stream_limit(models):
    """A stream holds a server thread: beyond max_streams, 503; a closed one frees its place."""
    with serving(_echo(models, max_streams=1)) as (_, url), httpx.Client(timeout=10) as http:
        with http.stream("GET", f"{url}/mjpeg/d10") as first:
            assert first.status_code == 200
            r = http.get(f"{url}/mjpeg/d10")
            assert r.status_code == 503 and "too many streams" in r.json()["error"]
        for _ in range(100):  # the closed stream's thread ends within its 1 s wait
            with http.stream("GET", f"{url}/mjpeg/d10") as again:
                if again.status_code == 200:
                    break
            time.sleep(0.1)
        assert again.status_code == 200


# -- the real server, over sockets -------------------------------------------------------------
def test_running_server_refuses_hostile_requests_and_serves_its_own(models, jpeg):
    """uvicorn on a free port: a DNS-rebound Host and a foreign Origin are refused over real
    HTTP and WebSocket handshakes; the page's own requests, with the token, go through."""
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    with serving(_echo(models, guard=Guard(token=TOKEN))) as (server, url):
        port = server.config.guard.port
        own = f"127.0.0.1:{port}"
        q = f"?token={TOKEN}"
        assert httpx.get(f"{url}/{q}").status_code == 200
        assert httpx.get(f"{url}/api/state{q}", headers={"host": f"attacker.example:{port}"}) \
            .status_code == 400
        assert httpx.get(f"{url}/api/state").status_code == 401
        assert httpx.post(f"{url}/api/settings{q}", json={"gain": 2.5},
                          headers={"origin": "https://attacker.example"}).status_code == 403
        # A foreign page's WebSocket, and one to a DNS-rebound name (the socket goes to this
        # server, the handshake names the attacker's host): refused at the handshake.
        with pytest.raises(InvalidStatus) as exc:
            connect(f"ws://{own}/ws{q}", origin="https://attacker.example", open_timeout=10)
        assert exc.value.response.status_code == 403
        with pytest.raises(InvalidStatus) as exc:
            connect(f"ws://attacker.example:{port}/ws{q}", open_timeout=10,
                    sock=socket.create_connection(("127.0.0.1", port)))
        assert exc.value.response.status_code == 403
        with connect(f"ws://{own}/ws{q}", origin=f"http://{own}", open_timeout=10) as ws:
            assert json.loads(ws.recv(timeout=10))["type"] == "hello"
            ws.send(_frame(jpeg, 1))
            assert isinstance(ws.recv(timeout=10), bytes)
        with pytest.raises(InvalidStatus):
            connect(f"ws://{own}/ws", open_timeout=10)  # no token


def test_live_command_refuses_an_open_server_without_a_token(clone_models, capsys):
    from aamclone.cli import main

    target = clone_models["d10"][0]
    for args, said in ((["--host", "0.0.0.0", "--no-token"], "needs a token"),
                       (["--token", "short"], "at least 8"),
                       (["--token", "longenough", "--no-token"], "not both"),
                       (["--max-clients", "0"], "positive")):
        assert main(["live", "--target", target, "--port", "0", *args]) == 1
        err = capsys.readouterr().err
        assert said in err and len(err.strip().splitlines()) == 1, args


def test_printed_urls_carry_the_token():
    guard = Guard("127.0.0.1", 8123, new_token())
    page, streams = guard.urls(["d10"])
    assert page == f"http://127.0.0.1:8123/?token={guard.token}" and len(guard.token) >= 30
    assert streams == [f"http://127.0.0.1:8123/mjpeg/{n}?token={guard.token}"
                       for n in ("source", "d10")]
    assert Guard("::1", 8123).urls([])[0] == "http://[::1]:8123/"  # no token: none in the URL
    assert new_token() != guard.token  # a new one each start

