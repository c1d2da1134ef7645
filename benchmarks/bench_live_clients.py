"""Benchmark: eight clients of ``aamclone live`` at once, one of them flooding the server.

Run: ``python benchmarks/bench_live_clients.py [--seconds 20] [--clients 8]``.

The server (in this process, on a free port, with a token as ``aamclone live`` serves) clones
onto two targets (lp_d10, lp_d3) with the source model of lp_d6. Each **well-behaved client**
is a WebSocket in its own thread that sends lp_d6's frames (480x480 JPEGs) as a page does: one
frame in flight, no faster than a 30 fps camera. The **flooder** sends frames as fast as its
socket takes them, without waiting for replies, and reads whatever comes back.

Two phases, each ``--seconds`` long after a warm-up, measured in the same run: the
well-behaved clients alone (``--clients`` - 1 of them), then the same clients with the flooder.
Printed: each client's replies a second in both phases and their ratio (goal, issue 32: every
well-behaved client keeps >= 80% of its rate), the flooder's sent and processed frames, and
the rate errors it was sent. Both with cloning and with the echo server (``--echo``: no
cloning, where the server's own overhead is all there is).
"""

from __future__ import annotations

import argparse
import itertools
import json
import statistics
import struct
import subprocess
import sys
import threading
import time
import warnings

import cv2

from _common import DATA, live_models, print_table
from aamclone.live import Guard, LiveConfig, serving
from aamclone.video import open_frames

SOURCE = "lp_d6.mp4"
TARGETS = ["lp_d10.mp4", "lp_d3.mp4"]
TOKEN = "bench-live-clients"
CAMERA_FPS = 30.0


def _message(jpeg: bytes, i: int) -> bytes:
    head = json.dumps({"t": time.perf_counter() * 1e3, "id": i}).encode()
    return struct.pack("<I", len(head)) + head + jpeg


def _is_frame(msg) -> bool:
    return isinstance(msg, bytes)


class Client(threading.Thread):
    """A page's traffic: one frame in flight, paced like a camera; counts replies in the
    measurement window."""

    def __init__(self, url: str, jpegs: list[bytes], start: threading.Event,
                 stop: threading.Event) -> None:
        super().__init__(daemon=True)
        self.url, self.jpegs, self.start_at, self.stop = url, jpegs, start, stop
        self.counted = 0
        self.window = (0.0, 0.0)
        self.error: str | None = None

    def run(self) -> None:
        from websockets.sync.client import connect

        try:
            with connect(self.url, max_size=None, open_timeout=30) as ws:
                json.loads(ws.recv(timeout=30))  # hello
                t_start = None
                for i in itertools.count():
                    if self.stop.is_set():
                        break
                    t = time.perf_counter()
                    ws.send(_message(self.jpegs[i % len(self.jpegs)], i))
                    while not _is_frame(msg := ws.recv(timeout=60)):
                        if json.loads(msg).get("id") == i:
                            break  # an error about this frame: a reply all the same
                    if self.start_at.is_set():
                        if t_start is None:
                            t_start = time.perf_counter()
                        self.counted += 1
                    time.sleep(max(0.0, t + 1 / CAMERA_FPS - time.perf_counter()))
                self.window = (t_start or 0.0, time.perf_counter())
        except Exception as exc:  # reported in the table
            self.error = f"{type(exc).__name__}: {exc}"

    @property
    def fps(self) -> float:
        t0, t1 = self.window
        return self.counted / (t1 - t0) if t1 > t0 else float("nan")


class Flooder(threading.Thread):
    """Frames as fast as the socket takes them, never waiting for a reply."""

    def __init__(self, url: str, jpeg: bytes, stop: threading.Event) -> None:
        super().__init__(daemon=True)
        self.url, self.jpeg, self.stop = url, jpeg, stop
        self.sent = self.frames = 0
        self.errors: list[str] = []

    def run(self) -> None:
        from websockets.sync.client import connect

        with connect(self.url, max_size=None, open_timeout=30) as ws:
            json.loads(ws.recv(timeout=30))
            reader = threading.Thread(target=self._read, args=(ws,), daemon=True)
            reader.start()
            while not self.stop.is_set():
                ws.send(_message(self.jpeg, self.sent))
                self.sent += 1
        reader.join(timeout=5)

    def _read(self, ws) -> None:
        from websockets.exceptions import ConnectionClosed

        try:
            for msg in ws:
                if _is_frame(msg):
                    self.frames += 1
                else:
                    self.errors.append(json.loads(msg).get("message", ""))
        except ConnectionClosed:
            pass


