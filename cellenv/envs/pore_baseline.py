"""Scripted baselines for ``cellenv/PoreCrossing-v0`` and a seed-by-seed evaluator.

All act through the env's harmonics codec (l = 1, 2; Y_1,−1 = y, Y_1,0 = z, Y_1,1 = x, so the
polarity p is the action (−p_y, −p_z, −p_x, 0, …)):

* :class:`~cellenv.envs.flow_baseline.RandomController` — uniform random actions in [−1, 1]⁸;
* :class:`AimController` — a full-strength polarity at the target (Γ = Γ₀ − ΔΓ t̂·r̂), what a
  chemotactic cell does; pushed off the pore's axis it wastes front–rear contrast on the walls;
* :class:`LaplaceController` — the pattern of the Laplace argument (docs/guide/pore-task.md): the
  cell advances into a pore of radius r_p only while the front cap's pressure 2Γ_front/r_p stays
  below the rear's 2Γ_rear/R_rear, so it takes the largest front–rear contrast the bound allows
  (Γ_front = Γ₀ − ΔΓ, Γ_rear = Γ₀ + ΔΓ: a pure l = 1 polarity) along the pore's axis, whatever the target;
  an l = 2 term can only lower that contrast under the same bound (``elongation`` adds one, for the
  comparison in the docs).

    python -m cellenv.envs.pore_baseline --seeds 10000:10020        # random, aim, laplace: a table
    python -m cellenv.envs.pore_baseline --laplace-table             # r_p/R vs pass for three patterns
    python -m cellenv.envs.pore_baseline --bench                     # env steps/s against CellMigration-v0
"""
from __future__ import annotations

import time

import numpy as np

from cellenv.envs.flow_baseline import RandomController, _unit, evaluate_episodes, print_table
from cellenv.envs.pore_crossing import AXIS, ENV_ID

__all__ = ["AimController", "LaplaceController", "RandomController", "aim_action", "evaluate", "run_episode"]


def aim_action(direction, elongation: float = 0.0, axis=None) -> np.ndarray:
    """The harmonics action (8,) of a full-strength polarity along ``direction`` (Γ low at the front),
    plus ``elongation`` × P₂(â·r̂) about ``axis`` (default ``direction``): > 0 raises the tension at
    both poles, < 0 lowers it there (the codec rescales so that |Γ − Γ₀| ≤ ΔΓ)."""
    p = _unit(np.asarray(direction, dtype=np.float64))
    a = np.zeros(8)
    a[0], a[1], a[2] = -p[1], -p[2], -p[0]
    if elongation:
        x, y, z = _unit(np.asarray(p if axis is None else axis, dtype=np.float64))
        # P₂(â·r̂) = Σ_m c_m Y_2m with Schmidt-normalised real harmonics (order m = −2..2):
        # Y_2,−2 = √3 xy, Y_2,−1 = √3 yz, Y_20 = (3z² − 1)/2, Y_21 = √3 xz, Y_22 = (√3/2)(x² − y²)
        s3 = np.sqrt(3.0)
        a[3:8] = elongation * np.array([s3 * x * y, s3 * y * z, (3 * z * z - 1) / 2, s3 * x * z,
                                        s3 / 2 * (x * x - y * y)])
    return np.clip(a, -1, 1).astype(np.float32)


class AimController:
    """Full-strength polarity at the target (dict observations)."""

    def reset(self, seed: int | None = None) -> None:
        pass

    def __call__(self, obs) -> np.ndarray:
        return aim_action(np.asarray(obs["target"], dtype=np.float64))


class LaplaceController:
    """Full-strength polarity along the pore's ``axis`` (the env's: +x), plus ``elongation`` × P₂."""

    def __init__(self, axis=AXIS, elongation: float = 0.0):
        self.axis = _unit(np.asarray(axis, dtype=np.float64))
        self.elongation = float(elongation)
        self._action = aim_action(self.axis, self.elongation)

    def reset(self, seed: int | None = None) -> None:
        pass

    def __call__(self, obs) -> np.ndarray:
        return self._action.copy()


#: an episode is cut as stalled (a miss) when the centroid advanced less than STALL_ADVANCE [l] along the
#: axis over the last STALL_ACTIONS actions (50 τ) while touching the wall: a cell held at the pore's mouth by
#: a constant pattern sits at a steady state, and running out its time limit would only cost CPU
STALL_ACTIONS = 250
STALL_ADVANCE = 0.05


def _stalled(xs: list[float], obs) -> bool:
    return (len(xs) > STALL_ACTIONS and xs[-1] - xs[-1 - STALL_ACTIONS] < STALL_ADVANCE
            and float(np.min(obs["wall_gap"])) < 0.05)


