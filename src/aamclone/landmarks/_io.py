"""Landmark files: iBUG ``.pts``, AAM-API ``.asf``, Psychomorph ``.tem``, menpo ``.ljson``.

Every reader returns points in the package convention: an ``(n, 2)`` float64 array of ``(x, y)``
pixels, x right, y down, ``(0, 0)`` at the *centre* of the top-left pixel. The per-format origin
conversions (applied on read, undone on write):

``.pts``    iBUG counts pixels from 1 (the centre of the top-left pixel is ``(1, 1)``): subtract 1.
``.asf``    x, y relative to the image width and height, measured from the top-left pixel *corner*:
            ``x = x_rel * width - 0.5`` (likewise y).
``.tem``    pixels measured from the top-left pixel *corner*: subtract 0.5.
``.ljson``  menpo stores ``[y, x]`` with pixel centres on integers (as here): swap, no shift.
"""

from __future__ import annotations

import glob
import json
import math
import os
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..errors import LandmarkFileError, MediaError

__all__ = [
    "LANDMARK_SUFFIXES",
    "find_landmark_file",
    "read_landmarks",
    "write_landmarks",
]

#: Suffixes understood by :func:`read_landmarks`, in the order :func:`find_landmark_file` prefers.
LANDMARK_SUFFIXES: tuple[str, ...] = (".pts", ".ljson", ".tem", ".asf")

_IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".ppm", ".pgm", ".tif", ".tiff")
_NUMBER = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


def _fail(path: Path, problem: str) -> LandmarkFileError:
    return LandmarkFileError(f"landmark file {path}: {problem}")


