"""``cellenv/FlowNavigation-v0``: reach a target while an unseen external flow pushes the cell."""
from __future__ import annotations

import math

import numpy as np
from gymnasium import spaces

from solver.physics.flows import LinearFlow

from cellenv.envs.cell_migration import CellMigrationEnv, _real_kwarg, _reset_target, _show, _target_distance
from cellenv.envs.reset_options import checked_reset_options

ENV_ID = "cellenv/FlowNavigation-v0"
#: the keys ``reset(options=...)`` understands
FLOW_RESET_OPTIONS = ("target", "flow", "shear_rate")
MAX_EPISODE_STEPS = 1000           # 200 τ at 0.2 τ per action
#: successful baseline episodes returned ≥ 1.27 (bonus + progress − action cost); a failed one ≤ (8 − 1)/10
REWARD_THRESHOLD = 1.0


def _fraction_range(name: str, value, high: float) -> tuple[float, float]:
    """A fraction or a (low, high) pair of fractions in [0, ``high``]."""
    allowed = f"a number or a (low, high) pair with 0 <= low <= high <= {high:g}"
    try:
        lo, hi = _target_distance(value)
    except ValueError:
        raise ValueError(f"{name} = {_show(value)} is invalid: allowed is {allowed}") from None
    if hi > high:
        raise ValueError(f"{name} = {_show(value)} is invalid: allowed is {allowed}")
    return lo, hi


def _reset_vector(name: str, value) -> np.ndarray:
    try:
        return _reset_target(value)
    except ValueError:
        raise ValueError(f"options[{name!r}] must be 3 finite numbers (a velocity [l/τ], shape (3,)), "
                         f"got {value!r}") from None


