"""The piecewise affine warp: image -> reference frame (sampling) and back (rendering).

Convention: points are ``(n, 2)`` float ``(x, y)`` pixels, x right, y down, ``(0, 0)`` at the centre
of the top-left pixel.
"""

from ._frame import (
    ReferenceFrame,
    delaunay_triangles,
    orient_triangles,
    triangle_affines,
    triangle_areas,
)
from ._impl import render_from_frame, warp_to_frame
from ._kernels import (
    affine_map,
    copy_covered,
    scan_triangles,
    through_mesh,
    triangle_affines_into,
)
from ._mesh import FineImage, GridWarp, LazyFineImage, rasterise, row_extents, sample_mesh

__all__ = [
    "FineImage",
    "LazyFineImage",
    "GridWarp",
    "ReferenceFrame",
    "affine_map",
    "copy_covered",
    "delaunay_triangles",
    "orient_triangles",
    "rasterise",
    "render_from_frame",
    "row_extents",
    "sample_mesh",
    "scan_triangles",
    "through_mesh",
    "triangle_affines",
    "triangle_affines_into",
    "triangle_areas",
    "warp_to_frame",
]
