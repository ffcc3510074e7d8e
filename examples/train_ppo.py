"""Train Stable-Baselines3 PPO to steer the cell to its target (cellenv/CellMigration-v0).

    pip install -e ".[rl]"                      # stable-baselines3 + torch (CPU)
    python examples/train_ppo.py                # the documented budget (below), writes runs/ppo/
    python examples/train_ppo.py --timesteps 4000 --eval-seeds 3 --out runs/ppo-smoke   # a quick look

Set-up: the ``fast`` preset (642 vertices), the ``polarity`` action codec (a = the polarity
vector, 3 numbers) and the flat observation ``[centroid, shape, t = target − centroid]``
rescaled by :class:`PolicyObservation` to ``[centroid/R, shape − 1, |t|/R, t/|t|]`` (R = the
cell radius, 10 l), the env's own reward unchanged, 400-action episodes.  SB3 PPO with
``MlpPolicy`` (64-64) on the CPU, ``n_envs`` envs each in its own process (``SubprocVecEnv``, the
default ``--vec auto`` on a machine with more than one core; ``--vec dummy`` steps them in-process),
one torch thread.

Documented budget (the defaults): ``--timesteps 300000 --n-envs 2 --seed 0 --torch-threads 1``.
On the 2-core development machine (load average ≈ 2 from other work) training took 327 s
(921 timesteps/s) and the whole run 5 min 43 s; the policy reached 100 % success in training
after ≈ 50k timesteps and reached the target on 20/20 held-out seeds (mean 46.6 τ vs 45.5 τ
for the scripted controller; random 0/20).  A heavily loaded machine (load ≈ 4) runs at
≈ 450–500 timesteps/s, ≈ 11 min.

Output in ``--out`` (default ``runs/ppo``):

* ``policy.zip`` — the trained policy (``stable_baselines3.PPO.load``); it acts on observations
  of :func:`make_env` (the rescaled flat observation);
* ``learning_curve.png`` — episode return and success rate vs timesteps (training episodes);
* ``learning_curve.json`` — the training episodes (timesteps, return, length, success);
* ``evaluation.json`` — success rate and mean time-to-target [τ] of the trained policy
  (deterministic), a uniformly random policy and the scripted
  :class:`cellenv.envs.baseline.PolarityController`, on held-out seeds (default 10000..10019);
  training episodes come from the RNG streams seeded with ``seed .. seed + n_envs − 1``.
"""
from __future__ import annotations

import argparse
import functools
import json
import math
import multiprocessing as mp
import os
import sys
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from gymnasium import spaces  # noqa: E402

import cellenv  # noqa: E402,F401  (registers cellenv/CellMigration-v0; selects a fork-safe numba layer)
from cellenv.envs.baseline import PolarityController, evaluate_controller  # noqa: E402
from cellenv.envs import ENV_ID  # noqa: E402

DEFAULT_TIMESTEPS = 300_000
DEFAULT_N_ENVS = 2
DEFAULT_EVAL_SEEDS = "10000:10020"
DEFAULT_TORCH_THREADS = 1
#: "auto": SubprocVecEnv (one process per env, every core busy) when the machine has more than one
#: core and n_envs > 1, else DummyVecEnv (in-process)
DEFAULT_VEC = "auto"
ENV_KWARGS = {"preset": "fast", "codec": "polarity", "observation_mode": "flat"}
# PPO settings (SB3 defaults except n_steps, batch_size and the initial exploration noise)
PPO_KWARGS = {"n_steps": 1024, "batch_size": 256, "n_epochs": 10, "learning_rate": 3e-4, "gamma": 0.99,
              "gae_lambda": 0.95, "clip_range": 0.2, "ent_coef": 0.0}
POLICY_KWARGS = {"net_arch": [64, 64], "log_std_init": -0.5}


