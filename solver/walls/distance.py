"""Signed distance and its gradient for a batch of points, one numba kernel per wall type.

``signed_distance(wall, X, d, g)`` writes d (N,) [l] (> 0 on the free side) and g (N, 3) = ∇d
(unit length for the analytic walls; the exact gradient of the interpolant for a
:class:`~solver.walls.shapes.Grid`).  Shapes and conventions: solver/walls/shapes.py.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from solver.walls.shapes import BOX, CYLINDER, GRID, PLANE, PORE, SPHERE


@njit(cache=True)
def _plane(X, p, d, g):
    nx, ny, nz = p[3], p[4], p[5]
    for i in range(X.shape[0]):
        d[i] = (X[i, 0] - p[0]) * nx + (X[i, 1] - p[1]) * ny + (X[i, 2] - p[2]) * nz
        g[i, 0], g[i, 1], g[i, 2] = nx, ny, nz


@njit(cache=True)
def _cylinder(X, p, d, g):
    ax, ay, az, R, s = p[3], p[4], p[5], p[6], p[7]     # s = +1: inside (channel), −1: outside (post)
    for i in range(X.shape[0]):
        rx, ry, rz = X[i, 0] - p[0], X[i, 1] - p[1], X[i, 2] - p[2]
        t = rx * ax + ry * ay + rz * az
        rx -= t * ax
        ry -= t * ay
        rz -= t * az
        rho = math.sqrt(rx * rx + ry * ry + rz * rz)
        d[i] = s * (R - rho)
        if rho > 0.0:
            g[i, 0], g[i, 1], g[i, 2] = -s * rx / rho, -s * ry / rho, -s * rz / rho
        else:
            g[i, 0], g[i, 1], g[i, 2] = 0.0, 0.0, 0.0


@njit(cache=True)
def _sphere(X, p, d, g):
    R, s = p[3], p[4]                                     # s = +1: container, −1: obstacle
    for i in range(X.shape[0]):
        rx, ry, rz = X[i, 0] - p[0], X[i, 1] - p[1], X[i, 2] - p[2]
        r = math.sqrt(rx * rx + ry * ry + rz * rz)
        d[i] = s * (R - r)
        if r > 0.0:
            g[i, 0], g[i, 1], g[i, 2] = -s * rx / r, -s * ry / r, -s * rz / r
        else:
            g[i, 0], g[i, 1], g[i, 2] = 0.0, 0.0, 0.0


@njit(cache=True)
def _box(X, p, d, g):
    r, s = p[6], p[7]                                     # s = +1: container, −1: obstacle
    q = np.empty(3)
    sg = np.empty(3)
    for i in range(X.shape[0]):
        out2 = 0.0
        qmax = -1e300
        kmax = 0
        for k in range(3):
            u = X[i, k] - p[k]
            sg[k] = 1.0 if u >= 0.0 else -1.0
            q[k] = abs(u) - (p[3 + k] - r)
            if q[k] > 0.0:
                out2 += q[k] * q[k]
            if q[k] > qmax:
                qmax = q[k]
                kmax = k
        if out2 > 0.0:
            o = math.sqrt(out2)
            sdf = o - r
            for k in range(3):
                g[i, k] = -s * sg[k] * max(q[k], 0.0) / o
        else:
            sdf = qmax - r
            for k in range(3):
                g[i, k] = 0.0
            g[i, kmax] = -s * sg[kmax]
        d[i] = -s * sdf


@njit(cache=True, inline="always")
def _pore_closer(u, rho, qu, qr, best, bu, br):
    e = (u - qu) * (u - qu) + (rho - qr) * (rho - qr)
    if e < best:
        return e, qu, qr
    return best, bu, br


@njit(cache=True)
def _pore(X, p, d, g):
    # meridian half plane (u = |z|, ρ); profile: the pore segment ρ = r_p (u ≤ h), arc A (centre
    # (h, r_p + a), convex seen from the lumen), arc B (centre (h + L_t, R_c − a), concave), the
    # channel ρ = R_c (u ≥ h + L_t); d = ±(distance to the nearest profile point), + inside
    ax, ay, az = p[3], p[4], p[5]
    rp, rc, h, lt, a, th = p[6], p[7], p[8], p[9], p[10], p[11]
    sth, cth = math.sin(th), math.cos(th)
    iu, ir = h + a * sth, rp + a - a * cth            # the inflection point, where the arcs meet
    for i in range(X.shape[0]):
        rx, ry, rz = X[i, 0] - p[0], X[i, 1] - p[1], X[i, 2] - p[2]
        t = rx * ax + ry * ay + rz * az
        rx -= t * ax
        ry -= t * ay
        rz -= t * az
        rho = math.sqrt(rx * rx + ry * ry + rz * rz)
        u = abs(t)
        # the pore segment and the channel segment
        best, bu, br = _pore_closer(u, rho, min(u, h), rp, 1e300, 0.0, 0.0)
        best, bu, br = _pore_closer(u, rho, max(u, h + lt), rc, best, bu, br)
        best, bu, br = _pore_closer(u, rho, iu, ir, best, bu, br)
        # arc A: points (h + a sin φ, r_p + a − a cos φ), φ ∈ [0, θ]
        vu, vr = u - h, rho - rp - a
        m = math.sqrt(vu * vu + vr * vr)
        if m > 0.0:
            phi = math.atan2(vu, -vr)
            if 0.0 <= phi <= th:
                best, bu, br = _pore_closer(u, rho, h + a * vu / m, rp + a + a * vr / m, best, bu, br)
        # arc B: points (h + L_t − a sin φ, R_c − a + a cos φ), φ ∈ [0, θ]
        vu, vr = u - h - lt, rho - rc + a
        m = math.sqrt(vu * vu + vr * vr)
        if m > 0.0:
            phi = math.atan2(-vu, vr)
            if 0.0 <= phi <= th:
                best, bu, br = _pore_closer(u, rho, h + lt + a * vu / m, rc - a + a * vr / m, best, bu, br)
        # the side: inside the lumen when ρ < f(u)
        sgap = min(max(u - h, 0.0), lt)
        if sgap <= 0.5 * lt:
            f = rp + a - math.sqrt(max(a * a - sgap * sgap, 0.0))
        else:
            f = rc - a + math.sqrt(max(a * a - (lt - sgap) * (lt - sgap), 0.0))
        s = 1.0 if rho < f else -1.0
        dist = math.sqrt(best)
        d[i] = s * dist
        if dist > 0.0:
            gu, gr = s * (u - bu) / dist, s * (rho - br) / dist
        else:
            gu, gr = 0.0, 0.0
        if t < 0.0:
            gu = -gu
        g[i, 0], g[i, 1], g[i, 2] = gu * ax, gu * ay, gu * az
        if rho > 0.0:
            g[i, 0] += gr * rx / rho
            g[i, 1] += gr * ry / rho
            g[i, 2] += gr * rz / rho


@njit(cache=True, inline="always")
def _cr(t, w, dw):
    t2 = t * t
    t3 = t2 * t
    w[0] = 0.5 * (-t3 + 2.0 * t2 - t)
    w[1] = 0.5 * (3.0 * t3 - 5.0 * t2 + 2.0)
    w[2] = 0.5 * (-3.0 * t3 + 4.0 * t2 + t)
    w[3] = 0.5 * (t3 - t2)
    dw[0] = 0.5 * (-3.0 * t2 + 4.0 * t - 1.0)
    dw[1] = 0.5 * (9.0 * t2 - 10.0 * t)
    dw[2] = 0.5 * (-9.0 * t2 + 8.0 * t + 1.0)
    dw[3] = 0.5 * (3.0 * t2 - 2.0 * t)


@njit(cache=True)
def _grid(X, p, V, lower, far, d, g):
    n0, n1, n2 = V.shape
    wx, wy, wz = np.empty(4), np.empty(4), np.empty(4)
    dx, dy, dz = np.empty(4), np.empty(4), np.empty(4)
    idx = np.empty((3, 4), dtype=np.int64)
    nn = (n0, n1, n2)
    u = np.empty(3)
    for i in range(X.shape[0]):
        inside = True
        for k in range(3):
            u[k] = (X[i, k] - p[k]) / p[3 + k]
            if not (0.0 <= u[k] <= nn[k] - 1):
                inside = False
        if not inside:
            d[i] = np.inf
            g[i, 0], g[i, 1], g[i, 2] = 0.0, 0.0, 0.0
            continue
        c0 = min(int(math.floor(u[0])), n0 - 2)
        c1 = min(int(math.floor(u[1])), n1 - 2)
        c2 = min(int(math.floor(u[2])), n2 - 2)
        lb = lower[c0, c1, c2]
        if lb >= far:                     # the interpolant is ≥ lb here: beyond the range, skip it
            d[i] = lb
            g[i, 0], g[i, 1], g[i, 2] = 0.0, 0.0, 0.0
            continue
        for k in range(3):
            c = min(int(math.floor(u[k])), nn[k] - 2)
            u[k] -= c
            for m in range(4):
                idx[k, m] = min(max(c - 1 + m, 0), nn[k] - 1)
        _cr(u[0], wx, dx)
        _cr(u[1], wy, dy)
        _cr(u[2], wz, dz)
        val = 0.0
        gx = 0.0
        gy = 0.0
        gz = 0.0
        for a in range(4):
            for b in range(4):
                for c in range(4):
                    v = V[idx[0, a], idx[1, b], idx[2, c]]
                    val += wx[a] * wy[b] * wz[c] * v
                    gx += dx[a] * wy[b] * wz[c] * v
                    gy += wx[a] * dy[b] * wz[c] * v
                    gz += wx[a] * wy[b] * dz[c] * v
        d[i] = val
        g[i, 0], g[i, 1], g[i, 2] = gx / p[3], gy / p[4], gz / p[5]


def signed_distance(wall, X: np.ndarray, d: np.ndarray, g: np.ndarray, params: np.ndarray | None = None,
                    far: float = np.inf) -> None:
    """d (N,) and ∇d (N, 3) of ``wall`` at the points X (N, 3), written in place.  For a Grid, points whose
    cell's lower bound of the interpolant is ≥ ``far`` get that bound as d and ∇d = 0 (not interpolated)."""
    p = wall.params() if params is None else params
    k = wall.kind
    if k == PLANE:
        _plane(X, p, d, g)
    elif k == CYLINDER:
        _cylinder(X, p, d, g)
    elif k == SPHERE:
        _sphere(X, p, d, g)
    elif k == BOX:
        _box(X, p, d, g)
    elif k == GRID:
        _grid(X, p, wall.values, wall.cell_lower_bound, far, d, g)
    elif k == PORE:
        _pore(X, p, d, g)
    else:
        raise ValueError(f"unknown wall kind {k!r}")


def lipschitz(wall) -> float:
    """A bound L on |∇d| (1 for the analytic walls): a displacement u changes d by at most L|u|."""
    return float(getattr(wall, "lipschitz", 1.0))
