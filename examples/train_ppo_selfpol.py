"""Train Stable-Baselines3 PPO on cellenv/SelfPolarizingCell-v0 (steer a self-polarized cell by a weak nudge).

    python examples/train_ppo_selfpol.py                                # recommended budget → runs/ppo-selfpol/
    python examples/train_ppo_selfpol.py --timesteps 2048 --eval-seeds 2 --out runs/ppo-selfpol-smoke

Set-up: the ``fast`` preset, the ``polarity`` codec (ΔΓ = 0.2 added to the regulator's tension), the
task seen from the cell (:class:`PolarityFrame`): observation ``[|t|/R, cos θ, sin θ, P/P₀, a₁, a₂]``
(t = target − centroid, θ the angle between the polarity p̂ read off the regulator samples and t,
P the polarization, a the previous action) and a 2-number action, the nudge along p̂ and towards the
target perpendicular to it.  The world-frame parameterisation (:class:`SelfPolPolicyObservation`,
``[centroid/R, c − 1, shape − 1, |t|/R, t̂, p̂]`` and a 3-vector action) learned 0/20 at 300k
timesteps: the task is symmetric under rotations, and in the frame a policy need not learn that.
The env's own reward (progress/R − action cost, +2 on success), 1500-action episodes.  SB3 PPO,
``MlpPolicy`` 64-64, CPU, one torch thread, ``n_envs`` envs in their own processes (SubprocVecEnv; ``--vec dummy``: in-process).

Default budget: ``--timesteps 400000 --n-envs 2 --seed 0`` — measured (README "Task suite"): 1,379 s
of CPU on one core in all; 20/20 held-out seeds in 83.0 τ, against 13/20 for both scripted controllers.
Output in ``--out``: ``policy.zip``,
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
    (every entry O(1); p̂ = −Σ (c_k − c̄) d_k normalised, the cell's polarity).  The world-frame
    parameterisation of the first PPO run (0/20 at 300k timesteps); :class:`PolarityFrame` replaced it."""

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


def polarity_frame(p: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal (e₁, e₂): e₁ = p̂ (the cell's polarity), e₂ the unit part of t̂ perpendicular to p̂
    (an arbitrary perpendicular when t̂ ∥ p̂; e₁ = t̂ when the cell has no polarity)."""
    t = t / max(float(np.linalg.norm(t)), 1e-300)
    e1 = p if np.any(p) else t
    perp = t - (t @ e1) * e1
    n = float(np.linalg.norm(perp))
    if n < 1e-9:
        perp = np.cross(e1, [1.0, 0.0, 0.0])
        if np.linalg.norm(perp) < 1e-6:
            perp = np.cross(e1, [0.0, 1.0, 0.0])
        n = float(np.linalg.norm(perp))
    return e1, perp / n


class PolarityFrame(gym.Wrapper):
    """The task seen from the cell: observation and action in the frame of its polarity and the target.

    The problem is symmetric under rotations of the world, and (at a fixed polarity and target) under
    reflection through their plane, so a policy needs only the geometry in the frame (e₁ = p̂, e₂ = the
    part of t̂ perpendicular to p̂) of :func:`polarity_frame`:

    * **observation** (6,): ``[|t|/R, cos θ, sin θ, P/P₀, a₁, a₂]`` — distance to the target in radii, the
      angle θ between polarity and target, the polarization P = |Σ (c_k − c̄) d_k|/K of the regulator samples
      over its value P₀ at reset, and the previous action in this frame;
    * **action** (2,) in [−1, 1]: the nudge p = a₁ e₁ + a₂ e₂ handed to the env's ``polarity`` codec
      (|p| clipped to 1 by the codec) — a push along the polarity, and one turning it towards the target.

    Needs ``observation_mode='flat'``, ``partial=False`` and the ``polarity`` codec.
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        base = env.unwrapped
        if getattr(base, "observation_mode", None) != "flat" or getattr(base, "partial", True):
            raise ValueError("PolarityFrame needs observation_mode = 'flat' and partial = False")
        if getattr(base.codec, "name", None) != "polarity":
            raise ValueError(f"codec = {getattr(base.codec, 'name', None)!r} is invalid for PolarityFrame: "
                             f"allowed is 'polarity'")
        self.radius = float(base.radius)
        self.directions = base.shape_descriptor.directions
        self.k = self.directions.shape[0]
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(6,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._frame = (np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
        self._last = np.zeros(2)
        self._p0 = 1.0

    def _polarization(self, c: np.ndarray) -> float:
        return float(np.linalg.norm((c - c.mean()) @ self.directions)) / self.k

    def frame_observation(self, flat) -> np.ndarray:
        """The (6,) frame observation of a flat env observation; sets the frame the next action uses."""
        obs = np.asarray(flat, dtype=np.float64)
        k = self.k
        c, t = obs[3:3 + k], obs[-3:]
        p = polarity_of(self.directions, c)
        e1, e2 = polarity_frame(p, t)
        self._frame = (e1, e2)
        d = float(np.linalg.norm(t))
        that = t / d if d > 0 else e1
        return np.array([d / self.radius, that @ e1, that @ e2, self._polarization(c) / self._p0,
                         self._last[0], self._last[1]], dtype=np.float32)

    def world_action(self, action) -> np.ndarray:
        """The env's (3,) polarity action of a (2,) frame action (clipped to [−1, 1])."""
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(2), -1.0, 1.0)
        self._last = a
        e1, e2 = self._frame
        return np.clip(a[0] * e1 + a[1] * e2, -1.0, 1.0).astype(np.float32)

    def start(self, flat) -> None:
        """Begin an episode at the flat observation ``flat``: previous action 0, polarization scale P₀."""
        self._last = np.zeros(2)
        self._p0 = max(self._polarization(np.asarray(flat, dtype=np.float64)[3:3 + self.k]), 1e-12)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.start(obs)
        return self.frame_observation(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(self.world_action(action))
        return self.frame_observation(obs), reward, terminated, truncated, info


def make_env(**overrides) -> gym.Env:
    return PolarityFrame(gym.make(ENV_ID, **{**ENV_KWARGS, **overrides}))


class PolicyController:
    """A trained SB3 model acting on dict observations (flattened and put in the polarity frame like
    :func:`make_env`); ``reset`` starts a new episode (previous action 0, polarization scale P₀)."""

    def __init__(self, model, env):
        self.model, self.frame = model, PolarityFrame(gym.make(ENV_ID, **ENV_KWARGS))
        self.base = env.unwrapped
        self._fresh = True

    def reset(self, seed=None) -> None:
        self._fresh = True

    def __call__(self, obs) -> np.ndarray:
        flat = self.base.flatten_observation(obs)
        if self._fresh:
            self.frame.start(flat)
            self._fresh = False
        action, _ = self.model.predict(self.frame.frame_observation(flat), deterministic=True)
        return self.frame.world_action(action)


def main(argv=None) -> int:
    a, out = parse_training_args(argv, __doc__.splitlines()[0], DEFAULT_TIMESTEPS, "runs/ppo-selfpol")
    model, episodes, stats = train(a.timesteps, a.n_envs, a.seed, env_fn=make_env, ppo_kwargs=PPO_KWARGS, vec=a.vec)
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