class PolicyObservation(gym.ObservationWrapper):
    """Flat ``[centroid, shape, t]`` (3 + K + 3,) → ``[centroid/R, shape − 1, |t|/R, t̂]`` (3 + K + 4,).

    ``t`` = target − centroid [l], t̂ = t/|t| (zeros at t = 0), R = the cell's initial radius
    (10 l): every entry is O(1) (targets start 0.8–1.2 R away; a sphere's shape entries are
    zeros).  The target in polar form carries the same information as ``t`` but keeps the
    direction at full scale close to the target, where ``t`` itself shrinks to ~0 (a policy fed
    ``t`` slows down there and can stall a few l short).  The last 3 entries point along t, so
    :class:`cellenv.envs.baseline.PolarityController` works on this observation unchanged.
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        base = env.unwrapped
        if getattr(base, "observation_mode", None) != "flat":
            raise ValueError(f"observation_mode = {getattr(base, 'observation_mode', None)!r} is invalid for "
                             f"PolicyObservation: allowed is 'flat'")
        self.radius = float(base.radius)
        self.n_shape = env.observation_space.shape[0] - 6
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(self.n_shape + 7,), dtype=np.float32)

    def observation(self, obs):
        obs = np.asarray(obs, dtype=np.float64)
        t = obs[-3:]
        d = float(np.linalg.norm(t))
        direction = t / d if d > 0 else np.zeros(3)
        return np.concatenate([obs[:3] / self.radius, obs[3:-3] - 1.0, [d / self.radius], direction]
                              ).astype(np.float32)


def make_env(**overrides) -> gym.Env:
    """The env PPO is trained and evaluated on: ``CellMigration-v0`` (fast, polarity, flat) + PolicyObservation."""
    return PolicyObservation(gym.make(ENV_ID, **{**ENV_KWARGS, **overrides}))


def parse_seeds(text: str) -> list[int]:
    """``"N"`` → 10000..10000+N−1; ``"A:B"`` → A..B−1; ``"a,b,c"`` → those seeds."""
    text = str(text).strip()
    try:
        if ":" in text:
            a, b = (int(s) for s in text.split(":"))
            seeds = list(range(a, b))
        elif "," in text:
            seeds = [int(s) for s in text.split(",") if s.strip()]
        else:
            seeds = list(range(10_000, 10_000 + int(text)))
    except ValueError:
        seeds = []
    if not seeds or min(seeds) < 0:
        raise ValueError(f"--eval-seeds = {text!r} is invalid: allowed is a count N >= 1 (seeds 10000..), "
                         f"a range A:B with 0 <= A < B, or a comma-separated list of seeds >= 0")
    return seeds


# ----------------------------------------------------------------------------------------------
# training
# ----------------------------------------------------------------------------------------------

def _callback_class():
    from stable_baselines3.common.callbacks import BaseCallback

    class LearningCurve(BaseCallback):
        """Records every finished training episode and prints a progress line every ``every_s`` s."""

        def __init__(self, total: int, every_s: float = 30.0, stream=sys.stdout):
            super().__init__()
            self.total, self.every_s, self.stream = int(total), float(every_s), stream
            self.episodes: list[dict] = []
            self._t0 = self._last = None

        def _on_training_start(self) -> None:
            self._t0 = self._last = time.perf_counter()

        def _on_step(self) -> bool:
            for info, done in zip(self.locals["infos"], self.locals["dones"]):
                if done and "episode" in info:
                    ep = info["episode"]
                    self.episodes.append({"timesteps": int(self.num_timesteps), "return": float(ep["r"]),
                                          "length": int(ep["l"]), "success": bool(info.get("is_success", False))})
            now = time.perf_counter()
            if self.stream is not None and now - self._last >= self.every_s:
                self._last = now
                self.stream.write(self.progress_line(now) + "\n")
                self.stream.flush()
            return True

        def progress_line(self, now: float | None = None) -> str:
            now = time.perf_counter() if now is None else now
            elapsed = now - self._t0
            recent = self.episodes[-50:]
            if recent:
                stats = (f"last {len(recent)} episodes: return {np.mean([e['return'] for e in recent]):+.3f}, "
                         f"success {np.mean([e['success'] for e in recent]):.0%}, "
                         f"length {np.mean([e['length'] for e in recent]):.0f}")
            else:
                stats = "no finished episode yet"
            return (f"  {self.num_timesteps:>8d}/{self.total} steps  {elapsed:6.0f} s  "
                    f"{self.num_timesteps / max(elapsed, 1e-9):6.0f} steps/s  {stats}")

    return LearningCurve


def train(timesteps: int = DEFAULT_TIMESTEPS, n_envs: int = DEFAULT_N_ENVS, seed: int = 0,
          torch_threads: int = DEFAULT_TORCH_THREADS, vec: str = DEFAULT_VEC, progress_every_s: float = 30.0,
          stream=sys.stdout, preset: str | None = None):
    """Train PPO; returns ``(model, episodes, stats)``.

    ``episodes``: one dict per finished training episode (``timesteps``, ``return``, ``length``,
    ``success``); ``stats``: ``timesteps``, ``wall_s`` (learn() only) and ``timesteps_per_s``.
    """
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    for name, value, low in (("timesteps", timesteps, 1), ("n_envs", n_envs, 1), ("torch_threads", torch_threads, 1)):
        if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < low:
            raise ValueError(f"{name} = {value!r} is invalid: allowed is an integer >= {low}")
    if vec not in ("auto", "subproc", "dummy"):
        raise ValueError(f"vec = {vec!r} is invalid: allowed are 'auto', 'subproc', 'dummy'")
    torch.set_num_threads(int(torch_threads))
    if vec == "auto":
        vec = "subproc" if (os.cpu_count() or 1) > 1 else "dummy"
    vec_cls = SubprocVecEnv if (vec == "subproc" and n_envs > 1) else DummyVecEnv
    # fork: the workers start in milliseconds and need not re-import this script (cellenv selects numba's
    # fork-safe workqueue layer on import); SB3's default elsewhere (forkserver or spawn)
    vec_kwargs = ({"start_method": "fork"} if vec_cls is SubprocVecEnv and "fork" in mp.get_all_start_methods()
                  else None)
    env_fn = make_env if preset is None else functools.partial(make_env, preset=preset)
    venv = make_vec_env(env_fn, n_envs=int(n_envs), seed=int(seed), vec_env_cls=vec_cls,
                        vec_env_kwargs=vec_kwargs, monitor_kwargs={"info_keywords": ("is_success",)})
    try:
        n_steps = PPO_KWARGS["n_steps"]
        batch = PPO_KWARGS["batch_size"]
        kwargs = dict(PPO_KWARGS)
        if timesteps < n_steps * n_envs:         # tiny budgets (smoke tests): one short rollout
            kwargs["n_steps"] = max(64, -(-int(timesteps) // int(n_envs)))
            kwargs["batch_size"] = min(batch, kwargs["n_steps"] * int(n_envs))
        model = PPO("MlpPolicy", venv, policy_kwargs=dict(POLICY_KWARGS), seed=int(seed), device="cpu",
                    verbose=0, **kwargs)
        curve = _callback_class()(int(timesteps), every_s=progress_every_s, stream=stream)
        t0 = time.perf_counter()
        model.learn(total_timesteps=int(timesteps), callback=curve)
        wall = time.perf_counter() - t0
        if stream is not None:
            stream.write(curve.progress_line() + "\n")
    finally:
        venv.close()
    stats = {"timesteps": int(model.num_timesteps), "wall_s": wall, "timesteps_per_s": model.num_timesteps / wall,
             "n_envs": int(n_envs), "seed": int(seed), "torch_threads": int(torch_threads), "vec": vec_cls.__name__,
             "episodes": len(curve.episodes)}
    return model, curve.episodes, stats


def plot_learning_curve(episodes: list[dict], path, window: int = 50) -> Path:
    """Episode return and success rate vs timesteps (points: episodes; line: rolling mean)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    if episodes:
        t = np.array([e["timesteps"] for e in episodes])
        r = np.array([e["return"] for e in episodes])
        s = np.array([e["success"] for e in episodes], dtype=float)
        w = max(1, min(window, len(episodes)))
        kernel = np.ones(w) / w
        ax1.plot(t, r, ".", ms=2, alpha=0.3, color="tab:blue")
        ax1.plot(t[w - 1:], np.convolve(r, kernel, "valid"), color="tab:blue", label=f"mean of {w} episodes")
        ax2.plot(t, s, "|", ms=4, alpha=0.2, color="tab:green")
        ax2.plot(t[w - 1:], np.convolve(s, kernel, "valid"), color="tab:green", label=f"mean of {w} episodes")
        ax1.legend(loc="lower right")
        ax2.legend(loc="lower right")
    ax1.set_ylabel("episode return")
    ax2.set_ylabel("success rate")
    ax2.set_ylim(-0.05, 1.05)
    ax2.set_xlabel("timesteps (env steps = actions)")
    ax1.set_title("PPO on cellenv/CellMigration-v0 (fast preset, polarity codec): training episodes")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


