"""The wall contact term: U_c = Σ_k Σ_i A_i φ(d_k(x_i)) and the contact friction ξ_w s(d)
(docs/theory/confinement.md §2–3).

Exact gradient: ∂U_c/∂x_j = A_j Σ_k φ'(d_jk) ∇d_k(x_j) + Σ_i φ_i ∂A_i/∂x_j with φ_i = Σ_k φ(d_ik).
:meth:`WallTerm.add_forces` adds the first part; the second is that of a tension Γ_i = φ_i and is
returned by :meth:`WallTerm.area_weights` for the core's fused face pass to add.

Non-penetration guarantee (:meth:`WallTerm.max_step_fraction`): a step's displacement u_i is
scaled so that L_k |u_i| ≤ f d_ik for every vertex and wall (L_k the wall's Lipschitz bound on
|∇d|, f = :data:`GAP_FRACTION`): a vertex never covers more than a fraction f of its gap, so d
stays > 0 (geometrically: d_new ≥ (1 − f) d_old).  For a ball obstacle the same holds for every
face's distance to it (a face cannot swallow a ball smaller than the mesh; the energy acts on
vertices only, so such a ball stalls the faces that approach it rather than passing through).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from solver.physics.term import Term, register_term
from solver.walls.distance import GridMemory, lipschitz, signed_distance
from solver.walls.law import BARRIER_ENERGY, WELL_POSITION, contact_law, law_point
from solver.walls.checks import sphere_face_gaps
from solver.walls.shapes import GRID, SPHERE, wall_from_config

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
def _contact_pass(A, d, g, delta, W, eps, x0, force, phi_sum, s_sum, dphi):
    # every wall k at every vertex i: the law at d[k, i], force_i = −Σ_k A_i φ'_ik ∇d_ik,
    # φ_i = Σ_k φ_ik, s_i = Σ_k s_ik (written, not added), φ'_ik into dphi
    for i in range(A.shape[0]):
        fx = 0.0
        fy = 0.0
        fz = 0.0
        ps = 0.0
        ss = 0.0
        for k in range(d.shape[0]):
            phi, dp, ddp, sw = law_point(d[k, i], delta, W, eps, x0)
            dphi[k, i] = dp
            if dp != 0.0:
                c = A[i] * dp
                fx -= c * g[k, i, 0]
                fy -= c * g[k, i, 1]
                fz -= c * g[k, i, 2]
            ps += phi
            ss += sw
        force[i, 0] = fx
        force[i, 1] = fy
        force[i, 2] = fz
        phi_sum[i] = ps
        s_sum[i] = ss


@njit(cache=True)
def _norms(u, out):
    # |u_i| (N,) of a displacement (N, 3), once for every wall's guard
    for i in range(u.shape[0]):
        out[i] = np.sqrt(u[i, 0] * u[i, 0] + u[i, 1] * u[i, 1] + u[i, 2] * u[i, 2])
    return out


@njit(cache=True)
def _fraction_of_norms(d, un, L, f, delta, r):
    # the guard of one wall, given the displacement norms un = |u_i| (:func:`_norms`)
    alpha = 1.0
    for i in range(d.shape[0]):
        m = L * un[i]
        if m * alpha > f * d[i]:                       # the guarantee: never cover more than f of the gap
            alpha = f * d[i] / m
        if d[i] - m * alpha < delta and m * alpha > r * delta:   # can reach the range: resolve the law
            alpha = r * delta / m
    return alpha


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
        self._memory = {}            # wall index -> GridMemory (Grid walls: skips far vertices)

    @classmethod
    def from_scene(cls, scene) -> "WallTerm":
        return cls(scene.walls, scene.wall_range, scene.wall_adhesion, scene.wall_friction)

    def with_walls(self, walls) -> "WallTerm":
        """The same law with other walls (moving plates)."""
        return type(self)(walls, self.range, self.adhesion, self.wall_friction, self.barrier)

    # -- the evaluation pass ------------------------------------------------------------------
    def _buffers(self, n):
        if n != self._n:
            k = len(self.walls)
            self._d = np.empty((k, n))
            self._g = np.empty((k, n, 3))
            self._dphi = np.empty((k, n))
            self._force = np.empty((n, 3))
            self._phi = np.empty(n)
            self._un = np.empty(n)
            self._stiff = np.empty(n)
            self._s = np.empty(n)
            self._lo = np.empty(n)
            self._tmp = np.empty((4, n))
            self._n = n

    def distances(self, X: np.ndarray) -> np.ndarray:
        """(n_walls, N) signed distances of the vertices X to each wall (a new array)."""
        self._buffers(X.shape[0])
        out = np.empty((len(self.walls), X.shape[0]))
        self._geo = None                     # the gradient buffers are overwritten below
        for k, w in enumerate(self.walls):
            signed_distance(w, X, out[k], self._g[k], self._params[k])
        return out

    def _grid_memory(self, k, wall, n):
        """The GridMemory of wall k for n vertices (None for an analytic wall)."""
        if wall.kind != GRID:
            return None
        m = self._memory.get(k)
        if m is None or not m.fits(wall, n):
            m = self._memory[k] = GridMemory(wall, n)
        return m

    def _evaluate(self, X, A, geometry=None):
        """d, ∇d, φ, φ' and the switch of every vertex and wall at X (one distance kernel per wall,
        then one fused pass of the law); the force −A_i Σ_k φ'_ik ∇d_ik into ``self._force``."""
        n = X.shape[0]
        self._buffers(n)
        far = GRID_FAR * self.range
        for k, w in enumerate(self.walls):
            signed_distance(w, X, self._d[k], self._g[k], self._params[k], far=far,
                            memory=self._grid_memory(k, w, n))
        _contact_pass(A, self._d, self._g, self.range, self.adhesion, self.barrier, WELL_POSITION,
                      self._force, self._phi, self._s, self._dphi)
        self._energy = float(np.dot(A, self._phi))
        self._geo = geometry
        self._stiff_A = None

    def _current(self, geometry):
        if geometry is not self._geo or self._n != geometry.X.shape[0]:
            self._evaluate(geometry.X, geometry.A, geometry)

    def add_forces(self, geometry, out) -> float:
        """out (N, 3) −= A_i Σ_k φ'(d_ik) ∇d_ik; returns U_c = Σ_i A_i φ_i [Γ₀ l²] (the area part of the
        gradient is :meth:`area_weights`)."""
        self._current(geometry)
        out += self._force
        return self._energy

    def area_weights(self, geometry) -> np.ndarray:
        """φ_i = Σ_k φ(d_ik) (N,): U_c's area dependence, added by the core like a tension."""
        self._current(geometry)
        return self._phi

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

    def friction(self, geometry) -> np.ndarray | None:
        """(N,) added friction per area ξ_w Σ_k s(d_ik); None when ξ_w = 0."""
        if self.wall_friction == 0.0:
            return None
        self._current(geometry)
        return self.wall_friction * self._s

    def max_step_fraction(self, geometry, displacement) -> float:
        """The fraction α in (0, 1] of ``displacement`` (N, 3) that keeps L_k α|u_i| ≤ f d_ik (the
        guarantee) and, for a vertex that can reach the range δ, L_k α|u_i| ≤ rδ (the law resolved)."""
        self._current(geometry)
        un = _norms(displacement, self._un)
        alpha = 1.0
        for k in range(len(self.walls)):
            alpha = min(alpha, _fraction_of_norms(self._d[k], un, self._lip[k], GAP_FRACTION, self.range,
                                                  RANGE_FRACTION))
            w = self.walls[k]
            if w.kind == SPHERE and w.convex_obstacle:      # faces must not swallow a small ball either
                faces = geometry.faces
                gap = np.empty(faces.shape[0])
                sphere_face_gaps(geometry.X, faces, np.array(w.center), w.radius, gap)
                alpha = _face_fraction(gap, faces, displacement, GAP_FRACTION, alpha)
        return alpha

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
        self._evaluate(X, A)
        return np.einsum("i,ki,kic->kc", A, self._dphi, self._g)

    def contact_area(self, X, A) -> np.ndarray:
        """(n_walls,) membrane area within δ of each wall, Σ_i A_i [d_ik < δ] [l²]."""
        d = self.distances(X)
        return (d < self.range).astype(float) @ A

    def min_distance(self, X) -> tuple[int, int, float]:
        """(wall, vertex, d) of the smallest distance."""
        d = self.distances(X)
        k, i = np.unravel_index(int(np.argmin(d)), d.shape)
        return int(k), int(i), float(d[k, i])
