"""``aamclone reenact``: self-reenactment, a clone of a person compared with their real video.

For each clip: a model built from its first part is driven by the rest
(:func:`~aamclone.evaluate.self_reenactment`), and each clone frame is compared with the real
frame it should reproduce, beside a still photo of the person and the next real frame. Prints a
table (one row per clip and a median row), and writes a sheet per clip (rows real / clone /
still).
"""

from __future__ import annotations

import argparse
import json
import math
import warnings
from pathlib import Path

from .._atomic import atomic_output
from .._progress import Progress
from ..errors import AamcloneError
from ._common import add_mapping_options, clone_settings


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "reenact",
        help="self-reenactment: clone a clip's second half onto a model of its first half",
        description=(
            "Build a model from the first SPLIT of each clip, drive it with the rest (as "
            "'aamclone clone' does: the driving part gets its own model), and compare every "
            "EVERY-th clone frame with the real frame it should reproduce: SSIM in the face "
            "after aligning on eye corners and nose, beside a still photo of the person (the "
            "clip's first frame) and the next real frame; the share of the gap between still "
            "photo and real video that the clone closes; sharpness relative to the real frames; "
            "correlation of mouth opening, eye opening, gaze and brow height with the real "
            "frames."
        ),
    )
    p.add_argument("videos", nargs="+", metavar="VIDEO", help="clips of one person each")
    p.add_argument("--split", type=float, default=0.5,
                   help="fraction of each clip that builds the model (default 0.5)")
    p.add_argument("--every", type=int, default=3,
                   help="evaluate every EVERY-th driving frame (default 3)")
    p.add_argument("--max-frames", type=int, default=300,
                   help="drive with at most MAX_FRAMES frames (default 300)")
    p.add_argument("--sheets", metavar="DIR",
                   help="write CLIP_reenact.png (rows real / clone / still) into DIR")
    p.add_argument("--json", metavar="FILE", help="also write every number to this JSON file")
    add_mapping_options(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from ..evaluate import format_reenactment, self_reenactment
    from ..video import write_image

    settings = clone_settings(args)
    sheets = Path(args.sheets) if args.sheets else None
    if sheets is not None:
        sheets.mkdir(parents=True, exist_ok=True)
    results, failed = [], []
    for video in args.videos:
        path = Path(video)
        try:
            with Progress(None, f"{path.name}: building, tracking, cloning") as bar, \
                    warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # "only N images": expected here
                res = self_reenactment(path, split=args.split, every=args.every,
                                       max_frames=args.max_frames, on_frame=bar.step,
                                       settings=settings)
        except AamcloneError as exc:
            print(f"{path.name}: {exc}")
            failed.append(path.name)
            continue
        results.append(res)
        print(format_reenactment([res]).splitlines()[1], flush=True)  # its row (no heading)
        if sheets is not None:
            out = sheets / f"{path.stem}_reenact.png"
            write_image(out, res.sheet)
    if results:
        print()
        print(format_reenactment(results))
        print("gap: share of the SSIM gap between a still photo and the next real frame that the "
              "clone closes (1 = as good as real video)")
        print("flicker: the clone's change from frame to frame beyond smooth motion, over the "
              "real video's (1 = as steady as real video, 0 = a still image)")
    if sheets is not None and results:
        print(f"wrote {len(results)} sheet(s) to {sheets}")
    if args.json and results:
        with atomic_output(Path(args.json)) as tmp:
            Path(tmp).write_text(json.dumps(
                {"options": settings.as_dict(), "split": args.split,
                 "results": [_plain(r.as_dict()) for r in results]}, indent=2))
        print(f"wrote {args.json}")
    if failed:
        raise AamcloneError(f"self-reenactment failed on {', '.join(failed)}")
    return 0


def _plain(d):
    if isinstance(d, dict):
        return {k: _plain(v) for k, v in d.items()}
    if isinstance(d, list | tuple):
        return [_plain(v) for v in d]
    if isinstance(d, float) and not math.isfinite(d):
        return None
    return d