class FlowNavigationEnv(CellMigrationEnv):
    r"""Reach a target while a uniform external flow (optionally with shear) carries the cell.

    The scene is CellMigration-v0's (friction ξ couples the membrane to an external flow u_e:
    without any tension pattern the cell is advected at u_e).  At ``reset`` the env draws a
    drift U₀ = s·v_max·û (û uniform on the sphere, s ~ U(``flow_fraction``) = U(0.5, 0.8), v_max =
    2ΔΓR/(ξR² + 6ζ_s) the top migration speed of the polarity codec, 0.2 l/τ in the fast preset)
    and, if ``shear_fraction`` > 0, a simple shear G = q f̂ ĝᵀ (f̂ ⟂ ĝ random, q ~ U(0, 1) ×
    ``shear_fraction`` · v_max/R, about the initial centroid): u_e(x) = U₀ + G(x − x₀).

    **Observation** — CellMigration-v0's (``centroid``, ``shape``, ``target``) plus ``velocity``
    (3,): the centroid displacement over the last action divided by its duration [l/τ] (zeros at
    reset) and ``last_action`` (A,): the last action after clipping to [−1, 1] (zeros at reset).
    The flow is *not* observed: ``velocity`` − v_max·``last_action`` is the agent's only handle on
    it.  ``observation_mode="flat"``: ``gymnasium.spaces.flatten`` of the dict, i.e. the keys in
    sorted order ``[centroid, last_action, shape, target, velocity]``.

    **Reward** — CellMigration-v0's (progress/R − action cost) plus ``success_bonus`` (1.0) on
    reaching the target.  **Episode** — a target U(``target_distance``) = U(5, 8) l away,
    ``terminated`` within ``target_radius`` (1 l), ``truncated`` at 1000 actions (200 τ; the
    worst case, a target 8 l straight upstream against a 0.8 v_max drift, takes 175 τ at full
    compensation) or on a solver failure (``info["failure"]``).  ``reward_threshold`` = 1.0.

    ``reset(options=...)``: ``target`` (an (x, y, z) point), ``flow`` (U₀, (3,) [l/τ]) and
    ``shear_rate`` (q [1/τ], with random axes; 0 turns shear off) fix the episode's task.
    **info** adds ``flow`` (u_e at the centroid, (3,)), ``flow_drift`` (U₀) and ``shear_rate`` (q).
    All other keywords are CellMigration-v0's.
    """

    def __init__(self, preset: str = "fast", codec="polarity", codec_options: dict | None = None, *,
                 flow_fraction=(0.5, 0.8), shear_fraction: float = 0.0, success_bonus: float = 1.0,
                 target_distance=(5.0, 8.0), observation_mode: str = "dict", **kwargs):
        super().__init__(preset, codec, codec_options, target_distance=target_distance,
                         observation_mode=observation_mode, **kwargs)
        self.flow_fraction = _fraction_range("flow_fraction", flow_fraction, 1.0)
        self.shear_fraction = _real_kwarg("shear_fraction", shear_fraction, "0 <= shear_fraction <= 1",
                                          lambda x: 0 <= x <= 1)
        self.success_bonus = _real_kwarg("success_bonus", success_bonus, "a finite number >= 0",
                                         lambda x: math.isfinite(x) and x >= 0)
        s = self.scene
        #: top migration speed of a full-strength polarity, 2ΔΓR/(ξR² + 6ζ_s) [l/τ]
        self.top_speed = 2 * self.codec.max_delta * s.radius / (s.xi * s.radius ** 2 + 6 * s.zeta_s)
        if s.xi <= 0:
            raise ValueError(f"Scene.xi = {s.xi!r} is invalid for FlowNavigation: allowed is xi > 0 (the flow acts "
                             f"through friction)")
        inf = np.float32(np.inf)
        a = self.codec.dim
        self.dict_observation_space = spaces.Dict({
            **self.dict_observation_space.spaces,
            "velocity": spaces.Box(-inf, inf, shape=(3,), dtype=np.float32),
            "last_action": spaces.Box(np.float32(-1.0), np.float32(1.0), shape=(a,), dtype=np.float32),
        })
        if self.observation_mode == "flat":
            self.observation_space = spaces.flatten_space(self.dict_observation_space)
        else:
            self.observation_space = self.dict_observation_space
        self.flow = None

    # -- episode ------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode; ``options``: ``target`` (x, y, z) [l], ``flow`` U₀ [l/τ], ``shear_rate`` q [1/τ]."""
        return super().reset(seed=seed, options=options)

    # -- reset hooks (CellMigrationEnv.reset runs the reset) --------------------------------------
    def _reset_options(self, options) -> dict:
        options = checked_reset_options(options, FLOW_RESET_OPTIONS)
        fixed_flow = _reset_vector("flow", options["flow"]) if "flow" in options else None
        fixed_rate = None
        if "shear_rate" in options:
            fixed_rate = _real_kwarg("options['shear_rate']", options["shear_rate"], "a finite number >= 0 [1/τ]",
                                     lambda x: math.isfinite(x) and x >= 0)
        fixed = super()._reset_options({k: v for k, v in options.items() if k == "target"})
        return {**fixed, "flow": fixed_flow, "shear_rate": fixed_rate}

    def _start_task(self, rng, fixed: dict) -> None:
        """The flow: a drift U₀ (or ``flow``) and a shear of rate q (or ``shear_rate``) about the
        initial centroid, drawn after the target."""
        direction = rng.standard_normal(3)
        direction /= np.linalg.norm(direction)
        speed = rng.uniform(*self.flow_fraction) * self.top_speed
        drift = speed * direction if fixed["flow"] is None else fixed["flow"]
        # shear axes: f̂ (flow direction) ⟂ ĝ (gradient direction), both random
        f = rng.standard_normal(3)
        f /= np.linalg.norm(f)
        g = rng.standard_normal(3)
        g -= (g @ f) * f
        g /= np.linalg.norm(g)
        rate = rng.uniform(0.0, 1.0) * self.shear_fraction * self.top_speed / self.radius
        rate = rate if fixed["shear_rate"] is None else fixed["shear_rate"]
        self.flow = LinearFlow(drift, rate * np.outer(f, g), origin=self._centroid.copy())
        self.shear_rate = float(rate)
        self.sim.flow = self.flow
        self.sim.set_tension(self.sim.tension)            # drop any velocity cached without the flow
        self._last_action = np.zeros(self.codec.dim)
        self._velocity = np.zeros(3)
        self._prev_centroid, self._prev_time = self._centroid.copy(), float(self.sim.time)

    # -- step hooks (CellMigrationEnv.step runs the step) ----------------------------------------
    def _apply_action(self, action):
        applied = super()._apply_action(action)            # validates the action
        self._last_action = np.clip(np.asarray(action, dtype=np.float64).reshape(-1), -1.0, 1.0)
        return applied

    def _after_step(self) -> None:
        """The observed velocity: the centroid displacement over the action / its duration."""
        time = float(self.sim.time)
        dt = time - self._prev_time
        self._velocity = (self._centroid - self._prev_centroid) / dt if dt > 0 else np.zeros(3)
        self._prev_centroid, self._prev_time = self._centroid.copy(), time

    def _terminal_bonus(self) -> float:
        return self.success_bonus

    def _task_info(self, info: dict) -> dict:
        return self._flow_info(info)

    # -- observation and info ------------------------------------------------------------------
    def _observation(self):
        obs = super()._observation()
        v, a = self._velocity.astype(np.float32), self._last_action.astype(np.float32)
        if self.observation_mode == "flat":
            obs = {"centroid": obs[:3], "shape": obs[3:-3], "target": obs[-3:]}
            return self.flatten_observation({**obs, "velocity": v, "last_action": a})
        return {**obs, "velocity": v, "last_action": a}

    def _flow_info(self, info: dict) -> dict:
        info["flow"] = self.flow.velocity(info["centroid"][None, :])[0]
        info["flow_drift"] = self.flow.u.copy()
        info["shear_rate"] = self.shear_rate
        return info

    def flatten_observation(self, obs: dict) -> np.ndarray:
        """The flat variant of a dict observation ([centroid, last_action, shape, target, velocity])."""
        return spaces.flatten(self.dict_observation_space, obs).astype(np.float32)
