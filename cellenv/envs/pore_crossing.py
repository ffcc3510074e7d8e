"""``cellenv/PoreCrossing-v0``: get a cell through a pore narrower than itself (docs/guide/pore-task.md)."""
from __future__ import annotations

import math

import numpy as np
from gymnasium import spaces

import solver
from solver.remesh.remesher import StepSizeTracker, stiffness_bound
from solver.walls.distance import signed_distance

from cellenv.envs.actions import HarmonicsCodec
from cellenv.envs.cell_migration import CellMigrationEnv, _real_kwarg, _target_distance
from cellenv.envs.reset_options import checked_reset_options

ENV_ID = "cellenv/PoreCrossing-v0"
#: the keys ``reset(options=...)`` understands
PORE_RESET_OPTIONS = ("pore_radius", "pore_length", "target_angle")
MAX_EPISODE_STEPS = 1500           # 300 τ at 0.2 τ per action
#: a success returns ≥ bonus 5 + progress to the exit ((R + 1 + L_t + L_p,min)/R = 2.0) − action cost
#: (≤ 0.01 × 300 τ = 3); a miss never passes the exit: it returns < (R + 1 + L_t + L_p,max)/R = 2.6
REWARD_THRESHOLD = 4.0
#: the pore axis (lab frame): the cell starts on it and crosses towards +x
AXIS = np.array([1.0, 0.0, 0.0])


def _range_kwarg(name: str, value, unit: str, lo_ok) -> tuple[float, float]:
    """A number or a (low, high) pair with ``lo_ok(low)`` and low <= high (finite)."""
    try:
        lo, hi = _target_distance(value)
    except ValueError:
        lo, hi = -1.0, -2.0
    if not (lo <= hi and lo_ok(lo) and math.isfinite(hi)):
        raise ValueError(f"{name} = {value!r} is invalid: allowed is a number or a (low, high) pair, "
                         f"low <= high, {unit}")
    return lo, hi


