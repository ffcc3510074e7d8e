"""Scripted baselines for ``cellenv/FlowNavigation-v0`` and a seed-by-seed evaluator.

* :class:`RandomController` — uniform random polarity actions;
* :class:`AimController` — CellMigration-v0's scripted controller: polarity = unit vector at the
  target (it ignores the flow);
* :class:`DriftCompensatingController` — estimates the flow as the mean over the last ``window``
  actions of (observed centroid velocity − v_max · polarity), then picks the full-strength
  polarity whose velocity plus the predicted drift points straight at the target, as fast as
  possible (the optimum for a known uniform drift).

    python -m cellenv.envs.flow_baseline --seeds 10000:10020        # all three, a table
"""
from __future__ import annotations

import time
from collections import deque

import numpy as np


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else np.zeros_like(v)


class RandomController:
    """Uniform random actions in [−1, 1]^dim from its own seeded generator."""

    def __init__(self, dim: int = 3, seed: int = 0):
        self.dim, self.seed = int(dim), int(seed)
        self.rng = np.random.default_rng(self.seed)

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(self.seed if seed is None else (self.seed, int(seed)))

    def __call__(self, obs) -> np.ndarray:
        return self.rng.uniform(-1.0, 1.0, self.dim).astype(np.float32)


class AimController:
    """Polarity = ``gain`` × unit vector toward the target (dict observations)."""

    def __init__(self, gain: float = 1.0):
        self.gain = float(gain)

    def reset(self, seed: int | None = None) -> None:
        pass

    def __call__(self, obs) -> np.ndarray:
        return np.clip(self.gain * _unit(np.asarray(obs["target"], dtype=np.float64)), -1, 1).astype(np.float32)


def compensating_polarity(target: np.ndarray, drift: np.ndarray, top_speed: float) -> np.ndarray:
    """The polarity p (|p| ≤ 1) whose ground velocity v_max p + u points at ``target`` fastest.

    v_max p = s t̂ − u with s = t̂·u + sqrt((t̂·u)² − |u|² + v_max²) (the largest s with
    |v_max p| = v_max); if no such s > 0 exists (a drift faster than v_max against the target),
    p = t̂, which maximises the progress rate t̂·(v_max p + u).
    """
    t = _unit(np.asarray(target, dtype=np.float64))
    u = np.asarray(drift, dtype=np.float64)
    tu = float(t @ u)
    disc = tu * tu - float(u @ u) + top_speed * top_speed
    if disc <= 0 or not np.isfinite(disc):
        return t
    s = tu + np.sqrt(disc)
    if s <= 0:
        return t
    p = (s * t - u) / top_speed
    n = float(np.linalg.norm(p))
    return p / n if n > 1 else p


class DriftCompensatingController:
    """Aim the polarity at the target minus the drift estimated from the last ``window`` actions.

    ``top_speed`` v_max [l/τ] (``env.unwrapped.top_speed``; 0.2 in the fast preset).  Each call
    adds the sample ``velocity − v_max · last_action`` (dict observation) to the estimate, except
    at the first call of an episode, when both are zeros.
    """

    def __init__(self, top_speed: float, window: int = 5):
        self.top_speed, self.window = float(top_speed), int(window)
        self.samples: deque = deque(maxlen=self.window)
        self.first = True

    def reset(self, seed: int | None = None) -> None:
        self.samples.clear()
        self.first = True

    @property
    def drift(self) -> np.ndarray:
        return np.mean(self.samples, axis=0) if self.samples else np.zeros(3)

    def __call__(self, obs) -> np.ndarray:
        if not self.first:
            v = np.asarray(obs["velocity"], dtype=np.float64)
            p = np.asarray(obs["last_action"], dtype=np.float64)[:3]
            n = float(np.linalg.norm(p))
            self.samples.append(v - self.top_speed * (p / n if n > 1 else p))
        self.first = False
        return compensating_polarity(np.asarray(obs["target"]), self.drift, self.top_speed).astype(np.float32)


def play_episode(env, controller, seed: int):
    """Play one episode of ``controller`` (``controller.reset(seed)`` first, if it has one) from
    ``env.reset(seed=seed)``; returns (the reset's info, the last step's info, the return, the number of
    actions, the ``time.perf_counter()`` at the start)."""
    t0 = time.perf_counter()
    if hasattr(controller, "reset"):
        controller.reset(seed)
    obs, first = env.reset(seed=int(seed))
    info, total, steps = first, 0.0, 0
    while True:
        obs, reward, terminated, truncated, info = env.step(controller(obs))
        total += reward
        steps += 1
        if terminated or truncated:
            break
    return first, info, total, steps, t0


def episode_record(seed: int, info: dict, total: float, steps: int, t0: float, **extra) -> dict:
    """The per-episode row of the task baselines: ``seed``, ``success``, ``steps``, ``time`` [τ],
    ``return``, ``final_distance``, ``extra``, ``failure`` (reason or None), ``wall_s``."""
    failure = info.get("failure")
    return {"seed": int(seed), "success": bool(info["is_success"]), "steps": steps, "time": float(info["time"]),
            "return": float(total), "final_distance": float(info["distance"]), **extra,
            "failure": None if failure is None else failure["reason"], "wall_s": time.perf_counter() - t0}


