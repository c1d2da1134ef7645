"""``aamclone track``: follow a face through a video with its AAM; a CSV row a frame."""

from __future__ import annotations

import argparse
import contextlib
import csv
import math
from pathlib import Path

import cv2
import numpy as np

from .._atomic import atomic_output
from .._progress import Progress
from ..fit import LOST, REDETECTED, TRACKED, TrackStatus
from ..render import draw_mesh
from ..video import VideoWriter, open_frames
from ._common import add_tracking_options, load_or_build, make_tracker, stop_on_interrupt

_STATUS_COLOURS = {TRACKED: (0, 220, 0), REDETECTED: (255, 200, 0), LOST: (255, 0, 0)}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "track",
        help="track a face through a video with its AAM",
        description=(
            "Track the face in VIDEO (a video file, a folder of frame images sorted by name, or "
            "a camera index) with a person's AAM and write one CSV row per frame: frame, time, "
            "status (tracked/redetected/lost), quality, track_ms, the points x0,y0,...,xN,yN in "
            "image pixels, the pose (scale, angle in degrees, tx, ty) and the shape and "
            "appearance parameters."
        ),
    )
    p.add_argument("video", help="video file, folder of frames, or camera index")
    p.add_argument("--model", help="the person's .aam (default: build it from VIDEO)")
    p.add_argument("-o", "--output", required=True, help="CSV file to write")
    p.add_argument("--overlay", help="also write a video with the fitted mesh drawn")
    add_tracking_options(p)
    p.add_argument("--max-frames", type=int, help="stop after this many frames")
    p.set_defaults(run=run)










def pose_of(transform: np.ndarray | None) -> tuple[float, float, float, float]:
    """``(scale, angle_degrees, tx, ty)`` of a frame->image similarity (NaN when None)."""
    if transform is None:
        return (math.nan,) * 4
    a, b = transform[0, 0], transform[1, 0]
    return (math.hypot(a, b), math.degrees(math.atan2(b, a)), transform[0, 2], transform[1, 2])


def run(args: argparse.Namespace) -> int:
    model = load_or_build(args.model, args.video)
    n_pts, m = model.n_points, model.shape_model.n_params
    out = Path(args.output)
    counts = TrackStatus.counts()
    fit_times = []
    with contextlib.ExitStack() as stack:
        frames = stack.enter_context(open_frames(args.video))
        tracker = make_tracker(model, args, frames.fps)
        tmp = stack.enter_context(atomic_output(out))
        f = stack.enter_context(open(tmp, "w", newline=""))
        writer = csv.writer(f)
        overlay = None
        if args.overlay:
            w, h = frames.size
            overlay = stack.enter_context(VideoWriter(args.overlay, frames.fps, (w, h)))
        total = frames.n_frames
        if args.max_frames:
            total = min(total or args.max_frames, args.max_frames)
        bar = stack.enter_context(Progress(total, "tracking"))
        stack.enter_context(stop_on_interrupt(frames.n_frames is None))
        l_ = tracker.fitter.n_appearance  # the fitter's (grey) appearance parameters
        header = ["frame", "time", "status", "quality", "track_ms"]
        header += [f"{c}{i}" for i in range(n_pts) for c in ("x", "y")]
        header += ["scale", "angle", "tx", "ty"]
        header += [f"p{i}" for i in range(m)] + [f"lambda{i}" for i in range(l_)]
        writer.writerow(header)
        for frame in frames:
            if args.max_frames and frame.index >= args.max_frames:
                break
            res = tracker.track(frame.image, frame.time_s)
            p = np.full(m, np.nan) if res.p is None else np.resize(res.p, m)
            lam_row = np.full(l_, np.nan) if res.lam is None else np.resize(res.lam, l_)
            row = [frame.index, f"{frame.time_s:.4f}", res.status, f"{res.quality:.4f}",
                   f"{res.track_ms:.3f}"]
            row += [f"{v:.3f}" for v in res.points.ravel()]
            row += [f"{v:.6g}" for v in pose_of(res.pose)]
            row += [f"{v:.6g}" for v in p] + [f"{v:.6g}" for v in lam_row]
            writer.writerow(row)
            counts[res.status] += 1
            fit_times.append(res.track_ms)
            if overlay is not None:
                overlay.write(draw_overlay(frame.image, res, model.frame.triangles))
            bar.update(note=res.status)
    med = float(np.median(fit_times)) if fit_times else math.nan
    print(
        f"wrote {out}: {sum(counts.values())} frames ({counts['tracked']} tracked, "
        f"{counts['redetected']} redetected, {counts['lost']} lost), median {med:.2f} ms/frame"
    )
    if args.overlay:
        print(f"wrote {args.overlay}")
    return 0


def draw_overlay(image: np.ndarray, res, triangles: np.ndarray) -> np.ndarray:
    """The frame with the fitted mesh and the status drawn on it."""
    out = image.copy()
    colour = _STATUS_COLOURS.get(res.status, (255, 255, 255))
    if np.all(np.isfinite(res.points)):
        draw_mesh(out, res.points, triangles, color=colour, point_color=(255, 255, 255))
    text = f"{res.status} q={res.quality:.2f} {res.track_ms:.1f} ms"
    cv2.putText(out, text, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(out, text, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, colour, 1, cv2.LINE_AA)
    return out
