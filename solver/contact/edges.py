"""Edge–edge distances between membranes and the caps they set (docs/theory/many_cells.md §4.4).

The vertex–triangle caps of :mod:`solver.contact.pairs` keep every vertex off every other membrane;
an edge of one mesh could still pass through an edge of another between vertices.  Here every pair
of edges of different cells closer than δ lowers the caps of its four vertices to its distance, so
that under the step filter (each vertex moves by at most f/2 of its cap) no edge–edge distance
drops below (1 − f) of its value either: with both, no intersection of two membranes can begin
within a step.

Distance of two segments p0 + s (p1 − p0), q0 + t (q1 − q0), s, t ∈ [0, 1]: the unconstrained
minimiser of the squared distance (a 2×2 system) clamped to the square, the other parameter then
re-solved and clamped (the minimum of a convex quadratic on a square lies on the boundary edge the
clamp selects); parallel or zero-length segments take s = 0 or the nearest endpoint.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from solver.contact.grid import cell_key


@njit(cache=True, inline="always")
def _clamp01(x):
    if x < 0.0:
        return 0.0
    if x > 1.0:
        return 1.0
    return x


@njit(cache=True)
def segment_distance2(p0, p1, q0, q1):
    """Squared distance of the segments p0p1 and q0q1 (each end a (3,) array) [l²]."""
    d1x, d1y, d1z = p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]
    d2x, d2y, d2z = q1[0] - q0[0], q1[1] - q0[1], q1[2] - q0[2]
    rx, ry, rz = p0[0] - q0[0], p0[1] - q0[1], p0[2] - q0[2]
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    f = d2x * rx + d2y * ry + d2z * rz
    if a <= 0.0 and e <= 0.0:
        s = 0.0
        t = 0.0
    elif a <= 0.0:
        s = 0.0
        t = _clamp01(f / e)
    else:
        c = d1x * rx + d1y * ry + d1z * rz
        if e <= 0.0:
            t = 0.0
            s = _clamp01(-c / a)
        else:
            b = d1x * d2x + d1y * d2y + d1z * d2z
            den = a * e - b * b
            s = _clamp01((b * f - c * e) / den) if den > 1e-14 * a * e else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                t = 0.0
                s = _clamp01(-c / a)
            elif t > 1.0:
                t = 1.0
                s = _clamp01((b - c) / a)
    dx = rx + s * d1x - t * d2x
    dy = ry + s * d1y - t * d2y
    dz = rz + s * d1z - t * d2z
    return dx * dx + dy * dy + dz * dz


def edge_table(T):
    """(E (M, 2) the unique edges of triangles ``T`` (F, 3), TE (F, 3) each triangle's edge ids)."""
    T = np.asarray(T, dtype=np.int64)
    e = np.concatenate([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]])
    e.sort(axis=1)
    E, inv = np.unique(e, axis=0, return_inverse=True)
    TE = np.ascontiguousarray(inv.reshape(3, -1).T, dtype=np.int64)
    return np.ascontiguousarray(E, dtype=np.int64), TE


@njit(cache=True)
def edge_candidates(X, E, owner_e, TE, owner_t, reach, origin, h, mask, dims, start, entries, only,
                    out_e, out_f):
    """Every pair (edge e, edge f) of cells owner_e[e] < owner_e[f] closer than ``reach``, from a
    :class:`solver.contact.grid.TriangleGrid` built with ``reach`` (``only`` ≥ 0: only pairs cell
    ``only`` takes part in).  A point of e within reach of f lies in the widened box of a triangle
    holding f, hence in one of that triangle's buckets, and every bucket e's box overlaps is looked
    at (at most 2×2×2: an edge is shorter than the cell size).  Returns the number of pairs (more
    than the buffers hold: call again with larger ones)."""
    F = TE.shape[0]
    seen_t = np.full(F, -1, dtype=np.int64)
    seen_f = np.full(E.shape[0], -1, dtype=np.int64)
    r2 = reach * reach
    lo = np.empty(3, dtype=np.int64)
    hi = np.empty(3, dtype=np.int64)
    n = 0
    for e in range(E.shape[0]):
        oe = owner_e[e]
        i, j = E[e, 0], E[e, 1]
        for ax in range(3):
            lo[ax] = int(math.floor((min(X[i, ax], X[j, ax]) - origin[ax]) / h))
            hi[ax] = int(math.floor((max(X[i, ax], X[j, ax]) - origin[ax]) / h))
        for ix in range(lo[0], hi[0] + 1):
            for iy in range(lo[1], hi[1] + 1):
                for iz in range(lo[2], hi[2] + 1):
                    k = cell_key(ix, iy, iz, mask, dims)
                    if k < 0:
                        continue
                    for en in range(start[k], start[k + 1]):
                        t = entries[en]
                        if owner_t[t] <= oe or seen_t[t] == e:
                            continue
                        seen_t[t] = e
                        if only >= 0 and oe != only and owner_t[t] != only:
                            continue
                        for q in range(3):
                            f = TE[t, q]
                            if seen_f[f] == e:
                                continue
                            seen_f[f] = e
                            if segment_distance2(X[i], X[j], X[E[f, 0]], X[E[f, 1]]) < r2:
                                if n < out_e.shape[0]:
                                    out_e[n] = e
                                    out_f[n] = f
                                n += 1
    return n


@njit(cache=True)
def listed_edge_caps(X, E, cand_e, cand_f, delta, cap):
    """Lower ``cap`` (N,) of the four vertices of every listed edge pair closer than δ to its
    distance; returns the number of such pairs.  A pair whose midpoints are more than δ plus the two
    half-lengths apart is skipped before the exact distance (no point of either is nearer)."""
    M = E.shape[0]
    mid = np.empty((M, 3))
    half = np.empty(M)
    for e in range(M):
        i, j = E[e, 0], E[e, 1]
        ll = 0.0
        for ax in range(3):
            mid[e, ax] = 0.5 * (X[i, ax] + X[j, ax])
            ll += (X[j, ax] - X[i, ax]) ** 2
        half[e] = 0.5 * math.sqrt(ll)
    d2max = delta * delta
    m = 0
    for r in range(cand_e.shape[0]):
        e, f = cand_e[r], cand_f[r]
        dx = mid[e, 0] - mid[f, 0]
        dy = mid[e, 1] - mid[f, 1]
        dz = mid[e, 2] - mid[f, 2]
        bound = delta + half[e] + half[f]
        if dx * dx + dy * dy + dz * dz >= bound * bound:
            continue
        d2 = segment_distance2(X[E[e, 0]], X[E[e, 1]], X[E[f, 0]], X[E[f, 1]])
        if d2 < d2max:
            d = math.sqrt(d2)
            m += 1
            for v in (E[e, 0], E[e, 1], E[f, 0], E[f, 1]):
                if d < cap[v]:
                    cap[v] = d
    return m
