"""Geometric multigrid on the icosphere hierarchy for the viscous velocity solve (issue #15).

The icosphere of level L (``solver.mesh.mesh.icosphere``) is built by splitting every triangle of
level L−1 into four at its edge midpoints and appending the midpoints, so vertices ``0..N_{L−1}−1``
of level L *are* the vertices of level L−1, and every appended vertex has exactly two coarse
neighbours: the end points of the coarse edge it split.  :func:`icosphere_hierarchy` recovers this
from the topology alone (no positions): prolongation ``P`` copies coarse vertices and gives each
midpoint the mean of its two parents — the subdivision's linear interpolation (exact for fields
linear along the coarse chords) — recursively down to a coarsest level of 12 or 42 vertices.  A
topology that does not have this structure (a remeshed mesh, a periodic patch) returns ``None`` and
the solver keeps its single-level preconditioner.

Coarse operators are Galerkin, ``A_{l+1} = Pᵀ A_l P`` on the 3×3-block level (``P ⊗ I3``), rebuilt
from the current fine matrix at every solve by a numba pass over precomputed contribution lists
(so the preconditioner never lags the geometry and a resumed run repeats the same iterates).  The
coarsest level is solved by a dense Cholesky factorization.  The V-cycle — block Gauss–Seidel
backward sweep from zero, residual, restriction, coarse correction, prolongation, forward sweep —
is symmetric, so it is an SPD preconditioner for CG.

With ``xi = 0`` and the rigid gauge, the CG operator is ``K + alpha U Uᵀ``; the V-cycle is built on
``K + delta M`` instead (``delta = eta_s / R²``, ``R² = area / 4π``), sparse and SPD, which differs
from it only on the six rigid modes (a few extra CG iterations).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from solver.physics.block_matvec import (BlockSystem, block_apply, invert_block, lowrank_coef, mat3_vec, norm3,
                                         residual, row_sub, store_sym3)

_FM = {"nsz", "arcp", "contract", "reassoc"}

#: the coarsest level has at most this many vertices (42: level 1, a 126×126 dense Cholesky)
COARSEST_MAX_VERTICES = 42
#: coarse levels with this many vertices are reordered by reverse Cuthill–McKee (as the fine one)
RCM_MIN_VERTICES = 5000

__all__ = ["Hierarchy", "icosphere_hierarchy", "MultigridPreconditioner", "COARSEST_MAX_VERTICES"]


class Hierarchy(NamedTuple):
    """Vertex hierarchy of an icosphere topology (topology vertex order on every level).

    parents[l] : (N_l, 2) int64 — coarse parents of vertex i of level l (level 0 = the finest);
        ``parents[l][i, 1] == -1`` for a vertex that is itself coarse (then ``parents[l][i, 0] == i``).
    sizes : vertex counts, finest first.
    """
    parents: list
    sizes: list

    def prolongation(self, level: int):
        """Scalar prolongation ``P_l`` (N_l × N_{l+1}) as a scipy CSR matrix."""
        import scipy.sparse as sp
        par = self.parents[level]
        n_f, n_c = self.sizes[level], self.sizes[level + 1]
        two = par[:, 1] >= 0
        rows = np.concatenate([np.arange(n_f), np.nonzero(two)[0]])
        cols = np.concatenate([par[:, 0], par[two, 1]])
        vals = np.concatenate([np.where(two, 0.5, 1.0), np.full(int(two.sum()), 0.5)])
        return sp.csr_matrix((vals, (rows, cols)), shape=(n_f, n_c))


def _level_of(n: int) -> int:
    if n < 12 or (n - 2) % 10:
        return -1
    m, lev = (n - 2) // 10, 0
    while m > 1 and m % 4 == 0:
        m //= 4
        lev += 1
    return lev if m == 1 else -1


def icosphere_hierarchy(topology, coarsest_max: int = COARSEST_MAX_VERTICES) -> Hierarchy | None:
    """The subdivision hierarchy of an icosphere topology, or None if it is not one."""
    n = int(topology.n_vertices)
    lev = _level_of(n)
    if lev < 1:
        return None
    ptr = np.asarray(topology.neighbor_ptr, dtype=np.int64)
    idx = np.asarray(topology.neighbor_idx, dtype=np.int64)
    parents, sizes = [], [n]
    while lev >= 1 and sizes[-1] > coarsest_max:
        n_f = sizes[-1]
        n_c = 10 * 4 ** (lev - 1) + 2
        rows = np.repeat(np.arange(n_f), np.diff(ptr))
        coarse_nb = (idx < n_c) & (idx != rows) & (rows >= n_c)
        cnt = np.bincount(rows[coarse_nb], minlength=n_f)
        if not (np.all(cnt[n_c:] == 2) and np.all(cnt[:n_c] == 0)):
            return None
        par = np.empty((n_f, 2), dtype=np.int64)
        par[:n_c, 0] = np.arange(n_c)
        par[:n_c, 1] = -1
        pr = idx[coarse_nb].reshape(-1, 2)                 # rows are sorted, so two per midpoint in order
        par[n_c:] = pr
        # coarse one-ring pattern (with self) from the parent pairs: each midpoint is one coarse edge
        a, b = pr[:, 0], pr[:, 1]
        if np.unique(np.minimum(a, b) * n_c + np.maximum(a, b)).shape[0] != pr.shape[0]:
            return None
        r = np.concatenate([a, b, np.arange(n_c)])
        c = np.concatenate([b, a, np.arange(n_c)])
        order = np.lexsort((c, r))
        r, c = r[order], c[order]
        ptr = np.zeros(n_c + 1, dtype=np.int64)
        np.add.at(ptr, r + 1, 1)
        ptr = np.cumsum(ptr)
        idx = c
        if np.any(np.diff(ptr) < 4):
            return None
        parents.append(par)
        sizes.append(n_c)
        lev -= 1
    if len(parents) == 0:
        return None
    return Hierarchy(parents, sizes)


# ------------------------------------------------------------------------------------------
# numba kernels
# ------------------------------------------------------------------------------------------

@njit(cache=True, fastmath=_FM)
def _galerkin_fine(blocks, rowof, diag, xia, zzs, c_src, c_slot, c_w, out):
    """out = Pᵀ (blocks + diag(xia I + zzs e_z e_zᵀ)) P from the contribution lists (sorted by slot)."""
    m = 0
    nm = c_src.shape[0]
    for s in range(out.shape[0]):
        a00 = a01 = a02 = a10 = a11 = a12 = a20 = a21 = a22 = 0.0
        while m < nm and c_slot[m] == s:
            k = c_src[m]
            w = c_w[m]
            a00 += w * blocks[k, 0, 0]
            a01 += w * blocks[k, 0, 1]
            a02 += w * blocks[k, 0, 2]
            a10 += w * blocks[k, 1, 0]
            a11 += w * blocks[k, 1, 1]
            a12 += w * blocks[k, 1, 2]
            a20 += w * blocks[k, 2, 0]
            a21 += w * blocks[k, 2, 1]
            a22 += w * blocks[k, 2, 2]
            i = rowof[k]
            if diag[i] == k:
                a00 += w * xia[i]
                a11 += w * xia[i]
                a22 += w * (xia[i] + zzs[i])
            m += 1
        out[s, 0, 0] = a00
        out[s, 0, 1] = a01
        out[s, 0, 2] = a02
        out[s, 1, 0] = a10
        out[s, 1, 1] = a11
        out[s, 1, 2] = a12
        out[s, 2, 0] = a20
        out[s, 2, 1] = a21
        out[s, 2, 2] = a22


@njit(cache=True)
def _invert_diag(blocks, diag, xia, zzs, dinv):
    """dinv[i] = (K_ii + xia_i I + zzs_i e_z e_zᵀ)⁻¹ (shifted when singular, :func:`invert_block`)."""
    for i in range(diag.shape[0]):
        s = diag[i]
        _, i00, i01, i02, i11, i12, i22 = invert_block(blocks[s, 0, 0] + xia[i], blocks[s, 0, 1], blocks[s, 0, 2],
                                                       blocks[s, 1, 1] + xia[i], blocks[s, 1, 2],
                                                       blocks[s, 2, 2] + xia[i] + zzs[i])
        store_sym3(dinv, i, i00, i01, i02, i11, i12, i22)


@njit(cache=True, fastmath=_FM)
def _smooth_down(ptr, idx, diag, blocks, dinv, b, x, res):
    """x = (D+U)⁻¹ b (backward block Gauss–Seidel from zero) and res = b − A x = −L x, in one
    pass over the upper blocks (A symmetric: row i's upper block A_ij is A_jiᵀ of the lower part).

    The backward direction is the pre-smoother because it reads half the blocks; the post-smoother
    (the adjoint, :func:`_smooth_up`) is a full forward sweep.  Within a row the blocks are also read
    in descending order: rows descending with ascending blocks inside (a saw-tooth) made a
    backward matvec 2.1–2.4× slower than a forward one at 40962 vertices on the development VM,
    fully descending reads were as fast as forward ones (README, Performance).
    """
    n = b.shape[0]
    res[:, :] = 0.0
    for ii in range(n):
        i = n - 1 - ii
        s0, s1, s2 = row_sub(blocks, idx, ptr[i + 1] - 1, diag[i], -1, x, b[i, 0], b[i, 1], b[i, 2])
        x0, x1, x2 = mat3_vec(dinv, i, s0, s1, s2)
        x[i, 0] = x0
        x[i, 1] = x1
        x[i, 2] = x2
        for k in range(ptr[i + 1] - 1, diag[i], -1):
            j = idx[k]                                 # res_j -= A_ji x_i = A_ijᵀ x_i
            res[j, 0] -= blocks[k, 0, 0] * x0 + blocks[k, 1, 0] * x1 + blocks[k, 2, 0] * x2
            res[j, 1] -= blocks[k, 0, 1] * x0 + blocks[k, 1, 1] * x1 + blocks[k, 2, 1] * x2
            res[j, 2] -= blocks[k, 0, 2] * x0 + blocks[k, 1, 2] * x1 + blocks[k, 2, 2] * x2


@njit(cache=True, fastmath=_FM)
def _smooth_up(ptr, idx, diag, blocks, dinv, b, x):
    """One forward block Gauss–Seidel sweep on A x = b (A = blocks + diag terms, in dinv)."""
    for i in range(b.shape[0]):
        s0, s1, s2 = row_sub(blocks, idx, ptr[i], diag[i], 1, x, b[i, 0], b[i, 1], b[i, 2])
        s0, s1, s2 = row_sub(blocks, idx, diag[i] + 1, ptr[i + 1], 1, x, s0, s1, s2)
        x[i, 0], x[i, 1], x[i, 2] = mat3_vec(dinv, i, s0, s1, s2)


@njit(cache=True, fastmath=_FM)
def _restrict(par, res, out):
    """out = Pᵀ res."""
    out[:, :] = 0.0
    for i in range(par.shape[0]):
        a = par[i, 0]
        b = par[i, 1]
        if b < 0:
            for d in range(3):
                out[a, d] += res[i, d]
        else:
            for d in range(3):
                h = 0.5 * res[i, d]
                out[a, d] += h
                out[b, d] += h


@njit(cache=True, fastmath=_FM)
def _prolong_add(par, xc, x):
    """x += P xc."""
    for i in range(par.shape[0]):
        a = par[i, 0]
        b = par[i, 1]
        if b < 0:
            for d in range(3):
                x[i, d] += xc[a, d]
        else:
            for d in range(3):
                x[i, d] += 0.5 * (xc[a, d] + xc[b, d])


@njit(cache=True)
def _dense_from_blocks(ptr, idx, blocks, out):
    n = ptr.shape[0] - 1
    out[:, :] = 0.0
    for i in range(n):
        for k in range(ptr[i], ptr[i + 1]):
            j = idx[k]
            for a in range(3):
                for b in range(3):
                    out[3 * i + a, 3 * j + b] = blocks[k, a, b]


class CoarseLevels(NamedTuple):
    """The coarse levels of a :class:`MultigridPreconditioner`, concatenated: per-level block CSR
    ``ptr`` (offsets ``ptro`` into it), ``idx``, ``diag``, ``blocks`` and smoother inverses ``dinv``
    (vertex offsets ``vo``, block offsets ``bo``); the prolongations' parents ``par`` (offsets
    ``paro``, level 0 = fine → first coarse); ``chol`` the dense Cholesky factor of the coarsest level."""
    ptr: np.ndarray
    ptro: np.ndarray
    idx: np.ndarray
    diag: np.ndarray
    blocks: np.ndarray
    dinv: np.ndarray
    vo: np.ndarray
    bo: np.ndarray
    par: np.ndarray
    paro: np.ndarray
    chol: np.ndarray


class MGWork(NamedTuple):
    """Work vectors of the multigrid CG: r, z, p, q (N, 3) and the level buffers bufb, bufx, bufr."""
    r: np.ndarray
    z: np.ndarray
    p: np.ndarray
    q: np.ndarray
    bufb: np.ndarray
    bufx: np.ndarray
    bufr: np.ndarray


@njit(cache=True, fastmath=_FM)
def _vcycle(fs, f_dinv, cl, r, z, bufb, bufx, bufr):
    """z = V-cycle(r).  Level 0 = fine (the block CSR of :class:`BlockSystem` ``fs``, smoother inverses
    ``f_dinv``), levels 1.. coarse (:class:`CoarseLevels` ``cl``); the coarsest level (not in the coarse
    smoothing) is solved with the dense Cholesky factor ``cl.chol``."""
    c_ptr, c_ptro, c_idx, c_diag, c_blocks, c_dinv = cl.ptr, cl.ptro, cl.idx, cl.diag, cl.blocks, cl.dinv
    vo, bo, par, paro, chol = cl.vo, cl.bo, cl.par, cl.paro, cl.chol
    nlev = vo.shape[0] - 1                       # number of coarse levels
    n0 = r.shape[0]
    # ---- down: fine level
    _smooth_down(fs.ptr, fs.idx, fs.diag, fs.blocks, f_dinv, r, z, bufr[:n0])
    _restrict(par[paro[0]:paro[1]], bufr[:n0], bufb[vo[0]:vo[1]])
    # ---- down: coarse levels except the coarsest
    for l in range(nlev - 1):
        v0, v1 = vo[l], vo[l + 1]
        p0, p1 = c_ptro[l], c_ptro[l + 1]
        b0, b1 = bo[l], bo[l + 1]
        _smooth_down(c_ptr[p0:p1], c_idx[b0:b1], c_diag[v0:v1], c_blocks[b0:b1],
                     c_dinv[v0:v1], bufb[v0:v1], bufx[v0:v1], bufr[v0:v1])
        _restrict(par[paro[l + 1]:paro[l + 2]], bufr[v0:v1], bufb[vo[l + 1]:vo[l + 2]])
    # ---- coarsest: dense Cholesky solve
    v0, v1 = vo[nlev - 1], vo[nlev]
    nc = v1 - v0
    y = np.empty(3 * nc)
    for i in range(nc):
        for d in range(3):
            y[3 * i + d] = bufb[v0 + i, d]
    m = 3 * nc
    for i in range(m):                           # L y' = y
        s = y[i]
        for j in range(i):
            s -= chol[i, j] * y[j]
        y[i] = s / chol[i, i]
    for i in range(m - 1, -1, -1):               # Lᵀ x = y'
        s = y[i]
        for j in range(i + 1, m):
            s -= chol[j, i] * y[j]
        y[i] = s / chol[i, i]
    for i in range(nc):
        for d in range(3):
            bufx[v0 + i, d] = y[3 * i + d]
    # ---- up: coarse levels
    for l in range(nlev - 2, -1, -1):
        v0, v1 = vo[l], vo[l + 1]
        p0, p1 = c_ptro[l], c_ptro[l + 1]
        b0, b1 = bo[l], bo[l + 1]
        _prolong_add(par[paro[l + 1]:paro[l + 2]], bufx[vo[l + 1]:vo[l + 2]], bufx[v0:v1])
        _smooth_up(c_ptr[p0:p1], c_idx[b0:b1], c_diag[v0:v1], c_blocks[b0:b1],
                   c_dinv[v0:v1], bufb[v0:v1], bufx[v0:v1])
    # ---- up: fine level
    _prolong_add(par[paro[0]:paro[1]], bufx[vo[0]:vo[1]], z)
    _smooth_up(fs.ptr, fs.idx, fs.diag, fs.blocks, f_dinv, r, z)


@njit(cache=True, fastmath=_FM)
def _apply_lr(bs, v, out):
    """out = (Z + K + zz shift + alpha U Uᵀ) v for the :class:`BlockSystem` ``bs``; returns v·out."""
    c = np.zeros(max(bs.U.shape[2], 1))
    lowrank_coef(bs.U, v, c)
    return block_apply(bs, c, v, out)


@njit(cache=True, fastmath=_FM)
def _pcg_mg(bs, f_dinv, cl, b, x, wk, rtol, maxiter):
    """CG on the :class:`BlockSystem` ``bs`` (``(Z + K + gauge) x = b``) with the multigrid V-cycle as
    preconditioner (its fine smoother inverses ``f_dinv`` and the coarse levels ``cl`` built by
    :meth:`MultigridPreconditioner.build`); work vectors ``wk`` (:class:`MGWork`).  Stops on the true
    residual ``||b − A x|| <= rtol ||b||`` (re-verified; restart from it if the recursion drifted).
    Returns ``(iterations, rel_res, ok)``."""
    r, z, p, q = wk.r, wk.z, wk.p, wk.q
    n = b.shape[0]
    bnorm = norm3(b)
    if bnorm == 0.0:
        x[:, :] = 0.0
        return 0, 0.0, True
    tol = rtol * bnorm
    c = np.zeros(max(bs.U.shape[2], 1))
    rr = residual(bs, c, b, x, r, q)
    if np.sqrt(rr) <= tol:
        return 0, np.sqrt(rr) / bnorm, True
    it = 0
    ok = False
    first = True
    rz = 0.0
    while it < maxiter:
        _vcycle(bs, f_dinv, cl, r, z, wk.bufb, wk.bufx, wk.bufr)
        rz_new = 0.0
        for i in range(n):
            rz_new += r[i, 0] * z[i, 0] + r[i, 1] * z[i, 1] + r[i, 2] * z[i, 2]
        if not (rz_new > 0.0):
            break
        if first:
            p[:, :] = z
            first = False
        else:
            beta = rz_new / rz
            for i in range(n):
                for d in range(3):
                    p[i, d] = z[i, d] + beta * p[i, d]
        rz = rz_new
        pq = _apply_lr(bs, p, q)
        if not (pq > 0.0):
            break
        a = rz / pq
        rr = 0.0
        for i in range(n):
            for d in range(3):
                x[i, d] += a * p[i, d]
                t = r[i, d] - a * q[i, d]
                r[i, d] = t
                rr += t * t
        it += 1
        if not (rr == rr):
            break
        if np.sqrt(rr) <= tol:
            rr = residual(bs, c, b, x, r, q)
            if np.sqrt(rr) <= tol:
                ok = True
                break
            first = True
    if not ok:
        rr = residual(bs, c, b, x, r, q)
    return it, np.sqrt(rr) / bnorm, ok


# ------------------------------------------------------------------------------------------
# Python API
# ------------------------------------------------------------------------------------------

def _contributions(ptr_f, idx_f, par, n_c):
    """Symbolic Galerkin product Pᵀ A P: (coarse ptr, idx, diag) and, per contribution, the fine
    block it reads, the coarse block it adds to, and its weight."""
    n_f = ptr_f.shape[0] - 1
    rows = np.repeat(np.arange(n_f), np.diff(ptr_f))
    k = np.arange(idx_f.shape[0])
    src, ci, cj, w = [], [], [], []
    for sa in range(2):
        pa = par[rows, sa]
        wa = np.where(par[rows, 1] >= 0, 0.5, 1.0)
        for sb in range(2):
            pb = par[idx_f, sb]
            wb = np.where(par[idx_f, 1] >= 0, 0.5, 1.0)
            ok = (pa >= 0) & (pb >= 0)
            src.append(k[ok])
            ci.append(pa[ok])
            cj.append(pb[ok])
            w.append((wa * wb)[ok])
    src, ci, cj, w = (np.concatenate(a) for a in (src, ci, cj, w))
    key = ci * n_c + cj
    uniq, slot = np.unique(key, return_inverse=True)
    c_rows, c_cols = uniq // n_c, uniq % n_c
    ptr = np.zeros(n_c + 1, dtype=np.int64)
    np.add.at(ptr, c_rows + 1, 1)
    ptr = np.cumsum(ptr)
    diag = np.full(n_c, -1, dtype=np.int64)
    is_d = c_rows == c_cols
    diag[c_rows[is_d]] = np.nonzero(is_d)[0]
    order = np.argsort(slot, kind="stable")                   # coarse-slot order: sequential writes
    return (ptr, np.ascontiguousarray(c_cols, dtype=np.int64), diag,
            np.ascontiguousarray(src[order], dtype=np.int64), np.ascontiguousarray(slot[order], dtype=np.int64),
            np.ascontiguousarray(w[order]))


class MultigridPreconditioner:
    """Galerkin V-cycle on an icosphere hierarchy for a :class:`ViscousOperator` (internal order).

    ``build(xia, zzs)`` recomputes the coarse operators from the operator's current blocks plus the
    diagonal terms; :meth:`solve` runs CG with it.  See the module docstring.
    """

    def __init__(self, operator, hierarchy: Hierarchy):
        self.op = operator
        self.h = hierarchy
        n = operator.n_vertices
        if hierarchy.sizes[0] != n:
            raise ValueError("hierarchy does not match the operator")
        par0 = hierarchy.parents[0]
        if operator.perm is not None:                           # fine rows in the operator's order
            par0 = par0[operator.perm]
        pars = [np.ascontiguousarray(par0)] + [np.ascontiguousarray(p) for p in hierarchy.parents[1:]]
        self.n_levels = len(pars) + 1
        self._rowof = np.ascontiguousarray(np.repeat(np.arange(n), np.diff(operator.ptr)), dtype=np.int64)
        ptr_f, idx_f = operator.ptr, operator.idx
        levels = []
        for l in range(len(pars)):
            par = pars[l]
            n_c = hierarchy.sizes[l + 1]
            ptr_c, idx_c, diag_c, src, slot, w = _contributions(ptr_f, idx_f, par, n_c)
            if n_c >= RCM_MIN_VERTICES:
                # cache-friendly order on big coarse levels too: relabel coarse vertices by RCM
                from scipy.sparse import csr_matrix
                from scipy.sparse.csgraph import reverse_cuthill_mckee
                g = csr_matrix((np.ones(idx_c.shape[0]), idx_c, ptr_c), shape=(n_c, n_c))
                perm = np.asarray(reverse_cuthill_mckee(g, symmetric_mode=True), dtype=np.int64)
                inv = np.empty_like(perm)
                inv[perm] = np.arange(n_c)
                par = np.where(par >= 0, inv[np.maximum(par, 0)], -1)
                pars[l] = np.ascontiguousarray(par)
                if l + 1 < len(pars):
                    pars[l + 1] = np.ascontiguousarray(pars[l + 1][perm])
                ptr_c, idx_c, diag_c, src, slot, w = _contributions(ptr_f, idx_f, par, n_c)
            rowof = np.ascontiguousarray(np.repeat(np.arange(ptr_f.shape[0] - 1), np.diff(ptr_f)), dtype=np.int64)
            levels.append(dict(ptr=ptr_c, idx=idx_c, diag=diag_c, src=src, slot=slot, w=w, n=n_c, rowof=rowof))
            ptr_f, idx_f = ptr_c, idx_c
        self._levels = levels
        sizes = [lv["n"] for lv in levels]
        nnzb = [lv["idx"].shape[0] for lv in levels]
        self.vo = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self.bo = np.concatenate([[0], np.cumsum(nnzb)]).astype(np.int64)
        self.c_ptro = np.concatenate([[0], np.cumsum([s + 1 for s in sizes])]).astype(np.int64)
        # per-level ptr rebased to the level's own block slice
        self.c_ptr = np.ascontiguousarray(np.concatenate([lv["ptr"] for lv in levels]), dtype=np.int64)
        self.c_idx = np.ascontiguousarray(np.concatenate([lv["idx"] for lv in levels]), dtype=np.int64)
        self.c_diag = np.ascontiguousarray(np.concatenate([lv["diag"] for lv in levels]), dtype=np.int64)
        self.c_blocks = np.zeros((int(self.bo[-1]), 3, 3))
        self.c_dinv = np.zeros((int(self.vo[-1]), 3, 3))
        self.par = np.ascontiguousarray(np.concatenate(pars), dtype=np.int64)
        self.paro = np.concatenate([[0], np.cumsum([p.shape[0] for p in pars])]).astype(np.int64)
        self.f_dinv = np.zeros((n, 3, 3))
        self.chol = np.zeros((3 * sizes[-1], 3 * sizes[-1]))
        self._dense = np.zeros_like(self.chol)
        self._nz0 = np.zeros(max(sizes))
        self._coarse = CoarseLevels(self.c_ptr, self.c_ptro, self.c_idx, self.c_diag, self.c_blocks,
                                    self.c_dinv, self.vo, self.bo, self.par, self.paro, self.chol)
        self._work = MGWork(*np.zeros((4, n, 3)), *np.zeros((3, max(int(self.vo[-1]), n), 3)))

    def level_blocks(self, level: int):
        """(ptr, idx, blocks) of coarse level ``level`` (1 = the first coarse level), views."""
        lv = self._levels[level - 1]
        b0, b1 = self.bo[level - 1], self.bo[level]
        return lv["ptr"], lv["idx"], self.c_blocks[b0:b1]

    def build(self, xia: np.ndarray, zzs: np.ndarray) -> None:
        """Galerkin coarse operators of ``blocks + diag(xia I + zzs e_z e_zᵀ)`` and their smoothers."""
        op = self.op
        _invert_diag(op.blocks, op.diag_slots, xia, zzs, self.f_dinv)
        lv = self._levels[0]
        _galerkin_fine(op.blocks, self._rowof, op.diag_slots, xia, zzs, lv["src"], lv["slot"], lv["w"],
                       self.c_blocks[self.bo[0]:self.bo[1]])
        for l in range(1, len(self._levels)):
            lv = self._levels[l]
            _galerkin_fine(self.c_blocks[self.bo[l - 1]:self.bo[l]], lv["rowof"], self._levels[l - 1]["diag"],
                           self._nz0, self._nz0, lv["src"], lv["slot"], lv["w"],
                           self.c_blocks[self.bo[l]:self.bo[l + 1]])
        nz = self._nz0
        for l, lv in enumerate(self._levels[:-1]):
            _invert_diag(self.c_blocks[self.bo[l]:self.bo[l + 1]], lv["diag"], nz, nz,
                         self.c_dinv[self.vo[l]:self.vo[l + 1]])
        lv = self._levels[-1]
        _dense_from_blocks(lv["ptr"], lv["idx"], self.c_blocks[self.bo[-2]:self.bo[-1]], self._dense)
        d = self._dense
        d += 1e-13 * np.trace(d) / d.shape[0] * np.eye(d.shape[0])  # semi-definite guard
        self.chol[...] = np.linalg.cholesky(d)

    def solve(self, b, x, xia, zzs, U, alpha, pxia, rtol, maxiter):
        """CG on ``(xi M + K + zz + alpha U Uᵀ) x = b`` (internal order), preconditioned by the
        V-cycle of ``K + diag(pxia I + zzs e_z e_zᵀ)``; ``x`` is the warm start, updated in place."""
        self.build(pxia, zzs)
        op = self.op
        bs = BlockSystem(op.ptr, op.idx, op.diag_slots, op.blocks, xia, zzs, U, float(alpha))
        return _pcg_mg(bs, self.f_dinv, self._coarse, b, x, self._work, rtol, maxiter)
