"""Benchmark: building a person's model from a ~30-second video (goal under a minute).

Run: ``python benchmarks/bench_build.py``. For each video: the whole ``build_from_media`` (decode,
landmark every frame, select, build), against a baseline measured in the same run: landmarking
every frame with the HOG detector + predictor (no tracking from the previous box), which is what
a per-frame detector pipeline costs before any model is built. The videos are two shared clips
and a 1920x1080 version of lp_d6 (the clip at a third of the frame height, made first by
``scripts/make_hd_clip.py``; not timed).

Also a one-shot model from one photo (goal under 2 s): ``build_one_shot`` on ten London Set
neutral photos (read, detect, landmark, build, median), beside its baseline in the same run,
reading and landmarking the photo alone.
"""

from __future__ import annotations

import importlib.util
import sys
import tempfile
import time
import warnings
from pathlib import Path

from _common import DATA, print_table
from aamclone.landmarks import get_landmarker
from aamclone.training import build_from_media, build_one_shot
from aamclone.video import count_frames, open_frames, read_image


def detect_every_frame(path) -> float:
    lm = get_landmarker("dlib")
    t0 = time.perf_counter()
    with open_frames(path) as frames:
        for f in frames:
            lm(f.image)
    return time.perf_counter() - t0


def hd_clip(src: Path, dst: Path) -> Path:
    script = Path(__file__).resolve().parents[1] / "scripts" / "make_hd_clip.py"
    spec = importlib.util.spec_from_file_location("make_hd_clip", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.make_hd_clip(src, dst)


def main() -> int:
    rows = []
    tmp = Path(tempfile.mkdtemp())
    videos = [DATA / "videos" / "lp_d6.mp4", DATA / "videos" / "cap13_edit2.mp4",
              hd_clip(DATA / "videos" / "lp_d6.mp4", tmp / "lp_d6_1080p.mp4")]
    for path in videos:
        name = path.name
        n = count_frames(path)
        with open_frames(path) as fr:
            dur, size = n / fr.fps, fr.size
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model, sel, _ = build_from_media(path)
        t_build = time.perf_counter() - t0
        t_base = detect_every_frame(path)
        rows.append([f"{name} ({size[0]}x{size[1]}, {dur:.0f} s, {n} frames)", t_build, t_base,
                     t_base / t_build, len(sel.chosen), "< 60 s"])
    print_table("building a model from a video, seconds (one run each)",
                ["video", "aamclone build", "detect-every-frame", "x baseline", "chosen", "goal"],
                rows)
    photos = sorted((DATA / "london" / "neutral").glob("*.jpg"))[-10:]
    lm = get_landmarker("dlib")
    build_one_shot(read_image(photos[0]))  # warm-up: loads the predictor and the basis
    t_one, t_lm = [], []
    for p in photos:
        t0 = time.perf_counter()
        lm(read_image(p))
        t_lm.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        build_one_shot(read_image(p), name=str(p))
        t_one.append(time.perf_counter() - t0)
    t_one.sort()
    t_lm.sort()
    print_table("a one-shot model from one photo (675x675), seconds, median of 10",
                ["build_one_shot", "read + landmark only", "goal"],
                [[t_one[len(t_one) // 2], t_lm[len(t_lm) // 2], "< 2 s"]])
    return 0


if __name__ == "__main__":
    sys.exit(main())
