"""``aamclone compare``: a Figure-4-like sheet of the three mapping methods on chosen frames.

The source is tracked once through the video (one :class:`~aamclone.fit.Tracker`, frame after
frame); the chosen frames' tracking results are then replayed into one
:class:`~aamclone.session.CloneSession` per method, so every tile is exactly what ``aamclone
clone`` renders for that frame.

Layout (``render.grid`` of equal tiles, each with a caption bar): a header row -- the source's
name, then per target its real portrait, its model's reconstruction of that portrait (the
rendering with no cloning: the baseline of blur and seams) and a few facts about the model --
and one row per source frame: the source's face, then per target ``(A) substitute``, ``(B)
map`` and ``(C) map-residual``, each a crop around the target's face of the composited frame.
"""

from __future__ import annotations

import argparse
import contextlib
import math
from pathlib import Path

import cv2
import numpy as np

from ..errors import AamcloneError, MediaError, NoFaceError
from ..evaluate import pick_expression_frames
from ..fit import LOST, ReplayTracker
from ..video import open_frames, read_frames, write_image
from ._common import (
    add_mapping_options,
    add_source_and_targets,
    add_tracking_options,
    chosen_methods,
    load_or_build,
    load_targets,
    make_sessions,
    make_tracker,
)

#: Paper labels of the methods (Figure 4 A, B, C).
METHOD_LABELS = {"substitute": "(A) substitute", "map": "(B) map, Eq. 3",
                 "map-residual": "(C) map-residual, Eq. 4"}
_SHORT_LABELS = {"substitute": "(A) substitute", "map": "(B) map",
                 "map-residual": "(C) map-residual"}

# Weights of the expression features (clone.FEATURES order) when picking varied frames: the
# mouth is what differs most between the methods; eyes and brows count half.

_CAPTION_H = 22
_TITLE_H = 30
_TEXT = (30, 30, 30)
# Caption backgrounds: the source, then alternating per target block.
_SOURCE_TINT = (235, 235, 235)
_TARGET_TINTS = ((214, 230, 250), (250, 226, 206), (218, 242, 218), (240, 220, 244))


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "compare",
        help="a Figure-4-like sheet: source frames and, per target, the three methods",
        description=(
            "Track SOURCE, choose a few frames (by default frames with the most different "
            "expressions) and render each onto every target with the three methods of "
            "Theobald et al. 2007, Figure 4: (A) substitution, (B) the mapping of Eq. 3 and "
            "(C) the mapping with residuals, Eq. 4. Writes one PNG: a column of source frames "
            "and, per target, one column per method, each a crop around the target's face of "
            "the composited frame."
        ),
    )
    add_source_and_targets(p, "source video or folder of frames", "PNG (or JPEG) to write")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--frames", type=frame_list, metavar="I,J,...",
                       help="source frame indices to show (counted from 0)")
    which.add_argument("--n-frames", type=int, default=4,
                       help="how many frames to choose automatically, by the most different "
                       "expressions among the tracked frames (default 4)")
    p.add_argument("--max-frames", type=int,
                   help="choose among the first MAX_FRAMES frames only (default: all)")
    p.add_argument("--tile", type=int, default=200, help="tile size in pixels (default 200)")
    add_mapping_options(p, all_methods="show only this method", head_motion=0.0,
                        head_motion_note=" here, so that the columns compare expression only",
                        both_renderers=True)
    add_tracking_options(p)
    p.set_defaults(run=run)


# -- option helpers shared with ``evaluate`` ---------------------------------------------------


def frame_list(text: str) -> list[int]:
    """``"10,80,150"`` -> ``[10, 80, 150]`` (for argparse)."""
    try:
        values = [int(v) for v in text.replace(" ", "").split(",") if v]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected frame numbers like 10,80,150, got {text!r}") from None
    if not values or min(values) < 0:
        raise argparse.ArgumentTypeError(f"expected frame numbers >= 0, got {text!r}")
    return values




def chosen_renderers(args: argparse.Namespace) -> list[str]:
    from ..render import RENDERERS

    return list(RENDERERS) if args.renderer == "both" else [args.renderer]




