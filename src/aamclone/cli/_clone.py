"""``aamclone clone``: clone a source video's expressions onto one or more targets."""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path

from .._progress import Progress
from ..clone import METHODS
from ..errors import AamcloneError, IncompatibleModelsError
from ..model import AAM, build_from_media, load_aam
from ..video import open_frames
from ..warp import ReferenceFrame
from ._track import add_tracking_options, load_or_build, make_tracker, stop_on_interrupt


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


def load_targets(specs: list[str], source: AAM | ReferenceFrame) -> list[tuple[str, AAM]]:
    """Load or build every target model, checked against ``source`` (the source's model, or
    the reference frame the source will have); built ones share its reference frame."""
    from ..clone import check_compatible

    frame = source.frame if isinstance(source, AAM) else source
    targets, names = [], set()
    for spec in specs:
        path = Path(spec)
        name = path.stem if path.suffix else path.name
        while name in names:
            name += "_"
        names.add(name)
        if path.suffix.lower() == ".aam":
            model = load_aam(path)
            try:
                if isinstance(source, AAM):
                    check_compatible(source, model)
                elif not model.frame.same_as(frame):
                    raise IncompatibleModelsError(
                        "its reference frame is not the shared one; build it from its video or "
                        "photos with this version of aamclone")
            except IncompatibleModelsError as exc:
                raise IncompatibleModelsError(f"target {path}: {exc}") from None
        else:
            if not path.exists():
                raise AamcloneError(f"{path}: no such target (give an .aam, video or folder)")
            with Progress(None, f"building target {name}") as bar:
                model, _, _ = build_from_media(path, frame=frame, on_frame=bar.step)
        targets.append((name, model))
    return targets


def run(args: argparse.Namespace) -> int:
    from ..clone import CloneSession
    from ..live import ClonePipeline, VideoSink

    source_model = load_or_build(args.source_model, args.source, option="--source-model")
    targets = load_targets(args.target, source_model)
    with contextlib.ExitStack() as stack:
        frames = stack.enter_context(open_frames(args.source))
        tracker = make_tracker(source_model, args, frames.fps)
        session = CloneSession(source_model, targets, tracker, args.method,
                               **mapping_kwargs(args))
        audio = frames.path if frames.path is not None and frames.has_audio else None
        try:
            sink = VideoSink.for_session(session, args.output, frames.fps, args.layout,
                                         source_size=frames.size, audio_from=audio,
                                         crf=args.crf, preset=args.preset)
        except BaseException:
            session.close()
            raise
        pipeline = ClonePipeline(session, [sink])
        total = frames.n_frames
        if args.max_frames:
            total = min(total or args.max_frames, args.max_frames)
        live = frames.n_frames is None  # a camera: Ctrl-C ends the recording, keeping it
        try:
            with Progress(total, "cloning") as bar, stop_on_interrupt(live):
                pipeline.run(frames, max_frames=args.max_frames,
                             on_frame=lambda _f, r: bar.update(note=r.status))
        except BaseException:
            sink.abort()
            session.close()
            raise
        pipeline.close()
    print(pipeline.stats.summary())
    for path in sink.paths:
        print(f"wrote {path}")
    return 0
