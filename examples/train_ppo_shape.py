"""Train Stable-Baselines3 PPO on cellenv/ShapeControl-v0 (hold a target l = 2 shape near the origin).

    python examples/train_ppo_shape.py                                   # recommended budget → runs/ppo-shape/
    python examples/train_ppo_shape.py --timesteps 2048 --eval-seeds 2 --out runs/ppo-shape-smoke
    python examples/train_ppo_shape.py --residual --out runs/ppo-shape-residual  # PPO corrects the PI controller

Set-up: the ``fast`` preset with remeshing (the env's default), the ``harmonics`` codec of degree 3
(15 coefficients), the flat observation rescaled by :class:`ShapePolicyObservation` to
``[centroid/R, shape − 1, q, (origin − centroid)/R, q*, (q* − q)/0.1]`` (q, q*: the observed and
target l = 2 coefficients), the env's own reward, 400-action episodes.  PPO as in
``train_ppo_flow.py`` (MlpPolicy 64-64, CPU, one torch thread, SubprocVecEnv on more than one core), γ = 0.99.

Default budget: ``--timesteps 300000 --n-envs 2`` — measured (README "Task suite"): 1,784 s of CPU on
one core in all (remeshing makes the env slower than CellMigration-v0); 15/20 held-out seeds in 11.4 τ,
against 20/20 in 9.5 τ for the PI controller.  Output in ``--out``: ``policy.zip``,
``learning_curve.json`` / ``.png``, ``evaluation.json`` (PPO, random, P and PI controllers on
held-out seeds 10000..).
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
from cellenv.envs.flow_baseline import summarize  # noqa: E402
from cellenv.envs.shape_baseline import RandomController, ShapeController, run_episode  # noqa: E402
from cellenv.envs.shape_control import ENV_ID  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from train_ppo_flow import parse_training_args, plot_learning_curve, report_evaluations, train  # noqa: E402

DEFAULT_TIMESTEPS = 300_000
ENV_KWARGS = {"preset": "fast", "observation_mode": "flat"}
PPO_KWARGS = {"n_steps": 1024, "batch_size": 256, "n_epochs": 10, "learning_rate": 3e-4, "gamma": 0.99,
              "gae_lambda": 0.95, "clip_range": 0.2, "ent_coef": 0.0}


class ShapePolicyObservation(gym.ObservationWrapper):
    """Flat ``[centroid, shape, q, t, q*]`` → ``[centroid/R, shape − 1, q, t/R, q*, (q* − q)/0.1]``."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        base = env.unwrapped
        if getattr(base, "observation_mode", None) != "flat":
            raise ValueError(f"observation_mode = {getattr(base, 'observation_mode', None)!r} is invalid for "
                             f"ShapePolicyObservation: allowed is 'flat'")
        self.radius = float(base.radius)
        n = env.observation_space.shape[0] + 5
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float32)

    def observation(self, obs):
        obs = np.asarray(obs, dtype=np.float64)
        centroid, shape, q, t, qt = obs[:3], obs[3:-13], obs[-13:-8], obs[-8:-5], obs[-5:]
        return np.concatenate([centroid / self.radius, shape - 1.0, q, t / self.radius, qt, (qt - q) / 0.1]
                              ).astype(np.float32)


#: the largest change the residual policy can make to each PI coefficient (the action stays in [−1, 1])
RESIDUAL_SCALE = 0.5


