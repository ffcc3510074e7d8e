"""Train Stable-Baselines3 PPO on cellenv/PoreCrossing-v0 (get the cell through a pore narrower than itself).

    python examples/train_ppo_pore.py                                   # default budget → runs/ppo-pore/
    python examples/train_ppo_pore.py --timesteps 2048 --eval-seeds 2 --out runs/ppo-pore-smoke

Set-up: the ``fast`` preset, the env's harmonics codec (l = 1, 2: 8 numbers), the flat observation
rescaled by :class:`PorePolicyObservation` to ``[centroid/R, shape − 1, target/R, wall_gap]`` (every
entry O(1)); the env's own reward (progress along the axis to the exit / R − action cost, +5 on
crossing), 1500-action episodes; in training only, an episode that stalls at the wall is truncated by
the evaluation's stall rule (:class:`StallTruncation`).  SB3 PPO, ``MlpPolicy`` 64-64 with the initial
action noise σ = e^−1, γ = 0.99, CPU, one torch thread, ``n_envs`` envs in their own processes
(SubprocVecEnv; ``--vec dummy``: in-process).

Default budget: ``--timesteps 400000 --n-envs 2 --seed 0`` (docs/guide/pore-task.md gives the measured
run: wall time, load, the held-out result).  Output in ``--out``: ``policy.zip``, ``learning_curve.json``
/ ``.png`` (training episodes), ``evaluation.json`` (PPO and the ``--baselines``, default random, aim and
the Laplace controller, on the held-out seeds 10000..10000+N−1, evaluated over ``--eval-workers``
processes).
"""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from gymnasium import spaces  # noqa: E402

import cellenv  # noqa: E402,F401
from cellenv.envs.baseline_cli import Runner, run_seeds  # noqa: E402
from cellenv.envs.flow_baseline import summarize  # noqa: E402
from cellenv.envs.pore_baseline import _stalled, make_controller, run_episode  # noqa: E402
from cellenv.envs.pore_crossing import ENV_ID  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from train_ppo_flow import parse_training_args, plot_learning_curve, report_evaluations, train  # noqa: E402  (the same PPO set-up and curve)

DEFAULT_TIMESTEPS = 400_000
ENV_KWARGS = {"preset": "fast", "observation_mode": "flat"}
PPO_KWARGS = {"n_steps": 1024, "batch_size": 256, "n_epochs": 10, "learning_rate": 3e-4, "gamma": 0.99,
              "gae_lambda": 0.95, "clip_range": 0.2, "ent_coef": 0.0}
#: a narrower initial action noise than the other tasks' (σ = e^−1 = 0.37, not 0.61): the codec rescales
#: the whole pattern by max|f|, so noise on the seven other coefficients dilutes the front–rear contrast
#: that the narrow pores need (docs/guide/pore-task.md, "The Laplace argument")
POLICY_KWARGS = {"net_arch": [64, 64], "log_std_init": -1.0}
BASELINES = ("random", "aim", "laplace")


class PorePolicyObservation(gym.ObservationWrapper):
    """Flat ``[centroid, shape, target, wall_gap]`` → ``[centroid/R, shape − 1, target/R, wall_gap]``."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        base = env.unwrapped
        if getattr(base, "observation_mode", None) != "flat":
            raise ValueError("PorePolicyObservation needs observation_mode = 'flat'")
        self.radius = float(base.radius)
        self.k = base.shape_descriptor.n_directions
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=env.observation_space.shape, dtype=np.float32)

    def observation(self, obs):
        obs = np.asarray(obs, dtype=np.float64)
        k = self.k
        centroid, shape, t, gap = obs[:3], obs[3:3 + k], obs[3 + k:6 + k], obs[6 + k:]
        return np.concatenate([centroid / self.radius, shape - 1.0, t / self.radius, gap]).astype(np.float32)


class StallTruncation(gym.Wrapper):
    """Training only: truncate an episode that stalls against the wall, by the rule the evaluation cuts
    with (:func:`cellenv.envs.pore_baseline.run_episode`: the centroid advanced less than
    ``STALL_ADVANCE`` l along the axis over the last ``STALL_ACTIONS`` actions while touching the
    wall), so that the rollouts are not filled with a cell held at the pore's mouth (truncated, not
    terminated: the value is bootstrapped; ``info["stalled"]`` says so)."""

    def reset(self, **kwargs):
        self._xs = []
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._xs.append(float(info["centroid"][0]))
        if not (terminated or truncated) and _stalled(self._xs, {"wall_gap": info["wall_gap_min"]}):
            truncated = True
            info["stalled"] = True
        return obs, reward, terminated, truncated, info


def make_env(**overrides) -> gym.Env:
    """The evaluated env (flat observation rescaled by :class:`PorePolicyObservation`)."""
    return PorePolicyObservation(gym.make(ENV_ID, **{**ENV_KWARGS, **overrides}))


def make_training_env(**overrides) -> gym.Env:
    """:func:`make_env` with :class:`StallTruncation`."""
    return StallTruncation(_WallGapInfo(make_env(**overrides)))


class _WallGapInfo(gym.Wrapper):
    """Adds ``info["wall_gap_min"]`` (the smallest wall gap of the observation, / R) for :class:`StallTruncation`."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["wall_gap_min"] = float(np.min(obs[6 + self.env.k:]))
        return obs, reward, terminated, truncated, info


