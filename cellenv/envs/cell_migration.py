"""``cellenv/CellMigration-v0``: steer a migrating cell to a target by its surface-tension pattern."""
from __future__ import annotations

import dataclasses
import math
import numbers
import warnings
from collections.abc import Mapping

import gymnasium as gym
import numpy as np
from gymnasium import spaces

import solver
from solver.stepping.integrate import StabilityWarning

from cellenv.envs.actions import ActionCodec, make_codec, real_harmonics
from cellenv.envs.effort import mean_square_deviation
from cellenv.envs.observations import ShapeDescriptor
from cellenv.envs.presets import env_preset
from cellenv.numba_cache import announce_if_cold
from cellenv.envs.reset_options import checked_reset_options

OBSERVATION_MODES = ("dict", "flat")
#: the keys ``reset(options=...)`` understands
RESET_OPTIONS = ("target",)
#: largest |coordinate| of a reset target [l] (the cell is 10 l across; float32 holds 1e6 to 0.06 l)
MAX_TARGET_COORD = 1e6

# stability estimates are deterministic and cost ~0.2 s (642 vertices): compute each once per process
_DT_CACHE: dict = {}


def stability_estimate(scene: solver.Scene, max_tension: float) -> float:
    """Explicit-Euler stability estimate [τ] of ``scene``'s initial sphere under uniform tension."""
    key = (scene.replace(dt=None), float(max_tension))
    if key not in _DT_CACHE:
        sim = solver.Simulation(scene.replace(dt=None), tension=solver.UniformTension(max_tension),
                                check_stability=False, detect_blowup=False)
        _DT_CACHE[key] = float(sim.dt_stability)
    return _DT_CACHE[key]


def _show(value) -> str:
    """``repr`` of a keyword value as the user would write it (numpy scalars as Python numbers)."""
    return repr(value.item()) if isinstance(value, np.generic) else repr(value)