def worker(role: str, url: str, n: int, seconds: float, warmup: float) -> dict:
    """One client process's part of a phase (clients live in processes of their own, so that
    their Python does not share the server's interpreter lock)."""
    jpegs = camera_jpegs()
    start, stop = threading.Event(), threading.Event()
    if role == "flood":
        flooder = Flooder(url, jpegs[0], stop)
        flooder.start()
        time.sleep(warmup + seconds)
        stop.set()
        flooder.join(timeout=60)
        return {"sent": flooder.sent, "rate": flooder.sent / (warmup + seconds),
                "frames": flooder.frames, "errors": flooder.errors}
    clients = [Client(url, jpegs[k * 7:] + jpegs[: k * 7], start, stop) for k in range(n)]
    for c in clients:
        c.start()
    time.sleep(warmup)  # sessions made, tracking found its face
    start.set()
    time.sleep(seconds)
    stop.set()
    for c in clients:
        c.join(timeout=60)
    return {"fps": [c.fps for c in clients], "errors": [c.error for c in clients if c.error]}


def phase(url: str, n: int, flood: bool, seconds: float) -> dict:
    warmup = min(5.0, seconds / 2)
    cmd = [sys.executable, __file__, "--url", url, "--seconds", str(seconds),
           "--warmup", str(warmup)]
    procs = [subprocess.Popen([*cmd, "--worker", "normal", "--n", str(n)],
                              stdout=subprocess.PIPE, text=True)]
    if flood:
        procs.append(subprocess.Popen([*cmd, "--worker", "flood", "--n", "1"],
                                      stdout=subprocess.PIPE, text=True))
    out = [json.loads(p.communicate(timeout=seconds + warmup + 180)[0].splitlines()[-1])
           for p in procs]
    return {**out[0], "flooder": out[1] if flood else None}


def camera_jpegs() -> list[bytes]:
    """lp_d6's first 150 frames as the page sends them (JPEG, quality 80)."""
    with open_frames(DATA / "videos" / SOURCE) as f:
        return [cv2.imencode(".jpg", fr.image[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 80])[1]
                .tobytes() for fr in itertools.islice(f, 150)]


def run_mode(config: LiveConfig, n: int, seconds: float) -> dict:
    with warnings.catch_warnings(), serving(config) as (_, url):
        warnings.simplefilter("ignore")
        ws_url = url.replace("http://", "ws://") + f"/ws?token={TOKEN}"
        alone = phase(ws_url, n - 1, False, seconds)
        flooded = phase(ws_url, n - 1, True, seconds)
    return {"alone": alone, "flooded": flooded}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--clients", type=int, default=8, help="clients in all, the flooder one")
    ap.add_argument("--worker", choices=["normal", "flood"], help=argparse.SUPPRESS)
    ap.add_argument("--url", help=argparse.SUPPRESS)
    ap.add_argument("--n", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--warmup", type=float, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        print(json.dumps(worker(args.worker, args.url, args.n, args.seconds, args.warmup)))
        return 0
    source, targets = live_models(SOURCE, TARGETS)
    results = {
        "echo": run_mode(LiveConfig(targets, source, echo=True, guard=Guard(token=TOKEN)),
                         args.clients, args.seconds),
        "clone": run_mode(LiveConfig(targets, source, guard=Guard(token=TOKEN)),
                          args.clients, args.seconds),
    }
    print(f"{args.clients - 1} well-behaved clients (one frame in flight, <= {CAMERA_FPS:g} fps, "
          f"lp_d6 480x480 JPEGs) and one flooder; targets {', '.join(TARGETS)}; "
          f"{args.seconds:g} s a phase; this machine")
    rows, summary = [], []
    for mode, r in results.items():
        ratios = []
        for k, (a, b) in enumerate(zip(r["alone"]["fps"], r["flooded"]["fps"], strict=True)):
            ratios.append(b / a)
            rows.append([mode, f"client {k + 1}", a, b, b / a])
        fl = r["flooded"]["flooder"]
        rate_errors = sum("frames a second" in e for e in fl["errors"])
        summary.append([mode, statistics.median(r["alone"]["fps"]),
                        statistics.median(r["flooded"]["fps"]), statistics.median(ratios),
                        min(ratios), ">= 0.8 each", min(ratios) >= 0.8,
                        f"{fl['rate']:.0f}/s taken in, {fl['frames']} processed, "
                        f"{rate_errors} rate errors",
                        "; ".join(r["alone"]["errors"] + r["flooded"]["errors"]) or "none"])
    print_table("each well-behaved client's replies a second",
                ["mode", "client", "alone", "with the flooder", "ratio"], rows)
    print_table("summary (medians over the clients)",
                ["mode", "fps alone", "fps flooded", "ratio median", "ratio min", "goal",
                 "met", "flooder", "client errors"], summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
