"""Crossing checks: vertices inside walls, and faces that pierce convex obstacles.

A wall whose free side is convex (a plane, the inside of a channel, sphere or box) cannot be
crossed by a face whose three corners are free, so vertex checks are exact there.  A convex
*obstacle* (a sphere, box or post with the membrane outside) can poke through a face between its
corners: :func:`faces_piercing` tests each face against it, exactly for a sphere (the
point–triangle distance to the centre, :func:`solver.primitives.closest.closest_point`, which also
handles degenerate triangles), by the separating-axis test against the box's bounding
box for a box (exact without rounding, conservative with it), and on a barycentric lattice of
15 points per face for a post.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from solver.primitives.closest import closest_point
from solver.walls.distance import signed_distance
from solver.walls.shapes import BOX, SPHERE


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


def crossings(walls, X: np.ndarray, faces: np.ndarray) -> int:
    """Vertices inside any wall plus faces pierced by any convex obstacle (0 for a valid state)."""
    n = 0
    for w in walls:
        n += len(vertices_inside(w, X)) + len(faces_piercing(w, X, faces))
    return n

