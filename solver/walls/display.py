"""Triangle meshes of walls for drawing (recordings, ParaView, pictures): ``display_mesh``.

``display_mesh(wall, lower, upper, resolution=48)`` → ``(vertices (M, 3) float64 [l], faces (K, 3) int32)``
of the wall's surface {d = 0} inside the box [lower, upper] (a wall is infinite or bounded; a
drawing is always finite).  Faces are oriented so that their normals (right-hand rule) point to
the free side (d > 0, where the membrane lives).

* :class:`~solver.walls.shapes.Plane`: the convex polygon where the plane cuts the box, fanned
  into triangles (exact: every point lies on the plane);
* :class:`~solver.walls.shapes.Cylinder`: a tube of ``resolution`` segments around, its vertices on
  the cylinder, over the axial span of the box; faces wholly outside the box are dropped;
* :class:`~solver.walls.shapes.Sphere`: a latitude–longitude sphere (vertices on the sphere), faces
  outside the box dropped;
* :class:`~solver.walls.shapes.Box`: the rounded box as a closed mesh: a ``resolution``-per-side
  lattice on each face of the outer box mapped to {x : dist(x, inner box) = rounding}
  (exact at every vertex);
* any other wall (:class:`~solver.walls.shapes.Grid`, a shape added later): marching tetrahedra on
  the signed distance sampled on a lattice of ``resolution`` points along the box's longest side
  (a Grid: also no coarser than its own samples where that stays ≤ 160 per side), the edge
  crossings linearly interpolated and then moved onto the zero set by two Newton steps
  x ← x − d ∇d/|∇d|² (a corner of a sliver face that would turn over keeps its interpolated
  position, within a small fraction of the lattice spacing of the surface); vertices shared between
  neighbouring tetrahedra are merged, so the mesh is consistent (each interior edge in two faces,
  oppositely oriented).

An empty drawing (the wall does not reach into the box) is ``(0, 3)``/``(0, 3)`` arrays.
"""
from __future__ import annotations

import math

import numpy as np

from solver.walls.distance import signed_distance
from solver.walls.shapes import BOX, CYLINDER, GRID, PLANE, SPHERE

#: the finest lattice the generic fallback builds along a side (a drawing, not a solver)
MAX_LATTICE = 160


def _box(lower, upper):
    lo = np.asarray(lower, dtype=np.float64).reshape(-1)
    hi = np.asarray(upper, dtype=np.float64).reshape(-1)
    if lo.shape != (3,) or hi.shape != (3,) or not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        raise ValueError(f"display_mesh: lower = {lower!r}, upper = {upper!r} are invalid: allowed are two "
                         f"points of 3 finite numbers")
    if not (hi > lo).all():
        raise ValueError(f"display_mesh: upper = {upper!r} is invalid: allowed is upper > lower ({lower!r}) in "
                         f"every coordinate")
    return lo, hi


def _empty():
    return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int32)


def _inside(X, lo, hi, tol):
    return ((X >= lo - tol) & (X <= hi + tol)).all(axis=-1)


def _keep_faces(V, F, lo, hi):
    """Faces whose centroid lies in the box, the unused vertices removed."""
    tol = 1e-9 * float(np.max(hi - lo))
    keep = _inside(V[F].mean(axis=1), lo, hi, tol)
    F = F[keep]
    if not len(F):
        return _empty()
    used = np.unique(F)
    new = np.full(len(V), -1, dtype=np.int64)
    new[used] = np.arange(len(used))
    return np.ascontiguousarray(V[used]), new[F].astype(np.int32)


def _orient(V, F, wall):
    """Flip faces whose normal points into the wall (the gradient of d gives the free side)."""
    if not len(F):
        return F
    c = V[F].mean(axis=1)
    d, g = np.empty(len(c)), np.empty((len(c), 3))
    signed_distance(wall, np.ascontiguousarray(c), d, g)
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    flip = np.einsum("ij,ij->i", n, g) < 0
    F = F.copy()
    F[flip] = F[flip][:, ::-1]
    return F


def _plane(wall, lo, hi):
    p, n = np.array(wall.point), np.array(wall.normal)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    s = (corners - p) @ n
    pts = []
    for a in range(8):
        for b in range(a + 1, 8):
            if bin(a ^ b).count("1") != 1:          # only the box's 12 edges
                continue
            if s[a] == 0.0:
                pts.append(corners[a])
            if (s[a] < 0) != (s[b] < 0) and s[a] != 0.0 and s[b] != 0.0:
                t = s[a] / (s[a] - s[b])
                pts.append(corners[a] + t * (corners[b] - corners[a]))
    if s[7] == 0.0:
        pts.append(corners[7])
    if len(pts) < 3:
        return _empty()
    P = np.unique(np.round(np.array(pts), 12), axis=0)
    if len(P) < 3:
        return _empty()
    c = P.mean(axis=0)
    u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(n, u)
    ang = np.arctan2((P - c) @ w, (P - c) @ u)
    P = P[np.argsort(ang)]
    P = P - np.outer((P - p) @ n, n)              # exactly on the plane (round-off of the cut)
    c = c - ((c - p) @ n) * n
    V = np.vstack([c, P])
    m = len(P)
    F = np.array([[0, 1 + i, 1 + (i + 1) % m] for i in range(m)], dtype=np.int32)
    return V, F