def run_episode(env, controller, seed: int, options: dict | None = None) -> dict:
    """One episode (cut early when stalled, see :data:`STALL_ACTIONS`); returns ``seed``, ``success``,
    ``steps``, ``time`` [τ], ``return``, ``pore_radius`` (r_p/R), ``pore_length``, ``target_angle``,
    ``final_x_minus_exit``, ``stalled``, ``volume_ratio`` (V/V₀ at the end), ``wall_crossings`` (at the
    end, 0), ``failure`` (reason or None),
    ``wall_s``."""
    t0 = time.perf_counter()
    if hasattr(controller, "reset"):
        controller.reset(seed)
    obs, info = env.reset(seed=int(seed), options=options)
    v0 = env.unwrapped.sim.volume
    total, steps, xs, stalled = 0.0, 0, [], False
    while True:
        obs, reward, terminated, truncated, info = env.step(controller(obs))
        total += reward
        steps += 1
        xs.append(float(info["centroid"][0]))
        if terminated or truncated:
            break
        if _stalled(xs, obs):
            stalled = True
            break
    failure = info.get("failure")
    return {"seed": int(seed), "success": bool(info["is_success"]), "steps": steps, "time": float(info["time"]),
            "return": float(total), "stalled": stalled, "volume_ratio": float(env.unwrapped.sim.volume / v0),
            "wall_crossings": int(env.unwrapped.sim.wall_crossings()),
            "pore_radius": float(info["pore_radius"]),
            "pore_length": float(info["pore_length"]), "target_angle": float(info["target_angle"]),
            "final_x_minus_exit": float(info["centroid"][0] - info["exit_x"]),
            "failure": None if failure is None else failure["reason"], "wall_s": time.perf_counter() - t0}


def evaluate(controller, seeds, env=None, **env_kwargs) -> dict:
    """Run ``controller`` once per seed on ``env`` (default ``gymnasium.make(PoreCrossing-v0, **env_kwargs)``)."""
    return evaluate_episodes(ENV_ID, run_episode, controller, seeds, env, **env_kwargs)


CONTROLLERS = {"random": "uniform random harmonics actions (RandomController)",
               "aim": "full-strength polarity at the target (AimController)",
               "laplace": "full-strength polarity along the pore axis (LaplaceController)",
               "laplace-elongate": "the same plus an l = 2 term lowering the tension at both poles "
                                   "(LaplaceController(elongation=-0.5))",
               "laplace-squeeze": "the same plus an l = 2 term raising the tension at both poles "
                                  "(LaplaceController(elongation=+0.5))"}


def make_controller(name: str, env):
    """A fresh controller by its :data:`CONTROLLERS` name for ``env``."""
    if name == "random":
        return RandomController(env.action_space.shape[0])
    if name == "aim":
        return AimController()
    if name == "laplace-elongate":
        return LaplaceController(elongation=-0.5)
    if name == "laplace-squeeze":
        return LaplaceController(elongation=0.5)
    return LaplaceController()


def laplace_table(radii=(0.4, 0.45, 0.5, 0.55, 0.6), patterns=("laplace", "laplace-elongate", "laplace-squeeze"),
                  length: float = 4.0, preset: str = "fast", out=print) -> list[dict]:
    """Which pores a pattern gets the cell through: one episode per (pattern, r_p/R) with the target on the
    axis (α = 0) and a pore of ``length`` l, until the centroid passes the exit (pass) or the time limit
    (stall, :data:`STALL_ACTIONS`); returns the rows (pattern, pore_radius, success, stalled, time,
    final_x_minus_exit, volume_ratio, failure)."""
    import gymnasium as gym

    import cellenv  # noqa: F401
    env = gym.make(ENV_ID, preset=preset)
    rows = []
    out(f"{'pattern':18s} {'r_p/R':>6s} {'passed':>7s} {'time [τ]':>9s} {'x − x_exit':>10s} {'V/V0':>6s}")
    try:
        for name in patterns:
            ctrl = make_controller(name, env)
            for rp in radii:
                e = run_episode(env, ctrl, 0, {"pore_radius": rp, "pore_length": length, "target_angle": 0.0})
                row = {"pattern": name, **{k: e[k] for k in ("pore_radius", "success", "stalled", "time",
                                                              "final_x_minus_exit", "volume_ratio", "failure")}}
                rows.append(row)
                out(f"{name:18s} {rp:6.2f} {str(row['success']):>7s} {row['time']:9.1f} "
                    f"{row['final_x_minus_exit']:10.2f} {row['volume_ratio']:6.3f}"
                    + (f"  failure {row['failure']}" if row["failure"] else ""))
    finally:
        env.close()
    return rows


