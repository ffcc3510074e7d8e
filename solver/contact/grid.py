"""Broad phase: a hashed uniform grid (cell list) over triangle bounding boxes widened by the range δ
(docs/theory/many_cells.md §3).

Every triangle is entered in each grid cell that its box, widened by δ on every side, overlaps;
the cell size is the largest widened box extent, so a triangle enters at most 2×2×2 cells.  A point
then looks only at the bucket of the one cell it lies in.  Any point within δ of a triangle lies in
the triangle's widened box, hence in one of its cells: no pair within δ is missed.  Buckets are
the cells of a dense grid when the domain is compact (at most 4 × the number of entries), else
found by hashing the integer cell coordinates into a table of a power-of-two size ≥ 2 × the number
of entries (collisions only add candidates, which the exact distance rejects; a triangle seen twice
through a collision is skipped by a per-point stamp).  Build and query cost O(F + N); no loop runs
over all pairs.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from solver.primitives.closest import closest_point


@njit(cache=True, inline="always")
def _hash(ix, iy, iz, mask):
    h = (ix * 73856093) ^ (iy * 19349663) ^ (iz * 83492791)
    return h & mask


@njit(cache=True, inline="always")
def cell_key(ix, iy, iz, mask, dims):
    """Bucket of grid cell (ix, iy, iz): its linear index in a dense grid of ``dims`` (3,) cells
    (dims[0] > 0), −1 outside it; else the hash & ``mask``."""
    if dims[0] > 0:
        if ix < 0 or iy < 0 or iz < 0 or ix >= dims[0] or iy >= dims[1] or iz >= dims[2]:
            return -1
        return (ix * dims[1] + iy) * dims[2] + iz
    return _hash(ix, iy, iz, mask)


@njit(cache=True)
def _cell_size(V, T, delta):
    h = 0.0
    for t in range(T.shape[0]):
        for ax in range(3):
            lo = min(V[T[t, 0], ax], V[T[t, 1], ax], V[T[t, 2], ax])
            hi = max(V[T[t, 0], ax], V[T[t, 1], ax], V[T[t, 2], ax])
            h = max(h, hi - lo + 2.0 * delta)
    return h


@njit(cache=True)
def _ranges(V, T, delta, origin, h, lo, hi):
    n = 0
    for t in range(T.shape[0]):
        c = 1
        for ax in range(3):
            a = min(V[T[t, 0], ax], V[T[t, 1], ax], V[T[t, 2], ax]) - delta
            b = max(V[T[t, 0], ax], V[T[t, 1], ax], V[T[t, 2], ax]) + delta
            lo[t, ax] = int(math.floor((a - origin[ax]) / h))
            hi[t, ax] = int(math.floor((b - origin[ax]) / h))
            c *= hi[t, ax] - lo[t, ax] + 1
        n += c
    return n


@njit(cache=True)
def _fill(lo, hi, mask, dims, start, entries):
    count = np.zeros(mask + 2, dtype=np.int64)
    for t in range(lo.shape[0]):
        for ix in range(lo[t, 0], hi[t, 0] + 1):
            for iy in range(lo[t, 1], hi[t, 1] + 1):
                for iz in range(lo[t, 2], hi[t, 2] + 1):
                    count[cell_key(ix, iy, iz, mask, dims) + 1] += 1
    start[0] = 0
    for k in range(mask + 1):
        start[k + 1] = start[k] + count[k + 1]
        count[k + 1] = 0
    for t in range(lo.shape[0]):
        for ix in range(lo[t, 0], hi[t, 0] + 1):
            for iy in range(lo[t, 1], hi[t, 1] + 1):
                for iz in range(lo[t, 2], hi[t, 2] + 1):
                    k = cell_key(ix, iy, iz, mask, dims)
                    entries[start[k] + count[k + 1]] = t
                    count[k + 1] += 1


class TriangleGrid:
    """The grid of triangles ``T`` (F, 3) over vertices ``V`` (N, 3) for range ``delta`` [l] > 0.

    Attributes used by the query kernels: ``origin`` (3,), ``h`` (cell size), ``dims`` (3,) (a
    dense grid of that many cells when the domain is compact, else zeros: hashed), ``mask`` (table size − 1), ``start`` (table + 1,) and ``entries`` (bucket contents: triangle ids).
    """

    def __init__(self, V, T, delta):
        V = np.ascontiguousarray(V, dtype=np.float64)
        T = np.ascontiguousarray(T, dtype=np.int64)
        if not delta > 0:
            raise ValueError(f"contact range delta = {delta!r} is invalid: allowed is a number > 0")
        self.delta = float(delta)
        self.origin = V.min(axis=0) - self.delta if V.shape[0] else np.zeros(3)
        self.h = float(_cell_size(V, T, self.delta)) if T.shape[0] else 1.0
        lo = np.empty((T.shape[0], 3), dtype=np.int64)
        hi = np.empty((T.shape[0], 3), dtype=np.int64)
        n = int(_ranges(V, T, self.delta, self.origin, self.h, lo, hi))
        top = V.max(axis=0) + self.delta if V.shape[0] else np.zeros(3)
        dims = np.floor((top - self.origin) / self.h).astype(np.int64) + 1
        if float(np.prod(dims.astype(float))) <= 4.0 * max(n, 1) + 4096:
            self.dims = dims                      # a compact domain: a dense grid (neighbours stay near in memory)
            size = int(np.prod(dims))
        else:
            self.dims = np.zeros(3, dtype=np.int64)
            size = 1
            while size < 2 * max(n, 1):
                size *= 2
        self.mask = size - 1
        self.start = np.empty(size + 1, dtype=np.int64)
        self.entries = np.empty(n, dtype=np.int64)
        _fill(lo, hi, self.mask, self.dims, self.start, self.entries)
        self.n_entries = n


@njit(cache=True)
def _pairs_within(P, V, T, delta, origin, h, mask, dims, start, entries, p_owner, t_owner, out_p, out_t, out_d):
    seen = np.full(T.shape[0], -1, dtype=np.int64)
    w = np.empty(3)
    n = 0
    for p in range(P.shape[0]):
        ix = int(math.floor((P[p, 0] - origin[0]) / h))
        iy = int(math.floor((P[p, 1] - origin[1]) / h))
        iz = int(math.floor((P[p, 2] - origin[2]) / h))
        k = cell_key(ix, iy, iz, mask, dims)
        if k < 0:
            continue
        for e in range(start[k], start[k + 1]):
            t = entries[e]
            if seen[t] == p or t_owner[t] == p_owner[p]:
                continue
            seen[t] = p
            d2, _ = closest_point(P[p], V[T[t, 0]], V[T[t, 1]], V[T[t, 2]], w)
            if d2 < delta * delta:
                if n < out_p.shape[0]:
                    out_p[n] = p
                    out_t[n] = t
                    out_d[n] = math.sqrt(d2)
                n += 1
    return n


def pairs_within(P, V, T, delta, p_owner=None, t_owner=None):
    """Every (point, triangle) pair closer than ``delta``, skipping pairs of the same owner:
    (point ids, triangle ids, distances).  ``P`` (n, 3) points, ``V`` (N, 3) and ``T`` (F, 3) the
    triangles; owners (n,), (F,) ints (default: none shared)."""
    P = np.ascontiguousarray(P, dtype=np.float64)
    V = np.ascontiguousarray(V, dtype=np.float64)
    T = np.ascontiguousarray(T, dtype=np.int64)
    po = np.full(P.shape[0], -1, np.int64) if p_owner is None else np.ascontiguousarray(p_owner, np.int64)
    to = np.full(T.shape[0], -2, np.int64) if t_owner is None else np.ascontiguousarray(t_owner, np.int64)
    g = TriangleGrid(V, T, delta)
    cap = max(16, 4 * P.shape[0])
    while True:
        op, ot, od = np.empty(cap, np.int64), np.empty(cap, np.int64), np.empty(cap)
        n = _pairs_within(P, V, T, g.delta, g.origin, g.h, g.mask, g.dims, g.start, g.entries, po, to, op, ot, od)
        if n <= cap:
            return op[:n], ot[:n], od[:n]
        cap = n
