"""Scripted baselines for ``cellenv/SelfPolarizingCell-v0`` and a seed-by-seed evaluator.

* :class:`~cellenv.envs.flow_baseline.RandomController` — uniform random polarity actions;
* :class:`~cellenv.envs.flow_baseline.AimController` — push straight at the target (δΓ = −ΔΓ t̂·r̂);
* :class:`SteerController` — reads the cell's own polarity p̂ off the ``regulator`` observation
  (p̂ = −Σ_k (c_k − c̄) d_k, towards low c) and pushes along the direction obtained by turning p̂
  towards the target t̂ by ``lead`` degrees (at most the angle θ between them): ``lead`` = 90° pushes
  the component of t̂ perpendicular to p̂ (the push that turns the polarity), ``lead`` ≥ 180° is
  :class:`AimController`.  Once θ < ``align`` it pushes along t̂ (the nudge then adds its own
  0.08 l/τ to the cell's 0.18 l/τ).  With the perpendicular push the polarity turns at ≈ 1.9°/τ while the cell moves at ≈ 0.2 l/τ: it
  turns on a circle of radius ≈ 6.5 l, so a target close beside or behind it can be orbited.  (A
  Dubins-car rule — go straight on while the target is inside that circle — was tried and lost
  episodes on the training seeds 0–7; not kept.)

    python -m cellenv.envs.selfpol_baseline --seeds 10000:10020        # random, aim, steer: a table
"""
from __future__ import annotations

import functools


import numpy as np

from cellenv.envs.flow_baseline import (AimController, RandomController, _unit, episode_record, evaluate_episodes,
                                        play_episode, print_table, summarize)

__all__ = ["AimController", "RandomController", "SteerController", "evaluate", "run_episode", "summarize"]


class SteerController:
    """Turn the cell's own polarity towards the target (dict observations with ``regulator``).

    ``directions`` (K, 3): the env's fixed directions (``env.unwrapped.shape_descriptor.directions``).
    """

    def __init__(self, directions: np.ndarray, lead: float = 90.0, align: float = 10.0):
        self.directions = np.asarray(directions, dtype=np.float64)
        self.lead, self.align = float(lead), float(align)

    def reset(self, seed: int | None = None) -> None:
        pass

    def polarity(self, obs) -> np.ndarray:
        c = np.asarray(obs["regulator"], dtype=np.float64)
        return _unit(-((c - c.mean()) @ self.directions))

    def __call__(self, obs) -> np.ndarray:
        t = _unit(np.asarray(obs["target"], dtype=np.float64))
        p = self.polarity(obs)
        cos = float(np.clip(p @ t, -1.0, 1.0))
        theta = np.degrees(np.arccos(cos))
        if theta < self.align or not p.any():
            return t.astype(np.float32)
        perp = t - cos * p
        if np.linalg.norm(perp) < 1e-6:            # target straight behind: turn either way (fixed choice)
            perp = np.cross(p, [1.0, 0.0, 0.0])
            if np.linalg.norm(perp) < 1e-6:
                perp = np.cross(p, [0.0, 1.0, 0.0])
        perp = _unit(perp)
        phi = np.radians(min(theta, self.lead))
        return np.clip(np.cos(phi) * p + np.sin(phi) * perp, -1, 1).astype(np.float32)


def run_episode(env, controller, seed: int) -> dict:
    """One episode; returns ``seed``, ``success``, ``steps``, ``time`` [τ], ``return``,
    ``final_distance``, ``initial_angle`` (degrees between the initial polarity and the target),
    ``failure`` (reason or None), ``wall_s``."""
    first, info, total, steps, t0 = play_episode(env, controller, seed)
    angle = float(np.degrees(np.arccos(np.clip(first["polarity"] @ _unit(first["target"] - first["centroid"]), -1, 1))))
    return episode_record(seed, info, total, steps, t0, initial_angle=angle)


def evaluate(controller, seeds, env=None, **env_kwargs) -> dict:
    """Run ``controller`` once per seed on ``env`` (default ``gymnasium.make(SelfPolarizingCell-v0, **env_kwargs)``)."""
    return evaluate_episodes("cellenv/SelfPolarizingCell-v0", run_episode, controller, seeds, env, **env_kwargs)


CONTROLLERS = {"random": "uniform random nudges (RandomController)",
               "aim": "push straight at the target (AimController)",
               "steer": "turn the cell's own polarity towards the target (SteerController)"}


def make_controller(name: str, env, lead: float = 90.0, align: float = 10.0):
    """A fresh controller by its :data:`CONTROLLERS` name for ``env``."""
    if name == "random":
        return RandomController(3)
    if name == "aim":
        return AimController()
    return SteerController(env.unwrapped.shape_descriptor.directions, lead=lead, align=align)


def main(argv=None) -> int:
    from cellenv.envs.baseline_cli import Runner, baseline_parser

    p = baseline_parser("cellenv.envs.selfpol_baseline", "Evaluate the scripted SelfPolarizingCell-v0 baselines.", CONTROLLERS, "random,aim,steer")
    p.add_argument("--lead", type=float, default=90.0, help="steer: degrees ahead of the polarity")
    p.add_argument("--align", type=float, default=10.0, help="steer: push at the target within this angle")
    a = p.parse_args(argv)
    runner = Runner(functools.partial(make_controller, lead=a.lead, align=a.align), run_episode)
    print_table(None, a.controllers, None, a.seeds, None, json_path=a.json, width=8, runner=runner,
                env_id="cellenv/SelfPolarizingCell-v0", env_kwargs={"preset": a.preset}, workers=a.workers)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
