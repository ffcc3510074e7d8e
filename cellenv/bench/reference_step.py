"""A plain numpy/scipy re-implementation of one solver step: the yardstick of ``cellenv bench step``.

Same physics and the same discrete energy as :class:`solver.Simulation` (docs/theory/model.md §1.2, §2;
docs/theory/numerics.md §6), written independently as vectorised numpy over faces and edges (no numba, no
Python loop over vertices), so the ratio "reference ms / solver ms" measures what numba buys:

* forces F = −∂U/∂x with Γ frozen, U = −Π₀V_ref ln(V/V_ref) + Σ_i Γ_i A_i + 2κ Σ_i M_i²/A_i
  (barycentric A_i, Jülicher M_i = ¼ Σ_{e∋i} l_e θ_e, no spontaneous curvature);
* polarized tension Γ_i = Γ₀ − Γ₁ p̂·(x_i − c)/|x_i − c| about the volume centroid c;
* velocity v = u_e + F/(ξA_i) (friction), or (ξM + K_v) v = F + ξM u_e with K_v the P1
  Boussinesq–Scriven matrix assembled here into a ``scipy.sparse`` CSR matrix (own assembly: a
  fixed COO pattern summed into CSR slots computed once per topology) and solved by
  ``scipy.sparse.linalg.cg`` with a Jacobi preconditioner, warm-started like the solver
  (2v^{n−1} − v^{n−2});
* with ``Scene.stepper = "semi-implicit"`` the normal velocity a = v·n is corrected by the linearly
  implicit step of :mod:`solver.stepping.semi_implicit`, (d + Δt Πᵀ S Π) a = d a_e with S = Γ_s L̂ + κ L̂ D⁻¹L̂
  (L̂ the normal-projected cotangent Laplacian L_ij n_i·n_j less its row sums, applied through
  scipy.sparse products; Π the deflation of rigid translations), solved by ``scipy.sparse.linalg.cg`` with a Jacobi
  preconditioner, warm-started from the extrapolated previous correction, as the solver does;
* mesh motion as in the scene: Lagrangian x += dt·v, or ALE x += dt·w with
  w = v_n n + (I − nnᵀ)U (the rigid-drift fit of :mod:`solver.stepping.mesh_motion`).

Terms beside the core (:class:`solver.Term`, the simulation's list: ``ReferenceStep.from_simulation``
hands it over) add their forces and energies, and their area weights to the face pass, as in the solver;
terms with friction, normal stiffness or a step guard are not supported here.

What it reuses from ``solver``: nothing per step but the terms' own ``add_forces`` (the formulas follow solver/terms.py,
solver/geometry.py, solver/tension.py, solver/dissipation.py, solver/semi_implicit.py and
solver/mesh_motion.py; the code is separate).  The initial positions, faces, ``dt``, Π₀ and
V_ref are taken from a :class:`~solver.Simulation` by :meth:`ReferenceStep.from_simulation` (so
both start from the same state); edges and their opposite vertices are rebuilt here from the
faces.  It does no blow-up checks and no remeshing (the solver's step does the checks; their
cost is part of the solver's time in the benchmark).

It is written for speed within numpy's idiom, so the ratio does not flatter the solver: gathers
by ``np.take`` on contiguous index columns (about 4× faster than ``x[F[:, 0]]``), a component-wise
cross product (about 4× faster than ``np.cross`` on (M, 3) rows), scatter-adds as products with
fixed sparse 0/1 matrices, and CSR slots precomputed per topology.  What remains are the costs
the numba code avoids: a dozen (E, 3) temporaries per pass and Python overhead per CG iteration.

Units as in :mod:`solver.scene`: lengths l, time τ, tension Γ₀, forces Γ₀ l.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

STEPPERS = ("explicit", "semi-implicit")


def edge_tables(faces: np.ndarray, n_vertices: int):
    """Undirected edges (E, 2) with i < j and opposite vertices (E, 2): k in the face holding the
    half-edge i→j, l in the one holding j→i (closed, consistently oriented mesh)."""
    f = np.asarray(faces, dtype=np.int64)
    start = f.reshape(-1)
    end = f[:, [1, 2, 0]].reshape(-1)
    opp = f[:, [2, 0, 1]].reshape(-1)
    lo, hi = np.minimum(start, end), np.maximum(start, end)
    key = lo * n_vertices + hi
    order = np.lexsort((start > end, key))            # per edge: the half-edge i→j (i < j) first
    a, b = order[0::2], order[1::2]
    if not (np.array_equal(key[a], key[b]) and np.all(start[a] < end[a])):
        raise ValueError("faces do not form a closed, consistently oriented surface")
    return np.stack([start[a], end[a]], 1), np.stack([opp[a], opp[b]], 1)


def _rows_dot(a, b):
    """Row-wise dot products of two (M, 3) arrays, (M,)."""
    return np.einsum("ij,ij->i", a, b)


def _cross(a, b):
    """Row-wise cross products of two (M, 3) arrays (component-wise: about 4x faster than np.cross)."""
    out = np.empty(a.shape)
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    np.subtract(a1 * b2, a2 * b1, out=out[:, 0])
    np.subtract(a2 * b0, a0 * b2, out=out[:, 1])
    np.subtract(a0 * b1, a1 * b0, out=out[:, 2])
    return out


def _term_base():
    from solver.physics.term import Term
    return Term


def _scatter_matrix(index: np.ndarray, n: int) -> sp.csr_matrix:
    """Sparse (n, len(index)) 0/1 matrix S with (S @ c)[i] = Σ_{k: index[k] = i} c[k]."""
    m = index.shape[0]
    return sp.csr_matrix((np.ones(m), (index, np.arange(m))), shape=(n, m))


class ReferenceStep:
    """One explicit Euler step of the membrane in numpy/scipy.

    Parameters
    ----------
    scene : solver.Scene (sphere geometry; no body force, no remeshing)
    vertices : (N, 3) float64 initial positions [l]; faces : (F, 3) int64, CCW from outside
    dt : time step [τ]
    pi0, v_ref : osmotic modulus [Γ₀/l] and reference volume [l³] (as the solver resolved them)
    rtol : CG relative residual (default ``scene.solve_rtol``)
    terms : :class:`solver.Term` objects beside the core (forces, energies, area weights), default none
    topology : the :class:`~solver.mesh.topology.Topology` the terms see (their ``geometry.topology``)
    """

    def __init__(self, scene, vertices, faces, *, dt: float, pi0: float, v_ref: float, rtol: float | None = None,
                 terms=(), topology=None):
        if scene.geometry != "sphere":
            raise ValueError(f"ReferenceStep: Scene.geometry = {scene.geometry!r} is not supported: allowed is 'sphere'")
        if scene.body_force or scene.remesh:
            raise ValueError("ReferenceStep: Scene.body_force and Scene.remesh are not supported: allowed is 0 / False")
        stepper = getattr(scene, "stepper", "explicit")
        if stepper not in STEPPERS:
            raise ValueError(f"ReferenceStep: Scene.stepper = {stepper!r} is not supported: allowed is one of {STEPPERS}")
        if getattr(scene, "dt_control", "fixed") != "fixed":
            raise ValueError(f"ReferenceStep: Scene.dt_control = {scene.dt_control!r} is not supported: allowed is 'fixed'")
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"ReferenceStep: dt = {dt!r} is invalid: allowed is a finite number > 0")
        self.scene = scene
        self.x = np.array(vertices, dtype=np.float64, order="C", copy=True)
        self.faces = np.ascontiguousarray(faces, dtype=np.int64)
        n = self.x.shape[0]
        self.n_vertices = n
        self.dt = float(dt)
        self.pi0 = float(pi0) if scene.osmotic else 0.0
        self.v_ref = float(v_ref)
        self.rtol = float(scene.solve_rtol if rtol is None else rtol)
        self.time = 0.0
        self.step_count = 0
        self.edges, self.opposite = edge_tables(self.faces, n)
        p = np.asarray(scene.polarity, dtype=np.float64)
        self.direction = p / np.linalg.norm(p)
        F, E, O = self.faces, self.edges, self.opposite
        # contiguous index columns: np.take with them gathers ~4x faster than x[F[:, 0]]
        self._fc = tuple(np.ascontiguousarray(F[:, c]) for c in range(3))
        self._ec = (np.ascontiguousarray(E[:, 0]), np.ascontiguousarray(E[:, 1]),
                    np.ascontiguousarray(O[:, 0]), np.ascontiguousarray(O[:, 1]))
        # scatter of per-corner (3F) and per-edge-vertex (i, j, k, l: 4E) contributions to vertices
        self._face_scatter = _scatter_matrix(F.T.reshape(-1), n)
        self._edge_scatter = _scatter_matrix(np.concatenate([E[:, 0], E[:, 1], O[:, 0], O[:, 1]]), n)
        self._edge_ij_scatter = _scatter_matrix(np.concatenate([E[:, 0], E[:, 1]]), n)
        self._viscous = scene.has_viscosity
        if self._viscous:
            if scene.xi <= 0:
                raise ValueError("ReferenceStep: Scene.xi = 0 with viscosity (gauge-fixed solve) is not supported: "
                                 "allowed is xi > 0")
            self._setup_viscous_pattern()
        self.stepper = stepper
        self.semi_rtol = max(self.rtol, 1e-8) if rtol is None else self.rtol   # the solver's floor
        if stepper == "semi-implicit":
            self._setup_laplacian_pattern()
        self._corr = []                    # the last two semi-implicit corrections (warm start)
        self.v_prev = None
        self.v_prev2 = None
        self.last_cg_iterations = 0
        self.last_semi_iterations = 0
        self.energies = {}
        self.terms = tuple(terms)
        self.topology = topology
        for t in self.terms:
            for method in ("friction", "normal_stiffness", "max_step_fraction"):
                if getattr(type(t), method) is not getattr(_term_base(), method):
                    raise ValueError(f"ReferenceStep: the term {t.name!r} has {method}(): not supported here "
                                     f"(allowed: terms with add_forces and area_weights only)")

    @classmethod
    def from_simulation(cls, sim, rtol: float | None = None) -> "ReferenceStep":
        """A reference stepper starting from ``sim``'s current state, dt, Π₀ and V_ref."""
        return cls(sim.scene, np.asarray(sim.vertices), sim.faces, dt=sim.dt, pi0=sim.pi0, v_ref=sim.v_ref,
                   rtol=rtol, terms=sim.terms.terms, topology=sim.topology)

    # -- geometry and forces --------------------------------------------------------------------
    def geometry(self, x):
        """Face normals (F, 3, unnormalised), face areas (F,), vertex areas (N,), volume, centroid (3,)."""
        p0, p1, p2 = (np.take(x, c, axis=0) for c in self._fc)
        nrm = _cross(p1 - p0, p2 - p0)
        dbl = np.sqrt(_rows_dot(nrm, nrm))
        a = 0.5 * dbl
        A = self._face_scatter @ np.tile(a / 3.0, 3)
        vol6 = _rows_dot(p0, _cross(p1, p2))
        s6 = vol6.sum()
        centroid = (vol6 @ (p0 + p1 + p2)) / (4.0 * s6)
        return dict(p=(p0, p1, p2), normal=nrm, dbl=dbl, face_area=a, A=A, volume=s6 / 6.0, centroid=centroid)

    def tension(self, x, centroid):
        """Γ_i (N,) of the scene's (uniform or polarized) field."""
        s = self.scene
        if not s.gamma1:
            return np.full(x.shape[0], float(s.gamma0))
        r = x - centroid
        return s.gamma0 - s.gamma1 * (r @ self.direction) / np.sqrt(_rows_dot(r, r))

    def energy(self, x, gamma) -> float:
        """U(x) with the tension Γ (N,) held fixed [Γ₀ l²] (the potential whose −gradient :meth:`forces` is)."""
        s = self.scene
        g = self.geometry(x)
        u = float(np.asarray(gamma) @ g["A"]) if s.has_tension else 0.0
        if s.kappa > 0:
            xi_, xj, xk, xl = (np.take(x, c, axis=0) for c in self._ec)
            e = xj - xi_
            na, nb = _cross(e, xk - xi_), _cross(xl - xi_, e)
            le = np.sqrt(_rows_dot(e, e))
            theta = np.arctan2(_rows_dot(_cross(na, nb), e) / le, _rows_dot(na, nb))
            q = 0.25 * le * theta
            M = self._edge_ij_scatter @ np.concatenate([q, q])
            u += 2.0 * s.kappa * float(M @ (M / g["A"]))
        if self.pi0 > 0:
            u += -self.pi0 * self.v_ref * np.log(g["volume"] / self.v_ref)
        if self.terms:
            tg = self._term_geometry(x, g)
            u += sum(float(t.add_forces(tg, np.zeros_like(x))) for t in self.terms)
        return u

    def forces(self, x, g=None):
        """F = −∂U/∂x (Γ frozen), (N, 3) [Γ₀ l]; the energies go to :attr:`energies`."""
        s = self.scene
        g = self.geometry(x) if g is None else g
        A = g["A"]
        n = x.shape[0]
        out = np.zeros((n, 3))
        en = {"osmotic": 0.0, "tension": 0.0, "bending": 0.0}
        w = np.zeros(n)
        if s.has_tension:
            w += self.tension(x, g["centroid"])
            en["tension"] = float(w @ A)
        if s.kappa > 0:
            i, j, k, l = self._ec
            xi_, xj, xk, xl = (np.take(x, c, axis=0) for c in self._ec)
            e, ek, el = xj - xi_, xk - xi_, xl - xi_
            na, nb = _cross(e, ek), _cross(el, e)             # outward normals of the two faces
            le2 = _rows_dot(e, e)
            le = np.sqrt(le2)
            theta = np.arctan2(_rows_dot(_cross(na, nb), e) / le, _rows_dot(na, nb))
            q = 0.25 * le * theta
            M = self._edge_ij_scatter @ np.concatenate([q, q])
            h = M / A
            en["bending"] = 2.0 * s.kappa * float(M @ h)
            c = s.kappa * (np.take(h, i) + np.take(h, j))               # ∂U_b/∂(l_e θ_e)
            ga = (c * le2 / _rows_dot(na, na))[:, None] * na      # c l ∂θ/∂x_k = −ga
            gb = (c * le2 / _rows_dot(nb, nb))[:, None] * nb
            s1 = (_rows_dot(ek, e) / le2)[:, None]
            s2 = (_rows_dot(el, e) / le2)[:, None]
            gl = (c * theta / le)[:, None] * e                    # c θ ∂l/∂x_j = −c θ ∂l/∂x_i
            di = (1.0 - s1) * ga + (1.0 - s2) * gb - gl           # c ∂(lθ)/∂x_i
            dj = s1 * ga + s2 * gb + gl
            out -= self._edge_scatter @ np.concatenate([di, dj, -ga, -gb])
            w -= 2.0 * s.kappa * h * h                            # ∂U_b/∂A_i = −2κ H_i²
        tg = None
        if self.terms:
            tg = self._term_geometry(x, g)
            for t in self.terms:
                aw = t.area_weights(tg)
                if aw is not None:
                    w += aw
        pressure = 0.0
        if self.pi0 > 0:
            pressure = self.pi0 * self.v_ref / g["volume"]
            en["osmotic"] = -self.pi0 * self.v_ref * np.log(g["volume"] / self.v_ref)
        if s.has_tension or s.kappa > 0 or self.pi0 > 0 or tg is not None:
            p0, p1, p2 = g["p"]
            nrm = g["normal"]
            wbar = (np.take(w, self._fc[0]) + np.take(w, self._fc[1]) + np.take(w, self._fc[2])) / 3.0
            u = (0.5 * wbar / g["dbl"])[:, None] * nrm             # w̄ ½ n̂: ∂(w̄ a)/∂x_a = u × (x_c − x_b)
            vol = (pressure / 6.0) * nrm                          # Δp ∂V/∂x_a (per corner)
            corner = np.concatenate([_cross(u, p2 - p1), _cross(u, p0 - p2), _cross(u, p1 - p0)])
            out += self._face_scatter @ (np.tile(vol, (3, 1)) - corner)
        for t in self.terms:
            en[t.name] = float(t.add_forces(tg, out))
        self.energies = en
        return out

    def _term_geometry(self, x, g):
        """The terms' view of this pass (:class:`solver.TermGeometry`)."""
        from solver.physics.term import TermGeometry
        nrm, dbl = g["normal"], g["dbl"]
        unit = nrm / dbl[:, None]
        vs = self._face_scatter @ np.tile(nrm, (3, 1))
        vn = vs / np.sqrt(_rows_dot(vs, vs))[:, None]
        gamma = self.tension(x, g["centroid"]) if self.scene.has_tension else None
        return TermGeometry(x, g["A"], vn, unit, dbl, g["volume"], g["centroid"], self.faces, self.topology,
                            self.time, gamma)

    # -- velocity --------------------------------------------------------------------------------
    def flow(self, x):
        """External flow u_e (N, 3) or None."""
        s = self.scene
        if not s.has_flow or s.xi == 0:
            return None
        if s.flow == "uniform":
            return np.broadcast_to(np.asarray(s.flow_velocity, dtype=np.float64), x.shape).copy()
        u = np.zeros_like(x)
        u[:, 0] = s.shear_rate * x[:, 2]
        return u

    def velocity(self, x=None, g=None):
        """Membrane velocity v (N, 3) at ``x`` (default: the current positions)."""
        x = self.x if x is None else x
        g = self.geometry(x) if g is None else g
        s = self.scene
        f = self.forces(x, g)
        ue = self.flow(x)
        if not self._viscous:
            v = f / (s.xi * g["A"])[:, None]
            return v if ue is None else v + ue
        rhs = f if ue is None else f + s.xi * g["A"][:, None] * ue
        mat = self.viscous_matrix(x, g)
        x0 = None
        if self.v_prev is not None:
            x0 = (self.v_prev if self.v_prev2 is None else 2.0 * self.v_prev - self.v_prev2).reshape(-1)
        precond = sp.diags(1.0 / mat.diagonal())
        count = [0]

        def _count(_):
            count[0] += 1

        sol, info = spla.cg(mat, rhs.reshape(-1), x0=x0, rtol=self.rtol, atol=0.0, M=precond,
                            maxiter=max(200, 3 * x.shape[0]), callback=_count)
        if info != 0:
            raise RuntimeError(f"ReferenceStep: scipy cg did not converge (info = {info}, rtol = {self.rtol:g})")
        self.last_cg_iterations = count[0]
        return sol.reshape(-1, 3)

    # -- viscous matrix ----------------------------------------------------------------------------
    def _setup_viscous_pattern(self):
        """COO pattern of Σ_T K_T + ξM (81 entries per face + 3 per vertex) and its CSR slots."""
        F = self.faces
        n3 = 3 * self.n_vertices
        dof = 3 * F[:, :, None] + np.arange(3)[None, None, :]            # (F, corner, comp)
        # entry order (face, a, b, r, c): row dof[f, a, r], column dof[f, b, c]
        rows = np.broadcast_to(dof[:, :, None, :, None], (F.shape[0], 3, 3, 3, 3)).reshape(-1)
        cols = np.broadcast_to(dof[:, None, :, None, :], (F.shape[0], 3, 3, 3, 3)).reshape(-1)
        rows = np.concatenate([rows, np.arange(n3)])
        cols = np.concatenate([cols, np.arange(n3)])
        key = rows * n3 + cols
        uniq, slot = np.unique(key, return_inverse=True)
        indptr = np.searchsorted(uniq // n3, np.arange(n3 + 1))
        self._csr_indices = (uniq % n3).astype(np.int32)
        self._csr_indptr = indptr.astype(np.int32)
        self._csr_slot = slot
        self._csr_nnz = uniq.shape[0]

    def viscous_matrix(self, x, g=None) -> sp.csr_matrix:
        """ξM + K_v (3N × 3N CSR, DOF 3i + c) at positions ``x``.

        Element blocks (dissipation.py): K_ab = a_T [η (g_a·g_b) P + η g_b g_aᵀ + (ζ − η) g_a g_bᵀ],
        g_a = ∂a_T/∂x_a / a_T, P = I − n̂n̂ᵀ.
        """
        s = self.scene
        g = self.geometry(x) if g is None else g
        p0, p1, p2 = g["p"]
        a = g["face_area"]
        nh = g["normal"] / g["dbl"][:, None]
        inv = (0.5 / a)[:, None]
        grad = np.stack([_cross(nh, p2 - p1) * inv, _cross(nh, p0 - p2) * inv,
                         _cross(nh, p1 - p0) * inv], axis=1)           # (F, 3 corners, 3)
        P = np.eye(3)[None] - nh[:, :, None] * nh[:, None, :]             # (F, 3, 3)
        eta, dz = s.eta_s, s.zeta_s - s.eta_s
        gg = np.einsum("fak,fbk->fab", grad, grad)                        # g_a · g_b
        blk = eta * gg[:, :, :, None, None] * P[:, None, None, :, :]
        blk += eta * np.einsum("fbr,fac->fabrc", grad, grad)              # η g_b g_aᵀ
        blk += dz * np.einsum("far,fbc->fabrc", grad, grad)               # (ζ − η) g_a g_bᵀ
        blk *= a[:, None, None, None, None]
        # diagonal 3x3 blocks K_ii (N, 3, 3), for the semi-implicit normal dissipation n·K_ii·n
        diag = blk[:, [0, 1, 2], [0, 1, 2]].transpose(1, 0, 2, 3).reshape(-1, 9)   # corner-major (3F, 9)
        self._k_diag = (self._face_scatter @ diag).reshape(-1, 3, 3)
        vals = np.concatenate([blk.reshape(-1), np.repeat(s.xi * g["A"], 3)])
        data = np.bincount(self._csr_slot, weights=vals, minlength=self._csr_nnz)
        n3 = 3 * self.n_vertices
        return sp.csr_matrix((data, self._csr_indices, self._csr_indptr), shape=(n3, n3))

    # -- mesh motion and the step ------------------------------------------------------------------
    def mesh_velocity(self, x, v, g):
        """ALE w = v_n n + (I − nnᵀ)U, U = argmin Σ A_i (v_n,i − U·n_i)²; Lagrangian: v."""
        if self.scene.mesh_motion != "ale":
            return v
        nv = self.vertex_normals(g)
        vn = _rows_dot(v, nv)
        A = g["A"]
        gram = (nv * A[:, None]).T @ nv
        U = np.linalg.solve(gram, (A * vn) @ nv)
        return vn[:, None] * nv + U[None, :] - (nv @ U)[:, None] * nv

    # -- semi-implicit normal stabilizer ----------------------------------------------------------
    def _setup_laplacian_pattern(self):
        """CSR pattern of the cotangent Laplacian (one-ring + diagonal) and the slots of its COO terms."""
        i, j = self._ec[0], self._ec[1]
        n = self.n_vertices
        rows = np.concatenate([i, j, i, j])
        cols = np.concatenate([j, i, i, j])
        key = rows * n + cols
        uniq, slot = np.unique(key, return_inverse=True)
        self._lap_indptr = np.searchsorted(uniq // n, np.arange(n + 1)).astype(np.int32)
        self._lap_indices = (uniq % n).astype(np.int32)
        self._lap_slot = slot
        self._lap_nnz = uniq.shape[0]
        self._lap_rows = (uniq // n).astype(np.int64)

    def cot_laplacian(self, x) -> sp.csr_matrix:
        """Cotangent Laplacian L (N × N, positive semidefinite, zero row sums), w_ij = ½(cot α + cot β)."""
        i, j, k, l = self._ec
        xi_, xj = np.take(x, i, axis=0), np.take(x, j, axis=0)
        w = np.zeros(i.shape[0])
        for o in (k, l):
            xo = np.take(x, o, axis=0)
            u, v = xi_ - xo, xj - xo
            c = _cross(u, v)
            w += 0.5 * _rows_dot(u, v) / np.sqrt(_rows_dot(c, c))
        data = np.bincount(self._lap_slot, weights=np.concatenate([-w, -w, w, w]), minlength=self._lap_nnz)
        n = self.n_vertices
        return sp.csr_matrix((data, self._lap_indices, self._lap_indptr), shape=(n, n))

    def vertex_normals(self, g):
        """Unit vertex normals (N, 3): normalised sums of the unnormalised face normals."""
        nv = self._face_scatter @ np.tile(g["normal"], (3, 1))
        return nv / np.sqrt(_rows_dot(nv, nv))[:, None]

    def semi_implicit_velocity(self, x, v, g, dt):
        """v + n δa with (d + Δt S') (a_e + δa) = d a_e (solver/semi_implicit.py), (N, 3).

        S' = Πᵀ S Π, S = Γ_s L̂ + κ L̂ D⁻¹ L̂, L̂ = S̃_L − diag(ρ): the normal-projected cotangent
        Laplacian S̃_L,ij = L_ij n_i·n_j with its row sums ρ_i = n_i·(L n)_i removed (L̂ 1 = 0).
        """
        s = self.scene
        A = g["A"]
        nv = self.vertex_normals(g)
        d = s.xi * A
        if self._viscous:
            d = d + np.einsum("ia,iab,ib->i", nv, self._k_diag, nv)
        gamma = 0.0
        if s.has_tension:
            gamma = max(float(self.tension(x, g["centroid"]).max()), 0.0)
        kappa = float(s.kappa)
        L = self.cot_laplacian(x)
        rho = _rows_dot(nv, L @ nv)
        ginv = np.linalg.inv((nv * d[:, None]).T @ nv)              # G⁻¹, G = Σ d_i n_i n_iᵀ

        def lhat(a):
            return _rows_dot(nv, L @ (nv * a[:, None])) - rho * a

        def s_prime(a):                                             # Πᵀ S Π a
            pa = a - nv @ (ginv @ ((d * a) @ nv))
            t1 = lhat(pa)
            y = gamma * t1 + (kappa * lhat(t1 / A) if kappa > 0 else 0.0)
            return y - d * (nv @ (ginv @ (y @ nv)))

        # Jacobi preconditioner: d + Δt diag(S) with diag(S) = Γ_s L̂_ii + κ Σ_j L̂_ij²/A_j
        lh = L.copy()
        lh.data = L.data * _rows_dot(np.take(nv, self._lap_rows, axis=0), np.take(nv, lh.indices, axis=0))
        lh.setdiag(L.diagonal() - rho)
        diag = d + dt * (gamma * (L.diagonal() - rho) + kappa * (lh.multiply(lh) @ (1.0 / A)))
        ae = _rows_dot(v, nv)
        b = -dt * s_prime(ae)
        op = spla.LinearOperator((x.shape[0], x.shape[0]), matvec=lambda a: d * a + dt * s_prime(a), dtype=np.float64)
        if not self._corr:
            x0 = np.zeros(x.shape[0])
        elif len(self._corr) == 1:
            x0 = 2.0 * self._corr[-1]                               # extrapolated from a zero start
        else:
            x0 = 2.0 * self._corr[-1] - self._corr[-2]
        count = [0]

        def _count(_):
            count[0] += 1

        corr, info = spla.cg(op, b, x0=x0, rtol=self.semi_rtol, atol=0.0, M=sp.diags(1.0 / diag),
                             maxiter=max(200, 2 * x.shape[0]), callback=_count)
        if info != 0:
            raise RuntimeError(f"ReferenceStep: semi-implicit cg did not converge (info = {info})")
        self.last_semi_iterations = count[0]
        self._corr = (self._corr + [corr])[-2:]
        return v + nv * corr[:, None]

    def step(self, n: int = 1) -> None:
        """``n`` Euler steps x += dt·w (w = v, or the ALE mesh velocity; v semi-implicitly
        corrected when the scene's stepper is ``semi-implicit``)."""
        for _ in range(int(n)):
            g = self.geometry(self.x)
            v = self.velocity(self.x, g)
            vs = v if self.stepper == "explicit" else self.semi_implicit_velocity(self.x, v, g, self.dt)
            w = self.mesh_velocity(self.x, vs, g)
            self.x = self.x + self.dt * w
            self.v_prev2, self.v_prev = self.v_prev, v
            self.time += self.dt
            self.step_count += 1
