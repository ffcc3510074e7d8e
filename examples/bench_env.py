"""Env steps per second of ``cellenv/CellMigration-v0`` next to the bare solver's step rate.

    OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 python examples/bench_env.py [--preset fast]

Measures:

* the bare solver per action: ``sim.set_tension(codec.decode(a))`` then ``sim.step(substeps)`` on the
  env's own simulation, a new random action each time (the same work the env's solver does); and,
  for reference, ``sim.step(n)`` under one fixed tension field (warm starts then help the viscous
  solve more than a new action per step allows);
* a single env (``gymnasium.make``, all wrappers, default ``info``): steps/s, the same actions;
  env overhead = 1 − env rate / bare-solver-per-action rate (median of per-round ratios), and the
  same from the lower quartile of the per-action durations (:func:`per_action_overhead`: on a
  loaded machine it drops the preempted actions that swamp the round rates);
* ``SyncVectorEnv`` against ``AsyncVectorEnv`` (one subprocess per env) over 2 workers
  (``gymnasium.make_vec(..., vectorization_mode="sync"|"async")``): env steps/s counted over both;
* Gymnasium's MuJoCo ``Ant-v5`` (and ``HalfCheetah-v5``) (``pip install -e ".[bench]"``), single env
  and the same two vector envs, random actions, timed in the same process and interleaved round by
  round with the cellenv env, so that machine load hits both alike (``--no-mujoco`` skips them; they
  are skipped with a note if mujoco is not installed).

Each figure is the best of ``--rounds`` timed rounds (a shared machine only ever makes things
slower), with the median in brackets; ratios are medians of per-round ratios.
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


def bench_solver(env, actions, times: list | None = None) -> float:
    """Bare solver env steps/s: per action ``sim.set_tension(codec.decode(a))`` and ``sim.step(substeps)``
    on the env's own simulation (same scene, dt, perturbed shape), as the env's solver does.
    ``times``: a list that receives each action's own duration [s] (see :func:`per_action_overhead`)."""
    u = env.unwrapped
    env.reset(seed=0)
    sim, codec, n = u.sim, u.codec, u.substeps
    for a in actions[:10]:
        sim.set_tension(codec.decode(a))
        sim.step(n)
    clock = time.perf_counter
    t0 = t = clock()
    for a in actions:
        sim.set_tension(codec.decode(a))
        sim.step(n)
        if times is not None:
            now = clock()
            times.append(now - t)
            t = now
    return len(actions) / (clock() - t0)


def bench_solver_fixed(env, steps: int) -> float:
    """Bare solver steps/s under one fixed tension field of the env's codec."""
    u = env.unwrapped
    env.reset(seed=0)
    field = u.codec.decode(np.random.default_rng(1).uniform(-1, 1, u.codec.dim))
    sim = u.sim
    sim.set_tension(field)
    sim.step(20)
    t0 = time.perf_counter()
    sim.step(steps)
    return steps / (time.perf_counter() - t0)


def bench_single(env, actions, times: list | None = None) -> float:
    """Env steps/s of ``env.step`` under ``actions``; ``times`` as in :func:`bench_solver`."""
    env.reset(seed=0)
    for a in actions[:10]:
        env.step(a)
    clock = time.perf_counter
    t0 = t = clock()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
        if times is not None:
            now = clock()
            times.append(now - t)
            t = now
    return len(actions) / (clock() - t0)


def per_action_overhead(solver_times, env_times, quantile: float = 25.0) -> float:
    """Env overhead 1 − q(solver) / q(env) of the per-action durations at the ``quantile`` [%].

    On a shared machine a round's rate mixes in every preemption; an action that was preempted is
    slow, so a low quantile of the per-action times keeps the actions that ran undisturbed and
    compares like with like (best-of-rounds rates are kept beside it)."""
    return float(1.0 - np.percentile(solver_times, quantile) / np.percentile(env_times, quantile))


