"""Combinatorial structure derived from a face list: edges, their opposite vertices, adjacency.

All arrays are plain numpy so the numba kernels in :mod:`solver.mesh.geometry` can take them directly.
The topology depends only on ``faces``; it is rebuilt after remeshing and reused between steps.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class Topology:
    """Edge and adjacency tables of an oriented, closed triangle mesh.

    Attributes
    ----------
    n_vertices : int
    faces : (F, 3) int64
    edges : (E, 2) int64
        Undirected edges ``(i, j)`` with ``i < j``.
    edge_opposite : (E, 2) int64
        For edge ``(i, j)``: ``k``, the third vertex of the face that contains the directed
        half-edge ``i -> j``, and ``l``, the third vertex of the face containing ``j -> i``.
        This is the quad ``(i, j, k, l)`` used by the dihedral angle (docs/theory/model.md §2.1).
    edge_faces : (E, 2) int64
        The two faces: the one with ``i -> j`` first, the one with ``j -> i`` second.
    edge_face_corner : (E, 2) int64
        Corner index (0..2) of ``i`` in ``edge_faces[:, 0]`` and of ``j`` in ``edge_faces[:, 1]``
        (the start vertex of each half-edge); needed to read periodic corner shifts.
    neighbor_ptr, neighbor_idx : CSR arrays
        Sorted one-ring neighbours of each vertex, the vertex itself included
        (the sparsity pattern of every vertex-coupled operator).
    """

    n_vertices: int
    faces: np.ndarray
    edges: np.ndarray
    edge_opposite: np.ndarray
    edge_faces: np.ndarray
    edge_face_corner: np.ndarray
    neighbor_ptr: np.ndarray
    neighbor_idx: np.ndarray

    @property
    def n_edges(self) -> int:
        return int(self.edges.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    @property
    def euler_characteristic(self) -> int:
        return self.n_vertices - self.n_edges + self.n_faces

    def valence(self) -> np.ndarray:
        """Number of edges at each vertex, shape (N,)."""
        return np.diff(self.neighbor_ptr) - 1


def half_edges(faces: np.ndarray):
    """Directed half-edges of every face corner.

    Returns ``(start, end, opposite, face, corner)``, each shape (3F,): corner ``c`` of face ``f``
    contributes ``faces[f, c] -> faces[f, (c+1)%3]`` with opposite vertex ``faces[f, (c+2)%3]``.
    """
    n_f = faces.shape[0]
    start = faces.reshape(-1)
    end = faces[:, [1, 2, 0]].reshape(-1)
    opposite = faces[:, [2, 0, 1]].reshape(-1)
    face = np.repeat(np.arange(n_f, dtype=np.int64), 3)
    corner = np.tile(np.arange(3, dtype=np.int64), n_f)
    return start, end, opposite, face, corner


def build_topology(faces: np.ndarray, n_vertices: int) -> Topology:
    """Build the edge tables of a closed oriented mesh.

    Assumes the mesh has already passed :func:`solver.mesh.checks.check_combinatorics`
    (every undirected edge is shared by exactly two faces with opposite orientations).
    """
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    start, end, opposite, face, corner = half_edges(faces)
    forward = start < end
    # Pair each forward half-edge i->j (i<j) with its twin j->i by sorting undirected keys.
    key = np.minimum(start, end) * n_vertices + np.maximum(start, end)
    order = np.lexsort((~forward, key))          # per key: forward half-edge first, then its twin
    fwd, bwd = order[0::2], order[1::2]
    edges = np.stack([start[fwd], end[fwd]], axis=1)
    edge_opposite = np.stack([opposite[fwd], opposite[bwd]], axis=1)
    edge_faces = np.stack([face[fwd], face[bwd]], axis=1)
    edge_face_corner = np.stack([corner[fwd], corner[bwd]], axis=1)

    # One-ring neighbour lists (self included), sorted, as CSR.
    rows = np.concatenate([edges[:, 0], edges[:, 1], np.arange(n_vertices)])
    cols = np.concatenate([edges[:, 1], edges[:, 0], np.arange(n_vertices)])
    order = np.lexsort((cols, rows))
    rows, cols = rows[order], cols[order]
    neighbor_ptr = np.zeros(n_vertices + 1, dtype=np.int64)
    np.add.at(neighbor_ptr, rows + 1, 1)
    neighbor_ptr = np.cumsum(neighbor_ptr)
    return Topology(n_vertices=int(n_vertices), faces=faces, edges=edges, edge_opposite=edge_opposite,
                    edge_faces=edge_faces, edge_face_corner=edge_face_corner,
                    neighbor_ptr=neighbor_ptr, neighbor_idx=cols.astype(np.int64))
