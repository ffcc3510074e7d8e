"""Scenes: the frozen, validated parameter set of a simulation, and its presets.

A :class:`Scene` states which terms a run uses; everything a term does not need is never
computed (no bending kernel when ``kappa == 0``, a diagonal velocity solve when there is no
membrane viscosity, no osmotic pass when ``osmotic`` is False, no flow evaluation in a
quiescent environment).

Units (docs/theory/model.md §1.5, §5): length l (cell radius R = 10 l), tension Γ₀ = 1, time
τ = 2ξl²/Γ₀ (= η_s/Γ₀, the paper's μl/Γ₀ with η_s = μl), energy Γ₀ l².

==========  =======  =================================================================
field       default  meaning
==========  =======  =================================================================
geometry    sphere   ``"sphere"`` (closed icosphere) or ``"periodic_patch"`` (flat, A1)
radius      10       sphere radius R [l]
level       3        icosphere subdivision level (N = 10·4^level + 2; 3 → 642, 4 → 2562)
box         (12.2, 21.1)  periodic patch periods (Lx, Ly) [l]
patch_nx    12       vertices per row of the periodic patch (rows = 2·patch_nx)
gamma0      1        uniform surface tension Γ₀ [Γ₀]
gamma1      0        polarization amplitude Γ₁: Γ = Γ₀ − Γ₁ p̂·r̂ (front faces p̂)
polarity    (1,0,0)  direction of migration p̂ (normalised)
kappa       1        bending rigidity κ [Γ₀ l²]; U_b = 2κ Σ M_i²/A_i; 0 turns the term off
osmotic     True     osmotic volume term U_V = −Π₀ V_ref ln(V/V_ref)
pi0         None     Π₀ [Γ₀/l]; None → virial value 2Γ₀A/(3V_ref) of the initial mesh
v_ref       None     V_ref [l³]; None → initial volume
xi          0.5      friction per area ξ [Γ₀ τ / l²]
eta_s       0        membrane shear viscosity η_s [Γ₀ τ]; 0 with zeta_s 0 → no viscosity
zeta_s      0        membrane dilatational viscosity ζ_s [Γ₀ τ]
flow        none     external flow: ``none``, ``uniform`` (flow_velocity), ``shear`` (u = (q z, 0, 0))
shear_rate  0        q [1/τ]
body_force  0        counter-flowing slab force density f [Γ₀/l] (A1 case only)
dt          None     time step [τ]; None → dt_safety × the explicit stability estimate of the mesh
                     (semi-implicit: 10 × that); with dt_control ≠ fixed: the first and the largest step
dt_safety   0.5      fraction of the stability estimate used when dt is None
stepper     explicit  ``explicit`` (Euler, the paper's scheme) or ``semi-implicit`` (linearly implicit
                     normal-mode stabilizer, stable far above the explicit limit; solver/stepping/semi_implicit.py)
dt_control  fixed    ``fixed``; ``displacement``: dt ≤ dt_displacement · l̄ / max|w| each step;
                     ``error``: also the embedded Euler/Heun local error ≤ dt_tolerance · l̄ per step
                     (explicit: never above dt_safety × the stability estimate); history in sim.dt_history
dt_displacement 0.05 largest vertex displacement per step, in mean edge lengths (dt_control ≠ fixed)
dt_tolerance 1e-4    local position error per step, in mean edge lengths (dt_control = error)
solve_rtol  1e-10    relative residual of the viscous velocity solve
duration    10       default simulated time of ``cellenv run`` [τ]
mesh_motion lagrangian  ``lagrangian``: vertices move with the membrane (x += dt·v, the paper's scheme);
                     ``ale``: normal velocity plus the tangential part of the cell's rigid translation
                     (same shape dynamics, no front-to-rear vertex drift; see solver/stepping/mesh_motion.py)
remesh      False    dynamic remeshing (solver/remesh/remesher.py; sphere only); False costs nothing
l_d         None     target edge length l_d [l]; None → mean edge length of the initial mesh
remesh_lambda 0.01   λ: tangential relaxation fraction λ_r per pass, and (unless
                     remesh_lambda_acc is set) the flip acceptance threshold λ_acc
remesh_lambda_acc None  λ_acc in (0, 1]; None → remesh_lambda
remesh_correction True  gap correction: exact volume after collapses, relaxation projected
                     against ∇V, ∇A, ∇M_t, ∇U, first-order removal of the operations' gaps
remesh_every 0       remesh every k steps; 0 → when the accumulated non-rigid vertex
                     displacement reaches remesh_displacement · l_d
remesh_displacement 0.1  trigger fraction of l_d (used when remesh_every = 0)
remesh_min_angle 20  quality floor [deg]: faces with a smaller angle are fixed regardless of λ
regulator   False    membrane-bound regulator c (solver/physics/regulator.py, sphere only): tension
                     Γ = Γ₀ + Γ_a tanh(c − 1), c carried by the flow; False runs none of its code
regulator_diffusion 1  D [l²/τ]
regulator_turnover 0   k [1/τ]: relaxation of c towards 1
regulator_gain 0     Γ_a [Γ₀]: dΓ/dc at c = 1; |Γ_a| < Γ₀ keeps Γ > 0
regulator_noise 0.01  RMS of the seeded smooth (l = 1, 2) random initial perturbation of c = 1
regulator_seed 0     seed of that perturbation
walls       ()       rigid walls (solver.Plane, Cylinder, Sphere, Box, Grid, or their config dicts;
                     docs/theory/confinement.md): a contact term U_c = Σ_k Σ_i A_i φ(d_ik)
wall_range  1        δ [l]: range of the contact law and of the contact friction
wall_adhesion 0      W [Γ₀]: adhesion energy per area (the well depth; 0: non-adhesive)
wall_friction 0      ξ_w [Γ₀ τ / l²]: friction per area added within the contact range
wall_motion ()       walls that move in time (solver.WallMotion or its config dict, at most one per wall):
                     Scene.walls[k] translated by a piecewise-linear offset o(t) (solver/walls/motion.py);
                     Scene.walls is the placement at o = 0, sim.walls the placement now
==========  =======  =================================================================
"""
from __future__ import annotations

