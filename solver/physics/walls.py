"""The wall contact term: U_c = Σ_k Σ_i A_i φ(d_k(x_i)) and the contact friction ξ_w s(d)
(docs/theory/confinement.md §2–3).

Exact gradient: ∂U_c/∂x_j = A_j Σ_k φ'(d_jk) ∇d_k(x_j) + Σ_i φ_i ∂A_i/∂x_j with φ_i = Σ_k φ(d_ik).
:meth:`WallTerm.add_forces` adds the first part; the second is that of a tension Γ_i = φ_i and is
returned by :meth:`WallTerm.area_weights` for the core's fused face pass to add.

Non-penetration guarantee (:meth:`WallTerm.max_step_fraction`): a step's displacement u_i is
scaled so that L_k |u_i| ≤ f d_ik for every vertex and wall (L_k a rigorous bound on |∇d| along the
step: 1 for an analytic wall, for a Grid the local bound of the vertex's cell and its neighbours when
the step is shorter than the spacing, else the Grid's global bound; f = :data:`GAP_FRACTION`): a
vertex never covers more than a fraction f of its gap, so d stays > 0 (geometrically:
d_new ≥ (1 − f) d_old).  For a ball obstacle the same holds for every
face's distance to it (a face cannot swallow a ball smaller than the mesh; the energy acts on
vertices only, so such a ball stalls the faces that approach it rather than passing through).

One evaluation per pass (a :class:`~solver.physics.term.TermGeometry`), shared by every hook: a
single numba loop computes each vertex's distance to each analytic wall, the law and the sums, and
writes only the vertices within δ of a wall (the others have φ = s = 0 and no force); a Grid's
distances come first from its kernel with a per-vertex :class:`~solver.walls.distance.GridMemory`
(vertices certified beyond 1.5 δ are not interpolated).  The analytic walls' distances are stored
only when a hook reads them (the stiffness, the step guard's full rules); the guard's common case
compares the largest displacement with the smallest gap of the pass.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from solver.physics.term import Term, register_term
from solver.walls.distance import (POINT_KINDS, GridMemory, _cylinder_point, _plane_point, _sphere_point,
                                   grid_step_bounds, lipschitz, point_distance, signed_distance)
from solver.walls.law import BARRIER_ENERGY, WELL_POSITION, contact_law, law_point
from solver.walls.checks import sphere_face_gaps
from solver.walls.shapes import CYLINDER, GRID, PLANE, SPHERE, wall_from_config


#: largest fraction of its gap a vertex may cover in one step
GAP_FRACTION = 0.5
#: largest step of a vertex that can reach the contact range, as a fraction of δ (resolves the law)
RANGE_FRACTION = 0.1
#: max over t ∈ [0, 1] of −S''(t) (the adhesion well's largest positive curvature is this × W/((1 − x₀)δ)²)
_WELL_CURVATURE = 60.0 * 0.2113248654051871 * 0.7886751345948129 * 0.5773502691896258
#: a Grid's distances are interpolated only below this multiple of δ (a vertex farther away gets a
#: lower bound ≥ it): ≥ 1 + RANGE_FRACTION, so that neither the law nor :meth:`WallTerm.normal_stiffness`
#: sees such a vertex (the step guard takes the bound, which only shortens a step)
GRID_FAR = 1.5


@njit(cache=True)
def _scan_wall(kind, X, p, dk_row, delta, near):
    # near[i] = True where wall ``kind`` (parameters p; kind < 0: the distances dk_row) is within δ of
    # vertex i (or its distance is NaN); the kind's branch is taken once, outside the loop
    n = X.shape[0]
    if kind == PLANE:
        for i in range(n):
            if not _plane_point(X[i, 0], X[i, 1], X[i, 2], p)[0] >= delta:
                near[i] = True
    elif kind == CYLINDER:
        for i in range(n):
            if not _cylinder_point(X[i, 0], X[i, 1], X[i, 2], p)[0] >= delta:
                near[i] = True
    elif kind == SPHERE:
        for i in range(n):
            if not _sphere_point(X[i, 0], X[i, 1], X[i, 2], p)[0] >= delta:
                near[i] = True
    elif kind >= 0:
        for i in range(n):
            if not point_distance(kind, X[i, 0], X[i, 1], X[i, 2], p)[0] >= delta:
                near[i] = True
    else:
        for i in range(n):
            if not dk_row[i] >= delta:
                near[i] = True


@njit(cache=True)
def _contact_pass(X, A, kinds, P, d, g, delta, W, eps, x0, phi_sum, s_sum, active, force, n_prev, near):
    # every wall k at every vertex i: d_ik (kinds[k] ≥ 0: from point_distance with parameters P[k];
    # kinds[k] < 0: d[k], g[k] given), the law at d_ik, and for the vertices within δ of a wall (the
    # m "active" ones, listed in active[:m]): φ_i = Σ_k φ_ik, s_i = Σ_k s_ik into the dense
    # phi_sum, s_sum (whose other entries stay 0: the previous pass's n_prev active entries are reset)
    # and force_j = −Σ_k A_i φ'_ik ∇d_ik for i = active[j].  First each wall alone finds the vertices
    # within δ of it (``near`` (N,) bool scratch), then the law and the sums are taken at those only.
    # Returns (m, min(δ, the smallest d_ik): the smallest distance where it is below δ, else δ,
    # U_c = Σ_i A_i φ_i summed over the active vertices in index order).
    for j in range(n_prev):
        phi_sum[active[j]] = 0.0
        s_sum[active[j]] = 0.0
    n = A.shape[0]
    near[:] = False
    for k in range(kinds.shape[0]):
        _scan_wall(kinds[k], X, P[k], d[k], delta, near)
    dmin = delta
    energy = 0.0
    m = 0
    for i in range(n):
        if not near[i]:                  # the law is 0 at every wall: φ_i = s_i = 0, no force
            continue
        x, y, z = X[i, 0], X[i, 1], X[i, 2]
        fx = 0.0
        fy = 0.0
        fz = 0.0
        ps = 0.0
        ss = 0.0
        for k in range(kinds.shape[0]):
            if kinds[k] >= 0:
                dk, gx, gy, gz = point_distance(kinds[k], x, y, z, P[k])
            else:
                dk, gx, gy, gz = d[k, i], g[k, i, 0], g[k, i, 1], g[k, i, 2]
            if dk < dmin:
                dmin = dk
            phi, dp, ddp, sw = law_point(dk, delta, W, eps, x0)
            if dp != 0.0:
                c = A[i] * dp
                fx -= c * gx
                fy -= c * gy
                fz -= c * gz
            ps += phi
            ss += sw
        phi_sum[i] = ps
        s_sum[i] = ss
        energy += A[i] * ps
        active[m] = i
        force[m, 0] = fx
        force[m, 1] = fy
        force[m, 2] = fz
        m += 1
    return m, dmin, energy


@njit(cache=True)
def _add_active(out, active, force, m):
    for j in range(m):
        i = active[j]
        out[i, 0] += force[j, 0]
        out[i, 1] += force[j, 1]
        out[i, 2] += force[j, 2]


@njit(cache=True)
def _largest_norm2(u):
    u2 = 0.0
    for i in range(u.shape[0]):
        u2 = max(u2, u[i, 0] * u[i, 0] + u[i, 1] * u[i, 1] + u[i, 2] * u[i, 2])
    return u2


@njit(cache=True)
def _step_lengths(u, shift, reach, k, out):
    # out[i] = |u_i − shift_k| + reach_k: the length of vertex i's step relative to wall k (as _guard)
    for i in range(u.shape[0]):
        un = np.sqrt(u[i, 0] * u[i, 0] + u[i, 1] * u[i, 1] + u[i, 2] * u[i, 2])
        if shift[k, 0] != 0.0 or shift[k, 1] != 0.0 or shift[k, 2] != 0.0:
            ex, ey, ez = u[i, 0] - shift[k, 0], u[i, 1] - shift[k, 1], u[i, 2] - shift[k, 2]
            un = np.sqrt(ex * ex + ey * ey + ez * ez)
        if reach[k] != 0.0:
            un += reach[k]
        out[i] = un


@njit(cache=True)
def _guard(d, u, L, Lv, shift, reach, f, delta, r, alpha):
    # every wall's step fraction alpha[k] (from 1, vertex by vertex): the bound on the change of d_ik is
    # m = L_k (|u_i − shift_k| + reach_k) (shift_k, reach_k: the wall's own motion over the step, 0 at rest);
    # L_k < 0: the wall's bound is per vertex, Lv[k, i] (a Grid's local bound along that step)
    nk = d.shape[0]
    for k in range(nk):
        alpha[k] = 1.0
    for i in range(u.shape[0]):
        un = np.sqrt(u[i, 0] * u[i, 0] + u[i, 1] * u[i, 1] + u[i, 2] * u[i, 2])
        for k in range(d.shape[0]):
            mk = un
            if shift[k, 0] != 0.0 or shift[k, 1] != 0.0 or shift[k, 2] != 0.0:
                ex, ey, ez = u[i, 0] - shift[k, 0], u[i, 1] - shift[k, 1], u[i, 2] - shift[k, 2]
                mk = np.sqrt(ex * ex + ey * ey + ez * ez)
            if reach[k] != 0.0:
                mk += reach[k]
            m = (L[k] if L[k] >= 0.0 else Lv[k, i]) * mk
            a = alpha[k]
            if m * a > f * d[k, i]:                    # the guarantee: never cover more than f of the gap
                a = f * d[k, i] / m
            if d[k, i] - m * a < delta and m * a > r * delta:   # can reach the range: resolve the law
                a = r * delta / m
            alpha[k] = a


@njit(cache=True)
def _face_fraction(gap, F, u, f, alpha):
    # a face's distance to a ball moves by at most the largest displacement of its corners
    for t in range(F.shape[0]):
        m = 0.0
        for c in range(3):
            i = F[t, c]
            m = max(m, np.sqrt(u[i, 0] * u[i, 0] + u[i, 1] * u[i, 1] + u[i, 2] * u[i, 2]))
        if m * alpha > f * gap[t]:
            alpha = f * gap[t] / m
    return alpha


@njit(cache=True)
def _stiffness_bound(A, d, delta, W, eps, x0, f, r, well, k_sum, lo, phi, dphi, ddphi, sw):
    # the law's curvature at the nearest distance a step can reach, max(d − rδ, (1 − f) d)
    for i in range(d.shape[0]):
        lo[i] = max(d[i] - r * delta, (1.0 - f) * d[i])
    contact_law(lo, delta, W, eps, x0, phi, dphi, ddphi, sw)
    for i in range(d.shape[0]):
        if lo[i] < delta:
            k = max(ddphi[i], 0.0)
            if d[i] + r * delta > x0 * delta:
                k = max(k, well)
            k_sum[i] += A[i] * k


@register_term("walls")
class WallTerm(Term):
    """Contact with rigid walls (a :class:`~solver.physics.term.Term`).

    Parameters
    ----------
    walls : sequence of solver.Plane / Cylinder / Sphere / Box / Grid (or their config dicts).
    range : δ [l] > 0, the range of the contact law and of the friction switch.
    adhesion : W [Γ₀] ≥ 0, the adhesion energy per area (the well depth).
    friction : ξ_w [Γ₀ τ / l²] ≥ 0, the contact friction per area added at contact.
    """

    name = "contact"

    def __init__(self, walls, range: float = 1.0, adhesion: float = 0.0, friction: float = 0.0,
                 barrier: float = BARRIER_ENERGY):
        self.walls = tuple(wall_from_config(w, f"walls[{k}]") for k, w in enumerate(walls))
        for name, value, lo_open in (("range", range, True), ("adhesion", adhesion, False),
                                     ("friction", friction, False), ("barrier", barrier, True)):
            v = float(value)
            if not (np.isfinite(v) and (v > 0 if lo_open else v >= 0)):
                raise ValueError(f"WallTerm.{name} = {value!r} is invalid: allowed is a finite number "
                                 f"{'> 0' if lo_open else '>= 0'}")
        self.range = float(range)
        self.adhesion = float(adhesion)
        self.wall_friction = float(friction)
        self.barrier = float(barrier)
        self._params = [w.params() for w in self.walls]
        self._lip = [lipschitz(w) for w in self.walls]
        self._n = -1
        self._geo = None             # the TermGeometry the buffers describe
        self._wall_step = None       # walls moving in time: each wall's motion over the step being guarded
        self._memory = {}            # wall index -> GridMemory (Grid walls: skips far vertices)
        self._packed_walls = None    # the walls the packed kernel arguments describe (_packed)

    @classmethod
    def from_scene(cls, scene) -> "WallTerm":
        return cls(scene.walls, scene.wall_range, scene.wall_adhesion, scene.wall_friction)

    def with_walls(self, walls) -> "WallTerm":
        """The same law with other walls (moving plates)."""
        return type(self)(walls, self.range, self.adhesion, self.wall_friction, self.barrier)

    def place(self, walls) -> None:
        """Move the walls in place to ``walls`` (translates of the current ones, same order and kinds:
        walls moving in time, solver/walls/motion.py); the law, buffers and Lipschitz bounds are kept."""
        self.walls = tuple(walls)
        self._params = [w.params() for w in self.walls]
        self._geo = None

    def set_wall_step(self, steps) -> None:
        """The walls' motion over the step about to be guarded (None: the walls are at rest): one
        ``(displacement (3,), linear, reach)`` per wall, ``linear`` when the wall's displacement over a
        fraction α of the step is α × ``displacement``, else ``reach`` bounds it [l]
        (:meth:`solver.walls.motion.WallMotion.step`)."""
        self._wall_step = steps

    def _load_wall_step(self) -> None:
        # the packed per-wall motion of _guard (shift: a linear displacement; reach: a bound on it)
        steps = self._wall_step
        if steps is None and self._at_rest:          # nothing to load: shift and reach are still all 0
            return
        self._shift[:] = 0.0
        self._reach[:] = 0.0
        if steps is not None:
            for k, step in enumerate(steps):
                if step is None:                    # this wall is at rest over the step
                    continue
                disp, linear, reach = step
                if linear and np.any(disp):
                    self._shift[k] = disp
                elif reach > 0:
                    self._reach[k] = reach
        self._at_rest = not (self._shift.any() or self._reach.any())

    # -- the evaluation pass ------------------------------------------------------------------
    def _buffers(self, n):
        if n != self._n:
            k = len(self.walls)
            self._dbuf = np.empty((k, n))         # rows of walls without a point kernel: filled every pass
            self._rows = [self._dbuf[j] for j in range(k)]   # one view per row (a GridMemory keeps its d)
            self._g = np.empty((k, n, 3))         # (the others: when read, :attr:`_d`)
            self._force = np.empty((n, 3))        # rows [:m]: the active vertices' forces
            self._active = np.empty(n, dtype=np.int64)
            self._near = np.empty(n, dtype=np.bool_)
            self._m = 0
            self._phi = np.zeros(n)
            self._phi_view = self._phi.view()     # what area_weights hands out (read-only)
            self._phi_view.flags.writeable = False
            self._stiff = np.empty(n)
            self._s = np.zeros(n)
            self._lo = np.empty(n)
            self._tmp = np.empty((4, n))
            self._n = n

    def distances(self, X: np.ndarray) -> np.ndarray:
        """(n_walls, N) signed distances of the vertices X to each wall (a new array)."""
        out = np.empty((len(self.walls), X.shape[0]))
        g = np.empty((X.shape[0], 3))
        for k, w in enumerate(self.walls):
            signed_distance(w, X, out[k], g, self._params[k])
        return out

    def _packed(self):
        """(kinds (k,) int64: the kind for a wall with a point kernel, −1 for the others;
        parameters (k, width)), rebuilt when the walls are replaced."""
        if self._packed_walls is not self.walls:
            k = len(self.walls)
            width = max([len(p) for p in self._params] + [1])
            P = np.zeros((k, width))
            for j, p in enumerate(self._params):
                P[j, :len(p)] = p
            kinds = np.array([w.kind if w.kind in POINT_KINDS else -1 for w in self.walls], dtype=np.int64)
            self._kinds, self._P = kinds, P
            self._L = np.array(self._lip, dtype=np.float64)
            self._L2max = float(self._L.max()) ** 2 if k else 0.0
            # each wall's motion over the step being guarded (_guard); _at_rest: all zero
            self._shift, self._reach, self._at_rest = np.zeros((k, 3)), np.zeros(k), True
            self._alpha = np.empty(k)
            self._batch = [j for j in range(k) if kinds[j] < 0]       # walls without a point kernel
            self._balls = [j for j, w in enumerate(self.walls) if w.kind == SPHERE and w.convex_obstacle]
            self._grids = [j for j, w in enumerate(self.walls) if w.kind == GRID]
            self._Lv_none = np.zeros((k, 0))           # (Lv is not read when every L_k ≥ 0)
            self._Lv = np.empty((k, 0))
            self._len = np.empty(0)
            self._packed_walls = self.walls
        return self._kinds, self._P

    def _step_bounds(self, displacement):
        """(L (k,), Lv (k, N)) for _guard: a wall's bound on |∇d| along each vertex's step.  An analytic
        wall's is its constant L_k; a Grid's (L_k = −1) is per vertex, Lv[k, i], the local bound of the
        vertex's cell when the step is shorter than the Grid's smallest spacing (``grid_step_bounds``)."""
        if not self._grids:
            return self._L, self._Lv_none
        X = self._X
        n = X.shape[0]
        if self._Lv.shape[1] != n:
            self._Lv = np.empty((len(self.walls), n))
        L = self._L.copy()
        for k in self._grids:
            w = self.walls[k]
            _step_lengths(displacement, self._shift, self._reach, k, self._lengths(n))
            grid_step_bounds(X, self._params[k], w.local_gradient_bound, *w.values.shape, min(w.spacing),
                             float(self._L[k]), self._len, self._Lv[k])
            L[k] = -1.0
        return L, self._Lv

    def _lengths(self, n):
        if self._len.shape[0] != n:
            self._len = np.empty(n)
        return self._len

    def _grid_memory(self, k, wall, n, far):
        """The GridMemory of wall k for n vertices (None for an analytic wall)."""
        if wall.kind != GRID:
            return None
        m = self._memory.get(k)
        if m is None or not m.fits(wall, n, far):
            m = self._memory[k] = GridMemory(wall, n, far)
        return m

    def _evaluate(self, X, A, geometry=None):
        """d, φ and the switch of every vertex and wall at X, in one fused pass (a wall without a point
        kernel, e.g. a Grid, gets its distance kernel first); the force −A_i Σ_k φ'_ik ∇d_ik into
        ``self._force``."""
        n = X.shape[0]
        if n != self._n:
            self._buffers(n)
        kinds, P = self._packed() if self._packed_walls is not self.walls else (self._kinds, self._P)
        far = GRID_FAR * self.range
        for k in self._batch:
            w = self.walls[k]
            signed_distance(w, X, self._rows[k], self._g[k], self._params[k], far=far,
                            memory=self._grid_memory(k, w, n, far))
        self._m, self._dmin, self._energy = _contact_pass(
            X, A, kinds, P, self._dbuf, self._g, self.range, self.adhesion, self.barrier, WELL_POSITION, self._phi,
            self._s, self._active, self._force, self._m, self._near)
        self._X = X
        self._d_filled = False
        self._geo = geometry
        self._stiff_A = None

    @property
    def _d(self) -> np.ndarray:
        """(n_walls, N) distances of the current pass (the analytic walls' rows computed when first read)."""
        if not self._d_filled:
            kinds, _ = self._packed()
            for k, w in enumerate(self.walls):
                if kinds[k] >= 0:
                    signed_distance(w, self._X, self._dbuf[k], self._g[k], self._params[k])
            self._d_filled = True
        return self._dbuf

    def _current(self, geometry):
        if geometry is not self._geo:          # a new pass (the buffers follow its vertex count)
            self._evaluate(*geometry.positions_and_areas(), geometry)

    def add_forces(self, geometry, out) -> float:
        """out (N, 3) −= A_i Σ_k φ'(d_ik) ∇d_ik; returns U_c = Σ_i A_i φ_i [Γ₀ l²] (the area part of the
        gradient is :meth:`area_weights`)."""
        if geometry is not self._geo:
            self._evaluate(*geometry.positions_and_areas(), geometry)
        _add_active(out, self._active, self._force, self._m)
        return self._energy

    def area_weights(self, geometry) -> np.ndarray:
        """φ_i = Σ_k φ(d_ik) (N,): U_c's area dependence, added by the core like a tension."""
        if geometry is not self._geo:
            self._evaluate(*geometry.positions_and_areas(), geometry)
        return self._phi_view

    def normal_stiffness(self, geometry) -> np.ndarray:
        """(N,) bound on the contact's normal stiffness per vertex [force/length] over the distances one
        guarded step can reach: A_i Σ_k max φ''⁺ on [max(d − rδ, (1 − f)d), d + rδ] (r = RANGE_FRACTION,
        f = GAP_FRACTION; the barrier's φ'' falls with d, the well's largest curvature is taken
        where the interval meets it)."""
        self._current(geometry)
        if self._stiff_A is None:
            k = self._stiff
            k[:] = 0.0
            well = _WELL_CURVATURE * self.adhesion / ((1.0 - WELL_POSITION) * self.range) ** 2
            t = self._tmp
            for j in range(len(self.walls)):
                _stiffness_bound(geometry.A, self._d[j], self.range, self.adhesion, self.barrier, WELL_POSITION,
                                 GAP_FRACTION, RANGE_FRACTION, well, k, self._lo, t[0], t[1], t[2], t[3])
            self._stiff_A = k
        return self._stiff_A

    @property
    def friction_off(self) -> bool:
        """True when ξ_w = 0: :meth:`friction` is None for good (the term list leaves it out)."""
        return self.wall_friction == 0.0

    def friction(self, geometry) -> np.ndarray | None:
        """(N,) added friction per area ξ_w Σ_k s(d_ik); None when ξ_w = 0."""
        if self.wall_friction == 0.0:
            return None
        self._current(geometry)
        return self.wall_friction * self._s

    def max_step_fraction(self, geometry, displacement) -> float:
        """The fraction α in (0, 1] of ``displacement`` (N, 3) that keeps L_k α|u_i| ≤ f d_ik (the
        guarantee) and, for a vertex that can reach the range δ, L_k α|u_i| ≤ rδ (the law resolved)."""
        if geometry is not self._geo:           # (its pass packs the walls)
            self._evaluate(*geometry.positions_and_areas(), geometry)
        if self._wall_step is not None or not self._at_rest:   # (at rest: _shift, _reach are 0 already)
            self._load_wall_step()
        a = self._alpha
        # (_dmin is min(δ, the smallest gap): the same cap as the smallest gap's, GAP_FRACTION ≥ RANGE_FRACTION)
        cap = min(GAP_FRACTION * self._dmin, RANGE_FRACTION * self.range) * (1.0 - 1e-9)
        if self._at_rest and self._dmin > 0.0 and self._L2max * _largest_norm2(displacement) <= cap * cap:
            # even the largest move, against the smallest gap, triggers no rule of _guard: every α_k = 1
            if not self._balls:
                return 1.0
            a[:] = 1.0
        else:
            _guard(self._d, displacement, *self._step_bounds(displacement), self._shift, self._reach, GAP_FRACTION,
                   self.range, RANGE_FRACTION, a)
        alpha = 1.0
        for k in range(len(self.walls)):
            alpha = min(alpha, float(a[k]))
            if self._balls and k in self._balls:            # faces must not swallow a small ball either
                w = self.walls[k]
                u = displacement
                if self._shift[k].any():                    # a moving ball: the displacement relative to it
                    u = displacement - self._shift[k]
                elif self._reach[k] > 0.0:                  # a breakpoint inside the step: |u_i| + its reach
                    u = np.zeros_like(displacement)
                    u[:, 0] = np.sqrt(np.einsum("ij,ij->i", displacement, displacement)) + self._reach[k]
                faces = geometry.faces
                gap = np.empty(faces.shape[0])
                sphere_face_gaps(geometry.X, faces, np.array(w.center), w.radius, gap)
                alpha = _face_fraction(gap, faces, u, GAP_FRACTION, alpha)
        return alpha

    def drag(self, geometry, velocities) -> np.ndarray | None:
        """(N, 3) force of the contact friction of walls moving at ``velocities`` (n_walls, 3) [l/τ]:
        ξ_w A_i Σ_k s(d_ik) V_k (the friction is relative to the wall); None when it is zero."""
        if self.wall_friction == 0.0 or not np.any(velocities):
            return None
        self._current(geometry)
        n = geometry.X.shape[0]
        out = np.zeros((n, 3))
        t = np.empty((4, n))
        for k, V in enumerate(np.asarray(velocities, dtype=np.float64)):
            if not V.any():
                continue
            contact_law(self._d[k], self.range, self.adhesion, self.barrier, WELL_POSITION, t[0], t[1], t[2], t[3])
            out += (self.wall_friction * geometry.A * t[3])[:, None] * V
        return out

    def approach_stiffness(self, geometry, velocities, normals) -> np.ndarray | None:
        """(N,) Σ_k k_ik (V_k · n_i) [Γ₀/τ]: the normal stiffness bound of each wall (as
        :meth:`normal_stiffness`) times the speed at which it moves along the vertex normal n_i
        (``velocities`` (n_walls, 3) [l/τ], ``normals`` (N, 3) unit): the source a linearly implicit
        step adds for walls that move during it; None when no wall moves."""
        V = np.asarray(velocities, dtype=np.float64)
        if not np.any(V):
            return None
        self._current(geometry)
        n = geometry.X.shape[0]
        well = _WELL_CURVATURE * self.adhesion / ((1.0 - WELL_POSITION) * self.range) ** 2
        out = np.zeros(n)
        k = np.empty(n)
        t = np.empty((5, n))
        for j in range(len(self.walls)):
            if not V[j].any():
                continue
            k[:] = 0.0
            _stiffness_bound(geometry.A, self._d[j], self.range, self.adhesion, self.barrier, WELL_POSITION,
                             GAP_FRACTION, RANGE_FRACTION, well, k, t[4], t[0], t[1], t[2], t[3])
            out += k * (normals @ V[j])
        return out

    def nearest(self, geometry) -> tuple[int, int, float]:
        """(wall, vertex, d) of the smallest distance at ``geometry``'s positions."""
        self._current(geometry)
        d = self._d[:len(self.walls)]
        k, i = np.unravel_index(int(np.argmin(d)), d.shape)
        return int(k), int(i), float(d[k, i])

    def for_topology(self, topology) -> "WallTerm":
        self._n = -1
        self._geo = None
        self._memory = {}                # vertex indices change meaning
        return self

    def config(self) -> dict:
        return {"type": "walls", "walls": [w.config() for w in self.walls], "range": self.range,
                "adhesion": self.adhesion, "friction": self.wall_friction}

    # -- measurements --------------------------------------------------------------------------
    def wall_forces(self, X, A) -> np.ndarray:
        """(n_walls, 3) force the cell exerts on each wall, F_k = Σ_i A_i φ'(d_ik) ∇d_ik (the area
        part of the gradient sums to zero over the vertices: areas are translation-invariant)."""
        n, k = X.shape[0], len(self.walls)
        d, g, dphi, t = np.empty((k, n)), np.empty((k, n, 3)), np.empty((k, n)), np.empty((3, n))
        for j, w in enumerate(self.walls):
            signed_distance(w, X, d[j], g[j], self._params[j])
            contact_law(d[j], self.range, self.adhesion, self.barrier, WELL_POSITION, t[0], dphi[j], t[1], t[2])
        return np.einsum("i,ki,kic->kc", A, dphi, g)

    def contact_area(self, X, A) -> np.ndarray:
        """(n_walls,) membrane area within δ of each wall, Σ_i A_i [d_ik < δ] [l²]."""
        d = self.distances(X)
        return (d < self.range).astype(float) @ A

    def min_distance(self, X) -> tuple[int, int, float]:
        """(wall, vertex, d) of the smallest distance."""
        d = self.distances(X)
        k, i = np.unravel_index(int(np.argmin(d)), d.shape)
        return int(k), int(i), float(d[k, i])