# ----------------------------------------------------------------------------------------------
# evaluation
# ----------------------------------------------------------------------------------------------

class PolicyController:
    """A trained SB3 model as a controller: observation (of :func:`make_env`) → deterministic action."""

    def __init__(self, model):
        self.model = model

    def __call__(self, obs) -> np.ndarray:
        action, _ = self.model.predict(np.asarray(obs, dtype=np.float32), deterministic=True)
        return np.asarray(action, dtype=np.float32)


class RandomController:
    """Uniformly random actions in ``Box(-1, 1, (dim,))`` from its own seeded generator."""

    def __init__(self, dim: int = 3, seed: int = 0):
        self.dim = int(dim)
        self.rng = np.random.default_rng(seed)

    def __call__(self, obs) -> np.ndarray:
        return self.rng.uniform(-1.0, 1.0, self.dim).astype(np.float32)


def _summary(result: dict) -> dict:
    def num(x):
        return None if x is None or (isinstance(x, float) and not math.isfinite(x)) else x
    eps = [{k: num(v) for k, v in e.items() if k != "wall_s"} for e in result["episodes"]]
    return {"success_rate": result["success_rate"], "mean_time_to_target": num(result["mean_time_to_target"]),
            "mean_steps_to_target": num(result["mean_steps_to_target"]), "mean_return": num(result["mean_return"]),
            "episodes": eps}


