"""Train Stable-Baselines3 PPO on cellenv/Maze-v0 (find the way through a seeded maze by range finder).

    python examples/train_ppo_maze.py                                   # default budget → runs/ppo-maze/
    python examples/train_ppo_maze.py --timesteps 2048 --eval-seeds 2 --out runs/ppo-maze-smoke

Set-up: the ``fast`` preset, the ``polarity`` codec restricted to the maze plane by
:class:`PlanarAction` (the policy's 2 actions; p_z = 0), and :class:`MazePolicyObservation`: by
default (``--frame target``) the policy sees and acts in the frame of the target direction t̂
(t = target − centroid): ``[|t|/pitch, v∥/v_max, v⊥/v_max, previous action, range finder
resampled at φ_t + 2πk/K / ray_range]``, its action (a∥, a⊥) rotated back by φ_t.  Aiming is then
the constant action (1, 0) from every heading, and what remains to learn is how walls ahead bend it.
The policy starts at aiming (``--start aim``: the action head's bias (1, 0)).  The observations are stacked over the last ``--frames`` actions (default 4; memory of which way
along a wall it was going).  Training mazes put the target 1–5 passages away
(``--train-path-length 1:5``, a curriculum of near targets mixed in); evaluation uses the env as
registered (3–5 passages).  The env's own reward (path progress, +1 on success), 1,500-action
episodes.  SB3 PPO, ``MlpPolicy`` 64-64, CPU, one torch thread, ``n_envs`` envs, each in its own
process (SubprocVecEnv) on a machine with more than one core; the evaluation episodes run over
``n_envs`` forked processes too.

Default budget: ``--timesteps 300000 --n-envs 2 --seed 0``, training stopped after the rollout that
passes ``--max-train-minutes 20`` of wall time (so that training and evaluation fit in 30 minutes on a
shared 2-core machine; ``evaluation.json`` says which ended it and how many timesteps were trained).
Measured: docs/guide/maze-task.md, "PPO".  Output in ``--out``: ``policy.zip``,
``learning_curve.json`` / ``.png``, ``evaluation.json`` (PPO, random, aim and the wall follower on
held-out seeds, default 10000..10019).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from gymnasium import spaces  # noqa: E402

import cellenv  # noqa: E402,F401
from cellenv.envs.flow_baseline import episode_record  # noqa: E402
from cellenv.envs.maze import ENV_ID  # noqa: E402
from cellenv.envs.maze_baseline import make_controller, run_episode, summarize  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from train_ppo_flow import parse_training_args, plot_learning_curve, report_evaluations, train  # noqa: E402

DEFAULT_TIMESTEPS = 300_000
DEFAULT_FRAMES = 4
DEFAULT_FRAME = "target"
TRAIN_PATH_LENGTH = (1, 5)
#: the training wall-time limit of the default run, so that training plus evaluation fit in 30 min
MAX_TRAIN_MINUTES = 20.0
ENV_KWARGS = {"preset": "fast", "codec": "polarity", "observation_mode": "flat"}
PPO_KWARGS = {"n_steps": 1024, "batch_size": 256, "n_epochs": 10, "learning_rate": 3e-4, "gamma": 0.995,
              "gae_lambda": 0.95, "clip_range": 0.2, "ent_coef": 0.0}


class PlanarAction(gym.ActionWrapper):
    """A 2-D action (p_x, p_y) in [−1, 1]² → the env's polarity (p_x, p_y, 0)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

    def action(self, action):
        a = np.asarray(action, dtype=np.float32).reshape(2)
        return np.array([a[0], a[1], 0.0], dtype=np.float32)