def _frame(axis):
    a = np.asarray(axis, dtype=float)
    u = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    return a, u, np.cross(a, u)


def _cylinder(wall, lo, hi, res):
    a, u, w = _frame(wall.axis)
    p = np.array(wall.point)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    t = (corners - p) @ a
    t0, t1 = float(t.min()), float(t.max())
    R = wall.radius
    n_around = max(int(res), 8)
    n_along = max(int(math.ceil((t1 - t0) / (2 * math.pi * R / n_around))), 1)
    phi = 2 * math.pi * np.arange(n_around) / n_around
    ts = np.linspace(t0, t1, n_along + 1)
    ring = R * (np.outer(np.cos(phi), u) + np.outer(np.sin(phi), w))
    V = (p + ts[:, None, None] * a + ring[None, :, :]).reshape(-1, 3)
    i = np.arange(n_along)[:, None] * n_around
    j = np.arange(n_around)[None, :]
    a0, a1 = i + j, i + (j + 1) % n_around
    b0, b1 = a0 + n_around, a1 + n_around
    F = np.concatenate([np.stack([a0, a1, b1], -1).reshape(-1, 3), np.stack([a0, b1, b0], -1).reshape(-1, 3)])
    return _keep_faces(V, F, lo, hi)


def _sphere(wall, lo, hi, res):
    c, R = np.array(wall.center), wall.radius
    n_lon = max(int(res), 8)
    n_lat = max(n_lon // 2, 4)
    th = math.pi * np.arange(1, n_lat) / n_lat
    ph = 2 * math.pi * np.arange(n_lon) / n_lon
    ring = np.stack([np.outer(np.sin(th), np.cos(ph)), np.outer(np.sin(th), np.sin(ph)),
                     np.outer(np.cos(th), np.ones(n_lon))], -1).reshape(-1, 3)
    V = c + R * np.vstack([[0.0, 0.0, 1.0], ring, [0.0, 0.0, -1.0]])
    top, bottom = 0, len(V) - 1
    j = np.arange(n_lon)
    F = [np.stack([np.full(n_lon, top), 1 + j, 1 + (j + 1) % n_lon], -1)]
    for r in range(n_lat - 2):
        a0 = 1 + r * n_lon + j
        a1 = 1 + r * n_lon + (j + 1) % n_lon
        F += [np.stack([a0, a0 + n_lon, a1 + n_lon], -1), np.stack([a0, a1 + n_lon, a1], -1)]
    last = 1 + (n_lat - 2) * n_lon
    F.append(np.stack([last + j, np.full(n_lon, bottom), last + (j + 1) % n_lon], -1))
    return _keep_faces(V, np.concatenate(F), lo, hi)


def _rounded_box(wall, lo, hi, res):
    L, U, r = np.array(wall.lower), np.array(wall.upper), wall.rounding
    il, iu = L + r, U - r                          # the inner box; the surface is {dist(x, inner) = r}
    n = max(int(res) // 4, 2)
    s = np.linspace(0.0, 1.0, n + 1)
    pts, faces = [], []
    for ax in range(3):
        b, c = (ax + 1) % 3, (ax + 2) % 3
        for side in (0, 1):
            Q = np.empty((n + 1, n + 1, 3))
            Q[..., ax] = U[ax] if side else L[ax]
            Q[..., b] = (L[b] + s * (U[b] - L[b]))[:, None]
            Q[..., c] = (L[c] + s * (U[c] - L[c]))[None, :]
            base = sum(len(p) for p in pts)
            pts.append(Q.reshape(-1, 3))
            k = np.arange(n)[:, None] * (n + 1) + np.arange(n)[None, :]
            quad = np.stack([k, k + n + 1, k + n + 2, k + 1], -1).reshape(-1, 4) + base
            faces += [quad[:, [0, 1, 2]], quad[:, [0, 2, 3]]]
    Q = np.concatenate(pts)
    key = np.round(Q / max(float(np.max(U - L)), 1e-300), 9)       # the faces' shared edges: one vertex
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    Q = Q[first]
    F = inv.reshape(-1)[np.concatenate(faces)]
    if r > 0:
        C = np.clip(Q, il, iu)
        D = Q - C
        Q = C + r * D / np.linalg.norm(D, axis=1)[:, None]
    F = F[(F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])]
    V, F = _keep_faces(Q, F, lo, hi)
    return V, _orient(V, F, wall)


# -- the generic fallback: marching tetrahedra -----------------------------------------------------
#: the six tetrahedra of a cube around its main diagonal (corner k at offset ((k>>2)&1, (k>>1)&1, k&1))
_TETS = np.array([[0, 1, 3, 7], [0, 3, 2, 7], [0, 2, 6, 7], [0, 6, 4, 7], [0, 4, 5, 7], [0, 5, 1, 7]])
_OFFS = np.array([[(k >> 2) & 1, (k >> 1) & 1, k & 1] for k in range(8)])


def _lattice(wall, lo, hi, res):
    n = max(int(res), 4)
    if wall.kind == GRID:                       # at least as fine as the samples, within MAX_LATTICE
        span = (hi - lo) / np.array(wall.spacing)
        n = int(min(max(n, math.ceil(float(span.max())) + 1), MAX_LATTICE))
    h = float(np.max(hi - lo)) / (n - 1)
    counts = np.maximum(np.ceil((hi - lo) / h).astype(int) + 1, 2)
    axes = [np.linspace(lo[k], hi[k], counts[k]) for k in range(3)]
    return axes


def _project(wall, X, steps=2):
    d, g = np.empty(len(X)), np.empty((len(X), 3))
    for _ in range(steps):
        signed_distance(wall, np.ascontiguousarray(X), d, g)
        g2 = np.einsum("ij,ij->i", g, g)
        ok = np.isfinite(d) & (g2 > 1e-12)
        X[ok] -= (d[ok] / g2[ok])[:, None] * g[ok]
    return X


def marching_tetrahedra(wall, lower, upper, resolution: int = 48):
    """The zero set of ``wall``'s signed distance inside [lower, upper] by marching tetrahedra
    (any wall type; see the module docstring): ``(vertices (M, 3) float64, faces (K, 3) int32)``."""
    lo, hi = _box(lower, upper)
    if wall.kind == GRID:                       # beyond its samples a Grid is no wall: nothing to draw there
        o, h = np.array(wall.origin), np.array(wall.spacing)
        lo, hi = np.maximum(lo, o), np.minimum(hi, o + h * (np.array(wall.values.shape) - 1))
        if not (hi > lo).all():
            return _empty()
    ax = _lattice(wall, lo, hi, resolution)
    shape = tuple(len(a) for a in ax)
    P = np.stack(np.meshgrid(*ax, indexing="ij"), -1).reshape(-1, 3)
    d, g = np.empty(len(P)), np.empty((len(P), 3))
    signed_distance(wall, np.ascontiguousarray(P), d, g)
    finite = np.isfinite(d)                                   # an infinite d is no crossing: skipped below
    d = np.where(d == 0.0, 1e-300, d)                          # a sample on the surface counts as free
    neg = finite & (d < 0)
    ids = np.arange(len(P)).reshape(shape)
    cube = ids[:-1, :-1, :-1].reshape(-1)
    strides = np.array([shape[1] * shape[2], shape[2], 1])
    corner = cube[:, None] + _OFFS @ strides                  # (C, 8) global lattice ids
    mixed = neg[corner].any(axis=1) & ~neg[corner].all(axis=1) & finite[corner].all(axis=1)
    corner = corner[mixed]
    if not len(corner):
        return _empty()
    T = corner[:, _TETS].reshape(-1, 4)                       # (C·6, 4)
    s = neg[T]
    cnt = s.sum(axis=1)
    T, s, cnt = T[(cnt > 0) & (cnt < 4)], s[(cnt > 0) & (cnt < 4)], cnt[(cnt > 0) & (cnt < 4)]
    tris = []
    # one corner alone on its side (cnt 1 or 3): one triangle on the three edges from it
    one = (cnt == 1) | (cnt == 3)
    if one.any():
        Ts, ss = T[one], s[one]
        lone_is_neg = (cnt[one] == 1)
        lone = np.where(lone_is_neg[:, None], ss, ~ss)
        k = np.argmax(lone, axis=1)
        others = np.array([[j for j in range(4) if j != i] for i in range(4)])[k]
        a = Ts[np.arange(len(Ts)), k]
        b = Ts[np.arange(len(Ts))[:, None], others]
        tris.append((np.stack([np.stack([a, b[:, m]], -1) for m in range(3)], 1), a, lone_is_neg))
    two = cnt == 2
    if two.any():
        Ts, ss = T[two], s[two]
        order = np.argsort(~ss, axis=1, kind="stable")        # the two negative corners first
        q = Ts[np.arange(len(Ts))[:, None], order]
        n0, n1, p0, p1 = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
        quad = np.stack([np.stack([n0, p0], -1), np.stack([n0, p1], -1), np.stack([n1, p1], -1),
                         np.stack([n1, p0], -1)], 1)
        tris.append((quad[:, [0, 1, 2]], n0, np.ones(len(n0), bool)))
        tris.append((quad[:, [0, 2, 3]], n0, np.ones(len(n0), bool)))
    edges = np.concatenate([t[0] for t in tris])              # (K, 3, 2) lattice-edge endpoints
    ref = np.concatenate([t[1] for t in tris])                # a corner of the tet on one side
    ref_neg = np.concatenate([t[2] for t in tris])
    e = np.sort(edges.reshape(-1, 2), axis=1)
    uniq, inv = np.unique(e, axis=0, return_inverse=True)
    da, db = d[uniq[:, 0]], d[uniq[:, 1]]
    t = da / (da - db)
    V0 = P[uniq[:, 0]] + t[:, None] * (P[uniq[:, 1]] - P[uniq[:, 0]])
    F = inv.reshape(-1, 3).astype(np.int64)
    # orientation: the normal points away from the wall side (d < 0) toward the free side, decided on the
    # triangle through the edges' midpoints (never degenerate, whatever the interpolated positions)
    M = 0.5 * (P[uniq[:, 0]] + P[uniq[:, 1]])
    towards_ref = np.einsum("ij,ij->i", _normals(M, F), P[ref] - M[F[:, 0]]) > 0
    flip = towards_ref == ref_neg
    F[flip] = F[flip][:, ::-1]
    V = _project(wall, V0.copy())
    # a sliver (lattice samples close to the surface) can turn over when its corners move onto the zero
    # set: those corners keep their interpolated positions, so the orientation stays consistent
    n0 = _normals(M, F)
    for _ in range(4):
        turned = np.einsum("ij,ij->i", _normals(V, F), n0) < 0
        if not turned.any():
            break
        back = np.unique(F[turned])
        V[back] = V0[back]
    return V, F.astype(np.int32)


def _normals(V, F):
    return np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])


