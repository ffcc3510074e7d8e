"""The closest point of a triangle to a point (docs/theory/many_cells.md §2): the membrane–membrane
contact's narrow phase (solver/contact/) and the walls' face checks against balls (solver/walls/checks.py).

The triangle's Voronoi regions are tested in turn (the three vertices, the three edges, the
interior; Ericson, *Real-Time Collision Detection*, 2005, §5.1.5), so exactly one region, and one
closest point, is returned.  Degenerate triangles (a repeated vertex, collinear vertices) fall back
to the nearest of their three edges, each a segment that may itself have zero length.

Region codes: 0, 1, 2 the vertices a, b, c; 3 the edge ab, 4 the edge bc, 5 the edge ca;
6 the interior.
"""
from __future__ import annotations

import numpy as np
from numba import njit

VERTEX_A, VERTEX_B, VERTEX_C, EDGE_AB, EDGE_BC, EDGE_CA, FACE = range(7)


@njit(cache=True, inline="always")
def _segment(px, py, pz, ax, ay, az, bx, by, bz):
    """t in [0, 1] of the closest point a + t (b − a) of a segment to p (0 for a zero-length segment)."""
    ex, ey, ez = bx - ax, by - ay, bz - az
    ee = ex * ex + ey * ey + ez * ez
    if ee <= 0.0:
        return 0.0
    t = ((px - ax) * ex + (py - ay) * ey + (pz - az) * ez) / ee
    if t < 0.0:
        return 0.0
    if t > 1.0:
        return 1.0
    return t


@njit(cache=True)
def closest_point(p, a, b, c, w):
    """Barycentric weights ``w`` (3,) (written) of the point of triangle abc closest to ``p`` (each a
    (3,) array); returns (squared distance, region code)."""
    px, py, pz = p[0], p[1], p[2]
    ax, ay, az = a[0], a[1], a[2]
    abx, aby, abz = b[0] - ax, b[1] - ay, b[2] - az
    acx, acy, acz = c[0] - ax, c[1] - ay, c[2] - az
    # twice the squared area: a triangle too thin for the region tests is handled edge by edge
    nx = aby * acz - abz * acy
    ny = abz * acx - abx * acz
    nz = abx * acy - aby * acx
    nn = nx * nx + ny * ny + nz * nz
    scale = (abx * abx + aby * aby + abz * abz) * (acx * acx + acy * acy + acz * acz)
    region = -1
    if nn > 1e-24 * scale and scale > 0.0:
        apx, apy, apz = px - ax, py - ay, pz - az
        d1 = abx * apx + aby * apy + abz * apz
        d2 = acx * apx + acy * apy + acz * apz
        if d1 <= 0.0 and d2 <= 0.0:
            w[0], w[1], w[2] = 1.0, 0.0, 0.0
            region = VERTEX_A
        else:
            bpx, bpy, bpz = px - b[0], py - b[1], pz - b[2]
            d3 = abx * bpx + aby * bpy + abz * bpz
            d4 = acx * bpx + acy * bpy + acz * bpz
            if d3 >= 0.0 and d4 <= d3:
                w[0], w[1], w[2] = 0.0, 1.0, 0.0
                region = VERTEX_B
            else:
                vc = d1 * d4 - d3 * d2
                if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
                    v = d1 / (d1 - d3)
                    w[0], w[1], w[2] = 1.0 - v, v, 0.0
                    region = EDGE_AB
                else:
                    cpx, cpy, cpz = px - c[0], py - c[1], pz - c[2]
                    d5 = abx * cpx + aby * cpy + abz * cpz
                    d6 = acx * cpx + acy * cpy + acz * cpz
                    if d6 >= 0.0 and d5 <= d6:
                        w[0], w[1], w[2] = 0.0, 0.0, 1.0
                        region = VERTEX_C
                    else:
                        vb = d5 * d2 - d1 * d6
                        if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
                            t = d2 / (d2 - d6)
                            w[0], w[1], w[2] = 1.0 - t, 0.0, t
                            region = EDGE_CA
                        else:
                            va = d3 * d6 - d5 * d4
                            if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
                                t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
                                w[0], w[1], w[2] = 0.0, 1.0 - t, t
                                region = EDGE_BC
                            else:
                                s = 1.0 / (va + vb + vc)
                                v = vb * s
                                t = vc * s
                                w[0], w[1], w[2] = 1.0 - v - t, v, t
                                region = FACE
    if region < 0:
        # degenerate: the nearest point of the three edges (segments)
        best = np.inf
        for e in range(3):
            if e == 0:
                u, q = a, b
            elif e == 1:
                u, q = b, c
            else:
                u, q = c, a
            t = _segment(px, py, pz, u[0], u[1], u[2], q[0], q[1], q[2])
            qx = u[0] + t * (q[0] - u[0]) - px
            qy = u[1] + t * (q[1] - u[1]) - py
            qz = u[2] + t * (q[2] - u[2]) - pz
            dd = qx * qx + qy * qy + qz * qz
            if dd < best:
                best = dd
                if e == 0:
                    w[0], w[1], w[2] = 1.0 - t, t, 0.0
                elif e == 1:
                    w[0], w[1], w[2] = 0.0, 1.0 - t, t
                else:
                    w[0], w[1], w[2] = t, 0.0, 1.0 - t
                region = EDGE_AB + e
        return best, region
    qx = w[0] * a[0] + w[1] * b[0] + w[2] * c[0] - px
    qy = w[0] * a[1] + w[1] * b[1] + w[2] * c[1] - py
    qz = w[0] * a[2] + w[1] * b[2] + w[2] * c[2] - pz
    return qx * qx + qy * qy + qz * qz, region


@njit(cache=True)
def closest_points(P, A, B, C, W, d2, region):
    """:func:`closest_point` for n rows: P, A, B, C (n, 3) → W (n, 3), d2 (n,), region (n,) (written)."""
    for i in range(P.shape[0]):
        d2[i], region[i] = closest_point(P[i], A[i], B[i], C[i], W[i])


def point_triangle(P, A, B, C):
    """(weights (n, 3), squared distances (n,), region codes (n,)) for rows of points and triangles."""
    P, A, B, C = (np.ascontiguousarray(np.atleast_2d(x), dtype=np.float64) for x in (P, A, B, C))
    n = P.shape[0]
    W = np.empty((n, 3))
    d2 = np.empty(n)
    region = np.empty(n, dtype=np.int64)
    closest_points(P, A, B, C, W, d2, region)
    return W, d2, region
