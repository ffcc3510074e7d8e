"""``cellenv/SelfPolarizingCell-v0``: steer a self-polarized cell to a target by a weak added tension."""
from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
from gymnasium import spaces

import solver
from solver.stepping.integrate import StabilityWarning

from cellenv.envs.cell_migration import (CellMigrationEnv, _reset_target, _real_kwarg, _scene_overrides,
                                         stability_estimate)
from cellenv.envs.observations import volume_centroid
from cellenv.envs.presets import env_preset
from cellenv.envs.reset_options import checked_reset_options

ENV_ID = "cellenv/SelfPolarizingCell-v0"
#: the keys ``reset(options=...)`` understands
SELFPOL_RESET_OPTIONS = ("target", "polarity")
MAX_EPISODE_STEPS = 1500           # 300 τ at 0.2 τ per action
#: a miss returns < (20 − 1)/R = 1.9; held-out scripted successes returned >= 2.81, misses <= −0.11
REWARD_THRESHOLD = 2.0
#: the regulator of the ``self-polarization`` scene preset (Γ_a = 0.8 = 1.6 × the threshold Γ_a*)
REGULATOR_FIELDS = ("regulator_diffusion", "regulator_turnover", "regulator_gain")
#: the explicit step of the fast preset: dt_safety × the stability estimate at Γ₀ + Γ_a + ΔΓ (0.8 fails)
DT_SAFETY = 0.5

# the steady polarized profile c(r̂·p̂) of a scene, computed once per process (see _steady_profile)
_PROFILE_CACHE: dict = {}


def _regulator_scene(base: solver.Scene, reg: dict) -> solver.Scene:
    return base.replace(regulator=True, regulator_noise=0.0, **reg)


def steady_profile(scene: solver.Scene, duration: float = 200.0, bins: int = 40):
    """The steady polarized regulator profile of ``scene`` (a ``Scene.regulator`` scene) as (u, c(u)):
    c averaged in ``bins`` bins of u = r̂·p̂ (p̂ the polarity: the direction of migration, towards low c),
    after ``duration`` τ of free polarization from a seeded 30 % smooth noise (deterministic; cached
    per scene; ≈ 2 s at 642 vertices)."""
    key = (scene, float(duration), int(bins))
    if key not in _PROFILE_CACHE:
        s = scene.replace(regulator_noise=0.3, regulator_seed=0, dt=None)
        sim = solver.Simulation(s, check_stability=False)
        sim.step(max(1, int(math.ceil(duration / sim.dt))))
        X, F = np.asarray(sim.vertices), np.asarray(sim.faces)
        c = sim.regulator
        u = X - volume_centroid(X, F)
        u /= np.linalg.norm(u, axis=1)[:, None]
        p = polarity_of(u, c)
        uu = u @ p
        edges = np.linspace(-1.0, 1.0, bins + 1)
        k = np.clip(np.digitize(uu, edges) - 1, 0, bins - 1)
        mids, prof = [], []
        for b in range(bins):
            if (k == b).any():
                mids.append(0.5 * (edges[b] + edges[b + 1]))
                prof.append(float(c[k == b].mean()))
        mids = np.concatenate([[-1.0], mids, [1.0]])
        prof = np.concatenate([[prof[0]], prof, [prof[-1]]])
        _PROFILE_CACHE[key] = (mids, prof)
    return _PROFILE_CACHE[key]