def display_mesh(wall, lower, upper, resolution: int = 48):
    """``(vertices (M, 3) float64 [l], faces (K, 3) int32)`` drawing ``wall`` inside the box
    [``lower``, ``upper``] (see the module docstring); ``resolution`` (an integer ≥ 4): segments
    around a cylinder or sphere, lattice points along the box's longest side for the fallback."""
    if isinstance(resolution, bool) or not isinstance(resolution, (int, np.integer)) or resolution < 4:
        raise ValueError(f"display_mesh: resolution = {resolution!r} is invalid: allowed is an integer >= 4")
    lo, hi = _box(lower, upper)
    kind = getattr(wall, "kind", None)
    if kind == PLANE:
        V, F = _plane(wall, lo, hi)
    elif kind == CYLINDER:
        V, F = _cylinder(wall, lo, hi, resolution)
    elif kind == SPHERE:
        V, F = _sphere(wall, lo, hi, resolution)
    elif kind == BOX:
        V, F = _rounded_box(wall, lo, hi, resolution)
        return np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(F, dtype=np.int32)
    else:
        if not hasattr(wall, "params"):
            raise ValueError(f"display_mesh: wall = {wall!r} is invalid: allowed is a solver wall (Plane, Cylinder, "
                             f"Sphere, Box, Grid or another shape with a signed distance)")
        return marching_tetrahedra(wall, lo, hi, resolution)
    F = _orient(V, F, wall)
    return np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(F, dtype=np.int32)


