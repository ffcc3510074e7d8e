"""Scripted baselines for ``cellenv/ShapeControl-v0`` (harmonics codec, degree ≥ 2).

:class:`ShapeController` is a proportional–integral shape controller on the l = 2 coefficients
plus a proportional centring term on l = 1:

* a_2m = −(k_p e_m + k_i Σ e_m), e = q* − q (target minus observed l = 2 coefficients, per
  action): a lower tension where the shape must bulge (−Y₂₀ makes the cell prolate);
* the l = 1 part is a polarity p = k_c (origin − centroid)/R (a_{1,−1} = −p_y, a_10 = −p_z,
  a_11 = −p_x), which drives the cell home at up to 0.2 l/τ;
* l ≥ 3 coefficients stay 0.  The integral is clipped (anti-wind-up) to |k_i Σ e| ≤ 1.

``ki=0`` is the plain proportional controller.  ``python -m cellenv.envs.shape_baseline`` prints
the table of the README (random, proportional, PI) on held-out seeds.
"""
from __future__ import annotations

import time

import numpy as np


class ShapeController:
    """PI control of the l = 2 shape coefficients + P centring (dict observations)."""

    def __init__(self, kp: float = 10.0, ki: float = 0.5, kc: float = 1.0, dim: int = 15, radius: float = 10.0):
        self.kp, self.ki, self.kc, self.dim, self.radius = float(kp), float(ki), float(kc), int(dim), float(radius)
        self.integral = np.zeros(5)

    def reset(self, seed=None) -> None:
        self.integral = np.zeros(5)

    def __call__(self, obs) -> np.ndarray:
        e = np.asarray(obs["target_shape"], dtype=np.float64) - np.asarray(obs["shape_l2"], dtype=np.float64)
        if self.ki > 0:
            self.integral = np.clip(self.integral + e, -1.0 / self.ki, 1.0 / self.ki)
        a = np.zeros(self.dim)
        a[3:8] = -(self.kp * e + self.ki * self.integral)
        p = self.kc * np.asarray(obs["target"], dtype=np.float64) / self.radius
        a[0], a[1], a[2] = -p[1], -p[2], -p[0]
        return np.clip(a, -1.0, 1.0).astype(np.float32)


class RandomController:
    def __init__(self, dim: int = 15, seed: int = 0):
        self.dim, self.seed = int(dim), int(seed)
        self.rng = np.random.default_rng(seed)

    def reset(self, seed=None) -> None:
        self.rng = np.random.default_rng(self.seed if seed is None else (self.seed, int(seed)))

    def __call__(self, obs) -> np.ndarray:
        return self.rng.uniform(-1, 1, self.dim).astype(np.float32)


def run_episode(env, controller, seed: int) -> dict:
    """One episode: ``seed``, ``success``, ``steps``, ``time`` [τ], ``return``, ``final_error``,
    ``min_error``, ``target_amplitude``, ``n_vertices`` (final), ``failure``, ``wall_s``."""
    t0 = time.perf_counter()
    controller.reset(seed)
    obs, info = env.reset(seed=int(seed))
    total, steps, best = 0.0, 0, info["shape_error"]
    while True:
        obs, reward, terminated, truncated, info = env.step(controller(obs))
        total += reward
        steps += 1
        best = min(best, info["shape_error"])
        if terminated or truncated:
            break
    failure = info.get("failure")
    return {"seed": int(seed), "success": bool(info["is_success"]), "steps": steps, "time": float(info["time"]),
            "return": float(total), "final_error": float(info["shape_error"]), "min_error": float(best),
            "target_amplitude": float(env.unwrapped.target_amplitude), "n_vertices": int(env.unwrapped.sim.mesh.n_vertices),
            "failure": None if failure is None else failure["reason"], "wall_s": time.perf_counter() - t0}


CONTROLLERS = {"random": "uniform random patterns (RandomController)",
               "p": "proportional feedback on the l = 2 error (ShapeController, ki = 0)",
               "pi": "proportional-integral feedback (ShapeController)"}


def make_controller(name: str, env):
    """A fresh controller by its :data:`CONTROLLERS` name for ``env``."""
    if name == "random":
        return RandomController(env.action_space.shape[0])
    return ShapeController(ki=0.0) if name == "p" else ShapeController()


def main(argv=None) -> int:
    import json

    from cellenv.envs.baseline_cli import Runner, baseline_parser, run_seeds
    from cellenv.envs.flow_baseline import summarize

    p = baseline_parser("cellenv.envs.shape_baseline", "Evaluate the scripted ShapeControl-v0 baselines.", CONTROLLERS, "random,p,pi")
    a = p.parse_args(argv)
    results = {}
    for name in a.controllers:
        t0 = time.perf_counter()
        r = summarize(run_seeds(Runner(make_controller, run_episode), "cellenv/ShapeControl-v0",
                                {"preset": a.preset}, name, a.seeds, workers=a.workers))
        r["wall_s"] = time.perf_counter() - t0
        results[name] = r
        ttt = "—" if r["mean_time_to_success"] is None else f"{r['mean_time_to_success']:.1f} τ"
        print(f"{name:7s} success {r['n_success']}/{r['n']}  mean time to success {ttt:>8s}  "
              f"return {r['mean_return']:+.3f} ± {r['std_return']:.3f}  failures {r['failures']}  "
              f"median min error {np.median([e['min_error'] for e in r['episodes']]):.3f}  ({r['wall_s']:.0f} s)",
              flush=True)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(results, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