def _suffix(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in LANDMARK_SUFFIXES:
        raise _fail(path, f"unknown format {path.suffix!r} (expected one of "
                          f"{', '.join(LANDMARK_SUFFIXES)})")
    return suffix


def _read_text(path: Path) -> str:
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        raise _fail(path, "no such file") from None
    except OSError as exc:
        raise _fail(path, f"cannot be read ({exc.strerror or exc})") from None
    if not text.strip():
        raise _fail(path, "file is empty")
    return text


def _float(path: Path, token: str, where: str) -> float:
    # float() alone would accept "nan" and "inf"; landmark files never legitimately hold them.
    if not _NUMBER.match(token):
        raise _fail(path, f"{where}: {token!r} is not a finite number")
    return float(token)


def _xy(
    path: Path, line: str, where: str, columns: tuple[int, int] = (0, 1)
) -> tuple[float, float]:
    tokens = line.split()
    if len(tokens) <= max(columns):
        raise _fail(path, f"{where}: expected at least {max(columns) + 1} numbers, got {line!r}")
    return _float(path, tokens[columns[0]], where), _float(path, tokens[columns[1]], where)


def _check_points(path: Path, points: np.ndarray) -> np.ndarray:
    if points.ndim != 2 or points.shape[1] != 2 or len(points) == 0:
        raise _fail(path, f"expected an (n, 2) array of points, got shape {points.shape}")
    if not np.all(np.isfinite(points)):
        raise _fail(path, "points contain NaN or infinite values")
    return points


# --- .pts -------------------------------------------------------------------------------------


def _read_pts(path: Path) -> np.ndarray:
    lines = [ln.strip() for ln in _read_text(path).splitlines()]
    n_points = None
    for ln in lines:
        if ln.lower().startswith("n_points"):
            _, _, value = ln.partition(":")
            if not value.strip().isdigit():
                raise _fail(path, f"bad n_points line {ln!r}")
            n_points = int(value)
            break
    if n_points is None:
        raise _fail(path, "no 'n_points:' header")
    try:
        start = lines.index("{")
        end = lines.index("}", start)
    except ValueError:
        raise _fail(path, "missing '{' or '}' around the points") from None
    body = [ln for ln in lines[start + 1 : end] if ln]
    if len(body) != n_points:
        raise _fail(path, f"header says {n_points} points but {len(body)} are listed")
    xy = [_xy(path, ln, f"point {i}") for i, ln in enumerate(body)]
    return np.asarray(xy, dtype=np.float64).reshape(-1, 2) - 1.0


def _write_pts(path: Path, points: np.ndarray) -> str:
    body = "\n".join(f"{x + 1.0:.8f} {y + 1.0:.8f}" for x, y in points)
    return f"version: 1\nn_points: {len(points)}\n{{\n{body}\n}}\n"


# --- .tem -------------------------------------------------------------------------------------


def _read_tem(path: Path) -> np.ndarray:
    lines = [ln for ln in (s.strip() for s in _read_text(path).splitlines()) if ln]
    if not lines[0].isdigit():
        raise _fail(path, f"first line should be the point count, got {lines[0]!r}")
    n_points = int(lines[0])
    if n_points == 0 or len(lines) < 1 + n_points:
        raise _fail(path, f"header says {n_points} points but only {len(lines) - 1} lines follow")
    xy = []
    for i in range(n_points):
        tokens = lines[1 + i].split()
        if len(tokens) != 2:
            raise _fail(path, f"point {i}: expected 'x y', got {lines[1 + i]!r} "
                              "(wrong point count?)")
        xy.append(_xy(path, lines[1 + i], f"point {i}"))
    # The line-definition section (if any) starts with a single integer, the number of lines;
    # a point-like line there means the header undercounts the points.
    rest = lines[1 + n_points :]
    if rest and not rest[0].isdigit():
        raise _fail(path, f"header says {n_points} points but line {n_points + 2} is "
                          f"{rest[0]!r}, not the line count (wrong point count?)")
    return np.asarray(xy, dtype=np.float64) - 0.5


def _write_tem(path: Path, points: np.ndarray) -> str:
    body = "\n".join(f"{x + 0.5:.8f}\t{y + 0.5:.8f}" for x, y in points)
    # No line definitions: a count of 0 lines keeps the file valid for Psychomorph/webmorph.
    return f"{len(points)}\n{body}\n0\n"


# --- .asf -------------------------------------------------------------------------------------


def _asf_sections(path: Path) -> tuple[int, list[str], str | None]:
    lines = [ln.strip() for ln in _read_text(path).splitlines()]
    data = [ln for ln in lines if ln and not ln.startswith("#")]
    if not data or not data[0].isdigit():
        raise _fail(path, "expected the number of model points before the point lines")
    n_points = int(data[0])
    if n_points == 0 or len(data) < 1 + n_points:
        raise _fail(path, f"header says {n_points} points but only {len(data) - 1} lines follow")
    host = data[1 + n_points] if len(data) > 1 + n_points else None
    if host is not None and len(host.split()) >= 7:
        raise _fail(path, f"header says {n_points} points but more point lines follow")
    return n_points, data[1 : 1 + n_points], host


def _find_host_image(path: Path, host: str | None) -> Path | None:
    names = [host] if host else []
    names += [path.stem + s for s in _IMAGE_SUFFIXES]
    names += [path.stem + s.upper() for s in _IMAGE_SUFFIXES]
    for folder in (path.parent, path.parent.parent / "images", path.parent / "images"):
        for name in names:
            candidate = folder / name
            if candidate.is_file():
                return candidate
    return None


def _asf_image_size(path: Path, host: str | None) -> tuple[int, int]:
    from ..video import image_size  # local import: video does not depend on landmarks

    image = _find_host_image(path, host)
    if image is None:
        raise _fail(path, "relative .asf coordinates need image_size=(width, height), and no "
                          "image with the same name was found beside it or in ../images")
    try:
        return image_size(image)
    except MediaError as exc:
        raise _fail(path, f"cannot get the image size: {exc}") from None


def _read_asf(path: Path, image_size: tuple[int, int] | None) -> np.ndarray:
    n_points, body, host = _asf_sections(path)
    rel = np.asarray(
        [_xy(path, ln, f"point {i}", columns=(2, 3)) for i, ln in enumerate(body)],
        dtype=np.float64,
    )
    size = _check_size(path, image_size) if image_size is not None else _asf_image_size(path, host)
    return rel * np.asarray(size, dtype=np.float64) - 0.5


def _write_asf(path: Path, points: np.ndarray, image_size: tuple[int, int]) -> str:
    rel = (points + 0.5) / np.asarray(image_size, dtype=np.float64)
    n = len(points)
    # One closed path through all points (path 0, type 0): a valid file that names no regions.
    rows = [
        f"0 \t0 \t{rx:.12f} \t{ry:.12f} \t{i} \t{(i - 1) % n} \t{(i + 1) % n}"
        "\t0.000000\t0.000000\t0.000000"
        for i, (rx, ry) in enumerate(rel)
    ]
    header = (
        "#\n# AAM Shape File - written by aamclone\n#\n\n"
        "#\n# number of model points\n#\n"
    )
    fmt = ("# format: <path#> <type> <x rel.> <y rel.> <point#> <connects from> <connects to> "
           "<user1> <user2> <user3>")
    host = f"{path.stem}.jpg"
    return (f"{header}{n}\n\n#\n# model points\n#\n{fmt}\n#\n" + "\n".join(rows)
            + f"\n\n#\n# host image\n#\n{host}\n")


def _check_size(path: Path, image_size: Sequence[int]) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in image_size)
    except (TypeError, ValueError):
        raise _fail(path, f"image_size must be (width, height), got {image_size!r}") from None
    if width <= 0 or height <= 0:
        raise _fail(path, f"image_size must be positive, got {image_size!r}")
    return width, height


