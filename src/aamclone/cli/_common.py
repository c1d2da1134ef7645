"""What several commands share: their options (source, targets, mapping, tracking), loading or
building the models they name, and the sessions of ``compare`` and ``evaluate``."""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path

from .._progress import Progress
from ..clone import METHODS
from ..errors import AamcloneError, IncompatibleModelsError
from ..model import AAM, load_aam
from ..render import RENDERERS
from ..session import BACKGROUNDS, CloneSettings
from ..training import model_from
from ..warp import ReferenceFrame


def add_source_and_targets(p: argparse.ArgumentParser, source_help: str,
                           output_help: str | None, optional: bool = False) -> None:
    """SOURCE, --target (repeatable), -o (if ``output_help``) and --source-model (``optional``:
    the command checks that SOURCE and --target are given where it needs them)."""
    p.add_argument("source", help=source_help, nargs="?" if optional else None)
    p.add_argument("--target", action="append", required=not optional, metavar="T",
                   help="target .aam, video, photo folder or one photo (repeat for several)")
    if output_help:
        p.add_argument("-o", "--output", required=True, help=output_help)
    p.add_argument("--source-model", help="the source's .aam (default: build from SOURCE)")


def add_mapping_options(
    p: argparse.ArgumentParser,
    all_methods: str | None = None,
    head_motion: float | None = None,
    head_motion_note: str = "",
    both_renderers: bool = False,
) -> None:
    """The flags of the clone's settings (:class:`~aamclone.session.CloneSettings`, whose
    defaults and choices they take), shared by every command that clones;
    :func:`clone_settings` reads them.

    ``all_methods`` (a description of what the option selects) adds ``--method all``, the
    default then; ``head_motion`` is the default of ``--head-motion`` (None: the settings');
    ``both_renderers`` adds ``--renderer both``, the default then.
    """
    d = CloneSettings()
    if all_methods:
        p.add_argument("--method", choices=[*METHODS, "all"], default="all",
                       help=f"{all_methods}: substitute (Figure 4A), map (Eq. 3), map-residual "
                       "(Eq. 4) or all (default)")
    else:
        p.add_argument("--method", choices=METHODS, default=d.method,
                       help="substitute (Figure 4A), map (Eq. 3) or map-residual (Eq. 4, "
                       "default)")
    p.add_argument("--gain", type=float, default=d.gain,
                   help=f"expression gain: >1 exaggerates, <1 attenuates (default {d.gain:g})")
    p.add_argument("--mouth-gain", type=float, help="extra gain on the mouth region")
    p.add_argument("--eyes-gain", type=float, help="extra gain on the eyes")
    p.add_argument("--brows-gain", type=float, help="extra gain on the brows")
    p.add_argument("--appearance-gain", type=float, default=d.appearance_gain,
                   help="gain on appearance")
    p.add_argument("--clamp", type=float, default=d.k,
                   help=f"hold mapped parameters within ±CLAMP sd of the target (0: off; {d.k:g}); "
                        "the shape only between two people")
    p.add_argument("--ellipsoid", action="store_true",
                   help="clamp on the Mahalanobis distance instead of per parameter")
    p.add_argument("--residual-weight", type=float, default=d.residual_weight,
                   help="weight of Eq. 4's shape residuals in map-residual (0..1, default "
                   f"{d.residual_weight:g})")
    p.add_argument("--appearance-residual", type=float,
                   help="weight of the source's appearance change that the target's model "
                   "cannot express, added to it (0..1; default: 1 when source and target are "
                   "one person by their portraits, 0 for two people, for map-residual)")
    described = "; ".join(f"{name}: {what}" for name, what in RENDERERS.items())
    if both_renderers:
        p.add_argument("--renderer", choices=(*RENDERERS, "both"), default="both",
                       help=f"{described}; both (default): a column each")
    else:
        p.add_argument("--renderer", choices=tuple(RENDERERS), default=d.renderer,
                       help=f"{described} (default {d.renderer})")
    p.add_argument("--appearance-detail", type=float, default=d.appearance_detail,
                   help="texture renderer: weight of the appearance model's (low-passed) shading "
                   f"change added to the real pixels (default {d.appearance_detail:g}; 0: real "
                   "pixels only)")
    p.add_argument("--background", choices=BACKGROUNDS, default=d.background,
                   help="still: the person moves over a background that stays still (default); "
                   "warp: the whole frame is warped with the head")
    head_motion = d.head_motion if head_motion is None else head_motion
    p.add_argument("--head-motion", type=float, default=head_motion,
                   help="how much of the source's head motion the targets follow "
                   f"(1 full, 0.5 damped, 0 still; default {head_motion:g}{head_motion_note})")