class MazePolicyObservation(gym.Wrapper):
    """The policy's view of Maze-v0 (it reads only the env's observation), stacked over the last
    ``frames`` observations (oldest first; at reset the first observation fills the stack).

    ``frame="world"``: flat ``[target, velocity, walls]`` → ``[|t|/pitch, t̂_x, t̂_y, v_x/v_max,
    v_y/v_max, walls/ray_range]`` and the action (p_x, p_y) as it is.

    ``frame="target"``: everything in the frame whose first axis is t̂ (the direction to the target,
    angle φ from +x): ``[|t|/pitch, v∥/v_max, v⊥/v_max, a∥, a⊥, walls(φ + 2πk/K)/ray_range]``, with
    a the previous action in this frame and the range finder resampled at the rotated angles (linear
    interpolation between neighbouring rays, periodic); the policy's action (a∥, a⊥) is rotated by φ
    back to the maze frame before the env sees it.  The task is then the same from every heading:
    aiming at the target is the constant action (1, 0).  Every entry is O(1).
    """

    FRAMES = ("world", "target")

    def __init__(self, env: gym.Env, frames: int = DEFAULT_FRAMES, frame: str = "world"):
        super().__init__(env)
        base = env.unwrapped
        if getattr(base, "observation_mode", None) != "flat":
            raise ValueError(f"observation_mode = {getattr(base, 'observation_mode', None)!r} is invalid for "
                             f"MazePolicyObservation: allowed is 'flat'")
        if frames < 1:
            raise ValueError(f"frames = {frames!r} is invalid: allowed is an integer >= 1")
        if frame not in self.FRAMES:
            raise ValueError(f"frame = {frame!r} is invalid: allowed are {self.FRAMES}")
        self.pitch, self.vmax, self.range = float(base.pitch), float(base.top_speed), float(base.ray_range)
        self.n_rays = int(base.n_rays)
        self.frames, self.width, self.frame = int(frames), 5 + self.n_rays, frame
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(self.frames * self.width,), dtype=np.float32)
        self._stack = None
        self._axes = np.eye(2)             # rows: t̂ and t̂ turned by +90°, in the maze frame
        self._last = np.zeros(2)           # the previous action in the policy's frame

    def one(self, obs) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        t, v, walls = obs[:3], obs[3:6], obs[6:]
        d = float(np.hypot(t[0], t[1]))
        direction = t[:2] / d if d > 0 else np.array([1.0, 0.0])
        if self.frame == "world":
            return np.concatenate([[d / self.pitch], direction if d > 0 else np.zeros(2), v[:2] / self.vmax,
                                   walls / self.range])
        self._axes = np.array([[direction[0], direction[1]], [-direction[1], direction[0]]])
        phi = math.atan2(direction[1], direction[0])
        u = (phi / (2.0 * math.pi) * self.n_rays + np.arange(self.n_rays)) % self.n_rays
        k0 = np.floor(u).astype(int) % self.n_rays
        f = u - np.floor(u)
        rotated = (1.0 - f) * walls[k0] + f * walls[(k0 + 1) % self.n_rays]
        return np.concatenate([[d / self.pitch], self._axes @ v[:2] / self.vmax, self._last,
                               rotated / self.range])

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._last = np.zeros(2)
        self._stack = [self.one(obs)] * self.frames
        return self._stacked(), info

    def action(self, action) -> np.ndarray:
        """The policy's action → the (p_x, p_y) the env sees (rotated by φ in the target frame)."""
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(2), -1.0, 1.0)
        if self.frame == "world":
            return a.astype(np.float32)
        self._last = a
        return (self._axes.T @ a).astype(np.float32)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(self.action(action))
        self._stack = self._stack[1:] + [self.one(obs)]
        return self._stacked(), reward, terminated, truncated, info

    def _stacked(self) -> np.ndarray:
        return np.concatenate(self._stack).astype(np.float32)


def start_at_aim(model) -> None:
    """Make the new policy's mean action (1, 0) for every observation: the action head's bias is set to
    (1, 0), its weights are SB3's near-zero initial ones (orthogonal, gain 0.01).  In the target frame
    that is the aim controller; PPO then learns the corrections (its exploration noise is unchanged)."""
    import torch
    with torch.no_grad():
        model.policy.action_net.bias.copy_(torch.tensor([1.0, 0.0], dtype=model.policy.action_net.bias.dtype))


def make_env(frames: int = DEFAULT_FRAMES, frame: str = DEFAULT_FRAME, **overrides) -> gym.Env:
    return MazePolicyObservation(PlanarAction(gym.make(ENV_ID, **{**ENV_KWARGS, **overrides})), frames, frame)


