"""The job file of ``aamclone batch``, and the records that tell which of its outputs are done.

A job file is a CSV with a header and one row per (source, target) pair. Rows that share a source
make one :class:`Job`: the source is tracked once and cloned onto all its targets.
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from .. import __version__
from .._atomic import atomic_output, remove_partial
from ..errors import JobFileError
from ..session import CloneSettings

#: The settings (:class:`~aamclone.session.CloneSettings`, by their names) that a row may set
#: for itself; the batch's options give the others.
ROW_SETTINGS = ("method", "gain", "head_motion")
#: Columns a job file may have; ``source`` and ``target`` are required.
COLUMNS = ("source", "target", *ROW_SETTINGS, "output", "source_model")
#: Columns read and ignored: ``failed.csv`` adds ``reason``, so it can be run again as it is.
IGNORED_COLUMNS = ("reason",)


@dataclass(frozen=True)
class JobRow:
    """One output of a job file: ``source`` cloned onto ``target`` into ``output``.

    Paths are absolute (relative ones in the file are taken from the file's folder; a relative
    ``output`` from the output folder). The :data:`ROW_SETTINGS` (``method``, ``gain``,
    ``head_motion``) are None where the row does not set them (the batch's options then apply).
    """

    line: int
    source: Path
    target: Path
    output: Path
    method: str | None = None
    gain: float | None = None
    head_motion: float | None = None
    source_model: Path | None = None

    def settings(self) -> dict:
        """The settings this row sets for itself, by name (those not None)."""
        return {name: getattr(self, name) for name in ROW_SETTINGS
                if getattr(self, name) is not None}

    def as_csv(self) -> dict[str, str]:
        """The row as a job file's columns (absolute paths, unset values empty)."""
        def text(v) -> str:
            return "" if v is None else f"{v:g}" if isinstance(v, float) else str(v)

        return {c: text(getattr(self, c)) for c in COLUMNS}


@dataclass
class Job:
    """The rows of one source: one task, which tracks the source once."""

    source: Path
    source_model: Path | None
    rows: list[JobRow] = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.source.name


def _stem(path: Path) -> str:
    return path.stem if path.suffix else path.name


def _row_settings(cell: dict[str, str], where: str) -> dict:
    """The :data:`ROW_SETTINGS` of a row's cells, checked as the settings check them (the
    empty ones left out)."""
    given = {name: cell[name] for name in ROW_SETTINGS if cell.get(name)}
    try:
        checked = CloneSettings().replace(**given)
    except ValueError as exc:
        raise JobFileError(f"{where}: {exc}") from None
    return {name: getattr(checked, name) for name in given}


def read_jobs(path: str | os.PathLike, out_dir: str | os.PathLike) -> list[Job]:
    """Read a job file into jobs, one per source in the order of first appearance.

    Raises
    ------
    JobFileError
        The file cannot be read, lacks a ``source`` or ``target`` column, has an unknown
        column, an empty or invalid cell, two rows with one output, or no rows. The message
        names the file and line.
    """
    path, out_dir = Path(path), Path(out_dir).absolute()
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            lines = list(csv.reader(f))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise JobFileError(f"{path}: cannot read the job file ({exc})") from None
    if not lines or not any(c.strip() for c in lines[0]):
        raise JobFileError(f"{path}: empty; a job file starts with a header line such as "
                           "'source,target'")
    header = [c.strip().lower() for c in lines[0]]
    unknown = [c for c in header if c not in COLUMNS + IGNORED_COLUMNS]
    if unknown:
        raise JobFileError(f"{path}: unknown column(s) {', '.join(map(repr, unknown))}; the "
                           f"columns are {', '.join(COLUMNS)}")
    for needed in ("source", "target"):
        if needed not in header:
            raise JobFileError(f"{path}: no {needed!r} column in the header "
                               f"({','.join(header)})")
    base = path.absolute().parent
    jobs: dict[tuple[Path, Path | None], Job] = {}
    outputs: dict[Path, int] = {}
    for number, cells in enumerate(lines[1:], start=2):
        if not any(c.strip() for c in cells):
            continue  # blank lines
        where = f"{path}:{number}"
        if len(cells) > len(header):
            raise JobFileError(f"{where}: {len(cells)} cells for {len(header)} columns")
        cell = dict(zip(header, [c.strip() for c in cells], strict=False))
        for needed in ("source", "target"):
            if not cell.get(needed):
                raise JobFileError(f"{where}: empty {needed}")
        settings = _row_settings(cell, where)
        source = base / cell["source"]
        target = base / cell["target"]
        source_model = base / cell["source_model"] if cell.get("source_model") else None
        output = Path(cell.get("output") or f"{_stem(source)}_{_stem(target)}.mp4")
        output = out_dir / (output if output.suffix else output.with_suffix(".mp4"))
        if output in outputs:
            raise JobFileError(f"{where}: output {output} is also line {outputs[output]}'s; "
                               "give one of them an 'output' of its own")
        outputs[output] = number
        row = JobRow(number, source, target, output, source_model=source_model, **settings)
        key = (source, source_model)
        other = next((k for k in jobs if k[0] == source and k != key), None)
        if other is not None:
            raise JobFileError(f"{where}: source {source} has another source_model on line "
                               f"{jobs[other].rows[0].line}")
        jobs.setdefault(key, Job(source, source_model)).rows.append(row)
    if not jobs:
        raise JobFileError(f"{path}: no jobs (only a header)")
    return list(jobs.values())


# -- records ---------------------------------------------------------------------------------

def input_stamp(path: Path | None) -> dict | None:
    """What identifies an input's content cheaply: its size and modification time (for a
    folder, a digest of its files' names, sizes and times). None if it does not exist."""
    if path is None:
        return None
    try:
        st = path.stat()
    except OSError:
        return None
    stamp = {"path": str(path), "size": st.st_size, "mtime_ns": st.st_mtime_ns}
    if path.is_dir():
        digest = hashlib.sha1()
        for p in sorted(path.iterdir()):
            if p.is_file():
                s = p.stat()
                digest.update(f"{p.name}\0{s.st_size}\0{s.st_mtime_ns}\n".encode())
        stamp = {"path": str(path), "files": digest.hexdigest()}
    return stamp


def row_inputs(row: JobRow) -> dict:
    return {"source": input_stamp(row.source), "target": input_stamp(row.target),
            "source_model": input_stamp(row.source_model)}


def record_path(output: Path) -> Path:
    """The record written beside ``output`` once it is complete (``name.mp4.json``)."""
    return output.with_name(output.name + ".json")


def is_done(row: JobRow, settings: dict) -> bool:
    """Whether ``row``'s output exists with a record of the same inputs and settings (a record
    of an earlier version, its clone's settings as ``method`` and ``mapping``, is read too)."""
    try:
        record = json.loads(record_path(row.output).read_text())
    except (OSError, ValueError):
        return False
    return (row.output.is_file() and isinstance(record, dict)
            and record.get("inputs") == row_inputs(row)
            and _recorded_settings(record.get("settings")) == settings)


def _recorded_settings(recorded) -> dict | None:
    """A record's settings, the clone's as :meth:`CloneSettings.as_dict` writes them: records
    written before :class:`~aamclone.session.CloneSettings` have ``method`` and ``mapping``
    (the other settings by the same names, ``k`` the clamp) instead of ``clone``. None when
    they cannot be read."""
    if not isinstance(recorded, dict) or "mapping" not in recorded:
        return recorded
    recorded = dict(recorded)
    old = {"method": recorded.pop("method", None) or CloneSettings().method,
           **(recorded.pop("mapping") or {})}
    try:
        clone = CloneSettings.from_dict(old)
    except (TypeError, ValueError):
        return None
    return {"clone": json.loads(json.dumps(clone.as_dict())), **recorded}


def write_record(row: JobRow, settings: dict, figures: dict) -> None:
    """Record, atomically, what made ``row``'s output (after the output itself is in place)."""
    doc = {"aamclone": __version__, "written": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
           "output": str(row.output), "inputs": row_inputs(row), "settings": settings,
           **figures}
    with atomic_output(record_path(row.output)) as tmp:
        tmp.write_text(json.dumps(doc, indent=1) + "\n")


def clear_partial(row: JobRow) -> None:
    """Remove what an interrupted attempt (a killed worker) left of ``row``'s files."""
    remove_partial(row.output)
    remove_partial(record_path(row.output))
