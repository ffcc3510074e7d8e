"""Signed distance and its gradient for a batch of points, one numba kernel per wall type.

``signed_distance(wall, X, d, g)`` writes d (N,) [l] (> 0 on the free side) and g (N, 3) = ∇d
(unit length for the analytic walls; the exact gradient of the interpolant for a
:class:`~solver.walls.shapes.Grid`).  Shapes and conventions: solver/walls/shapes.py.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from solver.walls.shapes import BOX, CYLINDER, GRID, PLANE, SPHERE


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


@njit(cache=True, inline="always")
def _grid_cell(X, i, p, n0, n1, n2):
    # grid coordinates (u0, u1, u2) of point i and its cell; inside = False outside the sampled box
    u0 = (X[i, 0] - p[0]) / p[3]
    u1 = (X[i, 1] - p[1]) / p[4]
    u2 = (X[i, 2] - p[2]) / p[5]
    inside = (0.0 <= u0 <= n0 - 1) and (0.0 <= u1 <= n1 - 1) and (0.0 <= u2 <= n2 - 1)
    if not inside:
        return False, 0, 0, 0, u0, u1, u2
    return (True, min(int(math.floor(u0)), n0 - 2), min(int(math.floor(u1)), n1 - 2),
            min(int(math.floor(u2)), n2 - 2), u0, u1, u2)


@njit(cache=True, inline="always")
def _grid_interpolate(V, c0, c1, c2, u0, u1, u2, wx, wy, wz, dx, dy, dz, idx):
    # the tricubic Catmull–Rom value and gradient (per grid unit) in cell (c0, c1, c2)
    n0, n1, n2 = V.shape
    for m in range(4):
        idx[0, m] = min(max(c0 - 1 + m, 0), n0 - 1)
        idx[1, m] = min(max(c1 - 1 + m, 0), n1 - 1)
        idx[2, m] = min(max(c2 - 1 + m, 0), n2 - 1)
    _cr(u0 - c0, wx, dx)
    _cr(u1 - c1, wy, dy)
    _cr(u2 - c2, wz, dz)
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
    return val, gx, gy, gz


@njit(cache=True)
def _grid(X, p, V, lower, far, d, g):
    n0, n1, n2 = V.shape
    wx, wy, wz = np.empty(4), np.empty(4), np.empty(4)
    dx, dy, dz = np.empty(4), np.empty(4), np.empty(4)
    idx = np.empty((3, 4), dtype=np.int64)
    for i in range(X.shape[0]):
        inside, c0, c1, c2, u0, u1, u2 = _grid_cell(X, i, p, n0, n1, n2)
        if not inside:
            d[i] = np.inf
            g[i, 0], g[i, 1], g[i, 2] = 0.0, 0.0, 0.0
            continue
        lb = lower[c0, c1, c2]
        if lb >= far:                     # the interpolant is ≥ lb here: beyond the range, skip it
            d[i] = lb
            g[i, 0], g[i, 1], g[i, 2] = 0.0, 0.0, 0.0
            continue
        val, gx, gy, gz = _grid_interpolate(V, c0, c1, c2, u0, u1, u2, wx, wy, wz, dx, dy, dz, idx)
        d[i] = val
        g[i, 0], g[i, 1], g[i, 2] = gx / p[3], gy / p[4], gz / p[5]


@njit(cache=True)
def _grid_anchored(X, p, V, lower, far, L, P, B, d, g):
    # _grid with a per-point memory: B[i] ≤ d(P[i]) (the last interpolated value and where), so
    # d(X[i]) ≥ B[i] − L|X[i] − P[i]| (L bounds |∇d| of the interpolant); a point whose bound is
    # ≥ far is not interpolated.  What is written depends on X[i] only: d if d < far, else
    # max(lower bound of the cell, far), with ∇d = 0.
    n0, n1, n2 = V.shape
    wx, wy, wz = np.empty(4), np.empty(4), np.empty(4)
    dx, dy, dz = np.empty(4), np.empty(4), np.empty(4)
    idx = np.empty((3, 4), dtype=np.int64)
    for i in range(X.shape[0]):
        inside, c0, c1, c2, u0, u1, u2 = _grid_cell(X, i, p, n0, n1, n2)
        if not inside:
            d[i] = np.inf
            g[i, 0], g[i, 1], g[i, 2] = 0.0, 0.0, 0.0
            continue
        lb = lower[c0, c1, c2]
        if lb >= far:
            d[i] = lb
            g[i, 0], g[i, 1], g[i, 2] = 0.0, 0.0, 0.0
            continue
        ex, ey, ez = X[i, 0] - P[i, 0], X[i, 1] - P[i, 1], X[i, 2] - P[i, 2]
        if B[i] - L * math.sqrt(ex * ex + ey * ey + ez * ez) >= far:
            d[i] = far
            g[i, 0], g[i, 1], g[i, 2] = 0.0, 0.0, 0.0
            continue
        val, gx, gy, gz = _grid_interpolate(V, c0, c1, c2, u0, u1, u2, wx, wy, wz, dx, dy, dz, idx)
        B[i] = val
        P[i, 0], P[i, 1], P[i, 2] = X[i, 0], X[i, 1], X[i, 2]
        if val >= far:
            d[i] = far
            g[i, 0], g[i, 1], g[i, 2] = 0.0, 0.0, 0.0
        else:
            d[i] = val
            g[i, 0], g[i, 1], g[i, 2] = gx / p[3], gy / p[4], gz / p[5]


def grid_gradient_bound(wall) -> float:
    """A bound on |∇d| of a Grid's interpolant [1]: per axis, a 1-D Catmull–Rom derivative is at most
    1.5 × the largest sample difference (the coefficients of the three differences sum to ≤ 1.5 in
    absolute value) and the other two axes' weights to ≤ 1.25 each, so |∂d/∂x_a| ≤ 2.34375
    max|Δ_a V| / h_a."""
    v = wall.values
    s = 0.0
    for ax in range(3):
        s += (2.34375 * float(np.abs(np.diff(v, axis=ax)).max()) / wall.spacing[ax]) ** 2
    return math.sqrt(s)


class GridMemory:
    """The per-point memory of :func:`signed_distance` for one Grid and N points (``memory=``): the
    last interpolated value and its position per point, used to skip points that cannot be
    within ``far``.  Valid for this wall only; :meth:`reset` after the points change identity."""

    def __init__(self, wall, n: int):
        self.wall = wall
        self.bound = grid_gradient_bound(wall)
        self.positions = np.zeros((n, 3))
        self.values = np.full(n, -np.inf)

    def fits(self, wall, n: int) -> bool:
        return wall is self.wall and self.values.shape[0] == n

    def reset(self) -> None:
        self.values[:] = -np.inf


def signed_distance(wall, X: np.ndarray, d: np.ndarray, g: np.ndarray, params: np.ndarray | None = None,
                    far: float = np.inf, memory: "GridMemory | None" = None) -> None:
    """d (N,) and ∇d (N, 3) of ``wall`` at the points X (N, 3), written in place.  For a Grid, points whose
    cell's lower bound of the interpolant is ≥ ``far`` get that bound as d and ∇d = 0 (not interpolated).
    With a :class:`GridMemory` of this Grid and these N points, a point whose distance is ≥ ``far``
    gets max(its cell's lower bound, ``far``) and ∇d = 0, and a point the memory shows to be that far
    is not interpolated (the value written depends on the point only, not on the memory)."""
    p = wall.params() if params is None else params
    k = wall.kind
    if memory is not None and k == GRID:
        _grid_anchored(X, p, wall.values, wall.cell_lower_bound, far, memory.bound, memory.positions,
                       memory.values, d, g)
        return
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
    else:
        raise ValueError(f"unknown wall kind {k!r}")


def lipschitz(wall) -> float:
    """A bound L on |∇d| (1 for the analytic walls): a displacement u changes d by at most L|u|."""
    return float(getattr(wall, "lipschitz", 1.0))