def clone_settings(args: argparse.Namespace) -> CloneSettings:
    """The clone's settings from :func:`add_mapping_options`'s flags (the one place where a
    flag becomes a setting). ``--method all`` and ``--renderer both`` leave the settings'
    default, which the command replaces for each session (see :func:`make_sessions`).

    Raises
    ------
    AamcloneError
        A flag's value is out of its setting's range (the message names the setting).
    """
    regions = {k: v for k, v in (("mouth", args.mouth_gain), ("eyes", args.eyes_gain),
                                  ("brows", args.brows_gain)) if v is not None}
    d = CloneSettings()
    try:
        return CloneSettings(
            method=args.method if args.method in METHODS else d.method,
            k=args.clamp,
            ellipsoid=args.ellipsoid,
            residual_weight=args.residual_weight,
            appearance_residual=args.appearance_residual,
            gain=args.gain,
            region_gains=regions or None,
            appearance_gain=args.appearance_gain,
            head_motion=args.head_motion,
            renderer=args.renderer if args.renderer in RENDERERS else d.renderer,
            appearance_detail=args.appearance_detail,
            background=args.background,
        )
    except ValueError as exc:
        raise AamcloneError(f"{exc} (see --help)") from None


def add_tracking_options(p: argparse.ArgumentParser) -> None:
    """Options shared by every command that tracks a source."""
    p.add_argument(
        "--fitter",
        choices=["project-out", "simultaneous"],
        default="project-out",
        help="AAM fitting algorithm (default project-out)",
    )
    p.add_argument(
        "--init",
        choices=["previous", "landmarker"],
        default="landmarker",
        help="start each frame's fit from the previous fit, or from the landmarker's points "
        "in the previous box (default, more accurate on fast motion)",
    )
    p.add_argument("--redetect-every", type=int, help="search for the face every N frames")
    p.add_argument("--smooth", type=float, help="One-Euro smoothing min cut-off in Hz (off)")


def make_tracker(model, args: argparse.Namespace, fps: float):
    """The package's default tracker for ``model``, configured from the shared options."""
    from ..fit import default_tracker

    return default_tracker(model, **tracking_kwargs(args), fps=fps)


def tracking_kwargs(args: argparse.Namespace) -> dict:
    """``add_tracking_options``'s values as :func:`~aamclone.fit.default_tracker` options."""
    return dict(fitter=args.fitter, init=args.init, redetect_every=args.redetect_every,
                smoothing=args.smooth)


@contextlib.contextmanager
def stop_on_interrupt(enabled: bool):
    """With ``enabled`` (live sources), Ctrl-C ends the loop normally so the outputs are kept."""
    try:
        yield
    except KeyboardInterrupt:
        if not enabled:
            raise


def load_or_build(model_path: str | None, video: str, label: str = "source",
                  option: str = "--model"):
    """Load ``model_path``, or build the model from ``video`` when none is given.

    A camera has no frames to build from: its person's calibrated model (cached by an earlier
    calibration) is used, or a calibration runs now (prompts in the terminal) and is cached.
    """
    from ..live import cached_model_path, calibrate_camera, load_cached
    from ..model import load_aam
    from ..training import build_from_media

    if model_path:
        return load_aam(model_path)
    if str(video).isdigit() and not Path(video).exists():
        cache = cached_model_path()
        model = load_cached(cache)
        if model is not None:
            print(f"using the calibrated model {cache} (give {option} for another, or delete "
                  "it to calibrate again)")
            return model
        try:
            return calibrate_camera(int(video), cache)
        except AamcloneError as exc:
            raise AamcloneError(f"{exc}; or give {option} with the person's .aam") from None
    with Progress(None, f"building the {label} model from {Path(video).name}") as bar:
        model, _, _ = build_from_media(
            video, on_frame=bar.step
        )
    return model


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
            with Progress(None, f"building target {name}") as bar:
                model = model_from(path, frame=frame, on_frame=bar.step)
        targets.append((name, model))
    return targets


def chosen_methods(args: argparse.Namespace) -> list[str]:
    return list(METHODS) if args.method in (None, "all") else [args.method]


def make_sessions(source_model, targets, replay, methods, args, stack: contextlib.ExitStack,
                  renderers: list[str] | None = None):
    """One CloneSession per method (per ``(method, renderer)`` when ``renderers`` is given),
    all driven by ``replay``; ``stack`` closes them."""
    from ..session import CloneSession

    settings = clone_settings(args)
    if renderers is None:
        return {m: stack.enter_context(CloneSession(source_model, targets, replay,
                                                    settings.replace(method=m)))
                for m in methods}
    return {(m, r): stack.enter_context(CloneSession(source_model, targets, replay,
                                                     settings.replace(method=m, renderer=r)))
            for m in methods for r in renderers}
