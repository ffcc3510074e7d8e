"""The 3×3-block matrix–vector product of the membrane velocity system, shared by the viscous CG
(:mod:`solver.physics.dissipation`) and the multigrid's CG (:mod:`solver.physics.multigrid`).

The matrix is ξM + K + zz shift + α U Uᵀ: ``xia`` (N,) the friction diagonal ξA_i, ``zzs`` (N,) an
extra zz-diagonal, ``ptr``/``idx``/``blocks`` the block-CSR K, and ``U`` (N, 3, k) a low-rank term.
"""
from __future__ import annotations

from numba import njit

_FM = {"nsz", "arcp", "contract", "reassoc"}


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
def block_apply(ptr, idx, blocks, xia, zzs, U, alpha, c, v, out):
    """out = (xi M + K + zz shift + alpha U Uᵀ) v, with c = Uᵀ v precomputed; returns v·out."""
    nk = U.shape[2]
    vav = 0.0
    for i in range(ptr.shape[0] - 1):
        w = xia[i]
        y0 = w * v[i, 0]
        y1 = w * v[i, 1]
        y2 = (w + zzs[i]) * v[i, 2]
        for k in range(ptr[i], ptr[i + 1]):
            j = idx[k]
            w0, w1, w2 = v[j, 0], v[j, 1], v[j, 2]
            y0 += blocks[k, 0, 0] * w0 + blocks[k, 0, 1] * w1 + blocks[k, 0, 2] * w2
            y1 += blocks[k, 1, 0] * w0 + blocks[k, 1, 1] * w1 + blocks[k, 1, 2] * w2
            y2 += blocks[k, 2, 0] * w0 + blocks[k, 2, 1] * w1 + blocks[k, 2, 2] * w2
        for m in range(nk):
            am = alpha * c[m]
            y0 += am * U[i, 0, m]
            y1 += am * U[i, 1, m]
            y2 += am * U[i, 2, m]
        out[i, 0] = y0
        out[i, 1] = y1
        out[i, 2] = y2
        vav += v[i, 0] * y0 + v[i, 1] * y1 + v[i, 2] * y2
    return vav