def bench_vector(venv, actions) -> float:
    venv.reset(seed=list(range(venv.num_envs)))
    batches = actions[: len(actions) // venv.num_envs * venv.num_envs].reshape(-1, venv.num_envs, actions.shape[1])
    for b in batches[:5]:
        venv.step(b)
    t0 = time.perf_counter()
    for b in batches:
        venv.step(b)
    return venv.num_envs * len(batches) / (time.perf_counter() - t0)


MUJOCO_ENVS = ("Ant-v5", "HalfCheetah-v5")


def make_mujoco(env_id: str):
    """A Gymnasium MuJoCo env, or None (with the reason) if mujoco is not installed."""
    try:
        import warnings
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return gym.make(env_id), None
    except Exception as err:                 # gymnasium raises DependencyNotInstalled without mujoco
        return None, f"{type(err).__name__}: {err}"


def bench_plain(env, actions) -> float:
    """Env steps/s of any Gymnasium env under the given actions (reset on episode end, counted)."""
    env.reset(seed=0)
    t0 = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    return len(actions) / (time.perf_counter() - t0)


def preset_errors(preset: str) -> dict:
    """Accuracy of an env preset against the closed forms: the migration speed of a full-strength
    polarity, 2ΔΓR/(ξR² + 6ζ_s), measured on the env itself (no initial perturbation, after a 5 τ
    start-up, over 10 τ), and the decay rate of a small l = 2 shape mode, σ₂ = 4(Γ₀ + 6κ/R²)/(ξR²)
    (``solver.validation.cases.measure_relaxation_rate``: friction only, where σ₂ holds, on the
    preset's mesh level with its stepper and dt)."""
    from solver.validation.analytic import shape_relaxation_rate
    from solver.validation.cases import measure_relaxation_rate

    env = gym.make(ENV_ID, preset=preset, initial_perturbation=0.0, target_distance=FAR,
                   max_episode_steps=10 ** 9)
    u = env.unwrapped
    s = u.scene
    env.reset(seed=0)
    up = np.array([0.0, 0.0, 1.0], np.float32)
    period = u.substeps * s.dt
    for _ in range(round(5.0 / period)):
        *_, mid = env.step(up)
    for _ in range(round(10.0 / period)):
        *_, info = env.step(up)
    v = (info["centroid"][2] - mid["centroid"][2]) / (info["time"] - mid["time"])
    v_exact = 2 * u.codec.max_delta * s.radius / (s.xi * s.radius ** 2 + 6 * s.zeta_s)
    env.close()
    relax = solver.Scene(name="relaxation", gamma0=1.0, kappa=1.0, xi=0.5, level=s.level, stepper=s.stepper,
                         dt=s.dt)
    _, rate, _, _ = measure_relaxation_rate(relax)
    sigma = shape_relaxation_rate(2, 1.0, 1.0, 0.5, relax.radius)
    return {"preset": preset, "n_vertices": solver.build_mesh(s).n_vertices, "stepper": s.stepper, "dt": s.dt,
            "substeps": u.substeps, "speed": v, "speed_exact": v_exact, "speed_error": v / v_exact - 1,
            "relaxation_rate": rate, "relaxation_exact": sigma, "relaxation_error": rate / sigma - 1}


def tradeoff(rounds: int = 3, presets=("draft", "fast", "accurate")) -> list[dict]:
    """One row per preset: its errors (:func:`preset_errors`) and its single-env steps/s (best of
    ``rounds``, interleaved round by round across the presets) with the ratio to ``fast``."""
    rows = [preset_errors(p) for p in presets]
    envs = {p: gym.make(ENV_ID, preset=p, target_distance=FAR, max_episode_steps=10 ** 9) for p in presets}
    acts = {p: np.random.default_rng(0).uniform(-1, 1, (40 if p == "accurate" else 400, 3)).astype(np.float32)
            for p in presets}
    rates = {p: [] for p in presets}
    for _ in range(rounds):
        for p in presets:
            rates[p].append(bench_single(envs[p], acts[p]))
    for row in rows:
        p = row["preset"]
        row["env_steps_per_s"] = max(rates[p])
        if "fast" in rates:
            row["ratio_to_fast"] = float(np.median(np.array(rates[p]) / np.array(rates["fast"])))
        envs[p].close()
    return rows


def print_tradeoff(rows) -> None:
    print("| preset | vertices | stepper, dt × substeps | migration speed error | l = 2 relaxation error | "
          "env steps/s (× fast) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        ratio = f" ({r['ratio_to_fast']:.2f} ×)" if "ratio_to_fast" in r else ""
        print(f"| {r['preset']} | {r['n_vertices']} | {r['stepper']}, {r['dt']:.3g} τ × {r['substeps']} | "
              f"{100 * r['speed_error']:+.2f} % | {100 * r['relaxation_error']:+.2f} % | "
              f"{r['env_steps_per_s']:.0f}{ratio} |")


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="fast", choices=sorted(cellenv.envs.ENV_PRESETS))
    p.add_argument("--codec", default="polarity", choices=["polarity", "harmonics", "patches"])
    p.add_argument("--steps", type=int, default=None,
                   help="env steps per timed round (default 500 fast and draft, 40 accurate)")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--no-vector", action="store_true", help="skip the SyncVectorEnv / AsyncVectorEnv rows")
    p.add_argument("--no-mujoco", action="store_true", help="skip the MuJoCo Ant-v5 / HalfCheetah-v5 comparison")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.add_argument("--tradeoff", action="store_true",
                   help="instead: the speed/accuracy table of the presets (migration-speed and l = 2 "
                        "relaxation errors against the closed forms, env steps/s)")
    a = p.parse_args(argv)
    if a.tradeoff:
        rows = tradeoff(a.rounds)
        print(json.dumps(rows, indent=2)) if a.json else print_tradeoff(rows)
        return {"tradeoff": rows}
    steps = a.steps or (40 if a.preset == "accurate" else 500)
    kw = dict(preset=a.preset, codec=a.codec, target_distance=FAR, max_episode_steps=10 ** 9)

    env = gym.make(ENV_ID, **kw)
    u = env.unwrapped
    # a new random action every step (no cache can help), the same sequence in every measurement
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, u.codec.dim)).astype(np.float32)
    res = {"preset": a.preset, "codec": a.codec, "n_vertices": solver.build_mesh(u.scene).n_vertices,
           "dt": u.scene.dt, "substeps": u.substeps, "action_duration": u.substeps * u.scene.dt,
           "cpu_count": os.cpu_count()}
    mujoco = {}
    if not a.no_mujoco:
        for env_id in MUJOCO_ENVS:
            menv, why = make_mujoco(env_id)
            if menv is None:
                res.setdefault("mujoco_skipped", {})[env_id] = why
                continue
            menv.action_space.seed(0)
            m_steps = max(steps, 2000)
            mujoco[env_id] = (menv, np.array([menv.action_space.sample() for _ in range(m_steps)]))
            bench_plain(menv, mujoco[env_id][1][:200])                         # warm-up
    # interleaved rounds: solver, cellenv, then each MuJoCo env, so that load changes hit all of them
    rates = {"solver": [], "solver_fixed": [], "cellenv": []} | {k: [] for k in mujoco}
    per_action = {"solver": [], "cellenv": []}
    for _ in range(a.rounds):
        rates["solver"].append(bench_solver(env, actions, per_action["solver"]))
        rates["solver_fixed"].append(bench_solver_fixed(env, steps * u.substeps))
        rates["cellenv"].append(bench_single(env, actions, per_action["cellenv"]))
        for env_id, (menv, macts) in mujoco.items():
            rates[env_id].append(bench_plain(menv, macts))
    res["solver_env_steps_per_s"], res["solver_median"] = max(rates["solver"]), float(np.median(rates["solver"]))
    res["solver_fixed_steps_per_s"] = max(rates["solver_fixed"])
    res["solver_fixed_env_steps_per_s"] = res["solver_fixed_steps_per_s"] / u.substeps
    res["env_steps_per_s"], res["env_median"] = max(rates["cellenv"]), float(np.median(rates["cellenv"]))
    # per round, so both numbers come from the same stretch of machine time
    res["env_overhead_fraction"] = float(np.median(1.0 - np.array(rates["cellenv"]) / np.array(rates["solver"])))
    res["env_overhead_per_action_q25"] = per_action_overhead(per_action["solver"], per_action["cellenv"], 25.0)
    res["solver_action_us_q25"] = 1e6 * float(np.percentile(per_action["solver"], 25))
    res["env_action_us_q25"] = 1e6 * float(np.percentile(per_action["cellenv"], 25))
    for env_id in mujoco:
        res[f"{env_id}_steps_per_s"] = max(rates[env_id])
        res[f"{env_id}_median"] = float(np.median(rates[env_id]))
        res[f"ratio_to_{env_id}"] = float(np.median(np.array(rates["cellenv"]) / np.array(rates[env_id])))
        mujoco[env_id][0].close()
    env.close()

    if not a.no_vector:
        # 2 workers each: cellenv and Ant-v5, sync (one process) and async (one subprocess per env),
        # interleaved round by round
        ids = {"cellenv": (ENV_ID, kw, actions)}
        if "Ant-v5" in mujoco:
            ids["Ant-v5"] = ("Ant-v5", {}, mujoco["Ant-v5"][1][:max(steps, 1000)])
        venvs = {(name, mode): gym.make_vec(env_id, num_envs=2, vectorization_mode=mode, **ekw)
                 for name, (env_id, ekw, _) in ids.items() for mode in ("sync", "async")}
        vrates = {k: [] for k in venvs}
        for _ in range(a.rounds):
            for (name, mode), venv in venvs.items():
                vrates[(name, mode)].append(bench_vector(venv, ids[name][2]))
        for (name, mode), venv in venvs.items():
            venv.close()
            key = f"{'' if name == 'cellenv' else name + '_'}{mode}2"
            res[f"{key}_env_steps_per_s"] = max(vrates[(name, mode)])
            res[f"{key}_median"] = float(np.median(vrates[(name, mode)]))
        res["async2_over_sync2"] = float(np.median(np.array(vrates[("cellenv", "async")])
                                                   / np.array(vrates[("cellenv", "sync")])))
        if "Ant-v5" in ids:
            for mode in ("sync", "async"):
                res[f"{mode}2_ratio_to_Ant-v5"] = float(np.median(np.array(vrates[("cellenv", mode)])
                                                                  / np.array(vrates[("Ant-v5", mode)])))

    if a.json:
        print(json.dumps(res, indent=2))
    else:
        print(f"preset {a.preset}, codec {a.codec}: {res['n_vertices']} vertices, dt = {res['dt']:.4g} τ, "
              f"{u.substeps} substeps/action ({res['action_duration']:.4g} τ)")
        print(f"  solver per action   {res['solver_env_steps_per_s']:8.0f} env steps/s  (median "
              f"{res['solver_median']:.0f}); fixed tension {res['solver_fixed_steps_per_s']:.0f} steps/s "
              f"= {res['solver_fixed_env_steps_per_s']:.0f} env steps/s")
        print(f"  single env          {res['env_steps_per_s']:8.0f} env steps/s  (median {res['env_median']:.0f});"
              f" env overhead {100 * res['env_overhead_fraction']:.1f} % (median of per-round)")
        print(f"  per action (lower quartile) solver {res['solver_action_us_q25']:.0f} µs, env "
              f"{res['env_action_us_q25']:.0f} µs: env overhead {100 * res['env_overhead_per_action_q25']:.1f} %")
        for env_id in MUJOCO_ENVS:
            if f"{env_id}_steps_per_s" in res:
                print(f"  MuJoCo {env_id:14s} {res[f'{env_id}_steps_per_s']:6.0f} env steps/s  (median "
                      f"{res[f'{env_id}_median']:.0f}); cellenv / it = {res[f'ratio_to_{env_id}']:.2f} "
                      f"(median of per-round ratios)")
            elif env_id in res.get("mujoco_skipped", {}):
                print(f"  MuJoCo {env_id}: skipped ({res['mujoco_skipped'][env_id]})")
        if not a.no_vector:
            print(f"  SyncVectorEnv(2)    {res['sync2_env_steps_per_s']:8.0f} env steps/s  "
                  f"(median {res['sync2_median']:.0f})")
            print(f"  AsyncVectorEnv(2)   {res['async2_env_steps_per_s']:8.0f} env steps/s  "
                  f"(median {res['async2_median']:.0f}); async / sync = {res['async2_over_sync2']:.2f} "
                  f"on {res['cpu_count']} cores")
            for mode, name in (("sync", "SyncVectorEnv"), ("async", "AsyncVectorEnv")):
                if f"Ant-v5_{mode}2_env_steps_per_s" in res:
                    print(f"  Ant-v5 {name}(2) {res[f'Ant-v5_{mode}2_env_steps_per_s']:6.0f} env steps/s; "
                          f"cellenv / it = {res[f'{mode}2_ratio_to_Ant-v5']:.2f}")
    return res


if __name__ == "__main__":
    main()