def _is_real(value) -> bool:
    """A real number (Python or numpy int/float), not a bool, str or complex."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _is_int(value) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))


def _real_kwarg(name: str, value, allowed: str, ok) -> float:
    """``value`` as a float if it is a real number with ``ok(float(value))``, else a ValueError
    ``"<name> = <value> is invalid: allowed is <allowed>"``."""
    if not (_is_real(value) and ok(float(value))):
        raise ValueError(f"{name} = {_show(value)} is invalid: allowed is {allowed}")
    return float(value)


def _int_kwarg(name: str, value, low: int) -> int:
    """``value`` as an int if it is an integer >= ``low`` (bools and floats such as 2.5 or NaN are
    rejected, never truncated)."""
    if not (_is_int(value) and value >= low):
        raise ValueError(f"{name} = {_show(value)} is invalid: allowed is an integer >= {low}")
    return int(value)


def _target_distance(value) -> tuple[float, float]:
    """``target_distance`` (a distance or a (low, high) pair) as (low, high) [l]."""
    allowed = "a distance >= 0 or a (low, high) pair with 0 <= low <= high (finite numbers)"
    if _is_real(value):
        pair = (value, value)
    elif isinstance(value, (tuple, list, np.ndarray)) and len(value) == 2 and all(_is_real(v) for v in value):
        pair = tuple(value)
    else:
        raise ValueError(f"target_distance = {_show(value)} is invalid: allowed is {allowed}")
    lo, hi = float(pair[0]), float(pair[1])
    if not (0 <= lo <= hi and math.isfinite(hi)):
        raise ValueError(f"target_distance = {_show(value)} is invalid: allowed is {allowed}")
    return lo, hi


def _scene_overrides(scene: dict) -> dict:
    """``scene`` (a dict of Scene overrides) checked against the Scene fields."""
    fields = [f.name for f in dataclasses.fields(solver.Scene)]
    unknown = [k for k in scene if k not in fields]
    if unknown:
        raise ValueError(f"scene = {scene!r} is invalid: {', '.join(map(repr, unknown))} "
                         f"{'is not a Scene field' if len(unknown) == 1 else 'are not Scene fields'}; "
                         f"allowed are the solver.Scene fields {', '.join(fields)}")
    return scene


def _reset_target(value) -> np.ndarray:
    """``options["target"]`` as a finite (3,) float64 point [l]."""
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError):
        raw = None
    ok = raw is not None and raw.dtype.kind in "iuf" and raw.shape == (3,)
    target = raw.astype(np.float64) if ok else None
    if not ok or not np.isfinite(target).all():
        shape = "" if raw is None else f" (shape {raw.shape}, dtype {raw.dtype})"
        raise ValueError(f"options['target'] must be 3 finite numbers (an (x, y, z) point [l], shape (3,)), "
                         f"got {value!r}{shape}")
    if np.abs(target).max() > MAX_TARGET_COORD:      # the float32 observation must stay finite and exact-ish
        raise ValueError(f"options['target'] = {target.tolist()} is invalid: allowed are coordinates within "
                         f"±{MAX_TARGET_COORD:g} l")
    return target


class CellMigrationEnv(gym.Env):
    r"""Steer a migrating cell to a target point by choosing its surface-tension pattern.

    The cell is a closed fluid membrane (``solver``; radius R = 10 l, Γ₀ = 1, κ = 1, ξ = 0.5)
    that migrates when its tension is polarized: Γ = Γ₀ − Γ₁ p̂·r̂ moves it along p̂ at
    2Γ₁R/(ξR² + 6ζ_s).  Each action sets the tension pattern for ``substeps`` solver steps.

    **Action** — ``Box(-1, 1, (dim,), float32)``, decoded by an action codec
    (:mod:`cellenv.envs.actions`) into a per-vertex tension field, re-evaluated from the current
    geometry at every solver step (it follows the centroid):

    * ``"polarity"`` (default, dim 3): a = polarity vector p; Γ = Γ₀ − ΔΓ p·r̂ (|p| clipped to 1);
      the cell moves along p at up to 2ΔΓR/(ξR² + 6ζ_s) = 0.2 l/τ (fast preset).
    * ``"harmonics"`` (dim L(L+2), ``codec_options={"degree": L}``, L = 2): coefficients of
      Schmidt-normalised real spherical harmonics l = 1..L; Γ = Γ₀ + ΔΓ Σ a_lm Y_lm (rescaled).
    * ``"patches"`` (dim K, ``codec_options={"n_patches": K}`` or ``{"directions": ...}``, K = 6
      on ±x, ±y, ±z): amplitudes of smooth bumps on fixed directions; Γ = Γ₀ + ΔΓ Σ a_k b_k.

    **Action bound** — every codec guarantees Γ₀ − ΔΓ ≤ Γ_i ≤ Γ₀ + ΔΓ on every vertex; ΔΓ =
    ``max_delta`` (default 0.5, must be < Γ₀), so Γ ∈ [0.5, 1.5] > 0.  Entries outside [−1, 1]
    are clipped; a wrong shape or NaN/inf raises :class:`cellenv.envs.actions.InvalidActionError`.

    **Observation** — ``Dict`` (``observation_mode="dict"``, float32):

    * ``centroid`` (3,): volume centroid [l], starts near the origin;
    * ``shape`` (K,): distances from the centroid to the surface along K fixed lab directions
      (``n_shape_directions``, default 162 = a level-2 icosphere's vertices), divided by the
      initial radius R (a sphere of radius R gives ones); fixed size whatever the vertex count;
    * ``target`` (3,): target minus centroid [l].

    ``observation_mode="flat"``: one ``Box((3 + K + 3,), float32)`` = ``[centroid, shape,
    target]``, identical to ``gymnasium.spaces.flatten`` of the dict observation.

    **Reward** — ``(d_prev − d)/R − action_cost · effort · Δt``: d the centroid–target distance,
    Δt the simulated time of the step [τ], effort = mean over vertices of ((Γ_i − Γ₀)/ΔΓ)² ∈ [0, 1]
    (|p|²/3 for the polarity codec).  Default ``action_cost`` 0.01: full-strength steering earns
    ≈ 0.02/τ of progress and pays ≈ 0.0033/τ.

    **Episode** — ``reset(seed=...)`` draws, from ``self.np_random``, a small smooth shape
    perturbation (relative RMS ``initial_perturbation`` = 0.02, harmonics l = 2..4) and a target
    at distance U(``target_distance``) = U(8, 12) l in a uniformly random 3D direction from the
    initial centroid (``options={"target": xyz}`` fixes it).  ``terminated`` when the distance
    drops below ``target_radius`` (1 l).  ``truncated`` at ``max_episode_steps`` (registered: 400
    actions = 80 τ; TimeLimit) or when the solver fails: ``info["failure"]`` (reason, message,
    step, time, diagnostics) then describes it and the observation is the last valid state
    (``step()`` then raises ``ResetNeeded`` until ``reset()``).  The scripted polarity controller
    (:mod:`cellenv.envs.baseline`) reaches the target on 20/20 seeds in 45.8 τ (229 actions, at most
    273) on average; a zero action never moves the cell (0/20).

    **Presets** (:mod:`cellenv.envs.presets`) — ``"fast"`` (642 vertices, no viscosity, dt = 0.8×
    the stability estimate, made 0.05 τ so that 4 substeps make the action) for RL; ``"draft"`` (162
    vertices, explicit, 2 substeps of 0.1 τ) the cheap end; ``"accurate"`` (2562 vertices, η_s = ζ_s
    = 1, the semi-implicit stepper at dt = 0.2 τ ≈ 37× the explicit estimate, 1 substep) for analysis.
    Their accuracy and env steps/s: docs/guide/steer.md ("Presets: what each gives up").  Each action lasts exactly
    ``action_period`` = 0.2 τ: ``substeps`` = ceil(action_period/dt) equal steps of action_period/substeps
    (≤ the preset's or the given ``dt``); with ``substeps`` given, an action lasts ``substeps`` × dt.

    Other keyword arguments: ``codec`` (name or :class:`~cellenv.envs.actions.ActionCodec`),
    ``codec_options`` (dict), ``max_delta`` (ΔΓ), ``scene`` (dict of ``solver.Scene`` overrides
    applied to the preset's, or a Scene used as the base; its Γ₁ is ignored), ``level``, ``dt``
    (explicit step, also read from ``scene``; above the stability estimate it warns with
    ``solver.StabilityWarning`` and the episode will usually end with a failure), ``dt_safety``,
    ``substeps``, ``action_period``, ``target_distance`` (a distance or a (low, high) range),
    ``target_radius``, ``initial_perturbation``, ``n_shape_directions``, ``observation_mode``,
    ``action_cost``,
    ``diagnostics_every`` (put ``info["diagnostics"]`` every k steps; 0 = only on reset, on
    reaching the target and on a failure; the env does not see the TimeLimit
    wrapper's truncation, use ``env.unwrapped.diagnostics()`` there), ``info_arrays`` and
    ``exact_velocities`` (see info), ``render_mode`` (``"rgb_array"``),
    ``render_size`` ((height, width), default (256, 256)).  Every keyword is checked up front: a
    bad one raises ``ValueError`` naming it, its value and what is allowed (numbers must be real
    numbers, not strings; integers must be integers, 2.5 or NaN is never truncated; flags must be
    bools; ``scene`` keys must be ``solver.Scene`` fields).  ``reset(options=...)`` takes only
    ``"target"`` (an (x, y, z) point).

    **info** (reset and every step) — ``time`` [τ], ``sim_step``, ``centroid`` (3,),
    ``target`` (3,), ``distance``, ``is_success``, ``reward_terms`` (step only: a dict name → float
    whose values sum to the reward) (all copies); ``diagnostics`` (dict of
    ``sim.diagnostics()``, see ``diagnostics_every``); ``failure`` only after a solver failure.
    With ``info_arrays=True`` (or after ``env.unwrapped.request_info_arrays()``, which the
    recording wrapper calls) also the per-step arrays ``vertices`` (N, 3) float64, ``faces``
    (F, 3) int64, ``tension`` (N,) Γ_i and ``velocities`` (N, 3); they are left out by default,
    since a policy never reads them and copying them costs env throughput.  The episode is the
    same bits either way.  ``velocities`` is the membrane velocity of the last solver substep
    (the one that substep computed and moved with, evaluated one dt before ``vertices``; no new
    solve); ``exact_velocities=True`` gives the velocity at the returned positions instead, for
    one extra force evaluation (explicit) or viscous solve per step.
    The solver objects are ``env.unwrapped.scene`` and ``env.unwrapped.sim``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, preset: str = "fast", codec="polarity", codec_options: dict | None = None, *,
                 scene=None, level: int | None = None, dt: float | None = None, dt_safety: float | None = None,
                 substeps: int | None = None, action_period: float | None = None, max_delta: float = 0.5,
                 target_distance=(8.0, 12.0), target_radius: float = 1.0, initial_perturbation: float = 0.02,
                 n_shape_directions: int = 162, observation_mode: str = "dict", action_cost: float = 0.01,
                 diagnostics_every: int = 0, exact_velocities: bool = False, info_arrays: bool = False,
                 render_mode: str | None = None, render_size=(256, 256)):
        super().__init__()
        cfg = env_preset(preset)
        self.preset = preset

        # scene ------------------------------------------------------------------------------
        if isinstance(scene, solver.Scene):
            base = scene
        else:
            overrides = dict(cfg["scene"])
            if scene is not None:
                if not isinstance(scene, dict):
                    raise TypeError(f"scene must be a dict of Scene overrides or a solver.Scene, got "
                                    f"{type(scene).__name__}")
                overrides.update(_scene_overrides(scene))
            base = solver.preset("migration", **overrides)
        if dt is None and base.dt is not None:        # a dt given through the scene counts as the dt kwarg
            dt = base.dt
        if level is not None:
            base = base.replace(level=level)
        if base.geometry != "sphere":
            raise ValueError(f"Scene.geometry = {base.geometry!r} is invalid for CellMigration: allowed is 'sphere'")
        base = base.replace(gamma1=0.0, dt=None)

        # action codec -----------------------------------------------------------------------
        if codec_options is not None and not (isinstance(codec_options, Mapping)
                                              and all(isinstance(k, str) for k in codec_options)):
            raise ValueError(f"codec_options = {codec_options!r} is invalid: allowed is None or a dict of "
                             f"keyword options of the codec (e.g. {{'degree': 2}} for harmonics, "
                             f"{{'n_patches': 6}} for patches)")
        self.codec: ActionCodec = make_codec(codec, **({} if isinstance(codec, ActionCodec) else
                                                       {"gamma0": base.gamma0, "max_delta": max_delta,
                                                        **(codec_options or {})}))
        self.action_space = self.codec.action_space

        # time step --------------------------------------------------------------------------
        announce_if_cold()                            # one line on stderr if numba is about to compile
        self.dt_stability = stability_estimate(base, self.codec.gamma0 + self.codec.max_delta)
        period = cfg["action_period"] if action_period is None else \
            _real_kwarg("action_period", action_period, "a number > 0 [τ]", lambda x: math.isfinite(x) and x > 0)
        semi = base.stepper == "semi-implicit"
        if dt is None:
            if semi and dt_safety is None and cfg.get("semi_steps_per_action"):
                # the semi-implicit stepper is stable far above the explicit limit (docs/theory/numerics.md §3.2)
                dt = period / cfg["semi_steps_per_action"]
            else:
                safety = cfg["dt_safety"] if dt_safety is None else \
                    _real_kwarg("dt_safety", dt_safety, "0 < dt_safety <= 1", lambda x: 0 < x <= 1)
                dt = safety * self.dt_stability
        else:
            dt = _real_kwarg("dt", dt, "a finite number > 0 [τ]", lambda x: math.isfinite(x) and x > 0)
            if dt > self.dt_stability and not semi:
                warnings.warn(f"dt = {dt:g} exceeds the explicit stability estimate {self.dt_stability:.4g} "
                              f"of this scene; episodes will likely end early with info['failure']",
                              StabilityWarning, stacklevel=2)
        if substeps is None:
            # an action lasts exactly action_period: the fewest substeps of at most dt, of equal length
            substeps = max(cfg.get("min_substeps", 1), math.ceil(period / dt - 1e-9))
            dt = period / substeps
        self.scene: solver.Scene = base.replace(dt=dt)
        self.substeps = _int_kwarg("substeps", substeps, 1)

        # task -------------------------------------------------------------------------------
        self.target_distance = _target_distance(target_distance)
        self.target_radius = _real_kwarg("target_radius", target_radius, "a number > 0 [l]",
                                         lambda x: math.isfinite(x) and x > 0)
        self.initial_perturbation = _real_kwarg("initial_perturbation", initial_perturbation,
                                                "0 <= x < 0.3 (relative RMS)", lambda x: 0 <= x < 0.3)
        self.action_cost = _real_kwarg("action_cost", action_cost, "a number >= 0",
                                       lambda x: math.isfinite(x) and x >= 0)
        if not isinstance(exact_velocities, (bool, np.bool_)):
            raise ValueError(f"exact_velocities = {_show(exact_velocities)} is invalid: allowed is True or False")
        self.exact_velocities = bool(exact_velocities)
        if not isinstance(info_arrays, (bool, np.bool_)):
            raise ValueError(f"info_arrays = {_show(info_arrays)} is invalid: allowed is True or False")
        #: put the per-step arrays (vertices, faces, tension, velocities) into ``info`` (opt-in)
        self.info_arrays = bool(info_arrays)
        self.diagnostics_every = _int_kwarg("diagnostics_every", diagnostics_every, 0)

        # observation ------------------------------------------------------------------------
        self.radius = float(self.scene.radius)
        self.shape_descriptor = ShapeDescriptor(_int_kwarg("n_shape_directions", n_shape_directions, 1),
                                                self.radius)
        k = self.shape_descriptor.n_directions
        inf = np.float32(np.inf)
        self.dict_observation_space = spaces.Dict({
            "centroid": spaces.Box(-inf, inf, shape=(3,), dtype=np.float32),
            "shape": spaces.Box(np.float32(0.0), inf, shape=(k,), dtype=np.float32),
            "target": spaces.Box(-inf, inf, shape=(3,), dtype=np.float32),
        })
        if observation_mode not in OBSERVATION_MODES:
            raise ValueError(f"observation_mode = {observation_mode!r} is invalid: allowed are {OBSERVATION_MODES}")
        self.observation_mode = observation_mode
        if observation_mode == "flat":
            low = np.concatenate([np.full(3, -np.inf), np.zeros(k), np.full(3, -np.inf)]).astype(np.float32)
            self.observation_space = spaces.Box(low, np.full(k + 6, np.inf, dtype=np.float32), dtype=np.float32)
        else:
            self.observation_space = self.dict_observation_space

        # rendering --------------------------------------------------------------------------
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode = {render_mode!r} is invalid: allowed are "
                             f"{self.metadata['render_modes']} or None")
        self.render_mode = render_mode
        if not (isinstance(render_size, (tuple, list)) and len(render_size) == 2
                and all(_is_int(v) and v >= 8 for v in render_size)):
            raise ValueError(f"render_size = {render_size!r} is invalid: allowed is (height, width) with both "
                             f"integers >= 8 [pixels]")
        self.render_size = (int(render_size[0]), int(render_size[1]))

        self._base_mesh = solver.build_mesh(self.scene)
        norms = np.linalg.norm(self._base_mesh.vertices, axis=1)
        self._unit = self._base_mesh.vertices / norms[:, None]
        self.sim: solver.Simulation | None = None
        self._failure = None

    # -- episode ------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode; ``options={"target": (x, y, z)}`` fixes the target [l] (the only option).

        The options are checked by :meth:`_reset_options`, the simulation is built by
        :meth:`_new_simulation` and the info finished by :meth:`_task_info` (the subclass hooks)."""
        fixed = self._reset_options(options)
        super().reset(seed=seed)
        rng = self.np_random
        # a smooth random shape perturbation (harmonics l = 2..4, unit RMS over the vertices)
        g = real_harmonics(self._unit, 4)[:, 3:] @ rng.standard_normal(21)
        g /= max(float(np.sqrt(np.mean(g * g))), 1e-12)
        X = self._base_mesh.vertices * (1.0 + self.initial_perturbation * g)[:, None]
        mesh = self._base_mesh.with_vertices(X)
        self.sim = self._new_simulation(mesh, rng, fixed)
        self._faces = np.asarray(self.sim.faces)
        self.shape_descriptor.reset()
        self._centroid = self.sim.centroid           # the volume centroid the solver's geometry pass computed
        direction = rng.standard_normal(3)
        direction /= np.linalg.norm(direction)
        distance = rng.uniform(*self.target_distance)
        target = self._centroid + distance * direction if fixed["target"] is None else fixed["target"]
        self.target = target
        self.start = self._centroid.copy()
        self._distance = float(np.linalg.norm(self.target - self._centroid))
        self._failure = None
        self._steps = 0
        self._path = [self._centroid.copy()]
        self._start_task(rng, fixed)
        info = self._info(diagnostics=True)
        return self._observation(), self._task_info(info)

    # -- reset hooks (overridden by the task variants) -------------------------------------------
    def _reset_options(self, options) -> dict:
        """``options`` checked (a ValueError naming a bad key or value) and parsed: ``{"target":
        (3,) point or None}`` (subclasses add their keys)."""
        options = checked_reset_options(options, RESET_OPTIONS, " (options['target']: an (x, y, z) point [l])")
        return {"target": _reset_target(options["target"]) if "target" in options else None}

    def _new_simulation(self, mesh, rng, fixed: dict) -> solver.Simulation:
        """The episode's simulation on the perturbed ``mesh``; ``rng`` is ``self.np_random`` (draws
        here come after the shape perturbation, before the target), ``fixed`` the parsed options."""
        return solver.Simulation(self.scene, mesh=mesh, tension=self.codec.decode(np.zeros(self.codec.dim)),
                                 check_stability=False)

    def _start_task(self, rng, fixed: dict) -> None:
        """Draw the rest of the episode's task (after the target; ``rng`` is ``self.np_random``,
        ``fixed`` the parsed options), before the reset's info and observation.  Nothing here."""

    def step(self, action):
        """One action: :meth:`_apply_action`, ``substeps`` solver steps, :meth:`_after_step`, the
        observation (:meth:`_observation`), :meth:`_is_terminated`, the reward and its terms
        (:meth:`_reward`; here progress/R − ``action_cost`` · :meth:`_action_effort` · Δt +
        :meth:`_terminal_bonus`) and the info (:meth:`_task_info`).  Subclasses override those
        hooks, not this method."""
        if self.sim is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        if self._failure is not None:
            raise gym.error.ResetNeeded("the episode was truncated by a solver failure "
                                        f"({self._failure['reason']}); call reset()")
        applied = self._apply_action(action)
        sim = self.sim
        t0 = sim.time
        velocities = None
        arrays = self.info_arrays
        try:
            with np.errstate(all="ignore"):
                velocities = self._run_substeps(sim, arrays and not self.exact_velocities)
        except solver.SolverError as err:
            self._failure = err.as_dict()
            velocities = None
        self._steps += 1
        X = np.asarray(sim.vertices)
        self._faces = np.asarray(sim.faces)          # remeshing (Scene.remesh) may have changed them
        if arrays and velocities is not None and velocities.shape != X.shape:
            velocities = None                        # a remesh during the last substep: recompute
        self._centroid = sim.centroid                # the volume centroid of the step's last geometry pass
        self._path.append(self._centroid.copy())
        self._after_step()
        gap = self.target - self._centroid
        distance = math.sqrt(gap.dot(gap))           # np.linalg.norm's own sum and root, without its checks
        effort, tension = self._action_effort(applied, X)
        truncated = self._failure is not None
        obs = self._observation()
        terminated = bool(self._is_terminated(distance, truncated))
        reward, terms = self._reward(distance, effort, sim.time - t0, terminated)
        self._distance = distance
        want_diag = terminated or truncated or (self.diagnostics_every > 0
                                                and self._steps % self.diagnostics_every == 0)
        info = self._info(diagnostics=want_diag, tension=tension, velocities=velocities)
        info["reward_terms"] = terms
        if self._failure is not None:
            info["failure"] = self._failure
        return obs, float(reward), terminated, bool(truncated), self._task_info(info)

    # -- step hooks (overridden by the task variants) --------------------------------------------
    def _apply_action(self, action):
        """Decode ``action`` (validating it) and put it on the simulation; returns what
        :meth:`_action_effort` needs (here the codec's tension field, set as the whole tension)."""
        field = self.codec.decode(action)
        self.sim.set_tension(field)
        return field

    def _action_effort(self, applied, X: np.ndarray) -> tuple[float, np.ndarray | None]:
        """(effort ∈ [0, 1], the tension Γ_i for the info or None to read it there) after the
        step; ``applied`` is :meth:`_apply_action`'s result, ``X`` the vertices.  Here effort =
        mean(((Γ_i − Γ₀)/ΔΓ)²) of the whole tension."""
        tension = self.sim.tension_values
        effort = 0.0
        if self.codec.max_delta > 0:
            effort = float(mean_square_deviation(tension, self.codec.gamma0, self.codec.max_delta))
        return effort, tension

    def _run_substeps(self, sim: solver.Simulation, want_velocity: bool) -> np.ndarray | None:
        """The solver steps of one action (here ``substeps`` steps of ``scene.dt``); returns the
        velocity the last substep moved with if ``want_velocity`` (no new solve), else None."""
        if not want_velocity:
            sim.step(self.substeps)
            return None
        if self.substeps > 1:
            sim.step(self.substeps - 1)
        velocities = sim.velocities          # the last substep's own velocity: step(1) reuses the cache
        sim.step(1)
        return velocities

    def _after_step(self) -> None:
        """Called after the solver steps of an action, once the centroid is updated (before the
        observation and the reward).  Nothing here."""

    def _is_terminated(self, distance: float, truncated: bool) -> bool:
        """``terminated`` of the step; ``distance`` is the new centroid–target distance [l].
        Here: the target is reached (distance < ``target_radius``)."""
        return distance < self.target_radius

    def _reward(self, distance: float, effort: float, duration: float, terminated: bool) -> tuple[float, dict]:
        """(reward, reward_terms) of the step: the terms (a dict name → float, in the order they
        are added) sum to the reward.  ``distance`` is the new distance (``self._distance`` still
        the previous one), ``effort`` :meth:`_action_effort`'s, ``duration`` the simulated time of
        the step [τ].  Here: ``progress`` (d_prev − d)/R, ``action_cost`` −cost·effort·Δt and
        ``success_bonus`` (:meth:`_terminal_bonus` on reaching the target, else 0)."""
        progress = (self._distance - distance) / self.radius
        cost = self.action_cost * effort * duration
        reward = progress - cost
        bonus = self._terminal_bonus() if terminated else None
        if bonus is not None:
            reward += bonus
        return reward, {"progress": float(progress), "action_cost": float(-cost),
                        "success_bonus": 0.0 if bonus is None else float(bonus)}

    def _terminal_bonus(self) -> float | None:
        """Reward added on the step that reaches the target; None: no bonus (here)."""
        return None

    def _task_info(self, info: dict) -> dict:
        """The info of reset and step as returned (task variants add their keys)."""
        return info

    # -- observation and info ------------------------------------------------------------------
    def _observation(self):
        X = np.asarray(self.sim.vertices)
        shape = self.shape_descriptor.descriptor(X, self._faces, self._centroid)
        if self.observation_mode == "flat":             # [centroid, shape, target], cast to float32 in place
            k = shape.shape[0]
            flat = np.empty(k + 6, dtype=np.float32)
            flat[:3] = self._centroid
            flat[3:3 + k] = shape
            flat[3 + k:] = self.target - self._centroid
            return flat
        return {"centroid": self._centroid.astype(np.float32), "shape": shape.astype(np.float32),
                "target": (self.target - self._centroid).astype(np.float32)}

    def _current_velocities(self) -> np.ndarray:
        try:
            with np.errstate(all="ignore"):
                return self.sim.velocities
        except solver.SolverError:            # e.g. a viscous solve that fails on a broken state
            return np.full((self.sim.mesh.n_vertices, 3), np.nan)

    def request_info_arrays(self, on: bool = True) -> None:
        """Put (``on``) or leave out the per-step arrays ``vertices``, ``faces``, ``tension`` and
        ``velocities`` of ``info`` from the next ``reset``/``step`` on (the ``info_arrays`` keyword;
        recorders call this)."""
        self.info_arrays = bool(on)

    def _info(self, diagnostics: bool, tension=None, velocities=None) -> dict:
        sim = self.sim
        info = {}
        if self.info_arrays:
            info["vertices"] = np.array(sim.vertices)
            info["faces"] = self._faces.copy()
            info["tension"] = sim.tension_values if tension is None else tension
            info["velocities"] = self._current_velocities() if velocities is None else velocities
        info |= {
            "time": float(sim.time),
            "sim_step": int(sim.step_count),
            "centroid": self._centroid.copy(),
            "target": self.target.copy(),
            "distance": self._distance,
            "is_success": bool(self._distance < self.target_radius),
        }
        if diagnostics:
            info["diagnostics"] = self.diagnostics()
        return info

    def diagnostics(self) -> dict:
        """``sim.diagnostics()`` of the current state (≈ 0.4 ms at 642 vertices)."""
        with np.errstate(all="ignore"):
            return self.sim.diagnostics()

    def flatten_observation(self, obs: dict) -> np.ndarray:
        """The flat variant of a dict observation ([centroid, shape, target], float32)."""
        return spaces.flatten(self.dict_observation_space, obs).astype(np.float32)

    # -- rendering ----------------------------------------------------------------------------
    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' to make()")
            return None
        if self.sim is None:
            raise gym.error.ResetNeeded("call reset() before render()")
        from cellenv.envs.render import render_cell
        return render_cell(np.asarray(self.sim.vertices), self._faces, self.sim.tension_values,
                           tension_range=self.codec.bounds, target=self.target, start=self.start,
                           path=np.asarray(self._path), centroid=self._centroid, radius=self.radius,
                           size=self.render_size, walls=self.sim.walls)

    def close(self):
        self.sim = None
