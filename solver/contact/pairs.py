"""The membrane–membrane contact pass (docs/theory/many_cells.md §4).

Energy of k closed membranes in contact, U = Σ_a Σ_{i∈a} Σ_{b≠a} A_i φ_½(d_i^b), where d_i^b is the
distance of vertex i to the surface of cell b (the minimum over b's triangles: one term per vertex
and neighbouring cell, whichever Voronoi region of whichever triangle holds the closest point) and
φ_½ is the wall contact law (:func:`solver.walls.law.contact_law`) with half the adhesion W and half
the barrier strength: where two membranes face each other both sides count, so a contact patch of
area A_c costs −W A_c and the barrier per patch is the wall's.

Exact gradient of one term A_i φ(d), with c = Σ_k β_k v_k the closest point on triangle (v_0, v_1,
v_2) and n = (x_i − c)/d: ∂/∂x_i = A_i φ' n, ∂/∂v_k = −β_k A_i φ' n (the closest point moves with
the triangle; its optimality kills the variation of β), and φ ∂A_i/∂X, the area part, which the
solver's face pass adds like a tension (``weights``).  The forces on the vertex and on the triangle
sum to zero exactly (Σβ_k = 1): Newton's third law holds pair by pair.

Step filter: ``cap`` (N,) is min(δ, the distance of every pair closer than δ that the vertex is part
of, as the point or as a triangle vertex).  If every vertex moves by less than f/2 × its cap in a step
then no point–triangle distance drops below (1 − f) of its value (the distance is 1-Lipschitz in the
point and in each triangle vertex), and no distance at or beyond δ drops below (1 − f) δ: no vertex
reaches another membrane.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from solver.primitives.closest import closest_point
from solver.contact.grid import cell_key

#: most neighbouring cells a vertex can be within δ of at once
MAX_NEIGHBOURS = 16


@njit(cache=True, inline="always")
def _keep_nearest(p, t, b, d, w, T, cap, bo, bd, bt, bw, m):
    """Vertex ``p`` is at distance ``d`` < δ from triangle ``t`` of cell ``b`` (closest point's
    barycentric weights ``w``): lower the caps of p and of t's vertices to d, and keep t in the slots
    (bo, bd, bt, bw)[:m] of p's neighbouring cells if it is the nearest of cell b so far.  Returns the
    new slot count, or −1 when p has more than :data:`MAX_NEIGHBOURS` neighbouring cells."""
    if d < cap[p]:
        cap[p] = d
    for q in range(3):
        if d < cap[T[t, q]]:
            cap[T[t, q]] = d
    j = 0
    while j < m and bo[j] != b:
        j += 1
    if j == m:
        if m == MAX_NEIGHBOURS:
            return -1
        bo[m] = b
        bd[m] = np.inf
        m += 1
    if d < bd[j]:
        bd[j] = d
        bt[j] = t
        bw[j, 0], bw[j, 1], bw[j, 2] = w[0], w[1], w[2]
    return m


@njit(cache=True, inline="always")
def _emit_records(p, m, X, T, bo, bd, bt, bw, rec_p, rec_b, rec_t, rec_d, rec_w, rec_n, n):
    """Write vertex ``p``'s ``m`` kept pairs as records from index ``n`` on (those past the buffers'
    end are counted, not written); returns the new record count."""
    for j in range(m):
        if n < rec_p.shape[0]:
            t = bt[j]
            rec_p[n] = p
            rec_b[n] = bo[j]
            rec_t[n] = t
            rec_d[n] = bd[j]
            for q in range(3):
                rec_w[n, q] = bw[j, q]
            d = bd[j]
            for ax in range(3):
                c = bw[j, 0] * X[T[t, 0], ax] + bw[j, 1] * X[T[t, 1], ax] + bw[j, 2] * X[T[t, 2], ax]
                rec_n[n, ax] = (X[p, ax] - c) / d if d > 0.0 else 0.0
        n += 1
    return n


@njit(cache=True)
def contact_records(X, T, owner_v, owner_t, delta, origin, h, mask, dims, start, entries, entry_owner,
                    rec_p, rec_b, rec_t, rec_d, rec_w, rec_n, cap, only):
    """Narrow phase over the grid buckets: for every vertex p and every other cell b within δ
    (``only`` ≥ 0: only the pairs in which cell ``only`` takes part), one record (p, b, the closest triangle t, d, β (3,), n (3,)); ``cap`` (N,) lowered to the
    distance of every pair closer than δ (see the module).  Returns the number of records (more than
    the buffers hold: call again with larger ones) or −1 when a vertex has too many neighbours."""
    F = T.shape[0]
    seen = np.full(F, -1, dtype=np.int64)
    w = np.empty(3)
    bo = np.empty(MAX_NEIGHBOURS, dtype=np.int64)
    bd = np.empty(MAX_NEIGHBOURS)
    bt = np.empty(MAX_NEIGHBOURS, dtype=np.int64)
    bw = np.empty((MAX_NEIGHBOURS, 3))
    n = 0
    d2max = delta * delta
    # widened boxes: a cheap test before the exact distance (most bucket neighbours are far)
    box = np.empty((F, 6))
    for t in range(F):
        for ax in range(3):
            a0, a1, a2 = X[T[t, 0], ax], X[T[t, 1], ax], X[T[t, 2], ax]
            box[t, ax] = min(a0, a1, a2) - delta
            box[t, 3 + ax] = max(a0, a1, a2) + delta
    for p in range(X.shape[0]):
        px, py, pz = X[p, 0], X[p, 1], X[p, 2]
        ix = int(math.floor((X[p, 0] - origin[0]) / h))
        iy = int(math.floor((X[p, 1] - origin[1]) / h))
        iz = int(math.floor((X[p, 2] - origin[2]) / h))
        k = cell_key(ix, iy, iz, mask, dims)
        m = 0
        if k < 0:
            continue
        op = owner_v[p]
        for e in range(start[k], start[k + 1]):
            b = entry_owner[e]
            if b == op:
                continue
            t = entries[e]
            if seen[t] == p:
                continue
            seen[t] = p
            if only >= 0 and op != only and b != only:
                continue
            if (px < box[t, 0] or py < box[t, 1] or pz < box[t, 2] or px > box[t, 3] or py > box[t, 4]
                    or pz > box[t, 5]):
                continue
            d2, _ = closest_point(X[p], X[T[t, 0]], X[T[t, 1]], X[T[t, 2]], w)
            if d2 >= d2max:
                continue
            m = _keep_nearest(p, t, b, math.sqrt(d2), w, T, cap, bo, bd, bt, bw, m)
            if m < 0:
                return -1
        n = _emit_records(p, m, X, T, bo, bd, bt, bw, rec_p, rec_b, rec_t, rec_d, rec_w, rec_n, n)
    return n


@njit(cache=True)
def accumulate(rec_p, rec_b, rec_t, rec_d, rec_w, rec_n, T, owner_v, A, phi, dphi, ddphi, sw,
               force, weights, stiffness, switch, pair_force, pair_energy):
    """Forces (N, 3), area weights φ_i (N,), stiffness bounds (N,), friction switch sums (N,), the
    force on cell a from cell b ``pair_force`` (k, k, 3) and the energy of each pair of cells
    ``pair_energy`` (k, k) (row: the cell of the vertex) from the records and the law's values."""
    for r in range(rec_p.shape[0]):
        p = rec_p[r]
        t = rec_t[r]
        a = owner_v[p]
        b = rec_b[r]
        c = A[p] * dphi[r]
        for ax in range(3):
            f = c * rec_n[r, ax]
            force[p, ax] -= f
            pair_force[a, b, ax] -= f
            for q in range(3):
                g = rec_w[r, q] * f
                force[T[t, q], ax] += g
                pair_force[b, a, ax] += g
        weights[p] += phi[r]
        pair_energy[a, b] += A[p] * phi[r]
        kk = max(ddphi[r], 0.0)
        if dphi[r] > 0.0 and rec_d[r] > 0.0:
            kk += dphi[r] / rec_d[r]
        kk *= 2.0 * A[p]
        stiffness[p] += kk
        for q in range(3):
            stiffness[T[t, q]] += rec_w[r, q] * kk
        if sw[r] > 0.0:                        # (the law's S(x) rounds to −1e-16 just inside δ)
            switch[p] += sw[r]


