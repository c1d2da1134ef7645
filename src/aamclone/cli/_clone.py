"""``aamclone clone``: clone a source video's expressions onto one or more targets."""

from __future__ import annotations

import argparse
import contextlib
import itertools
import math
import time
from pathlib import Path

import cv2
import numpy as np

from .._progress import Progress
from ..errors import AamcloneError
from ..model import AAM, build_from_media, load_aam
from ..render import grid
from ..video import Prefetch, ThreadedWriter, VideoWriter, open_frames
from ._track import add_tracking_options, load_or_build, make_tracker, stop_on_interrupt

METHODS = ("substitute", "map", "map-residual")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "clone",
        help="clone a source video's expressions onto target faces",
        description=(
            "Track the face in SOURCE, map every frame's expression onto each target's model "
            "(Theobald et al. 2007, Eq. 3/4) and render the targets into frames of their own "
            "video or photos. A target is a model (.aam) or a video / folder of photos from "
            "which its model is built on the fly on the source's reference frame."
        ),
    )
    add_source_and_targets(p, "source video (or folder of frames, or camera index)",
                           "output video (.mp4)")
    add_mapping_options(p)
    p.add_argument("--layout", choices=["separate", "side-by-side", "grid"], default="separate",
                   help="separate: one file per target (default); side-by-side / grid: the "
                   "source and all targets in one video")
    p.add_argument("--max-frames", type=int, help="stop after this many frames")
    p.add_argument("--crf", type=int, default=20, help="H.264 quality (lower is better; 20)")
    p.add_argument("--preset", default="ultrafast",
                   help="x264 preset (default ultrafast, for real time; 'veryfast' or slower "
                   "for smaller files)")
    add_tracking_options(p)
    p.set_defaults(run=run)


def add_source_and_targets(p: argparse.ArgumentParser, source_help: str,
                           output_help: str | None) -> None:
    """SOURCE, --target (repeatable), -o (if ``output_help``) and --source-model."""
    p.add_argument("source", help=source_help)
    p.add_argument("--target", action="append", required=True, metavar="T",
                   help="target .aam, video or photo folder (repeat for several targets)")
    if output_help:
        p.add_argument("-o", "--output", required=True, help=output_help)
    p.add_argument("--source-model", help="the source's .aam (default: build from SOURCE)")


def add_mapping_options(
    p: argparse.ArgumentParser,
    all_methods: str | None = None,
    head_motion: float = 1.0,
    head_motion_note: str = "",
    both_renderers: bool = False,
) -> None:
    """Options of the expression mapping, shared with ``compare`` and ``evaluate``.

    ``all_methods`` (a description of what the option selects) adds ``--method all``, the
    default then; ``head_motion`` is the default of ``--head-motion``; ``both_renderers`` adds
    ``--renderer both``, the default then.
    """
    if all_methods:
        p.add_argument("--method", choices=[*METHODS, "all"], default="all",
                       help=f"{all_methods}: substitute (Figure 4A), map (Eq. 3), map-residual "
                       "(Eq. 4) or all (default)")
    else:
        p.add_argument("--method", choices=METHODS, default="map-residual",
                       help="substitute (Figure 4A), map (Eq. 3) or map-residual (Eq. 4, "
                       "default)")
    p.add_argument("--gain", type=float, default=1.0,
                   help="expression gain: >1 exaggerates, <1 attenuates (default 1)")
    p.add_argument("--mouth-gain", type=float, help="extra gain on the mouth region")
    p.add_argument("--eyes-gain", type=float, help="extra gain on the eyes")
    p.add_argument("--brows-gain", type=float, help="extra gain on the brows")
    p.add_argument("--appearance-gain", type=float, default=1.0, help="gain on appearance")
    p.add_argument("--clamp", type=float, default=3.0,
                   help="hold mapped parameters within ±CLAMP sd of the target (0: off; 3)")
    p.add_argument("--ellipsoid", action="store_true",
                   help="clamp on the Mahalanobis distance instead of per parameter")
    p.add_argument("--residual-weight", type=float, default=1.0,
                   help="weight of Eq. 4's shape residuals in map-residual (0..1, default 1)")
    if both_renderers:
        p.add_argument("--renderer", choices=("texture", "aam", "both"), default="both",
                       help="texture: the target's real pixels with its own mouths and eyes; "
                       "aam: the paper's rendering A0 + A lam; both (default): a column each")
    else:
        p.add_argument("--renderer", choices=("texture", "aam"), default="texture",
                       help="texture: the target's real pixels with its own mouths and eyes "
                       "(default); aam: the paper's rendering A0 + A lam")
    p.add_argument("--appearance-detail", type=float, default=1.0,
                   help="texture renderer: weight of the appearance model's (low-passed) shading "
                   "change added to the real pixels (default 1; 0: real pixels only)")
    p.add_argument("--background", choices=("still", "warp"), default="still",
                   help="still: the person moves over a background that stays still (default); "
                   "warp: the whole frame is warped with the head")
    p.add_argument("--head-motion", type=float, default=head_motion,
                   help="how much of the source's head motion the targets follow "
                   f"(1 full, 0.5 damped, 0 still; default {head_motion:g}{head_motion_note})")


