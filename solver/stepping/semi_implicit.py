"""Linearly implicit (semi-implicit) step: a normal-mode stabilizer that lifts the explicit dt limit.

Explicit Euler is limited by the stiffest mesh-scale normal modes, dt < 2/λ_max(A⁻¹H) ∝ ξl⁴/κ
(docs/theory/model.md §6).  The semi-implicit step (docs/theory/model.md §2.5, docs/theory/numerics.md §3.2) solves, for the
normal velocity a_i = v_i·n_i,

    (d + Δt S') a = d a_e,        S' = Πᵀ S̃ Π,    S̃_ij = S_ij (n_i·n_j),
    S = Γ_s L + κ L D⁻¹ L,

where a_e is the normal component of the ordinary (explicit) velocity, d_i the normal-normal
diagonal of the dissipation matrix (ξA_i without viscosity, where the formula is then exactly
``(ξD + Δt P_n S P_n) v = F``), L the cotangent Laplacian (weights ½(cot α + cot β)), D the vertex
areas and Γ_s = max(max_i Γ_i, 0).  At a flat patch S is the exact Hessian of tension + Jülicher
bending (docs/theory/numerics.md §3.1), so the step is stable whenever S' ≥ H/2 mode-wise, far above the
explicit limit.  The tangential velocity is left as it is (an isotropic S would damp the Marangoni
flow, docs/theory/numerics.md §3.2).

Π removes from a the normal components of rigid translations, a_i = n_i·U, which H annihilates
too: the stabilizer then leaves a translating cell alone, so steady migration carries no Δt bias.
(Without the deflation the normal field of a translation is an l = 1 mode that S̃ damps by
1/(1 + 4Γ_sΔt/(ξR²)): 5 % at 10× the explicit limit on the migration preset.)

The system is SPD; it is solved by CG in numba, warm-started from the previous step's correction
and preconditioned by a *lagged* sparse factor (:func:`build_factor`: L D Lᵀ of d + Δt S on a
minimum-degree order, small entries dropped) of the system at an earlier geometry, combined with the
deflation exactly (:func:`_precondition`): 2–3 iterations at 10–100× the explicit limit, against
≈ 25–90 with Jacobi (still available, ``preconditioner="jacobi"``).  The factor is rebuilt with every
new stabilizer (each remesh that changes the topology) and once the iterations beyond its first
solve add up to :data:`FACTOR_REBUILD_EXCESS`; it is a deterministic function of
:attr:`NormalStabilizer.reference` (checkpointed), so resumed runs repeat the same iterates.
The CG runs on the scalar matrix L̂_ij = L_ij (n_i·n_j) (off the diagonal; L̂_ii = L_ii − n_i·(L n)_i),
formed once per step, with the deflation's 3-vector carried from the search-direction update, so an iteration costs two scalar sparse products and four
vector passes (the field form n·L(n a), three components per product, remains as :func:`_operator`
for reference and tests); it is 2–3× cheaper per iteration at the same iterates up to round-off.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from solver.mesh.geometry import cot_weight
from solver.stepping.mesh_motion import vertex_normals
from solver.mesh.sym3 import sym3_cofactors


@njit(cache=True)
def _edge_slots(ptr, idx, E):
    """CSR slots of (i, j), (j, i) for every edge and of (i, i) for every vertex."""
    n = ptr.shape[0] - 1
    ij = np.empty(E.shape[0], np.int64)
    ji = np.empty(E.shape[0], np.int64)
    dg = np.empty(n, np.int64)
    for i in range(n):
        for s in range(ptr[i], ptr[i + 1]):
            if idx[s] == i:
                dg[i] = s
    for e in range(E.shape[0]):
        i, j = E[e, 0], E[e, 1]
        for s in range(ptr[i], ptr[i + 1]):
            if idx[s] == j:
                ij[e] = s
        for s in range(ptr[j], ptr[j + 1]):
            if idx[s] == i:
                ji[e] = s
    return ij, ji, dg


@njit(cache=True)
def _cot_laplacian(X, E, O, ij, ji, dg, data):
    """Cotangent Laplacian L (positive semidefinite, row sums 0) into the CSR ``data``."""
    data[:] = 0.0
    for e in range(E.shape[0]):
        i, j = E[e, 0], E[e, 1]
        w = cot_weight(X, i, j, O[e, 0], O[e, 1])
        data[ij[e]] -= w
        data[ji[e]] -= w
        data[dg[i]] += w
        data[dg[j]] += w


@njit(cache=True)
def _assemble_with_areas(X, E, O, EF, dbl, n, ij, ji, dg, data, lh):
    """L (into ``data``) and the scalar L̂ (into ``lh``, :func:`_normal_laplacian_scalar`'s) in one edge pass,
    the cotangents taken as (u·v)/|u×v| with |u×v| = ``dbl`` (F,), twice the face areas of ``X`` (the face
    pass has them); EF: (E, 2) the faces holding the opposite vertices ``O``.  L̂_ii = Σ_j w_ij n_i·n_j."""
    for i in range(dg.shape[0]):
        data[dg[i]] = 0.0
        lh[dg[i]] = 0.0
    for e in range(E.shape[0]):
        i, j = E[e, 0], E[e, 1]
        w = 0.0
        for side in range(2):
            m = O[e, side]
            ux, uy, uz = X[i, 0] - X[m, 0], X[i, 1] - X[m, 1], X[i, 2] - X[m, 2]
            vx, vy, vz = X[j, 0] - X[m, 0], X[j, 1] - X[m, 1], X[j, 2] - X[m, 2]
            w += 0.5 * (ux * vx + uy * vy + uz * vz) / dbl[EF[e, side]]
        c = w * (n[i, 0] * n[j, 0] + n[i, 1] * n[j, 1] + n[i, 2] * n[j, 2])
        data[ij[e]] = -w
        data[ji[e]] = -w
        data[dg[i]] += w
        data[dg[j]] += w
        lh[ij[e]] = -c
        lh[ji[e]] = -c
        lh[dg[i]] += c
        lh[dg[j]] += c


@njit(cache=True)
def _normal_component(v, n, out):
    """out_i = v_i·n_i."""
    for i in range(v.shape[0]):
        out[i] = v[i, 0] * n[i, 0] + v[i, 1] * n[i, 1] + v[i, 2] * n[i, 2]


@njit(cache=True)
def _add_normal(v, n, a, out):
    """out = v + n a (row-wise)."""
    for i in range(v.shape[0]):
        for k in range(3):
            out[i, k] = v[i, k] + n[i, k] * a[i]


@njit(cache=True)
def _spmv3(ptr, idx, data, u, out):
    for i in range(ptr.shape[0] - 1):
        s0 = s1 = s2 = 0.0
        for s in range(ptr[i], ptr[i + 1]):
            j = idx[s]
            w = data[s]
            s0 += w * u[j, 0]
            s1 += w * u[j, 1]
            s2 += w * u[j, 2]
        out[i, 0] = s0
        out[i, 1] = s1
        out[i, 2] = s2


@njit(cache=True)
def _normal_laplacian(ptr, idx, data, n, rho, work, out):
    """Row sums ρ_i = n_i·(L n)_i of S̃_L, and diag(L̂) into ``out``; work: (N, 3)."""
    _spmv3(ptr, idx, data, n, work)
    for i in range(n.shape[0]):
        rho[i] = n[i, 0] * work[i, 0] + n[i, 1] * work[i, 1] + n[i, 2] * work[i, 2]
        for s in range(ptr[i], ptr[i + 1]):
            if idx[s] == i:
                out[i] = data[s] - rho[i]


@njit(cache=True)
def _stabilizer_diagonal(ptr, idx, data, n, A, lhat_diag, gamma, kappa, out):
    """diag(S) = Γ L̂_ii + κ Σ_j L̂_ij² / A_j,  L̂_ij = L_ij (n_i·n_j) off the diagonal."""
    for i in range(ptr.shape[0] - 1):
        acc = 0.0
        for s in range(ptr[i], ptr[i + 1]):
            j = idx[s]
            if j == i:
                w = lhat_diag[i]
            else:
                w = data[s] * (n[i, 0] * n[j, 0] + n[i, 1] * n[j, 1] + n[i, 2] * n[j, 2])
            acc += w * w / A[j]
        out[i] = gamma * lhat_diag[i] + kappa * acc


@njit(cache=True)
def _deflation(n, d, G):
    """G⁻¹ for G = Σ_i d_i n_i n_iᵀ (3×3), as its 6 symmetric entries."""
    g00 = g01 = g02 = g11 = g12 = g22 = 0.0
    for i in range(n.shape[0]):
        x, y, z = n[i, 0], n[i, 1], n[i, 2]
        w = d[i]
        g00 += w * x * x
        g01 += w * x * y
        g02 += w * x * z
        g11 += w * y * y
        g12 += w * y * z
        g22 += w * z * z
    c00, c01, c02, c11, c12, c22, det = sym3_cofactors(g00, g01, g02, g11, g12, g22)
    G[0] = c00 / det
    G[1] = c01 / det
    G[2] = c02 / det
    G[3] = c11 / det
    G[4] = c12 / det
    G[5] = c22 / det


@njit(cache=True)
def _project_out(n, weight, G, a, out):
    """out = a − T G⁻¹ Tᵀ (weight ∘ a), T_i = n_iᵀ (removes the normal parts of translations)."""
    c0, c1, c2 = _deflation_rhs(n, weight, G, a)
    for i in range(n.shape[0]):
        out[i] = a[i] - (n[i, 0] * c0 + n[i, 1] * c1 + n[i, 2] * c2)


@njit(cache=True, inline="always")
def _normal_moment(n, y):
    """Tᵀ y = Σ_i y_i n_i as three numbers."""
    r0 = r1 = r2 = 0.0
    for i in range(n.shape[0]):
        r0 += y[i] * n[i, 0]
        r1 += y[i] * n[i, 1]
        r2 += y[i] * n[i, 2]
    return r0, r1, r2


@njit(cache=True)
def _project_out_transposed(n, weight, G, y, out):
    """out = y − weight ∘ (T G⁻¹ Tᵀ y): the transpose of :func:`_project_out`."""
    r0, r1, r2 = _normal_moment(n, y)
    c0, c1, c2 = _translation_coefficients(n, G, r0, r1, r2)
    for i in range(n.shape[0]):
        out[i] = y[i] - weight[i] * (n[i, 0] * c0 + n[i, 1] * c1 + n[i, 2] * c2)


@njit(cache=True)
def _lhat(ptr, idx, data, n, rho, a, u, z, out):
    """out = L̂ a = n·L(n a) − ρ∘a  (u, z: (N, 3) work arrays)."""
    for i in range(n.shape[0]):
        u[i, 0] = n[i, 0] * a[i]
        u[i, 1] = n[i, 1] * a[i]
        u[i, 2] = n[i, 2] * a[i]
    _spmv3(ptr, idx, data, u, z)
    for i in range(n.shape[0]):
        out[i] = n[i, 0] * z[i, 0] + n[i, 1] * z[i, 1] + n[i, 2] * z[i, 2] - rho[i] * a[i]


class FieldSystem(NamedTuple):
    """The stabilized normal system in field form (L applied to n a, three components per product):
    CSR ``ptr``/``idx``/``data`` of the cotangent L, unit normals ``n`` (N, 3), ``rho`` (N,) = n·(L n),
    vertex areas ``A``, the diagonal ``d`` (N,), the deflation ``G`` (6,), Γ, κ, Δt.  The reference
    form of :class:`NormalSystem` (tests)."""
    ptr: np.ndarray
    idx: np.ndarray
    data: np.ndarray
    n: np.ndarray
    rho: np.ndarray
    A: np.ndarray
    d: np.ndarray
    G: np.ndarray
    gamma: float
    kappa: float
    dt: float


class FieldWork(NamedTuple):
    """Work arrays of the field-form CG: r, zp, p, q, pa, t1, t2 (N,) and u, z (N, 3)."""
    r: np.ndarray
    zp: np.ndarray
    p: np.ndarray
    q: np.ndarray
    pa: np.ndarray
    t1: np.ndarray
    t2: np.ndarray
    u: np.ndarray
    z: np.ndarray


@njit(cache=True)
def _operator(fs, a, w, out):
    """out = d∘a + dt Πᵀ S Π a,  S = γ L̂ + κ L̂ D⁻¹ L̂ for the :class:`FieldSystem` ``fs``; ``w`` a
    :class:`FieldWork` (its pa, t1, t2, u, z are used)."""
    n, d, A = fs.n, fs.d, fs.A
    pa, t1, t2 = w.pa, w.t1, w.t2
    m = n.shape[0]
    _project_out(n, d, fs.G, a, pa)
    _lhat(fs.ptr, fs.idx, fs.data, n, fs.rho, pa, w.u, w.z, t1)
    if fs.kappa > 0.0:
        for i in range(m):
            pa[i] = t1[i] / A[i]
        _lhat(fs.ptr, fs.idx, fs.data, n, fs.rho, pa, w.u, w.z, t2)
        for i in range(m):
            t1[i] = fs.gamma * t1[i] + fs.kappa * t2[i]
    else:
        for i in range(m):
            t1[i] *= fs.gamma
    _project_out_transposed(n, d, fs.G, t1, out)
    for i in range(m):
        out[i] = d[i] * a[i] + fs.dt * out[i]


@njit(cache=True)
def _pcg(fs, diag, b, x, w, rtol, maxiter):
    """Jacobi-preconditioned CG for the stabilized normal system in field form (:class:`FieldSystem`,
    work :class:`FieldWork`); returns (iterations, rel. residual)."""
    r, zp, p, q = w.r, w.zp, w.p, w.q
    m = fs.n.shape[0]
    _operator(fs, x, w, q)
    bn = 0.0
    for i in range(m):
        r[i] = b[i] - q[i]
        bn += b[i] * b[i]
    bn = math.sqrt(bn)
    if bn == 0.0:
        x[:] = 0.0
        return 0, 0.0
    rz = 0.0
    rn = 0.0
    for i in range(m):
        zp[i] = r[i] / diag[i]
        p[i] = zp[i]
        rz += r[i] * zp[i]
        rn += r[i] * r[i]
    it = 0
    while math.sqrt(rn) > rtol * bn and it < maxiter:
        _operator(fs, p, w, q)
        pq = 0.0
        for i in range(m):
            pq += p[i] * q[i]
        alpha = rz / pq
        rz_new = 0.0
        rn = 0.0
        for i in range(m):
            x[i] += alpha * p[i]
            r[i] -= alpha * q[i]
            zp[i] = r[i] / diag[i]
            rz_new += r[i] * zp[i]
            rn += r[i] * r[i]
        beta = rz_new / rz
        rz = rz_new
        for i in range(m):
            p[i] = zp[i] + beta * p[i]
        it += 1
    return it, math.sqrt(rn) / bn


@njit(cache=True)
def _normal_laplacian_scalar(ptr, idx, data, n, lh):
    """Entries of the scalar L̂ in the CSR pattern of L: L̂_ij = L_ij (n_i·n_j), L̂_ii = L_ii − ρ_i with
    ρ_i = n_i·(L n)_i (so L̂ a = n·L(n a) − ρ∘a, the field form :func:`_lhat` applies)."""
    for i in range(ptr.shape[0] - 1):
        rho = 0.0
        dg = -1
        for s in range(ptr[i], ptr[i + 1]):
            j = idx[s]
            w = data[s] * (n[i, 0] * n[j, 0] + n[i, 1] * n[j, 1] + n[i, 2] * n[j, 2])
            rho += w
            if j == i:
                dg = s
            else:
                lh[s] = w
        lh[dg] = data[dg] - rho


@njit(cache=True)
def _scalar_diagonal(ptr, idx, lh, A, gamma, kappa, d, dt, out):
    """Jacobi diagonal d_i + dt (Γ L̂_ii + κ Σ_j L̂_ij² / A_j) of the stabilized system."""
    for i in range(ptr.shape[0] - 1):
        acc = 0.0
        lii = 0.0
        for s in range(ptr[i], ptr[i + 1]):
            j = idx[s]
            w = lh[s]
            if j == i:
                lii = w
            acc += w * w / A[j]
        out[i] = d[i] + dt * (gamma * lii + kappa * acc)


@njit(cache=True, inline="always")
def _translation_coefficients(n, G, r0, r1, r2):
    """G⁻¹ (r0, r1, r2) for G⁻¹ stored as its 6 symmetric entries."""
    return (G[0] * r0 + G[1] * r1 + G[2] * r2, G[1] * r0 + G[3] * r1 + G[4] * r2,
            G[2] * r0 + G[4] * r1 + G[5] * r2)


class NormalSystem(NamedTuple):
    """The stabilized normal system ``d∘a + dt Πᵀ S Π a`` on the scalar L̂: its CSR ``ptr``/``idx``/``lh``
    (L̂, :func:`_normal_laplacian_scalar`), unit normals ``n`` (N, 3), vertex areas ``A`` (N,), the
    diagonal ``d`` (N,) (with an extra stiffness k: d + dt k), the deflation ``G`` (6,, G⁻¹ of
    :func:`_deflation`), Γ, κ and Δt (floats)."""
    ptr: np.ndarray
    idx: np.ndarray
    lh: np.ndarray
    n: np.ndarray
    A: np.ndarray
    d: np.ndarray
    G: np.ndarray
    gamma: float
    kappa: float
    dt: float


class NormalWork(NamedTuple):
    """Work arrays (N,) of the stabilizer's CG: r, zp, p, q (CG vectors), pa, t1, w (operator), u, y
    (factor solve)."""
    r: np.ndarray
    zp: np.ndarray
    p: np.ndarray
    q: np.ndarray
    pa: np.ndarray
    t1: np.ndarray
    w: np.ndarray
    u: np.ndarray
    y: np.ndarray


class LaggedFactor(NamedTuple):
    """The lagged factor of :func:`build_factor`: strictly lower L̃ in CSR (``ptr``, ``idx``, ``val``) of
    the permuted index space, its diagonal D (``diag``, (N,)) and ``perm`` (N,)."""
    ptr: np.ndarray
    idx: np.ndarray
    val: np.ndarray
    diag: np.ndarray
    perm: np.ndarray


@njit(cache=True)
def _apply_scalar(ns, a, c0, c1, c2, pa, t1, w, out):
    """out = d∘a + dt Πᵀ S Π a for the :class:`NormalSystem` ``ns`` (the operator of :func:`_operator`);
    returns a·out.

    (c0, c1, c2) = G⁻¹ Tᵀ(d∘a) must be given (the callers get it for free from a previous pass);
    pa, t1, w are (N,) work arrays."""
    ptr, idx, lh, n, A, d, G = ns.ptr, ns.idx, ns.lh, ns.n, ns.A, ns.d, ns.G
    gamma, kappa, dt = ns.gamma, ns.kappa, ns.dt
    m = n.shape[0]
    for i in range(m):
        pa[i] = a[i] - (n[i, 0] * c0 + n[i, 1] * c1 + n[i, 2] * c2)
    for i in range(m):
        acc = 0.0
        for s in range(ptr[i], ptr[i + 1]):
            acc += lh[s] * pa[idx[s]]
        t1[i] = acc
        w[i] = acc / A[i]
    r0 = r1 = r2 = 0.0
    for i in range(m):
        y = gamma * t1[i]
        if kappa > 0.0:
            acc = 0.0
            for s in range(ptr[i], ptr[i + 1]):
                acc += lh[s] * w[idx[s]]
            y += kappa * acc
        t1[i] = y
        r0 += y * n[i, 0]
        r1 += y * n[i, 1]
        r2 += y * n[i, 2]
    e0, e1, e2 = _translation_coefficients(n, G, r0, r1, r2)
    aq = 0.0
    for i in range(m):
        q = d[i] * a[i] + dt * (t1[i] - d[i] * (n[i, 0] * e0 + n[i, 1] * e1 + n[i, 2] * e2))
        out[i] = q
        aq += a[i] * q
    return aq


@njit(cache=True)
def _deflation_rhs(n, d, G, a):
    """G⁻¹ Tᵀ(d∘a) as three numbers."""
    r0 = r1 = r2 = 0.0
    for i in range(n.shape[0]):
        w = d[i] * a[i]
        r0 += w * n[i, 0]
        r1 += w * n[i, 1]
        r2 += w * n[i, 2]
    return _translation_coefficients(n, G, r0, r1, r2)


@njit(cache=True)
def _right_hand_side(ns, v, d0, ae, w, b):
    """The deflation G⁻¹ (into ``ns.G``), a_e = v·n (into ``ae``) and b = d0∘a_e − (d + dt S') a_e: with the
    dissipation diagonal d0 and d = d0 + dt k (k the extra stiffness; d is d0 itself without one),
    b = −dt (S' + diag(k)) a_e.  ``w``: a :class:`NormalWork` (its pa, t1, w, q are used)."""
    n, d, G = ns.n, ns.d, ns.G
    _deflation(n, d, G)
    _normal_component(v, n, ae)
    c0, c1, c2 = _deflation_rhs(n, d, G, ae)
    _apply_scalar(ns, ae, c0, c1, c2, w.pa, w.t1, w.w, w.q)
    q = w.q
    for i in range(ae.shape[0]):
        b[i] = d0[i] * ae[i] - q[i]


@njit(cache=True)
def _extrapolate(x, x_prev):
    """x, x_prev ← 2x − x_prev, x (linear extrapolation in time, in place)."""
    for i in range(x.shape[0]):
        t = x[i]
        x[i] = 2.0 * t - x_prev[i]
        x_prev[i] = t


#: preconditioners of the stabilizer's CG: the lagged sparse factor (default) or Jacobi
PRECONDITIONERS = ("factor", "jacobi")
#: entries of the lagged factor kept: |L_ij| √(D_j/D_i) > this (the dropped ones cost < 1 CG iteration)
FACTOR_DROP_TOL = 1e-4
#: rebuild the lagged factor once the CG iterations beyond those of the factor's first solve (clipped to
#: 2–6 a step), summed since the build, exceed this: about the cost of a build (≈ 100–500 iterations at 642–10242
#: vertices), so a factor that goes stale is soon replaced and one that no rebuild would improve (a tension
#: pattern that changes every step) costs at most ≈ 2× the iterations it would take anyway
FACTOR_REBUILD_EXCESS = 200


def build_factor(ptr, idx, lh, A, d, gamma, kappa, dt, drop_tol=FACTOR_DROP_TOL):
    """Sparse L D Lᵀ of M = d + dt (Γ L̂ + κ L̂ D⁻¹ L̂) (the system without the deflation) on a fill-reducing order.

    SuperLU (minimum degree on MᵀM + M, no pivoting: M is SPD, so L U = L D Lᵀ) factors M; entries of the
    unit lower L with |L_ij| √(D_j/D_i) ≤ ``drop_tol`` are dropped, which keeps L̃ D L̃ᵀ SPD.  Deterministic
    in its inputs.  Returns a :class:`LaggedFactor` (ptr, idx, val, diag, perm): the strictly lower L̃ in CSR
    (int64, float64) of the permuted index space, D (N,), and perm (N,): row i of M is row perm[i] of the
    factored matrix."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import splu
    N = ptr.shape[0] - 1
    Lh = sp.csr_matrix((lh, idx, ptr), shape=(N, N))
    M = sp.diags(d) + dt * (gamma * Lh + kappa * (Lh @ sp.diags(1.0 / A) @ Lh))
    lu = splu(M.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
              options=dict(SymmetricMode=True))
    if not np.array_equal(lu.perm_r, lu.perm_c):
        raise RuntimeError("semi-implicit factor: SuperLU pivoted (the stabilized system is not SPD)")
    D = np.ascontiguousarray(lu.U.diagonal(), dtype=np.float64)
    if not (D > 0).all():
        raise RuntimeError("semi-implicit factor: a non-positive pivot (the stabilized system is not SPD)")
    L = sp.tril(lu.L, -1).tocoo()
    keep = np.abs(L.data) * np.sqrt(D[L.col] / D[L.row]) > drop_tol
    Lk = sp.csr_matrix((L.data[keep], (L.row[keep], L.col[keep])), shape=(N, N))
    Lk.sort_indices()
    return LaggedFactor(np.ascontiguousarray(Lk.indptr, dtype=np.int64),
                        np.ascontiguousarray(Lk.indices, dtype=np.int64),
                        np.ascontiguousarray(Lk.data, dtype=np.float64), D,
                        np.ascontiguousarray(lu.perm_c, dtype=np.int64))


@njit(cache=True)
def _factor_solve(f, u, y, out):
    """out = (P L̃ D L̃ᵀ Pᵀ)⁻¹ u for the :class:`LaggedFactor` ``f``; y: (N,) work array."""
    fptr, fidx, fval, fdiag, perm = f.ptr, f.idx, f.val, f.diag, f.perm
    m = u.shape[0]
    for i in range(m):
        y[perm[i]] = u[i]
    for k in range(m):                              # forward: L̃ y = u (unit diagonal), rows gathered
        acc = y[k]
        for s in range(fptr[k], fptr[k + 1]):
            acc -= fval[s] * y[fidx[s]]
        y[k] = acc
    for k in range(m):
        y[k] /= fdiag[k]
    for k in range(m - 1, -1, -1):                  # backward: L̃ᵀ z = y, row k scattered once z_k is final
        z = y[k]
        for s in range(fptr[k], fptr[k + 1]):
            y[fidx[s]] -= fval[s] * z
    for i in range(m):
        out[i] = y[perm[i]]


@njit(cache=True)
def _precondition(ns, f, r, u, y, out):
    """out = T G⁻¹ Tᵀ r + Π M⁻¹ Πᵀ r (M the lagged factor ``f``; exact inverse of the deflated system when M
    is current: that system is block diagonal in range(T) ⊕ its d-orthogonal complement); u, y: (N,) work."""
    n, d, G = ns.n, ns.d, ns.G
    m = n.shape[0]
    r0, r1, r2 = _normal_moment(n, r)
    c0, c1, c2 = _translation_coefficients(n, G, r0, r1, r2)
    for i in range(m):
        u[i] = r[i] - d[i] * (n[i, 0] * c0 + n[i, 1] * c1 + n[i, 2] * c2)
    _factor_solve(f, u, y, out)
    e0, e1, e2 = _deflation_rhs(n, d, G, out)
    for i in range(m):
        out[i] += n[i, 0] * (c0 - e0) + n[i, 1] * (c1 - e1) + n[i, 2] * (c2 - e2)


@njit(cache=True, inline="always")
def _apply_preconditioner(ns, use_factor, f, diag, r, w, zp):
    """zp = the preconditioned residual: the lagged factor (:func:`_precondition`) or Jacobi (r / diag);
    returns r·zp."""
    if use_factor:
        _precondition(ns, f, r, w.u, w.y, zp)
    else:
        for i in range(r.shape[0]):
            zp[i] = r[i] / diag[i]
    rz = 0.0
    for i in range(r.shape[0]):
        rz += r[i] * zp[i]
    return rz


@njit(cache=True)
def _pcg_normal(ns, use_factor, f, diag, b, x, w, rtol, maxiter):
    """CG for the stabilized normal system :class:`NormalSystem` ``ns``, warm-started from ``x``,
    preconditioned by the lagged factor ``f`` (``use_factor``) or by Jacobi with ``diag``
    (:func:`_scalar_diagonal`; the other argument is not read).  ``w``: a :class:`NormalWork`.
    An iteration costs one :func:`_apply_scalar` (two scalar sparse products) and four vector passes;
    the deflation's 3-vector is carried from the search-direction update.  Returns (iterations, rel.
    residual)."""
    n, d, G = ns.n, ns.d, ns.G
    r, zp, p, q = w.r, w.zp, w.p, w.q
    m = n.shape[0]
    c0, c1, c2 = _deflation_rhs(n, d, G, x)
    _apply_scalar(ns, x, c0, c1, c2, w.pa, w.t1, w.w, q)
    bn = 0.0
    rn = 0.0
    for i in range(m):
        bn += b[i] * b[i]
        ri = b[i] - q[i]
        r[i] = ri
        rn += ri * ri
    bn = math.sqrt(bn)
    if bn == 0.0:
        x[:] = 0.0
        return 0, 0.0
    it = 0
    if math.sqrt(rn) <= rtol * bn:
        return it, math.sqrt(rn) / bn
    rz = _apply_preconditioner(ns, use_factor, f, diag, r, w, zp)
    for i in range(m):
        p[i] = zp[i]
    c0, c1, c2 = _deflation_rhs(n, d, G, p)
    while math.sqrt(rn) > rtol * bn and it < maxiter:
        pq = _apply_scalar(ns, p, c0, c1, c2, w.pa, w.t1, w.w, q)
        alpha = rz / pq
        rn = 0.0
        for i in range(m):
            x[i] += alpha * p[i]
            ri = r[i] - alpha * q[i]
            r[i] = ri
            rn += ri * ri
        it += 1
        if math.sqrt(rn) <= rtol * bn:
            break
        rz_new = _apply_preconditioner(ns, use_factor, f, diag, r, w, zp)
        beta = rz_new / rz
        rz = rz_new
        r0 = r1 = r2 = 0.0
        for i in range(m):
            pi = zp[i] + beta * p[i]
            p[i] = pi
            v = d[i] * pi
            r0 += v * n[i, 0]
            r1 += v * n[i, 1]
            r2 += v * n[i, 2]
        c0, c1, c2 = _translation_coefficients(n, G, r0, r1, r2)
    return it, math.sqrt(rn) / bn


class NormalStabilizer:
    """The semi-implicit normal-velocity correction of one mesh (rebuild after a remesh).

    Parameters
    ----------
    topology : solver.mesh.topology.Topology
    kappa : float
        Bending rigidity κ of the scene [Γ₀ l²].
    tension_on : bool
        Whether the scene has a tension term (the Γ_s L part).
    rtol : float
        Relative residual of the CG solve.
    """

    def __init__(self, topology, kappa: float, tension_on: bool, rtol: float = 1e-10,
                 preconditioner: str = "factor"):
        if preconditioner not in PRECONDITIONERS:
            raise ValueError(f"preconditioner = {preconditioner!r} is invalid: allowed are {', '.join(PRECONDITIONERS)}")
        self.preconditioner = preconditioner
        self.topology = topology
        self.kappa = float(kappa)
        self.tension_on = bool(tension_on)
        self.rtol = float(rtol)
        t = topology
        n = t.n_vertices
        self._ptr = t.neighbor_ptr
        self._idx = t.neighbor_idx
        self._ij, self._ji, self._dg = _edge_slots(self._ptr, self._idx, t.edges)
        self._data = np.zeros(self._idx.shape[0])            # cotangent Laplacian L (CSR values)
        self._lh = np.zeros(self._idx.shape[0])              # the scalar normal Laplacian L̂ (same pattern)
        self._normals = np.empty((n, 3))
        self._G = np.zeros(6)
        self._diag = np.empty(n)
        self._b = np.empty(n)
        self._x = np.zeros(n)                    # this step's correction δa (warm start: extrapolated)
        self._x_prev = None                      # the previous step's
        self._rho = np.empty(n)
        self._lhat_diag = np.empty(n)
        self._work = NormalWork(*(np.empty(n) for _ in range(9)))
        self.last_iterations = 0
        self.last_residual = 0.0
        self.extrapolate = True
        self.rebuild_excess = FACTOR_REBUILD_EXCESS
        self.drop_tol = FACTOR_DROP_TOL
        self.factor_builds = 0                   # how many times the lagged factor was built
        self._factor = None                      # the LaggedFactor of build_factor
        self.reference = None                    # what the factor was built from (checkpointed)
        self.first_iterations = None             # iterations of the factor's first solve (checkpointed)
        self.excess_iterations = 0               # iterations beyond those since the build (checkpointed)
        self._no_factor = LaggedFactor(np.zeros(1, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros(0),
                                       np.zeros(0, np.int64))       # the factor argument of a Jacobi solve
        self._ae = np.empty(n)

    def set_reference(self, reference, first_iterations=None, excess_iterations=0) -> None:
        """Rebuild the lagged factor from ``reference`` (the dict :attr:`reference` holds: ``x`` (N, 3)
        positions, ``normals`` (N, 3), ``A`` (N,), ``d`` (N,), ``gamma``, ``dt``); None drops it.
        The factor is a deterministic function of these, and the rebuild schedule of them and of the
        iteration counts, so a resumed run given the saved ones repeats the same iterates."""
        self.first_iterations = first_iterations
        self.excess_iterations = int(excess_iterations)
        if reference is None:
            self._factor, self.reference = None, None
            return
        t = self.topology
        ref = {k: (np.array(v, dtype=np.float64) if k in ("x", "normals", "A", "d") else float(v))
               for k, v in reference.items()}
        data = np.empty_like(self._data)
        lh = np.empty_like(self._lh)
        _cot_laplacian(ref["x"], t.edges, t.edge_opposite, self._ij, self._ji, self._dg, data)
        _normal_laplacian_scalar(self._ptr, self._idx, data, ref["normals"], lh)
        try:
            self._factor = build_factor(self._ptr, self._idx, lh, ref["A"], ref["d"], ref["gamma"], self.kappa,
                                        ref["dt"], drop_tol=self.drop_tol)
        except RuntimeError:
            # d + dt S without the deflation is not SPD here (Jacobi CG needs only the deflated system to be):
            # this stabilizer keeps Jacobi (a resumed run rebuilding from the same reference does the same)
            self._factor = None
            self.preconditioner = "jacobi"
        self.reference = ref
        self.factor_builds += 1

    def correct(self, x, faces, A, v, d, gamma_s: float, dt: float, normals=None, dbl=None,
                extra_stiffness=None) -> np.ndarray:
        """Semi-implicit step velocity from the explicit velocity ``v``.

        x : (N, 3) positions; faces : (F, 3); A : (N,) vertex areas [l²];
        v : (N, 3) explicit velocity [l/τ]; d : (N,) normal-normal dissipation diagonal [Γ₀ τ/l];
        gamma_s : stabilizing tension Γ_s ≥ 0; dt : step [τ];
        normals : (N, 3) unit vertex normals of ``x`` if the caller has them (else computed here);
        dbl : (F,) twice the face areas of ``x`` if the caller has them (the cotangents then need no
        cross products);
        extra_stiffness : (N,) per-vertex normal stiffness k_i ≥ 0 [Γ₀/l] (force/length, e.g. the
        terms' :meth:`solver.Term.normal_stiffness` bounds) or None (= 0, today's bits exactly).
        It is not deflated (a wall resists translations too): the system becomes
        ``(d + dt (Π'ᵀ S̃ Π' + diag(k))) a = d a_e``, where the translation deflation Π' is weighted by
        d' = d + dt k instead of d, so the operator is ``d' + dt Π'ᵀ S̃ Π'`` and keeps its block structure
        (the lagged factor stays an exact inverse when current).  The factor and the Jacobi diagonal are
        built from d' like from the geometry: the factor is lagged (its :attr:`reference` ``d`` is the
        d' it was built from) and refreshed by the usual rebuild schedule when k changes.
        Returns a new (N, 3) array v + n δa.
        """
        t = self.topology
        if normals is None:
            n = self._normals
            vertex_normals(x, faces, n)
        else:
            n = normals
        lh = self._lh
        if dbl is None:
            _cot_laplacian(x, t.edges, t.edge_opposite, self._ij, self._ji, self._dg, self._data)
            _normal_laplacian_scalar(self._ptr, self._idx, self._data, n, lh)
        else:
            _assemble_with_areas(x, t.edges, t.edge_opposite, t.edge_faces, dbl, n, self._ij, self._ji, self._dg,
                                 self._data, lh)
        gamma = gamma_s if self.tension_on else 0.0
        d0 = d
        if extra_stiffness is not None:
            k = np.asarray(extra_stiffness, dtype=np.float64)
            if k.shape != d.shape or not (np.isfinite(k).all() and (k >= 0.0).all()):
                raise ValueError(f"extra_stiffness must be a finite (N,) = {d.shape} array with every k_i >= 0 "
                                 f"[force/length], got shape {k.shape}"
                                 + ("" if k.shape != d.shape else f", min {float(np.nanmin(k))!r}"))
            d = d + dt * k                       # d' = d + dt k: the operator d' + dt Π'ᵀ S̃ Π'
        if self.preconditioner == "factor" and self._factor is None:
            self.set_reference(dict(x=x, normals=n, A=A, d=d, gamma=gamma, dt=dt))
        factor = self.preconditioner == "factor"
        if not factor:
            _scalar_diagonal(self._ptr, self._idx, lh, A, gamma, self.kappa, d, dt, self._diag)
        # (d + dt S') a = d a_e  ⇔  (d + dt S') δa = −dt S' a_e, with a = a_e + δa
        ns = NormalSystem(self._ptr, self._idx, lh, n, A, d, self._G, float(gamma), self.kappa, float(dt))
        _right_hand_side(ns, v, d0, self._ae, self._work, self._b)     # b = −dt (S' + k) a_e
        if self.extrapolate:
            if self._x_prev is None:
                self._x_prev = self._x.copy()
            else:
                # linear extrapolation in time of the correction (as the viscous solve's warm start)
                _extrapolate(self._x, self._x_prev)
        maxiter = max(200, 2 * n.shape[0])
        it, rel = _pcg_normal(ns, factor, self._factor if factor else self._no_factor, self._diag, self._b,
                              self._x, self._work, self.rtol, maxiter)
        self.last_iterations = int(it)
        self.last_residual = float(rel)
        if factor:
            if self.first_iterations is None:
                self.first_iterations = int(it)
            self.excess_iterations += max(0, int(it) - min(max(self.first_iterations, 2), 6))
            if self.excess_iterations > self.rebuild_excess:
                # the geometry (or dt, Γ_s) has moved away from the factor's: refactor at this step's state
                self.set_reference(dict(x=x, normals=n, A=A, d=d, gamma=gamma, dt=dt))
        out = np.empty_like(v)
        _add_normal(v, n, self._x, out)
        return out
