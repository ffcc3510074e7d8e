"""``cellenv/ShapeControl-v0``: hold a target l = 2 shape with the tension pattern, near the origin."""
from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from gymnasium import spaces

from cellenv.envs.actions import _short_repr, real_harmonics
from cellenv.envs.cell_migration import CellMigrationEnv, _int_kwarg, _real_kwarg, _show, _target_distance
from cellenv.envs.presets import env_preset

ENV_ID = "cellenv/ShapeControl-v0"
MAX_EPISODE_STEPS = 400            # 80 τ at 0.2 τ per action
#: successful baseline episodes returned ≥ 1.52 (bonus 1 + shaping), failed ones ≤ 0.92 (README table)
REWARD_THRESHOLD = 1.2
SHAPE_RESET_OPTIONS = ("axis", "amplitude")
#: remeshing scene of the study (docs/shape-control.md): Lagrangian vertices + dynamic remeshing
REMESH_SCENE = {"mesh_motion": "lagrangian", "remesh": True, "remesh_lambda": 0.1}


def quadrupole_basis(directions: np.ndarray) -> np.ndarray:
    """Least-squares map (9, K): radii on K unit ``directions`` → coefficients of 1, Y_1m, Y_2m."""
    A = np.hstack([np.ones((len(directions), 1)), real_harmonics(directions, 2)])
    return np.linalg.pinv(A)


def quadrupole(radii: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """The l = 2 shape coefficients q (5,) of the radii: r(d) ≈ r₀ (1 + Σ q_m Y_2m(d) + l = 1 terms)."""
    c = basis @ np.asarray(radii, dtype=np.float64)
    return c[4:9] / c[0]


#: the range of |axis| that ``reset(options={"axis": ...})`` accepts (its direction is what counts)
AXIS_NORM_RANGE = (1e-100, 1e100)


def reset_axis(value) -> np.ndarray:
    """``options["axis"]`` as a (3,) float64 vector of finite numbers with |axis| in
    :data:`AXIS_NORM_RANGE` (so that normalising it is exact enough and never overflows)."""
    lo, hi = AXIS_NORM_RANGE
    allowed = f"allowed is a (3,) vector of finite real numbers with {lo:g} <= |axis| <= {hi:g} (a direction)"
    try:
        raw = np.asarray(value, dtype=object)
    except (TypeError, ValueError):
        raw = None
    ok = raw is not None and raw.shape == (3,) and all(
        isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_)) for v in raw)
    axis = None
    if ok:
        try:
            axis = np.asarray(value, dtype=np.float64)
        except OverflowError:                    # a Python int beyond float64 (e.g. 10**400)
            axis = None
    if axis is None or not np.isfinite(axis).all():
        raise ValueError(f"options['axis'] = {_short_repr(value)} is invalid: {allowed}")
    with np.errstate(over="ignore", under="ignore"):
        norm = float(np.linalg.norm(axis))
    if not lo <= norm <= hi:
        raise ValueError(f"options['axis'] = {_short_repr(value)} is invalid (|axis| = {norm:g}): {allowed}")
    return axis


def axisymmetric_target(axis: np.ndarray, amplitude: float) -> np.ndarray:
    """q (5,) of r = r₀(1 + s P₂(n̂·d)): q_m = s Y_2m(n̂) (addition theorem of Schmidt harmonics).

    s > 0: prolate along n̂, r_max/r_min ≈ (1 + s)/(1 − s/2); s < 0: oblate, ≈ (1 + |s|/2)/(1 − |s|).
    """
    n = np.asarray(axis, dtype=np.float64)
    n = n / np.linalg.norm(n)
    return float(amplitude) * real_harmonics(n[None, :], 2)[0, 3:8]


