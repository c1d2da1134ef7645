"""Write outputs under a temporary name and rename when complete: nothing is left half-written."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from glob import escape as glob_escape
from pathlib import Path


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it to ``path`` if the block succeeds.

    The temporary name keeps the suffix of ``path`` (encoders pick the format from it). On any
    exception the temporary file is removed and ``path`` is left untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{_partial_prefix(path)}{os.getpid()}{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def _partial_prefix(path: Path) -> str:
    return f".{path.stem}.part-"


def remove_partial(path: str | os.PathLike) -> list[Path]:
    """Remove the temporary files that writers of ``path`` killed mid-write left beside it.

    Only for a caller that knows no other process is writing ``path`` now (a batch job owns its
    outputs). Returns the files removed.
    """
    path = Path(path)
    prefix = _partial_prefix(path)
    removed = []
    if path.parent.is_dir():
        for p in path.parent.glob(f"{glob_escape(prefix)}*{glob_escape(path.suffix)}"):
            if p.name[len(prefix):len(p.name) - len(path.suffix)].isdigit():
                with contextlib.suppress(FileNotFoundError):
                    p.unlink()
                    removed.append(p)
    return removed
