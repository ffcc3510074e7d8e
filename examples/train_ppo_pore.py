"""Train Stable-Baselines3 PPO on cellenv/PoreCrossing-v0 (get the cell through a pore narrower than itself).

    python examples/train_ppo_pore.py                                   # default budget → runs/ppo-pore/
    python examples/train_ppo_pore.py --timesteps 2048 --eval-seeds 2 --out runs/ppo-pore-smoke

Set-up: the ``fast`` preset, the env's harmonics codec (l = 1, 2: 8 numbers), the flat observation
rescaled by :class:`PorePolicyObservation` to ``[centroid/R, shape − 1, target/R, wall_gap]`` (every
entry O(1)); the env's own reward (progress along the axis to the exit / R − action cost, +5 on
crossing), 1500-action episodes.  SB3 PPO, ``MlpPolicy`` 64-64, CPU, one torch thread, ``n_envs`` envs
in their own processes (SubprocVecEnv; ``--vec dummy``: in-process).

Default budget: ``--timesteps 200000 --n-envs 2 --seed 0`` — not yet measured: the only runs so far were
smoke runs (docs/guide/pore-task.md says how far they got).
Output in ``--out``: ``policy.zip``, ``learning_curve.json`` / ``.png`` (training episodes),
``evaluation.json`` (PPO, random, aim and the Laplace controller on held-out seeds, default 10000..10019).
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
from cellenv.envs.pore_baseline import AimController, LaplaceController, RandomController, evaluate  # noqa: E402
from cellenv.envs.pore_crossing import ENV_ID  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from train_ppo_flow import parse_training_args, plot_learning_curve, report_evaluations, train  # noqa: E402  (the same PPO set-up and curve)

DEFAULT_TIMESTEPS = 200_000
ENV_KWARGS = {"preset": "fast", "observation_mode": "flat"}
PPO_KWARGS = {"n_steps": 1024, "batch_size": 256, "n_epochs": 10, "learning_rate": 3e-4, "gamma": 0.995,
              "gae_lambda": 0.95, "clip_range": 0.2, "ent_coef": 0.0}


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


def make_env(**overrides) -> gym.Env:
    return PorePolicyObservation(gym.make(ENV_ID, **{**ENV_KWARGS, **overrides}))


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


def main(argv=None) -> int:
    a, out = parse_training_args(argv, __doc__.splitlines()[0], DEFAULT_TIMESTEPS, "runs/ppo-pore")
    model, episodes, stats = train(a.timesteps, a.n_envs, a.seed, env_fn=make_env, ppo_kwargs=PPO_KWARGS, vec=a.vec)
    model.save(out / "policy.zip")
    (out / "learning_curve.json").write_text(json.dumps(episodes))
    plot_learning_curve(episodes, out / "learning_curve.png", title="PPO on PoreCrossing-v0")
    seeds = list(range(10_000, 10_000 + a.eval_seeds))
    env = gym.make(ENV_ID, preset="fast")
    report = {"env_id": ENV_ID, "env_kwargs": ENV_KWARGS, "ppo_kwargs": PPO_KWARGS, "training": stats,
              "eval_seeds": seeds}
    controllers = (("ppo", PolicyController(model, env)), ("random", RandomController(8)),
                   ("aim", AimController()), ("laplace", LaplaceController()))
    runs = [(n, lambda c=c: evaluate(c, seeds, env=env)) for n, c in controllers]
    report_evaluations(out, report, runs, env)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
