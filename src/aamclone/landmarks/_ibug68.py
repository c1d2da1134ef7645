"""The iBUG 68-point scheme: regions, a reference shape and a fixed triangulation.

Index layout (0-based; "right"/"left" are the *subject's*, so the right eye appears on the image's
left):

======================  =========
jaw                     0-16
right brow / left brow  17-21 / 22-26
nose                    27-35 (bridge 27-30, base 31-35)
right eye / left eye    36-41 / 42-47 (each from the outer corner, upper lid first)
outer lips              48-59
inner lips              60-67
======================  =========

Triangle orientation: every triangle ``(i, j, k)`` is counter-clockwise *as displayed* (x right,
y down), i.e. ``(xj - xi) * (yk - yi) - (xk - xi) * (yj - yi) < 0``: negative areas by
:func:`aamclone.warp.triangle_areas`, whose Delaunay meshes run the other way (the warp does not
care: :class:`~aamclone.warp.ReferenceFrame` orients its triangles its own way).
"""

from __future__ import annotations

import functools
import json
from importlib import resources

import numpy as np
from numba import njit

from ..warp import triangle_areas

__all__ = [
    "IBUG68_CONSTRAINT_POLYGONS",
    "IBUG68_INNER_REGIONS",
    "IBUG68_OUTLINE",
    "IBUG68_REGIONS",
    "eye_centres",
    "eye_opening",
    "face_axes",
    "ibug68_reference",
    "interocular_distance",
    "is_ibug68",
    "mouth_opening",
    "polygon_area",
    "triangulation_problems",
]


def _r(a: int, b: int) -> np.ndarray:
    idx = np.arange(a, b + 1, dtype=np.intp)
    idx.flags.writeable = False
    return idx


#: Region name -> landmark indices (read-only arrays).
IBUG68_REGIONS: dict[str, np.ndarray] = {
    "jaw": _r(0, 16),
    "right_brow": _r(17, 21),
    "left_brow": _r(22, 26),
    "nose": _r(27, 35),
    "right_eye": _r(36, 41),
    "left_eye": _r(42, 47),
    "outer_lips": _r(48, 59),
    "inner_lips": _r(60, 67),
}

#: The boundary of the triangulated face: the jaw, then the brows from the left (subject's) end.
#: Counter-clockwise as displayed.
IBUG68_OUTLINE: np.ndarray = np.concatenate([_r(0, 16), _r(17, 26)[::-1]])
IBUG68_OUTLINE.flags.writeable = False

#: Closed contours whose edges every triangulation must contain (no triangle crosses them);
#: the eyes and the inner mouth are triangulated inside their own contour.
IBUG68_CONSTRAINT_POLYGONS: dict[str, np.ndarray] = {
    "right_eye": IBUG68_REGIONS["right_eye"],
    "left_eye": IBUG68_REGIONS["left_eye"],
    "outer_lips": IBUG68_REGIONS["outer_lips"],
    "inner_lips": IBUG68_REGIONS["inner_lips"],
}

#: Constraint polygons whose interiors are regions of their own (tiled by their own vertices).
IBUG68_INNER_REGIONS: tuple[str, ...] = ("right_eye", "left_eye", "inner_lips")