import dataclasses
import json
import math
import numbers

import numpy as np
from dataclasses import dataclass, field, fields

from solver.walls.shapes import WALL_CLASSES, wall_from_config


def regulator_ill_posedness(gain: float, xi: float, diffusion: float, eta_s: float, zeta_s: float) -> str | None:
    """Why the regulator model with these parameters is ill posed, or None when it is well posed.

    With friction only (``eta_s == zeta_s == 0``, ``xi > 0``) the short wavelengths of c grow at
    σ_l ≈ l(l+1)(Γ_a/ξ − D)/R², so the model is well posed only for Γ_a ≤ ξD; membrane viscosity bounds
    the short-wavelength mobility and removes the limit."""
    if eta_s > 0 or zeta_s > 0 or xi <= 0 or not gain > xi * diffusion:
        return None
    return (f"regulator_gain Γ_a = {gain:g} exceeds xi × regulator_diffusion = {xi:g} × {diffusion:g} = "
            f"{xi * diffusion:g} with friction only (eta_s = zeta_s = 0): the short wavelengths of the "
            f"regulator are anti-diffusive (growth ≈ l(l+1)(Γ_a/ξ − D)/R²), so the model is ill posed and "
            f"the result depends on the mesh (docs/theory/regulator.md §2). Well posed: Γ_a ≤ ξD, or "
            f"membrane viscosity eta_s > 0 or zeta_s > 0")


def _caller_stacklevel() -> int:
    """The stacklevel of the first frame outside the solver package and the dataclass machinery (the
    generated ``__init__``, ``dataclasses.replace``): the user's line."""
    import os
    import sys
    package = os.path.dirname(os.path.abspath(__file__))          # solver/
    frame, level = sys._getframe(1), 1
    while frame is not None and (os.path.abspath(frame.f_code.co_filename).startswith(package + os.sep)
                                 or os.path.basename(frame.f_code.co_filename) == "dataclasses.py"
                                 or (frame.f_code.co_filename == "<string>" and frame.f_code.co_name == "__init__")):
        frame, level = frame.f_back, level + 1
    return level

GEOMETRIES = ("sphere", "periodic_patch")
FLOWS = ("none", "uniform", "shear")
MESH_MOTIONS = ("lagrangian", "ale")
STEPPERS = ("explicit", "semi-implicit")
DT_CONTROLS = ("fixed", "displacement", "error")


