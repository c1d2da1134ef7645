"""Benchmark: the live page in a real browser, and the virtual camera's timing.

Run: ``python benchmarks/bench_live.py [--seconds 60]``. Needs Debian's ``chromium`` (``bash
scripts/setup.sh`` installs it) and Playwright for Python.

1. **Page.** ``aamclone live``'s server (in this process) with two targets (lp_d10 and lp_d3,
   512x512) and the source model of lp_d6; headless Chromium whose fake camera plays lp_d6
   (480x480, a ``.y4m``). The page sends a frame, waits for the clones, shows them, sends the
   next (one frame in flight). Measured over ``--seconds`` after a warm-up: displayed frames per
   second, round trip (frame grabbed -> clones shown) median and 95th percentile, and its slope
   over the run (ms per s: latency building up). The **baseline**, run the same way in the same
   process: an echo server (``--echo``: every target shows the frame sent; no cloning).
2. **Virtual camera.** A pipeline clones lp_d6 as fast as it can into a frame hub; the virtual
   camera (a recording pyvirtualcam backend) sends 300 frames at 30 fps. Mean interval, 95th
   percentile jitter, and whether every frame sent is a clone.

3. **Soak** (``--soak MINUTES``, instead of 1 and 2): the cloning page runs for that long (20
   minutes for issue 32), recording 30 s of every two minutes. Each minute: the server's
   resident memory, displayed frames per second and the round trip's median. Goals: memory
   within 5% of the first minute's, round trip not growing (last minute's median within 20% of
   the second's), every recording finished (a ``recorded`` message) and playable with all the
   frames it says it wrote.

Goals (issue 10): >= 25 displayed fps; median round trip <= echo's + 1.5 x the clone work per
frame; 95th percentile <= 150 ms; slope < 2 ms/s; vcam mean interval within 5% of 33.3 ms,
jitter p95 <= 10 ms, frames equal to the clone's.
"""

from __future__ import annotations

import argparse
import itertools
import shutil
import sys
import tempfile
import threading
import time
import warnings
from pathlib import Path

import numpy as np

from _common import DATA, live_models, print_table
from aamclone.live import (
    LiveConfig,
    RecordingBackend,
    VirtualCamera,
    fake_camera_args,
    letterbox,
    serving,
)
from aamclone.session import ClonePipeline, FrameHub
from aamclone.video import Y4MWriter, open_frames

SOURCE = "lp_d6.mp4"
TARGETS = ["lp_d10.mp4", "lp_d3.mp4"]


def page_run(config: LiveConfig, cam: Path, seconds: float, exe: str) -> dict:
    from playwright.sync_api import sync_playwright

    with serving(config) as (_, url), sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=exe, headless=True, args=fake_camera_args(cam))
        page = browser.new_page(viewport={"width": 1600, "height": 700})
        page.goto(url + "/")
        page.wait_for_function("aamStats.displayed > 30", timeout=120000)
        n0 = page.evaluate("aamStats.displayed")
        t0 = time.perf_counter()
        time.sleep(seconds)
        n1 = page.evaluate("aamStats.displayed")
        elapsed = time.perf_counter() - t0
        rtt = np.array(page.evaluate(f"aamStats.rtt.slice({n0}, {n1})"))
        shown = np.array(page.evaluate(f"aamStats.shownAt.slice({n0}, {n1})")) / 1e3
        work = np.array(page.evaluate(f"aamStats.work.slice({n0}, {n1})"))
        errors = page.evaluate("aamStats.errors")
        shot = Path(tempfile.gettempdir()) / f"bench_live_{'echo' if config.echo else 'clone'}.png"
        page.screenshot(path=str(shot))
        browser.close()
    slope = float(np.polyfit(shown - shown[0], rtt, 1)[0]) if len(rtt) > 2 else float("nan")
    return {"fps": (n1 - n0) / elapsed, "rtt_median": float(np.median(rtt)),
            "rtt_p95": float(np.percentile(rtt, 95)), "slope": slope,
            "work": float(np.median(work)), "errors": errors, "screenshot": shot}


