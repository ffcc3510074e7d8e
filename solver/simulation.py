"""A running simulation: a :class:`~solver.scene.Scene` (frozen) plus the mutable state.

One explicit Euler step (docs/theory/model.md §2.4–2.5)::

    Γ_i   = tension field at the current geometry (frame-attached, then frozen)
    F     = −∂U/∂x |_Γ of the core + Σ_t the terms' forces (body force, user terms)
    v     = u_e + F / (ξ A_i)                    (no viscosity: diagonal)
    (ξM + K_v) v = F + ξ M u_e                   (viscosity: sparse SPD, warm-started CG)
    x    += dt · v

The model is the fused core plus a term list (docs/theory/terms.md): the scene's terms and
``Simulation(scene, terms=[...])``, rebuilt for every topology by :meth:`Simulation._build_model`;
terms may add friction ξ_i (ξ A_i → ζ_i above), a normal stiffness (dt limit, stabilizer) and a
step guard (the step shortened).  The run's state is :meth:`Simulation.state_dict`.

With ``Scene.stepper = "semi-implicit"`` the normal component of v is replaced by the solution of
the linearly implicit system of :mod:`solver.stepping.semi_implicit` before the move; with
``Scene.dt_control`` ≠ ``"fixed"`` dt is chosen before every step (:meth:`Simulation._choose_dt`)
and recorded in :attr:`Simulation.dt_history`.  :meth:`Simulation.save_checkpoint` /
:meth:`Simulation.from_checkpoint` save and resume a run bitwise (:mod:`solver.checkpoint`).

The velocity of the current state is computed lazily and cached, so reading
:attr:`Simulation.velocities` after a step costs the solve that the next step then reuses.
After every step the new geometry is checked (face flips, degenerate faces, volume jump); a
failure restores the last valid state and raises a :class:`~solver.errors.SolverError`.

With ``Scene.remesh`` the mesh is remeshed (:mod:`solver.remesh.remesher`) after the steps where the
trigger fires, or on demand with :meth:`Simulation.remesh`.  A pass that changes the
connectivity rebuilds everything that depends on it: the buffers, the force model, the viscous
operator and its CG solver (there is no factorization to refresh: the solver is rebuilt for the
new block pattern and warm-started from the previous velocity carried to the new vertices), the
face normals the flip detector compares against, and the blow-up monitor's history (an energy
jump from remeshing is not a dynamics failure).  With ``Scene.dt = None`` the time step follows
the new mesh (:class:`solver.remesh.remesher.StepSizeTracker`).  Without remeshing none of this code runs.
"""
from __future__ import annotations

import math
import warnings
from typing import Callable

import numpy as np

from solver import checkpoint
from solver.mesh import geometry as geo
from solver.errors import LinearSolveError, MeshError, NonFiniteError, RegulatorError
from solver.physics.flows import CallableFlow, NoFlow, ShearFlow, UniformFlow
from solver.stepping.dt_history import DEFAULT_LIMIT, DtHistory
from solver.stepping.integrate import BlowupMonitor, StabilityWarning, explicit_stability_limit
from solver.mesh.mesh import Mesh, icosphere, periodic_patch
from solver.stepping.mesh_motion import ale_mesh_velocity, normalise_sums
from solver.scene import Scene
from solver.physics.tension import PolarizedTension, UniformTension
from solver.physics.model import TermList, scene_terms
from solver.physics.term import Energies, TermGeometry
from solver.physics.reductions import largest_norm2, largest_ratio
from solver.physics.terms import ForceModel, virial_pi0

#: With ``stepper="semi-implicit"`` and ``dt=None`` the step is this many times the explicit default.
SEMI_IMPLICIT_DT_FACTOR = 10.0


def build_mesh(scene: Scene) -> Mesh:
    """The initial mesh a scene describes (icosphere or periodic patch)."""
    if scene.geometry == "periodic_patch":
        return periodic_patch(scene.box[0], scene.box[1], scene.patch_nx, 2 * scene.patch_nx)
    return icosphere(scene.level, scene.radius)