class PoreCrossingEnv(CellMigrationEnv):
    r"""Get a cell (R = 10 l) through a pore narrower than itself, towards a target beyond it.

    **Geometry** — the cell starts on the axis (+x) of a channel of radius R_c = ``channel_radius`` ×
    R (1.1 R) that narrows by a smooth taper (``taper_length`` L_t = 7 l, two tangent arcs) to a pore
    of radius r_p and length L_p and widens again (one :class:`solver.Pore` wall, its taper starting
    1 l ahead of the cell).  At ``reset`` the env draws, from ``self.np_random`` (after the shape
    perturbation): r_p/R ~ U(``pore_radius``) = U(0.5, 0.8), L_p ~ U(``pore_length``) = U(2, 8) l, and
    the target: 10 l beyond the pore's exit along the axis, off the axis by the angle α ~
    U(``target_angle``) = U(0°, 60°) seen from the start, in a uniformly random direction about the
    axis.  The target is the direction a chemotactic cell would steer to; the **task is to get
    through**: ``terminated`` (success) when the volume centroid is past the pore's exit, x >
    x_exit = x_pore + L_p/2, with the cell intact (no solver failure).

    **Action** — the harmonics codec (``Box(-1, 1, (8,))``: l = 1, 2, Schmidt real harmonics,
    :mod:`cellenv.envs.actions`): Γ = Γ₀ + ΔΓ f(r̂)/max(1, max|f|) so Γ₀ − ΔΓ ≤ Γ ≤ Γ₀ + ΔΓ on every
    vertex; ``max_delta`` ΔΓ = 0.5 < Γ₀ keeps Γ ∈ [0.5, 1.5] > 0.  l = 1 polarizes (a_11 < 0: the cell
    moves towards +x), l = 2 elongates.  ``codec_options={"degree": 1}`` gives polarity only.

    **Observation** — ``Dict`` (float32): CellMigration-v0's ``centroid`` (3,), ``shape`` (K,)
    and ``target`` (3,, target − centroid), plus ``wall_gap`` (K,): along each of the K fixed
    directions, the wall's signed distance at the membrane point (centroid + radius × direction),
    clipped to [0, 2R] and divided by R (0 = in contact; a per-direction contact map).
    ``observation_mode="flat"``: ``gymnasium.spaces.flatten`` of the dict (keys sorted: centroid,
    shape, target, wall_gap).

    **Reward** — ``progress`` (x_gap_prev − x_gap)/R with x_gap = max(x_exit − x, 0) (progress along the
    axis to the exit), ``action_cost`` −``action_cost`` · effort · Δt, ``success_bonus`` (5.0) on
    crossing.  ``reward_threshold`` = 4.0 (module constant).  **Episode** — ``truncated`` at 1500
    actions (300 τ) or on a solver failure (``info["failure"]``).

    **Stepping** — the preset's scene with ``dt_control="displacement"`` (the contact stiffness
    limits the step, docs/theory/confinement.md §3): each action runs ``sim.run(t_end=t +
    action_period)``, landing on the action's end exactly; the preset's dt is the largest step.
    ``wall_range`` δ (1 l: a softer contact than the scenes' 0.5 l, which about halves the steps an
    action takes in contact) and ``wall_friction`` ξ_w (0.5) are the contact law's.

    ``reset(options=...)``: ``pore_radius`` (r_p/R), ``pore_length`` (L_p [l]) and ``target_angle``
    (α [deg]) fix the episode's draw.  **info** adds ``pore`` (the wall's config dict),
    ``pore_radius`` (r_p/R), ``pore_length``, ``target_angle``, ``exit_x`` and ``crossed``;
    ``is_success`` is ``crossed`` and intact.  Other keywords: CellMigration-v0's.
    """

    def __init__(self, preset: str = "fast", codec="harmonics", codec_options: dict | None = None, *,
                 pore_radius=(0.5, 0.8), pore_length=(2.0, 8.0), target_angle=(0.0, 60.0),
                 channel_radius: float = 1.1, taper_length: float = 7.0, wall_range: float = 1.0,
                 wall_friction: float = 0.5, success_bonus: float = 5.0, observation_mode: str = "dict",
                 **kwargs):
        if codec == "harmonics" and codec_options is None:
            codec_options = {"degree": 2}
        from cellenv.envs.presets import env_preset
        self._dt_safety = float(kwargs.get("dt_safety") or env_preset(preset).get("dt_safety", 0.5))
        super().__init__(preset, codec, codec_options, observation_mode=observation_mode, **kwargs)
        if not (isinstance(self.codec, HarmonicsCodec) and self.codec.degree <= 2):
            raise ValueError(f"codec = {codec!r} (options {codec_options!r}) is invalid for PoreCrossing: allowed "
                             f"is the harmonics codec of degree 1 or 2")
        self.channel_radius = _real_kwarg("channel_radius", channel_radius, "a number >= 1.05 (× R)",
                                          lambda x: math.isfinite(x) and x >= 1.05)
        self.pore_radius = _range_kwarg("pore_radius", pore_radius, f"0 < low, high < channel_radius "
                                        f"({self.channel_radius:g}) (fractions of R)", lambda x: x > 0)
        if self.pore_radius[1] >= self.channel_radius:
            raise ValueError(f"pore_radius = {pore_radius!r} is invalid: allowed is high < channel_radius "
                             f"({self.channel_radius:g}) (fractions of R)")
        self.pore_length = _range_kwarg("pore_length", pore_length, "0 <= low [l]", lambda x: x >= 0)
        self.target_angle = _range_kwarg("target_angle", target_angle, "0 <= low <= high < 90 [deg]",
                                         lambda x: x >= 0)
        if self.target_angle[1] >= 90:
            raise ValueError(f"target_angle = {target_angle!r} is invalid: allowed is 0 <= low <= high < 90 [deg]")
        R = self.radius
        self.taper_length = _real_kwarg("taper_length", taper_length,
                                        f"a finite number >= (channel_radius − min pore_radius) R = "
                                        f"{(self.channel_radius - self.pore_radius[0]) * R:g} [l]",
                                        lambda x: math.isfinite(x)
                                        and x >= (self.channel_radius - self.pore_radius[0]) * R * (1 - 1e-12))
        self.success_bonus = _real_kwarg("success_bonus", success_bonus, "a finite number >= 0",
                                         lambda x: math.isfinite(x) and x >= 0)
        # the contact law, and a step that adapts to the contact stiffness (largest step: the preset's dt)
        self.scene = self.scene.replace(wall_range=_real_kwarg("wall_range", wall_range, "a finite number > 0 [l]",
                                                               lambda x: math.isfinite(x) and x > 0),
                                        wall_friction=_real_kwarg("wall_friction", wall_friction,
                                                                  "a finite number >= 0",
                                                                  lambda x: math.isfinite(x) and x >= 0),
                                        dt_control="displacement", dt_safety=self._dt_safety)
        self.action_period = self.substeps * self.scene.dt
        k = self.shape_descriptor.n_directions
        self.dict_observation_space = spaces.Dict({
            **self.dict_observation_space.spaces,
            "wall_gap": spaces.Box(np.float32(0.0), np.float32(2.0), shape=(k,), dtype=np.float32),
        })
        if self.observation_mode == "flat":
            self.observation_space = spaces.flatten_space(self.dict_observation_space)
        else:
            self.observation_space = self.dict_observation_space
        self.pore = None

    # -- reset hooks (CellMigrationEnv.reset runs the reset) --------------------------------------
    def _reset_options(self, options) -> dict:
        options = checked_reset_options(options, PORE_RESET_OPTIONS)
        out = {"target": None}
        lt = self.taper_length / self.radius
        checks = {"pore_radius": (f"0 < r_p/R < channel_radius ({self.channel_radius:g}) with taper_length >= "
                                  f"(R_c − r_p)", lambda x: 0 < x < self.channel_radius and
                                  self.channel_radius - x <= lt * (1 + 1e-12)),
                  "pore_length": ("a finite number >= 0 [l]", lambda x: math.isfinite(x) and x >= 0),
                  "target_angle": ("0 <= angle < 90 [deg]", lambda x: 0 <= x < 90)}
        for key, (allowed, ok) in checks.items():
            out[key] = None if key not in options else _real_kwarg(f"options[{key!r}]", options[key], allowed, ok)
        return out

    def _new_simulation(self, mesh, rng, fixed: dict) -> solver.Simulation:
        """The pore (drawn here, after the shape perturbation) and the episode's simulation."""
        R = self.radius
        rp = rng.uniform(*self.pore_radius)
        lp = rng.uniform(*self.pore_length)
        rp = rp if fixed["pore_radius"] is None else fixed["pore_radius"]
        lp = lp if fixed["pore_length"] is None else fixed["pore_length"]
        x0 = R + 1.0 + self.taper_length + 0.5 * lp
        self.pore = solver.Pore(tuple(AXIS), (x0, 0.0, 0.0), self.channel_radius * R, rp * R, lp, self.taper_length)
        self.pore_fraction, self.pore_len = float(rp), float(lp)
        self.exit_x = x0 + 0.5 * lp
        self._pore_params = self.pore.params()
        sim = solver.Simulation(self.scene.replace(walls=(self.pore,)), mesh=mesh,
                                tension=self.codec.decode(np.zeros(self.codec.dim)), check_stability=False)
        s = self.scene
        self._tracker = StepSizeTracker(s.xi, self.codec.gamma0 + self.codec.max_delta, s.kappa)
        if sim.dt_stability is None:             # the semi-implicit stepper (accurate): no explicit limit to track
            self._tracker.c = None
        else:
            self._dt_full = float(sim.dt_stability)
            self._tracker.calibrate(self._dt_full, self._mesh_stiffness(sim))
        return sim

    @staticmethod
    def _mesh_stiffness(sim) -> float:
        t = sim.topology
        return float(stiffness_bound(np.asarray(sim.vertices), t.edges, t.edge_opposite, sim.vertex_areas))

    def _start_task(self, rng, fixed: dict) -> None:
        """The target (drawn after the base's draws): 10 l beyond the exit, α off the axis."""
        alpha = rng.uniform(*self.target_angle)
        beta = rng.uniform(0.0, 2 * np.pi)
        alpha = alpha if fixed["target_angle"] is None else fixed["target_angle"]
        self.target_alpha = float(alpha)
        ahead = self.exit_x + 10.0 - self.start[0]
        side = ahead * math.tan(math.radians(alpha))
        self.target = self.start + np.array([ahead, side * math.cos(beta), side * math.sin(beta)])
        self._distance = float(np.linalg.norm(self.target - self._centroid))
        self._gap = max(self.exit_x - float(self._centroid[0]), 0.0)
        self._crossed = False

    # -- step hooks (CellMigrationEnv.step runs the step) ----------------------------------------
    def _run_substeps(self, sim: solver.Simulation, want_velocity: bool) -> np.ndarray | None:
        """One action: ``sim.run(t_end = t + action_period)`` (adaptive steps, landing on t_end).

        The explicit stability limit falls as the membrane is squeezed (smaller, stiffer faces): before
        each action it is re-estimated from the mesh's Gershgorin stiffness bound ω_G
        (``StepSizeTracker``, calibrated on the episode's full estimate) and the step is capped at
        dt_safety × min(the initial estimate, that one) (explicit stepper; the semi-implicit one of
        the accurate preset has no explicit limit)."""
        if self._tracker.usable and self._tracker.c is not None:
            self._tracker.age = 0                       # the calibration stays (one mesh, no remeshing)
            sim.dt_stability = min(self._dt_full, self._tracker.estimate(self._mesh_stiffness(sim)))
        sim.run(t_end=sim.time + self.action_period)
        return sim.velocities if want_velocity else None

    def _after_step(self) -> None:
        self._crossed = bool(self._centroid[0] > self.exit_x) and self._failure is None

    def _is_terminated(self, distance: float, truncated: bool) -> bool:
        return self._crossed and not truncated

    def _reward(self, distance: float, effort: float, duration: float, terminated: bool) -> tuple[float, dict]:
        gap = max(self.exit_x - float(self._centroid[0]), 0.0)
        progress = (self._gap - gap) / self.radius
        self._gap = gap
        cost = self.action_cost * effort * duration
        bonus = self.success_bonus if terminated else 0.0
        return progress - cost + bonus, {"progress": float(progress), "action_cost": float(-cost),
                                         "success_bonus": float(bonus)}

    def _task_info(self, info: dict) -> dict:
        info["is_success"] = bool(self._crossed)
        info["crossed"] = bool(self._crossed)
        info["pore"] = self.pore.config()
        info["pore_radius"] = self.pore_fraction
        info["pore_length"] = self.pore_len
        info["target_angle"] = self.target_alpha
        info["exit_x"] = float(self.exit_x)
        return info

    # -- observation ---------------------------------------------------------------------------
    def wall_gaps(self, radii: np.ndarray) -> np.ndarray:
        """(K,) the wall's signed distance at centroid + radii_k d_k, clipped to [0, 2R], over R."""
        D = self.shape_descriptor.directions
        P = self._centroid + radii[:, None] * D
        d = np.empty(P.shape[0])
        signed_distance(self.pore, P, d, np.empty_like(P), self._pore_params)
        np.clip(d, 0.0, 2.0 * self.radius, out=d)
        d /= self.radius
        return d

    def _observation(self):
        X = np.asarray(self.sim.vertices)
        radii = self.shape_descriptor.radii(X, self._faces, self._centroid)
        obs = {"centroid": self._centroid.astype(np.float32),
               "shape": (radii / self.radius).astype(np.float32),
               "target": (self.target - self._centroid).astype(np.float32),
               "wall_gap": self.wall_gaps(radii).astype(np.float32)}
        if self.observation_mode == "flat":
            return self.flatten_observation(obs)
        return obs

    def flatten_observation(self, obs: dict) -> np.ndarray:
        """The flat variant of a dict observation ([centroid, shape, target, wall_gap])."""
        return spaces.flatten(self.dict_observation_space, obs).astype(np.float32)