# -- choosing frames ---------------------------------------------------------------------------
def track_source(path: str, tracker, last: int | None) -> tuple[dict, int, float]:
    """Track frames ``0 .. last`` (all when None); ``{index: TrackResult}``, frames seen, fps."""
    from .._progress import Progress

    results = {}
    with open_frames(path) as frames:
        fps = frames.fps
        total = frames.n_frames if last is None else last + 1
        if frames.n_frames:
            total = min(total, frames.n_frames)
        with Progress(total, "tracking the source") as bar:
            for frame in frames:
                if last is not None and frame.index > last:
                    break
                results[frame.index] = tracker.track(frame.image, frame.time_s)
                bar.update(note=results[frame.index].status)
    return results, len(results), fps


# -- drawing -----------------------------------------------------------------------------------
def face_box(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre and half-size of a square crop around 68 landmarks (brows to below the chin)."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    size = float((hi - lo).max())
    centre = (lo + hi) / 2 + (0.0, 0.04 * size)  # a little low: an opening mouth drops the chin
    return centre, 0.78 * size


def crop(image: np.ndarray, centre: np.ndarray, half: float, size: int) -> np.ndarray:
    """The square ``centre ± half`` of ``image``, ``size`` pixels.

    The square is moved inside the image where it fits (a face near the frame's edge is then
    off-centre), and padded with grey where it does not.
    """
    if image.ndim == 2:
        image = np.repeat(image[:, :, None], 3, axis=2)
    h, w = image.shape[:2]
    side = max(int(math.ceil(2 * half)), 1)
    x0, y0 = int(math.floor(centre[0] - half)), int(math.floor(centre[1] - half))
    if side <= w:
        x0 = min(max(x0, 0), w - side)
    if side <= h:
        y0 = min(max(y0, 0), h - side)
    pad = max(0, -x0, -y0, x0 + side - w, y0 + side - h)
    if pad:
        image = cv2.copyMakeBorder(image, pad, pad, pad, pad, cv2.BORDER_CONSTANT,
                                   value=(128, 128, 128))
    part = image[y0 + pad : y0 + pad + side, x0 + pad : x0 + pad + side]
    interp = cv2.INTER_AREA if side > size else cv2.INTER_LINEAR
    return cv2.resize(np.ascontiguousarray(part), (size, size), interpolation=interp)


def _fit_text(texts: str | list[str], width: int, scale: float) -> tuple[str, float]:
    """The first of ``texts`` that fits ``width`` pixels at ``scale``; else the last one, in a
    smaller font (down to 0.35), cut short if it still does not fit."""
    font = cv2.FONT_HERSHEY_SIMPLEX
    texts = [texts] if isinstance(texts, str) else list(texts)
    for text in texts:
        if cv2.getTextSize(text, font, scale, 1)[0][0] <= width:
            return text, scale
    text = texts[-1]
    while scale > 0.35 and cv2.getTextSize(text, font, scale, 1)[0][0] > width:
        scale -= 0.05
    while len(text) > 1 and cv2.getTextSize(text, font, scale, 1)[0][0] > width:
        text = text[:-2] + "~"
    return text, scale


def method_caption(name: str, method: str, level: int, renderer: str | None = None) -> str:
    """A method tile's caption: 0 long, 1 short, 2 shortest (the tint tells the target)."""
    # (The paper's renderer in capitals; any other by its name.)
    r = "" if renderer is None else (" AAM" if renderer == "aam" else f" {renderer}")
    return (f"{name} {METHOD_LABELS[method]}{r}", f"{name} {_SHORT_LABELS[method]}{r}",
            f"{_SHORT_LABELS[method]}{r}")[level]


def caption(tile: np.ndarray, text: str | list[str], tint=(255, 255, 255)) -> np.ndarray:
    """``tile`` with a caption bar above it: the first of ``text`` (a list: longest first) that
    fits."""
    bar = np.empty((_CAPTION_H, tile.shape[1], 3), np.uint8)
    bar[:] = tint
    text, scale = _fit_text(text, tile.shape[1] - 8, 0.48)
    cv2.putText(bar, text, (4, 15), cv2.FONT_HERSHEY_SIMPLEX, scale, _TEXT, 1, cv2.LINE_AA)
    return np.concatenate([bar, tile], axis=0)


def text_tile(lines: list, size: int, tint=(255, 255, 255)) -> np.ndarray:
    """A ``size`` x ``size`` tile with a bold first line and the others in one smaller font."""
    tile = np.empty((size, size, 3), np.uint8)
    tile[:] = tint
    font = cv2.FONT_HERSHEY_SIMPLEX
    head, scale = _fit_text(lines[0], size - 12, 0.55)  # a str or candidates, longest first
    cv2.putText(tile, head, (6, 26), font, scale, _TEXT, 2 if scale >= 0.45 else 1, cv2.LINE_AA)
    body = [_fit_text(line, size - 12, 0.45) for line in lines[1:]]
    scale = min((b[1] for b in body), default=0.45)
    step = int(round(44 * scale))
    for i, line in enumerate(lines[1:]):
        text, _ = _fit_text(line, size - 12, scale)
        cv2.putText(tile, text, (6, 26 + step + 4 + i * step), font, scale, _TEXT, 1,
                    cv2.LINE_AA)
    return tile


def title_bar(text: str, width: int) -> np.ndarray:
    bar = np.full((_TITLE_H, width, 3), 255, np.uint8)
    text, scale = _fit_text(text, width - 12, 0.6)
    cv2.putText(bar, text, (6, 21), cv2.FONT_HERSHEY_SIMPLEX, scale, _TEXT, 1, cv2.LINE_AA)
    return bar


def _model_facts(name: str, model) -> list[str]:
    info = model.info or {}
    lines = [name, f"{info.get('n_images', '?')} training frames",
             f"{model.shape_model.n_params} shape modes",
             f"{model.appearance_model.n_params} appearance modes"]
    if info.get("source"):
        lines.append(f"from {Path(info['source']).name}")
    return lines


# -- the command -------------------------------------------------------------------------------
def run(args: argparse.Namespace) -> int:
    with contextlib.ExitStack() as stack:
        return _run(args, stack)


def _run(args: argparse.Namespace, stack: contextlib.ExitStack) -> int:
    if args.tile < 64:
        raise AamcloneError(f"--tile must be at least 64 pixels, got {args.tile}")
    if args.n_frames is not None and args.n_frames < 1:
        raise AamcloneError(f"--n-frames must be at least 1, got {args.n_frames}")
    src = Path(args.source)
    if not src.exists():
        raise MediaError(f"{src}: no such file or folder (compare needs a video or a folder)")
    methods = chosen_methods(args)
    source_model = load_or_build(args.source_model, args.source)
    targets = load_targets(args.target, source_model)
    with open_frames(args.source) as frames:
        fps0 = frames.fps
    tracker = make_tracker(source_model, args, fps0)
    replay = ReplayTracker(tracker)
    # Sessions first: mismatched models fail before the (long) tracking pass.
    renderers = chosen_renderers(args)
    sessions = make_sessions(source_model, targets, replay, methods, args, stack, renderers)
    columns = list(sessions)  # (method, renderer)
    tag = len(renderers) > 1

    results, seen, fps, picks = _source_frames(args, src, tracker)
    # The head-motion reference is the first tracked frame (as in ``clone``).
    first = min(i for i, r in results.items() if r.status != LOST)
    images = {f.index: f.image for f in read_frames(args.source, sorted({first, *picks}))}

    tile = args.tile
    names = [n for n, _ in targets]
    boxes = [face_box(t.scene.points) for t in next(iter(sessions.values())).targets]
    tints = [_TARGET_TINTS[k % len(_TARGET_TINTS)] for k in range(len(targets))]

    header = _header_row(src, seen, source_model, targets, sessions, boxes, tints, tile,
                         len(columns))
    rows = [header]

    # One caption style for all method tiles: the longest that fits every one of them.
    level = next((lv for lv in range(2) if all(
        _fit_text(method_caption(n, m, lv, r if tag else None), tile - 8, 0.48)[1] == 0.48
        for n in names for m, r in columns)), 2)
    if args.head_motion and args.head_motion > 0 and first not in picks:
        replay.result = results[first]
        for session in sessions.values():
            session.process(images[first], first / fps)
    for i in picks:
        res = results[i]
        c, half = face_box(res.points)
        row = [caption(crop(images[i], c, half, tile),
                       [f"frame {i} ({i / fps:.2f} s)", f"frame {i}"], _SOURCE_TINT)]
        outputs = {}
        replay.result = res
        for m, session in sessions.items():
            outputs[m] = [crop(o, *boxes[k], tile)
                          for k, o in enumerate(session.process(images[i], i / fps).outputs)]
        for k, name in enumerate(names):
            for m, r in columns:
                row.append(caption(outputs[m, r][k],
                                   method_caption(name, m, level, r if tag else None), tints[k]))
        rows.append(row)

    from ..render import grid

    sheet = grid(rows)
    title = (f"{src.name} cloned onto {', '.join(names)}: "
             + ", ".join(METHOD_LABELS[m] for m in methods)
             + (" (each: real-texture renderer, then the paper's AAM rendering)" if tag else ""))
    sheet = np.concatenate([title_bar(title, sheet.shape[1]), sheet], axis=0)
    out = Path(args.output)
    write_image(out, sheet)
    print(f"frames {', '.join(map(str, picks))} of {seen}; {len(names)} target(s) x "
          f"{len(methods)} method(s)" + (f" x {len(renderers)} renderers" if tag else ""))
    print(f"wrote {out} ({sheet.shape[1]}x{sheet.shape[0]})")
    return 0


def _source_frames(args: argparse.Namespace, src: Path, tracker):
    """Track the source; the frames the sheet shows (``--frames``, or the most different
    expressions): ``(results by frame, frames seen, fps, picks)``."""
    from ..evaluate import face_features

    if args.frames:
        wanted = sorted(set(args.frames))
        results, seen, fps = track_source(args.source, tracker, wanted[-1])
        missing = [i for i in wanted if i not in results]
        if missing:
            raise MediaError(f"{src}: has {seen} frames; no frame {', '.join(map(str, missing))}")
        lost = [i for i in wanted if results[i].status == LOST]
        if lost:
            raise NoFaceError(f"{src}: no face found in frame {', '.join(map(str, lost))}")
        picks = wanted
    else:
        last = None if not args.max_frames else args.max_frames - 1
        results, seen, fps = track_source(args.source, tracker, last)
        ok = {i: r for i, r in results.items() if r.status != LOST}
        good = {i: r for i, r in ok.items() if r.quality >= 0.5}
        pool = good if len(good) >= args.n_frames else ok
        if not pool:
            raise NoFaceError(f"{src}: no face found in any of {seen} frames")
        feats = {i: face_features(r.points) for i, r in pool.items()}
        picks = pick_expression_frames(feats, args.n_frames, min_gap=max(1, int(round(fps / 2))))
    return results, seen, fps, picks


def _header_row(src, seen, source_model, targets, sessions, boxes, tints, tile, n_columns):
    """The sheet's first row: the source's facts, then per target its real frame, its model's
    rendering of it and its facts."""
    header = [caption(text_tile([[f"source: {src.name}", src.name], f"{seen} frames tracked",
                                 f"{source_model.shape_model.n_params} shape modes",
                                 f"{source_model.appearance_model.n_params} appearance modes",
                                 "rows: source frames"], tile, _SOURCE_TINT),
                      "source", _SOURCE_TINT)]
    for k, ((name, model), (c, half)) in enumerate(zip(targets, boxes, strict=True)):
        scene = next(iter(sessions.values())).targets[k].scene
        cells = [caption(crop(scene.image, c, half, tile),
                         [f"{name}: real frame", f"{name}: real", name], tints[k])]
        if n_columns > 1:
            from ..render import TargetScene

            own = TargetScene.from_image(model, scene.image, scene.points, renderer="aam")
            cells.append(caption(crop(own.reconstruct(), c, half, tile),
                                 [f"{name}: model, no cloning", f"{name}: model fit",
                                  "model fit"], tints[k]))
        if n_columns > 2:
            cells.append(caption(text_tile(_model_facts(name, model), tile, (250, 250, 250)),
                                 f"{name}: model", tints[k]))
        while len(cells) < n_columns:
            cells.append(caption(np.full((tile, tile, 3), 250, np.uint8), "", tints[k]))
        header.extend(cells)
    return header
