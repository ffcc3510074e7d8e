"""How vertices move: Lagrangian (with the membrane) or ALE (normal motion + rigid drift).

The shape of the membrane changes only through the normal velocity v_n = v·n; the tangential
velocity is membrane flow, which turnover lets proceed without changing the shape (physics.md
§1.1).  Tension is attached to the cell frame and no material field is carried by the vertices
(§2.6), so the vertices need not follow the material.  Lagrangian vertices (the paper's scheme,
x += dt·v) drift from the front to the rear of a migrating cell at the cell-frame surface speed
(3/2)V sin θ: triangles grow at the front and shrink at the rear, and the explicit stability
limit (∝ l_min²) falls until the run flickers — the paper answers this with dynamic remeshing.

The ALE option moves vertex i with

    w_i = v_n,i n_i + (I − n_i n_iᵀ) U,     U = argmin_U Σ_i A_i (v_n,i − U·n_i)²,

i.e. the normal velocity (so the shape evolves exactly as in the Lagrangian scheme, to first
order in dt) plus the tangential part of the rigid translation U that best explains v_n.  For a
translating shape w = U: the mesh is carried along rigidly and keeps its quality indefinitely.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def vertex_normals(X, F, out):
    """Area-weighted unit vertex normals (sum of unnormalised face normals), (N, 3) into ``out``."""
    out[:] = 0.0
    for t in range(F.shape[0]):
        i, j, k = F[t, 0], F[t, 1], F[t, 2]
        ax, ay, az = X[j, 0] - X[i, 0], X[j, 1] - X[i, 1], X[j, 2] - X[i, 2]
        bx, by, bz = X[k, 0] - X[i, 0], X[k, 1] - X[i, 1], X[k, 2] - X[i, 2]
        nx = ay * bz - az * by
        ny = az * bx - ax * bz
        nz = ax * by - ay * bx
        for v in (i, j, k):
            out[v, 0] += nx
            out[v, 1] += ny
            out[v, 2] += nz
    for v in range(X.shape[0]):
        nn = math.sqrt(out[v, 0] ** 2 + out[v, 1] ** 2 + out[v, 2] ** 2)
        out[v, 0] /= nn
        out[v, 1] /= nn
        out[v, 2] /= nn


def ale_mesh_velocity(X, F, v, A, normals_buffer) -> np.ndarray:
    """Mesh velocity w (N, 3) of the ALE scheme for material velocity ``v`` and vertex areas ``A``."""
    n = normals_buffer
    vertex_normals(X, F, n)
    vn = np.einsum("ij,ij->i", v, n)
    gram = np.einsum("i,ij,ik->jk", A, n, n)
    U = np.linalg.solve(gram, (A * vn) @ n)
    return vn[:, None] * n + (U - (n @ U)[:, None] * n)