def evaluate(model, seeds, preset: str | None = None) -> dict:
    """Success rate and mean time-to-target of PPO (deterministic), random and scripted on ``seeds``
    (on ``preset``, default the training env's)."""
    seeds = [int(s) for s in seeds]
    env = make_env() if preset is None else make_env(preset=preset)
    try:
        out = {}
        for name, ctrl in (("ppo", PolicyController(model)), ("random", RandomController(3, seed=seeds[0])),
                           ("scripted", PolarityController())):
            out[name] = _summary(evaluate_controller(ctrl, seeds=seeds, env=env))
    finally:
        env.close()
    return out


def format_evaluation(ev: dict, seeds) -> str:
    lines = [f"evaluation on {len(seeds)} held-out seeds ({seeds[0]}..{seeds[-1]}):"]
    for name, label in (("ppo", "PPO (deterministic)"), ("random", "random policy"),
                        ("scripted", "scripted polarity")):
        r = ev[name]
        ttt = "n/a" if r["mean_time_to_target"] is None else (f"{r['mean_time_to_target']:.1f} τ "
                                                              f"({r['mean_steps_to_target']:.0f} actions)")
        lines.append(f"  {label:20s} success {r['success_rate']:6.0%}  mean time-to-target {ttt:22s} "
                     f"mean return {r['mean_return']:+.3f}")
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# command line
# ----------------------------------------------------------------------------------------------

def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--timesteps", type=int, default=DEFAULT_TIMESTEPS, help="total training env steps")
    p.add_argument("--n-envs", type=int, default=DEFAULT_N_ENVS, help="parallel training envs")
    p.add_argument("--seed", type=int, default=0, help="training seed (env i starts from seed + i)")
    p.add_argument("--out", default="runs/ppo", help="output directory")
    p.add_argument("--eval-seeds", default=DEFAULT_EVAL_SEEDS,
                   help="held-out seeds: a count N (10000..10000+N-1), a range A:B or a list a,b,c")
    p.add_argument("--torch-threads", type=int, default=DEFAULT_TORCH_THREADS, help="torch.set_num_threads")
    p.add_argument("--vec", choices=("auto", "subproc", "dummy"), default=DEFAULT_VEC,
                   help="SubprocVecEnv (one process per env), DummyVecEnv (in-process) or auto (subproc "
                        "on a machine with more than one core)")
    p.add_argument("--progress-every", type=float, default=30.0, help="seconds between progress lines")
    p.add_argument("--preset", default=ENV_KWARGS["preset"], choices=sorted(cellenv.envs.ENV_PRESETS),
                   help="env preset to train on")
    p.add_argument("--eval-presets", default=None,
                   help="comma-separated presets to evaluate the policy on (default: the training preset), "
                        "e.g. draft,fast to check that a policy trained on draft transfers to fast")
    return p


