"""Membrane viscosity (P1 Boussinesq–Scriven, docs/theory/model.md §2.3) and the velocity solve (§2.4).

The discrete velocity equation is ``(xi*M + K) v = b`` with ``M = diag(A_i) ⊗ I3`` (lumped
barycentric vertex areas), ``xi >= 0`` the friction coefficient and ``K`` the P1 finite-element
Boussinesq–Scriven viscosity matrix (``3N × 3N``, vertex-major, DOF ``3*i + c``).

Element matrix
--------------
Per triangle T (corners a, b, c; area ``a_T``; unit normal ``n``; ``P = I - n nᵀ``; P1 gradients
``g_a = (∂a_T/∂p_a)/a_T`` with ``∂a_T/∂p_a = ½ n × (p_c - p_b)``), the rate of strain is
``D = ½(P G + Gᵀ P)`` with ``G = Σ_a v_a g_aᵀ`` and the element dissipation is
``R_T = a_T [eta_s D:D + (zeta_s - eta_s)/2 (tr D)²]``.  Because the ``g_a`` are tangential
(``G P = G``, ``tr D = Σ_a v_a·g_a``), ``½ vᵀ K v = Σ_T R_T`` gives the 3×3 blocks

    K_ab = a_T [ eta_s (g_a·g_b) P + eta_s g_b g_aᵀ + (zeta_s - eta_s) g_a g_bᵀ ],

(the three terms come from ``(PG):(PG)``, ``(PG):(GᵀP)`` and ``(tr D)²``); ``K_ba = K_abᵀ``.
Rigid motions give ``P G`` antisymmetric, hence ``D = 0`` exactly: they span the null space
on a closed mesh.  On a flat mesh every normal velocity field is also in the null space.

Choice of solver
----------------
The geometry, hence ``K`` and ``M``, changes every time step, so a sparse factorization would
have to be redone every step (about 100 ms at 2562 vertices with scipy ``splu``) or lagged
(used as a preconditioner for a slightly different matrix).  The velocity changes little from
step to step, so we use conjugate gradients warm-started from the previous step's velocity
(the simulation passes the cubic extrapolation of the last four, :func:`extrapolate_velocity`),
written entirely in numba (one call per solve, no Python per iteration) on a BSR-like block
matrix whose per-face block slots are computed once per topology.  Two preconditioners share
the same 3×3 diagonal blocks of ``xi M + K`` (+ gauge terms):

* ``"jacobi"``: block Jacobi (inverted diagonal blocks), two fused passes per iteration;
* ``"ssor"``: symmetric block Gauss–Seidel ``(D+L) D⁻¹ (D+Lᵀ)`` with Eisenstat's
  trick, so an iteration costs one backward plus one forward sweep (about one matvec).  It
  needs half the iterations of block Jacobi and is 1.4–1.5× faster in wall time for ``xi > 0``.
* ``"mg"``: a geometric multigrid V-cycle on the icosphere subdivision hierarchy
  (:mod:`solver.physics.multigrid`: Galerkin coarse operators rebuilt every solve, block
  Gauss–Seidel smoothing, dense Cholesky on 42 vertices).  Its iteration count does not grow
  with N (cold: 10 at 2562–40962 vertices for ``xi = 0.5``, against 32–107 for ssor), but one
  iteration costs about 4 ssor iterations, so ``"auto"`` (default) uses it only from
  ``MG_MIN_VERTICES`` on (``MG_MIN_VERTICES_XI0`` for ``xi = 0``), on icosphere topologies;
  remeshed meshes and periodic patches keep ssor.

Measured on the 2-core Xeon dev box, single thread, icosphere radius 10, ``xi = 0.5``,
``eta_s = zeta_s = 1``, rtol 1e-10, b = A_i × (random quadratic polynomial of x/R), 40 steps in
which the positions are scaled radially by ``1 + 1e-4·N(0,1)`` per vertex and each solve is
warm-started from the previous velocity (medians; ``assemble`` = :meth:`ViscousOperator.assemble`
from ready corners; ``mesh.corner_positions`` costs another 0.04 / 0.14 / 0.6 ms, which
:meth:`ViscousOperator.assemble_from_vertices` avoids):

    =====  ========  ======================  ======================  ===========
    N      assemble  ssor solve (iters)      jacobi solve (iters)    splu
    =====  ========  ======================  ======================  ===========
    642    0.08 ms   0.31 ms (12; cold 17)   0.48 ms (24; cold 35)   15 ms
    2562   0.32 ms   2.5 ms (23; cold 33)    3.8 ms (49; cold 71)    97 ms
    10242  1.8 ms    27 ms (48; cold 66)     37 ms (108; cold 146)   800 ms
    =====  ========  ======================  ======================  ===========

So assemble + solve at 2562 vertices is about 2.8 ms (ssor) / 4.1 ms (jacobi), above the 2 ms
goal: this vertex-wise radial noise leaves a warm-start residual of about 1e-2·||b||, and the
iteration count grows like ``ell_h / h`` (``ell_h = sqrt(eta_s/xi)``, hydrodynamic length) as
block preconditioners cannot remove the ``O((ell_h/h)²)`` conditioning.  With rtol 1e-8 the
ssor solve takes 1.9 ms (16 iterations).  A smooth perturbation instead of per-vertex noise
saves only a few iterations.

``xi = 0`` (gauge-fixed, below) is much worse conditioned: cold solves on the unperturbed
sphere took 130 (ssor) / 177 (jacobi) iterations, about 18 ms, at 2562 vertices and 265 / 372
iterations, about 0.2 s, at 10242.  Beware that ``K`` itself becomes nearly singular beyond the
rigid modes when vertex stars are nearly flat (normal motion of a flat star does not stretch
any edge to first order): radial noise comparable to the vertex sagitta ``h²/2R`` drives the
7th eigenvalue of ``K`` down to 1e-12 of the largest (642 vertices, 1 % noise).  In the benchmark
above run at ``xi = 0`` with 10242 vertices the velocity then grew about 10× per step and CG
stalled after 3 steps (reported as ``converged=False``).  That is a property of the model at
``xi = 0``, not of the solver.

Gauge for ``xi = 0``
--------------------
``K`` is singular; the physical answer is the ``xi -> 0+`` limit, which is the solution with
``Nᵀ M v = 0`` for a null-space basis ``N`` of ``K``.  We solve the SPD system
``(K + alpha P_N) v = b`` with ``P_N = M N (Nᵀ M N)⁻¹ Nᵀ M`` and ``b`` projected onto the range
of ``K``; it has the same solution as the constrained problem.  ``P_N`` is applied inside the
CG matvec as a rank-k update (``P_N = U Uᵀ`` with ``U = M N L⁻ᵀ``, ``Nᵀ M N = L Lᵀ``) and,
after convergence, the solution is M-projected onto the gauge exactly.

* ``gauge="rigid"`` (closed surface): the 6 rigid motions (translations and ``ω × (x - c)``
  about the area centroid ``c``, from the current vertex positions).
* ``gauge="planar"`` (flat doubly periodic patch in the xy-plane): the x- and y-translations
  (rank 2) plus every purely normal (z) field, whose ``P_N`` term is diagonal: ``alpha A_i``
  on the zz entry of each diagonal block.  The result has ``v_z = 0``.  This assumes the patch
  is flat; it is exact only then.

Precision
---------
Everything is float64.  Float32 copies of the preconditioner data were measured and not kept: a
block matvec with float32 blocks took 0.287 against 0.274 ms at 10242 vertices (the 5 MB matrix sits
in L3 and the kernel is bound by arithmetic and latency, not traffic) and 1.18 against 1.47 ms at
40962; the SSOR iteration cannot use them at all, because with Eisenstat's trick the sweeps' blocks
*are* the CG operator (float32 blocks would change the matrix being solved, not the
preconditioner), and for the multigrid the smoother-only saving at 40962 (at most ~20 % of the
smoother time, minus a float32 copy of the fine matrix every solve) came to an estimated 4 %.

Units: lengths L, ``eta_s, zeta_s`` in force·time/length (2D viscosities), ``xi`` in
force·time/length³, areas L², ``b`` in force, ``v`` in L/time, ``K`` in force·time/length.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from solver.physics.block_matvec import (BlockSystem, invert_block, lowrank_add, lowrank_coef, mat3_vec, norm3,
                                         residual, row_add, row_sub, store_sym3)

# fastmath without nnan/ninf, so NaN checks survive; allows FMA contraction and reassociation
_FM = {"nsz", "arcp", "contract", "reassoc"}

#: vertex orderings of the block matrix (ViscousOperator(ordering=...)); "auto" picks by size
ORDERINGS = ("auto", "natural", "rcm")
#: "auto" reorders by reverse Cuthill–McKee from this many vertices on: the 10242-vertex matrix
#: (5 MB of blocks) no longer fits the cache in icosphere order; RCM halved the assembly and cut the
#: step ×1.35 there, while at 2562 the gain was within noise (module docstring)
RCM_MIN_VERTICES = 5000
#: VelocitySolver preconditioners ("auto" picks "mg" or "ssor")
PRECONDITIONERS = ("auto", "mg", "ssor", "jacobi")
#: "auto" uses the icosphere multigrid from this many vertices on (README, Performance: at 10242 it
#: was within a few % of block SSOR in the simulation step, at 40962 1.6-1.7× faster) ...
MG_MIN_VERTICES = 20000
#: ... and, for xi = 0 with the rigid gauge (CG with ssor takes 100-800 iterations there), from
#: this many on (1.7× at 2562, 2.4× at 10242 in the interleaved benchmark)
MG_MIN_VERTICES_XI0 = 2000

#: warm start of the velocity solve in a fixed-dt run: polynomial extrapolation in time of this many
#: previous velocities (Simulation keeps them; checkpoints save them).  Viscous migration scene
#: (rtol 1e-10, block-SSOR CG), mean iterations per step with k = 2 / 3 / 4 / 5 / 6 velocities:
#: 7.5 / 4.1 / 3.6 / 4.5 / 5.8 over steps 50-200 at 2562 vertices, 13.9 / 7.1 / 6.6 / 7.8 (k <= 5)
#: over steps 30-120 at 10242.  Higher orders lose because they amplify the solve error of the
#: previous velocities (rtol); in the first ~5 steps of a run the linear one is the best.
WARM_START_ORDER = 4

__all__ = ["ViscousOperator", "VelocitySolver", "SolveResult", "CGConvergenceError",
           "face_areas_from_corners", "vertex_areas_from_corners", "rigid_motion_basis",
           "extrapolate_velocity", "WARM_START_ORDER"]


# ------------------------------------------------------------------------------------------
# numba kernels: assembly
# ------------------------------------------------------------------------------------------

@njit(cache=True)
def _build_slots(faces, ptr, idx):
    """Block slot of (faces[f, a], faces[f, b]) in the CSR block pattern; diagonal slots."""
    n_f = faces.shape[0]
    n = ptr.shape[0] - 1
    slots = np.empty((n_f, 3, 3), dtype=np.int64)
    for f in range(n_f):
        for a in range(3):
            i = faces[f, a]
            for b in range(3):
                j = faces[f, b]
                s = -1
                for k in range(ptr[i], ptr[i + 1]):
                    if idx[k] == j:
                        s = k
                        break
                slots[f, a, b] = s
    diag = np.empty(n, dtype=np.int64)
    for i in range(n):
        s = -1
        for k in range(ptr[i], ptr[i + 1]):
            if idx[k] == i:
                s = k
                break
        diag[i] = s
    return slots, diag


def _permuted_pattern(ptr, idx, inv):
    """The CSR block pattern (ptr, idx) with vertex i renamed inv[i], columns sorted in each row."""
    n = ptr.shape[0] - 1
    rows = inv[np.repeat(np.arange(n), np.diff(ptr))]
    cols = inv[idx]
    order = np.lexsort((cols, rows))
    new_ptr = np.zeros(n + 1, dtype=np.int64)
    np.add.at(new_ptr, rows + 1, 1)
    return np.cumsum(new_ptr), np.ascontiguousarray(cols[order], dtype=np.int64)


@njit(cache=True, inline="always", fastmath=_FM)
def _add_diag_block(bl, o, w, eta, dz, ax, ay, az, pxx, pxy, pxz, pyy, pyz, pzz):
    """bl[o:o+9] += K_aa = w [eta |d_a|² P + zeta_s d_a d_aᵀ]   (w = 1/a_T, dz = zeta_s - eta_s)."""
    e = eta * (ax * ax + ay * ay + az * az)
    c = eta + dz
    k00 = w * (e * pxx + c * ax * ax)
    k11 = w * (e * pyy + c * ay * ay)
    k22 = w * (e * pzz + c * az * az)
    k01 = w * (e * pxy + c * ax * ay)
    k02 = w * (e * pxz + c * ax * az)
    k12 = w * (e * pyz + c * ay * az)
    bl[o] += k00
    bl[o + 1] += k01
    bl[o + 2] += k02
    bl[o + 3] += k01
    bl[o + 4] += k11
    bl[o + 5] += k12
    bl[o + 6] += k02
    bl[o + 7] += k12
    bl[o + 8] += k22


@njit(cache=True, inline="always", fastmath=_FM)
def _add_offdiag_pair(bl, o, ot, w, eta, dz, ax, ay, az, bx, by, bz, pxx, pxy, pxz, pyy, pyz, pzz):
    """bl[o:o+9] += K_ab = w [eta (d_a·d_b) P + eta d_b d_aᵀ + dz d_a d_bᵀ]; bl[ot:ot+9] += K_abᵀ."""
    we = w * eta * (ax * bx + ay * by + az * bz)
    ax, ay, az = w * ax, w * ay, w * az
    k00 = we * pxx + eta * bx * ax + dz * ax * bx
    k01 = we * pxy + eta * bx * ay + dz * ax * by
    k02 = we * pxz + eta * bx * az + dz * ax * bz
    k10 = we * pxy + eta * by * ax + dz * ay * bx
    k11 = we * pyy + eta * by * ay + dz * ay * by
    k12 = we * pyz + eta * by * az + dz * ay * bz
    k20 = we * pxz + eta * bz * ax + dz * az * bx
    k21 = we * pyz + eta * bz * ay + dz * az * by
    k22 = we * pzz + eta * bz * az + dz * az * bz
    bl[o] += k00
    bl[o + 1] += k01
    bl[o + 2] += k02
    bl[o + 3] += k10
    bl[o + 4] += k11
    bl[o + 5] += k12
    bl[o + 6] += k20
    bl[o + 7] += k21
    bl[o + 8] += k22
    bl[ot] += k00
    bl[ot + 1] += k10
    bl[ot + 2] += k20
    bl[ot + 3] += k01
    bl[ot + 4] += k11
    bl[ot + 5] += k21
    bl[ot + 6] += k02
    bl[ot + 7] += k12
    bl[ot + 8] += k22


@njit(cache=True, fastmath=_FM)
def _assemble(x, corner_idx, shifts, use_shifts, offs, bl, face_area, eta, zeta):
    """Refill the flat block array ``bl`` (9 nnzb,) and the face areas (F,).

    Corner c of face f is at ``x[corner_idx[f, c]] (+ shifts[f, c] if use_shifts)``: either
    ``x`` = vertex positions (N, 3) with ``corner_idx`` = faces, or ``x`` = the unwrapped
    corners reshaped to (3F, 3) with ``corner_idx = arange(3F).reshape(F, 3)``.
    ``offs[f]`` = 9 × block slots of face f in the order (00, 11, 22, 01, 10, 12, 21, 20, 02).
    Off-diagonal blocks are computed once per pair and written transposed to the mirror slot,
    so the assembled matrix is exactly (bitwise) symmetric.
    """
    bl[:] = 0.0
    dz = zeta - eta
    for f in range(corner_idx.shape[0]):
        i0, i1, i2 = corner_idx[f, 0], corner_idx[f, 1], corner_idx[f, 2]
        x0, y0, z0 = x[i0, 0], x[i0, 1], x[i0, 2]
        x1, y1, z1 = x[i1, 0], x[i1, 1], x[i1, 2]
        x2, y2, z2 = x[i2, 0], x[i2, 1], x[i2, 2]
        if use_shifts:
            x0 += shifts[f, 0, 0]
            y0 += shifts[f, 0, 1]
            z0 += shifts[f, 0, 2]
            x1 += shifts[f, 1, 0]
            y1 += shifts[f, 1, 1]
            z1 += shifts[f, 1, 2]
            x2 += shifts[f, 2, 0]
            y2 += shifts[f, 2, 1]
            z2 += shifts[f, 2, 2]
        ux, uy, uz = x1 - x0, y1 - y0, z1 - z0
        vx, vy, vz = x2 - x0, y2 - y0, z2 - z0
        cx, cy, cz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
        ln = np.sqrt(cx * cx + cy * cy + cz * cz)          # = 2 a_T
        face_area[f] = 0.5 * ln
        il = 1.0 / ln
        nx, ny, nz = cx * il, cy * il, cz * il
        # d_a = ∂a_T/∂p_a = ½ n × (p_c − p_b), (a, b, c) cyclic; Σ_a d_a = 0
        ex, ey, ez = x2 - x1, y2 - y1, z2 - z1
        d0x, d0y, d0z = 0.5 * (ny * ez - nz * ey), 0.5 * (nz * ex - nx * ez), 0.5 * (nx * ey - ny * ex)
        ex, ey, ez = x0 - x2, y0 - y2, z0 - z2
        d1x, d1y, d1z = 0.5 * (ny * ez - nz * ey), 0.5 * (nz * ex - nx * ez), 0.5 * (nx * ey - ny * ex)
        d2x, d2y, d2z = -d0x - d1x, -d0y - d1y, -d0z - d1z
        pxx, pxy, pxz = 1.0 - nx * nx, -nx * ny, -nx * nz
        pyy, pyz, pzz = 1.0 - ny * ny, -ny * nz, 1.0 - nz * nz
        w = 2.0 * il                                          # 1 / a_T (a_T g_a g_bᵀ = d_a d_bᵀ / a_T)
        _add_diag_block(bl, offs[f, 0], w, eta, dz, d0x, d0y, d0z, pxx, pxy, pxz, pyy, pyz, pzz)
        _add_diag_block(bl, offs[f, 1], w, eta, dz, d1x, d1y, d1z, pxx, pxy, pxz, pyy, pyz, pzz)
        _add_diag_block(bl, offs[f, 2], w, eta, dz, d2x, d2y, d2z, pxx, pxy, pxz, pyy, pyz, pzz)
        _add_offdiag_pair(bl, offs[f, 3], offs[f, 4], w, eta, dz, d0x, d0y, d0z, d1x, d1y, d1z,
                          pxx, pxy, pxz, pyy, pyz, pzz)
        _add_offdiag_pair(bl, offs[f, 5], offs[f, 6], w, eta, dz, d1x, d1y, d1z, d2x, d2y, d2z,
                          pxx, pxy, pxz, pyy, pyz, pzz)
        _add_offdiag_pair(bl, offs[f, 7], offs[f, 8], w, eta, dz, d2x, d2y, d2z, d0x, d0y, d0z,
                          pxx, pxy, pxz, pyy, pyz, pzz)


@njit(cache=True)
def _face_areas(corners, out):
    for f in range(corners.shape[0]):
        ux = corners[f, 1, 0] - corners[f, 0, 0]
        uy = corners[f, 1, 1] - corners[f, 0, 1]
        uz = corners[f, 1, 2] - corners[f, 0, 2]
        vx = corners[f, 2, 0] - corners[f, 0, 0]
        vy = corners[f, 2, 1] - corners[f, 0, 1]
        vz = corners[f, 2, 2] - corners[f, 0, 2]
        cx, cy, cz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
        out[f] = 0.5 * np.sqrt(cx * cx + cy * cy + cz * cz)


@njit(cache=True)
def _scatter_vertex_areas(faces, face_area, out):
    for i in range(out.shape[0]):
        out[i] = 0.0
    for f in range(faces.shape[0]):
        a3 = face_area[f] / 3.0
        out[faces[f, 0]] += a3
        out[faces[f, 1]] += a3
        out[faces[f, 2]] += a3


# ------------------------------------------------------------------------------------------
# numba kernels: linear algebra
# ------------------------------------------------------------------------------------------

class BlockPreconditioner(NamedTuple):
    """The diagonal blocks of the system (:func:`_diag_blocks`): ``dmat`` (N, 3, 3) D' (plus ``dshift``
    I, normally 0), ``dinv`` (N, 3, 3) D'⁻¹, ``dshift`` (N,)."""
    dmat: np.ndarray
    dinv: np.ndarray
    dshift: np.ndarray


