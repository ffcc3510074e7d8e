"""Scripted baselines for ``cellenv/Maze-v0`` and a seed-by-seed evaluator.

* :class:`~cellenv.envs.flow_baseline.RandomController` — uniform random polarity actions;
* :class:`MazeAimController` — polarity = the unit vector at the target in the maze plane (it
  ignores the walls);
* :class:`WallFollower` — a Bug-family controller that reads only the observation: it heads for
  the target until the walls ahead are closer than ``stop`` R, then follows the wall on its
  ``hand`` side (the nearest range-finder hit gives the wall's direction n̂; it moves along n̂
  turned by 90°, steering to keep a gap of ``keep`` R), and leaves the wall (back to heading for
  the target) once it is at least ``margin`` R closer to the target than where it met the wall and
  the way to the target is clear (DistBug's leave rule).  Its position relative to the target is
  the observed ``target`` vector, so it needs no odometry and no map.

    python -m cellenv.envs.maze_baseline --seeds 10000:10020        # random, aim, bug: a table
"""
from __future__ import annotations

import functools

import numpy as np

from cellenv.envs.flow_baseline import (RandomController, episode_record, evaluate_episodes, play_episode, print_table,
                                        summarize)

__all__ = ["MazeAimController", "RandomController", "WallFollower", "evaluate", "run_episode", "summarize"]
ENV_ID = "cellenv/Maze-v0"


def _unit2(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)[:2]
    n = float(np.hypot(v[0], v[1]))
    return v / n if n > 0 else np.zeros(2)


def _action(h2) -> np.ndarray:
    return np.array([h2[0], h2[1], 0.0], dtype=np.float32)


class MazeAimController:
    """Polarity = unit vector toward the target, in the maze plane."""

    def reset(self, seed: int | None = None) -> None:
        pass

    def __call__(self, obs) -> np.ndarray:
        return _action(_unit2(obs["target"]))


class WallFollower:
    """Bug-family wall follower on the range-finder observation (see the module docstring).

    ``directions`` (K, 2): the env's ray directions (``env.unwrapped.ray_directions``); ``radius``
    R [l]; ``ray_range`` [R] (gaps at the range are no wall); ``hand`` +1: the wall on the right,
    −1: on the left; ``keep``, ``stop``, ``margin`` in R.
    """

    def __init__(self, directions: np.ndarray, radius: float, ray_range: float, hand: int = 1, keep: float = 0.6,
                 stop: float = 0.8, margin: float = 1.0, gain: float = 1.5, max_hits: int = 3):
        self.directions = np.asarray(directions, dtype=np.float64)
        self.R, self.ray_range = float(radius), float(ray_range)
        self.hand, self.keep, self.stop, self.margin, self.gain = int(hand), float(keep), float(stop), \
            float(margin), float(gain)
        self.max_hits = int(max_hits)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        self.mode = "go"
        self.d_hit = np.inf
        self.hits = 0
        self.side = self.hand

    def _points(self, gaps: np.ndarray) -> np.ndarray:
        """Wall points seen by the rays, in the cell's frame [R] (the membrane taken at 1 R from the
        centroid); rays at the range are dropped."""
        seen = gaps < self.ray_range - 1e-6
        return (1.0 + gaps[seen, None]) * self.directions[seen]

    def clearance(self, points: np.ndarray, heading: np.ndarray) -> float:
        """Free distance [R] ahead along ``heading`` for a cell of radius 1 R: the nearest wall point
        in the band |across| < 1.1 R ahead, minus 1 R."""
        if points.shape[0] == 0:
            return self.ray_range
        along = points @ heading
        across = points @ np.array([-heading[1], heading[0]])
        band = (along > 0) & (np.abs(across) < 1.1)
        return float(along[band].min() - 1.0) if band.any() else self.ray_range

    def __call__(self, obs) -> np.ndarray:
        gaps = np.asarray(obs["walls"], dtype=np.float64)
        t = np.asarray(obs["target"], dtype=np.float64)[:2]
        dist = float(np.hypot(t[0], t[1])) / self.R
        th = _unit2(t)
        pts = self._points(gaps)
        k = int(np.argmin(gaps))
        n = self.directions[k]                       # towards the nearest wall
        if self.mode == "go":
            if self.clearance(pts, th) > self.stop or pts.shape[0] == 0:
                return _action(th)
            self.mode, self.d_hit = "follow", dist
            self.hits += 1
            if self.hits <= self.max_hits:           # follow the wall on the side that turns towards the target
                right = np.array([-n[1], n[0]])      # the tangent with the wall on the right
                self.side = 1 if right @ th >= 0 else -1
        elif (self.hits <= self.max_hits and dist < self.d_hit - self.margin
              and self.clearance(pts, th) > min(dist - 1.0, 2.0)):
            self.mode = "go"
            return _action(th)
        tangent = np.array([-n[1], n[0]]) if self.side > 0 else np.array([n[1], -n[0]])
        err = float(np.clip(gaps[k] - self.keep, -1.0, 1.0))
        h = _unit2(tangent + self.gain * err * n)
        if self.clearance(pts, h) < 0.5 * self.stop:  # a wall ahead (an inside corner): turn away from it
            h = _unit2(tangent - n)
        return _action(h)


def run_episode(env, controller, seed: int) -> dict:
    """One episode; returns ``seed``, ``success``, ``steps``, ``time`` [τ], ``return``,
    ``final_distance``, ``final_path_distance``, ``initial_path_distance`` [l], ``failure`` (reason
    or None), ``crossings`` (vertices on or inside a wall at the end), ``wall_s``."""
    first, info, total, steps, t0 = play_episode(env, controller, seed)
    return episode_record(seed, info, total, steps, t0, final_path_distance=float(info["path_distance"]),
                          initial_path_distance=float(first["path_distance"]),
                          crossings=int(env.unwrapped.sim.wall_crossings()))


def evaluate(controller, seeds, env=None, **env_kwargs) -> dict:
    """Run ``controller`` once per seed on ``env`` (default ``gymnasium.make(Maze-v0, **env_kwargs)``)."""
    return evaluate_episodes(ENV_ID, run_episode, controller, seeds, env, **env_kwargs)


CONTROLLERS = {"random": "uniform random polarity actions (RandomController)",
               "aim": "point the polarity at the target, ignoring the walls (MazeAimController)",
               "bug": "head for the target, follow walls when blocked, leave them when closer (WallFollower)"}


def make_controller(name: str, env, hand: int = 1):
    """A fresh controller by its :data:`CONTROLLERS` name for ``env``."""
    if name == "random":
        return RandomController(3)
    if name == "aim":
        return MazeAimController()
    u = env.unwrapped
    return WallFollower(u.ray_directions, u.radius, u.ray_range, hand=hand)


def main(argv=None) -> int:
    from cellenv.envs.baseline_cli import Runner, baseline_parser
    from cellenv.envs.maze import MAZE_PRESETS

    p = baseline_parser("cellenv.envs.maze_baseline", "Evaluate the scripted Maze-v0 baselines.", CONTROLLERS,
                        "random,aim,bug", presets=False)
    p.add_argument("--preset", default="fast", choices=sorted(MAZE_PRESETS), help="env preset (default fast)")
    p.add_argument("--hand", type=int, default=1, choices=[1, -1], help="bug: 1 = wall on the right, -1 = left")
    a = p.parse_args(argv)
    runner = Runner(functools.partial(make_controller, hand=a.hand), run_episode)
    print_table(None, a.controllers, None, a.seeds, None, json_path=a.json, width=8, runner=runner,
                env_id=ENV_ID, env_kwargs={"preset": a.preset}, workers=a.workers)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
