"""``aamclone clone``: clone a source video's expressions onto one or more targets."""

from __future__ import annotations

import argparse
import contextlib

from .._progress import Progress
from .._threads import hold_threads, single_threaded_libraries
from .._timing import process_started
from ..errors import AamcloneError
from ..video import open_frames
from ._common import (
    add_mapping_options,
    add_source_and_targets,
    add_tracking_options,
    clone_settings,
    load_or_build,
    load_targets,
    make_tracker,
    stop_on_interrupt,
)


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
    p.add_argument("--threads", type=int,
                   help="hold BLAS, OpenCV, numba, the rendering, decoding and encoding to this "
                   "many threads (1: all on one; default: decoding, each file's encoding and "
                   "the rendering, a thread per core, run beside the tracking)")
    add_tracking_options(p)
    p.set_defaults(run=run)

def run(args: argparse.Namespace) -> int:
    from ..session import ClonePipeline, CloneSession, TrackingProcess, VideoSink

    settings = clone_settings(args)
    workers = None
    if args.threads is not None:
        if args.threads < 1:
            raise AamcloneError(f"--threads must be at least 1, got {args.threads}")
        workers = hold_threads(args.threads)
    # The tracking process forked first: it loads dlib's files (0.6 s) while the models load
    # and the targets are prepared here (issue 34; with the detector's cached copy and
    # scipy.spatial imported later, the first frame came 1.9 -> 1.5 s after the start).
    early = TrackingProcess.early() if workers != 0 else None
    with contextlib.ExitStack() as stack:
        setup = contextlib.nullcontext()
        if early is not None:
            stack.callback(early.close)  # (the session's once attached; closing it twice is safe)
            # BLAS's and OpenCV's second threads would wait for the core the child loads on
            # (the tracker's set-up took 0.3 s instead of 0.02). (Models built from video
            # here, which takes longer than the child's loading, keep their threads.)
            setup = single_threaded_libraries()
        source_model = load_or_build(args.source_model, args.source, option="--source-model")
        targets = load_targets(args.target, source_model)
        frames = stack.enter_context(open_frames(args.source))
        with setup:
            tracker = make_tracker(source_model, args, frames.fps)
            session = CloneSession(source_model, targets, tracker, settings,
                                   workers=workers, track_process=early)
        audio = frames.path if frames.path is not None and frames.has_audio else None
        try:
            sink = VideoSink.for_session(session, args.output, frames.fps, args.layout,
                                         source_size=frames.size, audio_from=audio,
                                         crf=args.crf, preset=args.preset,
                                         threaded=args.threads != 1)
        except BaseException:
            session.close()
            raise
        pipeline = ClonePipeline(session, [sink], decode_ahead=args.threads != 1)
        total = frames.n_frames
        if args.max_frames:
            total = min(total or args.max_frames, args.max_frames)
        live = frames.n_frames is None  # a camera: Ctrl-C ends the recording, keeping it
        try:
            with Progress(total, "cloning") as bar, stop_on_interrupt(live):
                pipeline.run(frames, max_frames=args.max_frames,
                             on_frame=lambda _f, r: bar.update(note=r.status))
        except BaseException:
            session.close()  # first: its rendering threads may be writing to the sink
            sink.abort()
            raise
        pipeline.close()
    print(pipeline.stats.summary(started=process_started()))
    for path in sink.paths:
        print(f"wrote {path}")
    return 0