def main(argv=None) -> int:
    a = build_parser().parse_args(argv)
    try:
        seeds = parse_seeds(a.eval_seeds)
    except ValueError as err:
        build_parser().error(str(err))
    for flag, value in (("--timesteps", a.timesteps), ("--n-envs", a.n_envs), ("--torch-threads", a.torch_threads)):
        if value < 1:
            build_parser().error(f"{flag} = {value} is invalid: allowed is an integer >= 1")
    if a.seed < 0:
        build_parser().error(f"--seed = {a.seed} is invalid: allowed is an integer >= 0")
    eval_presets = [a.preset] if a.eval_presets is None else [x.strip() for x in a.eval_presets.split(",")]
    bad = [x for x in eval_presets if x not in cellenv.envs.ENV_PRESETS]
    if bad or not eval_presets:
        build_parser().error(f"--eval-presets = {a.eval_presets!r} is invalid: allowed are comma-separated "
                             f"presets from {', '.join(cellenv.envs.ENV_PRESETS)}")
    if not (a.progress_every > 0):
        build_parser().error(f"--progress-every = {a.progress_every} is invalid: allowed is a number of seconds > 0")
    train_seeds = set(range(a.seed, a.seed + a.n_envs))
    if train_seeds & set(seeds):
        build_parser().error(f"--eval-seeds overlap the training seeds {sorted(train_seeds & set(seeds))}: "
                             f"allowed are seeds outside {a.seed}..{a.seed + a.n_envs - 1}")
    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        print("train_ppo.py needs stable-baselines3 and torch: pip install -e \".[rl]\"", file=sys.stderr)
        return 2
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    env_kwargs = {**ENV_KWARGS, "preset": a.preset}
    print(f"training PPO on {ENV_ID} {env_kwargs}: {a.timesteps} timesteps, {a.n_envs} envs ({a.vec}), "
          f"seed {a.seed}, torch threads {a.torch_threads}")
    model, episodes, stats = train(a.timesteps, a.n_envs, a.seed, a.torch_threads, a.vec, a.progress_every,
                                   preset=a.preset)
    print(f"trained {stats['timesteps']} timesteps in {stats['wall_s']:.0f} s "
          f"({stats['timesteps_per_s']:.0f} timesteps/s, {stats['episodes']} episodes)")
    model.save(out / "policy.zip")
    png = plot_learning_curve(episodes, out / "learning_curve.png")
    (out / "learning_curve.json").write_text(json.dumps(episodes))
    t0 = time.perf_counter()
    evs = {}
    for ep in eval_presets:
        evs[ep] = evaluate(model, seeds, preset=ep)
        print(f"[{ep} preset] " + format_evaluation(evs[ep], seeds))
    ev = evs[eval_presets[0]]
    eval_s = time.perf_counter() - t0
    report = {"env_id": ENV_ID, "env_kwargs": env_kwargs,
              "observation": "PolicyObservation(flat): [centroid/R, shape - 1, |t|/R, t/|t|]",
              "ppo_kwargs": PPO_KWARGS, "policy_kwargs": POLICY_KWARGS, "training": stats,
              "eval_seeds": seeds, "eval_wall_s": eval_s, **ev,
              **({"by_eval_preset": evs} if len(evs) > 1 else {})}
    (out / "evaluation.json").write_text(json.dumps(report, indent=2))
    print(f"wrote {out / 'policy.zip'}, {png}, {out / 'evaluation.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
