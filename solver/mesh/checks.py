"""Validity checks for user-supplied meshes.

Every check raises :class:`solver.errors.MeshError` naming the offending face, edge or vertex,
so a user can find the defect.  The checks are (docs/theory/numerics.md §1.3, issue #2):

* arrays: shapes (N, 3) / (F, 3), finite coordinates, integer indices in range, no face
  repeating a vertex, no unused vertex;
* combinatorics: every edge shared by exactly two faces with opposite orientation (closed,
  oriented, edge-manifold), every vertex link a single cycle (vertex-manifold), one connected
  component, Euler characteristic 2 for a closed cell surface (0 for a periodic patch);
* geometry: no degenerate face, no face folded back against its neighbours, positive enclosed
  volume (outward orientation) for closed surfaces.
"""
from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from solver.errors import MeshError
from solver.mesh.topology import half_edges


def check_arrays(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(vertices float64 (N,3), faces int64 (F,3))`` or raise :class:`MeshError`."""
    try:
        v = np.asarray(vertices)
    except ValueError as e:                       # ragged nested lists
        raise MeshError(f"vertices must be an (N, 3) array of real numbers: {e}") from None
    try:
        f = np.asarray(faces)
    except ValueError as e:
        raise MeshError(f"faces must be an (F, 3) array of vertex indices: {e}") from None
    if np.iscomplexobj(v):
        raise MeshError(f"vertices must be real numbers, got dtype {v.dtype}")
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 4:
        raise MeshError(f"vertices must have shape (N, 3) with N >= 4, got {v.shape}")
    if not np.issubdtype(v.dtype, np.number):
        raise MeshError(f"vertices must be numeric, got dtype {v.dtype}")
    v = np.ascontiguousarray(v, dtype=np.float64)
    bad = np.flatnonzero(~np.isfinite(v).all(axis=1))
    if bad.size:
        raise MeshError(f"vertex {bad[0]} has a non-finite coordinate {v[bad[0]].tolist()}")
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] < 4:
        raise MeshError(f"faces must have shape (F, 3) with F >= 4, got {f.shape}")
    if not np.issubdtype(f.dtype, np.integer):
        if np.issubdtype(f.dtype, np.floating) and np.all(f == np.round(f)):
            f = f.astype(np.int64)
        else:
            raise MeshError(f"faces must hold integer vertex indices, got dtype {f.dtype}")
    f = np.ascontiguousarray(f, dtype=np.int64)
    n = v.shape[0]
    out = np.flatnonzero(((f < 0) | (f >= n)).any(axis=1))
    if out.size:
        raise MeshError(f"face {out[0]} = {f[out[0]].tolist()} has a vertex index outside [0, {n - 1}]")
    rep = np.flatnonzero((f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0]))
    if rep.size:
        raise MeshError(f"face {rep[0]} = {f[rep[0]].tolist()} repeats a vertex")
    used = np.zeros(n, dtype=bool)
    used[f.reshape(-1)] = True
    if not used.all():
        raise MeshError(f"vertex {np.flatnonzero(~used)[0]} is not used by any face")
    return v, f


def check_combinatorics(faces: np.ndarray, n_vertices: int, expected_euler: int = 2) -> None:
    """Closed, oriented, connected 2-manifold with the given Euler characteristic."""
    start, end, opposite, face, _ = half_edges(faces)
    directed = start * n_vertices + end
    order = np.argsort(directed, kind="stable")
    dup = np.flatnonzero(directed[order][1:] == directed[order][:-1])
    if dup.size:
        h = order[dup[0]]
        raise MeshError(
            f"half-edge {start[h]}->{end[h]} occurs in faces {face[order[dup[0]]]} and "
            f"{face[order[dup[0] + 1]]}: inconsistent orientation or non-manifold edge")
    undirected = np.minimum(start, end) * n_vertices + np.maximum(start, end)
    keys, counts = np.unique(undirected, return_counts=True)
    if (counts != 2).any():
        k = keys[np.flatnonzero(counts != 2)[0]]
        i, j = divmod(int(k), n_vertices)
        c = int(counts[np.flatnonzero(counts != 2)[0]])
        what = "a boundary edge (the mesh is open)" if c == 1 else "shared by more than two faces"
        raise MeshError(f"edge ({i}, {j}) is {what}: {c} face(s) use it")
    # Vertex manifoldness: around vertex v the map a -> b over faces (v, a, b) must be one cycle.
    _check_vertex_fans(start, end, opposite, n_vertices)
    adj = coo_matrix((np.ones(start.size), (start, end)), shape=(n_vertices, n_vertices))
    n_comp, labels = connected_components(adj, directed=False)
    if n_comp != 1:
        raise MeshError(f"mesh has {n_comp} connected components; vertex "
                        f"{int(np.flatnonzero(labels != labels[0])[0])} is not connected to vertex 0")
    chi = n_vertices - keys.size + faces.shape[0]
    if chi != expected_euler:
        raise MeshError(f"Euler characteristic V - E + F = {chi}, expected {expected_euler} "
                        f"({'a sphere-like closed surface' if expected_euler == 2 else 'a periodic patch'})")


def _check_vertex_fans(start, end, opposite, n_vertices) -> None:
    # For the half-edge v->a in face (v, a, b), "next" around v is a -> b.  Count how many
    # half-edges leave each vertex and walk the cycle from one of them.
    order = np.argsort(start, kind="stable")
    s, a, b = start[order], end[order], opposite[order]
    ptr = np.searchsorted(s, np.arange(n_vertices + 1))
    for v in range(n_vertices):
        lo, hi = ptr[v], ptr[v + 1]
        succ = dict(zip(a[lo:hi].tolist(), b[lo:hi].tolist()))
        first = a[lo]
        cur, steps = succ[first], 1
        while cur != first and steps <= hi - lo:
            cur = succ.get(cur, first)
            steps += 1
        if steps != hi - lo:
            raise MeshError(f"vertex {v} is non-manifold: its incident faces form more than one fan")


def check_geometry(vertices: np.ndarray, faces: np.ndarray, face_shifts=None, closed: bool = True) -> None:
    """No degenerate or folded faces; outward orientation (positive volume) for closed meshes."""
    p = vertices[faces]
    if face_shifts is not None:
        p = p + face_shifts
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    dbl_area = np.linalg.norm(n, axis=1)
    edge2 = np.stack([((p[:, (c + 1) % 3] - p[:, c]) ** 2).sum(axis=1) for c in range(3)], axis=1)
    scale = edge2.max(axis=1)
    degenerate = np.flatnonzero(dbl_area <= 1e-8 * scale)
    if degenerate.size:
        f = degenerate[0]
        raise MeshError(f"face {f} = {faces[f].tolist()} is degenerate (area {0.5 * dbl_area[f]:.3g}, "
                        f"longest edge {np.sqrt(scale[f]):.3g})")
    unit = n / dbl_area[:, None]
    # A face folded back onto a neighbour (an inverted fan, a tangled patch) makes the two
    # normals across their shared edge nearly opposite; smooth or even coarse closed surfaces
    # (a tetrahedron: cos = -1/3) stay above the threshold.
    start, end, _, face, _ = half_edges(faces)
    key = np.minimum(start, end) * vertices.shape[0] + np.maximum(start, end)
    order = np.argsort(key, kind="stable")
    f1, f2 = face[order[0::2]], face[order[1::2]]
    cosang = np.einsum("ij,ij->i", unit[f1], unit[f2])
    folded = np.flatnonzero(cosang < -0.5)
    if folded.size:
        e = folded[0]
        raise MeshError(f"face {f2[e]} = {faces[f2[e]].tolist()} is inverted: it folds back onto face "
                        f"{f1[e]} (angle between normals {np.degrees(np.arccos(cosang[e])):.0f} deg)")
    if closed:
        volume = np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0
        if volume <= 0:
            raise MeshError(f"enclosed volume is {volume:.6g} <= 0: faces must be counter-clockwise seen "
                            f"from outside (reverse them with faces[:, ::-1])")