class BlockWork(NamedTuple):
    """(N, 3) work vectors of the block CG: r (residual), rh (transformed residual, ssor), z, p, t, w, q."""
    r: np.ndarray
    rh: np.ndarray
    z: np.ndarray
    p: np.ndarray
    t: np.ndarray
    w: np.ndarray
    q: np.ndarray


@njit(cache=True, fastmath=_FM)
def _bsr_matvec(ptr, idx, blocks, v, out):
    """out = K v for the block matrix; returns v·out."""
    vkv = 0.0
    for i in range(ptr.shape[0] - 1):
        y0, y1, y2 = row_add(blocks, idx, ptr[i], ptr[i + 1], 1, v, 0.0, 0.0, 0.0)
        out[i, 0] = y0
        out[i, 1] = y1
        out[i, 2] = y2
        vkv += v[i, 0] * y0 + v[i, 1] * y1 + v[i, 2] * y2
    return vkv


@njit(cache=True)
def _diag_blocks(bs, with_lowrank, pre):
    """Diagonal 3×3 blocks of the system matrix ``bs`` and their inverses, into ``pre``
    (:class:`BlockPreconditioner`).

    ``dmat[i] = K_ii + zeta_i I + zzs_i e_z e_zᵀ (+ alpha U_i U_iᵀ if with_lowrank) + dshift_i I``
    where ``dshift_i`` is 0 unless the block is numerically singular (a flat vertex star with
    zeta = 0), in which case a tiny multiple of its trace keeps the preconditioner SPD
    (:func:`solver.physics.block_matvec.invert_block`).
    """
    blocks, xia, zzs, U, alpha = bs.blocks, bs.xia, bs.zzs, bs.U, bs.alpha
    nk = U.shape[2]
    for i in range(bs.diag.shape[0]):
        s = bs.diag[i]
        a00 = blocks[s, 0, 0] + xia[i]
        a11 = blocks[s, 1, 1] + xia[i]
        a22 = blocks[s, 2, 2] + xia[i] + zzs[i]
        a01 = blocks[s, 0, 1]
        a02 = blocks[s, 0, 2]
        a12 = blocks[s, 1, 2]
        if with_lowrank:
            for m in range(nk):
                u0, u1, u2 = U[i, 0, m], U[i, 1, m], U[i, 2, m]
                a00 += alpha * u0 * u0
                a11 += alpha * u1 * u1
                a22 += alpha * u2 * u2
                a01 += alpha * u0 * u1
                a02 += alpha * u0 * u2
                a12 += alpha * u1 * u2
        sh, i00, i01, i02, i11, i12, i22 = invert_block(a00, a01, a02, a11, a12, a22)
        pre.dshift[i] = sh
        store_sym3(pre.dmat, i, a00 + sh, a01, a02, a11 + sh, a12, a22 + sh)
        store_sym3(pre.dinv, i, i00, i01, i02, i11, i12, i22)


