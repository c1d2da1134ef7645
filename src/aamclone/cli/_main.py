"""``aamclone``: argument parsing, dispatch, and one-line errors for expected failures."""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence

from .. import __version__
from ..errors import AamcloneError

# Each command lives in the module ``_<name>`` with ``add_parser(subparsers)`` and a ``run``.
# Only the module of the command being run is imported (the others pull in numba and dlib, about
# a second), so ``aamclone --help`` and ``--version`` answer at once.
_COMMANDS = {
    "build": "build a person's AAM from their video or photos",
    "show": "draw a model's base shape, base appearance and first modes at ±3σ",
    "track": "track a face through a video with its AAM",
    "clone": "clone a source video's expressions onto target faces",
    "compare": "a Figure-4 sheet: source frames and, per target, the three methods",
    "evaluate": "expression fidelity, identity and image quality of clones",
    "reenact": "self-reenactment: a clip's second half cloned onto a model of its first half",
    "live": "clone a webcam live in a browser page, as MJPEG streams or a virtual camera",
    "batch": "clone many videos onto many targets from a job file, on Dask",
}


def _parser(argv: Sequence[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="aamclone",
        description="Real-time expression cloning with Active Appearance Models.",
    )
    parser.add_argument("--version", action="version", version=f"aamclone {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    chosen = next((a for a in argv if not a.startswith("-")), None)
    import importlib

    for name, help_text in _COMMANDS.items():
        if name == chosen:
            importlib.import_module(f"._{name}", __package__).add_parser(sub)
        else:
            sub.add_parser(name, help=help_text)
    return parser


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    sys.stderr.write(f"aamclone: warning: {message}\n")


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status (0 ok, 1 expected failure, 130 interrupted)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = _parser(argv).parse_args(argv)
    warnings.showwarning = _show_warning
    try:
        return int(args.run(args) or 0)
    except AamcloneError as exc:
        sys.stderr.write(f"aamclone: error: {exc}\n")
        return 1
    except KeyboardInterrupt:
        sys.stderr.write("aamclone: interrupted\n")
        return 130


if __name__ == "__main__":
    sys.exit(main())