def _finite(name, value, lo=None, hi=None, lo_open=False, hi_open=False, allow_none=False):
    if value is None and allow_none:
        return
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if ok and lo is not None:
        ok = value > lo if lo_open else value >= lo
    if ok and hi is not None:
        ok = value < hi if hi_open else value <= hi
    if not ok:
        lo_s = "" if lo is None else f"{'>' if lo_open else '>='} {lo:g}"
        hi_s = "" if hi is None else f"{'<' if hi_open else '<='} {hi:g}"
        allowed = " and ".join(s for s in (lo_s, hi_s) if s) or "any finite value"
        extra = " or None" if allow_none else ""
        raise ValueError(f"Scene.{name} = {value!r} is invalid: allowed is a finite number {allowed}{extra}")


def _vector3(name, value, nonzero=False):
    try:
        vals = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"Scene.{name} = {value!r} is invalid: allowed is a sequence of 3 finite numbers")
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise ValueError(f"Scene.{name} = {value!r} is invalid: allowed is a sequence of 3 finite numbers")
    if nonzero and not any(vals):
        raise ValueError(f"Scene.{name} = {value!r} is invalid: allowed is a non-zero 3-vector")
    return vals


@dataclass(frozen=True)
class Scene:
    """Frozen parameter set of a simulation (see the module docstring for units and defaults).

    Construction validates every field and raises ``ValueError`` naming the field, the value
    and the allowed range.  Derive variants with :meth:`replace` (``scene.replace(gamma1=0.3)``).
    """

    name: str = "custom"
    geometry: str = "sphere"
    radius: float = 10.0
    level: int = 3
    box: tuple = (12.2, 21.1)
    patch_nx: int = 12
    gamma0: float = 1.0
    gamma1: float = 0.0
    polarity: tuple = (1.0, 0.0, 0.0)
    kappa: float = 1.0
    osmotic: bool = True
    pi0: float | None = None
    v_ref: float | None = None
    xi: float = 0.5
    eta_s: float = 0.0
    zeta_s: float = 0.0
    flow: str = "none"
    flow_velocity: tuple = (0.0, 0.0, 0.0)
    shear_rate: float = 0.0
    body_force: float = 0.0
    dt: float | None = None
    dt_safety: float = 0.5
    stepper: str = "explicit"
    dt_control: str = "fixed"
    dt_displacement: float = 0.05
    dt_tolerance: float = 1e-4
    solve_rtol: float = 1e-10
    duration: float = 10.0
    mesh_motion: str = "lagrangian"
    remesh: bool = False
    l_d: float | None = None
    remesh_lambda: float = 0.01
    remesh_lambda_acc: float | None = None
    remesh_correction: bool = True
    remesh_every: int = 0
    remesh_displacement: float = 0.1
    remesh_min_angle: float = 20.0
    regulator: bool = False
    regulator_diffusion: float = 1.0
    regulator_turnover: float = 0.0
    regulator_gain: float = 0.0
    regulator_noise: float = 0.01
    regulator_seed: int = 0
    walls: tuple[object, ...] = ()       # solver.Plane, Cylinder, Sphere, Box, Grid (solver/walls/shapes.py)
    wall_range: float = 1.0
    wall_adhesion: float = 0.0
    wall_friction: float = 0.0
    wall_motion: tuple[object, ...] = ()  # solver.WallMotion (solver/walls/motion.py)
    description: str = field(default="", compare=False)

    def __post_init__(self):
        # numpy scalars (np.float32(10.0), np.int64(3)) are stored as the Python numbers they equal
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("walls", "wall_motion") or isinstance(v, (bool, int, float, str, tuple)) or v is None \
                    or isinstance(v, np.bool_):
                continue
            if isinstance(v, numbers.Integral):
                object.__setattr__(self, f.name, int(v))
            elif isinstance(v, numbers.Real):
                object.__setattr__(self, f.name, float(v))
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"Scene.name = {self.name!r} is invalid: allowed is a non-empty string")
        if self.geometry not in GEOMETRIES:
            raise ValueError(f"Scene.geometry = {self.geometry!r} is invalid: allowed is one of {GEOMETRIES}")
        _finite("radius", self.radius, 0, lo_open=True)
        if not isinstance(self.level, int) or isinstance(self.level, bool) or not 0 <= self.level <= 6:
            raise ValueError(f"Scene.level = {self.level!r} is invalid: allowed is an integer in [0, 6]")
        try:
            box = tuple(float(b) for b in self.box)
        except (TypeError, ValueError):
            box = ()
        if len(box) != 2 or not all(math.isfinite(b) and b > 0 for b in box):
            raise ValueError(f"Scene.box = {self.box!r} is invalid: allowed is two finite lengths > 0")
        object.__setattr__(self, "box", box)
        if not isinstance(self.patch_nx, int) or isinstance(self.patch_nx, bool) or self.patch_nx < 3:
            raise ValueError(f"Scene.patch_nx = {self.patch_nx!r} is invalid: allowed is an integer >= 3")
        _finite("gamma0", self.gamma0, 0)
        _finite("gamma1", self.gamma1, 0)
        object.__setattr__(self, "polarity", _vector3("polarity", self.polarity, nonzero=True))
        _finite("kappa", self.kappa, 0)
        if not isinstance(self.osmotic, bool):
            raise ValueError(f"Scene.osmotic = {self.osmotic!r} is invalid: allowed is True or False")
        _finite("pi0", self.pi0, 0, lo_open=True, allow_none=True)
        _finite("v_ref", self.v_ref, 0, lo_open=True, allow_none=True)
        _finite("xi", self.xi, 0)
        _finite("eta_s", self.eta_s, 0)
        _finite("zeta_s", self.zeta_s, 0)
        if self.flow not in FLOWS:
            raise ValueError(f"Scene.flow = {self.flow!r} is invalid: allowed is one of {FLOWS}")
        object.__setattr__(self, "flow_velocity", _vector3("flow_velocity", self.flow_velocity))
        _finite("shear_rate", self.shear_rate)
        _finite("body_force", self.body_force)
        _finite("dt", self.dt, 0, lo_open=True, allow_none=True)
        _finite("dt_safety", self.dt_safety, 0, 1, lo_open=True)
        if self.stepper not in STEPPERS:
            raise ValueError(f"Scene.stepper = {self.stepper!r} is invalid: allowed is one of {STEPPERS}")
        if self.dt_control not in DT_CONTROLS:
            raise ValueError(f"Scene.dt_control = {self.dt_control!r} is invalid: allowed is one of {DT_CONTROLS}")
        _finite("dt_displacement", self.dt_displacement, 0, 1, lo_open=True)
        _finite("dt_tolerance", self.dt_tolerance, 0, 1, lo_open=True)
        _finite("solve_rtol", self.solve_rtol, 0, 1e-3, lo_open=True)
        _finite("duration", self.duration, 0, lo_open=True)
        if self.mesh_motion not in MESH_MOTIONS:
            raise ValueError(f"Scene.mesh_motion = {self.mesh_motion!r} is invalid: allowed is one of {MESH_MOTIONS}")
        for name in ("remesh", "remesh_correction"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"Scene.{name} = {getattr(self, name)!r} is invalid: allowed is True or False")
        _finite("l_d", self.l_d, 0, lo_open=True, allow_none=True)
        _finite("remesh_lambda", self.remesh_lambda, 0, 1, lo_open=True)
        _finite("remesh_lambda_acc", self.remesh_lambda_acc, 0, 1, lo_open=True, allow_none=True)
        if (not isinstance(self.remesh_every, int) or isinstance(self.remesh_every, bool)
                or self.remesh_every < 0):
            raise ValueError(f"Scene.remesh_every = {self.remesh_every!r} is invalid: allowed is an integer >= 0 "
                             f"(0: displacement trigger)")
        _finite("remesh_displacement", self.remesh_displacement, 0, 1, lo_open=True)
        _finite("remesh_min_angle", self.remesh_min_angle, 0, 40)
        self._check_regulator()
        self._check_walls()
        self._check_combinations()

    def _check_walls(self):
        walls = self.walls
        if isinstance(walls, (dict, *WALL_CLASSES)):
            walls = (walls,)
        if isinstance(walls, (str, bytes)) or not hasattr(walls, "__iter__"):
            raise ValueError(f"Scene.walls = {self.walls!r} is invalid: allowed is a sequence of solver.Plane, "
                             f"Cylinder, Sphere, Box or Grid")
        object.__setattr__(self, "walls", tuple(wall_from_config(w, f"Scene.walls[{k}]")
                                                for k, w in enumerate(walls)))
        _finite("wall_range", self.wall_range, 0, lo_open=True)
        _finite("wall_adhesion", self.wall_adhesion, 0)
        _finite("wall_friction", self.wall_friction, 0)
        self._check_wall_motion()
        if self.walls and self.geometry != "sphere":
            raise ValueError(f"Scene.walls is invalid for geometry {self.geometry!r}: allowed is geometry "
                             f"'sphere' (walls confine a closed cell)")

    def _check_wall_motion(self):
        from solver.walls.motion import WallMotion, motion_from_config
        motion = self.wall_motion
        if isinstance(motion, (dict, WallMotion)):
            motion = (motion,)
        if isinstance(motion, (str, bytes)) or not hasattr(motion, "__iter__"):
            raise ValueError(f"Scene.wall_motion = {self.wall_motion!r} is invalid: allowed is a sequence of "
                             f"solver.WallMotion")
        motion = tuple(motion_from_config(m, f"Scene.wall_motion[{j}]") for j, m in enumerate(motion))
        seen = set()
        for j, m in enumerate(motion):
            if m.wall >= len(self.walls):
                raise ValueError(f"Scene.wall_motion[{j}].wall = {m.wall} is invalid: allowed is an index into "
                                 f"Scene.walls (0 to {len(self.walls) - 1})" if self.walls else
                                 f"Scene.wall_motion[{j}] is invalid: Scene.walls is empty (allowed: no motion)")
            if m.wall in seen:
                raise ValueError(f"Scene.wall_motion[{j}].wall = {m.wall} is invalid: wall {m.wall} already has a "
                                 f"motion (allowed: at most one WallMotion per wall)")
            seen.add(m.wall)
        object.__setattr__(self, "wall_motion", motion)

    def walls_at(self, time: float) -> tuple:
        """The placement of the walls at ``time`` [τ]: each wall translated by its motion's offset."""
        if not self.wall_motion:
            return self.walls
        from solver.walls.motion import translated
        walls = list(self.walls)
        for m in self.wall_motion:
            walls[m.wall] = translated(walls[m.wall], m.offset(time))
        return tuple(walls)

    def _check_regulator(self):
        if not isinstance(self.regulator, bool):
            raise ValueError(f"Scene.regulator = {self.regulator!r} is invalid: allowed is True or False")
        _finite("regulator_diffusion", self.regulator_diffusion, 0)
        _finite("regulator_turnover", self.regulator_turnover, 0)
        _finite("regulator_noise", self.regulator_noise, 0, 1)
        if (not isinstance(self.regulator_seed, int) or isinstance(self.regulator_seed, bool)
                or self.regulator_seed < 0):
            raise ValueError(f"Scene.regulator_seed = {self.regulator_seed!r} is invalid: allowed is an integer >= 0")
        _finite("regulator_gain", self.regulator_gain)
        if not self.regulator:
            return
        if self.geometry != "sphere":
            raise ValueError(f"Scene.regulator = True is invalid for geometry {self.geometry!r}: allowed is "
                             f"geometry 'sphere'")
        if abs(self.regulator_gain) >= self.gamma0:
            raise ValueError(f"Scene.regulator_gain = {self.regulator_gain!r} is invalid: allowed is |Γ_a| < "
                             f"gamma0 ({self.gamma0:g}), which keeps Γ = Γ₀ + Γ_a tanh(c − 1) > 0")
        if self.gamma1 != 0:
            raise ValueError(f"Scene.gamma1 = {self.gamma1!r} is invalid with regulator = True: allowed is 0 "
                             f"(the regulator sets the tension pattern)")
        why = regulator_ill_posedness(self.regulator_gain, self.xi, self.regulator_diffusion, self.eta_s,
                                      self.zeta_s)
        if why is not None:                             # friction only and Γ_a > ξD
            import warnings
            from solver.errors import IllPosedWarning
            warnings.warn(f"Scene: {why}", IllPosedWarning, stacklevel=_caller_stacklevel())

    def _check_combinations(self):
        if self.xi == 0 and not self.has_viscosity:
            raise ValueError("Scene.xi = 0 is invalid without membrane viscosity: the velocity is then "
                             "undetermined. Allowed: xi > 0, or eta_s > 0 (and zeta_s > 0 on a sphere)")
        if self.xi == 0 and self.geometry == "sphere" and (self.eta_s == 0 or self.zeta_s == 0):
            which = "eta_s" if self.eta_s == 0 else "zeta_s"
            raise ValueError(f"Scene.{which} = 0 is invalid with xi = 0 on a sphere: the viscous operator then has "
                             f"zero modes beyond rigid motions. Allowed: eta_s > 0 and zeta_s > 0, or xi > 0")
        if self.xi == 0 and self.eta_s == 0:
            raise ValueError("Scene.eta_s = 0 is invalid with xi = 0: allowed is eta_s > 0")
        if self.geometry == "periodic_patch":
            for name in ("gamma0", "gamma1", "kappa"):
                if getattr(self, name) != 0:
                    raise ValueError(f"Scene.{name} = {getattr(self, name)!r} is invalid for geometry "
                                     f"'periodic_patch': allowed is 0 (a flat patch has only viscosity and body force)")
            if self.mesh_motion != "lagrangian":
                raise ValueError(f"Scene.mesh_motion = {self.mesh_motion!r} is invalid for geometry 'periodic_patch': "
                                 f"allowed is 'lagrangian'")
            if self.osmotic:
                raise ValueError("Scene.osmotic = True is invalid for geometry 'periodic_patch': allowed is False")
            if self.flow != "none" and self.xi == 0:
                raise ValueError(f"Scene.flow = {self.flow!r} has no effect with xi = 0: allowed is 'none'")
        if self.stepper == "semi-implicit" and self.geometry != "sphere":
            raise ValueError(f"Scene.stepper = 'semi-implicit' is invalid for geometry {self.geometry!r}: allowed "
                             f"is geometry 'sphere' (the flat patch has no tension or bending to stabilize)")
        if self.remesh and self.geometry != "sphere":
            raise ValueError(f"Scene.remesh = True is invalid for geometry {self.geometry!r}: allowed is "
                             f"geometry 'sphere' (closed meshes only)")
        if self.l_d is not None and self.l_d > self.radius:
            raise ValueError(f"Scene.l_d = {self.l_d!r} is invalid: allowed is a length <= radius ({self.radius:g})")
        if self.geometry != "periodic_patch" and self.body_force != 0:
            raise ValueError(f"Scene.body_force = {self.body_force!r} is invalid for geometry 'sphere': "
                             f"allowed is 0 (the counter-flowing slab force is the periodic-patch A1 case)")

    # -- what the scene uses ------------------------------------------------------------------
    @property
    def has_viscosity(self) -> bool:
        return self.eta_s > 0 or self.zeta_s > 0

    @property
    def has_tension(self) -> bool:
        return self.gamma0 != 0 or self.gamma1 != 0

    @property
    def has_bending(self) -> bool:
        return self.kappa > 0

    @property
    def has_flow(self) -> bool:
        if self.flow == "uniform":
            return any(self.flow_velocity)
        return self.flow == "shear" and self.shear_rate != 0

    @property
    def terms(self) -> tuple[str, ...]:
        """Names of the terms this scene computes, in evaluation order."""
        out = []
        if self.osmotic:
            out.append("osmotic")
        if self.has_tension:
            out.append("polarized_tension" if self.gamma1 else "tension")
        if self.has_bending:
            out.append("bending")
        if self.body_force:
            out.append("body_force")
        if self.xi > 0:
            out.append("friction" + ("+flow" if self.has_flow else ""))
        if self.has_viscosity:
            out.append("viscosity")
        if self.mesh_motion == "ale":
            out.append("ale_mesh_motion")
        if self.stepper == "semi-implicit":
            out.append("semi_implicit")
        if self.dt_control != "fixed":
            out.append(f"adaptive_dt_{self.dt_control}")
        if self.remesh:
            out.append("remesh")
        if self.regulator:
            out.append("regulator")
        if self.walls:
            out.append("walls" + ("+friction" if self.wall_friction else ""))
        if self.wall_motion:
            out.append("wall_motion")
        return tuple(out)

    def replace(self, **changes) -> "Scene":
        """A validated copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    def with_overrides(self, assignments: list[str] | dict) -> "Scene":
        """Apply ``NAME=VALUE`` strings (as from ``--set``), parsing values by field type."""
        if isinstance(assignments, dict):
            return self.replace(**assignments)
        known = {f.name: f for f in fields(self)}
        changes = {}
        for item in assignments:
            if "=" not in item:
                raise ValueError(f"--set {item!r} is invalid: allowed form is NAME=VALUE")
            key, raw = (s.strip() for s in item.split("=", 1))
            if key not in known:
                raise ValueError(f"--set {key}: unknown scene field; allowed are {', '.join(sorted(known))}")
            changes[key] = _parse_value(key, raw, getattr(self, key))
        return self.replace(**changes)

    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["walls"] = [w.config() for w in self.walls]
        d["wall_motion"] = [m.config() for m in self.wall_motion]
        return d


def _parse_value(key, raw, current):
    low = raw.lower()
    if key == "wall_motion":
        try:
            value = json.loads(raw)
        except ValueError:
            raise ValueError(f"--set wall_motion={raw}: allowed is a JSON list of motion configs, e.g. "
                             f'[{{"wall": 0, "times": [0, 10], "offsets": [[0, 0, 0], [0, 0, 2]]}}]') from None
        return tuple(value) if isinstance(value, list) else value
    if key == "walls":
        try:
            value = json.loads(raw)
        except ValueError:
            raise ValueError(f"--set walls={raw}: allowed is a JSON list of wall configs, e.g. "
                             f'[{{"type": "plane", "point": [0, 0, -10.5], "normal": [0, 0, 1]}}]') from None
        return tuple(value) if isinstance(value, list) else value
    if isinstance(current, bool):
        if low in ("true", "1", "yes", "on"):
            return True
        if low in ("false", "0", "no", "off"):
            return False
        raise ValueError(f"--set {key}={raw}: allowed values are true or false")
    if low == "none":
        return None
    if isinstance(current, tuple):
        try:
            return tuple(float(v) for v in raw.strip("()[]").split(","))
        except ValueError:
            raise ValueError(f"--set {key}={raw}: allowed is a comma-separated list of numbers")
    if isinstance(current, int) and not isinstance(current, bool):
        try:
            return int(raw)
        except ValueError:
            raise ValueError(f"--set {key}={raw}: allowed is an integer")
    if isinstance(current, str):
        return raw
    try:
        return float(raw)
    except ValueError:
        raise ValueError(f"--set {key}={raw}: allowed is a number")


# ----------------------------------------------------------------------------------------------
# Presets
# ----------------------------------------------------------------------------------------------

def _presets() -> dict[str, Scene]:
    return {
        "migration": Scene(
            name="migration", radius=10.0, level=3, gamma0=1.0, gamma1=0.4, kappa=1.0, xi=0.5,
            mesh_motion="ale", duration=250.0,
            description="Spherical cell (R = 10) migrating under polarized tension Γ = Γ₀ − Γ₁ p̂·r̂; "
                        "closed form V = 2Γ₁R/(ξR² + 6ζ_s) along p̂ (docs/theory/model.md §4b). ALE mesh motion; 250 τ ≈ 2 diameters."),
        "poiseuille": Scene(
            name="poiseuille", geometry="periodic_patch", box=(12.2, 21.1), patch_nx=12, gamma0=0.0,
            kappa=0.0, osmotic=False, xi=0.0, eta_s=1.0, zeta_s=1.0, body_force=0.01, dt=0.01,
            description="The paper's A1 planar flow: flat periodic membrane, ξ = 0, counter-flowing slab "
                        "force f; v_max = f L_y²/(32 η_s) (docs/theory/model.md §4a)."),
        "shear": Scene(
            name="shear", radius=10.0, level=3, gamma0=1.0, kappa=1.0, xi=0.5, flow="shear", shear_rate=0.0017,
            description="The paper's A2 cell in simple shear u_e = (q z, 0, 0) with q small enough that the "
                        "cell keeps its shape; angular velocity (0, q/2, 0) (docs/theory/model.md §4c)."),
        "self-polarization": Scene(
            name="self-polarization", radius=10.0, level=3, gamma0=1.0, kappa=1.0, xi=0.5, mesh_motion="ale",
            regulator=True, regulator_diffusion=2.0, regulator_turnover=0.02, regulator_gain=0.8,
            regulator_noise=0.05, duration=400.0,
            description="A cell that polarizes by itself: a membrane-bound regulator c raises the tension "
                        "(Γ = Γ₀ + Γ_a tanh(c − 1)) and is carried by the flow it drives; Γ_a = 0.8 is 1.6× the "
                        "threshold Γ_a* = (2D/R² + k)ξR²/6 = 0.5 (docs/theory/regulator.md §2). From 5 % "
                        "noise it polarizes in ~150 τ and migrates at a steady ≈ 0.18 l/τ."),
        "adhesion": Scene(
            name="adhesion", radius=10.0, level=3, gamma0=1.0, kappa=0.1, xi=0.5, dt_control="displacement",
            walls=(_plane_below(10.0, 1.0),), wall_range=1.0, wall_adhesion=0.4, remesh=True, remesh_lambda=0.3,
            duration=300.0,
            description="A cell spreading on an adhesive plane (W = 0.4 Γ₀, range δ = 1): Young–Dupré "
                        "cos θ = W/Γ − 1 gives the contact angle θ = 126.9° (docs/theory/confinement.md §5). "
                        "Lagrangian vertices with remeshing (new vertices kept off the wall). From the sphere "
                        "the apparent angle falls towards the mesh's equilibrium, a few degrees above θ at "
                        "level 3 (docs/theory/confinement.md §5.2, §6 (b))."),
        "channel": Scene(
            name="channel", radius=10.0, level=3, gamma0=1.0, gamma1=0.4, kappa=1.0, xi=0.5, mesh_motion="ale",
            dt_control="displacement", walls=(_channel(10.25),), wall_range=0.5, wall_friction=0.5,
            duration=150.0,
            description="A polarized cell (p̂ = x̂) migrating along a cylindrical channel as wide as itself "
                        "(R_c = R + δ/2), with contact friction ξ_w = ξ at the walls. A channel narrower than "
                        "the cell: solver.validation.confinement.narrow(sim, R_c) (docs/theory/confinement.md §6)."),
        "plates": Scene(
            name="plates", radius=10.0, level=3, gamma0=1.0, kappa=0.1, xi=0.5, dt_control="displacement",
            wall_range=0.5, **_plates(10.0, 0.5, gap=14.0, speed=0.2), duration=60.0,
            description="A cell squeezed between two plates moved in over time: from touching the cell "
                        "(z = ±(R + δ/2)) at 0.2 l/τ each to the gap h = 0.7·2R = 14 (t = 16.25 τ), then held; the "
                        "plate force relaxes to the constant-mean-curvature squeeze at that gap "
                        "(docs/theory/confinement.md §4, §7)."),
        "pore": Scene(
            name="pore", radius=10.0, level=3, gamma0=1.0, gamma1=0.5, kappa=1.0, xi=0.5, mesh_motion="ale",
            dt=0.008, dt_control="error", walls=(_pore(),), wall_range=0.5, wall_friction=0.5, duration=200.0,
            description="A polarized cell (Γ₁ = 0.5, p̂ = x̂) driven from a channel of radius 1.1 R through a pore "
                        "of radius 0.6 R and length 6 (solver.Pore, a two-arc taper of length 8): it passes by "
                        "giving up to 40 % of its volume and elongating, and is out of the pore by t ≈ 150 τ. "
                        "Error-controlled steps of at most 0.008 τ (the squeezed mesh is stiffer). Which pores a polarity can pass (the Laplace "
                        "argument): docs/guide/pore-task.md."),
    }


def _plates(radius, wall_range, gap, speed):
    """walls and wall_motion of two plates z = ±(R + δ/2) driven symmetrically to ``gap`` at ``speed``."""
    from solver.walls.motion import WallMotion
    from solver.walls.shapes import Plane
    z = radius + 0.5 * wall_range
    t = (z - gap / 2) / speed
    return dict(walls=(Plane((0.0, 0.0, -z), (0.0, 0.0, 1.0)), Plane((0.0, 0.0, z), (0.0, 0.0, -1.0))),
                wall_motion=(WallMotion.linear(0, (0.0, 0.0, speed), 0.0, t),
                             WallMotion.linear(1, (0.0, 0.0, -speed), 0.0, t)))


def _plane_below(radius, wall_range):
    from solver.walls.shapes import Plane
    # the icosphere's lowest vertex (z = −R) at the bottom of the adhesion well, d = δ/2
    return Plane((0.0, 0.0, -radius - 0.5 * wall_range), (0.0, 0.0, 1.0))


def _channel(radius):
    from solver.walls.shapes import Cylinder
    return Cylinder(radius, (1.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def _pore():
    from solver.walls.shapes import Pore
    # the taper starts 1 l ahead of the cell's front (x = R + 1), the pore's centre 8 + 3 l further
    return Pore((1.0, 0.0, 0.0), (22.0, 0.0, 0.0), 11.0, 6.0, 6.0, 8.0)


PRESETS: dict[str, Scene] = _presets()


def preset(name: str, **overrides) -> Scene:
    """A preset scene by name (``migration``, ``poiseuille``, ``shear``), optionally modified."""
    if name not in PRESETS:
        raise ValueError(f"unknown scene preset {name!r}: allowed are {', '.join(PRESETS)}")
    return PRESETS[name].replace(**overrides) if overrides else PRESETS[name]

