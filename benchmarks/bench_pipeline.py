"""Benchmark: the whole live loop, end to end (decode, track, map, render, composite, encode).

Run: ``python benchmarks/bench_pipeline.py [--frames N]``. The source is lp_d6.mp4 (480x480,
30 fps); targets are six other people of ../shared/data/videos, their models built first (not
timed). For 1 and 6 targets, throughput in frames per second over N frames (median of 3 runs),
without and with H.264 encoding, for:

- ``aamclone``: what ``aamclone clone`` does (``session.ClonePipeline`` with a ``VideoSink``):
  decoding in a thread ahead, targets rendered by a thread pool (and by the caller while
  it waits) while the next frame is tracked (in a process of its own on Linux:
  ``CloneSession(track_process=...)``), BLAS held to one thread, each target's frame
  encoded by the thread that rendered it (x264 preset ultrafast, 1 thread each);
- ``sequential``: the same work on one thread (no prefetch, no pool, encoders inline, x264's
  own threading, preset veryfast) -- the baseline, measured in the same run;
- ``aamclone, AAM renderer``: the first with the paper's ``A0 + A lam`` rendering instead of the
  default real-texture renderer (what the real texture costs);
- ``aamclone, tracked here``: the first with the tracking in the rendering threads' process
  (``track_process=False``: what tracking in a process of its own gains).

Goals (issue 5): >= 60 fps for one target and >= 30 fps for six, on this 2-core machine; the
project is judged with encoding included. A second table: the same (``aamclone`` with H.264)
onto one and six one-shot targets, models of single London Set photos (issue 11).

A third table is the budget of one frame onto six targets: the CPU time of each stage, run one
after another on one thread (tracking, each target's render, each target's H.264 encoding),
their sum, and the frame rate that sum would allow on 2 cores shared perfectly, beside the
pipeline's measured rate (how much of that the two cores give when both are busy).

The render cost is also given in units of F (issue 34), measured in the same loop as the
render: for each target frame, one bilinear ``cv2.remap`` of the whole frame (fixed-point maps,
one thread) plus one alpha blend of it at the same size, what any renderer that warps the
target's own pixels must at least do, timed once a target right after each frame's render
(its frame as far from the caches as the render's), and, as before, alone and repeated (warm
caches: a lower F, a higher ratio). Goal: render <= 3 F a target.

Start-up (issue 34): ``aamclone clone --max-frames 1`` with one and with six ``.aam`` targets
(as ``aamclone build`` writes them), the time from the process's start to the first frame out,
as the command prints it (median of the runs; goals 1.5 s and 3 s).
"""

from __future__ import annotations

import argparse
import itertools
import re
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from _common import DATA, print_table
from aamclone.fit import default_tracker
from aamclone.render import alpha_blend, feather_mask
from aamclone.session import (
    ClonePipeline,
    CloneSession,
    CloneSettings,
    VideoSink,
    single_threaded_libraries,
)
from aamclone.training import build_from_media, build_one_shot, save_model
from aamclone.video import VideoWriter, open_frames, read_image

SOURCE = "lp_d6.mp4"
TARGETS = ["lp_d10.mp4", "lp_d0.mp4", "lp_d3.mp4", "lp_d9.mp4", "lp_d19.mp4", "lp_d20.mp4"]


def run_once(source, targets, n_frames, encode, pipelined, tmp: Path,
             renderer: str = "texture", track_process: bool | None = None) -> float:
    """Frames per second of one pass over the first ``n_frames`` source frames."""
    tracker = default_tracker(source, init="landmarker")
    session = CloneSession(source, targets, tracker, CloneSettings(renderer=renderer),
                           workers=None if pipelined else 0, track_process=track_process)
    path = DATA / "videos" / SOURCE
    if pipelined:
        # What `aamclone clone` runs: the library's pipeline and H.264 sink.
        with open_frames(path) as frames:
            sinks = [VideoSink.for_session(session, tmp / "out.mp4", frames.fps, crf=20)] \
                if encode else []
            with ClonePipeline(session, sinks) as pipeline:
                t0 = time.perf_counter()
                stats = pipeline.run(frames, max_frames=n_frames)
            return stats.frames / (time.perf_counter() - t0)  # the files closed included
    writers = []
    with open_frames(path) as frames:
        if encode:
            writers = [VideoWriter(tmp / f"out{i}.mp4", frames.fps, t.scene.image.shape[1::-1],
                                   preset="veryfast", threads=0, crf=20)
                       for i, t in enumerate(session.targets)]
        t0 = time.perf_counter()
        n = 0
        for frame in itertools.islice(frames, n_frames):
            result = session.process(frame.image, frame.time_s)
            for w, img in zip(writers, result.outputs, strict=False):
                w.write(img)
            n += 1
        for w in writers:
            w.close()
        elapsed = time.perf_counter() - t0
    session.close()
    return n / elapsed


