"""How vertices move: Lagrangian (with the membrane) or ALE (normal motion + rigid drift).

The shape of the membrane changes only through the normal velocity v_n = v·n; the tangential
velocity is membrane flow, which turnover lets proceed without changing the shape (docs/theory/model.md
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

from solver.mesh.sym3 import sym3_cofactors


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
    normalise_sums(out, out)


@njit(cache=True)
def normalise_sums(vsum, out):
    """Unit vertex normals (N, 3) into ``out`` from their sums Σ_{T∋i} N_T (may be the same array)."""
    for v in range(vsum.shape[0]):
        nn = math.sqrt(vsum[v, 0] * vsum[v, 0] + vsum[v, 1] * vsum[v, 1] + vsum[v, 2] * vsum[v, 2])
        out[v, 0] = vsum[v, 0] / nn
        out[v, 1] = vsum[v, 1] / nn
        out[v, 2] = vsum[v, 2] / nn


@njit(cache=True)
def _ale_velocity(X, F, v, A, n, out):
    vertex_normals(X, F, n)
    _ale_fit(v, A, n, n, False, out)


@njit(cache=True)
def _ale_fit(v, A, src, n, normalise, out):
    """The rigid-drift fit and w; n = src, or src normalised row by row into n (``normalise``)."""
    g00 = g01 = g02 = g11 = g12 = g22 = 0.0
    r0 = r1 = r2 = 0.0
    for i in range(v.shape[0]):
        nx, ny, nz = src[i, 0], src[i, 1], src[i, 2]
        if normalise:
            inv = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz)
            nx *= inv
            ny *= inv
            nz *= inv
            n[i, 0] = nx
            n[i, 1] = ny
            n[i, 2] = nz
        vn = v[i, 0] * nx + v[i, 1] * ny + v[i, 2] * nz
        a = A[i]
        g00 += a * nx * nx
        g01 += a * nx * ny
        g02 += a * nx * nz
        g11 += a * ny * ny
        g12 += a * ny * nz
        g22 += a * nz * nz
        r0 += a * vn * nx
        r1 += a * vn * ny
        r2 += a * vn * nz
    # U = G⁻¹ r for the symmetric 3×3 Gram matrix G (cofactor inverse)
    c00, c01, c02, c11, c12, c22, det = sym3_cofactors(g00, g01, g02, g11, g12, g22)
    ux = (c00 * r0 + c01 * r1 + c02 * r2) / det
    uy = (c01 * r0 + c11 * r1 + c12 * r2) / det
    uz = (c02 * r0 + c12 * r1 + c22 * r2) / det
    for i in range(v.shape[0]):
        nx, ny, nz = n[i, 0], n[i, 1], n[i, 2]
        vn = v[i, 0] * nx + v[i, 1] * ny + v[i, 2] * nz
        un = ux * nx + uy * ny + uz * nz
        out[i, 0] = vn * nx + ux - un * nx
        out[i, 1] = vn * ny + uy - un * ny
        out[i, 2] = vn * nz + uz - un * nz


def ale_mesh_velocity(X, F, v, A, normals_buffer, out=None, normal_sums=None) -> np.ndarray:
    """Mesh velocity w (N, 3) of the ALE scheme for material velocity ``v`` and vertex areas ``A``.

    ``normals_buffer`` (N, 3) receives the vertex normals; ``out`` (N, 3) the result (allocated if None).
    ``normal_sums`` (N, 3): Σ_{T∋i} N_T of ``X`` (the ``vsum`` of :func:`solver.mesh.geometry.face_pass`),
    which saves the pass over the faces.
    """
    if out is None:
        out = np.empty_like(v)
    if normal_sums is None:
        _ale_velocity(X, F, v, A, normals_buffer, out)
    else:
        _ale_fit(v, A, normal_sums, normals_buffer, True, out)
    return out