class PolicyController:
    """A trained SB3 model acting on dict observations (flattened and rescaled like :func:`make_env`)."""

    def __init__(self, model, env):
        self.model, self.base = model, env.unwrapped
        self.wrap = PorePolicyObservation(gym.make(ENV_ID, **ENV_KWARGS))

    def reset(self, seed=None) -> None:
        pass

    def __call__(self, obs) -> np.ndarray:
        action, _ = self.model.predict(self.wrap.observation(self.base.flatten_observation(obs)), deterministic=True)
        return np.asarray(action, dtype=np.float32)


def make_eval_controller(name: str, env, policy: str | None = None):
    """A controller for :func:`cellenv.envs.baseline_cli.run_seeds` (module level, so that its worker
    processes can build it): ``"ppo"`` loads the SB3 model at ``policy`` (one torch thread), else a baseline."""
    if name != "ppo":
        return make_controller(name, env)
    import torch
    from stable_baselines3 import PPO
    torch.set_num_threads(1)
    return PolicyController(PPO.load(policy, device="cpu"), env)


def main(argv=None) -> int:
    def add(p):
        p.add_argument("--baselines", default=",".join(BASELINES),
                       help="comma-separated baselines evaluated beside PPO on the same seeds (random, aim, "
                            "laplace; 'none': PPO only); default all three")
        p.add_argument("--eval-workers", type=int, default=None,
                       help="worker processes of the evaluation (default: one per core; the results do not depend on it)")
    a, out = parse_training_args(argv, __doc__.splitlines()[0], DEFAULT_TIMESTEPS, "runs/ppo-pore", add)
    baselines = [] if a.baselines == "none" else [b.strip() for b in a.baselines.split(",") if b.strip()]
    bad = [b for b in baselines if b not in BASELINES]
    if bad:
        raise SystemExit(f"--baselines = {a.baselines!r} is invalid: allowed are {', '.join(BASELINES)} "
                         f"(comma-separated) or 'none'")
    model, episodes, stats = train(a.timesteps, a.n_envs, a.seed, env_fn=make_training_env, ppo_kwargs=PPO_KWARGS,
                                   vec=a.vec, policy_kwargs=POLICY_KWARGS, progress_every=10)
    model.save(out / "policy.zip")
    (out / "learning_curve.json").write_text(json.dumps(episodes))
    plot_learning_curve(episodes, out / "learning_curve.png", title="PPO on PoreCrossing-v0")
    seeds = list(range(10_000, 10_000 + a.eval_seeds))
    report = {"env_id": ENV_ID, "env_kwargs": ENV_KWARGS, "ppo_kwargs": PPO_KWARGS, "policy_kwargs": POLICY_KWARGS,
              "training": stats, "eval_seeds": seeds}
    runner = Runner(make_eval_controller, run_episode)
    policy = str((out / "policy.zip").resolve())

    def run(name):
        kw = {"policy": policy} if name == "ppo" else {}
        return lambda: summarize(run_seeds(runner, ENV_ID, {"preset": "fast"}, name, seeds, workers=a.eval_workers,
                                           **kw))
    env = gym.make(ENV_ID, preset="fast")
    report_evaluations(out, report, [(n, run(n)) for n in ("ppo", *baselines)], env)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