class Floor:
    """The floor F of each target: one bilinear remap of its frame through fixed-point maps (a
    small head motion: 2 degrees, 2% scale, a fractional shift) and one alpha blend of the
    result at the frame's size, on one thread. :meth:`time` times one of them."""

    def __init__(self, targets) -> None:
        import cv2

        self.cases = []
        for _, model in targets:
            image = np.ascontiguousarray(model.portrait[0])
            h, w = image.shape[:2]
            m = cv2.getRotationMatrix2D((w / 2, h / 2), 2.0, 1.02)
            m[:, 2] += (0.37, -0.61)
            ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
            mx = (m[0, 0] * xs + m[0, 1] * ys + m[0, 2]).astype(np.float32)
            my = (m[1, 0] * xs + m[1, 1] * ys + m[1, 2]).astype(np.float32)
            maps = cv2.convertMaps(mx, my, cv2.CV_16SC2)
            cover = np.zeros((h, w), np.uint8)
            cv2.ellipse(cover, (w // 2, h // 2), (w // 3, h // 2 - 4), 0, 0, 360, 255, -1)
            self.cases.append((image, maps, feather_mask(cover, 8), np.empty_like(image),
                               image.copy()))

    def time(self, k: int) -> float:
        """Seconds of target ``k``'s floor, once."""
        import cv2

        image, maps, alpha, moved, dst = self.cases[k]
        t0 = time.perf_counter()
        cv2.remap(image, *maps, cv2.INTER_LINEAR, dst=moved, borderMode=cv2.BORDER_REPLICATE)
        alpha_blend(dst, moved, alpha)
        return time.perf_counter() - t0


def stage_budget(source, targets, n_frames: int, tmp: Path) -> dict[str, float]:
    """Median CPU milliseconds a frame of each stage, one after another on one thread:
    ``track`` (the source's analysis), ``render`` and ``encode`` (all targets together); and
    ``floor``, F (the mean over the targets of each one's median :class:`Floor`), each
    target's timed once a frame right after the frame's render, so that the render and its
    floor are measured in the same state of the machine (one run's F, timed in a pass of its
    own, read 2.0 ms where the others read 0.9-1.1)."""
    floor = Floor(targets)
    floors: list[list[float]] = [[] for _ in targets]
    track, render, encode = [], [], []
    with single_threaded_libraries(), open_frames(DATA / "videos" / SOURCE) as frames:
        session = CloneSession(source, targets, default_tracker(source, init="landmarker"),
                               workers=0, track_process=False)
        # Encoded as VideoSink encodes each target (x264 ultrafast, one thread).
        writers = [VideoWriter(tmp / f"budget{i}.mp4", frames.fps, t.scene.image.shape[1::-1],
                               preset="ultrafast", threads=1, crf=20)
                   for i, t in enumerate(session.targets)]
        spent = {"render": 0.0, "encode": 0.0}
        mark = [0.0]

        def each(index: int, output: np.ndarray) -> None:  # called as each target is done
            now = time.thread_time()
            spent["render"] += now - mark[0]
            writers[index].write(output)
            mark[0] = time.thread_time()
            spent["encode"] += mark[0] - now

        for frame in itertools.islice(frames, n_frames):
            t0 = time.thread_time()
            result = session.analyse(frame.image, frame.time_s)
            spent["render"] = spent["encode"] = 0.0
            mark[0] = time.thread_time()
            track.append(mark[0] - t0)
            session.render(result, each=each)
            render.append(spent["render"])
            encode.append(spent["encode"])
            for k, times in enumerate(floors):
                times.append(floor.time(k))
        for w in writers:
            w.close()
        session.close()
    skip = min(10, n_frames // 4)  # the first frames compile and fill caches
    out = {k: float(np.median(v[skip:]) * 1e3)
           for k, v in (("track", track), ("render", render), ("encode", encode))}
    out["floor"] = float(np.mean([np.median(t[skip:]) * 1e3 for t in floors]))
    return out


def floor_ms(targets, repeat: int = 40) -> list[float]:
    """F of each target in ms, timed alone: :class:`Floor` ``repeat`` times in a row (its
    frame then stays in the caches; median of the last ``repeat - 5``), as this benchmark
    measured F before it timed F in the render's loop as well."""
    floor = Floor(targets)
    with single_threaded_libraries():
        return [float(np.median([floor.time(k) for _ in range(repeat)][5:]) * 1e3)
                for k in range(len(targets))]


#: "the first frame 1.23 s after the start", as ``aamclone clone`` prints it.
_FIRST_FRAME = re.compile(r"the first frame (\d+\.\d+) s after the start")


def start_up_s(source_model: Path, target_models: list[Path], tmp: Path, repeat: int) -> float:
    """Median seconds from ``aamclone clone``'s start to its first frame out."""
    runs = []
    for _ in range(repeat):
        cmd = [sys.executable, "-c", "import sys; from aamclone.cli import main; "
               "sys.exit(main())", "clone", str(DATA / "videos" / SOURCE), "--source-model",
               str(source_model), *[a for t in target_models for a in ("--target", str(t))],
               "--max-frames", "1", "-o", str(tmp / "startup.mp4")]
        done = subprocess.run(cmd, capture_output=True, text=True, check=True)
        runs.append(float(_FIRST_FRAME.search(done.stdout).group(1)))
    return statistics.median(runs)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        source, _, _ = build_from_media(DATA / "videos" / SOURCE)
        targets = [(Path(t).stem, build_from_media(DATA / "videos" / t, frame=source.frame)[0])
                   for t in TARGETS]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n_targets, goal in ((1, 60), (6, 30)):
            for encode in (False, True):
                fps = {}
                keys = [(True, "texture", None), (False, "texture", None),
                        (True, "aam", None), (True, "texture", False)]
                for _ in range(args.repeat):  # interleaved: the machine's load drifts
                    for key in keys:
                        fps.setdefault(key, []).append(
                            run_once(source, targets[:n_targets], args.frames, encode, key[0],
                                     Path(tmp), key[1], key[2]))
                fps = {k: float(np.median(v)) for k, v in fps.items()}
                main_fps, seq = fps[keys[0]], fps[keys[1]]
                rows.append([f"{n_targets} target{'s' if n_targets > 1 else ''}",
                             "yes" if encode else "no", main_fps, seq, main_fps / seq,
                             fps[keys[2]], fps[keys[3]], f">= {goal} fps"])
                if n_targets == 6 and encode:
                    six_fps = main_fps
        # One-shot targets: six London Set photos (675x675), each a model of one photo.
        photos = sorted((DATA / "london" / "neutral").glob("*.jpg"))[-6:]
        one_shot = [(p.stem, build_one_shot(read_image(p), name=str(p))) for p in photos]
        shot_rows = []
        for n_targets, goal in ((1, 60), (6, 30)):
            runs = [run_once(source, one_shot[:n_targets], args.frames, True, True, Path(tmp))
                    for _ in range(args.repeat)]
            shot_rows.append([f"{n_targets} one-shot target{'s' if n_targets > 1 else ''}",
                              "yes", float(np.median(runs)), f">= {goal} fps"])
        budget = stage_budget(source, targets, args.frames, Path(tmp))
        f_loop = budget.pop("floor")
        f_alone = float(np.mean(floor_ms(targets)))
        # Start-up, from model files as aamclone build writes them.
        src_path = Path(tmp) / "source.aam"
        save_model(source, src_path)
        paths = [Path(tmp) / f"{name}.aam" for name, _ in targets]
        for path, (_, m) in zip(paths, targets, strict=True):
            save_model(m, path)
        start_rows = [[f"{len(p)} .aam target{'s' if len(p) > 1 else ''}",
                       start_up_s(src_path, p, Path(tmp), args.repeat), goal]
                      for p, goal in ((paths[:1], "<= 1.5 s"), (paths, "<= 3 s"))]
    print(f"source {SOURCE} (480x480), {args.frames} frames, targets 480-512 px square, "
          f"median of {args.repeat} runs")
    print_table("end to end: decode, track, map, render, composite [, encode] -- frames/s",
                ["targets", "H.264", "aamclone", "sequential", "x sequential",
                 "aamclone, AAM renderer", "aamclone, tracked here", "goal"], rows)
    print_table("one-shot targets (London Set photos, 675x675) -- frames/s",
                ["targets", "H.264", "aamclone", "goal"], shot_rows)
    total = sum(budget.values())
    budget_rows = [["tracking (dlib + AAM fit)", budget["track"], ""],
                   ["rendering, 6 targets", budget["render"], budget["render"] / 6],
                   ["H.264 encoding, 6 targets", budget["encode"], budget["encode"] / 6],
                   ["all", total, ""]]
    print_table("six targets with H.264: CPU ms a frame, each stage alone on one thread "
                "(median)", ["stage", "ms a frame", "ms a target"], budget_rows)
    bound = 2 * 1000.0 / total
    print(f"2 cores shared perfectly would give {bound:.1f} fps; the pipeline gave "
          f"{six_fps:.1f} ({six_fps / bound:.0%} of it, goal >= 85%: two busy cores of this "
          "machine do not run as two idle ones)")
    per_target = budget["render"] / 6
    print_table("the floor F (one bilinear remap + one alpha blend of a target frame, one "
                "thread) and the render in units of it",
                ["F timed", "F ms (mean of the 6 targets)", "render ms a target",
                 "render in F", "goal"],
                [["in the render's loop (cold caches, as the render)", f_loop, per_target,
                  per_target / f_loop, "<= 3 F"],
                 ["alone, repeated (warm caches)", f_alone, per_target, per_target / f_alone,
                  "<= 3 F"]])
    print_table("start-up: from the process's start to the first frame out (median)",
                ["aamclone clone", "seconds", "goal"], start_rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
