"""Train Stable-Baselines3 PPO on cellenv/SelfPolarizingCell-v0 (steer a self-polarized cell by a weak nudge).

    python examples/train_ppo_selfpol.py                                # recommended budget → runs/ppo-selfpol/
    python examples/train_ppo_selfpol.py --timesteps 2048 --eval-seeds 2 --out runs/ppo-selfpol-smoke

Set-up: the ``fast`` preset, the ``polarity`` codec (ΔΓ = 0.2 added to the regulator's tension), the
flat observation rescaled by :class:`SelfPolPolicyObservation` to ``[centroid/R, c − 1, shape − 1,
|t|/R, t̂, p̂]`` (c the regulator samples, t = target − centroid, p̂ = the polarity read off c as the
scripted controller does); the env's own reward (progress/R − action cost, +2 on success),
1500-action episodes.  SB3 PPO, ``MlpPolicy`` 64-64, CPU, one torch thread, ``n_envs`` in-process
envs (DummyVecEnv).

Default budget: ``--timesteps 400000 --n-envs 2 --seed 0`` (≈ 20 min on the shared 2-core
development machine; see README "Task suite").  Output in ``--out``: ``policy.zip``,
``learning_curve.json`` / ``.png`` (training episodes), ``evaluation.json`` (PPO, random, aim and
steer controllers on held-out seeds, default 10000..10019).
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
from cellenv.envs.self_polarizing import ENV_ID, polarity_of  # noqa: E402
from cellenv.envs.selfpol_baseline import AimController, RandomController, SteerController, evaluate  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from train_ppo_flow import parse_training_args, plot_learning_curve, report_evaluations, train  # noqa: E402  (the same PPO set-up and curve)

DEFAULT_TIMESTEPS = 400_000
ENV_KWARGS = {"preset": "fast", "codec": "polarity", "observation_mode": "flat"}
PPO_KWARGS = {"n_steps": 1024, "batch_size": 256, "n_epochs": 10, "learning_rate": 3e-4, "gamma": 0.995,
              "gae_lambda": 0.95, "clip_range": 0.2, "ent_coef": 0.0}


class SelfPolPolicyObservation(gym.ObservationWrapper):
    """Flat ``[centroid, regulator, shape, target]`` → ``[centroid/R, c − 1, shape − 1, |t|/R, t̂, p̂]``
    (every entry O(1); p̂ = −Σ (c_k − c̄) d_k normalised, the cell's polarity)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        base = env.unwrapped
        if getattr(base, "observation_mode", None) != "flat" or getattr(base, "partial", True):
            raise ValueError("SelfPolPolicyObservation needs observation_mode = 'flat' and partial = False")
        self.radius = float(base.radius)
        self.directions = base.shape_descriptor.directions
        self.k = self.directions.shape[0]
        n = env.observation_space.shape[0] + 1 + 3
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float32)

    def observation(self, obs):
        obs = np.asarray(obs, dtype=np.float64)
        k = self.k
        centroid, c, shape, t = obs[:3], obs[3:3 + k], obs[3 + k:3 + 2 * k], obs[-3:]
        d = float(np.linalg.norm(t))
        direction = t / d if d > 0 else np.zeros(3)
        p = polarity_of(self.directions, c)
        return np.concatenate([centroid / self.radius, c - 1.0, shape - 1.0, [d / self.radius], direction,
                               p]).astype(np.float32)


def make_env(**overrides) -> gym.Env:
    return SelfPolPolicyObservation(gym.make(ENV_ID, **{**ENV_KWARGS, **overrides}))


class PolicyController:
    """A trained SB3 model acting on dict observations (flattened and rescaled like :func:`make_env`)."""

    def __init__(self, model, env):
        self.model, self.wrapper = model, SelfPolPolicyObservation(gym.make(ENV_ID, **ENV_KWARGS))
        self.base = env.unwrapped

    def __call__(self, obs) -> np.ndarray:
        flat = self.wrapper.observation(self.base.flatten_observation(obs))
        action, _ = self.model.predict(flat, deterministic=True)
        return np.asarray(action, dtype=np.float32)


def main(argv=None) -> int:
    a, out = parse_training_args(argv, __doc__.splitlines()[0], DEFAULT_TIMESTEPS, "runs/ppo-selfpol")
    model, episodes, stats = train(a.timesteps, a.n_envs, a.seed, env_fn=make_env, ppo_kwargs=PPO_KWARGS)
    model.save(out / "policy.zip")
    (out / "learning_curve.json").write_text(json.dumps(episodes))
    plot_learning_curve(episodes, out / "learning_curve.png", title="PPO on SelfPolarizingCell-v0")
    seeds = list(range(10_000, 10_000 + a.eval_seeds))
    env = gym.make(ENV_ID, preset="fast", codec="polarity")
    dirs = env.unwrapped.shape_descriptor.directions
    report = {"env_id": ENV_ID, "env_kwargs": ENV_KWARGS, "ppo_kwargs": PPO_KWARGS, "training": stats,
              "eval_seeds": seeds}
    controllers = (("ppo", PolicyController(model, env)), ("random", RandomController(3)),
                   ("aim", AimController()), ("steer", SteerController(dirs)))
    runs = [(n, lambda c=c: evaluate(c, seeds, env=env)) for n, c in controllers]
    report_evaluations(out, report, runs, env)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
