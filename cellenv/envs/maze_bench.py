"""Env steps per second of ``cellenv/Maze-v0`` against ``cellenv/CellMigration-v0``, in one process.

    python -m cellenv.envs.maze_bench --rounds 5 --steps 300

Both envs at their ``fast`` preset (Maze-v0: 162 vertices, walls included, 1.5 τ per action;
CellMigration-v0: 642 vertices, 0.2 τ per action), ``gymnasium.make`` with every wrapper, the same
seeded uniform random actions (Maze-v0's in the maze plane), the target of CellMigration-v0 out of
reach so that its episodes do not end.  The two are timed alternately, round by round, so that the
load of a shared machine hits both alike; each round's ratio is Maze / CellMigration, and the
figures are the medians over the rounds (the best rate in brackets).  Resets (a new maze each) are
inside the timed loop whenever an episode ends.
"""
from __future__ import annotations

import argparse
import time

import numpy as np


def env_rate(env, actions: np.ndarray, seed: int) -> float:
    """Env steps/s of ``env`` over ``actions`` (after 5 untimed steps), resetting when an episode ends."""
    env.reset(seed=seed)
    for a in actions[:5]:
        env.step(a)
    t0 = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    return len(actions) / (time.perf_counter() - t0)


def bench(rounds: int = 5, steps: int = 300) -> dict:
    """``{"maze": [...], "migration": [...], "ratio": [...]}`` (steps/s per round) and their medians."""
    import gymnasium as gym

    import cellenv  # noqa: F401
    migration = gym.make("cellenv/CellMigration-v0", target_distance=1e5)
    maze = gym.make("cellenv/Maze-v0")
    out = {"maze": [], "migration": [], "ratio": []}
    try:
        for r in range(rounds):
            rng = np.random.default_rng(r)
            a3 = rng.uniform(-1, 1, (steps, 3)).astype(np.float32)
            a2 = a3.copy()
            a2[:, 2] = 0.0
            m = env_rate(migration, a3, r)
            z = env_rate(maze, a2, r)
            out["migration"].append(m)
            out["maze"].append(z)
            out["ratio"].append(z / m)
    finally:
        migration.close()
        maze.close()
    out["median"] = {k: float(np.median(v)) for k, v in list(out.items())}
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m cellenv.envs.maze_bench", description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--steps", type=int, default=300)
    a = p.parse_args(argv)
    if a.rounds < 1 or a.steps < 1:
        p.error(f"--rounds {a.rounds} / --steps {a.steps} is invalid: allowed are integers >= 1")
    r = bench(a.rounds, a.steps)
    for k in ("migration", "maze"):
        print(f"{k:10s} {r['median'][k]:7.0f} env steps/s (best {max(r[k]):.0f})")
    print(f"Maze / CellMigration: {r['median']['ratio']:.2f} (rounds: {', '.join(f'{x:.2f}' for x in r['ratio'])})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