def mapping_kwargs(args: argparse.Namespace) -> dict:
    regions = {k: v for k, v in (("mouth", args.mouth_gain), ("eyes", args.eyes_gain),
                                  ("brows", args.brows_gain)) if v is not None}
    return dict(
        k=args.clamp if args.clamp and args.clamp > 0 else None,
        ellipsoid=args.ellipsoid,
        residual_weight=args.residual_weight,
        gain=args.gain,
        region_gains=regions or None,
        appearance_gain=args.appearance_gain,
        head_motion=args.head_motion if args.head_motion > 0 else None,
        renderer=args.renderer,
        appearance_detail=args.appearance_detail,
        background=args.background,
    )


def load_targets(specs: list[str], source: AAM) -> list[tuple[str, AAM]]:
    """Load or build every target model (built ones share the source's reference frame)."""
    targets, names = [], set()
    for spec in specs:
        path = Path(spec)
        name = path.stem if path.suffix else path.name
        while name in names:
            name += "_"
        names.add(name)
        if path.suffix.lower() == ".aam":
            model = load_aam(path)
        else:
            if not path.exists():
                raise AamcloneError(f"{path}: no such target (give an .aam, video or folder)")
            with Progress(None, f"building target {name}") as bar:
                model, _, _ = build_from_media(
                    path, frame=source.frame,
                    on_frame=bar.step)
        targets.append((name, model))
    return targets


def output_paths(output: Path, names: list[str], layout: str) -> list[Path]:
    """Where each target's video goes (one path for combined layouts or a single target)."""
    if layout != "separate" or len(names) == 1:
        return [output]
    return [output.with_name(f"{output.stem}_{n}{output.suffix or '.mp4'}") for n in names]


def _even(x: int) -> int:
    return x + (x % 2)


def compose_layout(source: np.ndarray, outputs: list[np.ndarray], layout: str,
                   height: int) -> np.ndarray:
    """The source and the targets in one frame (side by side, or a grid), all ``height`` tall."""
    tiles = [source, *outputs]
    tiles = [cv2.resize(t, (int(round(t.shape[1] * height / t.shape[0])), height),
                        interpolation=cv2.INTER_AREA) for t in tiles]
    if layout == "side-by-side":
        return np.concatenate(tiles, axis=1)
    ncol = math.ceil(math.sqrt(len(tiles)))
    return grid([tiles[i : i + ncol] for i in range(0, len(tiles), ncol)], gap=0)


def run(args: argparse.Namespace) -> int:
    from ..clone import CloneSession

    source_model = load_or_build(args.source_model, args.source)
    targets = load_targets(args.target, source_model)
    out = Path(args.output)
    paths = output_paths(out, [n for n, _ in targets], args.layout)
    with contextlib.ExitStack() as stack:
        frames = stack.enter_context(open_frames(args.source))
        tracker = make_tracker(source_model, args, frames.fps)
        session = stack.enter_context(
            CloneSession(source_model, targets, tracker, args.method, **mapping_kwargs(args))
        )
        audio = frames.path if frames.path is not None and frames.has_audio else None
        writers = []
        tile_h = _even(min(frames.size[1], 512))  # tile height of combined layouts
        if args.layout == "separate":
            sizes = [t.scene.image.shape[1::-1] for t in session.targets]
        else:
            probe = compose_layout(np.zeros((frames.size[1], frames.size[0], 3), np.uint8),
                                   [t.scene.image for t in session.targets], args.layout, tile_h)
            sizes = [probe.shape[1::-1]]
        for path, size in zip(paths, sizes, strict=True):
            vw = stack.enter_context(VideoWriter(path, frames.fps, tuple(size), audio_from=audio,
                                                 crf=args.crf, preset=args.preset, threads=1))
            writers.append(ThreadedWriter(vw))
        total = frames.n_frames
        if args.max_frames:
            total = min(total or args.max_frames, args.max_frames)
        counts = {"tracked": 0, "redetected": 0, "lost": 0}
        t0 = time.perf_counter()
        n = 0
        live = frames.n_frames is None  # a camera: Ctrl-C ends the recording, keeping it
        with Progress(total, "cloning") as bar, stop_on_interrupt(live), \
                Prefetch(frames) as decoded:
            if args.max_frames:
                decoded = itertools.islice(decoded, args.max_frames)
            for frame, result in session.stream(decoded):
                counts[result.status] += 1
                if args.layout == "separate":
                    for w, img in zip(writers, result.outputs, strict=True):
                        w.write(img)
                else:
                    writers[0].write(compose_layout(frame.image, result.outputs, args.layout,
                                                    tile_h))
                n += 1
                bar.update(note=result.status)
        for w in writers:
            w.close()
        elapsed = time.perf_counter() - t0
    print(f"{n} frames in {elapsed:.1f} s ({n / max(elapsed, 1e-9):.1f} fps): "
          f"{counts['tracked']} tracked, {counts['redetected']} redetected, {counts['lost']} lost")
    for path in paths:
        print(f"wrote {path}")
    return 0