@njit(cache=True)
def lagged_friction(rec_p, rec_t, rec_w, sw, T, A, V, xi_c, out):
    """out (N, 3) += ξ_c s(d) A_p Σ_k β_k V[t_k] for every record: the drive of the contact friction
    by the other membrane's velocity V (N, 3) at the closest point (the previous step's), so that the
    friction −ξ_c s A_p (v_p − v_c) acts on the relative velocity (its −ξ_c s A_p v_p part is in the
    friction diagonal)."""
    for r in range(rec_p.shape[0]):
        p = rec_p[r]
        t = rec_t[r]
        c = xi_c * sw[r] * A[p]
        if c <= 0.0:
            continue
        for ax in range(3):
            out[p, ax] += c * (rec_w[r, 0] * V[T[t, 0], ax] + rec_w[r, 1] * V[T[t, 1], ax]
                               + rec_w[r, 2] * V[T[t, 2], ax])


@njit(cache=True)
def candidate_pairs(X, T, owner_v, owner_t, reach, origin, h, mask, dims, start, entries, entry_owner,
                    out_p, out_t):
    """Every (vertex, triangle of another cell) pair closer than ``reach`` (the grid built for it),
    grouped by vertex in increasing order: the Verlet list of :func:`listed_records`.  Returns the
    number of pairs (more than the buffers hold: call again with larger ones)."""
    F = T.shape[0]
    seen = np.full(F, -1, dtype=np.int64)
    w = np.empty(3)
    r2 = reach * reach
    n = 0
    for p in range(X.shape[0]):
        px, py, pz = X[p, 0], X[p, 1], X[p, 2]
        ix = int(math.floor((px - origin[0]) / h))
        iy = int(math.floor((py - origin[1]) / h))
        iz = int(math.floor((pz - origin[2]) / h))
        k = cell_key(ix, iy, iz, mask, dims)
        if k < 0:
            continue
        op = owner_v[p]
        for e in range(start[k], start[k + 1]):
            if entry_owner[e] == op:
                continue
            t = entries[e]
            if seen[t] == p:
                continue
            seen[t] = p
            d2, _ = closest_point(X[p], X[T[t, 0]], X[T[t, 1]], X[T[t, 2]], w)
            if d2 < r2:
                if n < out_p.shape[0]:
                    out_p[n] = p
                    out_t[n] = t
                n += 1
    return n


