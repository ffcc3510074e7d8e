"""Steer the cell to its target with the scripted polarity controller (cellenv/CellMigration-v0).

    python examples/steer_to_target.py                   # one episode, progress every 25 actions
    python examples/steer_to_target.py --frames runs/steer   # also write PNG frames (offscreen)
    python examples/steer_to_target.py --record runs/steer   # also record the episode (.rrd + .mcap)
    python examples/steer_to_target.py --max-actions 20      # a short episode (truncated after 20 actions)
    python examples/steer_to_target.py --evaluate 20     # success rate over seeds 0..19 (+ zero action)

The controller points the polarity at the target: action = t̂, the unit vector from the centroid
to the target (the observation's ``target`` entry), so the low-tension front faces the target.

``--record DIR`` wraps the env in :class:`cellenv.recording.RecordTrajectory` (every action
stored, so ``cellenv replay --verify DIR/steer-seed0-ep00000.mcap`` re-simulates it exactly;
``python examples/replay.py`` plots it).
"""
from __future__ import annotations

import argparse
import os

for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import cellenv  # noqa: E402,F401  (registers cellenv/CellMigration-v0)
from cellenv.envs.baseline import PolarityController, ZeroController, evaluate_controller  # noqa: E402


def one_episode(seed: int, frames: str | None, every: int, record: str | None = None,
                max_actions: int | None = None) -> dict:
    """Run one episode; returns its outcome (``terminated``, ``actions``, ``time`` [τ], ``files``)."""
    kw = {} if max_actions is None else {"max_episode_steps": max_actions}
    env = gym.make("cellenv/CellMigration-v0", render_mode="rgb_array" if frames else None, **kw)
    if record:
        from cellenv.recording import RecordTrajectory
        env = RecordTrajectory(env, record, name_prefix="steer", instance=f"seed{seed}")
    controller = PolarityController()
    obs, info = env.reset(seed=seed)
    print(f"seed {seed}: target {np.round(info['target'], 2)} at {info['distance']:.2f} l; "
          f"{env.unwrapped.sim.mesh.n_vertices} vertices, {env.unwrapped.substeps} substeps of "
          f"dt = {env.unwrapped.scene.dt:.4f} τ per action")
    if frames:
        os.makedirs(frames, exist_ok=True)
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    total, k = 0.0, 0
    while True:
        if frames and k % every == 0:
            plt.imsave(os.path.join(frames, f"frame_{k:04d}.png"), env.render())
        obs, reward, terminated, truncated, info = env.step(controller(obs))
        total += reward
        k += 1
        if k % 25 == 0 or terminated or truncated:
            print(f"  action {k:4d}  t = {info['time']:6.2f} τ  distance {info['distance']:6.3f} l  "
                  f"return {total:.4f}")
        if terminated or truncated:
            break
    if frames:
        plt.imsave(os.path.join(frames, f"frame_{k:04d}.png"), env.render())
        print(f"frames in {frames}/")
    outcome = "reached the target" if terminated else ("solver failure: " + info["failure"]["message"]
                                                      if "failure" in info else "ran out of time")
    print(f"{outcome} after {k} actions, t = {info['time']:.2f} τ")
    env.close()                                   # closes (and completes) the recording, if any
    files = list(env.files) if record else []
    for f in files:
        print(f"recorded {f}")
    return {"terminated": bool(terminated), "truncated": bool(truncated), "actions": k,
            "time": float(info["time"]), "distance": float(info["distance"]), "files": files}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--frames", default=None, help="directory for PNG frames (rgb_array rendering)")
    p.add_argument("--every", type=int, default=10, help="write a frame every N actions")
    p.add_argument("--record", default=None, metavar="DIR", help="record the episode to DIR (.rrd and .mcap)")
    p.add_argument("--max-actions", type=int, default=None, metavar="N",
                   help="truncate the episode after N actions (default: the env's 400)")
    p.add_argument("--evaluate", type=int, default=0, metavar="N", help="evaluate over seeds 0..N-1 instead")
    a = p.parse_args(argv)
    if a.max_actions is not None and a.max_actions < 1:
        p.error(f"--max-actions {a.max_actions} is invalid: allowed is an integer >= 1")
    if a.every < 1:
        p.error(f"--every {a.every} is invalid: allowed is an integer >= 1")
    if a.evaluate:
        for name, ctrl in (("polarity baseline", PolarityController()), ("zero action", ZeroController())):
            r = evaluate_controller(ctrl, seeds=range(a.evaluate))
            print(f"{name:17s}: success {r['success_rate']:.0%} of {a.evaluate} seeds, mean time-to-target "
                  f"{r['mean_time_to_target']:.2f} τ ({r['mean_steps_to_target']:.1f} actions), "
                  f"mean return {r['mean_return']:.3f}")
    else:
        one_episode(a.seed, a.frames, a.every, a.record, a.max_actions)


if __name__ == "__main__":
    main()
