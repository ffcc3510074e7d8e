"""Train Stable-Baselines3 PPO on cellenv/FlowNavigation-v0 (reach a target against an unseen flow).

    python examples/train_ppo_flow.py                                   # recommended budget → runs/ppo-flow/
    python examples/train_ppo_flow.py --timesteps 2048 --eval-seeds 2 --out runs/ppo-flow-smoke

Set-up: the ``fast`` preset, the ``polarity`` codec, the flat observation rescaled by
:class:`FlowPolicyObservation` to ``[centroid/R, last_action, shape − 1, |t|/R, t̂, velocity/v_max]``
(t = target − centroid, v_max = the top migration speed 0.2 l/τ): velocity − last_action (in
v_max units) is the drift the policy has to infer; the env's own reward (progress/R − action cost,
+1 on success), 1000-action episodes.  SB3 PPO, ``MlpPolicy`` 64-64, CPU, one torch thread,
``n_envs`` envs, each in its own process (SubprocVecEnv) on a machine with more than one core
(``--vec dummy``: in-process).

Default budget: ``--timesteps 500000 --n-envs 2 --seed 0`` — measured (README "Task suite"): 1,077 s
of CPU on one core in all; 20/20 held-out seeds in 41.0 τ, against 37.3 τ for the drift-compensating
controller (PPO learned to aim, not to compensate).  Output in ``--out``: ``policy.zip``,
``learning_curve.json`` / ``.png`` (training episodes), ``evaluation.json`` (PPO, random, aim
and drift-compensating controllers on held-out seeds, default 10000..10019).
"""
from __future__ import annotations

import argparse
import json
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
from cellenv.envs.flow_baseline import (AimController, DriftCompensatingController, RandomController,  # noqa: E402
                                        evaluate)
from cellenv.envs.flow_navigation import ENV_ID  # noqa: E402

DEFAULT_TIMESTEPS = 500_000
ENV_KWARGS = {"preset": "fast", "codec": "polarity", "observation_mode": "flat"}
PPO_KWARGS = {"n_steps": 1024, "batch_size": 256, "n_epochs": 10, "learning_rate": 3e-4, "gamma": 0.995,
              "gae_lambda": 0.95, "clip_range": 0.2, "ent_coef": 0.0}
POLICY_KWARGS = {"net_arch": [64, 64], "log_std_init": -0.5}