@njit(cache=True, fastmath=_FM)
def _precondition(dinv, r, z):
    """z = Dinv r; returns (r·z, r·r)."""
    rz = 0.0
    rr = 0.0
    for i in range(r.shape[0]):
        r0, r1, r2 = r[i, 0], r[i, 1], r[i, 2]
        z0, z1, z2 = mat3_vec(dinv, i, r0, r1, r2)
        z[i, 0] = z0
        z[i, 1] = z1
        z[i, 2] = z2
        rz += r0 * z0 + r1 * z1 + r2 * z2
        rr += r0 * r0 + r1 * r1 + r2 * r2
    return rz, rr


@njit(cache=True, fastmath=_FM)
def _forward_sweep(bs, dinv, r, out):
    """out = (D + L)⁻¹ r (block forward substitution; L = strictly lower blocks)."""
    ptr, diag = bs.ptr, bs.diag
    for i in range(r.shape[0]):
        s0, s1, s2 = row_sub(bs.blocks, bs.idx, ptr[i], diag[i], 1, out, r[i, 0], r[i, 1], r[i, 2])
        out[i, 0], out[i, 1], out[i, 2] = mat3_vec(dinv, i, s0, s1, s2)


@njit(cache=True, fastmath=_FM)
def _ssor_restart(bs, pre, r, rh, z):
    """rh = (D + L)⁻¹ r, z = D rh; returns (rh·z, z·z)."""
    _forward_sweep(bs, pre.dinv, r, rh)
    rz = 0.0
    zz = 0.0
    for i in range(r.shape[0]):
        h0, h1, h2 = rh[i, 0], rh[i, 1], rh[i, 2]
        z0, z1, z2 = mat3_vec(pre.dmat, i, h0, h1, h2)
        z[i, 0] = z0
        z[i, 1] = z1
        z[i, 2] = z2
        rz += h0 * z0 + h1 * z1 + h2 * z2
        zz += z0 * z0 + z1 * z1 + z2 * z2
    return rz, zz