def eye_centres(points: np.ndarray) -> np.ndarray:
    """Centres of the right and left eye (means of their 6 points).

    Parameters
    ----------
    points
        ``(68, 2)`` iBUG landmarks, or a stack ``(..., 68, 2)``.

    Returns
    -------
    numpy.ndarray
        ``(..., 2, 2)``: ``[right_eye_xy, left_eye_xy]``.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.shape[-2:] != (68, 2):
        raise ValueError(f"expected (..., 68, 2) points, got {points.shape}")
    # Points 36-41 and 42-47 as two groups of six, averaged in one pass (called per frame).
    return points[..., 36:48, :].reshape(points.shape[:-2] + (2, 6, 2)).mean(axis=-2)


def is_ibug68(points) -> bool:
    """Whether ``points`` are of the iBUG 68 scheme: a point count, or an array of points
    ``(68, 2)`` (the one place that tells the scheme by its size; other schemes get no
    region tables, lids or mouth of their own)."""
    if isinstance(points, int | np.integer):
        return int(points) == 68
    return np.shape(points) == (68, 2)


def interocular_distance(points: np.ndarray) -> np.ndarray | float:
    """Distance between the eye centres (means of each eye's 6 points), in the points' units.

    Parameters
    ----------
    points
        ``(68, 2)`` iBUG landmarks, or a stack ``(..., 68, 2)``.

    Returns
    -------
    float or numpy.ndarray
        A float for one shape, else an array of shape ``(...)``.
    """
    centres = eye_centres(points)
    d = np.linalg.norm(centres[..., 1, :] - centres[..., 0, :], axis=-1)
    return float(d) if d.ndim == 0 else d


#: Inner-lip landmark pairs (upper, lower) whose gaps are the mouth's opening.
IBUG68_INNER_LIP_PAIRS = ((61, 67), (62, 66), (63, 65))
_UPPER_INNER_LIPS = np.array([a for a, _ in IBUG68_INNER_LIP_PAIRS])
_LOWER_INNER_LIPS = np.array([b for _, b in IBUG68_INNER_LIP_PAIRS])
#: Each eye (right eye, on the image's left, first): (corner on the image's left, the other
#: corner, its (upper, lower) lid point pairs).
IBUG68_EYE_LIDS = ((36, 39, ((37, 41), (38, 40))), (42, 45, ((43, 47), (44, 46))))


def mouth_width(points: np.ndarray) -> float:
    """The distance between the mouth's outer corners (points 48 and 54) over the IOD (NaN
    where the IOD is not positive); ``points`` (68, 2) iBUG landmarks, scale-free."""
    return mouth_opening_and_width(points)[1]


def mouth_opening(points: np.ndarray) -> float:
    """The inner-lip gap (mean of the three vertical inner-lip distances) over the IOD.

    ``points`` (68, 2) iBUG landmarks; scale-free (any position, size and in-plane rotation).
    """
    return mouth_opening_and_width(points)[0]


def mouth_opening_and_width(points: np.ndarray) -> tuple[float, float]:
    """:func:`mouth_opening` and :func:`mouth_width` of ``points`` (68, 2) at once (NaN where
    the IOD is not positive). Compiled: they run per frame and target (a mapped mouth's shape,
    :class:`~aamclone.clone.MouthAspect`), where as numpy expressions the two took 0.33 ms."""
    p = np.ascontiguousarray(points, dtype=np.float64)
    if p.shape != (68, 2):
        raise ValueError(f"expected (68, 2) points, got {p.shape}")
    return _opening_and_width(p, _UPPER_INNER_LIPS, _LOWER_INNER_LIPS)


@njit(cache=True, nogil=True)
def _opening_and_width(p, upper, lower):
    ex = ey = fx = fy = 0.0
    for i in range(6):
        ex += p[36 + i, 0]
        ey += p[36 + i, 1]
        fx += p[42 + i, 0]
        fy += p[42 + i, 1]
    iod = np.hypot((fx - ex) / 6.0, (fy - ey) / 6.0)
    if not iod > 0:
        return np.nan, np.nan
    gap = 0.0
    for k in range(upper.shape[0]):
        a, b = upper[k], lower[k]
        gap += np.hypot(p[a, 0] - p[b, 0], p[a, 1] - p[b, 1])
    width = np.hypot(p[54, 0] - p[48, 0], p[54, 1] - p[48, 1])
    return gap / upper.shape[0] / iod, width / iod


def face_axes(points: np.ndarray) -> np.ndarray:
    """The face's own directions ``(2, 2)``: across it (from the right eye's centre to the
    left's, a unit vector) and down it (perpendicular: y down for an upright face), for
    ``points`` (68, 2) iBUG landmarks (a tilted head's too)."""
    across = np.diff(eye_centres(points), axis=0)[0]
    across /= max(float(np.linalg.norm(across)), 1e-9)
    return np.array([across, [-across[1], across[0]]])


#: IBUG68_EYE_LIDS as index arrays: per eye its corners (2, 2) and its lid pairs (2, 2, 2).
_EYE_CORNERS = np.array([(outer, inner) for outer, inner, _ in IBUG68_EYE_LIDS])
_EYE_LID_PAIRS = np.array([lids for _, _, lids in IBUG68_EYE_LIDS])


def eye_openings(points: np.ndarray) -> np.ndarray:
    """Each eye's lid gap over its width, ``(2,)`` (right eye, points 36-41, first)."""
    p = np.ascontiguousarray(points, dtype=np.float64)
    if p.shape != (68, 2):
        raise ValueError(f"expected (68, 2) points, got {p.shape}")
    out = np.empty(2)
    # (Compiled: it runs several times a frame and target; 30 us a call as a numpy loop.)
    _eye_openings(p, _EYE_CORNERS, _EYE_LID_PAIRS, out)
    return out


@njit(cache=True, nogil=True)
def _eye_openings(p, corners, pairs, out):
    for e in range(corners.shape[0]):
        a, b = corners[e, 0], corners[e, 1]
        width = np.hypot(p[a, 0] - p[b, 0], p[a, 1] - p[b, 1])
        gap = 0.0
        for k in range(pairs.shape[1]):
            a, b = pairs[e, k, 0], pairs[e, k, 1]
            gap += np.hypot(p[a, 0] - p[b, 0], p[a, 1] - p[b, 1])
        gap /= pairs.shape[1]
        out[e] = gap / width if width > 0 else np.nan


def eye_opening(points: np.ndarray) -> float:
    """Eyelid gap over eye width, the mean of both eyes (about 0.3 open, under 0.1 closed)."""
    return float(np.mean(eye_openings(points)))


def polygon_area(points: np.ndarray, polygon: np.ndarray) -> float:
    """Signed area of the polygon through ``points[polygon]`` (positive if CCW as displayed)."""
    q = np.asarray(points, dtype=np.float64)[np.asarray(polygon)]
    x, y = q[:, 0], q[:, 1]
    return float(-0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _edges(triangles: np.ndarray) -> np.ndarray:
    t = np.asarray(triangles)
    return np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])


