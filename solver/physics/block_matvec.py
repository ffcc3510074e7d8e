"""The 3×3-block linear algebra of the membrane velocity system, shared by the viscous CG
(:mod:`solver.physics.dissipation`) and the multigrid (:mod:`solver.physics.multigrid`).

The matrix is Z + K + zz shift + α U Uᵀ, bundled as a :class:`BlockSystem`: ``xia`` (N,) the friction
diagonal ζ_i (ξA_i for a uniform ξ), ``zzs`` (N,) an extra zz-diagonal, ``ptr``/``idx``/``blocks`` the
block-CSR K with ``diag`` its diagonal block slots, and ``U`` (N, 3, k) a low-rank term with weight
``alpha``.  The inline helpers (a block row times a vector, a 3×3 block times a 3-vector, the shifted
inverse of a diagonal block) are the pieces every kernel of both modules is written with.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from solver.mesh.sym3 import sym3_cofactors

_FM = {"nsz", "arcp", "contract", "reassoc"}


class BlockSystem(NamedTuple):
    """``Z + K + zz + alpha U Uᵀ`` in block CSR (internal vertex order): ``ptr`` (N+1,), ``idx`` (nnzb,),
    ``diag`` (N,) int64 diagonal slots, ``blocks`` (nnzb, 3, 3) K [force·time/length], ``xia`` (N,) the
    friction diagonal ζ_i, ``zzs`` (N,) a zz-diagonal, ``U`` (N, 3, k), ``alpha`` (float)."""
    ptr: np.ndarray
    idx: np.ndarray
    diag: np.ndarray
    blocks: np.ndarray
    xia: np.ndarray
    zzs: np.ndarray
    U: np.ndarray
    alpha: float


@njit(cache=True, inline="always")
def row_add(blocks, idx, k0, k1, step, v, y0, y1, y2):
    """(y0, y1, y2) + Σ_k blocks[k] v[idx[k]] over k = k0, k0 + step, … (k1 excluded), in that order."""
    for k in range(k0, k1, step):
        j = idx[k]
        w0, w1, w2 = v[j, 0], v[j, 1], v[j, 2]
        y0 += blocks[k, 0, 0] * w0 + blocks[k, 0, 1] * w1 + blocks[k, 0, 2] * w2
        y1 += blocks[k, 1, 0] * w0 + blocks[k, 1, 1] * w1 + blocks[k, 1, 2] * w2
        y2 += blocks[k, 2, 0] * w0 + blocks[k, 2, 1] * w1 + blocks[k, 2, 2] * w2
    return y0, y1, y2


@njit(cache=True, inline="always")
def row_sub(blocks, idx, k0, k1, step, v, s0, s1, s2):
    """(s0, s1, s2) − Σ_k blocks[k] v[idx[k]] over k = k0, k0 + step, … (k1 excluded), term by term."""
    for k in range(k0, k1, step):
        j = idx[k]
        w0, w1, w2 = v[j, 0], v[j, 1], v[j, 2]
        s0 -= blocks[k, 0, 0] * w0 + blocks[k, 0, 1] * w1 + blocks[k, 0, 2] * w2
        s1 -= blocks[k, 1, 0] * w0 + blocks[k, 1, 1] * w1 + blocks[k, 1, 2] * w2
        s2 -= blocks[k, 2, 0] * w0 + blocks[k, 2, 1] * w1 + blocks[k, 2, 2] * w2
    return s0, s1, s2


@njit(cache=True, inline="always")
def mat3_vec(m, i, s0, s1, s2):
    """m[i] (3, 3) times (s0, s1, s2)."""
    return (m[i, 0, 0] * s0 + m[i, 0, 1] * s1 + m[i, 0, 2] * s2,
            m[i, 1, 0] * s0 + m[i, 1, 1] * s1 + m[i, 1, 2] * s2,
            m[i, 2, 0] * s0 + m[i, 2, 1] * s1 + m[i, 2, 2] * s2)


@njit(cache=True, inline="always")
def lowrank_add(U, alpha, c, i, y0, y1, y2):
    """(y0, y1, y2) + alpha U_i c (U (N, 3, k), c (k,))."""
    for m in range(U.shape[2]):
        am = alpha * c[m]
        y0 += am * U[i, 0, m]
        y1 += am * U[i, 1, m]
        y2 += am * U[i, 2, m]
    return y0, y1, y2


@njit(cache=True, inline="always")
def invert_block(a00, a01, a02, a11, a12, a22):
    """Inverse of the symmetric diagonal block [[a00,a01,a02],[a01,a11,a12],[a02,a12,a22]] (SPD in exact
    arithmetic).  When it is numerically singular (det ≤ 1e-12 (tr/3)³: a flat vertex star with ζ = 0)
    the block is shifted by sh = 1e-6 tr/3 first, which keeps the preconditioner SPD.  Returns
    ``(sh, i00, i01, i02, i11, i12, i22)``: the shift (0 normally) and the inverse's 6 entries."""
    c00, c01, c02, c11, c12, c22, det = sym3_cofactors(a00, a01, a02, a11, a12, a22)
    m3 = (a00 + a11 + a22) / 3.0
    sh = 0.0
    if not (det > 1e-12 * m3 * m3 * m3):
        sh = 1e-6 * m3
        c00, c01, c02, c11, c12, c22, det = sym3_cofactors(a00 + sh, a01, a02, a11 + sh, a12, a22 + sh)
    inv = 1.0 / det
    return sh, c00 * inv, c01 * inv, c02 * inv, c11 * inv, c12 * inv, c22 * inv