@njit(cache=True, inline="always")
def _jacobi_direction(bs, wk, c, beta, first):
    """Block Jacobi, one fused pass: w = A z row by row, folded into p = z + beta p and
    q = A p = w + beta q (no separate matvec of p); returns p·q."""
    ptr, xia, zzs = bs.ptr, bs.xia, bs.zzs
    z, p, q = wk.z, wk.p, wk.q
    pq = 0.0
    for i in range(z.shape[0]):
        w = xia[i]
        y0, y1, y2 = row_add(bs.blocks, bs.idx, ptr[i], ptr[i + 1], 1, z,
                             w * z[i, 0], w * z[i, 1], (w + zzs[i]) * z[i, 2])
        y0, y1, y2 = lowrank_add(bs.U, bs.alpha, c, i, y0, y1, y2)
        if first:                      # explicit, so stale NaN in reused buffers cannot leak
            p0, p1, p2 = z[i, 0], z[i, 1], z[i, 2]
            q0, q1, q2 = y0, y1, y2
        else:
            p0 = z[i, 0] + beta * p[i, 0]
            p1 = z[i, 1] + beta * p[i, 1]
            p2 = z[i, 2] + beta * p[i, 2]
            q0 = y0 + beta * q[i, 0]
            q1 = y1 + beta * q[i, 1]
            q2 = y2 + beta * q[i, 2]
        p[i, 0] = p0
        p[i, 1] = p1
        p[i, 2] = p2
        q[i, 0] = q0
        q[i, 1] = q1
        q[i, 2] = q2
        pq += p0 * q0 + p1 * q1 + p2 * q2
    return pq


@njit(cache=True, inline="always")
def _cg_step(x, dirn, res, q, m, z, a, z_norm):
    """x += a dirn; res -= a q; z = m res (m (N, 3, 3) blocks); returns (res·z, ||z||) if ``z_norm``
    else (res·z, ||res||): the update of both preconditioners (Jacobi: dirn = p, res = r, m = D'⁻¹;
    ssor: dirn = t, res = rh, m = D')."""
    rz_new = 0.0
    nn = 0.0
    for i in range(res.shape[0]):
        x[i, 0] += a * dirn[i, 0]
        x[i, 1] += a * dirn[i, 1]
        x[i, 2] += a * dirn[i, 2]
        h0 = res[i, 0] - a * q[i, 0]
        h1 = res[i, 1] - a * q[i, 1]
        h2 = res[i, 2] - a * q[i, 2]
        res[i, 0] = h0
        res[i, 1] = h1
        res[i, 2] = h2
        z0, z1, z2 = mat3_vec(m, i, h0, h1, h2)
        z[i, 0] = z0
        z[i, 1] = z1
        z[i, 2] = z2
        rz_new += h0 * z0 + h1 * z1 + h2 * z2
        if z_norm:
            nn += z0 * z0 + z1 * z1 + z2 * z2
        else:
            nn += h0 * h0 + h1 * h1 + h2 * h2
    return rz_new, np.sqrt(nn)


@njit(cache=True, inline="always")
def _ssor_direction(bs, pre, wk, c, beta, first):
    """Block SSOR with Eisenstat's trick, a backward and a forward sweep: p = z + beta p,
    t = (D' + Lᵀ)⁻¹ p, c = Uᵀ t; w = (D' + L)⁻¹ (p − D' t − dshift t + alpha U c), q = t + w = Â p.
    Returns p·q."""
    ptr, idx, diag, blocks, U = bs.ptr, bs.idx, bs.diag, bs.blocks, bs.U
    dmat, dinv, dshift = pre.dmat, pre.dinv, pre.dshift
    z, p, t, w, q = wk.z, wk.p, wk.t, wk.w, wk.q
    n = z.shape[0]
    nk = U.shape[2]
    for m in range(nk):
        c[m] = 0.0
    for i in range(n - 1, -1, -1):
        if first:                      # explicit, so stale NaN in reused buffers cannot leak
            p0, p1, p2 = z[i, 0], z[i, 1], z[i, 2]
        else:
            p0 = z[i, 0] + beta * p[i, 0]
            p1 = z[i, 1] + beta * p[i, 1]
            p2 = z[i, 2] + beta * p[i, 2]
        p[i, 0] = p0
        p[i, 1] = p1
        p[i, 2] = p2
        # descending, as i: one backward stream
        p0, p1, p2 = row_sub(blocks, idx, ptr[i + 1] - 1, diag[i], -1, t, p0, p1, p2)
        t0, t1, t2 = mat3_vec(dinv, i, p0, p1, p2)
        t[i, 0] = t0
        t[i, 1] = t1
        t[i, 2] = t2
        for m in range(nk):
            c[m] += U[i, 0, m] * t0 + U[i, 1, m] * t1 + U[i, 2, m] * t2
    pq = 0.0
    for i in range(n):
        t0, t1, t2 = t[i, 0], t[i, 1], t[i, 2]
        p0, p1, p2 = p[i, 0], p[i, 1], p[i, 2]
        sh = dshift[i]
        d0, d1, d2 = mat3_vec(dmat, i, t0, t1, t2)
        s0, s1, s2 = lowrank_add(U, bs.alpha, c, i, p0 - sh * t0 - d0, p1 - sh * t1 - d1, p2 - sh * t2 - d2)
        s0, s1, s2 = row_sub(blocks, idx, ptr[i], diag[i], 1, w, s0, s1, s2)
        w0, w1, w2 = mat3_vec(dinv, i, s0, s1, s2)
        w[i, 0] = w0
        w[i, 1] = w1
        w[i, 2] = w2
        q0, q1, q2 = t0 + w0, t1 + w1, t2 + w2
        q[i, 0] = q0
        q[i, 1] = q1
        q[i, 2] = q2
        pq += p0 * q0 + p1 * q1 + p2 * q2
    return pq


@njit(cache=True, inline="always")
def _restart(bs, ssor, pre, wk, c, rr):
    """Preconditioned residual from the true residual ``wk.r`` (r·r = ``rr``): ssor, rh = (D'+L)⁻¹ r and
    z = D' rh; Jacobi, z = D'⁻¹ r and c = Uᵀ z.  Returns (r·z, ratio) with ``ratio`` the factor that turns
    the iteration's residual norm into an estimate of ||r|| (1 for Jacobi, ||r|| / ||D' rh|| for ssor)."""
    if ssor:
        rz, zz = _ssor_restart(bs, pre, wk.r, wk.rh, wk.z)
        return rz, (np.sqrt(rr / zz) if zz > 0.0 else 1.0)
    rz, _ = _precondition(pre.dinv, wk.r, wk.z)
    lowrank_coef(bs.U, wk.z, c)
    return rz, 1.0


