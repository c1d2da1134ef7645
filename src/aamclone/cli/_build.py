"""``aamclone build``: a person's model from a video, a folder of photos, or labelled images."""

from __future__ import annotations

import argparse
from pathlib import Path

from .._progress import Progress
from ..errors import AamcloneError
from ..model import AAM, build_aam, load_aam
from ..render import contact_sheet
from ..video import write_image


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "build",
        help="build a person's AAM from their video or photos",
        description=(
            "Build a person-specific AAM. Without --landmarks, INPUT is one video (any format) "
            "or a folder of photos: faces are landmarked automatically (iBUG 68 points) and "
            "15-20 frames covering the person's range of expression are chosen. With "
            "--landmarks, INPUT is images (files or folders) whose landmark files "
            "(.pts, .asf, .tem, .ljson) are matched by file name. A single photo gives a "
            "one-shot model: its own shape and texture, with expression modes borrowed from "
            "the package's expression basis (or --basis)."
        ),
    )
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="video, image folder or images")
    p.add_argument("-o", "--output", required=True, help="model file to write (.aam)")
    p.add_argument("--landmarks", help="folder or glob of landmark files (hand-labelled path)")
    p.add_argument(
        "--frames", type=int, default=18, help="training frames to choose (default 18)"
    )
    p.add_argument(
        "--reference",
        help="share this model's reference frame (default: the package's canonical 68-point "
        "frame for 68-point data, so that models can be mapped onto each other)",
    )
    p.add_argument(
        "--own-frame",
        action="store_true",
        help="make a reference frame from this person's base shape (the model then cannot be "
        "mapped to models of other frames)",
    )
    p.add_argument("--face", type=int,
                   help="one photo with several faces: which (0 the largest, the default)")
    p.add_argument("--basis", help="one photo: an expression basis .npz instead of the "
                   "package's (scripts/make_expression_basis.py makes one)")
    p.add_argument("--grey", action="store_true", help="grey-level appearance instead of RGB")
    p.add_argument("--base", type=int, help="use training image BASE as the base (Section 5)")
    p.add_argument("--shape-variance", type=float, default=0.98, help="default 0.98")
    p.add_argument("--appearance-variance", type=float, default=0.98, help="default 0.98")
    p.add_argument("--sheet", help="contact sheet PNG (default: beside the model)")
    p.add_argument("--no-sheet", action="store_true", help="do not write a contact sheet")
    p.set_defaults(run=run)


def _frame_for(args: argparse.Namespace, n_points: int | None):
    from ..training import canonical_frame

    if args.reference and args.own_frame:
        raise AamcloneError("--reference and --own-frame exclude each other")
    if args.reference:
        return load_aam(args.reference).frame
    from ..landmarks import is_ibug68

    if args.own_frame or (n_points is not None and not is_ibug68(n_points)):
        return None
    return canonical_frame()


def run(args: argparse.Namespace) -> int:
    from ..training import save_model

    out = Path(args.output)
    kwargs = dict(
        grey=args.grey,
        base=args.base,
        shape_variance=args.shape_variance,
        appearance_variance=args.appearance_variance,
    )
    if args.landmarks:
        model, images, shapes, labels = _build_labelled(args, kwargs)
    else:
        model, images, shapes, labels = _build_auto(args, kwargs)
    model = save_model(model, out)
    sm, am = model.shape_model, model.appearance_model
    print(
        f"wrote {out}: {model.info.get('n_images')} images, {sm.n_points} points, "
        f"{sm.n_params} shape modes, {am.n_params} appearance modes, "
        f"{model.frame.n_pixels} pixels (frame {model.frame.key})"
    )
    if not args.no_sheet:
        sheet = Path(args.sheet) if args.sheet else out.with_name(out.stem + "_frames.png")
        write_image(sheet, contact_sheet(images, shapes, model.frame.triangles, labels))
        print(f"wrote {sheet}")
    return 0


def _build_labelled(args, kwargs) -> tuple[AAM, list, list, list[str]]:
    from ..training import load_labelled

    images, shapes, paths = load_labelled(args.inputs, args.landmarks)
    n = len(shapes[0])
    frame = _frame_for(args, n)
    triangles = None
    from ..landmarks import ibug68_reference, is_ibug68

    scheme = "ibug68" if is_ibug68(n) else f"custom{n}"
    if frame is None and is_ibug68(n):
        triangles = ibug68_reference()["triangles"]
    model = build_aam(
        images,
        shapes,
        frame=frame,
        triangles=triangles,
        scheme=scheme,
        info={"source": [str(p) for p in paths], "landmarks": str(args.landmarks)},
        **kwargs,
    )
    return model, images, shapes, [p.name for p in paths]


def _build_auto(args, kwargs) -> tuple[AAM, list, list, list[str]]:
    from ..training import build_from_media

    if len(args.inputs) != 1:
        raise AamcloneError(
            "give one video or one folder of photos (or --landmarks for labelled images)"
        )
    source = args.inputs[0]
    frame = _frame_for(args, None)
    from ..training import is_photo, one_shot_from_file

    if is_photo(source):
        if frame is None:
            raise AamcloneError("a one-shot model lives on the shared frame: drop --own-frame")
        model = one_shot_from_file(source, face=args.face, basis=args.basis, frame=frame)
        print(f"one-shot model of {source}: {model.shape_model.n_params} expression modes "
              f"borrowed from {model.info['expression_basis']}")
        return model, [model.portrait[0]], [model.portrait[1]], [Path(source).name]
    with Progress(None, f"landmarking {Path(source).name}") as bar:
        model, selection, images = build_from_media(
            source,
            n_frames=args.frames,
            frame=frame,
            own_frame=args.own_frame,
            on_frame=bar.step,
            **kwargs,
        )
    skipped = ", ".join(f"{v} {k}" for k, v in selection.rejected.items() if v)
    print(
        f"{selection.n_seen} frames landmarked, {len(selection.chosen)} chosen"
        + (f" (skipped: {skipped})" if skipped else "")
    )
    shapes = [s.points for s in selection.stats]
    return model, images, shapes, [f"frame {i}" for i in selection.chosen]