def polarity_of(directions: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Unit polarity p̂ = −Σ (c_k − c̄) d̂_k / |…| (towards low c, the cell's front); zeros if c is uniform."""
    d = -((c - c.mean()) @ directions)
    n = float(np.linalg.norm(d))
    return d / n if n > 0 else np.zeros(3)


class _Deviation:
    """A codec's tension field Γ₀ + δΓ seen as the added pattern δΓ (``Simulation.set_added_tension``)."""

    def __init__(self, field, gamma0: float, max_delta: float):
        self.field, self.gamma0, self.max_delta = field, float(gamma0), float(max_delta)

    def evaluate(self, X, centroid, out) -> None:
        self.field.evaluate(X, centroid, out)
        out -= self.gamma0


class SelfPolarizingCellEnv(CellMigrationEnv):
    r"""Steer a cell that polarizes and migrates by itself, with a weak added tension pattern.

    The scene is CellMigration-v0's plus the membrane-bound regulator of the ``self-polarization``
    preset (docs/theory/regulator.md): Γ = Γ₀ + Γ_a tanh(c − 1), D = 2 l²/τ, k = 0.02/τ, Γ_a = 0.8,
    1.6 × the threshold Γ_a* = (2D/R² + k)(ξR² + 6ζ_s)/6 = 0.5 (fast preset; 0.56 with the accurate
    preset's ζ_s = 1).  Above threshold the uniform state is unstable: the cell builds a high-c
    (high-tension) rear and migrates towards its low-tension front at ≈ 0.18 l/τ.  Each episode starts
    from the steady polarized profile c(r̂·p̂₀) (:func:`steady_profile`) with p̂₀ uniform on the sphere
    (the direction the noise picked during the ≈ 150 τ of polarization before the episode).

    **Action** — a codec's pattern (default ``"polarity"``, dim 3), *added* on top of the regulator's
    tension (``solver.Simulation.set_added_tension``): δΓ = −ΔΓ p·r̂ with ``max_delta`` ΔΓ = 0.2 =
    Γ_a/4 by default (must be < Γ_a/2), an optogenetic-like nudge.  Alone it would move the cell at
    2ΔΓR/(ξR² + 6ζ_s) = 0.08 l/τ; its real use is to turn the cell's own polarity, which has memory:
    a push against the polarity only slows the cell (an unstable equilibrium: by symmetry the polarity
    does not turn until shape noise tips it), a push perpendicular to it turns it at ≈ 1.9°/τ.

    **Observation** — ``Dict``: ``centroid``, ``shape``, ``target`` (CellMigration-v0's) and
    ``regulator`` (K,): c at the vertex whose direction from the centroid is closest to each of the K
    fixed directions of ``shape`` (the cell's polarity is observable).  ``partial=True`` drops
    ``regulator``.  ``observation_mode="flat"``: ``gymnasium.spaces.flatten`` of the dict (sorted keys:
    ``[centroid, regulator, shape, target]``).

    **Reward** — ``(d_prev − d)/R − action_cost · effort · Δt`` with effort = mean((δΓ_i/ΔΓ)²) of the
    added pattern only, plus ``success_bonus`` (2.0) on reaching the target.  **Episode** — a target
    U(``target_distance``) = U(10, 20) l away in a uniformly random direction, ``terminated`` within
    ``target_radius`` (1 l), ``truncated`` at 1500 actions (300 τ) or on a solver failure
    (``info["failure"]``).  A miss returns < (20 − 1)/R = 1.9 (no bonus); on the 20 held-out seeds the
    scripted successes returned ≥ 2.81 and the misses ≤ −0.11: ``reward_threshold`` = 2.0.

    ``reset(options=...)``: ``target`` (x, y, z) and ``polarity`` (the initial p̂₀, 3 numbers, normalised).
    **info** adds ``regulator`` (N,) c_i, ``polarity`` (3,) p̂ of the current c and ``polarization``
    ``|Σ(c_i − c̄) r̂_i A_i| / Σ A_i``.

    **Presets** — ``fast``: 642 vertices, explicit steps at dt = 0.5 × the stability estimate at
    Γ₀ + Γ_a + ΔΓ (0.8 × fails), ``accurate``: 2562 vertices, η_s = ζ_s = 1, semi-implicit at the
    regulator's diffusion cap (dt_safety × its explicit limit).  Other keywords as CellMigration-v0
    (``scene`` overrides may include ``regulator_diffusion``, ``regulator_turnover``,
    ``regulator_gain``).
    """

    def __init__(self, preset: str = "fast", codec="polarity", codec_options: dict | None = None, *,
                 max_delta: float = 0.2, partial: bool = False, success_bonus: float = 2.0,
                 target_distance=(10.0, 20.0), observation_mode: str = "dict", scene=None,
                 dt_safety: float | None = None, **kwargs):
        reg = {k: v for k, v in dataclasses.asdict(solver.preset("self-polarization")).items()
               if k in REGULATOR_FIELDS}
        if isinstance(scene, dict):
            scene = dict(_scene_overrides(scene))
            for k in list(scene):
                if k in REGULATOR_FIELDS:
                    reg[k] = scene.pop(k)
            bad = [k for k in scene if k.startswith("regulator")]
            if bad:
                raise ValueError(f"scene[{bad[0]!r}] is invalid for SelfPolarizingCell: the env sets the regulator; "
                                 f"allowed regulator overrides are {', '.join(REGULATOR_FIELDS)}")
        elif isinstance(scene, solver.Scene) and scene.regulator:
            reg = {k: getattr(scene, k) for k in REGULATOR_FIELDS}
            scene = scene.replace(regulator=False, regulator_gain=0.0)
        gain = reg["regulator_gain"]
        if not (isinstance(gain, (int, float)) and not isinstance(gain, bool) and 0 < gain < 1):
            raise ValueError(f"scene['regulator_gain'] = {gain!r} is invalid: allowed is 0 < Γ_a < Γ₀ = 1")
        max_delta = _real_kwarg("max_delta", max_delta, f"0 <= max_delta < regulator_gain / 2 = {gain / 2:g}",
                                lambda x: 0 <= x < gain / 2)
        if not isinstance(partial, (bool, np.bool_)):
            raise ValueError(f"partial = {partial!r} is invalid: allowed is True or False")
        explicit_dt = kwargs.get("dt") is not None or (isinstance(scene, dict) and "dt" in scene)
        super().__init__(preset, codec, codec_options, max_delta=max_delta, target_distance=target_distance,
                         observation_mode=observation_mode, scene=scene, dt_safety=dt_safety, **kwargs)
        self.partial = bool(partial)
        self.success_bonus = _real_kwarg("success_bonus", success_bonus, "a finite number >= 0",
                                         lambda x: math.isfinite(x) and x >= 0)
        base = self.scene
        self.regulator_scene = _regulator_scene(base.replace(dt=None), reg)
        # time step: the regulator's tension reaches Γ₀ + Γ_a + ΔΓ, and its diffusion caps dt
        cfg = env_preset(preset)
        period = cfg["action_period"] if kwargs.get("action_period") is None else float(kwargs["action_period"])
        if not explicit_dt:
            self.dt_stability = stability_estimate(base.replace(dt=None), base.gamma0 + gain + max_delta)
            probe = solver.Simulation(self.regulator_scene, regulator=np.ones(len(self._base_mesh.vertices)),
                                      mesh=self._base_mesh, check_stability=False, detect_blowup=False)
            # 0.9: margin for the perturbed initial mesh, whose diffusion limit is slightly different
            cap = 0.9 * self.regulator_scene.dt_safety * probe.dt_regulator
            if base.stepper == "semi-implicit":
                dt = min(period / cfg.get("semi_steps_per_action", 1), cap)
            else:
                safety = DT_SAFETY if dt_safety is None else float(dt_safety)
                dt = min(safety * self.dt_stability, cap)
            if kwargs.get("substeps") is None:
                # an action lasts exactly action_period: equal substeps of at most dt
                self.substeps = max(1, math.ceil(period / dt - 1e-9))
                dt = period / self.substeps
        else:
            dt = base.dt
            probe = solver.Simulation(self.regulator_scene, regulator=np.ones(len(self._base_mesh.vertices)),
                                      mesh=self._base_mesh, check_stability=False, detect_blowup=False)
            if dt > probe.dt_regulator:
                warnings.warn(f"dt = {dt:g} exceeds the regulator's explicit diffusion limit "
                              f"{probe.dt_regulator:.4g}: the solver caps each step at dt_safety × that limit",
                              StabilityWarning, stacklevel=2)
        self._explicit_dt = explicit_dt
        self.scene = self.regulator_scene.replace(dt=dt)
        self.profile = steady_profile(self.regulator_scene)
        self.dict_observation_space = spaces.Dict({
            **self.dict_observation_space.spaces,
            **({} if self.partial else {"regulator": spaces.Box(np.float32(0.0), np.float32(np.inf),
                                                                 shape=(self.shape_descriptor.n_directions,),
                                                                 dtype=np.float32)}),
        })
        if self.observation_mode == "flat":
            self.observation_space = spaces.flatten_space(self.dict_observation_space)
        else:
            self.observation_space = self.dict_observation_space

    # -- episode ------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode; ``options``: ``target`` (x, y, z) [l], ``polarity`` (initial p̂₀, (3,))."""
        return super().reset(seed=seed, options=options)

    # -- reset hooks (CellMigrationEnv.reset runs the reset) --------------------------------------
    def _reset_options(self, options) -> dict:
        options = checked_reset_options(options, SELFPOL_RESET_OPTIONS)
        fixed_target = _reset_target(options["target"]) if "target" in options else None
        fixed_polarity = None
        if "polarity" in options:
            try:
                fixed_polarity = _reset_target(options["polarity"])
            except ValueError:
                fixed_polarity = None
            if fixed_polarity is None or not np.linalg.norm(fixed_polarity) > 0:
                raise ValueError(f"options['polarity'] = {options['polarity']!r} is invalid: allowed are 3 finite "
                                 f"numbers, not all zero (a direction; it is normalised)")
            fixed_polarity = fixed_polarity / np.linalg.norm(fixed_polarity)
        return {"target": fixed_target, "polarity": fixed_polarity}

    def _new_simulation(self, mesh, rng, fixed: dict) -> solver.Simulation:
        """The regulator starts from the steady profile c(r̂·p̂₀), p̂₀ uniform (or ``polarity``)."""
        p0 = rng.standard_normal(3)
        p0 /= np.linalg.norm(p0)
        p0 = p0 if fixed["polarity"] is None else fixed["polarity"]
        u, prof = self.profile
        c0 = np.interp(self._unit @ p0, u, prof)
        with warnings.catch_warnings():
            if self._explicit_dt:          # a user's dt above the diffusion limit: warned once, in __init__
                warnings.simplefilter("ignore", StabilityWarning)
            return solver.Simulation(self.scene, mesh=mesh, regulator=c0, check_stability=False)

    # -- step hooks (CellMigrationEnv.step runs the step) ----------------------------------------
    def _apply_action(self, action):
        """The codec's pattern *added* to the regulator's tension: δΓ = decoded field − Γ₀."""
        pattern = _Deviation(self.codec.decode(action), self.codec.gamma0, self.codec.max_delta)
        self.sim.set_added_tension(pattern)
        return pattern

    def _action_effort(self, applied, X):
        """effort = mean((δΓ_i/ΔΓ)²) of the added pattern only; the info reads the tension itself."""
        effort = 0.0
        if self.codec.max_delta > 0:
            d = np.empty(X.shape[0])
            applied.evaluate(X, self._centroid, d)
            rel = d / self.codec.max_delta
            effort = float(np.mean(rel * rel))
        return effort, None

    def _terminal_bonus(self) -> float:
        return self.success_bonus

    def _task_info(self, info: dict) -> dict:
        return self._selfpol_info(info)

    # -- observation and info ------------------------------------------------------------------
    def _observation(self):
        X = np.asarray(self.sim.vertices)
        shape = self.shape_descriptor.descriptor(X, self._faces, self._centroid)
        obs = {"centroid": self._centroid.astype(np.float32), "shape": shape.astype(np.float32),
               "target": (self.target - self._centroid).astype(np.float32)}
        if not self.partial:
            # the vertex nearest in direction to each d_k: the descriptor's walk just found it
            obs["regulator"] = self.sim._regulator.c[self.shape_descriptor._start].astype(np.float32)
        if self.observation_mode == "flat":
            return self.flatten_observation(obs)
        return obs

    def _selfpol_info(self, info: dict) -> dict:
        c = self.sim.regulator
        X = np.asarray(self.sim.vertices)
        r = X - self._centroid
        u = r / np.linalg.norm(r, axis=1)[:, None]
        A = np.asarray(self.sim._A)
        info["regulator"] = c
        info["polarity"] = polarity_of(u * A[:, None], c)
        info["polarization"] = float(np.linalg.norm(((c - c.mean()) * A) @ u) / A.sum())
        return info
