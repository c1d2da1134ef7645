"""``aamclone``: argument parsing, dispatch, and one-line errors for expected failures."""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence

from .. import __version__
from ..errors import AamcloneError

# Sub-commands register themselves here: name -> module with add_parser(subparsers) and run(args).
_COMMANDS = ("build", "show", "track", "clone", "compare", "evaluate")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="aamclone",
        description="Real-time expression cloning with Active Appearance Models.",
    )
    parser.add_argument("--version", action="version", version=f"aamclone {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    import importlib

    for name in _COMMANDS:
        try:
            module = importlib.import_module(f"._{name}", __package__)
        except ModuleNotFoundError as exc:
            if exc.name and exc.name.endswith(f"_{name}"):
                continue  # command not built into this version
            raise
        module.add_parser(sub)
    return parser


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    sys.stderr.write(f"aamclone: warning: {message}\n")


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status (0 ok, 1 expected failure, 130 interrupted)."""
    args = _parser().parse_args(argv)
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