# --- .ljson -----------------------------------------------------------------------------------


def _read_ljson(path: Path, group: str | None) -> np.ndarray:
    try:
        doc = json.loads(_read_text(path))
    except json.JSONDecodeError as exc:
        raise _fail(path, f"not valid JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(doc, dict):
        raise _fail(path, "top level is not a JSON object")
    if "groups" in doc:  # menpo LJSON v3: several named groups
        groups = doc["groups"]
        if not isinstance(groups, dict) or not groups:
            raise _fail(path, "'groups' is empty")
        if group is None:
            group = next(iter(groups))
        if group not in groups:
            raise _fail(path, f"no group {group!r} (has {', '.join(groups)})")
        entry = groups[group]
    else:  # LJSON v1/v2: a single set of landmarks
        entry = doc
    try:
        raw = entry["landmarks"]["points"]
    except (KeyError, TypeError):
        raise _fail(path, "no 'landmarks' / 'points' entry") from None
    if not isinstance(raw, list) or not raw:
        raise _fail(path, "'points' is empty")
    yx = []
    for i, p in enumerate(raw):
        if not isinstance(p, list) or len(p) != 2:
            raise _fail(path, f"point {i}: expected [y, x], got {p!r}")
        if any(v is None for v in p):
            raise _fail(path, f"point {i} is null (missing landmark)")
        if not all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                   for v in p):
            raise _fail(path, f"point {i}: {p!r} is not a pair of finite numbers")
        yx.append(p)
    return np.asarray(yx, dtype=np.float64)[:, ::-1].copy()


def _write_ljson(path: Path, points: np.ndarray) -> str:
    from ._ibug68 import IBUG68_REGIONS

    labels = []
    if len(points) == 68:
        labels = [{"label": name, "mask": idx.tolist()} for name, idx in IBUG68_REGIONS.items()]
    doc = {
        "groups": {
            "LJSON": {
                "labels": labels,
                "landmarks": {
                    "connectivity": [],
                    "points": [[float(y), float(x)] for x, y in points],
                },
            }
        },
        "version": 3,
    }
    return json.dumps(doc, indent=1) + "\n"


# --- public -----------------------------------------------------------------------------------