@njit(cache=True, fastmath=_FM)
def _pcg_block(bs, ssor, pre, b, x, wk, c, rtol, maxiter):
    """Preconditioned CG on the :class:`BlockSystem` ``bs`` (``(Z + K + gauge) x = b``), warm-started
    from x, with the diagonal blocks ``pre`` (:class:`BlockPreconditioner`, :func:`_diag_blocks`) and the
    work vectors ``wk`` (:class:`BlockWork`); ``c`` (max(k, 1),) holds Uᵀ of a vector.

    ``ssor`` False — block Jacobi: two fused passes per iteration, (1) ``w = A z`` row by row folded
    into ``p = z + beta p`` and ``q = A p = w + beta q`` with ``p·q``, (2) ``x += a p``, ``r -= a q``,
    ``z = D⁻¹ r`` with ``r·z``, ``r·r`` and ``c = Uᵀ z``.

    ``ssor`` True — the symmetric block Gauss–Seidel preconditioner ``M = (D'+L) D'⁻¹ (D'+Lᵀ)``
    (``D' = dmat``, the diagonal blocks + ``dshift I``, normally 0; ``L`` the strictly lower blocks)
    with Eisenstat's trick: CG runs on ``Â = (D'+L)⁻¹ A (D'+Lᵀ)⁻¹`` with preconditioner ``D'``, where
    ``Â p = t + (D'+L)⁻¹ (p - D' t - dshift t + alpha U Uᵀ t)``, ``t = (D'+Lᵀ)⁻¹ p``; one iteration is
    one backward and one forward block sweep (about one matvec) and ``x`` is updated with ``t``
    directly.  The transformed residual ``rh = (D'+L)⁻¹ (b - A x)`` drives the iteration; ``||D' rh||``
    times the last measured ratio ``||r|| / ||D' rh||`` predicts the true residual.

    Both stop when the *true* residual satisfies ``||b - A x|| <= rtol ||b||`` (the predicted one is
    re-verified; CG restarts from the true residual if they disagree).  Returns
    ``(iterations, rel_res, ok)``.
    """
    bnorm = norm3(b)
    if bnorm == 0.0:
        x[:, :] = 0.0
        return 0, 0.0, True
    tol = rtol * bnorm
    rr = residual(bs, c, b, x, wk.r, wk.q)
    if np.sqrt(rr) <= tol:
        return 0, np.sqrt(rr) / bnorm, True
    rz, ratio = _restart(bs, ssor, pre, wk, c, rr)
    beta = 0.0
    first = True                       # first iteration: p = z
    it = 0
    ok = False
    while it < maxiter:
        if ssor:
            pq = _ssor_direction(bs, pre, wk, c, beta, first)
        else:
            pq = _jacobi_direction(bs, wk, c, beta, first)
        if not (pq > 0.0) or not (rz > 0.0):       # breakdown, non-SPD or NaN
            break
        a = rz / pq
        if ssor:
            rz_new, res = _cg_step(x, wk.t, wk.rh, wk.q, pre.dmat, wk.z, a, True)
        else:
            rz_new, res = _cg_step(x, wk.p, wk.r, wk.q, pre.dinv, wk.z, a, False)
            lowrank_coef(bs.U, wk.z, c)
        it += 1
        if not (res == res):           # NaN
            break
        if res * ratio <= tol:
            rr = residual(bs, c, b, x, wk.r, wk.q)
            if np.sqrt(rr) <= tol:
                ok = True
                break
            # the predicted residual drifted from the true one: restart from the true residual
            rz, ratio = _restart(bs, ssor, pre, wk, c, rr)
            first = True
            continue
        beta = rz_new / rz
        rz = rz_new
        first = False
    if not ok:
        rr = residual(bs, c, b, x, wk.r, wk.q)
    return it, np.sqrt(rr) / bnorm, ok


# ------------------------------------------------------------------------------------------
# Python API
# ------------------------------------------------------------------------------------------

@njit(cache=True)
def _gather_rows(src, perm, out):
    """out[k] = src[perm[k]] for (N, m) arrays (topology -> internal order); returns out."""
    for k in range(perm.shape[0]):
        for d in range(src.shape[1]):
            out[k, d] = src[perm[k], d]
    return out


@njit(cache=True)
def _scatter_rows(src, perm, out):
    """out[perm[k]] = src[k] (internal -> topology order); returns out."""
    for k in range(perm.shape[0]):
        for d in range(src.shape[1]):
            out[perm[k], d] = src[k, d]
    return out


@njit(cache=True)
def _extrapolate(hist, w, out):
    """out = Σ_j w[j] hist[j] over flat arrays, j ascending (so resumed runs repeat it bitwise)."""
    h0 = hist[0]
    w0 = w[0]
    for i in range(out.shape[0]):
        out[i] = w0 * h0[i]
    for j in range(1, w.shape[0]):
        hj = hist[j]
        wj = w[j]
        for i in range(out.shape[0]):
            out[i] += wj * hj[i]


def extrapolate_velocity(history) -> np.ndarray:
    """Warm start ``Σ_j (-1)^j C(k, j+1) v^{n-1-j}``: the degree-(k−1) polynomial through the last
    k velocities (newest first, each (N, 3) [L/time], equal time steps) evaluated one step ahead;
    k = 2 is ``2 v^{n-1} − v^{n-2}``.  Returns a new (N, 3) array."""
    from math import comb
    k = len(history)
    w = np.array([(-1.0) ** j * comb(k, j + 1) for j in range(k)])
    h = tuple(np.ascontiguousarray(v, dtype=np.float64).reshape(-1) for v in history)
    out = np.empty(h[0].shape[0])
    _extrapolate(h, w, out)
    return out.reshape(np.shape(history[0]))


def face_areas_from_corners(corners: np.ndarray) -> np.ndarray:
    """Triangle areas (F,) [L²] from unwrapped corner positions (F, 3, 3) [L]."""
    c = np.ascontiguousarray(corners, dtype=np.float64)
    out = np.empty(c.shape[0])
    _face_areas(c, out)
    return out


def vertex_areas_from_corners(faces: np.ndarray, corners: np.ndarray, n_vertices: int) -> np.ndarray:
    """Barycentric vertex areas A_i (N,) [L²] = Σ incident face areas / 3."""
    out = np.empty(int(n_vertices))
    _scatter_vertex_areas(np.ascontiguousarray(faces, dtype=np.int64), face_areas_from_corners(corners), out)
    return out


def rigid_motion_basis(positions: np.ndarray, areas: np.ndarray) -> np.ndarray:
    """The 6 rigid motions as columns, shape (N, 3, 6).

    Columns 0..2: unit translations e_x, e_y, e_z [L/time per unit]; columns 3..5: rotations
    ``e_k × (x_i - c)`` about the area centroid ``c = Σ A_i x_i / Σ A_i``.
    """
    x = np.asarray(positions, dtype=np.float64)
    a = np.asarray(areas, dtype=np.float64)
    r = x - (a @ x) / a.sum()
    n = np.zeros((x.shape[0], 3, 6))
    n[:, 0, 0] = n[:, 1, 1] = n[:, 2, 2] = 1.0
    # e_x × r = (0, -r_z, r_y), e_y × r = (r_z, 0, -r_x), e_z × r = (-r_y, r_x, 0)
    n[:, 1, 3], n[:, 2, 3] = -r[:, 2], r[:, 1]
    n[:, 0, 4], n[:, 2, 4] = r[:, 2], -r[:, 0]
    n[:, 0, 5], n[:, 1, 5] = -r[:, 1], r[:, 0]
    return n


