"""``cellenv/Maze-v0``: find the way through a seeded perfect maze, seeing only the walls around the cell."""
from __future__ import annotations

import math
from collections import OrderedDict

import numpy as np
from gymnasium import spaces

import solver
from solver.walls.shapes import Grid, Plane

from cellenv.envs.cell_migration import CellMigrationEnv, _int_kwarg, _is_int, _real_kwarg, _show
from cellenv.envs.maze_layout import MazeLayout, generate_maze
from cellenv.envs.maze_rays import ray_distances
from cellenv.envs.observations import ShapeDescriptor
from cellenv.envs.reset_options import checked_reset_options

ENV_ID = "cellenv/Maze-v0"
#: the keys ``reset(options=...)`` understands
MAZE_RESET_OPTIONS = ("start_cell", "target_cell")
MAX_EPISODE_STEPS = 1500           # 2,250 τ at 1.5 τ per action
#: a success returns ≥ 2 − target_radius/Φ₀ − the action cost ≥ 1.7 (Φ₀ ≥ 145 l, target_radius 30 l); a miss
#: < 1 (progress ≤ 1 − Φ/Φ₀)
REWARD_THRESHOLD = 1.5

#: Maze-v0 presets: the CellMigration preset they start from, and what they change
MAZE_PRESETS: dict[str, dict] = {
    # 162 vertices, the semi-implicit stepper (the contact stiffness in its stabilizer: a cell pressed on a
    # wall keeps its step), adaptive dt of at most 0.75 τ and 0.1 mean edge lengths per step, shortened by
    # the walls' non-penetration guard; an action lasts exactly action_period (1.5 τ)
    "fast": {"base": "draft", "scene": {"level": 2, "stepper": "semi-implicit", "dt_control": "displacement",
                                        "dt_displacement": 0.1}, "dt": 0.75},
    # 642 vertices, the same stepper with steps of at most 0.25 τ and 0.05 mean edge lengths
    "accurate": {"base": "fast", "scene": {"level": 3, "stepper": "semi-implicit", "dt_control": "displacement",
                                           "dt_displacement": 0.05}, "dt": 0.25},
}

# the walls of a maze layout are a pure function of the layout and the geometry: a few per process
_WALL_CACHE: "OrderedDict[tuple, tuple]" = OrderedDict()
_WALL_CACHE_SIZE = 16


def maze_walls(layout: MazeLayout, spacing: float, half_height: float) -> tuple:
    """(Grid, floor Plane, ceiling Plane) of ``layout``: the maze's signed distance extruded along z,
    sampled every ``spacing`` [l], and the planes z = ∓``half_height`` [l] facing the maze plane
    (the cell stays between them).  Cached per process (the last 16 layouts)."""
    key = (layout.rows, layout.cols, layout.pitch, layout.half_thickness, layout.passages, float(spacing),
           float(half_height))
    hit = _WALL_CACHE.get(key)
    if hit is None:
        margin = 3.0 * spacing
        values, origin, sp = layout.grid_samples(spacing, (-half_height - margin, half_height + margin))
        hit = (Grid(values, origin, sp), Plane((0.0, 0.0, -half_height), (0.0, 0.0, 1.0)),
               Plane((0.0, 0.0, half_height), (0.0, 0.0, -1.0)))
        _WALL_CACHE[key] = hit
        while len(_WALL_CACHE) > _WALL_CACHE_SIZE:
            _WALL_CACHE.popitem(last=False)
    else:
        _WALL_CACHE.move_to_end(key)
    return hit


def _path_range(value) -> tuple[int, int]:
    allowed = "an integer >= 1 or a (low, high) pair of integers with 1 <= low <= high"
    pair = (value, value) if _is_int(value) else value
    if not (isinstance(pair, (tuple, list)) and len(pair) == 2 and all(_is_int(v) for v in pair)
            and 1 <= pair[0] <= pair[1]):
        raise ValueError(f"path_length = {_show(value)} is invalid: allowed is {allowed}")
    return int(pair[0]), int(pair[1])