@njit(cache=True)
def listed_records(X, T, owner_t, delta, cand_p, cand_t, rec_p, rec_b, rec_t, rec_d, rec_w, rec_n, cap):
    """:func:`contact_records` over a Verlet list (``cand_p`` grouped by vertex) instead of the grid:
    the same records and caps whenever the list holds every pair closer than δ."""
    w = np.empty(3)
    bo = np.empty(MAX_NEIGHBOURS, dtype=np.int64)
    bd = np.empty(MAX_NEIGHBOURS)
    bt = np.empty(MAX_NEIGHBOURS, dtype=np.int64)
    bw = np.empty((MAX_NEIGHBOURS, 3))
    n = 0
    d2max = delta * delta
    i = 0
    L = cand_p.shape[0]
    while i < L:
        p = cand_p[i]
        m = 0
        while i < L and cand_p[i] == p:
            t = cand_t[i]
            i += 1
            d2, _ = closest_point(X[p], X[T[t, 0]], X[T[t, 1]], X[T[t, 2]], w)
            if d2 >= d2max:
                continue
            m = _keep_nearest(p, t, owner_t[t], math.sqrt(d2), w, T, cap, bo, bd, bt, bw, m)
            if m < 0:
                return -1
        n = _emit_records(p, m, X, T, bo, bd, bt, bw, rec_p, rec_b, rec_t, rec_d, rec_w, rec_n, n)
    return n