class FlowPolicyObservation(gym.ObservationWrapper):
    """Flat ``[centroid, last_action, shape, target, velocity]`` → ``[centroid/R, last_action, shape − 1,
    |t|/R, t̂, velocity/v_max]`` (every entry O(1))."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        base = env.unwrapped
        if getattr(base, "observation_mode", None) != "flat":
            raise ValueError(f"observation_mode = {getattr(base, 'observation_mode', None)!r} is invalid for "
                             f"FlowPolicyObservation: allowed is 'flat'")
        self.radius, self.vmax, self.na = float(base.radius), float(base.top_speed), int(base.codec.dim)
        n = env.observation_space.shape[0] + 1
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float32)

    def observation(self, obs):
        obs = np.asarray(obs, dtype=np.float64)
        na = self.na
        centroid, action = obs[:3], obs[3:3 + na]
        shape, t, v = obs[3 + na:-6], obs[-6:-3], obs[-3:]
        d = float(np.linalg.norm(t))
        direction = t / d if d > 0 else np.zeros(3)
        return np.concatenate([centroid / self.radius, action, shape - 1.0, [d / self.radius], direction,
                               v / self.vmax]).astype(np.float32)


def make_env(**overrides) -> gym.Env:
    return FlowPolicyObservation(gym.make(ENV_ID, **{**ENV_KWARGS, **overrides}))


class PolicyController:
    """A trained SB3 model acting on dict observations (flattened and rescaled like :func:`make_env`)."""

    def __init__(self, model, env):
        self.model, self.wrapper = model, FlowPolicyObservation(gym.make(ENV_ID, **ENV_KWARGS))
        self.base = env.unwrapped

    def __call__(self, obs) -> np.ndarray:
        flat = self.wrapper.observation(self.base.flatten_observation(obs))
        action, _ = self.model.predict(flat, deterministic=True)
        return np.asarray(action, dtype=np.float32)


def vec_env_class(vec: str, n_envs: int):
    """(SB3 vec-env class, its kwargs) for ``vec`` = "auto" (SubprocVecEnv on a machine with more than
    one core and n_envs > 1, else DummyVecEnv), "subproc" or "dummy"."""
    import multiprocessing as mp

    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv
    if vec not in ("auto", "subproc", "dummy"):
        raise ValueError(f"vec = {vec!r} is invalid: allowed are 'auto', 'subproc', 'dummy'")
    if vec == "auto":
        vec = "subproc" if (os.cpu_count() or 1) > 1 else "dummy"
    if vec == "subproc" and n_envs > 1:
        # fork: the workers start in milliseconds and need not re-import the script
        return SubprocVecEnv, ({"start_method": "fork"} if "fork" in mp.get_all_start_methods() else None)
    return DummyVecEnv, None


def train(timesteps: int, n_envs: int, seed: int, stream=sys.stdout, env_fn=None, ppo_kwargs=None,
          vec: str = "auto", policy_kwargs=None, progress_every: int = 0, max_wall_s: float | None = None,
          on_model=None):
    """Train PPO on ``env_fn()`` (default :func:`make_env`) over ``n_envs`` envs (``vec``: see
    :func:`vec_env_class`; ``policy_kwargs`` default :data:`POLICY_KWARGS`) for ``timesteps``, or until
    ``max_wall_s`` seconds of training have passed (checked after each rollout; None: no limit;
    ``stats["stopped_by_wall"]`` says which ended it); ``progress_every`` > 0: a line on ``stream`` every
    that many training episodes; ``on_model(model)``, if given, is called on the new model before training
    (e.g. to initialise the policy); returns ``(model, episodes, stats)``."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

    class Curve(BaseCallback):
        def __init__(self):
            super().__init__()
            self.episodes = []
            self.out_of_time = False

        def _on_rollout_end(self) -> None:
            if max_wall_s is not None and time.perf_counter() - t0 >= max_wall_s:
                self.out_of_time = True

        def _on_step(self) -> bool:
            if self.out_of_time:
                return False
            for info, done in zip(self.locals["infos"], self.locals["dones"]):
                if done and "episode" in info:
                    self.episodes.append({"timesteps": int(self.num_timesteps), "return": float(info["episode"]["r"]),
                                          "length": int(info["episode"]["l"]),
                                          "success": bool(info.get("is_success", False))})
                    n = len(self.episodes)
                    if progress_every > 0 and stream is not None and n % progress_every == 0:
                        last = self.episodes[-progress_every:]
                        print(f"{time.perf_counter() - t0:7.0f} s  {self.num_timesteps} timesteps  {n} episodes; "
                              f"last {len(last)}: success {sum(e['success'] for e in last)}, mean return "
                              f"{np.mean([e['return'] for e in last]):+.2f}", file=stream, flush=True)
            return True

    torch.set_num_threads(1)
    vec_cls, vec_kwargs = vec_env_class(vec, n_envs)
    venv = make_vec_env(make_env if env_fn is None else env_fn, n_envs=n_envs, seed=seed, vec_env_cls=vec_cls,
                        vec_env_kwargs=vec_kwargs, monitor_kwargs={"info_keywords": ("is_success",)})
    kwargs = dict(PPO_KWARGS if ppo_kwargs is None else ppo_kwargs)
    # small budgets: the largest power of two ≤ timesteps / n_envs (≥ 64), so that batches divide the rollout
    kwargs["n_steps"] = min(kwargs["n_steps"], 1 << max(6, (max(1, timesteps // n_envs)).bit_length() - 1))
    kwargs["batch_size"] = min(kwargs["batch_size"], kwargs["n_steps"] * n_envs)
    model = PPO("MlpPolicy", venv, policy_kwargs=dict(POLICY_KWARGS if policy_kwargs is None else policy_kwargs),
                seed=seed, device="cpu", verbose=0, **kwargs)
    if on_model is not None:
        on_model(model)
    cb = Curve()
    t0 = time.perf_counter()
    model.learn(total_timesteps=timesteps, callback=cb)
    wall = time.perf_counter() - t0
    venv.close()
    stats = {"timesteps": int(model.num_timesteps), "wall_s": wall, "timesteps_per_s": model.num_timesteps / wall,
             "episodes": len(cb.episodes), "n_envs": int(n_envs), "vec": vec_cls.__name__,
             "max_wall_s": max_wall_s, "stopped_by_wall": bool(cb.out_of_time)}
    if stream is not None:
        print(f"trained {stats['timesteps']} timesteps in {wall:.0f} s ({stats['timesteps_per_s']:.0f}/s)"
              + (f", stopped by the wall-time limit of {max_wall_s:.0f} s" if cb.out_of_time else ""), file=stream)
    return model, cb.episodes, stats


def learning_curve_figure(episodes, title: str = "PPO on FlowNavigation-v0"):
    """The learning curve as a matplotlib figure of two panels sharing the timesteps axis: the episode
    return (points) above, the success rate (a trailing mean) below, each on its own labelled axis."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_r, ax_s) = plt.subplots(2, 1, figsize=(6, 4.5), sharex=True)
    if episodes:
        x = [e["timesteps"] for e in episodes]
        ax_r.plot(x, [e["return"] for e in episodes], ".", ms=3, alpha=0.4, color="tab:blue")
        k = max(1, len(episodes) // 20)
        # a trailing mean over full windows only (zero padding at the ends would read as a drop)
        succ = np.convolve([float(e["success"]) for e in episodes], np.ones(k) / k, mode="valid")
        ax_s.plot(x[k - 1:], succ, "-", color="tab:green", label=f"mean of the last {k} episodes")
        ax_s.legend(loc="lower right")
    ax_r.set_ylabel("episode return")
    ax_s.set_ylabel("success rate")
    ax_s.set_ylim(-0.05, 1.05)
    ax_s.set_xlabel("timesteps (env steps = actions)")
    ax_r.set_title(title)
    for ax in (ax_r, ax_s):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def plot_learning_curve(episodes, path: Path, title: str = "PPO on FlowNavigation-v0") -> Path:
    """:func:`learning_curve_figure` saved as a PNG at ``path``."""
    import matplotlib.pyplot as plt

    fig = learning_curve_figure(episodes, title)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def parse_training_args(argv, description: str, default_timesteps: int, default_out: str, add_arguments=None):
    """The command line the PPO examples share; returns ``(args, out)`` with the folder ``out`` created.
    ``add_arguments(parser)``: a script's own flags, added before parsing."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--timesteps", type=int, default=default_timesteps)
    p.add_argument("--n-envs", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--eval-seeds", type=int, default=20, help="N held-out seeds 10000..10000+N-1")
    p.add_argument("--out", default=default_out)
    p.add_argument("--vec", choices=("auto", "subproc", "dummy"), default="auto",
                   help="SubprocVecEnv (one process per env), DummyVecEnv (in-process) or auto (default: "
                        "subproc on a machine with more than one core)")
    if add_arguments is not None:
        add_arguments(p)
    a = p.parse_args(argv)
    for flag, value, low in (("--timesteps", a.timesteps, 1), ("--n-envs", a.n_envs, 1),
                             ("--eval-seeds", a.eval_seeds, 1), ("--seed", a.seed, 0)):
        if value < low:
            p.error(f"{flag} = {value} is invalid: allowed is an integer >= {low}")
    if a.seed + a.n_envs > 10_000:
        p.error(f"--seed = {a.seed} is invalid: training seeds must stay below the held-out seeds 10000..")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    return a, out


def report_evaluations(out: Path, report: dict, evaluations, env, width: int = 13) -> None:
    """Run each ``(name, evaluate)`` of ``evaluations`` (a callable returning a baseline summary),
    print its line, close ``env`` and write ``report`` plus the summaries to ``out/evaluation.json``."""
    for name, run in evaluations:
        r = run()
        report[name] = r
        ttt = "—" if r["mean_time_to_success"] is None else f"{r['mean_time_to_success']:.1f} τ"
        print(f"{name:{width}s} success {r['n_success']}/{r['n']}  mean time to success {ttt}  "
              f"return {r['mean_return']:+.3f} ± {r['std_return']:.3f}")
    env.close()
    (out / "evaluation.json").write_text(json.dumps(report, indent=1))
    print(f"wrote {out}/policy.zip, learning_curve.png, evaluation.json")


def main(argv=None) -> int:
    a, out = parse_training_args(argv, __doc__.splitlines()[0], DEFAULT_TIMESTEPS, "runs/ppo-flow")
    model, episodes, stats = train(a.timesteps, a.n_envs, a.seed, vec=a.vec)
    model.save(out / "policy.zip")
    (out / "learning_curve.json").write_text(json.dumps(episodes))
    plot_learning_curve(episodes, out / "learning_curve.png")
    seeds = list(range(10_000, 10_000 + a.eval_seeds))
    env = gym.make(ENV_ID, preset="fast", codec="polarity")
    vmax = env.unwrapped.top_speed
    report = {"env_id": ENV_ID, "env_kwargs": ENV_KWARGS, "ppo_kwargs": PPO_KWARGS, "training": stats,
              "eval_seeds": seeds}
    controllers = (("ppo", PolicyController(model, env)), ("random", RandomController(3)),
                   ("aim", AimController()), ("compensating", DriftCompensatingController(vmax)))
    runs = [(n, lambda c=c: evaluate(c, seeds, env=env)) for n, c in controllers]
    report_evaluations(out, report, runs, env)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