def triangulation_problems(
    points: np.ndarray,
    triangles: np.ndarray,
    outline: np.ndarray = IBUG68_OUTLINE,
    polygons: dict[str, np.ndarray] | None = None,
    inner: tuple[str, ...] = IBUG68_INNER_REGIONS,
    allow_degenerate: np.ndarray | None = None,
    min_area: float | None = None,
) -> list[str]:
    """Check that ``triangles`` tile the ``outline`` polygon of ``points`` exactly.

    Checks: indices in range, no repeated triangle; every triangle counter-clockwise as displayed
    with area > ``min_area``; the mesh is an oriented manifold (no edge used twice in the same
    direction or by more than two triangles, and the edges used once are exactly the outline's);
    the triangle areas sum to the outline's area (so no overlaps and no holes); every edge of each
    constraint polygon is a triangle edge; each ``inner`` polygon is tiled by triangles made of its
    own vertices only (its interior is a separate region).

    Parameters
    ----------
    points
        ``(n, 2)`` shape, ``(x, y)`` with y down.
    triangles
        ``(t, 3)`` vertex indices.
    outline
        Boundary polygon indices, counter-clockwise as displayed.
    polygons
        Constraint contours by name (default :data:`IBUG68_CONSTRAINT_POLYGONS`).
    inner
        Names in ``polygons`` whose interiors are separate regions.
    allow_degenerate
        Boolean ``(t,)``: triangles allowed to have zero area (but not to be flipped), e.g. the
        inner mouth of a shape whose lips touch.
    min_area
        Smallest acceptable area; default ``1e-6 * interocular_distance**2`` for 68 points,
        else ``1e-6`` of the bounding box area.

    Returns
    -------
    list of str
        Human-readable problems; empty if the triangulation is valid.
    """
    p = np.asarray(points, dtype=np.float64)
    t = np.asarray(triangles)
    polygons = IBUG68_CONSTRAINT_POLYGONS if polygons is None else polygons
    if t.ndim != 2 or t.shape[1] != 3 or not len(t):
        return [f"triangles must be (t, 3), got {t.shape}"]
    if t.min() < 0 or t.max() >= len(p):
        return [f"triangle indices outside 0..{len(p) - 1}"]
    problems: list[str] = []
    if len({tuple(sorted(tri)) for tri in t.tolist()}) != len(t):
        problems.append("repeated triangles")
    areas = _oriented_areas(p, t, allow_degenerate, min_area, problems)
    outline = np.asarray(outline)
    undirected = _edge_counts(t, outline, problems)
    total, target = float(areas.sum()), polygon_area(p, outline)
    if not np.isclose(total, target, rtol=1e-9, atol=0.0):
        problems.append(f"triangle areas sum to {total:.9g}, the outline encloses {target:.9g}")
    _check_constraints(p, t, areas, undirected, polygons, inner, target, problems)
    return problems


def _oriented_areas(p: np.ndarray, t: np.ndarray, allow_degenerate: np.ndarray | None,
                    min_area: float | None, problems: list[str]) -> np.ndarray:
    """The areas (t,) of triangles ``t`` of points ``p``, positive counter-clockwise as
    displayed; the flipped or degenerate ones (see :func:`triangulation_problems`) are
    reported in ``problems``."""
    if min_area is None:
        scale = interocular_distance(p) ** 2 if len(p) == 68 else float(np.prod(np.ptp(p, axis=0)))
        min_area = 1e-6 * scale
    areas = -triangle_areas(p, t)  # the table runs counter-clockwise as displayed
    allowed = (np.zeros(len(t), bool) if allow_degenerate is None
               else np.asarray(allow_degenerate, dtype=bool))
    bad = np.flatnonzero(((areas <= min_area) & ~allowed) | (areas < 0))
    if len(bad):
        problems.append(f"{len(bad)} flipped or degenerate triangles, e.g. {t[bad[0]].tolist()} "
                        f"(area {areas[bad[0]]:.3g})")
    return areas