def policy_episode(model, env, seed: int) -> dict:
    """One episode of the trained policy (deterministic) on ``env`` (a :func:`make_env`), as a baseline row."""
    t0 = time.perf_counter()
    obs, first = env.reset(seed=int(seed))
    info, total, steps = first, 0.0, 0
    while True:
        action, _ = model.predict(obs, deterministic=True)
        obs, r, term, trunc, info = env.step(action)
        total += r
        steps += 1
        if term or trunc:
            break
    return episode_record(seed, info, total, steps, t0, final_path_distance=float(info["path_distance"]),
                          initial_path_distance=float(first["path_distance"]),
                          crossings=int(env.unwrapped.sim.wall_crossings()))


def evaluate_policy(model, seeds, frames: int = DEFAULT_FRAMES, frame: str = DEFAULT_FRAME) -> dict:
    """The trained policy once per seed on :func:`make_env` (the default Maze-v0), summarised like the baselines."""
    env = make_env(frames, frame)
    try:
        return summarize([policy_episode(model, env, s) for s in seeds])
    finally:
        env.close()


#: what an evaluation worker needs (set before the workers fork) and the envs it made
_EVAL: dict = {}


def _evaluation_job(job):
    name, seed = job
    if name == "ppo":
        env = _EVAL.get("ppo_env") or _EVAL.setdefault("ppo_env", make_env(_EVAL["frames"], _EVAL["frame"]))
        return name, policy_episode(_EVAL["model"], env, seed)
    env = _EVAL.get("env") or _EVAL.setdefault("env", gym.make(ENV_ID, preset="fast"))
    return name, run_episode(env, make_controller(name, env), seed)


def evaluate_all(model, names, seeds, frames: int = DEFAULT_FRAMES, frame: str = DEFAULT_FRAME,
                 workers: int = 2) -> dict:
    """``{name: summary}``: the policy ("ppo") and the baselines in ``names`` once per seed on the
    default Maze-v0, each (name, seed) episode a job for a pool of ``workers`` forked processes (1: in
    this process).  Each episode is seeded by its reset, so the results do not depend on ``workers``."""
    import multiprocessing as mp

    jobs = [(n, int(s)) for s in seeds for n in names]
    _EVAL.clear()
    _EVAL.update(model=model, frames=frames, frame=frame)
    try:
        if workers <= 1 or "fork" not in mp.get_all_start_methods():
            done = [_evaluation_job(j) for j in jobs]
        else:
            with mp.get_context("fork").Pool(min(workers, len(jobs))) as pool:
                done = list(pool.imap_unordered(_evaluation_job, jobs, chunksize=1))
    finally:
        for key in ("ppo_env", "env"):
            if key in _EVAL:
                _EVAL[key].close()
        _EVAL.clear()
    return {n: summarize(sorted((e for m, e in done if m == n), key=lambda e: e["seed"])) for n in names}


class _Closable:
    def close(self):
        pass


def _path_length_arg(text: str):
    try:
        lo, _, hi = text.partition(":")
        pair = (int(lo), int(hi or lo))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--train-path-length = {text!r} is invalid: allowed is LOW:HIGH, "
                                         f"integers 1 <= LOW <= HIGH") from None
    if not 1 <= pair[0] <= pair[1]:
        raise argparse.ArgumentTypeError(f"--train-path-length = {text!r} is invalid: allowed is LOW:HIGH, "
                                         f"integers 1 <= LOW <= HIGH")
    return pair


def _minutes_arg(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"--max-train-minutes = {text!r} is invalid: allowed is a number >= 0 "
                                         f"(0: no limit)")
    return value


def _ppo_arg(text: str):
    key, sep, value = text.partition("=")
    if not sep or key not in PPO_KWARGS:
        raise argparse.ArgumentTypeError(f"--ppo = {text!r} is invalid: allowed is KEY=VALUE with KEY one of "
                                         f"{', '.join(PPO_KWARGS)}")
    try:
        return key, type(PPO_KWARGS[key])(float(value)) if isinstance(PPO_KWARGS[key], int) else float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--ppo = {text!r} is invalid: VALUE must be a number") from None


