"""Recording every episode during SB3 training: PPO throughput with and without ``RecordTrajectory``.

    python examples/bench_recording_training.py [--env cellenv/CellMigration-v0] [--timesteps 1024]
        [--episode-steps 64] [--repeats 3] [--formats rrd mcap] [--json]

Trains PPO (``MlpPolicy``, ``n_steps`` 256, one in-process env, ``fast`` preset, flat observations) for
``--timesteps`` env steps twice per repeat, alternating: on the bare env, and on the same env
wrapped by :class:`cellenv.recording.RecordTrajectory` (every episode recorded to both files,
default options, the background writer process; episodes cut at ``--episode-steps`` actions so
that many are recorded).  Reports env steps per second of training (PPO updates included) and
the ratio recorded / unrecorded (median over ``--repeats``), with the files' total size.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import gymnasium as gym  # noqa: E402

import cellenv  # noqa: E402,F401  (registers the envs)
from cellenv.recording import RecordTrajectory  # noqa: E402


def train(env_id: str, timesteps: int, episode_steps: int, seed: int, record_dir: Path | None, formats):
    """(env steps per second, episodes recorded, bytes written)."""
    import torch
    from stable_baselines3 import PPO
    torch.set_num_threads(1)
    env = gym.make(env_id, max_episode_steps=episode_steps, preset="fast", observation_mode="flat")
    if record_dir is not None:
        env = RecordTrajectory(env, record_dir, formats=tuple(formats), instance=f"s{seed}")
    model = PPO("MlpPolicy", env, n_steps=256, batch_size=64, n_epochs=2, seed=seed, verbose=0, device="cpu")
    t0 = time.perf_counter()
    model.learn(total_timesteps=timesteps)
    env.close()                                  # the last episode's files finished: included
    dt = time.perf_counter() - t0
    files = [Path(f) for f in getattr(env, "files", [])]
    return timesteps / dt, len(files) // max(len(formats), 1), sum(f.stat().st_size for f in files if f.exists())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="cellenv/CellMigration-v0")
    ap.add_argument("--timesteps", type=int, default=1024)
    ap.add_argument("--episode-steps", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--formats", nargs="+", default=["rrd", "mcap"], choices=["rrd", "mcap"])
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    train(a.env, 256, a.episode_steps, 99, None, a.formats)          # imports, numba caches, torch warm
    plain, recorded, episodes, size = [], [], 0, 0
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(a.repeats):
            plain.append(train(a.env, a.timesteps, a.episode_steps, r, None, a.formats)[0])
            sps, episodes, size = train(a.env, a.timesteps, a.episode_steps, r, Path(tmp) / f"r{r}", a.formats)
            recorded.append(sps)
    p, q = statistics.median(plain), statistics.median(recorded)
    row = {"env": a.env, "timesteps": a.timesteps, "episode_steps": a.episode_steps, "formats": a.formats,
           "plain_steps_per_s": p, "recorded_steps_per_s": q, "kept_percent": 100 * q / p,
           "episodes_recorded": episodes, "bytes_per_run": size,
           "plain_all": plain, "recorded_all": recorded}
    if a.json:
        print(json.dumps(row, indent=2))
    else:
        print(f"{a.env}, PPO {a.timesteps} env steps, episodes of {a.episode_steps} actions, every episode recorded "
              f"({' + '.join(a.formats)}), median of {a.repeats}")
        print(f"unrecorded {p:.1f} steps/s, recorded {q:.1f} steps/s: {100 * q / p:.1f} % kept; "
              f"{episodes} episodes, {size / 2**20:.1f} MiB per run")
    return 0


if __name__ == "__main__":
    sys.exit(main())