class _HorizontalRadii(ShapeDescriptor):
    """Distances from the centroid to the membrane along K horizontal unit directions."""

    def __init__(self, directions: np.ndarray, reference_radius: float):
        super().__init__(directions.shape[0], reference_radius)
        self.directions = np.ascontiguousarray(directions, dtype=np.float64)


class MazeEnv(CellMigrationEnv):
    r"""Steer a migrating cell through a seeded perfect maze to a target maze cell.

    **World** — at ``reset`` the env draws (from ``self.np_random``) a perfect ``rows`` × ``cols``
    maze (:mod:`cellenv.envs.maze_layout`, randomized depth-first search; default 3 × 3) of square
    cells of side ``pitch`` = corridor + 2w, with the free corridor width ``corridor`` cell diameters
    (default 2.5, i.e. 50 l for R = 10) and walls of half thickness w = ``wall_half_thickness`` · R
    (default 0.5 R = 5 l, round-ended).  The walls are one ``solver.Grid`` (the exact 2D signed
    distance to the wall segments, extruded along z, sampled every ``grid_spacing`` = 1 l) and two
    ``solver.Plane`` walls, a floor and a ceiling at z = ∓1.3 R, which keep the cell in the maze
    plane.  The cell (CellMigration-v0's, R = 10 l, ξ = 0.5, the polarity codec with ΔΓ =
    ``max_delta`` = 0.8, top speed 2ΔΓR/(ξR²) = 0.32 l/τ) starts at the centre of one maze cell;
    the target is the centre of another one whose path from the start crosses ``path_length``
    passages (default 3–5, drawn uniformly among such cells).

    **Observation** — ``Dict`` (float32):

    * ``walls`` (K,): along K = ``n_rays`` (default 16) horizontal directions at angles 2πk/K from
      +x, the gap [R] between the membrane and the first wall: the exact ray–wall distance from the
      centroid (capsule walls, :meth:`~cellenv.envs.maze_layout.MazeLayout.ray_distances`) minus the
      centroid-to-membrane distance along the ray, clipped to [0, ``ray_range``] (default 6 R);
    * ``target`` (3,): target minus centroid [l];
    * ``velocity`` (3,): the centroid displacement over the last action / its duration [l/τ].

    No map and no absolute position.  ``observation_mode="flat"``: ``gymnasium.spaces.flatten``
    of the dict (keys sorted: ``[target, velocity, walls]``).

    **Action** — CellMigration-v0's codecs (default ``"polarity"``, Box(−1, 1, (3,))).

    **Reward** — ``progress`` (Φ_prev − Φ)/Φ₀, Φ the path distance to the target along the maze
    (from the centroid to the door of its maze cell on the way to the target, then door to door;
    continuous across doors, Φ₀ its value at reset) − ``action_cost`` · effort · Δt (default
    0.0002) + ``success_bonus`` (1.0) on reaching the target.  Progress sums to 1 − Φ/Φ₀ over an
    episode.  ``reward_threshold`` = 1.5.

    **Episode** — ``terminated`` when the centroid is within ``target_radius`` (default half a maze
    cell, 30 l: the cell has entered the target's maze cell) of the target; ``truncated`` at 1,500
    actions (TimeLimit) or on a solver failure (``info["failure"]``, as CellMigration-v0).  Each
    action lasts exactly ``action_period`` = 1.5 τ:
    the solver step is adaptive (``dt_control="displacement"``), and the walls' non-penetration
    guard shortens it near a wall.  ``reset(options=...)``: ``start_cell`` and ``target_cell``
    (maze cell indices i·cols + j) fix the episode's cells (they must differ).

    **Presets** — ``"fast"`` (162 vertices, adaptive semi-implicit steps of at most 0.75 τ) and
    ``"accurate"`` (642 vertices, at most 0.25 τ); why: docs/guide/maze-task.md.  Other keywords
    are CellMigration-v0's (``scene`` overrides apply on top of the preset's).

    **info** — CellMigration-v0's, plus ``path_distance`` (Φ [l]), ``maze_cell`` (the maze cell of
    the centroid), ``start_cell`` and ``target_cell``.  The episode's maze is ``env.unwrapped.layout``
    (:class:`~cellenv.envs.maze_layout.MazeLayout`); ``env.unwrapped.scene`` holds its walls.
    """

    def __init__(self, preset: str = "fast", codec="polarity", codec_options: dict | None = None, *,
                 rows: int = 3, cols: int = 3, corridor: float = 2.5, wall_half_thickness: float = 0.5,
                 grid_spacing: float = 1.0, path_length=(3, 5), n_rays: int = 16, ray_range: float = 6.0,
                 target_radius: float | None = None, success_bonus: float = 1.0, max_delta: float = 0.8,
                 action_cost: float = 0.0002, action_period: float = 1.5, observation_mode: str = "dict",
                 scene=None, dt=None, dt_safety=None, **kwargs):
        if preset not in MAZE_PRESETS:
            raise ValueError(f"preset = {preset!r} is invalid: allowed are {', '.join(MAZE_PRESETS)}")
        cfg = MAZE_PRESETS[preset]
        if scene is not None and not isinstance(scene, (dict, solver.Scene)):
            raise TypeError(f"scene must be a dict of Scene overrides or a solver.Scene, got {type(scene).__name__}")
        overrides = scene if isinstance(scene, solver.Scene) else {**cfg["scene"], **(scene or {})}
        if dt is None and dt_safety is None:
            dt, dt_safety = cfg.get("dt"), cfg.get("dt_safety")
        super().__init__(cfg["base"], codec, codec_options, scene=overrides, dt=dt, dt_safety=dt_safety,
                         max_delta=max_delta, action_cost=action_cost, action_period=action_period,
                         observation_mode="dict", target_radius=1.0, **kwargs)
        self.preset = preset
        self.action_period = float(action_period)
        R = self.radius
        self.rows = _int_kwarg("rows", rows, 1)
        self.cols = _int_kwarg("cols", cols, 1)
        if self.rows * self.cols < 2:
            raise ValueError(f"rows × cols = {self.rows} × {self.cols} is invalid: allowed is a maze of at least "
                             f"2 cells")
        self.corridor = _real_kwarg("corridor", corridor, "a number > 1 [cell diameters]",
                                    lambda x: math.isfinite(x) and x > 1)
        self.wall_half_thickness = _real_kwarg("wall_half_thickness", wall_half_thickness,
                                               "a number >= 0.2 [R] (thinner walls than a few edges let faces "
                                               "wrap the wall ends)", lambda x: math.isfinite(x) and x >= 0.2)
        self.grid_spacing = _real_kwarg("grid_spacing", grid_spacing, "0 < grid_spacing <= 0.5 R [l]",
                                        lambda x: 0 < x <= 0.5 * R)
        self.path_length = _path_range(path_length)
        self.n_rays = _int_kwarg("n_rays", n_rays, 1)
        self.ray_range = _real_kwarg("ray_range", ray_range, "a number > 0 [R]",
                                     lambda x: math.isfinite(x) and x > 0)
        self._target_radius_arg = None if target_radius is None else _real_kwarg(
            "target_radius", target_radius, "a number > 0 [l]", lambda x: math.isfinite(x) and x > 0)
        self.success_bonus = _real_kwarg("success_bonus", success_bonus, "a finite number >= 0",
                                         lambda x: math.isfinite(x) and x >= 0)
        w = self.wall_half_thickness * R
        self.pitch = 2.0 * R * self.corridor + 2.0 * w
        self.target_radius = 0.5 * self.pitch if self._target_radius_arg is None else self._target_radius_arg
        self.half_height = 1.3 * R
        #: top migration speed of a full-strength polarity, 2ΔΓR/(ξR² + 6ζ_s) [l/τ]
        s = self.scene
        self.top_speed = 2 * self.codec.max_delta * R / (s.xi * R ** 2 + 6 * s.zeta_s)
        self.base_scene = self.scene
        angles = 2.0 * np.pi * np.arange(self.n_rays) / self.n_rays
        self.ray_directions = np.ascontiguousarray(np.stack([np.cos(angles), np.sin(angles)], axis=1))
        self._rays = _HorizontalRadii(np.concatenate([self.ray_directions, np.zeros((self.n_rays, 1))], axis=1), R)

        inf = np.float32(np.inf)
        self.dict_observation_space = spaces.Dict({
            "walls": spaces.Box(np.float32(0.0), np.float32(self.ray_range), shape=(self.n_rays,), dtype=np.float32),
            "target": spaces.Box(-inf, inf, shape=(3,), dtype=np.float32),
            "velocity": spaces.Box(-inf, inf, shape=(3,), dtype=np.float32),
        })
        if observation_mode not in ("dict", "flat"):
            raise ValueError(f"observation_mode = {observation_mode!r} is invalid: allowed are ('dict', 'flat')")
        self.observation_mode = observation_mode
        self.observation_space = (spaces.flatten_space(self.dict_observation_space) if observation_mode == "flat"
                                  else self.dict_observation_space)
        self.layout: MazeLayout | None = None

    # -- episode ------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode in a new maze; ``options``: ``start_cell``, ``target_cell`` (cell indices)."""
        return super().reset(seed=seed, options=options)

    def _reset_options(self, options) -> dict:
        options = checked_reset_options(options, MAZE_RESET_OPTIONS, " (maze cell indices i·cols + j)")
        n = self.rows * self.cols
        fixed = {"target": None}
        for key in MAZE_RESET_OPTIONS:
            v = options.get(key)
            if v is not None and not (_is_int(v) and 0 <= v < n):
                raise ValueError(f"options[{key!r}] = {_show(v)} is invalid: allowed is a maze cell index, an "
                                 f"integer 0 <= i < {n} (rows × cols)")
            fixed[key] = None if v is None else int(v)
        if fixed["start_cell"] is not None and fixed["start_cell"] == fixed["target_cell"]:
            raise ValueError(f"options['target_cell'] = {fixed['target_cell']} is invalid: allowed is a cell other "
                             f"than options['start_cell']")
        return fixed

    def _new_simulation(self, mesh, rng, fixed: dict) -> solver.Simulation:
        """Draw the maze, the start and the target cells, put the walls in the scene and the cell
        (the perturbed ``mesh``) at the start cell's centre."""
        R = self.radius
        self.layout = generate_maze(self.rows, self.cols, self.pitch, self.wall_half_thickness * R, rng)
        n = self.layout.n_cells
        start = int(rng.integers(n)) if fixed["start_cell"] is None else fixed["start_cell"]
        lengths = self.layout.path_lengths(start)
        lo, hi = self.path_length
        options = np.flatnonzero((lengths >= lo) & (lengths <= hi))
        if options.size == 0:                     # a maze without such a cell: the farthest cells
            options = np.flatnonzero(lengths == lengths.max())
        target = int(options[rng.integers(options.size)]) if fixed["target_cell"] is None else fixed["target_cell"]
        self.start_cell, self.target_cell = start, target
        walls = maze_walls(self.layout, self.grid_spacing, self.half_height)
        self.scene = self.base_scene.replace(walls=walls)
        c = self.layout.cell_center(start)
        mesh = mesh.with_vertices(np.asarray(mesh.vertices) + np.array([c[0], c[1], 0.0]))
        self._door_table()
        return solver.Simulation(self.scene, mesh=mesh, tension=self.codec.decode(np.zeros(self.codec.dim)),
                                 check_stability=False)

    def _door_table(self) -> None:
        """Per maze cell: the door (x, y) on its side towards the target and the path distance from
        that door to the target along the doors (``_doors``, ``_door_distance``)."""
        lay = self.layout
        lengths = lay.path_lengths(self.target_cell)
        adj = lay.neighbours()
        doors = np.zeros((lay.n_cells, 2))
        dist = np.zeros(lay.n_cells)
        tgt = lay.cell_center(self.target_cell)
        for c in np.argsort(lengths, kind="stable"):
            if lengths[c] == 0:
                continue
            nxt = next(b for b in adj[c] if lengths[b] == lengths[c] - 1)
            doors[c] = 0.5 * (lay.cell_center(c) + lay.cell_center(nxt))
            after = tgt if lengths[nxt] == 0 else doors[nxt]
            dist[c] = float(np.linalg.norm(doors[c] - after)) + (0.0 if lengths[nxt] == 0 else dist[nxt])
        self._cell_lengths, self._doors, self._door_distance = lengths, doors, dist
        self._doors_list, self._distance_list = doors.tolist(), dist.tolist()
        self._target_xy = tuple(float(v) for v in tgt)

    def path_distance(self, xy) -> float:
        """Φ(x) [l]: the distance along the maze from ``xy`` to the target (to the door of its maze
        cell towards the target, then door to door, then to the target's centre)."""
        x, y = float(xy[0]), float(xy[1])
        c = self.layout.cell_of((x, y))
        if self._cell_lengths[c] == 0:
            return math.hypot(x - self._target_xy[0], y - self._target_xy[1])
        door = self._doors_list[c]
        return math.hypot(x - door[0], y - door[1]) + self._distance_list[c]

    def _start_task(self, rng, fixed: dict) -> None:
        self.target = np.array([*self.layout.cell_center(self.target_cell), 0.0])
        self._distance = float(np.linalg.norm(self.target - self._centroid))
        self._potential = self.path_distance(self._centroid)
        self._potential0 = max(self._potential, 1e-9)
        self._velocity = np.zeros(3)
        self._prev_centroid, self._prev_time = self._centroid.copy(), float(self.sim.time)
        self._rays.reset()

    # -- step hooks -------------------------------------------------------------------------------
    def _run_substeps(self, sim: solver.Simulation, want_velocity: bool):
        """Adaptive steps until the action has lasted exactly ``action_period``."""
        sim.run(t_end=sim.time + self.action_period)
        return None

    def _after_step(self) -> None:
        time = float(self.sim.time)
        dt = time - self._prev_time
        self._velocity = (self._centroid - self._prev_centroid) / dt if dt > 0 else np.zeros(3)
        self._prev_centroid, self._prev_time = self._centroid.copy(), time

    def _reward(self, distance, effort, duration, terminated):
        potential = self.path_distance(self._centroid)
        progress = (self._potential - potential) / self._potential0
        self._potential = potential
        cost = self.action_cost * effort * duration
        bonus = self.success_bonus if terminated else 0.0
        return progress - cost + bonus, {"progress": float(progress), "action_cost": float(-cost),
                                         "success_bonus": float(bonus)}

    def _task_info(self, info: dict) -> dict:
        info["path_distance"] = float(self._potential)
        info["maze_cell"] = self.layout.cell_of(self._centroid)
        info["start_cell"] = self.start_cell
        info["target_cell"] = self.target_cell
        return info

    # -- observation ------------------------------------------------------------------------------
    def wall_gaps(self) -> np.ndarray:
        """(K,) gap [R] between the membrane and the first wall along each ray, clipped to [0, ray_range]."""
        X = np.asarray(self.sim.vertices)
        hits = ray_distances(self.layout, self._centroid, self.ray_directions)
        extent = self._rays.radii(X, self._faces, self._centroid)
        return np.clip((hits - extent) / self.radius, 0.0, self.ray_range)

    def _observation(self):
        obs = {"target": (self.target - self._centroid).astype(np.float32),
               "velocity": self._velocity.astype(np.float32),
               "walls": self.wall_gaps().astype(np.float32)}
        if self.observation_mode == "flat":
            return self.flatten_observation(obs)
        return obs

    def flatten_observation(self, obs: dict) -> np.ndarray:
        """The flat variant of a dict observation ([target, velocity, walls])."""
        return spaces.flatten(self.dict_observation_space, obs).astype(np.float32)