class Simulation:
    """Time integration of one membrane.

    Parameters
    ----------
    scene : Scene
        Parameters and which terms are on.
    mesh : Mesh, or a ``(vertices, faces)`` pair, optional
        Initial surface; arrays are validated (:meth:`Mesh.from_arrays`).  Default: the
        scene's icosphere or periodic patch.
    tension : tension field, optional
        Overrides the scene's (uniform or polarized) field; any object with
        ``evaluate(X, centroid, out)`` and ``is_uniform``.
    flow : flow object or callable ``u_e(X)``, optional
        Overrides the scene's external flow.
    check_stability : bool
        Estimate the explicit stability limit at start and warn (:class:`StabilityWarning`)
        if ``scene.dt`` exceeds it.
    detect_blowup : bool
        Run the per-step failure checks (cheap; on by default).
    dt_history_limit : int or None
        How many of the latest (time, dt) pairs :attr:`dt_history` keeps (default 10,000; None:
        all); :attr:`dt_summary` covers every step whatever the limit.
    regulator : array (N,), optional
        Initial regulator concentration c per vertex (needs ``scene.regulator``); default: 1 plus
        the scene's seeded smooth noise (:func:`solver.physics.regulator.smooth_noise`).
    terms : sequence of :class:`solver.Term`, optional
        Terms added to the scene's (docs/theory/terms.md): their forces, energies (``energies[name]``),
        friction, stiffness and step guards enter every part of the step, remeshing and checkpoints.

    To save a run and continue it later (bitwise identical), see :mod:`solver.checkpoint`
    (:meth:`save_checkpoint`, :meth:`from_checkpoint`).
    """

    def __init__(self, scene: Scene, mesh=None, *, tension=None, flow=None,
                 check_stability: bool = True, detect_blowup: bool = True, regulator=None,
                 dt_history_limit: int | None = DEFAULT_LIMIT, terms=(), _restore: dict | None = None):
        if not isinstance(scene, Scene):
            raise TypeError(f"scene must be a solver.Scene, got {type(scene).__name__}")
        self.scene = scene
        if mesh is None:
            mesh = build_mesh(scene)
        elif not isinstance(mesh, Mesh):
            try:
                vertices, faces = mesh
            except (TypeError, ValueError):
                raise MeshError("mesh must be a solver.Mesh or a (vertices, faces) pair")
            mesh = Mesh.from_arrays(vertices, faces)
        if mesh.is_periodic != (scene.geometry == "periodic_patch"):
            raise MeshError(f"mesh is {'periodic' if mesh.is_periodic else 'closed'} but Scene.geometry "
                            f"= {scene.geometry!r}")
        self.mesh = mesh
        self.topology = mesh.topology
        self.time = 0.0
        self.step_count = 0
        self._x = mesh.vertices.copy()
        self._allocate_buffers(mesh)
        self._v = None               # velocity of the current positions (cache)
        self._v_prev = None          # velocity used by the previous step
        self._v_prev2 = None         # and the one before (warm-start extrapolation)
        self._v_older = []           # v^{n-3}, v^{n-4}, ... newest first (higher-order warm start)
        self._energies = None
        self._geom = self._geometry(self._x, self._A, self._normals, check_flips=False)
        self._length_scale = (float(mesh.edge_lengths(self._x).mean()) if _restore is None
                              else _restore["length_scale"])

        if not (np.isfinite(self._length_scale) and self._length_scale > 0 and self._geom["area"] > 0
                and np.isfinite(self._geom["area"])
                and (mesh.is_periodic or (np.isfinite(self._geom["volume"]) and self._geom["volume"] > 0))):
            raise MeshError(f"the initial mesh has mean edge {self._length_scale:.3g}, area {self._geom['area']:.3g}"
                            f" and volume {self._geom['volume']:.3g}: allowed is a mesh whose sizes are "
                            f"positive and representable in float64 (Scene.radius = {scene.radius:g}, "
                            f"Scene.box = {scene.box}: use lengths of order 1e-50 to 1e50)")

        # energy terms ------------------------------------------------------------------------
        self.v_ref = scene.v_ref if scene.v_ref is not None else self._geom["volume"]
        if _restore is not None:                 # solver.checkpoint: the values of the original run
            self.v_ref = _restore["v_ref"]
        if _restore is not None and scene.osmotic:
            self.pi0 = _restore["pi0"]
        elif scene.osmotic:
            self.pi0 = scene.pi0 if scene.pi0 is not None else virial_pi0(scene.gamma0, self._geom["area"], self.v_ref)
        else:
            self.pi0 = 0.0
        self._tension_on = scene.has_tension or tension is not None
        user = TermList(terms if terms is not None else ())
        self.terms = TermList([*scene_terms(scene), *user.terms], user.names)
        self._tg = None                 # TermGeometry of the current state's force pass (with terms)
        self._zeta = None               # per-vertex friction ξA_i + Σ ξ_term,i A_i (with friction terms)
        self._build_model(self.topology)
        self._wall_motion = scene.wall_motion
        if self._wall_motion:
            self._place_walls()                  # the placement at t = 0 (a restored run: at its time, below)
        if scene.walls and not (_restore is not None and self._wall_motion):
            self._check_wall_placement(self._wall_term(), "Scene.walls")
        user_tension = tension
        if tension is None:
            tension = (PolarizedTension(scene.gamma0, scene.gamma1, scene.polarity) if scene.gamma1
                       else UniformTension(scene.gamma0))
        self.tension = tension
        self._regulator = None
        if scene.regulator:
            self._regulator = self._make_regulator(regulator, user_tension)
            self.tension = self._regulator
        elif regulator is not None:
            raise ValueError("Simulation(regulator=...) is invalid with Scene.regulator = False: allowed is "
                             "regulator=None, or a scene with regulator=True")
        self.flow = self._make_flow(flow)

        # dissipation ------------------------------------------------------------------------
        self._viscous = None
        self._warm_start_order = 2
        if scene.has_viscosity:
            from solver.physics.dissipation import (WARM_START_ORDER, VelocitySolver, ViscousOperator,
                                                    extrapolate_velocity)
            self._extrapolate = extrapolate_velocity
            # its weights assume equal steps: an adaptive dt keeps the linear extrapolation
            self._warm_start_order = WARM_START_ORDER if scene.dt_control == "fixed" else 2
            self._viscous = ViscousOperator(self.topology, scene.eta_s, scene.zeta_s)
            self._gauge = None
            if scene.xi == 0:
                self._gauge = "planar" if mesh.is_periodic else "rigid"
            self._velocity_solver = VelocitySolver(self._viscous, rtol=scene.solve_rtol)
        self.last_solve_iterations = 0

        passive = (getattr(self.tension, "is_uniform", False) and (self.flow.is_zero or scene.xi == 0)
                   and len(self.terms.conservative) == len(self.terms) and not scene.wall_motion)
        self.monitor = BlowupMonitor(passive=passive) if detect_blowup else None
        self.dt_stability = None
        self.remesh_history = []         # RemeshReport of every pass
        self._remesher = None
        self._remesh_trigger = None
        self._pending_report = None
        self._dt_tracker = None
        semi = scene.stepper == "semi-implicit"
        if _restore is not None:
            self.dt_stability, self.dt = _restore["dt_stability"], _restore["dt"]
        elif check_stability or scene.dt is None or (scene.dt_control != "fixed" and not semi):
            self.dt_stability = self.stability_limit()
        if _restore is None and scene.dt is None:
            if not np.isfinite(self.dt_stability):
                raise ValueError("Scene.dt = None (automatic) is invalid for a scene whose forces do not depend "
                                 "on the shape: allowed is an explicit dt > 0")
            self.dt = (SEMI_IMPLICIT_DT_FACTOR if semi else 1.0) * scene.dt_safety * self.dt_stability
        elif _restore is None:                   # (restored: dt and its estimate are the checkpoint's)
            self.dt = float(scene.dt)
            # an adaptive explicit step is capped at dt_safety × the estimate: nothing to warn about
            if check_stability and not semi and scene.dt_control == "fixed" and self.dt > self.dt_stability:
                warnings.warn(
                    f"Scene.dt = {scene.dt:g} exceeds the explicit stability estimate "
                    f"{self.dt_stability:.4g} of this mesh; expect period-2 flicker and a blow-up "
                    f"(use dt <= {0.8 * self.dt_stability:.3g})", StabilityWarning, stacklevel=2)
        self.dt_regulator = None
        self._regulator_pending = 0.0           # time since the last regulator exchange (multirate)
        if self._regulator is not None:
            self.dt_regulator = self._regulator.stability_limit(self._x, self.mesh.faces, self._A)
            if _restore is None:
                if scene.dt is not None and self.dt > self.dt_regulator:
                    warnings.warn(f"Scene.dt = {scene.dt:g} exceeds the regulator's explicit diffusion limit "
                                  f"{self.dt_regulator:.4g}; the step is capped at dt_safety × that limit",
                                  StabilityWarning, stacklevel=2)
                self.dt = min(self.dt, scene.dt_safety * self.dt_regulator)
        self._stabilizer = self._make_stabilizer() if semi else None
        self._dt_max = self.dt if _restore is None else _restore["dt_max"]   # adaptive dt stays below the first step
        if _restore is None and scene.dt_control != "fixed" and not semi and np.isfinite(self.dt_stability):
            self.dt = min(self.dt, scene.dt_safety * self.dt_stability)
        self._w_prev = None                 # mesh velocity of the previous step (adaptive dt)
        self._dt_prev = None
        self._w_max = None
        self._t_stop = None
        self._dt_history = DtHistory(dt_history_limit)   # (time at the start of the step, dt)
        self._restored_l_d = None if _restore is None else _restore.get("l_d")
        if scene.remesh:
            self._setup_remesh()

    # -- construction helpers ------------------------------------------------------------------
    def _build_model(self, topology):
        """The force model of ``topology``: the fused core and the term list (at construction and
        after every remesh that changes the connectivity)."""
        s = self.scene
        self.force_model = ForceModel(topology, kappa=s.kappa, pi0=self.pi0, v_ref=self.v_ref,
                                      tension_on=self._tension_on)
        self.terms = self.terms.for_topology(topology)
        if getattr(self, "_remesher", None) is not None:
            self._remesher.terms = self.terms.conservative
        self._tg = None
        self._zeta = None

    def _allocate_buffers(self, mesh):
        """Per-vertex and per-face work arrays for ``mesh`` (again after a remesh)."""
        n, nf = mesh.n_vertices, mesh.n_faces
        self._A = np.empty(n)
        self._normals = np.empty((nf, 3))
        self._normals_prev = np.empty((nf, 3))
        self._gamma = np.zeros(n)
        self._forces = np.empty((n, 3))
        self._vertex_normals = np.empty((n, 3))
        self._mesh_velocity = np.empty((n, 3))
        self._dbl = np.empty(nf)                 # |N_T| of the current geometry (face_pass)
        self._vsum = np.empty((n, 3))            # Σ_{T∋i} N_T of the current geometry (ALE normals)
        self._zeta_scene = np.empty(n)           # ξA_i of the explicit velocity

    def _make_regulator(self, c, tension):
        from solver.physics.regulator import Regulator, smooth_noise
        s = self.scene
        if tension is not None:
            raise ValueError("Simulation(tension=...) is invalid with Scene.regulator = True: the regulator "
                             "sets the tension; allowed is tension=None")
        if c is None:
            c = 1.0 + smooth_noise(self._x, self._geom["centroid"], s.regulator_noise, s.regulator_seed)
        return Regulator(c, self._A, gamma0=s.gamma0, gain=s.regulator_gain, diffusion=s.regulator_diffusion,
                         turnover=s.regulator_turnover)

    def _make_stabilizer(self):
        from solver.stepping.semi_implicit import NormalStabilizer
        # the correction is itself O(dt): a 1e-8 residual leaves the migration speed unchanged to 7 digits
        return NormalStabilizer(self.topology, self.scene.kappa, self.force_model.tension_on,
                                rtol=max(self.scene.solve_rtol, 1e-8))

    def _make_flow(self, flow):
        s = self.scene
        if flow is not None:
            if hasattr(flow, "velocity") and hasattr(flow, "is_zero"):
                return flow
            return CallableFlow(flow)
        if s.flow == "uniform":
            return UniformFlow(s.flow_velocity)
        if s.flow == "shear":
            return ShearFlow(s.shear_rate)
        return NoFlow()

    def _geometry(self, x, A, normals, check_flips, dbl=None, vsum=None):
        """Vertex areas (into ``A``), area, volume, centroid, face normals, flip count; |N_T| and the
        vertex normal sums into ``dbl``/``vsum`` (default: the simulation's buffers)."""
        dbl = self._dbl if dbl is None else dbl
        vsum = self._vsum if vsum is None else vsum
        if self.mesh.is_periodic:
            p = self.mesh.corner_positions(x)
            n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
            dbl[:] = np.linalg.norm(n, axis=1)
            A[:] = 0.0
            np.add.at(A, self.mesh.faces.reshape(-1), np.repeat(dbl / 6.0, 3))
            normals[:] = n / dbl[:, None]
            flipped = int((np.einsum("ij,ij->i", normals, self._normals_prev) <= 0).sum()) if check_flips else 0
            return dict(area=float(dbl.sum() / 2), volume=float("nan"), centroid=x.mean(axis=0),
                        n_flipped=flipped, min_face_area=float(dbl.min() / 2))
        area, vol, cx, cy, cz, flipped, amin = geo.face_pass(x, self.mesh.faces, A, normals,
                                                            self._normals_prev, check_flips, dbl, vsum)
        return dict(area=area, volume=vol, centroid=np.array([cx, cy, cz]), n_flipped=flipped,
                    min_face_area=amin)

    # -- state access --------------------------------------------------------------------------
    @property
    def vertices(self) -> np.ndarray:
        """Current positions (N, 3), a read-only view."""
        v = self._x.view()
        v.flags.writeable = False
        return v

    @property
    def faces(self) -> np.ndarray:
        return self.mesh.faces

    @property
    def vertex_areas(self) -> np.ndarray:
        return self._A.copy()

    @property
    def centroid(self) -> np.ndarray:
        """Volume centroid (3,) of the current state (the area centroid for a periodic patch); cached."""
        return np.array(self._geom["centroid"], dtype=np.float64)

    @property
    def volume(self) -> float:
        """Enclosed volume of the current state (NaN for a periodic patch); cached."""
        return float(self._geom["volume"])

    @property
    def area(self) -> float:
        """Total membrane area of the current state; cached."""
        return float(self._geom["area"])

    @property
    def tension_values(self) -> np.ndarray:
        """Γ_i at the current geometry, (N,)."""
        self.tension.evaluate(self._x, self._geom["centroid"], self._gamma)
        return self._gamma.copy()

    @property
    def velocities(self) -> np.ndarray:
        """Membrane velocity v_i (N, 3) at the current positions."""
        return self._velocity().copy()

    @property
    def energies(self) -> Energies:
        """Energies of the current state [Γ₀ l²]: a mapping name → energy (``energies["bending"]``,
        one entry per term) with ``.total``; ``.osmotic``, ``.tension``, ``.bending`` and
        ``.total_mean_curvature`` as attributes."""
        self._velocity()
        return self._energies

    @property
    def regulator(self) -> np.ndarray | None:
        """Regulator concentration c_i (N,) of the current state (a copy); None without a regulator."""
        return None if self._regulator is None else self._regulator.c.copy()

    @property
    def regulator_amount(self) -> float:
        """Total regulator amount Σ_i c_i A_i = ∫ c dA [l²]."""
        if self._regulator is None:
            raise ValueError("regulator_amount is undefined with Scene.regulator = False")
        return float(self._regulator.n.sum())

    def set_regulator_source(self, source) -> None:
        """Set the source s(x, t) [1/τ] of the regulator: ``source(positions (N, 3), time) -> (N,)``
        per-area rates (a scalar is broadcast), or None for none.  Frozen over each step."""
        if self._regulator is None:
            raise ValueError("set_regulator_source needs Scene.regulator = True")
        if source is not None and not callable(source):
            raise ValueError(f"regulator source must be a callable (positions, time) -> (N,) or None, "
                             f"got {type(source).__name__}")
        self._regulator.source = source

    def set_added_tension(self, pattern) -> None:
        """Add a tension pattern δΓ(x) on top of the regulator's Γ₀ + Γ_a tanh(c − 1) (an external
        nudge, e.g. optogenetic): ``pattern`` is any object with ``evaluate(X, centroid, out)`` that
        writes δΓ_i (N,) [Γ₀] (re-evaluated at every force evaluation, like a tension field; an optional
        ``max_delta`` attribute bounds |δΓ| for the step-size tracker), or None for none.  Takes effect
        now; needs ``Scene.regulator`` (without one, :meth:`set_tension` sets the whole field)."""
        if self._regulator is None:
            raise ValueError("set_added_tension needs Scene.regulator = True (without a regulator use "
                             "set_tension, which sets the whole tension field)")
        if pattern is not None and not callable(getattr(pattern, "evaluate", None)):
            raise ValueError(f"added tension must have evaluate(X, centroid, out) or be None, got "
                             f"{type(pattern).__name__}")
        self._regulator.added = pattern
        self._v = None
        self._tg = self._zeta = None
        if self.monitor is not None:
            self.monitor.passive = False

    @property
    def added_tension(self):
        """The pattern set by :meth:`set_added_tension` (None if none or without a regulator)."""
        return None if self._regulator is None else self._regulator.added

    def set_tension(self, tension) -> None:
        """Replace the tension field (e.g. a controller's new pattern); takes effect now."""
        if self._regulator is not None:
            raise ValueError("set_tension is invalid with Scene.regulator = True: the regulator sets the tension")
        self.tension = tension
        self._v = None
        self._tg = self._zeta = None
        if self.monitor is not None:
            self.monitor.passive = False

    # -- the physics ---------------------------------------------------------------------------
    def _internal_forces(self, x, A, volume, centroid, out):
        """Forces of the current state ``x`` (``self._x``): the core, then every term."""
        fm = self.force_model
        if fm.tension_on:
            self.tension.evaluate(x, centroid, self._gamma)
        if not self.terms.terms:
            if x is self._x and not self.mesh.is_periodic:      # the current state: its face pass is cached
                return fm.evaluate(x, A, volume, self._gamma, out, normals=self._normals, dbl=self._dbl)
            return fm.evaluate(x, A, volume, self._gamma, out)
        tg = self._tg = self._term_geometry(x, A, self._normals, self._dbl, self._vsum, self._vertex_normals,
                                            volume, centroid)
        periodic = self.mesh.is_periodic
        en = fm.evaluate(x, A, volume, self._gamma, out, normals=None if periodic else self._normals,
                         dbl=None if periodic else self._dbl, area_weights=self.terms.area_weights(tg))
        self.terms.add_forces(tg, out, en)
        return en

    def _term_geometry(self, x, A, normals, dbl, vsum, vertex_normals, volume, centroid) -> TermGeometry:
        """The :class:`TermGeometry` of a pass whose face pass filled ``A``, ``normals``, ``dbl``
        and ``vsum``; the unit vertex normals go into ``vertex_normals`` when a term first reads them."""
        faces = self.mesh.faces

        def unit_vertex_normals():
            sums = vsum
            if self.mesh.is_periodic:
                sums = np.zeros_like(x)
                for c in range(3):
                    np.add.at(sums, faces[:, c], normals * dbl[:, None])
            normalise_sums(sums, vertex_normals)
            return vertex_normals

        return TermGeometry(x, A, unit_vertex_normals, normals, dbl, volume, centroid, faces, self.topology,
                            self.time, self._gamma if self.force_model.tension_on else None)

    def _velocity(self) -> np.ndarray:
        if self._v is not None:
            return self._v
        s, x, A = self.scene, self._x, self._A
        self._energies = self._internal_forces(x, A, self._geom["volume"], self._geom["centroid"], self._forces)
        if self._wall_motion and s.wall_friction:          # the contact friction is relative to a moving wall
            drag = self._wall_term().drag(self._tg, self._wall_velocities())
            if drag is not None:
                self._forces += drag
        ue = None if (self.flow.is_zero or s.xi == 0) else self.flow.velocity(x)
        zeta = self._zeta = self._friction_diagonal() if self.terms.with_friction else None
        if zeta is None:                                    # per-vertex friction diagonal ζ_i = ξA_i
            zeta = flow_weight = (s.xi * A if self._viscous is not None
                                  else np.multiply(A, s.xi, out=self._zeta_scene))
        else:
            flow_weight = s.xi * A                          # ζ_i = (ξ + Σ_t ξ_t,i) A_i; the flow drags by ξ
        if self._viscous is None:
            v = np.empty_like(self._forces)
            geo.friction_velocity(self._forces, zeta, v)        # v = F / ζ_i
            if ue is not None:
                if flow_weight is zeta:
                    v += ue
                else:                                           # v = (F + ξA_i u_e) / ζ_i
                    v += (flow_weight / zeta)[:, None] * ue
        else:
            rhs = self._forces.copy()
            if ue is not None:
                rhs += flow_weight[:, None] * ue
            self._viscous.assemble_from_vertices(x, self.mesh.face_shifts)
            # polynomial extrapolation in time of the last k velocities (solver.physics.dissipation.
            # extrapolate_velocity): the warm start misses v by O(dt^k) instead of O(dt)
            x0 = self._v_prev
            if self._v_prev2 is not None:
                x0 = self._extrapolate([self._v_prev, self._v_prev2, *self._v_older])
            result = self._velocity_solver.solve(rhs, zeta, x0, areas=A, gauge=self._gauge, positions=x)
            v = result.v
            self.last_solve_iterations = result.iterations
            if not result.converged:
                raise LinearSolveError(f"viscous velocity solve did not converge (relative residual "
                                       f"{result.rel_residual:.3g} after {result.iterations} iterations)",
                                       step=self.step_count, time=self.time, diagnostics=self._short_diag())
        if not np.isfinite(v).all():
            bad = int(np.flatnonzero(~np.isfinite(v).all(axis=1))[0])
            raise NonFiniteError(f"velocity of vertex {bad} is not finite (forces {self._forces[bad].tolist()}, "
                                 f"tension {float(self._gamma[bad]) if self.force_model.tension_on else None})",
                                 step=self.step_count, time=self.time, diagnostics=self._short_diag())
        self._v = v
        if self._pending_report is not None:
            self._complete_remesh_report()
        return v

    def _friction_diagonal(self):
        """ζ_i = (ξ + Σ_terms ξ_i) A_i (N,) of the current state, or None when no term adds friction."""
        if not self.terms.with_friction:
            return None
        extra = self.terms.friction(self._tg)               # checked: finite, >= 0 (names the term)
        return None if extra is None else (self.scene.xi + extra) * self._A

    def _short_diag(self) -> dict:
        g = self._geom
        return {"volume": g["volume"], "area": g["area"], "centroid": g["centroid"].tolist(),
                "min_face_area": g["min_face_area"], "time": self.time, "step": self.step_count}

    # -- stepping ------------------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        """Advance ``n`` steps of ``Scene.stepper`` (explicit Euler, or semi-implicit: the normal
        velocity corrected by :mod:`solver.stepping.semi_implicit`), each of size ``self.dt`` (chosen per step
        under ``Scene.dt_control``), remeshing when the trigger fires.  With walls moving in time
        (``Scene.wall_motion``) a failure while a wall moves is a :class:`solver.WallSqueezeError`
        (the failure it met is its ``__cause__`` and is named in its message)."""
        if not self._wall_motion:
            return self._steps(n)
        from solver.errors import SolverError, WallSqueezeError
        try:
            self._steps(n)
        except SolverError as e:
            if isinstance(e, WallSqueezeError) or not self._walls_moving():
                raise
            raise self._squeeze_error(f"the squeeze failed: {type(e).__name__}: {e}") from e

    def _steps(self, n: int) -> None:
        mon = self.monitor
        adaptive = self.scene.dt_control != "fixed"
        for _ in range(int(n)):
            v = self._velocity()
            if self._wall_motion:
                self._check_squeeze()
            if adaptive:
                self.dt = self._choose_dt(v)
            dt = self.dt
            if mon is not None:
                diag = self._short_diag            # called only if a check fails
                mon.check_velocity(v, self._v_prev, self.step_count, self.time, diag)
                mon.check_energy(self._energies.total, self.step_count, self.time, diag)
            v_step = v if self._stabilizer is None else self._semi_implicit_velocity(v, dt)
            x_old = self._x.copy()
            self._normals_prev, self._normals = self._normals, self._normals_prev
            w = self._step_mesh_velocity(v_step)
            disp = None
            if self.terms.with_step_limit:
                # every term's guarantee holds over the step: its displacement scaled, dt shortened
                # (relative to the walls moving over it)
                moving = bool(self._wall_motion)
                if moving:
                    dt = min(dt, self._wall_travel_limit())
                try:
                    for attempt in range(3):
                        if moving:
                            self._begin_wall_step(dt)
                        disp = dt * w
                        a = self.terms.step_fraction(self._state_term_geometry(), disp)
                        if a != 1.0:
                            dt *= a
                            disp = None
                        if a == 1.0 or self._stabilizer is None or attempt == 2:
                            break
                        # semi-implicit: the velocity of the shortened step (less damped), guarded again
                        v_step = self._semi_implicit_velocity(v, dt)
                        w = self._step_mesh_velocity(v_step)
                finally:
                    if moving:
                        self._wall_term().set_wall_step(None)
            self._x += dt * w if disp is None else disp       # the guarded displacement, when whole
            geom = self._geometry(self._x, self._A, self._normals, check_flips=mon is not None)
            regulator_advanced = False
            if self._regulator is not None:
                self._advance_regulator(x_old, None if w is v_step else v_step, w, dt)
                regulator_advanced = True
            if mon is not None:
                try:
                    ef = self.topology.edge_faces
                    c, e = geo.most_folded_edge(self._normals, ef)
                    mon.check_geometry(geom["n_flipped"], geom["min_face_area"],
                                       1e-8 * self._length_scale ** 2, geom["volume"], self._geom["volume"],
                                       not self.mesh.is_periodic, self.step_count, self.time, self._short_diag,
                                       fold=(c, int(ef[e, 0]), int(ef[e, 1])))
                except Exception:
                    if regulator_advanced:
                        self._regulator.restore(self._regulator_prev)
                        self._regulator_pending = self._regulator_pending_prev
                    self._x[:] = x_old            # keep the last valid state
                    self._normals_prev, self._normals = self._normals, self._normals_prev
                    self._geometry(self._x, self._A, self._normals, check_flips=False)
                    raise
            self._geom = geom
            if self._v_prev2 is not None and self._warm_start_order > 2:
                self._v_older = [self._v_prev2, *self._v_older][:self._warm_start_order - 2]
            self._v_prev2 = self._v_prev
            self._v_prev = v
            self._v = None
            self._tg = self._zeta = None
            self._dt_history.append(self.time, dt)
            if adaptive:
                self._w_prev = w.copy() if w is self._mesh_velocity else w
                self._dt_prev = dt
            self.time += dt
            self.step_count += 1
            if self._wall_motion:
                self._place_walls()
            if self._remesh_trigger is not None and self._remesh_trigger.advance(self._x, w, self._A, dt):
                self.remesh()

    def _step_mesh_velocity(self, v_step):
        """The vertices' velocity of a step whose membrane velocity is ``v_step`` (ALE or Lagrangian)."""
        if self.scene.mesh_motion == "ale":
            return ale_mesh_velocity(self._x, self.mesh.faces, v_step, self._A, self._vertex_normals,
                                     self._mesh_velocity, normal_sums=self._vsum)
        return v_step

    def _advance_regulator(self, x_old, v, w, dt):
        """The regulator's step (:meth:`Regulator.advance`; ``v``, ``w`` the material and mesh velocities
        under ALE, ``v`` None for Lagrangian vertices), which also checks that c stays finite and ≥ 0;
        on failure the old positions and field are put back and :class:`RegulatorError` is raised."""
        reg = self._regulator
        self._regulator_prev = reg.state()
        self._regulator_pending_prev = pending = self._regulator_pending
        pending += dt
        if pending + dt > self.scene.dt_safety * self.dt_regulator * (1.0 + 1e-12):
            # exchange, turnover and source over the time gathered since the last exchange
            bad = reg.advance(x_old, self.mesh.faces, v, w, pending, self._A, self.time + dt - pending)
            self._regulator_pending = 0.0
        else:
            bad = reg.refresh(self._A)
            self._regulator_pending = pending
        if bad >= 0:
            value = float(reg.c[bad])
            reg.restore(self._regulator_prev)
            self._regulator_pending = self._regulator_pending_prev
            self._x[:] = x_old
            self._normals_prev, self._normals = self._normals, self._normals_prev
            self._geometry(self._x, self._A, self._normals, check_flips=False)
            raise RegulatorError(f"regulator concentration of vertex {bad} became {value!r} (allowed: finite, "
                                 f">= 0); dt {dt:.4g} vs the diffusion limit {self.dt_regulator:.4g}",
                                 step=self.step_count, time=self.time, diagnostics=self._short_diag())

    def _semi_implicit_velocity(self, v, dt):
        """Step velocity of the linearly implicit scheme (:mod:`solver.stepping.semi_implicit`)."""
        s = self.scene
        n = self._vertex_normals
        normalise_sums(self._vsum, n)             # the current face pass's vertex normal sums
        zeta = self._state_friction()
        d = s.xi * self._A if zeta is None else zeta   # the friction diagonal ζ_i (ξA_i without terms)
        if self._viscous is not None:
            # normal-normal diagonal of ξM + K_v (assembled for this geometry by the velocity solve)
            d = d + np.einsum("ia,iab,ib->i", n, self._viscous.diagonal_blocks(), n)
        gamma_s = max(float(self._gamma.max()), 0.0) if self.force_model.tension_on else 0.0
        dbl = None if self.mesh.is_periodic else self._dbl      # |N_T| of this geometry (its face pass)
        if self._wall_motion:
            # walls moving during the step: the implicit contact force is taken at their new place,
            # (d + dt k) a = d a_e + dt Σ_k k_k (V_k · n): a_e shifted by dt Σ_k k_k V_k·n / d
            src = self._wall_term().approach_stiffness(self._state_term_geometry(), self._wall_velocities(), n)
            if src is not None:
                v = v + n * (dt * src / d)[:, None]
        k = self.terms.stiffness(self._state_term_geometry()) if self.terms.with_stiffness else None
        if k is None:
            return self._stabilizer.correct(self._x, self.mesh.faces, self._A, v, d, gamma_s, dt, normals=n, dbl=dbl)
        return self._stabilizer.correct(self._x, self.mesh.faces, self._A, v, d, gamma_s, dt, normals=n, dbl=dbl,
                                        extra_stiffness=k)

    def _choose_dt(self, v) -> float:
        """Next step size under ``Scene.dt_control`` (docs/theory/numerics.md §3.3).

        displacement: dt ≤ dt_displacement · l̄ / max|w|, with w the previous step's mesh velocity
        (the current explicit velocity on the first step) and the speeds of walls moving now.  error: also the embedded Euler/Heun
        estimate — the local error of a step h is (h²/2)|ẅ| ≈ (h²/2) max|w_n − w_{n−1}| / dt_{n−1} —
        kept ≤ dt_tolerance · l̄ with a 0.9 safety factor and growth ≤ 2× per step.  Never above the
        first step, and (explicit stepper) never above dt_safety × the stability estimate.
        """
        s = self.scene
        ell = self._length_scale
        cap = self._dt_max
        if s.stepper == "explicit" and self.dt_stability is not None and math.isfinite(self.dt_stability):
            cap = min(cap, s.dt_safety * self.dt_stability)
        if s.stepper == "explicit" and self.terms.with_stiffness:
            rate = self._stiffness_rate()                # the terms' stiffness at this state
            if rate > 0:
                cap = min(cap, s.dt_safety * 2.0 / rate)
        if self.dt_regulator is not None:
            cap = min(cap, s.dt_safety * self.dt_regulator)
        w = self._w_prev if self._w_prev is not None else v
        wmax = math.sqrt(largest_norm2(w))   # np.sqrt(np.einsum("ij,ij->i", w, w).max()), bitwise
        if self._wall_motion:                 # a moving wall's own displacement counts like a vertex's
            wmax = max(wmax, max(float(np.linalg.norm(m.velocity(self.time))) for m in self._wall_motion))
        dt = cap if wmax == 0 else min(cap, s.dt_displacement * ell / wmax)
        if s.dt_control == "error" and self._dt_prev is not None:
            dw = self._current_step_velocity(v) - self._w_prev
            acc = float(np.sqrt(np.einsum("ij,ij->i", dw, dw).max())) / self._dt_prev
            if acc > 0:
                dt = min(dt, 0.9 * np.sqrt(2.0 * s.dt_tolerance * ell / acc), 2.0 * self._dt_prev)
        if self._t_stop is not None:
            left = self._t_stop - self.time
            if left > 0:
                dt = min(dt, left)
        return float(dt)

    def _current_step_velocity(self, v):
        """Mesh velocity a step from the current state would use at the previous dt (error control)."""
        vs = v if self._stabilizer is None else self._semi_implicit_velocity(v, self._dt_prev)
        if self.scene.mesh_motion == "ale":
            return ale_mesh_velocity(self._x, self.mesh.faces, vs, self._A, self._vertex_normals,
                                     np.empty_like(vs), normal_sums=self._vsum)
        return vs

    @property
    def dt_history(self) -> np.ndarray:
        """(k, 2) array of (time at the start of the step [τ], dt [τ]) of the latest
        k ≤ ``dt_history_limit`` steps (every step with ``dt_history_limit=None``)."""
        return self._dt_history.array()

    @property
    def dt_summary(self) -> dict:
        """``count``, ``min``, ``max``, ``mean`` [τ] of every step size taken, and ``kept``."""
        return self._dt_history.summary()

    def run(self, t_end: float | None = None, *, steps: int | None = None,
            observer: Callable[["Simulation"], None] | None = None, every: int = 1,
            progress: bool = False) -> None:
        """Step until ``time >= t_end`` (or for ``steps`` steps), calling ``observer(sim)`` every
        ``every`` steps (and once at the start).  ``progress`` shows a tqdm bar.

        With a fixed ``dt`` (``dt_control="fixed"``) the run takes whole steps of ``dt``:
        ``ceil((t_end - time) / dt)`` of them, so it stops at the first step time at or past ``t_end``,
        less than one ``dt`` beyond it (``t_end = 5`` with dt = 0.0343 stops at 5.0206); every step
        keeps the same ``dt``, which keeps runs and resumed runs bitwise reproducible.  With an adaptive
        ``dt`` (``dt_control="displacement"`` or ``"error"``) the last step is shortened and the run
        lands on ``t_end`` exactly.  ``sim.time`` tells where it stopped."""
        if (t_end is None) == (steps is None):
            raise ValueError("give exactly one of t_end or steps")
        if steps is None and (self.scene.dt_control != "fixed"
                              or (self._remesh_trigger is not None and self.scene.dt is None)):
            return self._run_until(t_end, observer, every, progress)
        if steps is None:
            steps = int(np.ceil((t_end - self.time) / self.dt - 1e-9))
        steps = max(int(steps), 0)
        bar = None
        if progress:
            from tqdm import tqdm
            bar = tqdm(total=steps, unit="step", desc=self.scene.name)
        if observer is not None:
            observer(self)
        done = 0
        while done < steps:
            chunk = min(every if observer is not None else steps - done, steps - done)
            self.step(chunk)
            done += chunk
            if observer is not None:
                observer(self)
            if bar is not None:
                bar.update(chunk)
        if bar is not None:
            bar.close()

    def _run_until(self, t_end, observer, every, progress):
        """:meth:`run` to a time when dt changes during the run (remeshing with automatic dt)."""
        bar = None
        if progress:
            from tqdm import tqdm
            bar = tqdm(total=float(t_end - self.time), unit="τ", desc=self.scene.name)
        if observer is not None:
            observer(self)
        adaptive = self.scene.dt_control != "fixed"
        if adaptive:
            self._t_stop = float(t_end)          # the controller shortens the last step to land on t_end
        try:
            while self.time < t_end - 1e-9 * self.dt:
                left = int(np.ceil((t_end - self.time) / self.dt - 1e-9))
                chunk = max(1, min(every, left) if observer is not None else (1 if adaptive else left))
                t0 = self.time
                self.step(chunk)
                if observer is not None:
                    observer(self)
                if bar is not None:
                    bar.update(self.time - t0)
        finally:
            self._t_stop = None
            if bar is not None:
                bar.close()

    # -- remeshing -------------------------------------------------------------------------------
    def _setup_remesh(self):
        from solver.remesh.remesher import Remesher, RemeshParams, RemeshTrigger, StepSizeTracker
        s = self.scene
        if self.mesh.is_periodic:
            raise ValueError("remeshing is implemented for closed (sphere-like) meshes only")
        self.l_d = float(s.l_d) if s.l_d is not None else (self._restored_l_d or self._length_scale)
        self._remesher = Remesher(RemeshParams.from_scene(s, self.l_d), kappa=s.kappa, pi0=self.pi0,
                                  v_ref=self.v_ref, terms=self.terms.conservative)
        if s.remesh:                     # a manual remesh() of a scene without remeshing adds no trigger
            self._remesh_trigger = RemeshTrigger(s.remesh_every, s.remesh_displacement, self.l_d)
        if s.dt is None:
            gmax = self.tension.max_tension() if hasattr(self.tension, "max_tension") else s.gamma0 + s.gamma1
            self._dt_tracker = StepSizeTracker(s.xi, gmax if self.force_model.tension_on else 0.0, s.kappa)
            self._dt_tracker.calibrate(self.dt_stability, self._stiffness())

    def _stiffness(self) -> float:
        from solver.remesh.remesher import stiffness_bound
        t = self.topology
        return float(stiffness_bound(self._x, t.edges, t.edge_opposite, self._A))

    def _remesh_gamma(self, vertex_col):
        """gamma_fn for the remesher: Γ_i (and ∂Γ_i/∂x_i) at a state (X, faces, fields)."""
        if not self.force_model.tension_on:
            return None
        tension = self.tension

        def gamma_fn(X, faces, fields, c):
            if vertex_col is not None and self._regulator is not None:
                g = self._regulator.tension_of(fields[:, vertex_col])
                self._regulator.add_pattern(X, c, g)
                return g, None
            if vertex_col is not None:
                return np.ascontiguousarray(fields[:, vertex_col]), None
            out = np.empty(X.shape[0])
            if isinstance(tension, UniformTension):
                out[:] = tension.gamma0
                return out, None
            tension.evaluate(X, c, out)
            dgamma = None
            if isinstance(tension, PolarizedTension) and tension.gamma1 != 0:
                # Γ = Γ₀ − Γ₁ p̂·r̂: ∂Γ_i/∂x_i = −Γ₁ (p̂ − (p̂·r̂) r̂) / |r|  (centroid held fixed)
                r = X - c
                rn = np.sqrt(np.einsum("ij,ij->i", r, r))
                rh = r / rn[:, None]
                p = tension.direction
                dgamma = -tension.gamma1 * (p[None, :] - (rh @ p)[:, None] * rh) / rn[:, None]
            return out, dgamma
        return gamma_fn

    def remesh(self):
        """Run one remesh pass now (whether or not ``Scene.remesh`` is set) and return its
        :class:`~solver.remesh.remesher.RemeshReport`; the values after the pass (``after``, ``gaps``) are
        filled in by the next force evaluation, or on reading :attr:`last_remesh`."""
        from solver.physics.tension import VertexTension
        if self._remesher is None:
            self._setup_remesh()
        cols, vcol, k = [], None, 0
        if self._v_prev is not None:
            cols.append(self._v_prev)
            k = 3
        if isinstance(self.tension, VertexTension):
            cols.append(self.tension.values[:, None])
            vcol = k
        elif self._regulator is not None:
            cols.append(self._regulator.c[:, None])
            vcol = k
        fields = np.hstack(cols) if cols else None
        self._remesher.time = self.time
        res = self._remesher.run(self._x, self.faces, self.topology, self._remesh_gamma(vcol), fields,
                                 measure=False)
        self._install_remeshed(res, vcol)
        self.remesh_history.append(res.report)
        self._pending_report = res.report
        if self._remesh_trigger is not None:
            self._remesh_trigger.reset()
        return res.report

    @property
    def last_remesh(self):
        """The :class:`~solver.remesh.remesher.RemeshReport` of the latest pass (None before any)."""
        if self._pending_report is not None:
            self._velocity()
        return self.remesh_history[-1] if self.remesh_history else None

    def _complete_remesh_report(self):
        rep, self._pending_report = self._pending_report, None
        en = self._energies
        mt = en.total_mean_curvature
        if not np.isfinite(mt):
            mt = self.force_model.total_mean_curvature(self._x)
        vol, c = self._geom["volume"], self._geom["centroid"]
        o = np.asarray(rep.origin)
        rep.complete([vol, self._geom["area"], mt, en.total, *(vol * (c - o))])

    def _install_remeshed(self, res, vertex_col):
        from solver.physics.tension import VertexTension
        s = self.scene
        fields = res.fields
        if res.report.topology_changed:
            mesh = Mesh(res.vertices.copy(), res.faces)
            mesh.__dict__["topology"] = res.topology          # the cached_property, already built
            self.mesh = mesh
            self.topology = res.topology
            self._x = res.vertices
            self._allocate_buffers(mesh)
            self._build_model(self.topology)
            if self._viscous is not None:
                from solver.physics.dissipation import VelocitySolver, ViscousOperator
                self._viscous = ViscousOperator(self.topology, s.eta_s, s.zeta_s)
                self._velocity_solver = VelocitySolver(self._viscous, rtol=s.solve_rtol)
            if self._stabilizer is not None:
                self._stabilizer = self._make_stabilizer()
        else:
            self._x[:] = res.vertices
        if self._v_prev is not None:
            self._v_prev = np.ascontiguousarray(fields[:, :3])
        self._v_prev2 = None
        self._v_older = []
        self._w_prev = None                       # the error controller restarts on the new mesh
        self._geom = self._geometry(self._x, self._A, self._normals, check_flips=False)
        if self._regulator is not None:
            self._remap_regulator(fields[:, vertex_col])
        elif vertex_col is not None:
            self.tension = VertexTension(fields[:, vertex_col].copy())
        self._v = None
        self._tg = self._zeta = None
        self._length_scale = res.report.quality["edge_length_mean"]
        if self.monitor is not None:
            self.monitor.reset()
        if self._dt_tracker is not None and res.report.topology_changed:
            self._refresh_dt()

    def _remap_regulator(self, c):
        """The regulator on the remeshed vertices: c as interpolated by the remesh operations, then
        one factor on every amount so that Σ n_i equals the total before the pass (to round-off)."""
        reg = self._regulator
        total = reg.n.sum()
        n = c * self._A
        got = n.sum()
        if got > 0:
            n *= total / got
        reg.set_amounts(n, self._A)
        self.dt_regulator = reg.stability_limit(self._x, self.mesh.faces, self._A)
        self.dt = min(self.dt, self.scene.dt_safety * self.dt_regulator)

    def _refresh_dt(self):
        tr = self._dt_tracker
        omega = self._stiffness()
        if tr.needs_full(omega):
            self.dt_stability = self.stability_limit()
            tr.calibrate(self.dt_stability, omega)
        else:
            self.dt_stability = tr.estimate(omega)
            rate = self._stiffness_rate()            # the terms' normal stiffness on the new mesh
            if rate > 0:
                self.dt_stability = min(self.dt_stability, 2.0 / rate)
        factor = SEMI_IMPLICIT_DT_FACTOR if self._stabilizer is not None else 1.0
        self.dt = factor * self.scene.dt_safety * self.dt_stability
        if self.dt_regulator is not None:
            self.dt = min(self.dt, self.scene.dt_safety * self.dt_regulator)
        self._dt_max = self.dt

    # -- state ---------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """Everything the future of the run depends on, as ``{"meta": {...}, "arrays": {...}}`` (copies).

        ``meta`` is plain JSON: the scene (``Scene.to_dict``), the tension state, time, step count,
        dt and its estimate and cap, V_ref, Π₀, the controllers' memories and the user terms'
        configs; ``arrays`` are float64/int64 numpy arrays: positions, faces and their edge tables,
        the velocity history of the warm starts, the semi-implicit stabilizer's iterates and
        lagged-factor reference, the regulator's amounts, the remesher's half-edge structure and
        the dt history.  :meth:`from_state_dict` rebuilds the run (continuing it is bitwise
        identical) and :mod:`solver.checkpoint` writes it to disk with a checked header.  Raises
        ``ValueError`` (:class:`solver.checkpoint.CheckpointError` for a tension field of one's own)
        naming what cannot be captured, such as a user term without :meth:`~solver.Term.config`.
        """
        from solver.checkpoint import (HALFEDGE_ARRAYS, STABILIZER_REFERENCE_ARRAYS, TOPOLOGY_ARRAYS,
                                       _tension_state)
        hist = self._dt_history
        arrays = {"vertices": np.asarray(self._x, dtype=np.float64),
                  "faces": np.asarray(self.mesh.faces, dtype=np.int64),
                  "dt_history": hist.array()}
        for k in TOPOLOGY_ARRAYS:
            arrays["topo_" + k] = np.asarray(getattr(self.topology, k), dtype=np.int64)
        stab, reg = self._stabilizer, self._regulator
        optional = {"v_prev": self._v_prev, "v_prev2": self._v_prev2, "w_prev": self._w_prev,
                    "stab_x": None if stab is None else stab._x,
                    "stab_x_prev": None if stab is None else stab._x_prev,
                    "regulator_amount": None if reg is None else reg.n}
        for j, v in enumerate(self._v_older):                   # v_prev3, v_prev4, ... (warm start)
            optional[f"v_prev{j + 3}"] = v
        ref = None if stab is None else stab.reference
        if ref is not None:
            for k in STABILIZER_REFERENCE_ARRAYS:
                optional["stab_ref_" + k] = ref[k]
        for k, v in optional.items():
            if v is not None:
                arrays[k] = np.asarray(v, dtype=np.float64)
        rem = self._reusable_halfedge()
        if rem is not None:
            for k in HALFEDGE_ARRAYS:
                arrays["he_" + k] = np.asarray(getattr(rem._he, k))
        mon = self.monitor
        v_ref = float(self.v_ref)
        meta = {
            "scene": self.scene.to_dict(),
            "tension": None if reg is not None else _tension_state(self.tension, arrays),
            "time": self.time, "step_count": self.step_count, "dt": self.dt, "dt_stability": self.dt_stability,
            "dt_max": self._dt_max, "dt_prev": self._dt_prev, "length_scale": self._length_scale,
            "v_ref": v_ref if np.isfinite(v_ref) else None, "pi0": self.pi0,
            "dt_regulator": self.dt_regulator, "regulator_pending": self._regulator_pending,
            "tension_on": bool(self.force_model.tension_on),
            "monitor": None if mon is None else {"passive": mon.passive, "flicker_run": mon._flicker_run,
                                                 "last_energy": mon._last_energy},
            "remesh_trigger": None if self._remesh_trigger is None else
            {"steps": self._remesh_trigger.steps, "displacement": self._remesh_trigger.displacement},
            "dt_tracker": None if self._dt_tracker is None else
            {k: getattr(self._dt_tracker, k) for k in ("omega0", "c", "age", "full_estimates")},
            "l_d": getattr(self, "l_d", None),
            "remesh_passes": len(self.remesh_history),
            "halfedge": None if rem is None else {"dirty": bool(rem._he.dirty), "stamp": int(rem._stamp),
                                                  "passes": int(rem.passes)},
            "topology_saved": True,
            "stabilizer_reference": None if ref is None else {
                "gamma": ref["gamma"], "dt": ref["dt"], "first_iterations": stab.first_iterations,
                "excess_iterations": stab.excess_iterations},
            "dt_summary": hist.state(),
        }
        configs = self.terms.user_configs()
        if configs:
            meta["terms"] = configs
        return {"meta": meta, "arrays": {k: np.array(a) for k, a in arrays.items()}}

    @classmethod
    def from_state_dict(cls, state: dict, *, detect_blowup: bool = True) -> "Simulation":
        """The run :meth:`state_dict` captured (its scene, mesh, tension, terms and state); continuing
        it is bitwise identical.  The state is trusted as given (a file goes through
        :func:`solver.checkpoint.read`, which checks it, in :meth:`from_checkpoint`)."""
        meta, arrays = state["meta"], state["arrays"]
        sim = cls(**checkpoint.constructor_arguments(meta, arrays, "state_dict"), detect_blowup=detect_blowup)
        checkpoint.restore_state(sim, meta, arrays, "state_dict")
        return sim

    def _reusable_halfedge(self):
        """The remesher if its half-edge structure would be reused by the next pass, else None."""
        rem = self._remesher
        if rem is None or rem._he is None or rem._faces is not self.mesh.faces:
            return None
        return rem

    def load_state_dict(self, state: dict) -> None:
        """Put a :meth:`state_dict` back: time, step history, warm starts, controller memories,
        stabilizer, regulator amounts and the remesher's half-edge structure.  ``self`` must have
        been built with the same scene, mesh, tension and terms
        (:func:`solver.checkpoint.constructor_arguments` gives the arguments; :meth:`from_state_dict`
        does both); the arrays are taken as valid.  Positions, faces, V_ref, Π₀, dt and its
        estimate are construction-time values and are not set here."""
        from solver.checkpoint import OLDER_VELOCITIES_MAX, STABILIZER_REFERENCE_ARRAYS, _saved_halfedge
        meta, arrays = state["meta"], state["arrays"]

        def optional(key):
            return np.array(arrays[key]) if key in arrays else None

        if self._regulator is not None:
            self._regulator.set_amounts(np.array(arrays["regulator_amount"]), self._A)
            self.dt_regulator = meta["dt_regulator"]
            self._regulator_pending = meta["regulator_pending"]
        self.time, self.step_count = meta["time"], meta["step_count"]
        if self._wall_motion:                    # the walls where they stood at the saved time
            self._place_walls()
            self._check_wall_placement(self._wall_term(), f"walls at t = {self.time:.6g}: walls")
        self._dt_prev = meta["dt_prev"]
        self._v_prev = optional("v_prev")
        self._v_prev2 = optional("v_prev2")
        older = []
        for j in range(3, 3 + OLDER_VELOCITIES_MAX):
            v = optional(f"v_prev{j}")
            if v is None:
                break
            older.append(v)
        self._v_older = older[:max(self._warm_start_order - 2, 0)]
        self._w_prev = optional("w_prev")
        if self._stabilizer is not None:
            if "stab_x" in arrays:
                self._stabilizer._x[:] = arrays["stab_x"]
            self._stabilizer._x_prev = optional("stab_x_prev")
            ref = meta.get("stabilizer_reference")
            # rebuilt from what the saving run built it from: the same factor, the same iterates
            if ref is None:
                self._stabilizer.set_reference(None)
            else:
                self._stabilizer.set_reference(
                    dict(gamma=ref["gamma"], dt=ref["dt"],
                         **{k: np.array(arrays["stab_ref_" + k]) for k in STABILIZER_REFERENCE_ARRAYS}),
                    first_iterations=ref["first_iterations"], excess_iterations=ref["excess_iterations"])
        summ = meta.get("dt_summary")
        if summ is None:                    # checkpoint version 1: every step's dt was saved
            h = DtHistory(None)
            for t, dt in np.asarray(arrays["dt_history"]).tolist():
                h.append(t, dt)
        else:
            h = DtHistory.from_state(summ, arrays["dt_history"])
        self._dt_history = h
        mon = meta["monitor"]
        if self.monitor is not None and mon is not None:
            self.monitor.passive = mon["passive"]
            self.monitor._flicker_run = mon["flicker_run"]
            self.monitor._last_energy = mon["last_energy"]
        if meta["remesh_trigger"] is not None and self._remesh_trigger is not None:
            self._remesh_trigger.steps = meta["remesh_trigger"]["steps"]
            self._remesh_trigger.displacement = meta["remesh_trigger"]["displacement"]
        if meta["dt_tracker"] is not None and self._dt_tracker is not None:
            for k, v in meta["dt_tracker"].items():
                setattr(self._dt_tracker, k, v)
        if meta.get("halfedge") is not None:
            he = _saved_halfedge(meta, arrays, self.mesh.faces, self.mesh.n_vertices)
            if self._remesher is None:
                self._setup_remesh()
            rem = self._remesher
            rem._he, rem._faces = he, self.mesh.faces
            rem._stamp, rem.passes = meta["halfedge"]["stamp"], meta["halfedge"]["passes"]
        self._v = None
        self._tg = self._zeta = None

    # -- checkpoints -----------------------------------------------------------------------------
    def save_checkpoint(self, path, *, rng=None) -> str:
        """Save this run to ``path`` (.npz, no pickle); see :mod:`solver.checkpoint`."""
        return checkpoint.save(self, path, rng=rng)

    @classmethod
    def from_checkpoint(cls, path, *, detect_blowup: bool = True, return_rng: bool = False):
        """The run saved by :meth:`save_checkpoint`; continuing it is bitwise identical.

        With ``return_rng`` also the saved numpy ``Generator`` (None if none was saved), as
        ``(sim, rng)``.  Raises :class:`solver.checkpoint.CheckpointError` for an unreadable file.
        """
        meta, arrays = checkpoint.read(path)
        sim = cls(**checkpoint.constructor_arguments(meta, arrays, path), detect_blowup=detect_blowup)
        checkpoint.restore_state(sim, meta, arrays, path)
        return (sim, checkpoint.saved_rng(meta)) if return_rng else sim

    # -- analysis ------------------------------------------------------------------------------
    def _evaluate_at(self, x):
        """(forces, energies) at positions ``x`` with the current Γ frozen: the core and every
        conservative term (a given force such as the body force is left out)."""
        x = np.ascontiguousarray(x, dtype=np.float64)
        if x.shape != self._x.shape:
            raise ValueError(f"positions of shape {x.shape} are invalid: allowed is {self._x.shape} (the mesh's)")
        A = np.empty(x.shape[0])
        nrm = np.empty_like(self._normals)
        dbl, vsum = np.empty(nrm.shape[0]), np.empty_like(x)
        g = self._geometry(x, A, nrm, check_flips=False, dbl=dbl, vsum=vsum)
        out = np.empty_like(x)
        fm = self.force_model
        if fm.tension_on:
            self.tension.evaluate(self._x, self._geom["centroid"], self._gamma)
        terms = self.terms.conservative
        if not terms:
            return out, fm.evaluate(x, A, g["volume"], self._gamma, out)
        tg = self._term_geometry(x, A, nrm, dbl, vsum, np.empty_like(x), g["volume"], g["centroid"])
        en = fm.evaluate(x, A, g["volume"], self._gamma, out, area_weights=self.terms.area_weights(tg, terms))
        self.terms.add_forces(tg, out, en, terms)
        return out, en

    def force_at(self, x: np.ndarray) -> np.ndarray:
        """Forces −∂U/∂x (N, 3) [Γ₀ l] at positions ``x`` with the current Γ frozen: the core and every
        conservative term (a given force such as the A1 body force is left out)."""
        return self._evaluate_at(x)[0]

    def energy_at(self, x: np.ndarray) -> Energies:
        """Energies [Γ₀ l²] at positions ``x`` with the current Γ frozen, as :attr:`energies`
        (the terms of :meth:`force_at`: ``force_at(x) = −∂ energy_at(x).total / ∂x``)."""
        return self._evaluate_at(x)[1]

    def _mobility_solve(self, rhs, inner):
        s = self.scene
        zeta = self._state_friction()
        if self._viscous is None:
            if zeta is None:
                z = rhs / (s.xi * self._A[:, None])
                return z, float(s.xi * np.einsum("i,ij,ij->", self._A, inner, inner))
            return rhs / zeta[:, None], float(np.einsum("i,ij,ij->", zeta, inner, inner))
        self._viscous.assemble_from_vertices(self._x, self.mesh.face_shifts)
        if zeta is None:
            z = self._velocity_solver.solve(rhs, s.xi * self._A, None, areas=self._A, gauge=self._gauge,
                                            positions=self._x).v
            a_inner = s.xi * np.einsum("i,ij,ij->", self._A, inner, inner) + 2.0 * self._viscous.dissipation(inner)
        else:
            z = self._velocity_solver.solve(rhs, zeta, None, areas=self._A, gauge=self._gauge, positions=self._x).v
            a_inner = np.einsum("i,ij,ij->", zeta, inner, inner) + 2.0 * self._viscous.dissipation(inner)
        return z, float(a_inner)

    def _state_term_geometry(self):
        """The :class:`TermGeometry` of the current state (built from its face pass if no force pass
        has run on it yet); None without terms."""
        if not self.terms:
            return None
        if self._tg is None:
            g = self._geom
            if self.force_model.tension_on:
                self.tension.evaluate(self._x, g["centroid"], self._gamma)
            self._tg = self._term_geometry(self._x, self._A, self._normals, self._dbl, self._vsum,
                                           self._vertex_normals, g["volume"], g["centroid"])
        return self._tg

    def _state_friction(self):
        """ζ_i of the current state (None: ξA_i, no term adds friction)."""
        if not self.terms.with_friction:
            return None
        if self._zeta is None:
            self._state_term_geometry()
            self._zeta = self._friction_diagonal()
        return self._zeta

    def _stiffness_rate(self) -> float:
        """max_i k_i / ζ_i [1/τ] of the terms' normal stiffness at the current state (0 without)."""
        if not self.terms.with_stiffness:
            return 0.0
        k = self.terms.stiffness(self._state_term_geometry())
        if k is None:
            return 0.0
        zeta = self._state_friction()
        zeta = self.scene.xi * self._A if zeta is None else zeta
        return float(largest_ratio(np.asarray(k, dtype=np.float64), np.asarray(zeta, dtype=np.float64)))

    def stability_limit(self, iterations: int = 40) -> float:
        """Explicit-Euler stability estimate 2/λ_max(A⁻¹H) of the current mesh [τ], and at most
        2 ζ_i / k_i for the terms' normal stiffness k_i (:meth:`solver.Term.normal_stiffness`)."""
        est = explicit_stability_limit(self.force_at, self._mobility_solve, self._x.copy(),
                                       self._length_scale, iterations=iterations)
        rate = self._stiffness_rate()
        return min(est, 2.0 / rate) if rate > 0 else est

    # -- walls ---------------------------------------------------------------------------------
    def _wall_term(self):
        from solver.physics.walls import WallTerm
        for t in self.terms:
            if isinstance(t, WallTerm) and t.name == "contact":
                return t
        return None

    def _check_wall_placement(self, term, where):
        k, i, d = term.min_distance(self._x)
        if not d > 0:
            raise ValueError(f"{where}[{k}] = {term.walls[k]!r} is invalid: vertex {i} of the cell lies "
                             f"{'on' if d == 0 else 'inside'} it (signed distance {d:.4g}); allowed is a wall "
                             f"that leaves every vertex on its free side (d > 0)")

    def set_walls(self, walls) -> None:
        """Replace the scene's walls between steps (moving plates, a compression assay): a sequence of
        solver.Plane / Cylinder / Sphere / Box / Grid with the scene's contact law (wall_range,
        wall_adhesion, wall_friction).  Refuses (``ValueError`` naming the wall and the vertex) a
        placement that leaves a vertex on or inside a wall; ``sim.scene.walls`` follows.  Refused
        (``ValueError``) for a scene whose walls move in time (``Scene.wall_motion``)."""
        from solver.physics.walls import WallTerm
        from solver.walls.shapes import WALL_CLASSES
        if self._wall_motion:
            raise ValueError("set_walls is invalid for a scene with Scene.wall_motion (its walls move on their "
                             "schedule): allowed is a scene without wall_motion, or the motion in the scene")
        if isinstance(walls, (dict, *WALL_CLASSES)):
            walls = (walls,)
        scene = self.scene.replace(walls=tuple(walls))          # validates every wall
        old = self._wall_term()
        new = WallTerm.from_scene(scene) if scene.walls else None
        if new is not None:
            self._check_wall_placement(new, "set_walls: walls")
        kept = [t for t in self.terms if t is not old]
        self.terms = TermList(kept + ([new] if new is not None else []), self.terms.user)
        if getattr(self, "_remesher", None) is not None:
            self._remesher.terms = self.terms.conservative
        self.scene = scene
        self._v = None
        self._tg = self._zeta = None
        if self.monitor is not None:
            self.monitor.reset()                 # moved walls do work on the cell: not a blow-up

    def wall_forces(self) -> np.ndarray:
        """(n_walls, 3) force [Γ₀ l] the cell exerts on each wall at the current state."""
        t = self._wall_term()
        if t is None:
            return np.zeros((0, 3))
        return t.wall_forces(self._x, self._A)

    def contact_area(self) -> np.ndarray:
        """(n_walls,) membrane area [l²] within the contact range δ of each wall."""
        t = self._wall_term()
        if t is None:
            return np.zeros(0)
        return t.contact_area(self._x, self._A)

    def wall_crossings(self) -> int:
        """Vertices on or inside a wall, plus faces pierced by a convex obstacle, plus edges with free
        corners that dip into a Grid or Pore wall (0 in a valid state; solver/walls/checks.py)."""
        from solver.walls.checks import crossings
        return crossings(self.walls, self._x, self.mesh.faces)

    @property
    def walls(self) -> tuple:
        """The walls where they stand now: ``Scene.walls`` moved by ``Scene.wall_motion`` to the current
        time (``Scene.walls`` itself without motion)."""
        t = self._wall_term()
        return () if t is None else t.walls

    def _place_walls(self) -> None:
        """Put the walls where their motion has them at the current time."""
        self._wall_term().place(self.scene.walls_at(self.time))
        self._tg = self._zeta = None
        self._v = None

    def _wall_velocities(self) -> np.ndarray:
        """(n_walls, 3) velocity of each wall now [l/τ] (0 for a wall at rest)."""
        V = np.zeros((len(self.scene.walls), 3))
        for m in self._wall_motion:
            V[m.wall] = m.velocity(self.time)
        return V

    def _wall_travel_limit(self) -> float:
        """The longest step [τ] over which no moving wall travels more than WALL_TRAVEL_FRACTION of the
        cell's extent along its velocity (a squeeze compresses the cell by at most that per step)."""
        from solver.walls.motion import WALL_TRAVEL_FRACTION
        limit = np.inf
        for m in self._wall_motion:
            V = np.asarray(m.velocity(self.time))
            speed = float(np.linalg.norm(V))
            if speed > 0:
                proj = self._x @ (V / speed)
                limit = min(limit, WALL_TRAVEL_FRACTION * float(proj.max() - proj.min()) / speed)
        return limit

    def _begin_wall_step(self, dt) -> None:
        """Tell the contact term how the walls move over [time, time + dt] (its step guard takes the
        displacement relative to them)."""
        steps = [None] * len(self.scene.walls)
        for m in self._wall_motion:
            disp, linear, speed = m.step(self.time, self.time + dt)
            if speed > 0 or np.any(disp):
                steps[m.wall] = (disp, linear, dt * speed)
        self._wall_term().set_wall_step(steps)

    def _walls_moving(self) -> bool:
        return any(np.any(m.velocity(self.time)) for m in self._wall_motion)

    def _check_squeeze(self) -> None:
        """Raise :class:`WallSqueezeError` when, while a wall moves, a vertex has come within
        SQUEEZE_FRACTION·δ of a wall, or two opposed plates within 2 x₀ δ of each other: the membrane
        cannot get out of the moving walls' way."""
        from solver.walls.law import WELL_POSITION
        from solver.walls.motion import SQUEEZE_FRACTION, opposed_plane_gap
        if not self._walls_moving():
            return
        term = self._wall_term()
        k, i, d = term.nearest(self._state_term_geometry())
        floor = SQUEEZE_FRACTION * self.scene.wall_range
        gap = opposed_plane_gap(term.walls)
        thinnest = 2.0 * WELL_POSITION * self.scene.wall_range
        if d < floor:
            raise self._squeeze_error(f"vertex {i} is {d:.3g} l from wall {k} ({type(term.walls[k]).__name__}), "
                                      f"below {SQUEEZE_FRACTION:g} × wall_range = {floor:.3g} l", k, i, d, gap)
        fk, ft, fgap = self._ball_face_gap()
        if fgap < floor:
            raise self._squeeze_error(f"face {ft} is {fgap:.3g} l from the ball obstacle wall {fk}, below "
                                      f"{SQUEEZE_FRACTION:g} × wall_range = {floor:.3g} l (the contact acts on "
                                      f"vertices: the ball would pass through the membrane between them)",
                                      k, i, d, gap)
        if gap is not None and gap < thinnest:
            raise self._squeeze_error(f"the gap between opposed plates is {gap:.4g} l, below the two barriers' "
                                      f"range 2 x₀ δ = {thinnest:.3g} l (the membrane's two layers cannot both stay "
                                      f"off both plates)", k, i, d, gap)

    def _ball_face_gap(self):
        """(wall, face, gap) of the face nearest a moving ball obstacle (gap ∞ without one)."""
        from solver.walls.checks import sphere_face_gaps
        from solver.walls.shapes import SPHERE
        best = (None, None, np.inf)
        walls = self._wall_term().walls
        for m in self._wall_motion:
            w = walls[m.wall]
            if w.kind == SPHERE and w.convex_obstacle and np.any(m.velocity(self.time)):
                g = np.empty(self.mesh.n_faces)
                sphere_face_gaps(self._x, self.mesh.faces, np.array(w.center), w.radius, g)
                t = int(np.argmin(g))
                if g[t] < best[2]:
                    best = (m.wall, t, float(g[t]))
        return best

    def _squeeze_error(self, what, k=None, i=None, d=None, gap=None):
        """The :class:`WallSqueezeError` of the current state: ``what`` happened, with the moving walls,
        the nearest vertex and the smallest gaps."""
        from solver.errors import WallSqueezeError
        from solver.walls.motion import opposed_plane_gap
        term = self._wall_term()
        if k is None:
            k, i, d = term.min_distance(self._x)
            gap = opposed_plane_gap(term.walls)
        V = self._wall_velocities()
        moving = [j for j in range(len(V)) if np.any(V[j])]
        return WallSqueezeError(
            f"impossible squeeze: {what}; while wall(s) {moving} move (velocity {[V[j].tolist() for j in moving]} "
            f"l/τ); nearest: vertex {i}, {d:.3g} l from wall {k} ({type(term.walls[k]).__name__})"
            + ("" if gap is None else f"; smallest gap between opposed plates {gap:.4g} l")
            + ". The membrane cannot get out of the moving walls' way (a gap the cell cannot fit in, plates that "
              "meet, or a wall driven through the cell); the run stops at the last valid state, no vertex crossed",
            step=self.step_count, time=self.time, diagnostics=self._short_diag(), wall=k, vertex=i, gap=d,
            wall_gap=gap)

    def diagnostics(self) -> dict:
        """Scalars describing the current state (see :func:`solver.diagnostics.compute`)."""
        from solver.diagnostics import compute
        return compute(self)