def _rss_mb() -> float:
    """This process's resident memory (the server runs in it), MB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def soak_run(config: LiveConfig, cam: Path, minutes: float, exe: str) -> int:
    from playwright.sync_api import sync_playwright

    rows, t_end = [], time.monotonic() + minutes * 60
    with serving(config) as (_, url), sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=exe, headless=True, args=fake_camera_args(cam))
        page = browser.new_page(viewport={"width": 1600, "height": 700})
        page.goto(url + "/")
        page.wait_for_function("aamStats.displayed > 30", timeout=120000)
        minute, n0 = 0, page.evaluate("aamStats.displayed")
        t_minute = time.monotonic()
        while time.monotonic() < t_end:
            # Recording: the first 30 s of every other minute.
            if minute % 2 == 0 and time.monotonic() - t_minute < 1:
                page.click("#rec")
                time.sleep(30)
                page.click("#rec")
            time.sleep(max(0.0, t_minute + 60 - time.monotonic()))
            n1 = page.evaluate("aamStats.displayed")
            rtt = page.evaluate(f"aamStats.rtt.slice({n0}, {n1})")
            rows.append([minute + 1, _rss_mb(), (n1 - n0) / (time.monotonic() - t_minute),
                         float(np.median(rtt)) if rtt else float("nan")])
            print(f"minute {minute + 1}: {rows[-1][1]:.0f} MB, {rows[-1][2]:.1f} fps, "
                  f"round trip {rows[-1][3]:.0f} ms", flush=True)
            minute, n0, t_minute = minute + 1, n1, time.monotonic()
        page.wait_for_function(f"aamStats.recorded.length >= {(minute + 1) // 2}",
                               timeout=60000)
        recorded = page.evaluate("aamStats.recorded")
        errors = [e for e in page.evaluate("aamStats.errors") if e]
        browser.close()
    playable = []
    for msg in recorded:
        for p in msg["paths"]:
            with open_frames(p) as f:
                n = sum(1 for _ in f)
            playable.append(n == msg["frames"] and n > 0)
            if not playable[-1]:
                print(f"recording {p}: {n} frames read, {msg['frames']} written")
    print_table(f"soak: the cloning page for {minutes:g} minutes", ["minute", "server RSS, MB",
                "displayed fps", "round trip median, ms"], rows)
    mem = np.array([r[1] for r in rows])
    rtt = np.array([r[3] for r in rows])
    growth = float(mem[1:].max() / mem[0] - 1) if len(mem) > 1 else float("nan")
    slope = float(rtt[-1] / rtt[min(1, len(rtt) - 1)] - 1)
    print_table("soak goals", ["", "measured", "goal", "met"], [
        ["memory after minute 1, most above it", f"{growth:+.1%}", "<= +5%", growth <= 0.05],
        ["round trip, last minute vs the second", f"{slope:+.1%}", "<= +20%", slope <= 0.2],
        ["recordings finished and playable", f"{sum(playable)}/{len(playable)}",
         f"all {2 * ((minute + 1) // 2)}", all(playable) and len(playable) > 0],
    ])
    print(f"page errors: {errors or 'none'}")
    return 0


def vcam_run(source, targets, n_frames: int = 300) -> dict:
    from aamclone.fit import default_tracker
    from aamclone.session import CloneSession

    hub = FrameHub([n for n, _ in targets])
    session = CloneSession(source, targets, default_tracker(source, init="landmarker"))
    size = (1280, 720)
    clones: set[bytes] = set()
    stop = threading.Event()

    class _Keep:  # every clone the hub gets, letterboxed as the camera sends it
        def write(self, image, result):
            clones.add(letterbox(result.outputs[0], size).tobytes())

        def close(self):
            pass

    pipeline = ClonePipeline(session, [_Keep(), hub])
    worker = threading.Thread(target=pipeline.run, args=(DATA / "videos" / SOURCE,),
                              kwargs={"stop": stop, "loop": True, "realtime": True})
    worker.start()
    while hub.seq == 0:
        time.sleep(0.01)
    cam = VirtualCamera(hub, hub.names[0], size, 30.0, backend="record")
    while cam.sent < n_frames:
        time.sleep(0.05)
    cam.close()
    stop.set()
    worker.join()
    pipeline.close()
    t = np.array(list(RecordingBackend.times)[:n_frames])
    dt = np.diff(t) * 1e3
    sent = list(RecordingBackend.frames)[:n_frames]
    equal = sum(f.tobytes() in clones for f in sent)
    return {"mean": float(dt.mean()), "jitter_p95": float(np.percentile(np.abs(dt - 1e3 / 30), 95)),
            "equal": equal, "n": len(sent), "repeated": cam.repeated}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--soak", type=float, metavar="MINUTES",
                    help="instead: run the cloning page this long (memory, latency, recordings)")
    args = ap.parse_args()
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        print("bench_live: needs chromium (bash scripts/setup.sh, or apt-get install chromium)")
        return 1
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        source, targets = live_models(SOURCE, TARGETS)
        with tempfile.TemporaryDirectory() as tmp:
            cam = Path(tmp) / "cam.y4m"
            with open_frames(DATA / "videos" / SOURCE) as f, Y4MWriter(cam, f.fps, f.size) as w:
                for fr in itertools.islice(f, 150):
                    w.write(fr.image)
            if args.soak:
                return soak_run(LiveConfig(targets, source, record_dir=Path(tmp)), cam,
                                args.soak, exe)
            echo = page_run(LiveConfig(targets, source, echo=True), cam, args.seconds, exe)
            live = page_run(LiveConfig(targets, source, record_dir=Path(tmp)), cam,
                            args.seconds, exe)
        vcam = vcam_run(source, targets)
    bound = echo["rtt_median"] + 1.5 * live["work"]
    rows = [
        ["displayed fps", echo["fps"], live["fps"], ">= 25", live["fps"] >= 25],
        ["round trip median, ms", echo["rtt_median"], live["rtt_median"],
         f"<= {bound:.1f} (echo + 1.5 x {live['work']:.1f} ms work)",
         live["rtt_median"] <= bound],
        ["round trip p95, ms", echo["rtt_p95"], live["rtt_p95"], "<= 150",
         live["rtt_p95"] <= 150],
        ["round-trip slope, ms/s", echo["slope"], live["slope"], "< 2", live["slope"] < 2],
        ["server work per frame, ms", echo["work"], live["work"], "", ""],
    ]
    print(f"source {SOURCE} 480x480 from a fake camera, targets {', '.join(TARGETS)} "
          f"(512x512), {args.seconds:g} s each, headless Chromium on this machine")
    print_table("the live page: echo server (baseline) vs cloning",
                ["", "echo", "clone", "goal", "met"], rows)
    print(f"page errors: echo {echo['errors']}, clone {live['errors']}; screenshots "
          f"{echo['screenshot']}, {live['screenshot']}")
    print_table("virtual camera, 300 frames at 30 fps (1280x720)",
                ["mean interval, ms", "jitter p95, ms", "frames equal to a clone", "repeated",
                 "goal"],
                [[vcam["mean"], vcam["jitter_p95"], f"{vcam['equal']}/{vcam['n']}",
                  vcam["repeated"], "33.3 +- 5%, <= 10 ms, all"]])
    return 0


if __name__ == "__main__":
    sys.exit(main())
