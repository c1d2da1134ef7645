"""Compiled kernels of the piecewise affine warp (numba, cached on disk, GIL released).

Convention: points are ``(n, 2)`` float arrays of ``(x, y)`` pixels, ``(0, 0)`` at the centre of
the top-left pixel; images are indexed ``[y, x]`` (or ``[y, x, c]``).

Sampling itself is done by ``cv2.remap`` (SIMD bilinear interpolation, faster than a compiled
per-pixel loop here); these kernels compute where to sample.

Rasterisation uses edge functions with a fill rule that gives every pixel centre lying on an edge
shared by two triangles to exactly one of them: the edge function of a shared edge is always
evaluated with its lower-numbered vertex first, so both triangles compute bit-identical values of
opposite sign, and a tie (exactly zero) goes to the triangle that contains the pixel centre
moved by an infinitesimal step (1, epsilon) (symbolic perturbation, consistent at shared
vertices too). No cracks, no seams drawn twice.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_EPS = 1e-6


@njit(cache=True, nogil=True, inline="always")
def _edge(points, i, j, px, py):
    # Canonical edge function of the directed edge (i -> j) at (px, py), evaluated with the lower
    # vertex first so that the two triangles sharing the edge get exactly opposite values.
    if i < j:
        ax, ay, bx, by = points[i, 0], points[i, 1], points[j, 0], points[j, 1]
        return (bx - ax) * (py - ay) - (by - ay) * (px - ax)
    ax, ay, bx, by = points[j, 0], points[j, 1], points[i, 0], points[i, 1]
    return -((bx - ax) * (py - ay) - (by - ay) * (px - ax))


@njit(cache=True, nogil=True, inline="always")
def _owns_tie(points, i, j, sign):
    # A pixel centre exactly on edge (i, j) belongs to the triangle that contains the point moved
    # by an infinitesimal (1, epsilon): decided by the sign of the edge function's gradient along
    # that direction. The gradient is computed canonically (lower vertex first), so the two
    # triangles sharing an edge decide oppositely, and at a vertex shared by a fan of triangles
    # exactly one of them owns the pixel.
    if i < j:
        a, b, s = i, j, 1.0
    else:
        a, b, s = j, i, -1.0
    g = -(points[b, 1] - points[a, 1])
    if g == 0.0:
        g = points[b, 0] - points[a, 0]
    return sign * s * g > 0.0


@njit(cache=True, nogil=True, inline="always")
def _inside(points, i, j, sign, x, y):
    v = _edge(points, i, j, x, y) * sign
    if v > 0.0:
        return True
    if v < 0.0:
        return False
    return _owns_tie(points, i, j, sign)


@njit(cache=True, nogil=True)
def scan_triangles(points, triangles, x_lo, y_lo, tri_index):
    """Write into ``tri_index`` (H, W) the triangle covering each pixel centre (-1 stays -1).

    ``tri_index[r, c]`` is pixel ``(x_lo + c, y_lo + r)`` of the full image in which ``points``
    live, so a caller can rasterise only a crop. Spans are found per row by intersecting the
    three edges' half-lines; only a pixel centre within ``_EPS`` of a span end gets the exact test.
    """
    height = tri_index.shape[0]
    width = tri_index.shape[1]
    for t in range(triangles.shape[0]):
        a = triangles[t, 0]
        b = triangles[t, 1]
        c = triangles[t, 2]
        area = _edge(points, a, b, points[c, 0], points[c, 1])
        if area == 0.0:
            continue
        sign = 1.0 if area > 0.0 else -1.0
        ymin = min(points[a, 1], points[b, 1], points[c, 1])
        ymax = max(points[a, 1], points[b, 1], points[c, 1])
        y0 = max(int(np.ceil(ymin)), y_lo)
        y1 = min(int(np.floor(ymax)), y_lo + height - 1)
        xmin_t = max(int(np.floor(min(points[a, 0], points[b, 0], points[c, 0]))), x_lo)
        xmax_t = min(int(np.ceil(max(points[a, 0], points[b, 0], points[c, 0]))), x_lo + width - 1)
        for y in range(y0, y1 + 1):
            lo = -1e30
            hi = 1e30
            for k in range(3):
                if k == 0:
                    i, j = b, c
                elif k == 1:
                    i, j = c, a
                else:
                    i, j = a, b
                # sign * e(x) = sign * (dx * (y - ay) - dy * (x - ax)): linear in x.
                ax, ay = points[i, 0], points[i, 1]
                dx, dy = points[j, 0] - ax, points[j, 1] - ay
                slope = -sign * dy
                offset = sign * (dx * (y - ay) + dy * ax)
                if slope > 0.0:
                    lo = max(lo, -offset / slope)
                elif slope < 0.0:
                    hi = min(hi, -offset / slope)
                elif offset < 0.0 or (offset == 0.0 and not _owns_tie(points, i, j, sign)):
                    lo = 1e30  # the row lies outside this edge (or on it, not owned)
            if lo > hi + 1.0:
                continue
            # Pixels farther than _EPS from both span ends are certainly inside (or outside);
            # only a pixel centre within _EPS of an end gets the exact, tie-breaking edge test.
            xs = max(int(np.ceil(lo - _EPS)), xmin_t)
            if xs - lo < _EPS and not _covers(points, a, b, c, sign, xs, y):
                xs += 1
            xe = min(int(np.floor(hi + _EPS)), xmax_t)
            if hi - xe < _EPS and xe >= xs and not _covers(points, a, b, c, sign, xe, y):
                xe -= 1
            r = y - y_lo
            for x in range(xs, xe + 1):
                tri_index[r, x - x_lo] = t


@njit(cache=True, nogil=True, inline="always")
def _covers(points, a, b, c, sign, x, y):
    return (
        _inside(points, b, c, sign, x, y)
        and _inside(points, c, a, sign, x, y)
        and _inside(points, a, b, sign, x, y)
    )


@njit(cache=True, nogil=True)
def affine_map(tri_index, affines, x_lo, y_lo, map_x, map_y):
    """For each covered pixel, the position its triangle's affine sends it to.

    ``affines`` (t, 2, 3) maps full-image pixel ``(x, y, 1)`` to the sampling position; pixels with
    ``tri_index < 0`` get -1e4, which ``cv2.remap`` with a constant border leaves blank.
    """
    for r in range(tri_index.shape[0]):
        y = r + y_lo
        for col in range(tri_index.shape[1]):
            t = tri_index[r, col]
            if t < 0:
                map_x[r, col] = -1e4
                map_y[r, col] = -1e4
            else:
                x = col + x_lo
                map_x[r, col] = affines[t, 0, 0] * x + affines[t, 0, 1] * y + affines[t, 0, 2]
                map_y[r, col] = affines[t, 1, 0] * x + affines[t, 1, 1] * y + affines[t, 1, 2]


@njit(cache=True, nogil=True)
def barycentric_map(pixel_verts, pixel_bary, points, map_x, map_y):
    """Position in the image (``points``) of each reference pixel, from its barycentric coordinates.

    ``pixel_verts`` (N, 3) are the vertices of each pixel's triangle
    (``ReferenceFrame.pixel_vertices``). Writes ``map_x[i]``, ``map_y[i]`` (float32, 1-D) for
    pixel ``i`` of the frame.
    """
    for i in range(pixel_verts.shape[0]):
        a = pixel_verts[i, 0]
        b = pixel_verts[i, 1]
        c = pixel_verts[i, 2]
        wa = pixel_bary[i, 0]
        wb = pixel_bary[i, 1]
        wc = pixel_bary[i, 2]
        map_x[i] = wa * points[a, 0] + wb * points[b, 0] + wc * points[c, 0]
        map_y[i] = wa * points[a, 1] + wb * points[b, 1] + wc * points[c, 1]


@njit(cache=True, nogil=True)
def copy_covered(patch, tri_index, out, coverage, clip):
    """Copy ``patch`` (H, W, C) float32 into ``out`` where ``tri_index >= 0``; mark ``coverage``.

    With ``clip`` (uint8 output) values are rounded and clipped to 0..255.
    """
    for r in range(tri_index.shape[0]):
        for col in range(tri_index.shape[1]):
            if tri_index[r, col] < 0:
                continue
            for ch in range(out.shape[2]):
                v = patch[r, col, ch]
                if clip:
                    v = min(max(v + 0.5, 0.0), 255.0)
                out[r, col, ch] = v
            coverage[r, col] = 255


@njit(cache=True, nogil=True)
def triangle_affines_into(src, dst, triangles, out):
    """Per-triangle affine maps ``out`` (t, 2, 3) taking ``src`` triangles onto ``dst`` ones.

    Closed form (degenerate triangles: zeros), for the per-frame paths, where numpy's batched
    solve costs more than the warp itself.
    """
    for t in range(triangles.shape[0]):
        a, b, c = triangles[t, 0], triangles[t, 1], triangles[t, 2]
        e1x, e1y = src[b, 0] - src[a, 0], src[b, 1] - src[a, 1]
        e2x, e2y = src[c, 0] - src[a, 0], src[c, 1] - src[a, 1]
        det = e1x * e2y - e2x * e1y
        if abs(det) < 1e-12:
            out[t] = 0.0
            continue
        # inverse of [[e1x, e2x], [e1y, e2y]]
        i00, i01, i10, i11 = e2y / det, -e2x / det, -e1y / det, e1x / det
        f1x, f1y = dst[b, 0] - dst[a, 0], dst[b, 1] - dst[a, 1]
        f2x, f2y = dst[c, 0] - dst[a, 0], dst[c, 1] - dst[a, 1]
        l00 = f1x * i00 + f2x * i10
        l01 = f1x * i01 + f2x * i11
        l10 = f1y * i00 + f2y * i10
        l11 = f1y * i01 + f2y * i11
        out[t, 0, 0], out[t, 0, 1] = l00, l01
        out[t, 1, 0], out[t, 1, 1] = l10, l11
        out[t, 0, 2] = dst[a, 0] - l00 * src[a, 0] - l01 * src[a, 1]
        out[t, 1, 2] = dst[a, 1] - l10 * src[a, 0] - l11 * src[a, 1]


@njit(cache=True, nogil=True)
def through_mesh(queries, dst, src, triangles, out):
    """Where the piecewise affine warp from the mesh at ``dst`` to the mesh at ``src`` (both
    (n, 2), triangles ``triangles`` (t, 3)) takes each of ``queries`` (m, 2): into ``out``
    (m, 2), by its barycentric coordinates in the triangle of ``dst`` that holds it (the
    least outside, extrapolated, for a point outside the mesh)."""
    for q in range(queries.shape[0]):
        x, y = queries[q, 0], queries[q, 1]
        best, bw0, bw1, bw2 = -1, 0.0, 0.0, 0.0
        best_min = -np.inf
        for t in range(triangles.shape[0]):
            a, b, c = triangles[t, 0], triangles[t, 1], triangles[t, 2]
            x0, y0 = dst[a, 0], dst[a, 1]
            d = (dst[b, 0] - x0) * (dst[c, 1] - y0) - (dst[c, 0] - x0) * (dst[b, 1] - y0)
            if abs(d) < _EPS:
                continue
            w1 = ((x - x0) * (dst[c, 1] - y0) - (dst[c, 0] - x0) * (y - y0)) / d
            w2 = ((dst[b, 0] - x0) * (y - y0) - (x - x0) * (dst[b, 1] - y0)) / d
            w0 = 1.0 - w1 - w2
            low = min(w0, w1, w2)
            if low > best_min:
                best_min, best, bw0, bw1, bw2 = low, t, w0, w1, w2
                if low >= 0.0:
                    break
        if best < 0:
            out[q, 0], out[q, 1] = x, y
            continue
        a, b, c = triangles[best, 0], triangles[best, 1], triangles[best, 2]
        out[q, 0] = bw0 * src[a, 0] + bw1 * src[b, 0] + bw2 * src[c, 0]
        out[q, 1] = bw0 * src[a, 1] + bw1 * src[b, 1] + bw2 * src[c, 1]