def read_landmarks(
    path: str | os.PathLike,
    image_size: tuple[int, int] | None = None,
    *,
    group: str | None = None,
) -> np.ndarray:
    """Read a landmark file, choosing the format by suffix.

    Parameters
    ----------
    path
        A ``.pts``, ``.asf``, ``.tem`` or ``.ljson`` file (see the module docstring for each
        format's origin conversion).
    image_size
        ``(width, height)`` in pixels; used only by ``.asf``, whose coordinates are relative.
        If None, the size is read from the host image named in the file, or an image with the
        same stem beside it or in a sibling ``images/`` folder (IMM layout).
    group
        ``.ljson`` only: the landmark group of a menpo v3 file; default the first.

    Returns
    -------
    numpy.ndarray
        ``(n, 2)`` float64 ``(x, y)`` pixels, ``(0, 0)`` at the centre of the top-left pixel.

    Raises
    ------
    LandmarkFileError
        The file is missing, empty, malformed (wrong count, non-numeric, NaN, null points), of an
        unknown suffix, or an ``.asf`` whose image size cannot be found. The message names the
        file and the problem.
    """
    path = Path(path)
    suffix = _suffix(path)
    if suffix == ".pts":
        points = _read_pts(path)
    elif suffix == ".tem":
        points = _read_tem(path)
    elif suffix == ".asf":
        points = _read_asf(path, image_size)
    else:
        points = _read_ljson(path, group)
    return _check_points(path, points)


def write_landmarks(
    path: str | os.PathLike,
    points: np.ndarray,
    image_size: tuple[int, int] | None = None,
) -> None:
    """Write ``points`` to a landmark file, the format chosen by suffix (atomically).

    Parameters
    ----------
    path
        Destination ``.pts``, ``.asf``, ``.tem`` or ``.ljson``.
    points
        ``(n, 2)`` ``(x, y)`` pixels in the package convention; converted to the file's origin.
    image_size
        ``(width, height)``; required for ``.asf`` (relative coordinates), ignored otherwise.

    Notes
    -----
    Values are written with 8 decimals (``.asf``: 12 decimals of the relative value), so
    ``read_landmarks(write_landmarks(p))`` reproduces ``p`` to better than 1e-6 pixels.
    """
    from .._atomic import atomic_output

    path = Path(path)
    suffix = _suffix(path)
    points = _check_points(path, np.asarray(points, dtype=np.float64))
    if suffix == ".pts":
        text = _write_pts(path, points)
    elif suffix == ".tem":
        text = _write_tem(path, points)
    elif suffix == ".asf":
        if image_size is None:
            raise _fail(path, "writing .asf needs image_size=(width, height)")
        text = _write_asf(path, points, _check_size(path, image_size))
    else:
        text = _write_ljson(path, points)
    with atomic_output(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def find_landmark_file(
    image_path: str | os.PathLike,
    landmarks_dir_or_glob: str | os.PathLike,
) -> Path | None:
    """Find the landmark file of an image by matching file stems.

    Parameters
    ----------
    image_path
        The image; only its stem is used (``01_01.jpg`` matches ``01_01.asf``).
    landmarks_dir_or_glob
        A folder holding landmark files, or a glob pattern (``"lm/**/*.pts"``, recursive).

    Returns
    -------
    pathlib.Path or None
        The matching file with a supported suffix; if several match, the first in the order
        ``.pts``, ``.ljson``, ``.tem``, ``.asf``. None if there is none.
    """
    stem = Path(image_path).stem
    where = Path(landmarks_dir_or_glob)
    if where.is_dir():
        candidates = [where / (stem + s) for s in LANDMARK_SUFFIXES]
        candidates += [where / (stem + s.upper()) for s in LANDMARK_SUFFIXES]
        found = [c for c in candidates if c.is_file()]
    else:
        found = [
            Path(p) for p in glob.glob(str(landmarks_dir_or_glob), recursive=True)
            if Path(p).stem == stem and Path(p).suffix.lower() in LANDMARK_SUFFIXES
        ]
    if not found:
        return None
    return min(found, key=lambda p: (LANDMARK_SUFFIXES.index(p.suffix.lower()), str(p)))