def main(argv=None) -> int:
    from cellenv.envs.baseline_cli import positive_workers as positive_int

    def extra(p):
        p.add_argument("--frames", type=positive_int, default=DEFAULT_FRAMES, help="observations stacked (default 4)")
        p.add_argument("--frame", choices=MazePolicyObservation.FRAMES, default=DEFAULT_FRAME,
                       help=f"the policy's frame (default {DEFAULT_FRAME}: along the target direction)")
        p.add_argument("--train-path-length", type=_path_length_arg, default=TRAIN_PATH_LENGTH,
                       metavar="LOW:HIGH", help="passages from start to target in the TRAINING mazes "
                       f"(default {TRAIN_PATH_LENGTH[0]}:{TRAIN_PATH_LENGTH[1]}; evaluation: the env's 3:5)")
        p.add_argument("--ppo", type=_ppo_arg, action="append", default=[], metavar="KEY=VALUE",
                       help="override one of PPO_KWARGS (repeatable)")
        p.add_argument("--eval-first-seed", type=int, default=10_000,
                       help="first evaluation seed (default 10000: the held-out seeds; tuning used others)")
        p.add_argument("--start", choices=("aim", "zero"), default="aim",
                       help="the initial policy's mean action: aim = (1, 0), i.e. at the target (default; needs "
                            "--frame target), zero = SB3's (0, 0)")
        p.add_argument("--no-baselines", action="store_true", help="evaluate only the policy")
        p.add_argument("--max-train-minutes", type=_minutes_arg, default=MAX_TRAIN_MINUTES,
                       help=f"stop training after the rollout that passes this wall time (default "
                            f"{MAX_TRAIN_MINUTES:g}; 0: no limit)")

    a, out = parse_training_args(argv, __doc__.splitlines()[0], DEFAULT_TIMESTEPS, "runs/ppo-maze", extra)
    ppo_kwargs = {**PPO_KWARGS, **dict(a.ppo)}
    train_kwargs = {"path_length": tuple(a.train_path_length)}
    t_start = time.perf_counter()
    if a.start == "aim" and a.frame != "target":
        raise SystemExit(f"--start = 'aim' is invalid with --frame = {a.frame!r}: allowed is --frame target "
                         f"(aiming is a constant action only there), or --start zero")
    model, episodes, stats = train(a.timesteps, a.n_envs, a.seed, vec=a.vec,
                                   env_fn=lambda: make_env(a.frames, a.frame, **train_kwargs), ppo_kwargs=ppo_kwargs,
                                   max_wall_s=60.0 * a.max_train_minutes if a.max_train_minutes > 0 else None,
                                   on_model=start_at_aim if a.start == "aim" else None)
    model.save(out / "policy.zip")
    (out / "learning_curve.json").write_text(json.dumps(episodes))
    plot_learning_curve(episodes, out / "learning_curve.png", title="PPO on Maze-v0 (training episodes)")
    seeds = list(range(a.eval_first_seed, a.eval_first_seed + a.eval_seeds))
    names = ["ppo"] + ([] if a.no_baselines else ["random", "aim", "bug"])
    t_eval = time.perf_counter()
    results = evaluate_all(model, names, seeds, a.frames, a.frame, workers=a.n_envs)
    stats["evaluation_wall_s"] = time.perf_counter() - t_eval
    report = {"env_id": ENV_ID, "env_kwargs": ENV_KWARGS, "train_env_kwargs": train_kwargs, "frames": a.frames,
              "frame": a.frame, "start": a.start, "ppo_kwargs": ppo_kwargs, "training": stats, "eval_seeds": seeds}
    report_evaluations(out, report, [(n, lambda n=n: results[n]) for n in names], _Closable())
    wall = time.perf_counter() - t_start
    report["script_wall_s"] = wall
    (out / "evaluation.json").write_text(json.dumps(report, indent=1))
    print(f"script wall time (training + evaluation) {wall:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
