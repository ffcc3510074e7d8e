"""Env steps per second of ``cellenv/CellMigration-v0`` next to the bare solver's step rate.

    OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 python examples/bench_env.py [--preset fast]

Measures, on one core each:

* the bare solver: ``sim.step(n)`` on the env's own simulation with a fixed tension field of its codec;
* a single env (``gymnasium.make``, all wrappers, full ``info``): steps/s, a new random action each step;
* ``SyncVectorEnv`` of 2 (``gymnasium.make_vec(..., vectorization_mode="sync")``): env steps/s
  counted over both envs;
* optionally (``--async``) ``AsyncVectorEnv`` of 2 (one process per env: uses both cores).

The ideal env rate is solver rate / substeps; the difference is the env's overhead (observation,
info, reward).  Each figure is the best of ``--rounds`` timed rounds (a shared machine only ever
makes things slower), with the median in brackets.
"""
from __future__ import annotations

import argparse
import json
import os
import time

for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import cellenv  # noqa: E402,F401  (registers the env)
import solver  # noqa: E402

ENV_ID = "cellenv/CellMigration-v0"
FAR = 1e6          # a target that is never reached, so episodes do not end while timing


def _rounds(fn, rounds: int) -> tuple[float, float]:
    rates = [fn() for _ in range(rounds)]
    return max(rates), float(np.median(rates))


def bench_solver(env, steps: int) -> float:
    """Bare solver steps/s: ``sim.step`` on the env's own simulation (same scene, dt, perturbed shape),
    with one fixed tension field of the env's codec."""
    u = env.unwrapped
    env.reset(seed=0)
    field = u.codec.decode(np.random.default_rng(1).uniform(-1, 1, u.codec.dim))
    sim = u.sim
    sim.set_tension(field)
    sim.step(20)
    t0 = time.perf_counter()
    sim.step(steps)
    return steps / (time.perf_counter() - t0)


def bench_single(env, actions) -> float:
    env.reset(seed=0)
    for a in actions[:10]:
        env.step(a)
    t0 = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    return len(actions) / (time.perf_counter() - t0)


def bench_vector(venv, actions) -> float:
    venv.reset(seed=list(range(venv.num_envs)))
    batches = actions[: len(actions) // venv.num_envs * venv.num_envs].reshape(-1, venv.num_envs, actions.shape[1])
    for b in batches[:5]:
        venv.step(b)
    t0 = time.perf_counter()
    for b in batches:
        venv.step(b)
    return venv.num_envs * len(batches) / (time.perf_counter() - t0)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="fast", choices=sorted(cellenv.envs.ENV_PRESETS))
    p.add_argument("--codec", default="polarity", choices=["polarity", "harmonics", "patches"])
    p.add_argument("--steps", type=int, default=None, help="env steps per timed round (default 500 fast, 10 accurate)")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--async", dest="run_async", action="store_true", help="also time AsyncVectorEnv of 2")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    a = p.parse_args(argv)
    steps = a.steps or (500 if a.preset == "fast" else 10)
    kw = dict(preset=a.preset, codec=a.codec, target_distance=FAR, max_episode_steps=10 ** 9)

    env = gym.make(ENV_ID, **kw)
    u = env.unwrapped
    # a new random action every step (no cache can help), the same sequence in every measurement
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, u.codec.dim)).astype(np.float32)
    res = {"preset": a.preset, "codec": a.codec, "n_vertices": solver.build_mesh(u.scene).n_vertices,
           "dt": u.scene.dt, "substeps": u.substeps}
    res["solver_steps_per_s"], res["solver_median"] = _rounds(lambda: bench_solver(env, steps * u.substeps), a.rounds)
    res["ideal_env_steps_per_s"] = res["solver_steps_per_s"] / u.substeps
    res["env_steps_per_s"], res["env_median"] = _rounds(lambda: bench_single(env, actions), a.rounds)
    env.close()

    venv = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="sync", **kw)
    res["sync2_env_steps_per_s"], res["sync2_median"] = _rounds(lambda: bench_vector(venv, actions),
                                                                a.rounds)
    venv.close()
    if a.run_async:
        venv = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="async", **kw)
        res["async2_env_steps_per_s"], res["async2_median"] = _rounds(lambda: bench_vector(venv, actions),
                                                                      a.rounds)
        venv.close()
    res["env_overhead_fraction"] = 1.0 - res["env_steps_per_s"] / res["ideal_env_steps_per_s"]

    if a.json:
        print(json.dumps(res, indent=2))
    else:
        print(f"preset {a.preset}, codec {a.codec}: {res['n_vertices']} vertices, dt = {res['dt']:.4g} τ, "
              f"{u.substeps} substeps/action")
        print(f"  solver              {res['solver_steps_per_s']:8.0f} steps/s  (median {res['solver_median']:.0f})"
              f"  -> ideal {res['ideal_env_steps_per_s']:.0f} env steps/s")
        print(f"  single env          {res['env_steps_per_s']:8.0f} steps/s  (median {res['env_median']:.0f});"
              f" env overhead {100 * res['env_overhead_fraction']:.0f} %")
        print(f"  SyncVectorEnv(2)    {res['sync2_env_steps_per_s']:8.0f} env steps/s  "
              f"(median {res['sync2_median']:.0f})")
        if a.run_async:
            print(f"  AsyncVectorEnv(2)   {res['async2_env_steps_per_s']:8.0f} env steps/s  "
                  f"(median {res['async2_median']:.0f})")
    return res


if __name__ == "__main__":
    main()
