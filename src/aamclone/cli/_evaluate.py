"""``aamclone evaluate``: how well clones follow the source, measured on the rendered frames.

The source is tracked once; each frame's tracking result drives one
:class:`~aamclone.session.CloneSession` per method (the frames are exactly those ``aamclone clone``
writes). Every ``--every``-th source frame and its clones go to
:func:`~aamclone.evaluate.evaluate_clone`, which runs the dlib landmarker and face embedding on the
images themselves; the target's real frames (its model's training frames when the model records
them, else its portrait) are the identity and sharpness reference.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .._atomic import atomic_output
from .._progress import Progress
from ..errors import AamcloneError, MediaError
from ..fit import ReplayTracker, TrackStatus
from ..video import open_frames
from ._common import (
    add_mapping_options,
    add_source_and_targets,
    add_tracking_options,
    chosen_methods,
    clone_settings,
    load_or_build,
    load_targets,
    make_sessions,
    make_tracker,
)

if TYPE_CHECKING:  # the evaluate package is imported when a command runs
    from ..evaluate import FaceMemo, PairEvaluation

#: Summary table columns: (heading, value of a CloneEvaluation as text).
_SUMMARY = (
    ("mouth-open r", lambda e: _num(e.features["mouth_opening"].correlation, 2)),
    ("mouth-open amp", lambda e: _num(e.features["mouth_opening"].amplitude_ratio, 2)),
    ("width r", lambda e: _num(e.features["mouth_width"].correlation, 2)),
    ("eyes r", lambda e: _num(e.features["eye_opening"].correlation, 2)),
    ("gaze r", lambda e: _num(e.features["gaze"].correlation, 2)),
    ("brows r", lambda e: _num(e.features["brow_height"].correlation, 2)),
    ("d target", lambda e: _num(e.distance_to_target, 3)),
    ("d source", lambda e: _num(e.distance_to_source, 3)),
    ("as target", lambda e: _num(100 * e.recognised_as_target, 0, "%")),
    ("sharpness", lambda e: _num(e.sharpness_ratio, 2)),
    ("no face", lambda e: f"{len(e.no_face_frames)}/{e.n_frames}"),
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "evaluate",
        help="expression fidelity, identity and image quality of a clone, from rendered frames",
        description=(
            "Clone SOURCE onto each target with each method and measure the rendered frames "
            "(every EVERY-th of the first MAX_FRAMES) with the dlib landmarker and face "
            "embedding: per expression feature (mouth opening and width, eye opening, brow "
            "height, and the gaze found between the eye landmarks) the correlation with the "
            "source over time and the amplitude ratio; "
            "identity (embedding distance to the target's real frames and to the source, "
            "share recognised as the target); sharpness relative to the target's real frames; "
            "frames where no face is found. Prints a table per target and method and a "
            "summary."
        ),
    )
    add_source_and_targets(p, "source video (or folder of frames)", None, optional=True)
    add_mapping_options(p, all_methods="evaluate this method")
    p.add_argument("--max-frames", type=int, default=150,
                   help="clone the first MAX_FRAMES frames (default 150)")
    p.add_argument("--every", type=int,
                   help="evaluate every EVERY-th frame, from frame 0 (default 5; 3 with "
                   "--matrix)")
    p.add_argument("--json", metavar="FILE", help="also write every number to this JSON file")
    g = p.add_argument_group(
        "photo ground truth (one-shot targets; instead of SOURCE and --target)")
    g.add_argument("--photo-pairs", metavar="DIR",
                   help="a set with each person neutral (DIR/neutral) and with an expression "
                   "(DIR/smiling), matched by the name before '_': each neutral photo's one-shot "
                   "model is driven by the next person's neutral-to-smile and compared with its "
                   "own real smile, beside the neutral photo as the baseline")
    g.add_argument("--people", type=int, help="the last PEOPLE of the set only (default all; "
                   "the package's expression basis was made from the London Set's first half)")
    g.add_argument("--pairs-sheet", metavar="PNG",
                   help="a sheet of 8 people: neutral photo, clone, real smile")
    g = p.add_argument_group(
        "cross-person matrix (instead of SOURCE)",
        "every source onto every target (default: every other clip of --matrix), one table "
        "row per pair; landmarks read on every evaluated frame with the detector")
    g.add_argument("--matrix", nargs="+", metavar="CLIP",
                   help="source videos (or folders of frames), each cloned onto every target")
    g.add_argument("--drivers", nargs="+", metavar="NAME",
                   help="only these clips of --matrix drive (by file stem); all are targets")
    g.add_argument("--one-shot", metavar="DIR",
                   help="every photo in DIR as a one-photo target too (the last --people; "
                   "without --target, the photos alone)")
    g.add_argument("--sheets", metavar="DIR",
                   help="write a sheet per pair: the source's most expressive frames (widest "
                   "mouth, widest eyes, brows up, looking down, turned) above the clone, full size")
    g.add_argument("--models", metavar="DIR",
                   help="keep the models built here (DIR/NAME.aam) and reuse them while newer "
                   "than what they were built from")
    p.add_argument("--no-identity", action="store_true",
                   help="skip the face embeddings (identity numbers are then missing; faster)")
    add_tracking_options(p)
    p.set_defaults(run=run)


def _num(x: float, digits: int, suffix: str = "") -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.{digits}f}{suffix}"


def summary_table(results: dict[str, dict[str, object]]) -> str:
    """One row per (target, method) of ``{target: {method: CloneEvaluation}}``."""
    wt = max([6] + [len(t) for t in results]) + 2
    wm = max([6] + [len(m) for r in results.values() for m in r]) + 2
    head = f"{'target':<{wt}}{'method':<{wm}}" + "".join(f"{h:>{len(h) + 2}}"
                                                          for h, _ in _SUMMARY)
    lines = [head, "-" * len(head)]
    for target, per_method in results.items():
        for method, ev in per_method.items():
            lines.append(f"{target:<{wt}}{method:<{wm}}"
                         + "".join(f"{f(ev):>{len(h) + 2}}" for h, f in _SUMMARY))
    return "\n".join(lines)


def _finite(obj):
    """The same structure with NaN and infinities as None (strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def run(args: argparse.Namespace) -> int:
    from ..clone import Mapping, portrait_distance
    from ..evaluate import FaceMemo, evaluate_clone, format_evaluation, target_real_frames

    if args.photo_pairs:
        return run_photo_pairs(args)
    if args.matrix:
        return run_matrix(args)
    if not args.source or not args.target:
        raise AamcloneError("give SOURCE and --target (or --photo-pairs DIR)")
    args.every = 5 if args.every is None else args.every
    if args.every < 1:
        raise AamcloneError(f"--every must be at least 1, got {args.every}")
    if args.max_frames < 1:
        raise AamcloneError(f"--max-frames must be at least 1, got {args.max_frames}")
    methods = chosen_methods(args)
    source_model = load_or_build(args.source_model, args.source)
    targets = load_targets(args.target, source_model)
    names = [n for n, _ in targets]
    src_name = Path(args.source).name

    source_frames, indices, clones, counts = _clone_all(args, source_model, targets, methods)
    if not source_frames:
        raise MediaError(f"{args.source}: no frames")
    n_seen = sum(counts.values())

    memo = FaceMemo()
    refs = [target_real_frames(m, n) for n, m in targets]
    # What the mapping's reference ("auto", the sessions' default) made of each pair.
    people = [(portrait_distance(source_model, m), Mapping.between(source_model, m).one_person)
              for _, m in targets]
    results: dict[str, dict] = {n: {} for n in names}
    with Progress(len(targets) * len(methods), "evaluating") as bar:
        for k, name in enumerate(names):
            for m in methods:
                results[name][m] = evaluate_clone(
                    source_frames, clones[m][k], refs[k][0], landmarker=memo.points,
                    embedder=memo.embedding, identity=not args.no_identity)
                bar.update()

    print(f"{src_name}: {n_seen} frames cloned ({counts['tracked']} tracked, "
          f"{counts['redetected']} redetected, {counts['lost']} lost); evaluated every "
          f"{args.every}th: {len(indices)} frames (clone frame i is video frame "
          f"{args.every} x i)")
    for k, name in enumerate(names):
        print(f"\ntarget {name}: reference = {refs[k][1]}")
        d, same = people[k]
        print(f"portraits {d:.2f} apart in dlib's embedding: {_reference_made(same)}")
        for m in methods:
            print()
            print(format_evaluation(results[name][m], title=f"{src_name} -> {name}, {m}"))
    print("\nsummary (r: correlation with the source over time; amp: amplitude ratio; "
          "d: embedding distance)")
    print(summary_table(results))

    if args.json:
        doc = {
            "source": str(args.source),
            "targets": {n: {"reference": refs[k][1], "portrait_distance": people[k][0],
                            "one_person": people[k][1]} for k, n in enumerate(names)},
            "methods": methods,
            "frames_cloned": n_seen,
            "tracking": counts,
            "every": args.every,
            "evaluated_frames": indices,
            "options": _options_doc(args),
            "results": _results_doc(results, indices),
        }
        _write_json(Path(args.json), doc)
    return 0


def _reference_made(same: float) -> str:
    """What the mapping's reference made of a pair judged one person with weight ``same``."""
    if np.isnan(same):
        return "a one-shot source: displacements measured from its own photo"
    if same == 1:
        return "one person, displacements measured from the target's whole mean"
    if same == 0:
        return "two people, displacements measured from the target's mouth and eye openings"
    return f"unsure: the two references blended, the whole mean at weight {same:.2f}"


def _results_doc(results: dict[str, dict], indices: list[int]) -> dict:
    """The evaluations ``results[target][method]`` as JSON (the clones' frames without a
    face as video frames, of the evaluated ``indices``)."""
    return {
        n: {m: {**ev.as_dict(),
                "no_face_video_frames": [indices[i] for i in ev.no_face_frames],
                "per_frame": {k: v.tolist() for k, v in ev.per_frame.items()}}
            for m, ev in per.items()}
        for n, per in results.items()
    }


def _options_doc(args: argparse.Namespace) -> dict:
    """The clone's settings for a JSON report, but the method (the report names its own)."""
    options = clone_settings(args).as_dict()
    del options["method"]
    return options


def _write_json(out: Path, doc: dict) -> None:
    """Write ``doc`` to ``out`` as strict JSON (NaN as null), atomically, and say so."""
    with atomic_output(out) as tmp:
        tmp.write_text(json.dumps(_finite(doc), indent=1, allow_nan=False) + "\n")
    print(f"wrote {out}")


def run_photo_pairs(args: argparse.Namespace) -> int:
    """``--photo-pairs``: one-shot clones against real expression photos."""
    from ..evaluate import format_photo_truth, photo_ground_truth, photo_pairs
    from ..render import grid, label_tile
    from ..video import write_image

    folder = Path(args.photo_pairs)
    if not (folder / "neutral").is_dir() or not (folder / "smiling").is_dir():
        raise AamcloneError(f"{folder}: needs neutral/ and smiling/ folders of photos")
    pairs = photo_pairs(folder)
    if args.people:
        pairs = pairs[-args.people:]
    if len(pairs) < 2:
        raise AamcloneError(f"{folder}: fewer than two people with both photos")
    method = args.method if args.method != "all" else "map-residual"
    with Progress(len(pairs), "one-shot clones") as bar:
        results, images = photo_ground_truth(
            pairs, method=method, keep_images=8 if args.pairs_sheet else 0,
            on_person=lambda k, n: bar.update())
    print(format_photo_truth(results))
    if args.pairs_sheet and images:
        import cv2

        names = ("neutral photo", "clone", "real smile")
        rows = [[label_tile(cv2.resize(im, (256, 256), interpolation=cv2.INTER_AREA),
                            f"{r.person}: {n}" if c else f"{r.person} (driver {r.driver}): {n}")
                 for c, (im, n) in enumerate(zip(row, names, strict=True))]
                for row, r in zip(images, results, strict=False)]
        out = Path(args.pairs_sheet)
        write_image(out, grid(rows))
        print(f"wrote {out}")
    if args.json:
        doc = {"pairs": str(folder), "method": method, "people": [r.to_dict() for r in results]}
        _write_json(Path(args.json), doc)
    return 0


def _clone_all(args: argparse.Namespace, source_model, targets, methods):
    """Track the source once and clone it onto every target with every method; keep every
    ``--every``-th frame: ``(source frames, their indices, clones[method][target], counts)``."""
    source_frames: list[np.ndarray] = []
    indices: list[int] = []
    clones = {m: [[] for _ in targets] for m in methods}
    counts = TrackStatus.counts()
    with contextlib.ExitStack() as stack:
        frames = stack.enter_context(open_frames(args.source))
        tracker = make_tracker(source_model, args, frames.fps)
        replay = ReplayTracker(tracker)
        sessions = make_sessions(source_model, targets, replay, methods, args, stack)
        total = min(frames.n_frames or args.max_frames, args.max_frames)
        with Progress(total, f"cloning ({len(methods)} method(s))") as bar:
            for n, frame in enumerate(frames):
                if n >= args.max_frames:
                    break
                replay.result = tracker.track(frame.image, frame.time_s)
                counts[replay.result.status] += 1
                keep = n % args.every == 0
                for m, session in sessions.items():
                    outputs = session.process(frame.image, frame.time_s).outputs
                    if keep:
                        for k, o in enumerate(outputs):
                            clones[m][k].append(o.copy())  # sessions reuse their buffers
                if keep:
                    source_frames.append(np.array(frame.image))
                    indices.append(frame.index)
                bar.update(note=replay.result.status)
    return source_frames, indices, clones, counts


def _cached_model(path: Path, models: Path | None, frame):
    """The model of ``path`` (built, or loaded from ``models`` when a copy there is newer)."""
    from ..model import load_aam
    from ..training import model_from, save_model

    if path.suffix.lower() == ".aam":
        return load_aam(path)
    name = path.stem if path.suffix else path.name
    kept = None if models is None else models / f"{name}.aam"
    if kept is not None and kept.exists() and kept.stat().st_mtime >= path.stat().st_mtime:
        model = load_aam(kept)
        if model.frame.same_as(frame):
            return model
    with Progress(None, f"building {name}") as bar:
        model = model_from(path, frame=frame, on_frame=bar.step)
    if kept is not None:
        models.mkdir(parents=True, exist_ok=True)
        model = save_model(model, kept)
    return model


def _kind(path: Path, model) -> str:
    if path.suffix.lower() == ".aam":
        return "model"
    if (model.info or {}).get("one_shot"):
        return "photo"
    return "photos" if path.is_dir() else "video"


#: Targets cloned at once from one tracking pass (each holds its scene and kept frames).
_TARGETS_AT_ONCE = 8


def run_matrix(args: argparse.Namespace) -> int:
    """``--matrix``: every source onto every target, a table row per pair."""
    from ..evaluate import FaceMemo, format_matrix
    from ..training import canonical_frame

    args.method_one = args.method if args.method != "all" else "map-residual"
    args.every = 3 if args.every is None else args.every
    if args.every < 1 or args.max_frames < 3:
        raise AamcloneError("--every must be at least 1 and --max-frames at least 3")
    drivers, specs = _matrix_clips(args)
    models_dir = Path(args.models) if args.models else None
    frame = canonical_frame()
    memo = FaceMemo()
    models = {}
    for path in dict.fromkeys([*drivers, *specs]):
        models[path] = _cached_model(path, models_dir, frame)
    sheets_dir = Path(args.sheets) if args.sheets else None
    pairs = []
    for src in drivers:
        targets = [t for t in specs if t.stem != src.stem]
        for start in range(0, len(targets), _TARGETS_AT_ONCE):
            chunk = targets[start:start + _TARGETS_AT_ONCE]
            pairs += _matrix_chunk(args, src, chunk, models, memo, sheets_dir)
            memo = FaceMemo(memo.landmarker, memo.embedder)  # the kept frames go with this chunk
    print(f"method {args.method_one}; the first {args.max_frames} frames of each source, one in "
          f"every {args.every} measured (r: correlation with the source; amp: amplitude ratio; "
          "shape: mouth opening over width at the source's 20 widest-open frames, clone over "
          "source; as target: % of frames recognised as the target; sharp: over the target's "
          "real frames; flicker: over the source video's)")
    print(format_matrix(pairs))
    if sheets_dir is not None:
        print(f"wrote {len(pairs)} sheets to {sheets_dir}")
    if args.json:
        doc = {"method": args.method_one, "max_frames": args.max_frames, "every": args.every,
               "options": _options_doc(args), "pairs": [p.as_dict() for p in pairs]}
        _write_json(Path(args.json), doc)
    return 0


def _matrix_clips(args: argparse.Namespace) -> tuple[list[Path], list[Path]]:
    """The ``--matrix`` clips that drive (``--drivers``, default all) and the targets (the
    ``--target`` specs, else the clips; and the ``--one-shot`` photos)."""
    from ..training import is_photo

    clips = [Path(c) for c in args.matrix]
    for c in clips:
        if not c.exists():
            raise MediaError(f"{c}: no such video or folder")
    drivers = clips
    if args.drivers:
        stems = {c.stem for c in clips}
        unknown = [d for d in args.drivers if d not in stems]
        if unknown:
            raise AamcloneError(f"--drivers {', '.join(unknown)}: not among the --matrix clips")
        drivers = [c for c in clips if c.stem in set(args.drivers)]
    specs = [Path(t) for t in (args.target or [])]
    if not specs and not args.one_shot:
        specs = list(clips)
    if args.one_shot:
        folder = Path(args.one_shot)
        photos = sorted(p for p in folder.iterdir() if is_photo(p)) if folder.is_dir() else []
        if not photos:
            raise AamcloneError(f"{folder}: no photos")
        specs += photos[-args.people:] if args.people else photos
    return drivers, specs


def _matrix_chunk(args: argparse.Namespace, src: Path, chunk: list[Path], models: dict,
                  memo: FaceMemo, sheets_dir: Path | None) -> list[PairEvaluation]:
    """Clone ``src`` onto the targets ``chunk`` in one tracking pass and measure each pair
    (with ``memo``'s landmarks and embeddings); their sheets go to ``sheets_dir``."""
    from ..evaluate import clone_frames, evaluate_pair, matrix_sheet, target_real_frames
    from ..video import write_image

    named = [(t.stem, models[t]) for t in chunk]
    refs = [target_real_frames(models[t], t.stem)[0] for t in chunk]
    with contextlib.ExitStack() as stack:
        frames = stack.enter_context(open_frames(src))
        tracker = ReplayTracker(make_tracker(models[src], args, frames.fps))
        session = make_sessions(models[src], named, tracker, [args.method_one],
                                args, stack)[args.method_one]
        total = min(frames.n_frames or args.max_frames, args.max_frames)
        with Progress(total, f"{src.stem} onto {len(chunk)} targets") as bar:
            cloned = clone_frames(frames, tracker, session, len(chunk),
                                  args.max_frames, args.every,
                                  on_frame=lambda status: bar.update(note=status))
    if not cloned.source:
        raise MediaError(f"{src}: no frames")
    pairs = []
    with Progress(len(chunk), f"measuring {src.stem}'s clones") as bar:
        for k, t in enumerate(chunk):
            pairs.append(evaluate_pair(src.stem, t.stem, _kind(t, models[t]), cloned,
                                       k, refs[k], memo,
                                       identity=not args.no_identity))
            bar.update()
    if sheets_dir is not None:
        sheets_dir.mkdir(parents=True, exist_ok=True)
        for name, sheet in matrix_sheet(src.stem, cloned,
                                        [(t.stem, k) for k, t in enumerate(chunk)],
                                        memo).items():
            write_image(sheets_dir / f"{src.stem}_{name}.png", sheet)
    return pairs
