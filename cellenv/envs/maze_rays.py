"""Range finder of ``cellenv/Maze-v0``: exact horizontal ray casts against round-ended walls (numba).

:func:`ray_capsules` is the compiled twin of
:meth:`cellenv.envs.maze_layout.MazeLayout.ray_distances` (the numpy reference, which the tests
compare it with): each wall is the set of points within ``w`` [l] of a segment (a capsule), and a
ray from ``origin`` along a unit direction hits it where it first enters that set.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _ray_capsule(ox, oy, dx, dy, ax, ay, bx, by, w):
    """Distance along the unit ray (o, d) to the capsule of radius w about segment ab (∞ if missed,
    0 if o is inside)."""
    ux, uy = bx - ax, by - ay
    L = math.sqrt(ux * ux + uy * uy)
    best = math.inf
    # the round ends
    for cx, cy in ((ax, ay), (bx, by)):
        qx, qy = ox - cx, oy - cy
        bq = dx * qx + dy * qy
        cq = qx * qx + qy * qy - w * w
        if cq <= 0.0:
            return 0.0
        disc = bq * bq - cq
        if disc >= 0.0:
            t = -bq - math.sqrt(disc)
            if 0.0 <= t < best:
                best = t
    if L == 0.0:
        return best
    ux /= L
    uy /= L
    nx, ny = -uy, ux
    qx, qy = ox - ax, oy - ay
    s0, n0 = qx * ux + qy * uy, qx * nx + qy * ny
    ds, dn = dx * ux + dy * uy, dx * nx + dy * ny
    t_lo, t_hi = -math.inf, math.inf
    for coord, rate, lo, hi in ((s0, ds, 0.0, L), (n0, dn, -w, w)):
        if rate == 0.0:
            if coord < lo or coord > hi:
                return best
        else:
            t1 = (lo - coord) / rate
            t2 = (hi - coord) / rate
            if t1 > t2:
                t1, t2 = t2, t1
            t_lo = max(t_lo, t1)
            t_hi = min(t_hi, t2)
    if t_lo <= t_hi and t_hi >= 0.0:
        t = max(t_lo, 0.0)
        if t < best:
            best = t
    return best


@njit(cache=True)
def ray_capsules(ox, oy, directions, segments, w, out):
    """``out[k]`` = distance [l] from (ox, oy) along the unit ``directions[k]`` (K, 2) to the first of
    the capsules of radius ``w`` about ``segments`` (S, 2, 2); ∞ if none is hit, 0 inside one."""
    for k in range(directions.shape[0]):
        best = math.inf
        for s in range(segments.shape[0]):
            t = _ray_capsule(ox, oy, directions[k, 0], directions[k, 1], segments[s, 0, 0], segments[s, 0, 1],
                             segments[s, 1, 0], segments[s, 1, 1], w)
            if t < best:
                best = t
        out[k] = best


def ray_distances(layout, origin, directions: np.ndarray) -> np.ndarray:
    """(K,) :func:`ray_capsules` for a :class:`~cellenv.envs.maze_layout.MazeLayout`."""
    out = np.empty(directions.shape[0])
    ray_capsules(float(origin[0]), float(origin[1]), directions, layout.segments, layout.half_thickness, out)
    return out
