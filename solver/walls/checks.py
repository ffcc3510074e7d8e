"""Crossing checks: vertices inside walls, and faces that pierce convex obstacles.

A wall whose free side is convex (a plane, the inside of a channel, sphere or box) cannot be
crossed by a face whose three corners are free, so vertex checks are exact there.  A convex
*obstacle* (a sphere, box or post with the membrane outside) can poke through a face between its
corners: :func:`faces_piercing` tests each face against it, exactly for a sphere (the
point–triangle distance to the centre, :func:`solver.primitives.closest.closest_point`, which also
handles degenerate triangles), by the separating-axis test against the box's bounding
box for a box (exact without rounding, conservative with it), and on a barycentric lattice of
15 points per face for a post.  A wall whose free side is not convex (a Grid, a Pore) can be crossed
by an edge whose two corners are free: :func:`edges_crossing` bisects each edge under the wall's
gradient bound (exact up to the bisection depth).  Faces of such walls are not checked: a spike of
the wall narrower than a face could still poke through its interior without cutting an edge.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from solver.primitives.closest import closest_point
from solver.walls.distance import lipschitz, signed_distance
from solver.walls.shapes import BOX, GRID, PORE, SPHERE


def vertices_inside(wall, X: np.ndarray) -> np.ndarray:
    """Indices of the vertices with d ≤ 0 (on or inside ``wall``)."""
    d = np.empty(X.shape[0])
    signed_distance(wall, X, d, np.empty_like(X))
    return np.flatnonzero(~(d > 0))


@njit(cache=True)
def _sphere_faces(X, F, center, R):
    bad = np.zeros(F.shape[0], dtype=np.bool_)
    w = np.empty(3)
    for t in range(F.shape[0]):
        if closest_point(center, X[F[t, 0]], X[F[t, 1]], X[F[t, 2]], w)[0] < R * R:
            bad[t] = True
    return bad


@njit(cache=True)
def _box_faces(X, F, c, e):
    # separating-axis test of each triangle against the axis-aligned box |x − c| ≤ e (Akenine-Möller)
    bad = np.zeros(F.shape[0], dtype=np.bool_)
    v = np.empty((3, 3))
    f = np.empty((3, 3))
    for t in range(F.shape[0]):
        for a in range(3):
            for k in range(3):
                v[a, k] = X[F[t, a], k] - c[k]
        sep = False
        for k in range(3):                          # the box's face normals
            lo = min(v[0, k], v[1, k], v[2, k])
            hi = max(v[0, k], v[1, k], v[2, k])
            if lo > e[k] or hi < -e[k]:
                sep = True
        if sep:
            continue
        for a in range(3):
            for k in range(3):
                f[a, k] = v[(a + 1) % 3, k] - v[a, k]
        n0 = f[0, 1] * f[1, 2] - f[0, 2] * f[1, 1]
        n1 = f[0, 2] * f[1, 0] - f[0, 0] * f[1, 2]
        n2 = f[0, 0] * f[1, 1] - f[0, 1] * f[1, 0]
        dn = n0 * v[0, 0] + n1 * v[0, 1] + n2 * v[0, 2]
        rr = e[0] * abs(n0) + e[1] * abs(n1) + e[2] * abs(n2)
        if abs(dn) > rr:                            # the triangle's plane
            continue
        for i in range(3):                          # the 9 edge × axis cross products
            for a in range(3):
                ax = np.zeros(3)
                ax[(i + 1) % 3] = -f[a, (i + 2) % 3]
                ax[(i + 2) % 3] = f[a, (i + 1) % 3]
                p0 = ax[0] * v[0, 0] + ax[1] * v[0, 1] + ax[2] * v[0, 2]
                p1 = ax[0] * v[1, 0] + ax[1] * v[1, 1] + ax[2] * v[1, 2]
                p2 = ax[0] * v[2, 0] + ax[1] * v[2, 1] + ax[2] * v[2, 2]
                r = e[0] * abs(ax[0]) + e[1] * abs(ax[1]) + e[2] * abs(ax[2])
                if min(p0, p1, p2) > r or max(p0, p1, p2) < -r:
                    sep = True
        if not sep:
            bad[t] = True
    return bad


@njit(cache=True)
def sphere_face_gaps(X, F, center, R, out):
    """out[t] = distance of triangle t to ``center`` minus R (the face's gap to a ball obstacle)."""
    w = np.empty(3)
    for t in range(F.shape[0]):
        out[t] = math.sqrt(closest_point(center, X[F[t, 0]], X[F[t, 1]], X[F[t, 2]], w)[0]) - R


_LATTICE = np.array([(i / 4, j / 4, 1 - (i + j) / 4) for i in range(5) for j in range(5 - i)])


def faces_piercing(wall, X: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Indices of the faces that ``wall`` (a convex obstacle) pokes through; empty for other walls."""
    if not getattr(wall, "convex_obstacle", False):
        return np.empty(0, dtype=np.int64)
    if wall.kind == SPHERE:
        return np.flatnonzero(_sphere_faces(X, faces, np.array(wall.center), wall.radius))
    if wall.kind == BOX:
        p = wall.params()
        return np.flatnonzero(_box_faces(X, faces, p[:3].copy(), p[3:6].copy()))
    P = np.einsum("sk,fkc->fsc", _LATTICE, X[faces]).reshape(-1, 3)
    d = np.empty(P.shape[0])
    signed_distance(wall, np.ascontiguousarray(P), d, np.empty_like(P))
    return np.flatnonzero((~(d > 0)).reshape(len(faces), -1).any(axis=1))


#: the walls whose free side is not convex and that are not convex obstacles either (a Grid, a Pore):
#: an edge between two free vertices can still dip into them, so :func:`edges_crossing` checks edges
NONCONVEX_KINDS = (GRID, PORE)
#: bisection depth of :func:`edges_crossing`: a piece 2⁻¹⁶ of its edge's length that is not yet
#: certified free (both ends within L × its length of the wall) counts as touching the wall
EDGE_DEPTH = 16


def mesh_edges(faces: np.ndarray) -> np.ndarray:
    """(E, 2) int64 unique undirected edges of a triangle list (each pair sorted)."""
    F = np.asarray(faces, dtype=np.int64)
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


def edges_crossing(wall, X: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Indices of the edges whose two corners are free (d > 0) but which dip on or into ``wall``
    somewhere between them (empty for a wall of a kind not in :data:`NONCONVEX_KINDS`: a convex free
    side holds a segment between free points).

    Exact up to the bisection depth: a piece [p, q] of an edge is certified free when
    d(p) + d(q) > L |q − p| (L = the wall's rigorous bound on |∇d|, ``wall.lipschitz`` for a Grid, 1 for
    an exact distance), since d ≥ (d(p) + d(q) − L|q − p|)/2 > 0 along it; otherwise it is split at
    its midpoint, and a midpoint with d ≤ 0 is a crossing.  A piece 2^−EDGE_DEPTH of its edge that
    is still not certified (its ends within L|q − p| of the wall) counts as touching (a crossing).  A
    Grid's d is +∞ outside its sampled box (free by definition): a piece with an end there is split
    until its length is at the depth limit and then counted free."""
    if wall.kind not in NONCONVEX_KINDS:
        return np.empty(0, dtype=np.int64)
    L = lipschitz(wall)
    X = np.ascontiguousarray(X, dtype=np.float64)
    d = np.empty(X.shape[0])
    signed_distance(wall, X, d, np.empty_like(X))
    E = np.asarray(edges, dtype=np.int64)
    keep = (d[E[:, 0]] > 0) & (d[E[:, 1]] > 0)
    owner = np.flatnonzero(keep)
    P, Q = X[E[owner, 0]], X[E[owner, 1]]
    dP, dQ = d[E[owner, 0]], d[E[owner, 1]]
    bad = np.zeros(E.shape[0], dtype=bool)
    for depth in range(EDGE_DEPTH + 1):
        if owner.size == 0:
            break
        length = np.sqrt(np.einsum("ij,ij->i", Q - P, Q - P))
        finite = np.isfinite(dP) & np.isfinite(dQ)
        free = finite & (dP + dQ > L * length)
        if depth == EDGE_DEPTH:                    # not certified at the finest piece: touching
            bad[owner[~free & finite]] = True
            break
        open_ = ~free & ~bad[owner]
        owner, P, Q, dP, dQ = owner[open_], P[open_], Q[open_], dP[open_], dQ[open_]
        M = np.ascontiguousarray(0.5 * (P + Q))
        dM = np.empty(M.shape[0])
        signed_distance(wall, M, dM, np.empty_like(M))
        hit = ~(dM > 0)
        bad[owner[hit]] = True
        go = ~hit
        owner = np.concatenate([owner[go], owner[go]])
        P, Q = np.concatenate([P[go], M[go]]), np.concatenate([M[go], Q[go]])
        dP, dQ = np.concatenate([dP[go], dM[go]]), np.concatenate([dM[go], dQ[go]])
    return np.flatnonzero(bad)


def crossings(walls, X: np.ndarray, faces: np.ndarray) -> int:
    """Vertices inside any wall, plus faces pierced by any convex obstacle, plus edges with free
    corners that dip into a wall of a kind in :data:`NONCONVEX_KINDS` (0 for a valid state)."""
    n = 0
    edges = None
    for w in walls:
        n += len(vertices_inside(w, X)) + len(faces_piercing(w, X, faces))
        if w.kind in NONCONVEX_KINDS:
            edges = mesh_edges(faces) if edges is None else edges
            n += len(edges_crossing(w, X, edges))
    return n