def bench(n_actions: int = 300, rounds: int = 3, preset: str = "fast", out=print) -> dict:
    """Env steps/s of PoreCrossing-v0 against CellMigration-v0 (harmonics l ≤ 2, the same preset), in this
    process, interleaved round by round: CellMigration-v0 under random actions; PoreCrossing-v0 under random
    actions (the cell mostly stays in the wide channel) and under :class:`LaplaceController` (from the
    start: the approach, then ``n_actions`` − 150 in contact at the pore, seed 10000).  Each round is timed
    by the wall clock and by this process's CPU time (``time.process_time``: on a loaded machine the
    wall-clock rate also counts the time the process waited for a core).  Returns the best rate of each
    (``migration``, ``pore_random``, ``pore_laplace``; wall clock, and ``cpu_...`` by CPU time) and the
    medians of the per-round ratios (``pore_random/migration``, ..., ``cpu_pore_random/migration``, ...)."""
    import gymnasium as gym

    import cellenv  # noqa: F401
    mig = gym.make("cellenv/CellMigration-v0", preset=preset, codec="harmonics", codec_options={"degree": 2},
                   max_episode_steps=10 ** 9)
    pore = gym.make(ENV_ID, preset=preset, max_episode_steps=10 ** 9)
    rng = np.random.default_rng(0)
    names = ("migration", "pore_random", "pore_laplace")
    rates = {k: [] for k in names}
    cpu = {k: [] for k in names}

    def timed(env, policy, seed):
        obs, _ = env.reset(seed=seed)
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(n_actions):
            obs, _, term, trunc, _ = env.step(policy(obs))
            if term or trunc:
                obs, _ = env.reset(seed=seed)
        return n_actions / (time.perf_counter() - t0), n_actions / (time.process_time() - c0)

    def rand(obs):
        return rng.uniform(-1, 1, 8).astype(np.float32)
    lap = LaplaceController()
    try:
        for k in range(rounds):
            for name, env, policy, seed in (("migration", mig, rand, 10000 + k), ("pore_random", pore, rand, 10000 + k),
                                            ("pore_laplace", pore, lap, 10000)):
                wall, c = timed(env, policy, seed)
                rates[name].append(wall)
                cpu[name].append(c)
    finally:
        mig.close()
        pore.close()
    res = {k: max(v) for k, v in rates.items()}
    res.update({f"cpu_{k}": max(v) for k, v in cpu.items()})
    for k in ("pore_random", "pore_laplace"):
        res[f"{k}/migration"] = float(np.median(np.array(rates[k]) / np.array(rates["migration"])))
        res[f"cpu_{k}/migration"] = float(np.median(np.array(cpu[k]) / np.array(cpu["migration"])))
    for label, p in (("wall clock", ""), ("CPU time", "cpu_")):
        out(f"env steps/s by {label} ({preset}, best of {rounds} rounds of {n_actions} actions): CellMigration-v0 "
            f"{res[p + 'migration']:.1f}; PoreCrossing-v0 random {res[p + 'pore_random']:.1f} "
            f"({res[p + 'pore_random/migration']:.2f}×, median of the rounds), Laplace controller "
            f"{res[p + 'pore_laplace']:.1f} ({res[p + 'pore_laplace/migration']:.2f}×)")
    return res


def main(argv=None) -> int:
    from cellenv.envs.baseline_cli import Runner, baseline_parser, positive_workers

    p = baseline_parser("cellenv.envs.pore_baseline", "Evaluate the scripted PoreCrossing-v0 baselines.",
                        CONTROLLERS, "random,aim,laplace")
    p.add_argument("--laplace-table", action="store_true",
                   help="instead: r_p/R = 0.4 ... 0.6 against pass/stall for laplace, laplace-elongate, "
                        "laplace-squeeze (target on the axis, L_p = 4)")
    p.add_argument("--bench", action="store_true",
                   help="instead: env steps/s against CellMigration-v0 (same process, interleaved; wall clock "
                        "and CPU time)")
    p.add_argument("--rounds", type=positive_workers, default=3, help="--bench: rounds of 300 actions (default 3)")
    a = p.parse_args(argv)
    if a.bench:
        bench(rounds=a.rounds, preset=a.preset)
        return 0
    if a.laplace_table:
        import json
        rows = laplace_table(preset=a.preset, out=lambda line: print(line, flush=True))
        if a.json:
            with open(a.json, "w") as f:
                json.dump(rows, f, indent=1)
        return 0
    runner = Runner(make_controller, run_episode)
    res = print_table(None, a.controllers, None, a.seeds, None, json_path=a.json, width=16, runner=runner,
                      env_id=ENV_ID, env_kwargs={"preset": a.preset}, workers=a.workers)
    for name, r in res.items():                      # which pores each controller passed
        ok = sorted(round(e["pore_radius"], 3) for e in r["episodes"] if e["success"])
        miss = sorted((round(e["pore_radius"], 3), round(e["target_angle"], 1)) for e in r["episodes"]
                      if not e["success"])
        print(f"  {name}: passed r_p/R {ok}; missed (r_p/R, target angle) {miss}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