@njit(cache=True, inline="always")
def store_sym3(out, i, a00, a01, a02, a11, a12, a22):
    """out[i] = the symmetric 3×3 matrix of the 6 entries."""
    out[i, 0, 0] = a00
    out[i, 0, 1] = a01
    out[i, 0, 2] = a02
    out[i, 1, 0] = a01
    out[i, 1, 1] = a11
    out[i, 1, 2] = a12
    out[i, 2, 0] = a02
    out[i, 2, 1] = a12
    out[i, 2, 2] = a22


@njit(cache=True, fastmath=_FM)
def lowrank_coef(U, v, c):
    """c = Uᵀ v for U (N, 3, k)."""
    nk = U.shape[2]
    for m in range(nk):
        c[m] = 0.0
    for i in range(v.shape[0]):
        for m in range(nk):
            c[m] += U[i, 0, m] * v[i, 0] + U[i, 1, m] * v[i, 1] + U[i, 2, m] * v[i, 2]


@njit(cache=True, fastmath=_FM)
def block_apply(bs, c, v, out):
    """out = (Z + K + zz shift + alpha U Uᵀ) v for the :class:`BlockSystem` ``bs``, with c = Uᵀ v
    precomputed; returns v·out."""
    ptr, xia, zzs = bs.ptr, bs.xia, bs.zzs
    vav = 0.0
    for i in range(ptr.shape[0] - 1):
        w = xia[i]
        y0, y1, y2 = row_add(bs.blocks, bs.idx, ptr[i], ptr[i + 1], 1, v,
                             w * v[i, 0], w * v[i, 1], (w + zzs[i]) * v[i, 2])
        y0, y1, y2 = lowrank_add(bs.U, bs.alpha, c, i, y0, y1, y2)
        out[i, 0] = y0
        out[i, 1] = y1
        out[i, 2] = y2
        vav += v[i, 0] * y0 + v[i, 1] * y1 + v[i, 2] * y2
    return vav


@njit(cache=True, fastmath=_FM)
def residual(bs, c, b, x, r, q):
    """r = b − A x for the :class:`BlockSystem` ``bs`` (q = A x and c = Uᵀ x are work); returns r·r."""
    lowrank_coef(bs.U, x, c)
    block_apply(bs, c, x, q)
    rr = 0.0
    for i in range(b.shape[0]):
        for d in range(3):
            t = b[i, d] - q[i, d]
            r[i, d] = t
            rr += t * t
    return rr


@njit(cache=True, inline="always")
def norm3(b):
    """The Euclidean norm of b (N, 3)."""
    bb = 0.0
    for i in range(b.shape[0]):
        bb += b[i, 0] * b[i, 0] + b[i, 1] * b[i, 1] + b[i, 2] * b[i, 2]
    return np.sqrt(bb)
