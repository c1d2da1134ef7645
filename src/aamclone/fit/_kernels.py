"""Compiled O(n) and O(N) kernels of the Lucas-Kanade fitters (numba, cached on disk).

Convention: points are ``(n, 2)`` float ``(x, y)`` pixels, ``(0, 0)`` at the centre of the top-left
pixel. ``pixel_verts`` (N, 3) holds the mesh vertices of the triangle each reference pixel lies in,
``pixel_bary`` (N, 3) its barycentric weights.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def compose_vertices(points, delta, pair_vertex, pair_corner, pair_minv, pair_tri, triangles, out):
    """Push the base-mesh vertices displaced by ``-delta`` through the current warp.

    Implements the composition of Matthews & Baker (2004), Sec. 4.1: vertex ``v`` of the base mesh
    moved to ``s0_v - delta_v`` is mapped into the image by the affine warp of every triangle that
    shares ``v``, and the results are averaged.

    Parameters
    ----------
    points : (n, 2) float64
        The current warp's mesh in the image (vertex for vertex with the base mesh).
    delta : (n, 2) float64
        The incremental warp's vertex displacements in the base frame.
    pair_vertex, pair_corner, pair_tri : (P,) int
        For each (vertex, incident triangle) pair: the vertex, its corner (0..2) in the triangle,
        and the triangle.
    pair_minv : (P, 2, 3) float64
        Rows 0-1 of the inverse of the triangle's base-frame matrix ``[[x y 1]] * 3``: the linear
        map from a base-frame displacement to the change of barycentric coordinates.
    triangles : (t, 3) int32
    out : (n, 2) float64
        The new mesh, written in place.
    """
    n = points.shape[0]
    count = np.zeros(n)
    for i in range(n):
        out[i, 0] = 0.0
        out[i, 1] = 0.0
    for k in range(pair_vertex.shape[0]):
        v = pair_vertex[k]
        t = pair_tri[k]
        dx = delta[v, 0]
        dy = delta[v, 1]
        x = 0.0
        y = 0.0
        for c in range(3):
            # barycentric coordinate c of the displaced vertex in triangle t
            w = -(dx * pair_minv[k, 0, c] + dy * pair_minv[k, 1, c])
            if c == pair_corner[k]:
                w += 1.0
            vert = triangles[t, c]
            x += w * points[vert, 0]
            y += w * points[vert, 1]
        out[v, 0] += x
        out[v, 1] += y
        count[v] += 1.0
    for i in range(n):
        if count[i] > 0:
            out[i, 0] /= count[i]
            out[i, 1] /= count[i]
        else:
            out[i, 0] = points[i, 0] - delta[i, 0]
            out[i, 1] = points[i, 1] - delta[i, 1]


@njit(cache=True, inline="always")
def _similarity(src, dst, out):
    # Least-squares similarity taking src (n, 2) onto dst (n, 2), as model.fit_similarity.
    n = src.shape[0]
    msx = 0.0
    msy = 0.0
    mtx = 0.0
    mty = 0.0
    for i in range(n):
        msx += src[i, 0]
        msy += src[i, 1]
        mtx += dst[i, 0]
        mty += dst[i, 1]
    msx /= n
    msy /= n
    mtx /= n
    mty /= n
    norm = 0.0
    sa = 0.0
    sb = 0.0
    for i in range(n):
        sx = src[i, 0] - msx
        sy = src[i, 1] - msy
        tx = dst[i, 0] - mtx
        ty = dst[i, 1] - mty
        norm += sx * sx + sy * sy
        sa += sx * tx + sy * ty
        sb += sx * ty - sy * tx
    if norm > 0.0:
        a = sa / norm
        b = sb / norm
    else:  # all points coincide: no defined similarity; keep the identity rotation and scale
        a = 1.0
        b = 0.0
    out[0, 0] = a
    out[0, 1] = -b
    out[1, 0] = b
    out[1, 1] = a
    out[0, 2] = mtx - (a * msx - b * msy)
    out[1, 2] = mty - (b * msx + a * msy)


@njit(cache=True, nogil=True, inline="always")
def _instance(mean, components, p, inst):
    # inst = s0 + S p, as (n, 2) points (components rows interleave x and y).
    n = mean.shape[0]
    for i in range(n):
        inst[i, 0] = mean[i, 0]
        inst[i, 1] = mean[i, 1]
    for j in range(components.shape[0]):
        pj = p[j]
        for i in range(n):
            inst[i, 0] += pj * components[j, 2 * i]
            inst[i, 1] += pj * components[j, 2 * i + 1]


@njit(cache=True, nogil=True)
def project_points(points, mean, components, p, iterations, transform, shape):
    """Closest model shape to image ``points``: the compiled loop of ``ShapeModel.fit``.

    Alternates the similarity from ``points`` to the model instance ``s0 + S p`` and the
    projection of the aligned points onto the components (orthonormal rows, orthogonal to the
    similarity motions of ``s0``), starting from ``p``.

    Parameters
    ----------
    points : (n, 2) float64
    mean : (n, 2) float64
    components : (m, 2n) float64
    p : (m,) float64, updated in place
    iterations : int
    transform : (2, 3) float64, written: frame -> image similarity
    shape : (n, 2) float64, written: the model shape in the image, ``T(s0 + S p)``
    """
    n = points.shape[0]
    m = components.shape[0]
    inst = np.empty((n, 2))
    aligned = np.empty((n, 2))
    t = np.empty((2, 3))
    for _ in range(iterations):
        _instance(mean, components, p, inst)
        _similarity(points, inst, t)
        for i in range(n):
            x = points[i, 0]
            y = points[i, 1]
            aligned[i, 0] = t[0, 0] * x + t[0, 1] * y + t[0, 2] - mean[i, 0]
            aligned[i, 1] = t[1, 0] * x + t[1, 1] * y + t[1, 2] - mean[i, 1]
        for j in range(m):
            acc = 0.0
            for i in range(n):
                acc += (
                    components[j, 2 * i] * aligned[i, 0] + components[j, 2 * i + 1] * aligned[i, 1]
                )
            p[j] = acc
    _instance(mean, components, p, inst)
    _similarity(inst, points, transform)
    for i in range(n):
        x = inst[i, 0]
        y = inst[i, 1]
        shape[i, 0] = transform[0, 0] * x + transform[0, 1] * y + transform[0, 2]
        shape[i, 1] = transform[1, 0] * x + transform[1, 1] * y + transform[1, 2]


@njit(cache=True, nogil=True)
def gauss_newton_terms_tri(
    pixel_tri, pixel_bary, triangles, gx, gy, err, acc, vx, vy, wxx, wxy, wyy
):
    """Accumulate the Gauss-Newton terms of a piecewise affine warp without forming SD images.

    With ``J_x(pixel) = sum_k b_k Bx[v_k]`` (and likewise y) for a vertex basis ``B``, the steepest
    descent images are ``SD = gx J_x + gy J_y``, and

    ``SD^T e = Bx^T vx + By^T vy`` with ``vx[v] = sum gx e b_k`` over pixels whose corner k is v,
    ``SD^T SD = Bx^T Wxx Bx + Bx^T Wxy By + (Bx^T Wxy By)^T + By^T Wyy By`` with
    ``Wxx[v, v'] = sum gx^2 b_k b_k'`` etc.

    That is O(N) work here and O(n^2 m) after, instead of O(N m^2).

    Sums are taken per triangle first (cache friendly), then scattered to the vertices.

    Parameters
    ----------
    pixel_tri : (N,) int32
        The triangle of each reference pixel.
    pixel_bary : (N, 3) float32
    triangles : (t, 3) int32
    gx, gy, err : (N,) float32
        Template gradient and error image.
    acc : (t, 33) float64
        Work array: per triangle 3 corners x (gx e, gy e) and the 3 x 3 barycentric products
        weighted by gx^2, gx gy, gy^2.
    vx, vy : (n,) float64, written
    wxx, wxy, wyy : (n, n) float64, written
    """
    acc[:, :] = 0.0
    for i in range(pixel_tri.shape[0]):
        t = pixel_tri[i]
        a = gx[i]
        b = gy[i]
        e = err[i]
        b0 = pixel_bary[i, 0]
        b1 = pixel_bary[i, 1]
        b2 = pixel_bary[i, 2]
        ae = a * e
        be = b * e
        acc[t, 0] += ae * b0
        acc[t, 1] += ae * b1
        acc[t, 2] += ae * b2
        acc[t, 3] += be * b0
        acc[t, 4] += be * b1
        acc[t, 5] += be * b2
        p00 = b0 * b0
        p01 = b0 * b1
        p02 = b0 * b2
        p11 = b1 * b1
        p12 = b1 * b2
        p22 = b2 * b2
        aa = a * a
        ab = a * b
        bb = b * b
        acc[t, 6] += aa * p00
        acc[t, 7] += aa * p01
        acc[t, 8] += aa * p02
        acc[t, 10] += aa * p11
        acc[t, 11] += aa * p12
        acc[t, 14] += aa * p22
        acc[t, 15] += ab * p00
        acc[t, 16] += ab * p01
        acc[t, 17] += ab * p02
        acc[t, 19] += ab * p11
        acc[t, 20] += ab * p12
        acc[t, 23] += ab * p22
        acc[t, 24] += bb * p00
        acc[t, 25] += bb * p01
        acc[t, 26] += bb * p02
        acc[t, 28] += bb * p11
        acc[t, 29] += bb * p12
        acc[t, 32] += bb * p22
    vx[:] = 0.0
    vy[:] = 0.0
    wxx[:, :] = 0.0
    wxy[:, :] = 0.0
    wyy[:, :] = 0.0
    for t in range(triangles.shape[0]):
        for k in range(3):
            vk = triangles[t, k]
            vx[vk] += acc[t, k]
            vy[vk] += acc[t, 3 + k]
            for j in range(3):
                vj = triangles[t, j]
                idx = 3 * k + j if j >= k else 3 * j + k
                wxx[vk, vj] += acc[t, 6 + idx]
                wxy[vk, vj] += acc[t, 15 + idx]
                wyy[vk, vj] += acc[t, 24 + idx]


@njit(cache=True, nogil=True)
def anchored_step(dq, points, anchor, transform, w, step_h, step_b, out):
    """The anchored Gauss-Newton step (see ``LucasKanadeFitter._anchored``) into ``out`` (q,):
    ``step_h @ dq + step_b @ (w r)``, with ``r`` (n, 2) the mesh's offset from the anchor
    taken through the inverse of the pose's linear part; returns ``(w r) . r``."""
    a, b = transform[0, 0], transform[0, 1]
    c, d = transform[1, 0], transform[1, 1]
    det = a * d - b * c
    q = dq.shape[0]
    for i in range(q):
        s = 0.0
        for j in range(q):
            s += step_h[i, j] * dq[j]
        out[i] = s
    wrr = 0.0
    for k in range(points.shape[0]):
        dx = points[k, 0] - anchor[k, 0]
        dy = points[k, 1] - anchor[k, 1]
        rx = (d * dx - b * dy) / det
        ry = (a * dy - c * dx) / det
        wx, wy = w[k] * rx, w[k] * ry
        wrr += wx * rx + wy * ry
        for i in range(q):
            out[i] += step_b[i, 2 * k] * wx + step_b[i, 2 * k + 1] * wy
    return wrr
