"""Scripted baseline for ``cellenv/CellMigration-v0``: point the polarity at the target.

:class:`PolarityController` maps an observation to a polarity action ``gain · t̂`` (t̂ = the
unit vector from the centroid to the target, clipped to norm 1), which drives the cell straight at
the target at up to 0.2 l/τ.  :func:`evaluate_controller` runs any controller over a list of
seeds and reports the success rate and the mean time-to-target::

    from cellenv.envs.baseline import PolarityController, evaluate_controller
    result = evaluate_controller(PolarityController(), seeds=range(20))
    print(result["success_rate"], result["mean_time_to_target"])
"""
from __future__ import annotations

import time

import numpy as np


class PolarityController:
    """Action = ``gain`` × unit vector toward the target (polarity codec).

    Works on dict observations and on the flat variant (the target is its last 3 entries).
    """

    def __init__(self, gain: float = 1.0):
        self.gain = float(gain)

    def __call__(self, obs) -> np.ndarray:
        t = np.asarray(obs["target"] if isinstance(obs, dict) else np.asarray(obs)[-3:], dtype=np.float64)
        n = float(np.linalg.norm(t))
        if n == 0.0:
            return np.zeros(3, dtype=np.float32)
        return np.clip(self.gain * t / n, -1.0, 1.0).astype(np.float32)


class ZeroController:
    """Always the zero action (uniform tension Γ₀): the cell does not migrate."""

    def __init__(self, dim: int = 3):
        self.dim = int(dim)

    def __call__(self, obs) -> np.ndarray:
        return np.zeros(self.dim, dtype=np.float32)


def run_episode(env, controller, seed: int | None = None) -> dict:
    """One episode of ``controller`` (a callable obs -> action) in ``env`` (a gymnasium env).

    Returns ``success``, ``steps``, ``time`` (simulated τ at the end), ``return``,
    ``final_distance``, ``failure`` (reason or None) and ``wall_s``.
    """
    t0 = time.perf_counter()
    obs, info = env.reset(seed=seed)
    total, steps = 0.0, 0
    while True:
        obs, reward, terminated, truncated, info = env.step(controller(obs))
        total += reward
        steps += 1
        if terminated or truncated:
            break
    failure = info.get("failure")
    return {"seed": seed, "success": bool(terminated), "steps": steps, "time": float(info["time"]),
            "return": float(total), "final_distance": float(info["distance"]),
            "failure": None if failure is None else failure["reason"], "wall_s": time.perf_counter() - t0}


def evaluate_controller(controller=None, seeds=range(20), env=None, **env_kwargs) -> dict:
    """Run ``controller`` (default :class:`PolarityController`) once per seed.

    ``env``: an env to reuse (default ``gymnasium.make("cellenv/CellMigration-v0", **env_kwargs)``).
    Returns ``success_rate``, ``mean_time_to_target`` and ``mean_steps_to_target`` (over the
    successful episodes; NaN if none), ``mean_return`` and the per-seed ``episodes``.
    """
    import gymnasium as gym

    import cellenv  # noqa: F401  (registers the env)

    controller = PolarityController() if controller is None else controller
    own = env is None
    if own:
        env = gym.make("cellenv/CellMigration-v0", **env_kwargs)
    try:
        episodes = [run_episode(env, controller, seed=int(s)) for s in seeds]
    finally:
        if own:
            env.close()
    ok = [e for e in episodes if e["success"]]
    nan = float("nan")
    return {
        "success_rate": len(ok) / len(episodes) if episodes else nan,
        "mean_time_to_target": float(np.mean([e["time"] for e in ok])) if ok else nan,
        "mean_steps_to_target": float(np.mean([e["steps"] for e in ok])) if ok else nan,
        "mean_return": float(np.mean([e["return"] for e in episodes])) if episodes else nan,
        "episodes": episodes,
    }


CONTROLLERS = {"polarity": "point the polarity at the target (PolarityController)",
               "zero": "always the zero action (ZeroController)"}


def make_controller(name: str, env=None):
    """A fresh controller by its :data:`CONTROLLERS` name."""
    return {"polarity": PolarityController, "zero": ZeroController}[name]()


def _run(env, controller, seed):
    return run_episode(env, controller, seed=int(seed))


def main(argv=None) -> int:
    import json

    from cellenv.envs.baseline_cli import Runner, baseline_parser, run_seeds

    p = baseline_parser("cellenv.envs.baseline", "Evaluate the scripted baselines of CellMigration-v0.", CONTROLLERS, "polarity",
                        default_seeds="20")
    p.add_argument("--zero", action="store_true", help="evaluate the zero action (same as --controllers zero)")
    a = p.parse_args(argv)
    names = ["zero"] if a.zero else a.controllers
    seeds = a.seeds
    out = {}
    for name in names:
        episodes = run_seeds(Runner(make_controller, _run), "cellenv/CellMigration-v0", {"preset": a.preset},
                             name, seeds, workers=a.workers)
        ok = [e for e in episodes if e["success"]]
        nan = float("nan")
        res = {"success_rate": len(ok) / len(episodes),
               "mean_time_to_target": float(np.mean([e["time"] for e in ok])) if ok else nan,
               "mean_steps_to_target": float(np.mean([e["steps"] for e in ok])) if ok else nan,
               "mean_return": float(np.mean([e["return"] for e in episodes])), "episodes": episodes}
        out[name] = res
        print(f"{name:9s} success rate {res['success_rate']:.0%} over {len(seeds)} seeds "
              f"({seeds.start}..{seeds.stop - 1}); mean time-to-target {res['mean_time_to_target']:.2f} τ "
              f"({res['mean_steps_to_target']:.1f} actions); mean return {res['mean_return']:.3f}", flush=True)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