class ViscousOperator:
    """P1 Boussinesq–Scriven viscosity matrix K (3N × 3N) in 3×3 block-sparse form.

    The block pattern is the one-ring pattern ``topology.neighbor_ptr / neighbor_idx``; the 9
    block slots of every face are computed once here, so :meth:`assemble` refills the blocks
    in one numba pass without any search.  Periodic patches work through the unwrapped corner
    positions (the operator only sees corners and vertex indices).

    Parameters
    ----------
    topology : solver.mesh.topology.Topology
    eta_s, zeta_s : float >= 0
        Surface shear and dilatational viscosities [force·time/length].

    Attributes
    ----------
    n_vertices : int
    ptr, idx : (N+1,), (nnzb,) int64
        CSR block pattern (rows: vertex i, columns: one-ring vertex j).
    blocks : (nnzb, 3, 3) float64
        Block ``k`` couples ``v[idx[k]]`` into row ``i`` [force·time/length] (a view of the
        flat array the kernels fill; refilled in place by :meth:`assemble`).
    slots : (F, 3, 3) int64
        ``slots[f, a, b]`` = block index of (faces[f, a], faces[f, b]); ``diag_slots`` (N,).
    face_area : (F,) float64
        Triangle areas of the last :meth:`assemble` [L²].
    """

    def __init__(self, topology, eta_s: float, zeta_s: float, ordering: str = "auto"):
        eta_s, zeta_s = float(eta_s), float(zeta_s)
        if not (np.isfinite(eta_s) and eta_s >= 0 and np.isfinite(zeta_s) and zeta_s >= 0):
            raise ValueError(f"eta_s and zeta_s must be finite and >= 0, got {eta_s!r}, {zeta_s!r}")
        if ordering not in ORDERINGS:
            raise ValueError(f"ordering = {ordering!r} is invalid: allowed are {', '.join(map(repr, ORDERINGS))}")
        self.eta_s, self.zeta_s = eta_s, zeta_s
        self.topology = topology
        faces = np.ascontiguousarray(topology.faces, dtype=np.int64)
        self.n_vertices = int(topology.n_vertices)
        ptr = np.ascontiguousarray(topology.neighbor_ptr, dtype=np.int64)
        idx = np.ascontiguousarray(topology.neighbor_idx, dtype=np.int64)
        rows = np.repeat(np.arange(self.n_vertices), np.diff(ptr))
        if np.any((np.diff(idx) <= 0) & (rows[1:] == rows[:-1])):
            raise ValueError("topology.neighbor_idx must be sorted and unique within each row")
        if ordering == "auto":
            ordering = "rcm" if self.n_vertices >= RCM_MIN_VERTICES else "natural"
        self.ordering = ordering
        self.perm = self._inv = None
        self._face_order = None
        if ordering == "rcm":
            # internal vertex k is topology vertex perm[k]; faces sorted by their first internal vertex
            from scipy.sparse import csr_matrix
            from scipy.sparse.csgraph import reverse_cuthill_mckee
            graph = csr_matrix((np.ones(idx.shape[0]), idx, ptr), shape=(self.n_vertices,) * 2)
            self.perm = np.ascontiguousarray(reverse_cuthill_mckee(graph, symmetric_mode=True), dtype=np.int64)
            self._inv = np.empty_like(self.perm)
            self._inv[self.perm] = np.arange(self.n_vertices)
            internal = self._inv[faces]
            self._face_order = np.argsort(internal.min(axis=1), kind="stable")
            faces = np.ascontiguousarray(faces[self._face_order])
            ptr, idx = _permuted_pattern(ptr, idx, self._inv)
            internal = np.ascontiguousarray(self._inv[faces])
        else:
            internal = faces
        self.faces = faces                                     # topology vertex ids, internal face order
        self.ptr, self.idx = ptr, idx                          # internal vertex order
        self.slots, self.diag_slots = _build_slots(internal, self.ptr, self.idx)
        if (self.slots < 0).any() or (self.diag_slots < 0).any():
            raise ValueError("topology neighbour pattern does not contain every face's vertex pairs")
        s = self.slots
        order = [(0, 0), (1, 1), (2, 2), (0, 1), (1, 0), (1, 2), (2, 1), (2, 0), (0, 2)]
        self._offs = np.ascontiguousarray(np.stack([9 * s[:, a, b] for a, b in order], axis=1))
        self._flat = np.zeros(9 * self.idx.shape[0])
        self.blocks = self._flat.reshape(-1, 3, 3)              # a view: (nnzb, 3, 3)
        self._face_area = np.zeros(self.faces.shape[0])
        self._corner_ids = np.arange(3 * self.n_faces, dtype=np.int64).reshape(-1, 3)
        self._no_shift = np.zeros((1, 3, 3))
        self.assembled = False

    @property
    def face_area(self) -> np.ndarray:
        """Triangle areas (F,) [L²] of the last assemble, in ``topology.faces`` order."""
        if self._face_order is None:
            return self._face_area
        out = np.empty_like(self._face_area)
        out[self._face_order] = self._face_area
        return out

    def to_internal(self, a: np.ndarray) -> np.ndarray:
        """A per-vertex array (N, ...) in the internal vertex order (itself when not reordered)."""
        return a if self.perm is None else a[self.perm]

    def from_internal(self, a: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`to_internal`."""
        return a if self._inv is None else a[self._inv]

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    def assemble(self, corners: np.ndarray) -> None:
        """Refill K from unwrapped corner positions ``corners`` (F, 3, 3) [L]."""
        c = corners
        if c.dtype != np.float64 or not c.flags.c_contiguous:
            c = np.ascontiguousarray(c, dtype=np.float64)
        if c.shape != (self.n_faces, 3, 3):
            raise ValueError(f"corners must have shape ({self.n_faces}, 3, 3), got {c.shape}")
        if self._face_order is not None:
            c = np.ascontiguousarray(c[self._face_order])
        _assemble(c.reshape(-1, 3), self._corner_ids, self._no_shift, False, self._offs, self._flat,
                  self._face_area, self.eta_s, self.zeta_s)
        self.assembled = True

    def assemble_from_vertices(self, positions: np.ndarray, face_shifts: np.ndarray | None = None) -> None:
        """Same as ``assemble(mesh.corner_positions(positions))`` without the (F, 3, 3) temporary.

        positions : (N, 3) [L]; face_shifts : (F, 3, 3) periodic corner offsets or None.
        """
        x = positions
        if x.dtype != np.float64 or not x.flags.c_contiguous:
            x = np.ascontiguousarray(x, dtype=np.float64)
        if x.shape != (self.n_vertices, 3):
            raise ValueError(f"positions must have shape ({self.n_vertices}, 3), got {x.shape}")
        if face_shifts is None:
            sh, use = self._no_shift, False
        else:
            sh = np.ascontiguousarray(face_shifts, dtype=np.float64)
            if sh.shape != (self.n_faces, 3, 3):
                raise ValueError(f"face_shifts must have shape ({self.n_faces}, 3, 3), got {sh.shape}")
            if self._face_order is not None:
                sh = np.ascontiguousarray(sh[self._face_order])
            use = True
        _assemble(x, self.faces, sh, use, self._offs, self._flat, self._face_area, self.eta_s, self.zeta_s)
        self.assembled = True

    def vertex_areas(self, out: np.ndarray | None = None) -> np.ndarray:
        """Barycentric vertex areas (N,) [L²] of the last :meth:`assemble`."""
        out = np.empty(self.n_vertices) if out is None else out
        _scatter_vertex_areas(self.faces, self._face_area, out)
        return out

    def matvec(self, v: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """K v for v (N, 3) [L/time]; returns (N, 3) [force]."""
        v = np.ascontiguousarray(self.to_internal(np.asarray(v, dtype=np.float64).reshape(self.n_vertices, 3)))
        y = np.empty((self.n_vertices, 3))
        _bsr_matvec(self.ptr, self.idx, self.blocks, v, y)
        if out is None:
            return self.from_internal(y)
        out[...] = self.from_internal(y)
        return out

    def dissipation(self, v: np.ndarray) -> float:
        """Viscous dissipation function ½ vᵀ K v = Σ_T R_T [force·L/time] for v (N, 3)."""
        v = np.ascontiguousarray(self.to_internal(np.asarray(v, dtype=np.float64).reshape(self.n_vertices, 3)))
        return 0.5 * _bsr_matvec(self.ptr, self.idx, self.blocks, v, np.empty((self.n_vertices, 3)))

    def to_scipy(self):
        """K as a ``scipy.sparse.bsr_matrix`` (3N × 3N, blocksize 3, topology vertex order), a copy."""
        import scipy.sparse as sp
        n3 = 3 * self.n_vertices
        k = sp.bsr_matrix((self.blocks.copy(), self.idx.copy(), self.ptr.copy()), shape=(n3, n3))
        if self._inv is None:
            return k
        dof = (3 * self._inv[:, None] + np.arange(3)).reshape(-1)    # internal DOF of each topology DOF
        return sp.bsr_matrix(k.tocsr()[dof][:, dof], blocksize=(3, 3))

    def diagonal_blocks(self) -> np.ndarray:
        """Diagonal 3×3 blocks K_ii, shape (N, 3, 3) in topology vertex order, a copy."""
        return self.blocks[self.from_internal(self.diag_slots)]

    def diagonal_mean(self) -> float:
        """mean(diag K) over the 3N diagonal entries."""
        d = self.blocks[self.diag_slots]
        return float(np.trace(d, axis1=1, axis2=2).sum() / (3 * self.n_vertices))


class SolveResult(NamedTuple):
    """Velocity solve outcome: v (N, 3) [L/time], CG iterations, final true relative residual
    ``||b - A v|| / ||b||`` (b after range projection when gauged), and the convergence flag."""
    v: np.ndarray
    iterations: int
    rel_residual: float
    converged: bool


class CGConvergenceError(RuntimeError):
    """Raised by :meth:`VelocitySolver.solve` with ``raise_on_failure=True``."""

    def __init__(self, message: str, result: SolveResult):
        super().__init__(message)
        self.result = result


class VelocitySolver:
    """Solve ``(Z + K) v = b`` (``Z = diag(zeta_i) ⊗ I3``, per-vertex friction; ``xi M`` for a
    uniform ``xi``) by preconditioned CG in numba, warm-started.

    Work buffers (residuals, search directions, preconditioner blocks, ...) are allocated once
    (N is fixed until the topology changes; build a new solver after remeshing).

    Parameters
    ----------
    operator : ViscousOperator
        Must be :meth:`ViscousOperator.assemble`-d for the current geometry before ``solve``.
    rtol : float
        Default stopping tolerance on the true residual: ``||b - A v|| <= rtol ||b||``.
    maxiter : int or None
        Default iteration cap (``max(200, 3N)`` if None).
    preconditioner : {"auto", "mg", "ssor", "jacobi"}
        ``"mg"``: CG preconditioned by a geometric multigrid V-cycle on the icosphere subdivision
        hierarchy (:mod:`solver.physics.multigrid`; Galerkin coarse operators rebuilt every solve);
        only for icosphere topologies.  ``"auto"`` (default): ``"mg"`` from ``MG_MIN_VERTICES`` on
        when the hierarchy is there, and for ``xi = 0`` with the rigid gauge already from
        ``MG_MIN_VERTICES_XI0``; else ``"ssor"``.  ``last_preconditioner`` says which one the last
        solve used.
        ``"jacobi"``: 3×3 block Jacobi (inverted diagonal blocks of ``xi M + K`` + gauge terms).
        ``"ssor"`` (default): symmetric block Gauss–Seidel ``(D+L) D⁻¹ (D+Lᵀ)`` with the same
        diagonal blocks, applied with Eisenstat's trick (about one matvec per iteration); it
        halves the iteration count and was 1.5–1.7× faster in wall time (module docstring).
    """

    def __init__(self, operator: ViscousOperator, rtol: float = 1e-10, maxiter: int | None = None,
                 preconditioner: str = "auto"):
        if preconditioner not in PRECONDITIONERS:
            raise ValueError(f"preconditioner must be one of {', '.join(map(repr, PRECONDITIONERS))}, "
                             f"got {preconditioner!r}")
        self.op = operator
        n = operator.n_vertices
        self._mg = None
        self._mg_auto_xi0_only = False
        if preconditioner in ("auto", "mg"):
            from solver.physics.multigrid import MultigridPreconditioner, icosphere_hierarchy
            if preconditioner == "mg" or n >= MG_MIN_VERTICES:
                hier = icosphere_hierarchy(operator.topology)
                if hier is not None:
                    self._mg = MultigridPreconditioner(operator, hier)
                    preconditioner = "mg"
                elif preconditioner == "mg":
                    raise ValueError('preconditioner="mg" needs an icosphere topology (its subdivision '
                                     'hierarchy); this one has none (remeshed or periodic?)')
                else:
                    preconditioner = "ssor"
            else:
                # "auto" below MG_MIN_VERTICES: ssor, and the multigrid only for the much harder
                # xi = 0 solves from MG_MIN_VERTICES_XI0 on, set up at the first such solve (its
                # hierarchy and setup cost ~0.1 s at 2562 vertices, too much for every env reset)
                if n >= MG_MIN_VERTICES_XI0:
                    def _lazy():
                        h = icosphere_hierarchy(operator.topology)
                        return None if h is None else MultigridPreconditioner(operator, h)
                    self._mg = _lazy
                    self._mg_auto_xi0_only = True
                preconditioner = "ssor"
        self.preconditioner = preconditioner
        #: the preconditioner of the last solve ("auto" below MG_MIN_VERTICES: "mg" only for xi = 0)
        self.last_preconditioner = preconditioner
        self.n_vertices = n
        self.rtol = float(rtol)
        self.maxiter = int(maxiter) if maxiter is not None else max(200, 3 * n)
        self._work = BlockWork(*np.zeros((7, n, 3)))     # r, rh, z, p, t, w, q
        self._b = np.zeros((n, 3))
        self._pre = BlockPreconditioner(np.zeros((n, 3, 3)), np.zeros((n, 3, 3)), np.zeros(n))
        self._xia = np.zeros(n)
        self._zzs = np.zeros(n)
        self._zzs0 = np.zeros(n)
        self._u0 = np.zeros((n, 3, 0))
        self._c = np.zeros(6)
        self.last_alpha = 0.0

    # -- gauge helpers ------------------------------------------------------------------
    def _gauge_terms(self, gauge, areas, positions, b):
        """Return (U (N,3,k), zz shift (N,), alpha, Q (N,3,k)); writes the projected b to _b.

        ``Q = N L⁻ᵀ`` is an M-orthonormal null-space basis (``Qᵀ M Q = I``) and ``U = M Q``, so
        ``P_N = U Uᵀ`` and the M-orthogonal projector onto the null space is ``Q Uᵀ``.
        """
        n = self.n_vertices
        alpha = self.op.diagonal_mean() / float(np.mean(areas))
        bp = self._b
        bp[...] = b
        if gauge == "rigid":
            if positions is None:
                raise ValueError('gauge="rigid" needs the current vertex positions (N, 3)')
            x = np.asarray(positions, dtype=np.float64)
            if x.shape != (n, 3):
                raise ValueError(f"positions must have shape ({n}, 3), got {x.shape}")
            basis = rigid_motion_basis(x, areas)                       # (N, 3, 6)
            nf = basis.reshape(3 * n, 6)
            # Euclidean projection of b onto range(K) = null(K)^⊥ (zero net force and torque)
            coef = np.linalg.solve(nf.T @ nf, nf.T @ bp.reshape(-1))
            bp -= (nf @ coef).reshape(n, 3)
            zzs = self._zzs0
        elif gauge == "planar":
            basis = np.zeros((n, 3, 2))
            basis[:, 0, 0] = 1.0
            basis[:, 1, 1] = 1.0
            bp[:, 0] -= bp[:, 0].mean()
            bp[:, 1] -= bp[:, 1].mean()
            bp[:, 2] = 0.0                                            # every z field is null
            np.multiply(areas, alpha, out=self._zzs)                  # P_N of the z modes
            zzs = self._zzs
        else:
            raise ValueError(f'zeta = 0 (xi = 0) needs gauge="rigid" (closed surface) or "planar" '
                             f'(flat periodic patch), got {gauge!r}')
        k = basis.shape[2]
        nf = basis.reshape(3 * n, k)
        mw = (basis * areas[:, None, None]).reshape(3 * n, k)        # M N
        chol = np.linalg.cholesky(nf.T @ mw)                          # Nᵀ M N = L Lᵀ
        q = np.linalg.solve(chol, nf.T).T                             # N L⁻ᵀ
        u = np.ascontiguousarray((q * np.repeat(areas, 3)[:, None]).reshape(n, 3, k))
        return u, zzs, alpha, q.reshape(n, 3, k)

    def _solve_single_level(self, rhs, x, zzs, u, alpha, rtol, maxiter):
        op = self.op
        bs = BlockSystem(op.ptr, op.idx, op.diag_slots, op.blocks, self._xia, zzs, u, float(alpha))
        jac = self.last_preconditioner == "jacobi"
        _diag_blocks(bs, jac, self._pre)
        return _pcg_block(bs, not jac, self._pre, rhs, x, self._work, self._c, rtol, maxiter)

    # -- solve ---------------------------------------------------------------------------
    def solve(self, b: np.ndarray, zeta: np.ndarray, x0: np.ndarray | None = None, *,
              areas: np.ndarray | None = None, gauge: str | None = None, positions: np.ndarray | None = None,
              rtol: float | None = None, maxiter: int | None = None,
              out: np.ndarray | None = None, raise_on_failure: bool = False) -> SolveResult:
        """Solve ``(Z + K) v = b`` for the velocity, ``Z = diag(zeta_i) ⊗ I3``.

        Parameters
        ----------
        b : (N, 3) float64
            Right-hand side [force], e.g. ``-∇U + Z u_e``.
        zeta : (N,) float64, every entry finite and >= 0
            Per-vertex friction diagonal ``zeta_i = xi_i A_i`` [force·time/length] (a scene's
            uniform ``xi`` gives ``xi * A``, i.e. ``Z = xi M``).  All zero (frictionless)
            requires ``gauge``; any positive entry makes the system SPD without one (unless every
            frictional vertex lies on one line, which leaves a rotation free).
        x0 : (N, 3) or None
            Warm start, normally the previous step's velocity; zeros if None.
        areas : (N,) float64 or None
            Barycentric vertex areas A_i [L²] (``M = diag(A_i) ⊗ I3``): read only when ``zeta``
            is all zero (the gauge's M-projection and the multigrid's shift); None takes
            :meth:`ViscousOperator.vertex_areas` of the last assemble.
        gauge : {"rigid", "planar"} or None
            Used only when ``zeta`` is all zero (module docstring); ignored otherwise.
        positions : (N, 3)
            Current vertex positions (the ones K was assembled from), needed for
            ``gauge="rigid"`` (rotations about the area centroid).
        rtol, maxiter : optional overrides of the defaults.
        out : (N, 3) float64 C-contiguous, optional
            Written in place and returned as ``v`` (may be ``x0`` itself).
        raise_on_failure : bool
            Raise :class:`CGConvergenceError` instead of returning ``converged=False``.

        Returns
        -------
        SolveResult(v (N, 3) [L/time], iterations, rel_residual, converged).  With a gauge the
        residual refers to the range-projected b, and ``v`` satisfies ``Nᵀ M v = 0`` to
        round-off (it is M-projected after the solve; planar: ``v_z = 0`` exactly).
        """
        op = self.op
        n = self.n_vertices
        if not op.assembled:
            raise RuntimeError("ViscousOperator.assemble(corners) must be called before solve")
        b = np.asarray(b, dtype=np.float64)
        zeta = np.asarray(zeta, dtype=np.float64)
        if b.shape != (n, 3) or zeta.shape != (n,):
            raise ValueError(f"b must be ({n}, 3) and zeta ({n},), got {b.shape}, {zeta.shape}")
        if not (np.isfinite(zeta).all() and (zeta >= 0.0).all()):
            bad = int(np.flatnonzero(~(np.isfinite(zeta) & (zeta >= 0.0)))[0])
            raise ValueError(f"zeta must be finite and >= 0 at every vertex, got zeta[{bad}] = {float(zeta[bad])!r}")
        frictional = bool(zeta.any())
        if not frictional:
            areas = self.op.vertex_areas() if areas is None else np.asarray(areas, dtype=np.float64)
            if areas.shape != (n,):
                raise ValueError(f"areas must have shape ({n},), got {areas.shape}")
        rtol = self.rtol if rtol is None else float(rtol)
        maxiter = self.maxiter if maxiter is None else int(maxiter)

        user_out = None
        if op.perm is not None:
            # solve in the operator's internal (cache-friendly) vertex order, hand back topology order
            if x0 is not None and np.shape(x0) != (n, 3):
                raise ValueError(f"x0 must have shape ({n}, 3), got {np.shape(x0)}")
            if out is not None and (out.shape != (n, 3) or out.dtype != np.float64 or not out.flags.c_contiguous):
                raise ValueError(f"out must be a C-contiguous float64 array of shape ({n}, 3)")
            perm = op.perm
            b = _gather_rows(np.ascontiguousarray(b), perm, np.empty((n, 3)))
            zeta = _gather_rows(np.ascontiguousarray(zeta).reshape(n, 1), perm, np.empty((n, 1))).reshape(n)
            if not frictional:                                        # only the gauge reads them
                areas = _gather_rows(np.ascontiguousarray(areas).reshape(n, 1), perm, np.empty((n, 1))).reshape(n)
                if positions is not None:
                    positions = np.asarray(positions, dtype=np.float64)[perm]
            x = np.zeros((n, 3))                                      # the internal-order iterate
            if x0 is not None:
                _gather_rows(np.ascontiguousarray(x0, dtype=np.float64), perm, x)
            user_out, out, x0 = out, x, x

        if out is None:
            x = np.zeros((n, 3)) if x0 is None else np.array(x0, dtype=np.float64, order="C", copy=True)
            if x.shape != (n, 3):
                raise ValueError(f"x0 must have shape ({n}, 3), got {x.shape}")
        else:
            x = out
            if x.shape != (n, 3) or x.dtype != np.float64 or not x.flags.c_contiguous:
                raise ValueError(f"out must be a C-contiguous float64 array of shape ({n}, 3)")
            if x0 is None:
                x[...] = 0.0
            elif x0 is not x:
                x[...] = x0

        self._xia[...] = zeta
        if frictional:
            u, zzs, alpha, q = self._u0, self._zzs0, 0.0, None
            rhs = b if b.flags.c_contiguous else np.ascontiguousarray(b)
        else:
            if op.eta_s <= 0.0:
                raise ValueError("zeta = 0 (xi = 0) needs eta_s > 0 (otherwise K has a huge null space)")
            if gauge == "rigid" and op.zeta_s <= 0.0:
                raise ValueError('zeta = 0 (xi = 0) with zeta_s = 0 leaves uniform scaling undetermined '
                                 '(a 7th null mode); gauge="rigid" needs zeta_s > 0')
            u, zzs, alpha, q = self._gauge_terms(gauge, areas, positions, b)
            rhs = self._b
        self.last_alpha = alpha
        use_mg = self._mg is not None and not (self._mg_auto_xi0_only and (frictional or gauge != "rigid"))
        if use_mg and callable(self._mg):
            self._mg = self._mg()                       # lazy set-up (None: not an icosphere)
            use_mg = self._mg is not None
        self.last_preconditioner = "mg" if use_mg else self.preconditioner
        if use_mg:
            if frictional or gauge != "rigid":
                pxia = self._xia
            else:
                # V-cycle on K + delta M (sparse, SPD): equal to K + alpha P_N off the rigid modes
                r2 = float(areas.sum()) / (4.0 * np.pi)
                pxia = areas * (op.eta_s / r2)
            it, rel, ok = self._mg.solve(rhs, x, self._xia, zzs, u, alpha, pxia, rtol, maxiter)
        else:
            it, rel, ok = self._solve_single_level(rhs, x, zzs, u, alpha, rtol, maxiter)
        if q is not None:
            # enforce the gauge Nᵀ M v = 0 exactly: v -= Q Uᵀ v   (K v is unchanged)
            k = q.shape[2]
            coef = u.reshape(3 * n, k).T @ x.reshape(-1)
            x -= (q.reshape(3 * n, k) @ coef).reshape(n, 3)
            if gauge == "planar":
                x[:, 2] = 0.0
        if op.perm is not None:
            x = _scatter_rows(x, op.perm, np.empty((n, 3)) if user_out is None else user_out)
        res = SolveResult(x, int(it), float(rel), bool(ok))
        if raise_on_failure and not ok:
            raise CGConvergenceError(
                f"{self.last_preconditioner}-preconditioned CG did not reach rtol={rtol:g} in {it} "
                f"iterations (relative residual {rel:.3e}, max zeta={float(zeta.max()):g}, gauge={gauge!r})", res)
        return res