def display_box(wall, cell_lower, cell_upper, margin: float):
    """The box [lower, upper] a recording draws ``wall`` in: a bounded wall (Sphere, Box, Grid) whole
    (its own extent, padded by 1 % ), an unbounded one (Plane, Cylinder, any other) around the cell's
    bounding box [cell_lower, cell_upper] widened by ``margin`` [l] on every side."""
    lo = np.asarray(cell_lower, dtype=float) - margin
    hi = np.asarray(cell_upper, dtype=float) + margin
    kind = getattr(wall, "kind", None)
    if kind == SPHERE:
        c, r = np.array(wall.center), wall.radius
        lo, hi = c - 1.01 * r, c + 1.01 * r
    elif kind == BOX:
        L, U = np.array(wall.lower), np.array(wall.upper)
        pad = 0.01 * (U - L)
        lo, hi = L - pad, U + pad
    elif kind == GRID:
        o, h = np.array(wall.origin), np.array(wall.spacing)
        lo, hi = o, o + h * (np.array(wall.values.shape) - 1)
    return lo, hi


def bounded(wall) -> bool:
    """Whether :func:`display_box` draws ``wall`` whole (it then never needs redrawing as the cell moves)."""
    return getattr(wall, "kind", None) in (SPHERE, BOX, GRID)
