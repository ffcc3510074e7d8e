"""Tangential relaxation and the gap correction of a remesh pass (docs/theory/numerics.md §1.2, §1.3).

Four global scalars are watched for artificial jumps (the "gaps" of the paper's A2 case): the
enclosed volume V, the area A_t, the Jülicher total mean curvature M_t = Σ_e l_e θ_e / 2 and the
energy U = −Π₀V_ref ln(V/V_ref) + Σ_i Γ_i A_i + 2κ Σ_i M_i²/A_i (the scene's own energy).  The
correction also holds the first moment S = ∫(x − o) dV (with V: the volume centroid), a smooth,
well-conditioned l = 1 constraint, so that remeshing does not displace the cell (migration is
measured with the volume centroid).

Relaxation moves every vertex a fraction λ_r of the way to the area-weighted centroid of its
incident face centroids, tangentially: ``δ_i = λ_r (I − n_i n_iᵀ)(c_i − x_i)``.  Left alone it
changes A_t, M_t and U at first order in λ_r (V at second order).

The correction is one Gauss–Newton step on the seven constraints, taken together with the
relaxation: with ``J = [∇V; ∇A_t; ∇M_t; ∇U; ∇S]`` (7 × 3N, evaluated after the topological
operations of the pass) and ``g`` the gaps those operations left (their value minus the value
before the pass), the applied displacement is

    d = δ − Jᵀ (J Jᵀ)⁺ (J δ + g),

so ``J d = −g``: the relaxation is projected onto the null space of the gradients (its own gaps
become second order in λ_r) and the operations' gaps are removed to first order by the smallest
displacement that can do it.  Then one exact Newton step along ∇V removes the (one-signed)
second-order volume change of the step, so V does not drift over many passes.

On a near-sphere the gradients of V, A_t, M_t and U are nearly parallel (all ≈ radial: smooth
deformations of a sphere change them in fixed ratios), so ``(J Jᵀ)⁺`` is a truncated
pseudo-inverse of the row-normalised Gram matrix, and removing a gap in one of them *relative to
the others* (e.g. the Jülicher-partition change of U at a split) takes a small displacement with
mesh-scale components.  Its size is capped (``max_step`` l_d per vertex; a larger one is refused
and ``correction_rank`` reported negative); its linearisation error is what remains of the gaps
(about 10 % of the U gap at l_d = 1, R = 10).  ∇U holds Γ fixed (the force) and adds
``A_i ∂Γ_i/∂x_i`` when the tension field provides it (frame-attached polarized tension), since
the gap is measured with Γ re-evaluated at the moved vertices.

Two edge passes and one face pass (:meth:`ConstraintModel.relax_and_gradients`) give the values,
the relaxation step and all seven gradients; the Gram matrix, its pseudo-inverse and the
combination cost one more pass over the gradients.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from solver.mesh.geometry import exterior_angle


# fastmath without nnan/ninf (NaN checks survive): FMA contraction and reassociation only
_FM = {"nsz", "arcp", "contract", "reassoc"}


@njit(cache=True, fastmath=_FM)
def _edge_pass(X, E, O, ox, oy, oz, theta, length, M, A):
    """One edge pass for the watched values: θ_e, l_e, Jülicher M_i and vertex areas A_i, and
    (M_t, A_t, V, S_x, S_y, S_z) with S the first moment about o.

    Every face is seen from its three edges, so its area goes a sixth to both ends of each and
    its volume and moment a third per edge (no face pass needed).
    """
    for i in range(M.shape[0]):
        M[i] = 0.0
        A[i] = 0.0
    mt = 0.0
    area = 0.0
    v6s = 0.0
    sx = sy = sz = 0.0
    for e in range(E.shape[0]):
        i = E[e, 0]
        j = E[e, 1]
        k = O[e, 0]
        l = O[e, 1]
        xi, yi, zi = X[i, 0] - ox, X[i, 1] - oy, X[i, 2] - oz
        xj, yj, zj = X[j, 0] - ox, X[j, 1] - oy, X[j, 2] - oz
        xk, yk, zk = X[k, 0] - ox, X[k, 1] - oy, X[k, 2] - oz
        xl, yl, zl = X[l, 0] - ox, X[l, 1] - oy, X[l, 2] - oz
        ex, ey, ez = xj - xi, yj - yi, zj - zi
        kx, ky, kz = xk - xi, yk - yi, zk - zi
        lx, ly, lz = xl - xi, yl - yi, zl - zi
        pax = ey * kz - ez * ky
        pay = ez * kx - ex * kz
        paz = ex * ky - ey * kx
        pbx = ly * ez - lz * ey
        pby = lz * ex - lx * ez
        pbz = lx * ey - ly * ex
        le = math.sqrt(ex * ex + ey * ey + ez * ez)
        # as solver.mesh.geometry.dihedral_pass: (N_A × N_B)·e = −l²(N_A·(x_l − x_i))
        th = exterior_angle(-le * (pax * lx + pay * ly + paz * lz), pax * pbx + pay * pby + paz * pbz)
        theta[e] = th
        length[e] = le
        q = 0.25 * le * th
        M[i] += q
        M[j] += q
        mt += 2.0 * q
        a1 = 0.5 * math.sqrt(pax * pax + pay * pay + paz * paz)
        a2 = 0.5 * math.sqrt(pbx * pbx + pby * pby + pbz * pbz)
        s6 = (a1 + a2) / 6.0
        A[i] += s6
        A[j] += s6
        area += (a1 + a2) / 3.0
        # faces (i, j, k) and (j, i, l): six times their tetrahedra with o
        v1 = xi * (yj * zk - zj * yk) + yi * (zj * xk - xj * zk) + zi * (xj * yk - yj * xk)
        v2 = xj * (yi * zl - zi * yl) + yj * (zi * xl - xi * zl) + zj * (xi * yl - yi * xl)
        v6s += v1 + v2
        sx += v1 * (xi + xj + xk) + v2 * (xi + xj + xl)
        sy += v1 * (yi + yj + yk) + v2 * (yi + yj + yl)
        sz += v1 * (zi + zj + zk) + v2 * (zi + zj + zl)
    # each face counted three times: V = Σ v6/6/3, S = Σ v6 (x0+x1+x2)/24/3
    return mt, area, v6s / 18.0, sx / 72.0, sy / 72.0, sz / 72.0


@njit(cache=True, fastmath=_FM)
def _face_pass(X, F, A, lam, wU, p_osm, ox, oy, oz, with_grad, d, VN, G):
    """One face pass: the tangential relaxation step ``d`` (λ (I − n nᵀ)(c − x), c the
    area-weighted centroid of the incident face centroids), unit vertex normals ``VN`` and, with
    ``with_grad``, the face part of the constraint gradients added into G (N, 7, 3):
    G[:, 0] = ∂V, G[:, 1] = ∂A_t, G[:, 3] += ∂(Σ w̄_T a_T) − p ∂V, G[:, 4:7] = ∂S
    (S = ∫(x − o) dV).
    ``A`` are the vertex areas (from :func:`_edge_pass`)."""
    n = X.shape[0]
    for v in range(n):
        d[v, 0] = 0.0
        d[v, 1] = 0.0
        d[v, 2] = 0.0
        VN[v, 0] = 0.0
        VN[v, 1] = 0.0
        VN[v, 2] = 0.0
    for t in range(F.shape[0]):
        i = F[t, 0]
        j = F[t, 1]
        k = F[t, 2]
        x0, y0, z0 = X[i, 0] - ox, X[i, 1] - oy, X[i, 2] - oz
        x1, y1, z1 = X[j, 0] - ox, X[j, 1] - oy, X[j, 2] - oz
        x2, y2, z2 = X[k, 0] - ox, X[k, 1] - oy, X[k, 2] - oz
        ax, ay, az = x1 - x0, y1 - y0, z1 - z0
        bx, by, bz = x2 - x0, y2 - y0, z2 - z0
        nx = ay * bz - az * by
        ny = az * bx - ax * bz
        nz = ax * by - ay * bx
        nn = math.sqrt(nx * nx + ny * ny + nz * nz)
        ar = 0.5 * nn
        gx = ar * (x0 + x1 + x2) / 3.0
        gy = ar * (y0 + y1 + y2) / 3.0
        gz = ar * (z0 + z1 + z2) / 3.0
        for v in (i, j, k):
            d[v, 0] += gx
            d[v, 1] += gy
            d[v, 2] += gz
            VN[v, 0] += nx
            VN[v, 1] += ny
            VN[v, 2] += nz
        if not with_grad:
            continue
        h = 0.5 / nn
        ux, uy, uz = nx * h, ny * h, nz * h               # n̂/2
        wbar = (wU[i] + wU[j] + wU[k]) / 3.0
        vx, vy, vz = nx / 6.0, ny / 6.0, nz / 6.0          # ∂V per corner
        px, py, pz = p_osm * vx, p_osm * vy, p_osm * vz
        v6 = x0 * (y1 * z2 - z1 * y2) + y0 * (z1 * x2 - x1 * z2) + z0 * (x1 * y2 - y1 * x2)
        sx, sy, sz = (x0 + x1 + x2) / 24.0, (y0 + y1 + y2) / 24.0, (z0 + z1 + z2) / 24.0
        m = v6 / 24.0
        for c in range(3):
            if c == 0:
                v = i
                dx, dy, dz = x2 - x1, y2 - y1, z2 - z1
                qx, qy, qz = y1 * z2 - z1 * y2, z1 * x2 - x1 * z2, x1 * y2 - y1 * x2     # ∂v6/∂x0
            elif c == 1:
                v = j
                dx, dy, dz = x0 - x2, y0 - y2, z0 - z2
                qx, qy, qz = y2 * z0 - z2 * y0, z2 * x0 - x2 * z0, x2 * y0 - y2 * x0
            else:
                v = k
                dx, dy, dz = x1 - x0, y1 - y0, z1 - z0
                qx, qy, qz = y0 * z1 - z0 * y1, z0 * x1 - x0 * z1, x0 * y1 - y0 * x1
            gx, gy, gz = uy * dz - uz * dy, uz * dx - ux * dz, ux * dy - uy * dx
            G[v, 0, 0] += vx
            G[v, 0, 1] += vy
            G[v, 0, 2] += vz
            G[v, 1, 0] += gx
            G[v, 1, 1] += gy
            G[v, 1, 2] += gz
            G[v, 3, 0] += wbar * gx - px
            G[v, 3, 1] += wbar * gy - py
            G[v, 3, 2] += wbar * gz - pz
            G[v, 4, 0] += sx * qx + m
            G[v, 4, 1] += sx * qy
            G[v, 4, 2] += sx * qz
            G[v, 5, 0] += sy * qx
            G[v, 5, 1] += sy * qy + m
            G[v, 5, 2] += sy * qz
            G[v, 6, 0] += sz * qx
            G[v, 6, 1] += sz * qy
            G[v, 6, 2] += sz * qz + m
    for v in range(n):
        nn = math.sqrt(VN[v, 0] ** 2 + VN[v, 1] ** 2 + VN[v, 2] ** 2)
        nx, ny, nz = VN[v, 0] / nn, VN[v, 1] / nn, VN[v, 2] / nn
        VN[v, 0] = nx
        VN[v, 1] = ny
        VN[v, 2] = nz
        w = 1.0 / (3.0 * A[v])
        dx = d[v, 0] * w - (X[v, 0] - ox)
        dy = d[v, 1] * w - (X[v, 1] - oy)
        dz = d[v, 2] * w - (X[v, 2] - oz)
        dn = dx * nx + dy * ny + dz * nz
        d[v, 0] = lam * (dx - dn * nx)
        d[v, 1] = lam * (dy - dn * ny)
        d[v, 2] = lam * (dz - dn * nz)


@njit(cache=True, fastmath=_FM)
def _edge_gradients(X, E, O, theta, length, wU, G):
    """G[:, 2] += ∂M_t = Σ_e ½ ∂(l_e θ_e);  G[:, 3] += Σ_e (wU_i + wU_j) ∂(l_e θ_e)  (one pass).

    Same formulas as :func:`solver.mesh.geometry.add_dihedral_gradient`, two weights at once.
    """
    for e in range(E.shape[0]):
        i = E[e, 0]
        j = E[e, 1]
        k = O[e, 0]
        l = O[e, 1]
        cU = wU[i] + wU[j]
        ex, ey, ez = X[j, 0] - X[i, 0], X[j, 1] - X[i, 1], X[j, 2] - X[i, 2]
        kx, ky, kz = X[k, 0] - X[i, 0], X[k, 1] - X[i, 1], X[k, 2] - X[i, 2]
        lx, ly, lz = X[l, 0] - X[i, 0], X[l, 1] - X[i, 1], X[l, 2] - X[i, 2]
        pax = ey * kz - ez * ky
        pay = ez * kx - ex * kz
        paz = ex * ky - ey * kx
        pbx = ly * ez - lz * ey
        pby = lz * ex - lx * ez
        pbz = lx * ey - ly * ex
        le = length[e]
        il2 = 1.0 / (le * le)
        s1 = (kx * ex + ky * ey + kz * ez) * il2
        s2 = (lx * ex + ly * ey + lz * ez) * il2
        ga = le * le / (pax * pax + pay * pay + paz * paz)
        gb = le * le / (pbx * pbx + pby * pby + pbz * pbz)
        ct = theta[e] / le
        # ∂(lθ)/∂x at k, l, i, j (unit weight)
        kx_, ky_, kz_ = -ga * pax, -ga * pay, -ga * paz
        lx_, ly_, lz_ = -gb * pbx, -gb * pby, -gb * pbz
        fa = ga * (1.0 - s1)
        fb = gb * (1.0 - s2)
        ix_ = fa * pax + fb * pbx - ct * ex
        iy_ = fa * pay + fb * pby - ct * ey
        iz_ = fa * paz + fb * pbz - ct * ez
        fa = ga * s1
        fb = gb * s2
        jx_ = fa * pax + fb * pbx + ct * ex
        jy_ = fa * pay + fb * pby + ct * ey
        jz_ = fa * paz + fb * pbz + ct * ez
        G[k, 2, 0] += 0.5 * kx_
        G[k, 2, 1] += 0.5 * ky_
        G[k, 2, 2] += 0.5 * kz_
        G[l, 2, 0] += 0.5 * lx_
        G[l, 2, 1] += 0.5 * ly_
        G[l, 2, 2] += 0.5 * lz_
        G[i, 2, 0] += 0.5 * ix_
        G[i, 2, 1] += 0.5 * iy_
        G[i, 2, 2] += 0.5 * iz_
        G[j, 2, 0] += 0.5 * jx_
        G[j, 2, 1] += 0.5 * jy_
        G[j, 2, 2] += 0.5 * jz_
        if cU != 0.0:
            G[k, 3, 0] += cU * kx_
            G[k, 3, 1] += cU * ky_
            G[k, 3, 2] += cU * kz_
            G[l, 3, 0] += cU * lx_
            G[l, 3, 1] += cU * ly_
            G[l, 3, 2] += cU * lz_
            G[i, 3, 0] += cU * ix_
            G[i, 3, 1] += cU * iy_
            G[i, 3, 2] += cU * iz_
            G[j, 3, 0] += cU * jx_
            G[j, 3, 1] += cU * jy_
            G[j, 3, 2] += cU * jz_


N_CONSTRAINTS = 7         # V, A_t, M_t, U, and the first moment S (3) fixing the centroid


class ConstraintModel:
    """Evaluates the watched quantities and their gradients for one topology.

    The quantities are (V, A_t, M_t, U, S_x, S_y, S_z): the four gap quantities of the module
    docstring and the first moment S = ∫(x − o) dV of the enclosed solid about a fixed point
    o, so that V and S together fix the volume centroid (remeshing must not move the cell).

    ``gamma_fn(X, faces, fields, centroid) -> (Γ (N,) or None, ∂Γ_i/∂x_i (N, 3) or None)``
    gives the tension at a state.

    Parameters
    ----------
    faces, edges, edge_opposite : the dense mesh tables (:class:`solver.mesh.topology.Topology`).
    kappa, pi0, v_ref : the scene's energy parameters (``pi0 = 0``: no osmotic term).
    terms : the conservative :class:`solver.Term` objects of the model (their energies enter U, their
        forces and area weights ∇U), already for this topology; ``topology`` and ``time`` are
        handed to them in their :class:`~solver.physics.term.TermGeometry`.
    """

    def __init__(self, faces, edges, edge_opposite, n_vertices, kappa, pi0, v_ref, terms=(), topology=None,
                 time=0.0):
        self.F, self.E, self.O = faces, edges, edge_opposite
        self.n = int(n_vertices)
        self.kappa, self.pi0, self.v_ref = float(kappa), float(pi0), float(v_ref)
        self.terms, self.topology, self.time = tuple(terms), topology, float(time)
        self._term_forces = np.empty((self.n, 3)) if self.terms else None
        self._term_weights = None
        ne = edges.shape[0]
        self.A = np.empty(self.n)
        self._theta = np.empty(ne)
        self._len = np.empty(ne)
        self.M = np.empty(self.n)
        self._w = np.empty(self.n)
        self._wb = np.empty(self.n)
        self._dummy = np.zeros((1, N_CONSTRAINTS, 3))

    def _energy(self, X, V, gamma):
        en = float(gamma @ self.A) if gamma is not None else 0.0
        if self.kappa > 0:
            en += 2.0 * self.kappa * float(self.M @ (self.M / self.A))
        if self.pi0 > 0:
            en += -self.pi0 * self.v_ref * math.log(V / self.v_ref)
        if self.terms:
            en += self._term_energy(X, gamma)
        return en

    def _term_energy(self, X, gamma):
        """Σ of the terms' energies at X; their forces into ``_term_forces`` and area weights into
        ``_term_weights`` (for ∇U)."""
        from solver.physics.term import geometry_of
        geom = geometry_of(X, self.F, self.topology, time=self.time, gamma=gamma, A=self.A)
        out = self._term_forces
        out[:] = 0.0
        w = None
        en = 0.0
        for t in self.terms:
            a = t.area_weights(geom)
            if a is not None:
                w = np.array(a, dtype=np.float64) if w is None else w + a
            en += float(t.add_forces(geom, out))
        self._term_weights = w
        return en

    def _geometry(self, X, origin, gamma_fn, fields):
        o = origin
        mt, area, vol, sx, sy, sz = _edge_pass(X, self.E, self.O, float(o[0]), float(o[1]), float(o[2]),
                                               self._theta, self._len, self.M, self.A)
        centroid = np.array([o[0] + sx / vol, o[1] + sy / vol, o[2] + sz / vol])
        gamma, dgamma = gamma_fn(X, self.F, fields, centroid)
        vals = np.array([vol, area, mt, self._energy(X, vol, gamma), sx, sy, sz])
        return vals, gamma, dgamma

    def values(self, X, gamma_fn, fields, origin):
        """(V, A_t, M_t, U, S_x, S_y, S_z) at positions X (one edge pass)."""
        return self._geometry(X, origin, gamma_fn, fields)[0]

    def relax_and_gradients(self, X, gamma_fn, fields, origin, lam, d, VN, G=None):
        """The values at X, the relaxation step of fraction ``lam`` into ``d`` (normals into
        ``VN``) and, if ``G`` (N, 7, 3) is given, the gradients of the seven quantities.

        Two edge passes and one face pass; ∇U holds Γ fixed (the force) and adds A_i ∂Γ_i/∂x_i
        when ``gamma_fn`` provides it.
        """
        vals, gamma, dgamma = self._geometry(X, origin, gamma_fn, fields)
        with_grad = G is not None
        o = origin
        w = self._w
        if with_grad:
            G[:] = 0.0
            if gamma is not None:
                w[:] = gamma
            else:
                w[:] = 0.0
            wb = self._wb
            if self.kappa > 0:
                np.divide(self.M, self.A, out=wb)
                w -= 2.0 * self.kappa * wb * wb
                wb *= self.kappa
            else:
                wb[:] = 0.0
            _edge_gradients(X, self.E, self.O, self._theta, self._len, wb, G)
            if self.terms and self._term_weights is not None:
                w += self._term_weights
        p = self.pi0 * self.v_ref / vals[0] if self.pi0 > 0 else 0.0
        _face_pass(X, self.F, self.A, float(lam), w, p, float(o[0]), float(o[1]), float(o[2]), with_grad,
                   d, VN, G if with_grad else self._dummy)
        if with_grad and dgamma is not None:
            G[:, 3] += self.A[:, None] * dgamma
        if with_grad and self.terms:
            G[:, 3] -= self._term_forces             # ∇U of the terms = −their forces
        return vals


@njit(cache=True, fastmath=_FM)
def _gram7(G, d, gram, jd):
    """gram = G Gᵀ (7×7) and jd = G d for G (N, 7, 3), one pass (scalar accumulators)."""
    g00 = g01 = g02 = g03 = g04 = g05 = g06 = g11 = g12 = g13 = g14 = g15 = g16 = g22 = g23 = g24 = g25 = g26 = g33 = g34 = g35 = g36 = g44 = g45 = g46 = g55 = g56 = g66 = 0.0
    j0 = j1 = j2 = j3 = j4 = j5 = j6 = 0.0
    for i in range(G.shape[0]):
        for c in range(3):
            a0 = G[i, 0, c]
            a1 = G[i, 1, c]
            a2 = G[i, 2, c]
            a3 = G[i, 3, c]
            a4 = G[i, 4, c]
            a5 = G[i, 5, c]
            a6 = G[i, 6, c]
            dv = d[i, c]
            j0 += a0 * dv
            j1 += a1 * dv
            j2 += a2 * dv
            j3 += a3 * dv
            j4 += a4 * dv
            j5 += a5 * dv
            j6 += a6 * dv
            g00 += a0 * a0
            g01 += a0 * a1
            g02 += a0 * a2
            g03 += a0 * a3
            g04 += a0 * a4
            g05 += a0 * a5
            g06 += a0 * a6
            g11 += a1 * a1
            g12 += a1 * a2
            g13 += a1 * a3
            g14 += a1 * a4
            g15 += a1 * a5
            g16 += a1 * a6
            g22 += a2 * a2
            g23 += a2 * a3
            g24 += a2 * a4
            g25 += a2 * a5
            g26 += a2 * a6
            g33 += a3 * a3
            g34 += a3 * a4
            g35 += a3 * a5
            g36 += a3 * a6
            g44 += a4 * a4
            g45 += a4 * a5
            g46 += a4 * a6
            g55 += a5 * a5
            g56 += a5 * a6
            g66 += a6 * a6
    gram[0, 0] = g00
    gram[0, 1] = gram[1, 0] = g01
    gram[0, 2] = gram[2, 0] = g02
    gram[0, 3] = gram[3, 0] = g03
    gram[0, 4] = gram[4, 0] = g04
    gram[0, 5] = gram[5, 0] = g05
    gram[0, 6] = gram[6, 0] = g06
    gram[1, 1] = g11
    gram[1, 2] = gram[2, 1] = g12
    gram[1, 3] = gram[3, 1] = g13
    gram[1, 4] = gram[4, 1] = g14
    gram[1, 5] = gram[5, 1] = g15
    gram[1, 6] = gram[6, 1] = g16
    gram[2, 2] = g22
    gram[2, 3] = gram[3, 2] = g23
    gram[2, 4] = gram[4, 2] = g24
    gram[2, 5] = gram[5, 2] = g25
    gram[2, 6] = gram[6, 2] = g26
    gram[3, 3] = g33
    gram[3, 4] = gram[4, 3] = g34
    gram[3, 5] = gram[5, 3] = g35
    gram[3, 6] = gram[6, 3] = g36
    gram[4, 4] = g44
    gram[4, 5] = gram[5, 4] = g45
    gram[4, 6] = gram[6, 4] = g46
    gram[5, 5] = g55
    gram[5, 6] = gram[6, 5] = g56
    gram[6, 6] = g66
    jd[0] = j0
    jd[1] = j1
    jd[2] = j2
    jd[3] = j3
    jd[4] = j4
    jd[5] = j5
    jd[6] = j6


@njit(cache=True, fastmath=_FM)
def _combine(G, y, d):
    """d += Σ_p y_p G[:, p] for G (N, k, 3)."""
    k = G.shape[1]
    for i in range(G.shape[0]):
        for c in range(3):
            s = 0.0
            for p in range(k):
                s += y[p] * G[i, p, c]
            d[i, c] += s


@njit(cache=True, fastmath=_FM)
def _combine2(G, y1, d1, y2, d2):
    """d1 += Σ_p y1_p G[:, p] and d2 += Σ_p y2_p G[:, p] in one pass over G."""
    k = G.shape[1]
    for i in range(G.shape[0]):
        for c in range(3):
            s1 = 0.0
            s2 = 0.0
            for p in range(k):
                g = G[i, p, c]
                s1 += y1[p] * g
                s2 += y2[p] * g
            d1[i, c] += s1
            d2[i, c] += s2


def _pinv_apply(gram, b, cutoff):
    """y = (gram)⁺ b with rows normalised and eigenvalues below cutoff·max dropped.

    ``b`` (k,) or (k, m).  Returns (y, rank)."""
    d = np.diag(gram)
    s = np.zeros_like(d)
    s[d > 0] = 1.0 / np.sqrt(d[d > 0])
    lam, vec = np.linalg.eigh(gram * s[:, None] * s[None, :])
    good = lam > cutoff * lam[-1]
    v = vec[:, good]
    sb = b * s if b.ndim == 1 else b * s[:, None]
    y = v @ ((v.T @ sb) / (lam[good] if b.ndim == 1 else lam[good][:, None]))
    return (y * s if b.ndim == 1 else y * s[:, None]), int(good.sum())


def _gram(G, d):
    k = G.shape[1]
    gram = np.empty((k, k))
    jd = np.empty(k)
    if k == 7:
        _gram7(G, d, gram, jd)
    else:
        J = np.ascontiguousarray(G.transpose(1, 0, 2)).reshape(k, -1)
        gram[:] = J @ J.T
        jd[:] = J @ d.reshape(-1)
    return gram, jd


def solve_constraints(G, rhs, cutoff=1e-13):
    """Minimum-norm ``d = Jᵀ y`` with ``J d ≈ rhs`` (truncated pseudo-inverse); G (N, k, 3) holds
    the k gradients (J is k × 3N).

    Rows are normalised; Gram eigenvalues below ``cutoff`` × the largest are dropped.
    Returns ``(d (N, 3), rank)``.
    """
    d = np.zeros((G.shape[0], 3))
    gram, _ = _gram(G, d)
    y, rank = _pinv_apply(gram, np.asarray(rhs, dtype=np.float64), cutoff)
    _combine(G, y, d)
    return d, rank


def correct_step(G, d, gap, cutoff=1e-13):
    """Project the step ``d`` in place, ``d ← d − J⁺(J d)``, and return ``(d_gap, rank)`` with
    ``d_gap = −J⁺ gap`` (None if ``gap`` is None): the displacement removing the gaps to first
    order."""
    gram, jd = _gram(G, d)
    if gap is None:
        y, rank = _pinv_apply(gram, jd, cutoff)
        _combine(G, -y, d)
        return None, rank
    y, rank = _pinv_apply(gram, np.stack([-jd, -np.asarray(gap, dtype=np.float64)], axis=1), cutoff)
    d_gap = np.zeros_like(d)
    _combine2(G, np.ascontiguousarray(y[:, 0]), d, np.ascontiguousarray(y[:, 1]), d_gap)
    return d_gap, rank


def relaxation_step(X, F, lam, d=None, VN=None):
    """Tangential relaxation step ``λ (I − n nᵀ)(c − x)`` (module docstring), (N, 3)."""
    from solver.mesh.topology import build_topology
    n = X.shape[0]
    d = np.empty((n, 3)) if d is None else d
    VN = np.empty((n, 3)) if VN is None else VN
    t = build_topology(F, n)
    A = np.empty(n)
    _edge_pass(X, t.edges, t.edge_opposite, 0.0, 0.0, 0.0, np.empty(t.n_edges), np.empty(t.n_edges),
               np.empty(n), A)
    _face_pass(X, F, A, float(lam), A, 0.0, 0.0, 0.0, 0.0, False, d, VN, np.zeros((1, N_CONSTRAINTS, 3)))
    return d


@njit(cache=True, fastmath=_FM)
def fold_and_angles(X, F, d, scale, d2, cos_fold):
    """Move the vertices by ``scale·d + d2``: (number of faces whose normal turns by more than
    arccos(cos_fold) or degenerates, largest and smallest cosine of an interior angle after,
    enclosed volume after).

    No square roots: normals are compared through dot² vs cos²·|n₀|²|n₁|², angle cosines are
    ranked through g = cos·|cos| from the squared edge lengths (law of cosines).
    """
    bad = 0
    c2f = cos_fold * cos_fold
    gmax = -1.0
    gmin = 1.0
    v6 = 0.0
    for t in range(F.shape[0]):
        i = F[t, 0]
        j = F[t, 1]
        k = F[t, 2]
        px = X[i, 0] + scale * d[i, 0] + d2[i, 0]
        py = X[i, 1] + scale * d[i, 1] + d2[i, 1]
        pz = X[i, 2] + scale * d[i, 2] + d2[i, 2]
        ax, ay, az = X[j, 0] - X[i, 0], X[j, 1] - X[i, 1], X[j, 2] - X[i, 2]
        bx, by, bz = X[k, 0] - X[i, 0], X[k, 1] - X[i, 1], X[k, 2] - X[i, 2]
        n0x = ay * bz - az * by
        n0y = az * bx - ax * bz
        n0z = ax * by - ay * bx
        ax += scale * (d[j, 0] - d[i, 0]) + d2[j, 0] - d2[i, 0]
        ay += scale * (d[j, 1] - d[i, 1]) + d2[j, 1] - d2[i, 1]
        az += scale * (d[j, 2] - d[i, 2]) + d2[j, 2] - d2[i, 2]
        bx += scale * (d[k, 0] - d[i, 0]) + d2[k, 0] - d2[i, 0]
        by += scale * (d[k, 1] - d[i, 1]) + d2[k, 1] - d2[i, 1]
        bz += scale * (d[k, 2] - d[i, 2]) + d2[k, 2] - d2[i, 2]
        n1x = ay * bz - az * by
        n1y = az * bx - ax * bz
        n1z = ax * by - ay * bx
        # 6 vol(o, p, p + a, p + b) = p · (a × b) summed gives 6V (a, b relative to p)
        v6 += px * n1x + py * n1y + pz * n1z
        dot = n0x * n1x + n0y * n1y + n0z * n1z
        l0 = n0x * n0x + n0y * n0y + n0z * n0z
        l1 = n1x * n1x + n1y * n1y + n1z * n1z
        if l1 == 0.0:
            bad += 1
            continue
        if cos_fold >= 0.0:
            if dot <= 0.0 or dot * dot <= c2f * l0 * l1:
                bad += 1
                continue
        elif cos_fold > -1.0:
            if dot < 0.0 and dot * dot >= c2f * l0 * l1:
                bad += 1
                continue
        # angles of the moved face from its squared edge lengths: a (i->j), b (i->k), c (j->k)
        cx, cy, cz = bx - ax, by - ay, bz - az
        la = ax * ax + ay * ay + az * az
        lb = bx * bx + by * by + bz * bz
        lc = cx * cx + cy * cy + cz * cz
        for q in range(3):
            if q == 0:
                num = la + lb - lc
                den = 4.0 * la * lb
            elif q == 1:
                num = la + lc - lb
                den = 4.0 * la * lc
            else:
                num = lb + lc - la
                den = 4.0 * lb * lc
            g = num * abs(num) / den
            if g > gmax:
                gmax = g
            if g < gmin:
                gmin = g
    cmax = math.copysign(math.sqrt(abs(gmax)), gmax)
    cmin = math.copysign(math.sqrt(abs(gmin)), gmin)
    return bad, cmax, cmin, v6 / 6.0


@njit(cache=True)
def resample_fields(X, F, fields, d):
    """First-order re-sampling of intensive vertex fields after moving vertex i by d_i:
    ``f_i += d_i · ∇f_i`` with ∇f_i the area-weighted mean of the P1 face gradients, limited to
    the range of the old values on the vertex's one-ring (no new extrema)."""
    n = X.shape[0]
    k = fields.shape[1]
    if k == 0:
        return
    grad = np.zeros((n, k, 3))
    lo = np.empty((n, k))
    hi = np.empty((n, k))
    for v in range(n):
        for q in range(k):
            lo[v, q] = fields[v, q]
            hi[v, q] = fields[v, q]
    wsum = np.zeros(n)
    for t in range(F.shape[0]):
        i = F[t, 0]
        j = F[t, 1]
        l = F[t, 2]
        ax, ay, az = X[j, 0] - X[i, 0], X[j, 1] - X[i, 1], X[j, 2] - X[i, 2]
        bx, by, bz = X[l, 0] - X[i, 0], X[l, 1] - X[i, 1], X[l, 2] - X[i, 2]
        nx = ay * bz - az * by
        ny = az * bx - ax * bz
        nz = ax * by - ay * bx
        n2 = nx * nx + ny * ny + nz * nz
        ar = 0.5 * math.sqrt(n2)
        # ∇φ_a = n × (x_c − x_b) / |n|²  (|n| = 2 a_T), cyclic
        for c in range(3):
            if c == 0:
                v = i
                ex, ey, ez = X[l, 0] - X[j, 0], X[l, 1] - X[j, 1], X[l, 2] - X[j, 2]
            elif c == 1:
                v = j
                ex, ey, ez = X[i, 0] - X[l, 0], X[i, 1] - X[l, 1], X[i, 2] - X[l, 2]
            else:
                v = l
                ex, ey, ez = X[j, 0] - X[i, 0], X[j, 1] - X[i, 1], X[j, 2] - X[i, 2]
            gx = (ny * ez - nz * ey) / n2
            gy = (nz * ex - nx * ez) / n2
            gz = (nx * ey - ny * ex) / n2
            for q in range(k):
                fv = fields[v, q]
                fq = fv * ar
                for w in (i, j, l):
                    grad[w, q, 0] += fq * gx
                    grad[w, q, 1] += fq * gy
                    grad[w, q, 2] += fq * gz
                    if fv < lo[w, q]:
                        lo[w, q] = fv
                    if fv > hi[w, q]:
                        hi[w, q] = fv
        wsum[i] += ar
        wsum[j] += ar
        wsum[l] += ar
    for v in range(n):
        for q in range(k):
            f = fields[v, q] + (d[v, 0] * grad[v, q, 0] + d[v, 1] * grad[v, q, 1]
                                + d[v, 2] * grad[v, q, 2]) / wsum[v]
            if f < lo[v, q]:
                f = lo[v, q]
            elif f > hi[v, q]:
                f = hi[v, q]
            fields[v, q] = f