class ShapeControlEnv(CellMigrationEnv):
    r"""Deform the cell into a target l = 2 shape and hold it there, near the origin.

    The scene is CellMigration-v0's with Lagrangian vertices and dynamic remeshing (the vertex count
    changes; the observation does not), ``dt_safety`` 0.5 of the stability estimate *of the current
    mesh* (the solver refreshes it after each remesh; the substeps of an action split the time left
    evenly into steps of at most that dt, so that an action lasts exactly ``action_duration`` = 0.2 τ;
    an explicit ``dt`` or ``substeps`` stays fixed), and the
    ``harmonics`` codec of degree 3 (15 coefficients, ΔΓ = 0.5).  At ``reset`` a target is drawn from the set a constant pattern
    holds (docs/shape-control.md): an axisymmetric shape r ∝ 1 + s P₂(n̂·d) along a random axis
    n̂, prolate (s > 0) or oblate (s < 0), |s| ~ U(``amplitude``) = U(0.06, 0.16).

    **Observation** — CellMigration-v0's ``centroid``, ``shape`` (radii on fixed directions / R)
    and ``target`` (origin − centroid: the way home), plus ``shape_l2`` (5,): the l = 2
    coefficients q of the radii (least squares, relative to the mean radius) and ``target_shape``
    (5,): the target's q*.  ``observation_mode="flat"``: ``spaces.flatten`` of the dict (sorted keys).

    **Reward** — (e_prev − e)/0.1 with e = |q − q*| (shaping), + 0.01 per action inside the
    tolerance near the origin, + ``success_bonus`` (1) on success.  **Success** (``terminated``,
    ``info["is_success"]``) — e < ``tolerance`` (0.03) and |centroid| < ``origin_radius`` (2 l)
    for ``hold_steps`` (25) consecutive actions.  ``truncated`` at 400 actions (80 τ) or on a
    solver failure (``info["failure"]``).  ``reset(options=...)``: ``axis`` (3,) and
    ``amplitude`` (s) fix the target.  **info** adds ``shape_error``, ``hold`` and ``target_shape``.
    """

    def __init__(self, preset: str = "fast", codec="harmonics", codec_options: dict | None = None, *,
                 scene=None, dt_safety: float | None = None, amplitude=(0.06, 0.16), tolerance: float = 0.03,
                 hold_steps: int = 25, origin_radius: float = 2.0, success_bonus: float = 1.0,
                 observation_mode: str = "dict", **kwargs):
        if codec_options is None and codec == "harmonics":
            codec_options = {"degree": 3}
        if scene is None or isinstance(scene, dict):
            scene = {**REMESH_SCENE, **(scene or {})}
        for bad in ("target_distance", "target_radius"):
            if bad in kwargs:
                raise ValueError(f"{bad} = {_show(kwargs[bad])} is invalid for ShapeControl: the goal is a shape, "
                                 f"allowed is to leave it out")
        if dt_safety is None and preset == "fast":
            dt_safety = 0.5          # remeshing makes smaller edges: more margin than the fast preset's 0.8
        super().__init__(preset, codec, codec_options, scene=scene, dt_safety=dt_safety,
                         observation_mode=observation_mode, target_distance=0.0, target_radius=1e-12,
                         **kwargs)
        #: simulated time per action [τ] that the substep count keeps when the step follows the mesh
        self.action_duration = None
        explicit = self.scene.stepper == "explicit"
        if explicit and kwargs.get("dt") is None and (not isinstance(scene, dict) or scene.get("dt") is None):
            # let the step follow the remeshed mesh (a fixed dt from the initial sphere can end up above
            # the stability limit of a remeshed mesh: docs/shape-control.md, finding 4)
            if kwargs.get("substeps") is None:
                period = kwargs.get("action_period")
                self.action_duration = float(env_preset(preset)["action_period"] if period is None else period)
            self.scene = self.scene.replace(dt=None, dt_safety=self.scene.dt / self.dt_stability)
        self.amplitude = _target_distance(amplitude) if not isinstance(amplitude, str) else None
        if self.amplitude is None or not (0 < self.amplitude[0] and self.amplitude[1] <= 0.3):
            raise ValueError(f"amplitude = {_show(amplitude)} is invalid: allowed is a number or a (low, high) "
                             f"pair with 0 < low <= high <= 0.3 (|s| of r ∝ 1 + s P2)")
        self.tolerance = _real_kwarg("tolerance", tolerance, "a number > 0", lambda x: math.isfinite(x) and x > 0)
        self.hold_steps = _int_kwarg("hold_steps", hold_steps, 1)
        self.origin_radius = _real_kwarg("origin_radius", origin_radius, "a number > 0 [l]",
                                         lambda x: math.isfinite(x) and x > 0)
        self.success_bonus = _real_kwarg("success_bonus", success_bonus, "a finite number >= 0",
                                         lambda x: math.isfinite(x) and x >= 0)
        self._basis = quadrupole_basis(self.shape_descriptor.directions)
        inf = np.float32(np.inf)
        self.dict_observation_space = spaces.Dict({
            **self.dict_observation_space.spaces,
            "shape_l2": spaces.Box(-inf, inf, shape=(5,), dtype=np.float32),
            "target_shape": spaces.Box(-inf, inf, shape=(5,), dtype=np.float32),
        })
        self.observation_space = (spaces.flatten_space(self.dict_observation_space) if self.observation_mode == "flat"
                                  else self.dict_observation_space)

    # -- episode ------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode; ``options``: ``axis`` (3,) and ``amplitude`` s fix the target shape."""
        return super().reset(seed=seed, options=options)

    # -- reset hooks (CellMigrationEnv.reset runs the reset) --------------------------------------
    def _reset_options(self, options) -> dict:
        options = {} if options is None else options
        if not isinstance(options, Mapping) or any(k not in SHAPE_RESET_OPTIONS for k in options):
            bad = options if not isinstance(options, Mapping) else [k for k in options if k not in SHAPE_RESET_OPTIONS]
            raise ValueError(f"reset options {bad!r} are invalid: allowed keys are "
                             f"{', '.join(map(repr, SHAPE_RESET_OPTIONS))}")
        axis = options.get("axis")
        if axis is not None:
            axis = reset_axis(axis)
        s_fixed = options.get("amplitude")
        if s_fixed is not None:
            s_fixed = _real_kwarg("options['amplitude']", s_fixed, "0 < |s| <= 0.3",
                                  lambda x: 0 < abs(x) <= 0.3)
        return {"target": np.zeros(3), "axis": axis, "amplitude": s_fixed}

    def _start_task(self, rng, fixed: dict) -> None:
        """The target shape: an axis n̂ and an amplitude s (or the fixed ones), drawn after the target."""
        n = rng.standard_normal(3)
        n /= np.linalg.norm(n)
        s = rng.uniform(*self.amplitude) * (1.0 if rng.uniform() < 0.5 else -1.0)
        axis = fixed["axis"]
        self.target_axis = n if axis is None else axis / np.linalg.norm(axis)
        self.target_amplitude = s if fixed["amplitude"] is None else fixed["amplitude"]
        self.target_shape = axisymmetric_target(self.target_axis, self.target_amplitude)
        self._hold = 0
        self._error = None

    # -- step hooks (CellMigrationEnv.step runs the step) ----------------------------------------
    def _run_substeps(self, sim, want_velocity: bool):
        """With the step following the mesh (``action_duration`` set): substeps until exactly
        ``action_duration`` has passed, each of the remaining time split evenly into steps of at
        most the solver's own dt (``scene.dt_safety`` × its stability estimate of the current mesh,
        which a remesh refreshes); else CellMigrationEnv's fixed ``substeps``."""
        if self.action_duration is None:
            return super()._run_substeps(sim, want_velocity)
        t_end = sim.time + self.action_duration
        velocities = None
        count = 0
        while True:
            remaining = t_end - sim.time
            if remaining <= 1e-9 * self.action_duration:
                break
            natural = self.scene.dt_safety * sim.dt_stability
            n = max(1, math.ceil(remaining / natural - 1e-9))
            sim.dt = remaining / n
            if want_velocity and n == 1:
                velocities = sim.velocities          # the last substep's own velocity (cached, reused)
            sim.step(1)
            count += 1
        self.substeps = count
        return velocities

    def _is_terminated(self, distance: float, truncated: bool) -> bool:
        """Success: e < ``tolerance`` near the origin for ``hold_steps`` consecutive actions."""
        self._inside = self._obs_error < self.tolerance and \
            float(np.linalg.norm(self._centroid)) < self.origin_radius
        self._hold = self._hold + 1 if self._inside else 0
        return self._hold >= self.hold_steps and not truncated

    def _reward(self, distance: float, effort: float, duration: float, terminated: bool) -> tuple[float, dict]:
        """``shaping`` (e_prev − e)/0.1, ``hold`` 0.01 inside the tolerance near the origin and
        ``success_bonus`` on success (no action cost in this task)."""
        terms = {"shaping": (self._error - self._obs_error) / 0.1, "hold": 0.01 if self._inside else 0.0,
                 "success_bonus": self.success_bonus if terminated else 0.0}
        return terms["shaping"] + terms["hold"] + terms["success_bonus"], terms

    def _task_info(self, info: dict) -> dict:
        self._error = self._obs_error
        return self._shape_info(info)

    # -- observation and info ------------------------------------------------------------------
    def _observation(self):
        obs = super()._observation()
        radii = np.asarray(obs["shape"] if isinstance(obs, dict) else obs[3:-3], dtype=np.float64)
        self._q = quadrupole(radii, self._basis)
        self._obs_error = float(np.linalg.norm(self._q - self.target_shape))
        extra = {"shape_l2": self._q.astype(np.float32), "target_shape": self.target_shape.astype(np.float32)}
        if self.observation_mode == "flat":
            obs = {"centroid": obs[:3], "shape": obs[3:-3], "target": obs[-3:]}
            return spaces.flatten(self.dict_observation_space, {**obs, **extra}).astype(np.float32)
        return {**obs, **extra}

    def _shape_info(self, info: dict) -> dict:
        info["shape_error"] = self._error
        info["hold"] = self._hold
        info["target_shape"] = self.target_shape.copy()
        info["is_success"] = self._hold >= self.hold_steps
        info["distance"] = float(np.linalg.norm(info["centroid"]))    # from the origin
        return info

    def flatten_observation(self, obs: dict) -> np.ndarray:
        return spaces.flatten(self.dict_observation_space, obs).astype(np.float32)