class ResidualOnPI(gym.Wrapper):
    """PPO learns a correction to the PI controller: env action = clip(PI(obs) + RESIDUAL_SCALE · a, −1, 1).

    Wraps a flat-observation ShapeControl env; observations pass through unchanged (the PI controller
    reads the dict form of each, ``spaces.unflatten`` of the env's dict space).  A zero policy is the PI
    controller exactly, so training starts from the best script and PPO has only to improve on it.
    """

    def __init__(self, env: gym.Env, scale: float = RESIDUAL_SCALE):
        super().__init__(env)
        base = env.unwrapped
        if getattr(base, "observation_mode", None) != "flat":
            raise ValueError(f"observation_mode = {getattr(base, 'observation_mode', None)!r} is invalid for "
                             f"ResidualOnPI: allowed is 'flat'")
        self.scale = float(scale)
        self.pi = ShapeController(dim=int(base.codec.dim), radius=float(base.radius))
        self._dict_space = base.dict_observation_space
        self._obs = None

    def combine(self, dict_obs, action) -> np.ndarray:
        """The env action for a residual ``action`` given the dict observation (advances PI's integral)."""
        a = self.pi(dict_obs) + self.scale * np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        return np.clip(a, -1.0, 1.0).astype(np.float32)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.pi.reset()
        self._obs = obs
        return obs, info

    def step(self, action):
        act = self.combine(spaces.unflatten(self._dict_space, self._obs), action)
        obs, reward, terminated, truncated, info = self.env.step(act)
        self._obs = obs
        return obs, reward, terminated, truncated, info


def make_env(**overrides) -> gym.Env:
    return ShapePolicyObservation(gym.make(ENV_ID, **{**ENV_KWARGS, **overrides}))


def make_residual_env(**overrides) -> gym.Env:
    return ShapePolicyObservation(ResidualOnPI(gym.make(ENV_ID, **{**ENV_KWARGS, **overrides})))


class PolicyController:
    """A trained model acting on dict observations (flattened and rescaled like :func:`make_env`)."""

    def __init__(self, model, env):
        self.model, self.base = model, env.unwrapped
        self.wrapper = ShapePolicyObservation(gym.make(ENV_ID, **ENV_KWARGS))

    def reset(self, seed=None) -> None:
        pass

    def __call__(self, obs) -> np.ndarray:
        action, _ = self.model.predict(self.wrapper.observation(self.base.flatten_observation(obs)),
                                       deterministic=True)
        return np.asarray(action, dtype=np.float32)


class ResidualPolicyController(PolicyController):
    """A residual model (trained with ``--residual``) on top of its own PI controller, dict observations."""

    def __init__(self, model, env):
        super().__init__(model, env)
        self.residual = ResidualOnPI(gym.make(ENV_ID, **ENV_KWARGS))

    def reset(self, seed=None) -> None:
        self.residual.pi.reset()

    def __call__(self, obs) -> np.ndarray:
        return self.residual.combine(obs, super().__call__(obs))


def main(argv=None) -> int:
    a, out = parse_training_args(
        argv, __doc__.splitlines()[0], DEFAULT_TIMESTEPS, "runs/ppo-shape",
        add_arguments=lambda p: p.add_argument("--residual", action="store_true",
                                               help="PPO learns a correction on top of the PI controller"))
    residual = a.residual
    model, episodes, stats = train(a.timesteps, a.n_envs, a.seed, env_fn=make_residual_env if residual else make_env,
                                   ppo_kwargs=PPO_KWARGS, vec=a.vec)
    model.save(out / "policy.zip")
    (out / "learning_curve.json").write_text(json.dumps(episodes))
    plot_learning_curve(episodes, out / "learning_curve.png", title="PPO on ShapeControl-v0")
    seeds = list(range(10_000, 10_000 + a.eval_seeds))
    env = gym.make(ENV_ID)
    report = {"env_id": ENV_ID, "env_kwargs": ENV_KWARGS, "ppo_kwargs": PPO_KWARGS, "training": stats,
              "eval_seeds": seeds, "residual_on_pi": residual}
    policy = (ResidualPolicyController if residual else PolicyController)(model, env)
    controllers = (("ppo", policy), ("random", RandomController(15)),
                   ("p", ShapeController(ki=0.0)), ("pi", ShapeController()))
    runs = [(n, lambda c=c: summarize([run_episode(env, c, s) for s in seeds])) for n, c in controllers]
    report_evaluations(out, report, runs, env, width=7)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
