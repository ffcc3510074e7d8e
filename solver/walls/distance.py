"""Signed distance and its gradient for a batch of points, one numba kernel per wall type.

``signed_distance(wall, X, d, g)`` writes d (N,) [l] (> 0 on the free side) and g (N, 3) = ∇d
(unit length for the analytic walls; the exact gradient of the interpolant for a
:class:`~solver.walls.shapes.Grid`).  Shapes and conventions: solver/walls/shapes.py.

The analytic walls (:data:`POINT_KINDS`) also have a per-point kernel, :func:`point_distance`, which the
wall term's fused pass calls (the batch kernels loop over the same functions, so both give the same
bits); a kind without one is evaluated by its batch kernel first.  A :class:`GridMemory` lets a Grid
skip the points it has certified to lie beyond a distance ``far``.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from solver.walls.shapes import BOX, CYLINDER, GRID, PLANE, PORE, SPHERE


@njit(cache=True, inline="always")
def _plane_point(x, y, z, p):
    nx, ny, nz = p[3], p[4], p[5]
    return (x - p[0]) * nx + (y - p[1]) * ny + (z - p[2]) * nz, nx, ny, nz


@njit(cache=True, inline="always")
def _cylinder_point(x, y, z, p):
    ax, ay, az, R, s = p[3], p[4], p[5], p[6], p[7]     # s = +1: inside (channel), −1: outside (post)
    rx, ry, rz = x - p[0], y - p[1], z - p[2]
    t = rx * ax + ry * ay + rz * az
    rx -= t * ax
    ry -= t * ay
    rz -= t * az
    rho = math.sqrt(rx * rx + ry * ry + rz * rz)
    if rho > 0.0:
        return s * (R - rho), -s * rx / rho, -s * ry / rho, -s * rz / rho
    return s * (R - rho), 0.0, 0.0, 0.0


@njit(cache=True, inline="always")
def _sphere_point(x, y, z, p):
    R, s = p[3], p[4]                                     # s = +1: container, −1: obstacle
    rx, ry, rz = x - p[0], y - p[1], z - p[2]
    r = math.sqrt(rx * rx + ry * ry + rz * rz)
    if r > 0.0:
        return s * (R - r), -s * rx / r, -s * ry / r, -s * rz / r
    return s * (R - r), 0.0, 0.0, 0.0


@njit(cache=True, inline="always")
def _box_point(x, y, z, p):
    r, s = p[6], p[7]                                     # s = +1: container, −1: obstacle
    u0, u1, u2 = x - p[0], y - p[1], z - p[2]
    s0 = 1.0 if u0 >= 0.0 else -1.0
    s1 = 1.0 if u1 >= 0.0 else -1.0
    s2 = 1.0 if u2 >= 0.0 else -1.0
    q0 = abs(u0) - (p[3] - r)
    q1 = abs(u1) - (p[4] - r)
    q2 = abs(u2) - (p[5] - r)
    out2 = 0.0
    qmax = -1e300
    kmax = 0
    if q0 > 0.0:
        out2 += q0 * q0
    if q0 > qmax:
        qmax = q0
    if q1 > 0.0:
        out2 += q1 * q1
    if q1 > qmax:
        qmax = q1
        kmax = 1
    if q2 > 0.0:
        out2 += q2 * q2
    if q2 > qmax:
        qmax = q2
        kmax = 2
    if out2 > 0.0:
        o = math.sqrt(out2)
        return (-s * (o - r), -s * s0 * max(q0, 0.0) / o, -s * s1 * max(q1, 0.0) / o,
                -s * s2 * max(q2, 0.0) / o)
    g0 = -s * s0 if kmax == 0 else 0.0
    g1 = -s * s1 if kmax == 1 else 0.0
    g2 = -s * s2 if kmax == 2 else 0.0
    return -s * (qmax - r), g0, g1, g2


#: wall kinds with a point kernel (:func:`point_distance`), which the wall term evaluates inside its
#: fused pass; a kind without one goes through :func:`signed_distance` first (same results)
POINT_KINDS = (PLANE, CYLINDER, SPHERE, BOX)


@njit(cache=True, inline="always")
def point_distance(kind, x, y, z, p):
    """(d, ∂d/∂x, ∂d/∂y, ∂d/∂z) of one point for a wall of kind ``kind`` in :data:`POINT_KINDS`
    with parameters ``p`` (``wall.params()``)."""
    if kind == PLANE:
        return _plane_point(x, y, z, p)
    if kind == CYLINDER:
        return _cylinder_point(x, y, z, p)
    if kind == SPHERE:
        return _sphere_point(x, y, z, p)
    return _box_point(x, y, z, p)


@njit(cache=True)
def _plane(X, p, d, g):
    for i in range(X.shape[0]):
        d[i], g[i, 0], g[i, 1], g[i, 2] = _plane_point(X[i, 0], X[i, 1], X[i, 2], p)


@njit(cache=True)
def _cylinder(X, p, d, g):
    for i in range(X.shape[0]):
        d[i], g[i, 0], g[i, 1], g[i, 2] = _cylinder_point(X[i, 0], X[i, 1], X[i, 2], p)


@njit(cache=True)
def _sphere(X, p, d, g):
    for i in range(X.shape[0]):
        d[i], g[i, 0], g[i, 1], g[i, 2] = _sphere_point(X[i, 0], X[i, 1], X[i, 2], p)


@njit(cache=True)
def _box(X, p, d, g):
    for i in range(X.shape[0]):
        d[i], g[i, 0], g[i, 1], g[i, 2] = _box_point(X[i, 0], X[i, 1], X[i, 2], p)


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
        # φ = atan2(vu, −vr) ∈ [0, θ] (θ ≤ π/2) without the atan2: vu ≥ 0 and vu cos θ ≤ −vr sin θ
        if m > 0.0 and vu >= 0.0 and vu * cth <= -vr * sth:
            best, bu, br = _pore_closer(u, rho, h + a * vu / m, rp + a + a * vr / m, best, bu, br)
        # arc B: points (h + L_t − a sin φ, R_c − a + a cos φ), φ ∈ [0, θ]
        vu, vr = u - h - lt, rho - rc + a
        m = math.sqrt(vu * vu + vr * vr)
        # φ = atan2(−vu, vr) ∈ [0, θ]: −vu ≥ 0 and −vu cos θ ≤ vr sin θ
        if m > 0.0 and -vu >= 0.0 and -vu * cth <= vr * sth:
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
    # contracted axis by axis (z, then y, then x): the same polynomial as Σ_abc w_a w_b w_c v_abc, in
    # 190 instead of 640 multiply-adds
    val = 0.0
    gx = 0.0
    gy = 0.0
    gz = 0.0
    for a in range(4):
        sa = 0.0                          # Σ_bc w_b w_c v
        sya = 0.0                         # Σ_bc w'_b w_c v
        sza = 0.0                         # Σ_bc w_b w'_c v
        for b in range(4):
            sb = 0.0
            szb = 0.0
            for c in range(4):
                v = V[idx[0, a], idx[1, b], idx[2, c]]
                sb += wz[c] * v
                szb += dz[c] * v
            sa += wy[b] * sb
            sya += dy[b] * sb
            sza += wy[b] * szb
        val += wx[a] * sa
        gx += dx[a] * sa
        gy += wx[a] * sya
        gz += wx[a] * sza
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


@njit(cache=True, inline="always")
def _cell_room(x, lo, h, c, eps):
    # how far x may move along one axis and stay strictly inside cell c (with a margin eps for the
    # rounding of (x − lo)/h); ≤ 0: on or near a cell face
    return min(x - (lo + c * h + eps), (lo + (c + 1) * h - eps) - x)


@njit(cache=True)
def _grid_remembered(X, p, V, lower, far, L, tol, P, R2, d, g):
    # _grid with a per-point memory: within sqrt(R2[i]) of P[i] the point stays in the same cell and
    # its distance is certainly ≥ far, so d[i] keeps what the pass that set R2[i] wrote there
    # (max(the cell's lower bound, far)) and the point is not interpolated.  Certified from the last
    # interpolation at P[i] (d(x) ≥ d(P) − L|x − P|, L a bound on |∇d|, tol a margin for the
    # rounding of the interpolation) or from the cell's bound.  What d holds depends on X[i] only:
    # d if d < far, else max(the cell's lower bound, far); g is written only where d < far.
    n0, n1, n2 = V.shape
    wx, wy, wz = np.empty(4), np.empty(4), np.empty(4)
    dx, dy, dz = np.empty(4), np.empty(4), np.empty(4)
    idx = np.empty((3, 4), dtype=np.int64)
    eps0, eps1, eps2 = 1e-9 * p[3], 1e-9 * p[4], 1e-9 * p[5]
    for i in range(X.shape[0]):
        ex, ey, ez = X[i, 0] - P[i, 0], X[i, 1] - P[i, 1], X[i, 2] - P[i, 2]
        if ex * ex + ey * ey + ez * ez < R2[i]:
            continue
        R2[i] = -1.0
        inside, c0, c1, c2, u0, u1, u2 = _grid_cell(X, i, p, n0, n1, n2)
        if not inside:
            d[i] = np.inf
            continue
        lb = lower[c0, c1, c2]
        if lb >= far:
            d[i] = lb
            room = np.inf
        else:
            val, gx, gy, gz = _grid_interpolate(V, c0, c1, c2, u0, u1, u2, wx, wy, wz, dx, dy, dz, idx)
            if val < far:
                d[i] = val
                g[i, 0], g[i, 1], g[i, 2] = gx / p[3], gy / p[4], gz / p[5]
                continue
            d[i] = far
            room = (val - far - tol) / L * (1.0 - 1e-9)
        room = min(room, _cell_room(X[i, 0], p[0], p[3], c0, eps0), _cell_room(X[i, 1], p[1], p[4], c1, eps1),
                   _cell_room(X[i, 2], p[2], p[5], c2, eps2))
        if room > 0.0:
            P[i, 0], P[i, 1], P[i, 2] = X[i, 0], X[i, 1], X[i, 2]
            R2[i] = room * room


def grid_gradient_bound(wall) -> float:
    """A rigorous bound on |∇d| of a Grid's interpolant [1] (per cell from the sample differences it
    reads, the largest over the cells: :func:`solver.walls.shapes._grid_gradient_bound`); the step
    guard uses max(1, it) (``wall.lipschitz``)."""
    return float(wall.gradient_bound)


@njit(cache=True)
def grid_step_bounds(X, p, local, n0, n1, n2, hmin, L, steps, out):
    """out[i] (N,) = a bound on |∇d| along the step of vertex i, a segment of length ``steps[i]`` [l]
    from X[i] (for the step guard): the local bound of X[i]'s cell (``Grid.local_gradient_bound``,
    valid over the cell's neighbours) when the step is no longer than ``hmin``, the smallest spacing,
    and X[i] lies in the sampled box, else ``L``, the bound over the whole Grid."""
    for i in range(X.shape[0]):
        out[i] = L
        if steps[i] <= hmin:
            inside, c0, c1, c2, u0, u1, u2 = _grid_cell(X, i, p, n0, n1, n2)
            if inside:
                out[i] = min(L, local[c0, c1, c2])


class GridMemory:
    """The per-point memory of :func:`signed_distance` for one Grid, N points, one ``far`` and one
    output array d (``memory=``): per point a position and a radius around it within which the
    point stays in its cell and beyond ``far`` of the wall, so that such a point is not
    interpolated again and its entry of d is kept.  Valid for this wall, N and far only
    (:meth:`fits`); a call with another d forgets every point."""

    def __init__(self, wall, n: int, far: float):
        self.wall = wall
        self.far = float(far)
        self.bound = grid_gradient_bound(wall)
        self.tol = 1e-9 * (float(np.abs(wall.values).max()) + abs(self.far) + 1.0)
        self.positions = np.zeros((n, 3))
        self.radius2 = np.full(n, -1.0)
        self.out = None               # the d array the kept entries are in

    def fits(self, wall, n: int, far: float) -> bool:
        return wall is self.wall and self.radius2.shape[0] == n and float(far) == self.far


def signed_distance(wall, X: np.ndarray, d: np.ndarray, g: np.ndarray, params: np.ndarray | None = None,
                    far: float = np.inf, memory: "GridMemory | None" = None) -> None:
    """d (N,) and ∇d (N, 3) of ``wall`` at the points X (N, 3), written in place.  For a Grid, points whose
    cell's lower bound of the interpolant is ≥ ``far`` get that bound as d and ∇d = 0 (not interpolated).
    With a :class:`GridMemory` of this Grid and these N points, a point whose distance is ≥ ``far``
    gets max(its cell's lower bound, ``far``) and its ∇d is not written, and a point the memory shows
    to be that far is not interpolated (what d holds depends on the point only, not on the memory)."""
    p = wall.params() if params is None else params
    k = wall.kind
    if memory is not None and k == GRID:
        if not memory.fits(wall, X.shape[0], far):
            raise ValueError(f"signed_distance: memory is invalid: allowed is a GridMemory of this wall, "
                             f"{X.shape[0]} points and far = {far!r}")
        if memory.out is not d:
            memory.radius2[:] = -1.0
            memory.out = d
        _grid_remembered(X, p, wall.values, wall.cell_lower_bound, far, memory.bound, memory.tol, memory.positions,
                         memory.radius2, d, g)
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
    elif k == PORE:
        _pore(X, p, d, g)
    else:
        raise ValueError(f"unknown wall kind {k!r}")


def lipschitz(wall) -> float:
    """A bound L on |∇d| (1 for the analytic walls): a displacement u changes d by at most L|u|."""
    return float(getattr(wall, "lipschitz", 1.0))