def run_episode(env, controller, seed: int) -> dict:
    """One episode; returns ``seed``, ``success``, ``steps``, ``time`` [τ], ``return``,
    ``final_distance``, ``flow_speed`` (|U₀|/v_max), ``failure`` (reason or None), ``wall_s``."""
    _, info, total, steps, t0 = play_episode(env, controller, seed)
    return episode_record(seed, info, total, steps, t0,
                          flow_speed=float(np.linalg.norm(info["flow_drift"]) / env.unwrapped.top_speed))


def summarize(episodes: list[dict]) -> dict:
    """Success rate, mean time/steps to success (over successes; None if none), mean ± std of the return."""
    ok = [e for e in episodes if e["success"]]
    returns = [e["return"] for e in episodes]
    return {"success_rate": len(ok) / len(episodes), "n_success": len(ok), "n": len(episodes),
            "mean_time_to_success": float(np.mean([e["time"] for e in ok])) if ok else None,
            "mean_steps_to_success": float(np.mean([e["steps"] for e in ok])) if ok else None,
            "mean_return": float(np.mean(returns)), "std_return": float(np.std(returns)),
            "failures": sum(e["failure"] is not None for e in episodes), "episodes": episodes}


def evaluate_episodes(env_id: str, run, controller, seeds, env=None, **env_kwargs) -> dict:
    """:func:`summarize` of ``run(env, controller, seed)`` once per seed on ``env`` (default
    ``gymnasium.make(env_id, **env_kwargs)``, closed afterwards)."""
    import gymnasium as gym

    import cellenv  # noqa: F401

    own = env is None
    if own:
        env = gym.make(env_id, **env_kwargs)
    try:
        return summarize([run(env, controller, s) for s in seeds])
    finally:
        if own:
            env.close()


def evaluate(controller, seeds, env=None, **env_kwargs) -> dict:
    """Run ``controller`` once per seed on ``env`` (default ``gymnasium.make(FlowNavigation-v0, **env_kwargs)``)."""
    return evaluate_episodes("cellenv/FlowNavigation-v0", run_episode, controller, seeds, env, **env_kwargs)


def print_table(make, names, evaluate, seeds, env, json_path=None, width: int = 13, runner=None,
                env_id=None, env_kwargs=None, workers=None) -> dict:
    """Evaluate each controller of ``names`` over ``seeds``: with ``runner`` (a
    :class:`~cellenv.envs.baseline_cli.Runner`) over worker processes (:func:`~cellenv.envs.baseline_cli.run_seeds`
    of ``env_id``/``env_kwargs``; ``workers`` 1 = in this process on ``env``), else with ``make[name]()``
    and ``evaluate(controller, seeds, env=env)``; print a line per controller (success, mean time to
    success, return ± std over seeds, failures, wall time), close ``env``, write the results to
    ``json_path`` if given; returns ``{name: summary}``."""
    import json

    from cellenv.envs.baseline_cli import run_seeds
    results = {}
    for name in names:
        t0 = time.perf_counter()
        if runner is not None:
            r = summarize(run_seeds(runner, env_id, env_kwargs or {}, name, seeds, workers=workers, env=env))
        else:
            r = evaluate(make[name](), seeds, env=env)
        r["wall_s"] = time.perf_counter() - t0
        results[name] = r
        ttt = "—" if r["mean_time_to_success"] is None else f"{r['mean_time_to_success']:.1f} τ"
        print(f"{name:{width}s} success {r['n_success']}/{r['n']}  mean time to success {ttt:>9s}  "
              f"return {r['mean_return']:+.3f} ± {r['std_return']:.3f}  failures {r['failures']}  "
              f"({r['wall_s']:.0f} s)", flush=True)
    if env is not None:
        env.close()
    if json_path:
        with open(json_path, "w") as fh:
            json.dump(results, fh, indent=1)
    return results


CONTROLLERS = {"random": "uniform random actions (RandomController)",
               "aim": "point the polarity at the target, ignoring the flow (AimController)",
               "compensating": "estimate the drift and cancel it (DriftCompensatingController)"}


def make_controller(name: str, env):
    """A fresh controller by its :data:`CONTROLLERS` name for ``env``."""
    if name == "random":
        return RandomController(3)
    if name == "aim":
        return AimController()
    return DriftCompensatingController(env.unwrapped.top_speed)


def main(argv=None) -> int:
    from cellenv.envs.baseline_cli import Runner, baseline_parser, parse_fraction, parse_fraction_range

    p = baseline_parser("cellenv.envs.flow_baseline", "Evaluate the scripted FlowNavigation-v0 baselines.", CONTROLLERS,
                        "random,aim,compensating")
    p.add_argument("--shear-fraction", type=parse_fraction, default=0.0, help="0..1 (default 0)")
    p.add_argument("--flow-fraction", type=parse_fraction_range, default=(0.5, 0.8),
                   help="LOW:HIGH drift speed range [v_max], 0 <= LOW <= HIGH <= 1 (default 0.5:0.8)")
    a = p.parse_args(argv)
    kwargs = {"preset": a.preset, "shear_fraction": a.shear_fraction, "flow_fraction": a.flow_fraction}
    print_table(None, a.controllers, None, a.seeds, None, json_path=a.json, runner=Runner(make_controller, run_episode),
                env_id="cellenv/FlowNavigation-v0", env_kwargs=kwargs, workers=a.workers)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