def _edge_counts(t: np.ndarray, outline: np.ndarray, problems: list[str]
                 ) -> dict[tuple[int, int], int]:
    """How many of triangles ``t`` use each (undirected) edge; an edge used twice in one
    direction or by more than two triangles, and a boundary other than ``outline``'s, are
    reported in ``problems``."""
    directed = [tuple(e) for e in _edges(t).tolist()]
    if len(set(directed)) != len(directed):
        problems.append("an edge is used twice in the same direction (overlap or inconsistent "
                        "orientation)")
    undirected: dict[tuple[int, int], int] = {}
    for a, b in directed:
        key = (min(a, b), max(a, b))
        undirected[key] = undirected.get(key, 0) + 1
    if any(n > 2 for n in undirected.values()):
        problems.append("an edge is shared by more than two triangles")
    boundary = {e for e, n in undirected.items() if n == 1}
    outline_edges = _polygon_edges(outline)
    if boundary != outline_edges:
        problems.append(f"mesh boundary differs from the outline (extra "
                        f"{sorted(boundary - outline_edges)[:3]}, missing "
                        f"{sorted(outline_edges - boundary)[:3]})")
    return undirected


def _check_constraints(p: np.ndarray, t: np.ndarray, areas: np.ndarray,
                       undirected: dict[tuple[int, int], int], polygons: dict[str, np.ndarray],
                       inner: tuple[str, ...], outline_area: float, problems: list[str]) -> None:
    """Report in ``problems`` each constraint polygon whose edges are not all triangle edges
    (``undirected``), and each ``inner`` one not tiled by triangles of its own vertices."""
    for name, poly in polygons.items():
        poly = np.asarray(poly)
        missing = sorted(_polygon_edges(poly) - set(undirected))
        if missing:
            problems.append(f"{name}: contour edges {missing[:3]} are not triangle edges")
        if name in inner:
            own = np.all(np.isin(t, poly), axis=1)
            # iBUG contours run either way round; compare unsigned areas.
            got, want = float(areas[own].sum()), abs(polygon_area(p, poly))
            if not np.isclose(got, want, rtol=1e-9, atol=1e-12 * abs(outline_area)):
                problems.append(f"{name}: its own triangles cover {got:.6g}, the contour "
                                f"encloses {want:.6g}")


def _polygon_edges(poly: np.ndarray) -> set[tuple[int, int]]:
    poly = np.asarray(poly).tolist()
    return {(min(a, b), max(a, b)) for a, b in zip(poly, poly[1:] + poly[:1], strict=True)}


def _validate(doc: dict) -> dict:
    points = np.asarray(doc["points"], dtype=np.float64)
    triangles = np.asarray(doc["triangles"], dtype=np.int32)
    if points.shape != (68, 2) or not np.all(np.isfinite(points)):
        raise ValueError(f"ibug68.json: points must be finite (68, 2), got {points.shape}")
    regions = {k: np.asarray(v, dtype=np.intp) for k, v in doc["regions"].items()}
    for name, idx in IBUG68_REGIONS.items():
        if name not in regions or not np.array_equal(regions[name], idx):
            raise ValueError(f"ibug68.json: region {name!r} differs from the iBUG layout")
    problems = triangulation_problems(points, triangles)
    if problems:
        raise ValueError("ibug68.json: bad triangulation: " + "; ".join(problems))
    if not np.isclose(interocular_distance(points), 1.0, atol=1e-6) or not np.allclose(
        points.mean(axis=0), 0.0, atol=1e-6
    ):
        raise ValueError("ibug68.json: the shape must be centred with inter-ocular distance 1")
    return {"points": points, "triangles": triangles, "regions": regions, "doc": doc}


@functools.cache
def _load() -> dict:
    text = resources.files("aamclone").joinpath("data", "ibug68.json").read_text("utf-8")
    return _validate(json.loads(text))


def ibug68_reference() -> dict:
    """The canonical 68-point shape, its triangulation and regions (validated on load).

    Returns
    -------
    dict
        ``points``: ``(68, 2)`` float64 mean frontal shape, centred at 0 with inter-ocular
        distance 1 (x right, y down), mouth slightly open; ``triangles``: ``(t, 3)`` int32,
        counter-clockwise as displayed; ``regions``: name -> index array (as
        :data:`IBUG68_REGIONS`); ``outline``: boundary polygon indices; ``notes`` and
        ``provenance``: how it was made (``scripts/make_ibug68.py``). Fresh copies each call.
    """
    ref = _load()
    doc = ref["doc"]
    return {
        "points": ref["points"].copy(),
        "triangles": ref["triangles"].copy(),
        "regions": {k: v.copy() for k, v in ref["regions"].items()},
        "outline": np.asarray(doc.get("outline", IBUG68_OUTLINE), dtype=np.intp),
        "notes": doc.get("notes", ""),
        "provenance": doc.get("provenance", {}),
    }
