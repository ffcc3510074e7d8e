"""cellenv/Maze-v0: the maze is perfect, its walls are the exact distance, the cell never crosses them, the API holds."""
import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import cellenv  # noqa: F401  (registers the envs)
from cellenv.envs.maze import ENV_ID, MazeEnv, maze_walls
from cellenv.envs.maze_baseline import WallFollower, main as baseline_main
from cellenv.envs.maze_layout import MazeLayout, generate_maze, random_spanning_tree, segment_distance
from cellenv.envs.maze_rays import ray_distances
from solver.walls.distance import signed_distance


def _brute_distance(p, segments):
    """Distance from one point to the segments, one segment at a time (scalar projection)."""
    best = math.inf
    for (ax, ay), (bx, by) in segments:
        ux, uy = bx - ax, by - ay
        t = ((p[0] - ax) * ux + (p[1] - ay) * uy) / (ux * ux + uy * uy)
        t = min(1.0, max(0.0, t))
        best = min(best, math.hypot(p[0] - ax - t * ux, p[1] - ay - t * uy))
    return best


# -- the layout ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("rows, cols", [(3, 3), (4, 4), (2, 5), (1, 4)])
def test_maze_is_a_spanning_tree(rows, cols):
    for seed in range(20):
        m = generate_maze(rows, cols, 60.0, 5.0, np.random.default_rng(seed))
        n = rows * cols
        assert len(m.passages) == n - 1
        assert (m.path_lengths(0) >= 0).all()              # every cell reachable: connected + n − 1 edges = tree
        assert m.is_perfect()
        for a, b in m.passages:                            # passages join lattice neighbours
            (ia, ja), (ib, jb) = divmod(a, cols), divmod(b, cols)
            assert abs(ia - ib) + abs(ja - jb) == 1


def test_maze_is_seeded_and_varies():
    a = random_spanning_tree(4, 4, np.random.default_rng(7))
    b = random_spanning_tree(4, 4, np.random.default_rng(7))
    assert a == b
    assert len({tuple(random_spanning_tree(4, 4, np.random.default_rng(s))) for s in range(20)}) > 10


def test_walls_are_the_cell_sides_that_are_not_passages():
    m = generate_maze(3, 3, 60.0, 5.0, np.random.default_rng(1))
    P = m.pitch
    for a in range(9):
        for b in range(a + 1, 9):
            (ia, ja), (ib, jb) = divmod(a, 3), divmod(b, 3)
            if abs(ia - ib) + abs(ja - jb) != 1:
                continue
            mid = 0.5 * (m.cell_center(a) + m.cell_center(b))      # the middle of the shared side
            on_wall = segment_distance(mid[None], m.segments)[0] < 1e-9
            assert on_wall == ((a, b) not in m.passages)
    # the outer boundary is closed: every boundary side midpoint is on a wall
    for k in range(3):
        for mid in ((k + 0.5) * P, 0.0), ((k + 0.5) * P, 3 * P), (0.0, (k + 0.5) * P), (3 * P, (k + 0.5) * P):
            assert segment_distance(np.array([mid]), m.segments)[0] < 1e-9


def test_signed_distance_equals_brute_force():
    rng = np.random.default_rng(0)
    m = generate_maze(4, 4, 60.0, 5.0, rng)
    pts = rng.uniform(-20.0, 260.0, (200, 2))
    d = m.signed_distance(pts)
    brute = np.array([_brute_distance(p, m.segments.tolist()) for p in pts]) - m.half_thickness
    np.testing.assert_allclose(d, brute, rtol=0, atol=1e-9)
    # and against a dense sampling of the wall centre lines (within the sampling step 0.05)
    t = np.linspace(0.0, 1.0, 2001)
    dense = np.concatenate([a + t[:, None] * (b - a) for a, b in m.segments])
    sampled = np.sqrt(((pts[:, None, :] - dense[None]) ** 2).sum(axis=2)).min(axis=1) - m.half_thickness
    assert np.all(sampled >= d - 1e-9) and np.all(sampled - d < 0.05)


def test_grid_wall_interpolates_the_exact_distance():
    m = generate_maze(2, 2, 60.0, 5.0, np.random.default_rng(2))
    rng = np.random.default_rng(1)
    pts = np.column_stack([rng.uniform(-5, 125, 3000), rng.uniform(-5, 125, 3000), rng.uniform(-13, 13, 3000)])
    exact = m.signed_distance(pts[:, :2])
    near = np.abs(exact) < 2.0
    errs = []
    for h in (1.0, 0.5):
        grid, floor, ceiling = maze_walls(m, h, 13.0)
        # the samples are the exact distance, every wall lies inside the sampled box
        assert grid.values.shape[2] == 4
        lo = np.array(grid.origin)
        hi = lo + (np.array(grid.values.shape) - 1) * np.array(grid.spacing)
        assert np.all(lo[:2] < -m.half_thickness) and np.all(hi[:2] > 120 + m.half_thickness)
        assert lo[2] < -13 and hi[2] > 13
        d, g = np.empty(len(pts)), np.empty((len(pts), 3))
        signed_distance(grid, pts, d, g)
        assert np.abs(g[:, 2]).max() < 1e-12                  # extruded: no z gradient
        errs.append(np.abs(d - exact)[near].max())
        assert errs[-1] < 0.25 * h                              # kinks at inside corners: O(h)
    assert errs[1] < 0.7 * errs[0]                              # and it converges


def test_ray_casts_are_exact():
    rng = np.random.default_rng(3)
    m = generate_maze(3, 3, 60.0, 5.0, rng)
    ang = rng.uniform(0, 2 * np.pi, 24)
    D = np.ascontiguousarray(np.column_stack([np.cos(ang), np.sin(ang)]))
    for _ in range(20):
        o = rng.uniform(0.0, 180.0, 2)
        if m.signed_distance(o[None])[0] <= 0:
            continue
        ref = m.ray_distances(o, D)
        fast = ray_distances(m, o, D)
        np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-9)
        for k in range(len(D)):                                 # the first zero of the exact distance
            if not np.isfinite(ref[k]):
                continue
            assert m.signed_distance((o + (ref[k] - 1e-6) * D[k])[None])[0] > 0
            assert abs(m.signed_distance((o + ref[k] * D[k])[None])[0]) < 1e-7
            s = np.linspace(0, ref[k] - 1e-3, 400)
            assert (m.signed_distance(o + s[:, None] * D[k]) > 0).all()


def test_layout_bad_input_names_the_field():
    with pytest.raises(ValueError, match="half_thickness = 30.0 is invalid"):
        MazeLayout(3, 3, 60.0, 30.0, ())
    with pytest.raises(ValueError, match=r"passages contains \(0, 4\)"):
        MazeLayout(3, 3, 60.0, 5.0, ((0, 4),))
    with pytest.raises(ValueError, match="rows = 0 is invalid"):
        random_spanning_tree(0, 3, np.random.default_rng(0))


# -- the env ------------------------------------------------------------------------------------------
#: a small, coarse maze for the API checks (they reset many times); the physics tests use the defaults
SMALL = {"rows": 2, "cols": 2, "path_length": (1, 3), "grid_spacing": 2.0}


def test_registered_with_threshold_and_time_limit():
    spec = gym.spec(ENV_ID)
    assert spec.reward_threshold == 1.5 and spec.max_episode_steps == 1500
    env = gym.make(ENV_ID)
    u = env.unwrapped
    assert isinstance(u, MazeEnv)
    # corridors 2.5 cell diameters wide, walls 2 × 0.5 R: pitch 60 l; top speed 2ΔΓR/(ξR²) = 0.32 l/τ
    assert u.pitch == pytest.approx(2 * 10 * 2.5 + 10)
    assert u.top_speed == pytest.approx(2 * 0.8 * 10 / (0.5 * 100))
    env.close()


def test_start_and_target_are_inside_corridors():
    env = MazeEnv()
    for seed in range(3):
        obs, info = env.reset(seed=seed)
        u = env.unwrapped
        X = np.asarray(u.sim.vertices)
        assert u.layout.signed_distance(X[:, :2]).min() > u.scene.wall_range      # no vertex near a wall
        assert np.abs(X[:, 2]).max() < u.half_height - u.scene.wall_range
        assert u.layout.cell_of(info["centroid"]) == info["start_cell"] != info["target_cell"]
        lo, hi = u.path_length
        assert lo <= u.layout.path_lengths(info["start_cell"])[info["target_cell"]] <= hi
        # the target is a cell centre, in a corridor with room for the cell
        assert u.layout.signed_distance(info["target"][None, :2])[0] > u.radius
        assert info["distance"] == pytest.approx(np.linalg.norm(info["target"] - info["centroid"]))
        assert obs["walls"].shape == (16,) and (obs["walls"] >= 0).all()
    env.close()


def test_path_distance_is_continuous_across_doors():
    env = MazeEnv(grid_spacing=2.0)
    env.reset(seed=4)
    u = env.unwrapped
    for c in range(u.layout.n_cells):
        if c == u.target_cell:
            continue
        door = u._doors[c]
        step = 0.5 * (u.layout.cell_center(c) - door)      # towards the cell's centre
        inside, outside = u.path_distance(door + 1e-6 * step), u.path_distance(door - 1e-6 * step)
        assert inside == pytest.approx(outside, abs=1e-4)
    # the target's centre is 0, and Φ is at least the straight distance
    assert u.path_distance(u.target[:2]) == 0.0
    pts = np.random.default_rng(0).uniform(0, 180, (200, 2))
    assert all(u.path_distance(p) >= np.linalg.norm(p - u.target[:2]) - 1e-9 for p in pts)
    env.close()


@pytest.mark.parametrize("mode", ["dict", "flat"])
def test_gymnasium_check_env(mode):
    env = MazeEnv(observation_mode=mode, **SMALL)
    check_env(env)
    env.close()


def test_sb3_check_env():
    sb3 = pytest.importorskip("stable_baselines3.common.env_checker")
    env = MazeEnv(observation_mode="flat", **SMALL)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3.check_env(env, warn=True)
    env.close()


def test_flat_observation_is_the_flattened_dict():
    d, f = MazeEnv(**SMALL), MazeEnv(observation_mode="flat", **SMALL)
    od, _ = d.reset(seed=4)
    of, _ = f.reset(seed=4)
    np.testing.assert_array_equal(of, d.flatten_observation(od))
    a = np.array([0.3, -0.5, 0.0], dtype=np.float32)
    od, *_ = d.step(a)
    of, *_ = f.step(a)
    np.testing.assert_array_equal(of, d.flatten_observation(od))
    assert of.shape == f.observation_space.shape == (3 + 3 + 16,)


def test_seeded_determinism_and_exact_action_duration():
    runs = []
    for _ in range(2):
        env = MazeEnv()
        obs, info = env.reset(seed=11)
        trace = [obs["walls"], [info["target_cell"]]]
        for k in range(4):
            obs, r, term, trunc, info = env.step(np.array([np.sin(k), np.cos(k), 0.0], dtype=np.float32))
            trace += [obs["walls"], obs["velocity"], [r]]
            assert info["time"] == pytest.approx(1.5 * (k + 1), abs=1e-9)
            assert sum(info["reward_terms"].values()) == pytest.approx(r, abs=1e-12)
        runs.append(np.concatenate([np.ravel(t) for t in trace]))
        env.close()
    np.testing.assert_array_equal(runs[0], runs[1])


def test_make_vec():
    venv = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="sync", max_episode_steps=3, **SMALL)
    try:
        obs, info = venv.reset(seed=[3, 4])
        assert obs["walls"].shape == (2, 16)
        for _ in range(4):
            obs, r, term, trunc, info = venv.step(venv.action_space.sample())
        assert np.isfinite(r).all()
    finally:
        venv.close()


def test_pressing_on_a_wall_never_crosses_it():
    """Aim at a target behind a wall: the cell presses on it for 40 actions; no vertex and no point of
    any face (a barycentric lattice) is on or inside a wall, the range finder reads the contact."""
    env = MazeEnv()
    obs, info = env.reset(seed=0)
    u = env.unwrapped
    lay = u.layout
    bary = np.array([(i, j, 6 - i - j) for i in range(7) for j in range(7 - i)], dtype=np.float64) / 6
    for _ in range(40):
        t = obs["target"][:2] / np.linalg.norm(obs["target"][:2])
        obs, r, term, trunc, info = env.step(np.array([t[0], t[1], 0.0], dtype=np.float32))
        assert not (term or trunc)
        X, F = np.asarray(u.sim.vertices), np.asarray(u.sim.faces)
        assert u.sim.wall_crossings() == 0
        pts = np.einsum("kc,fcx->fkx", bary, X[F]).reshape(-1, 3)
        assert lay.signed_distance(pts[:, :2]).min() > 0
        assert (np.abs(pts[:, 2]) < u.half_height).all()
    assert obs["walls"].min() < 0.1                         # within 1 l of the wall
    assert info["path_distance"] > 0.9 * u._potential0      # aiming does not get round it
    env.close()


def test_success_reaches_the_target_cell_with_the_bonus():
    env = MazeEnv(path_length=1, grid_spacing=2.0)
    obs, info = env.reset(seed=1)
    phi0 = info["path_distance"]
    total = 0.0
    for _ in range(200):
        t = obs["target"][:2] / np.linalg.norm(obs["target"][:2])
        obs, r, term, trunc, info = env.step(np.array([t[0], t[1], 0.0], dtype=np.float32))
        total += r
        if term:
            break
    assert term and info["is_success"] and info["distance"] < env.target_radius
    assert info["reward_terms"]["success_bonus"] == 1.0
    assert info["maze_cell"] == info["target_cell"] or info["distance"] < env.target_radius
    # progress sums to 1 − Φ/Φ₀ (Φ < target_radius at the end), plus the bonus, minus a small action cost
    bound = 2.0 - env.target_radius / phi0 - env.action_cost * info["time"] / 3
    assert total >= bound - 1e-9
    env.close()


def test_solver_failure_truncates_with_info():
    with pytest.warns(Warning):
        env = MazeEnv(dt=5.0, scene={"stepper": "explicit", "dt_control": "fixed"}, **SMALL)
    env.reset(seed=0)
    for _ in range(20):
        obs, r, term, trunc, info = env.step(np.array([1.0, 0.0, 0.0], dtype=np.float32))
        if trunc:
            break
    assert trunc and not term and info["failure"]["reason"]
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(3, dtype=np.float32))


@pytest.mark.parametrize("kw, needle", [
    ({"rows": 0}, "rows = 0 is invalid"),
    ({"rows": 1, "cols": 1}, "rows × cols = 1 × 1 is invalid"),
    ({"corridor": 0.5}, "corridor = 0.5 is invalid"),
    ({"wall_half_thickness": 0.1}, "wall_half_thickness = 0.1 is invalid"),
    ({"grid_spacing": 6.0}, "grid_spacing = 6.0 is invalid"),
    ({"path_length": (3, 2)}, r"path_length = \(3, 2\) is invalid"),
    ({"n_rays": 0}, "n_rays = 0 is invalid"),
    ({"preset": "draft"}, "preset = 'draft' is invalid: allowed are fast, accurate"),
])
def test_bad_kwargs_name_the_field(kw, needle):
    with pytest.raises(ValueError, match=needle):
        MazeEnv(**kw)


@pytest.mark.parametrize("options, needle", [
    ({"target": (1, 2, 3)}, "'target' is invalid: allowed keys are 'start_cell', 'target_cell'"),
    ({"start_cell": 9}, r"options\['start_cell'\] = 9 is invalid"),
    ({"target_cell": 1.5}, r"options\['target_cell'\] = 1.5 is invalid"),
    ({"start_cell": 2, "target_cell": 2}, r"options\['target_cell'\] = 2 is invalid"),
])
def test_bad_reset_options_name_the_key(options, needle):
    env = MazeEnv(grid_spacing=2.0)
    with pytest.raises(ValueError, match=needle):
        env.reset(seed=0, options=options)


def test_reset_options_fix_the_cells():
    env = MazeEnv(grid_spacing=2.0)
    obs, info = env.reset(seed=0, options={"start_cell": 0, "target_cell": 8})
    assert info["start_cell"] == 0 and info["target_cell"] == 8
    np.testing.assert_allclose(info["target"][:2], env.layout.cell_center(8))


def test_wall_follower_turns_along_the_wall():
    """A wall straight ahead (ray 0 along +x short) and the target behind it: the follower moves along
    the wall (perpendicular to +x), not into it."""
    K = 16
    ang = 2 * np.pi * np.arange(K) / K
    D = np.column_stack([np.cos(ang), np.sin(ang)])
    gaps = np.full(K, 6.0)
    gaps[[15, 0, 1]] = [0.6, 0.5, 0.6]
    ctrl = WallFollower(D, 10.0, 6.0)
    a = ctrl({"walls": gaps, "target": np.array([50.0, 0.1, 0.0])})
    assert ctrl.mode == "follow" and abs(a[0]) < 0.3 and abs(a[1]) > 0.9 and a[2] == 0.0


def test_baseline_cli_rejects_a_bad_preset(capsys):
    with pytest.raises(SystemExit) as e:
        baseline_main(["--preset", "draft"])
    assert e.value.code == 2 and "--preset" in capsys.readouterr().err


def test_speed_bench_runs():
    from cellenv.envs.maze_bench import bench
    r = bench(rounds=1, steps=3)
    assert len(r["ratio"]) == 1 and r["median"]["maze"] > 0 and r["median"]["migration"] > 0


@pytest.mark.slow
def test_accurate_preset_agrees_with_fast_on_a_held_out_seed():
    """The wall follower on seed 10002 at 162 (fast) and 642 vertices (accurate): both reach the target,
    no vertex crosses a wall, and the times agree within 10 % (measured 334.5 τ and 328.5 τ)."""
    times = []
    for preset in ("fast", "accurate"):
        env = MazeEnv(preset=preset)
        obs, info = env.reset(seed=10002)
        ctrl = WallFollower(env.ray_directions, env.radius, env.ray_range)
        while True:
            obs, r, term, trunc, info = env.step(ctrl(obs))
            assert env.sim.wall_crossings() == 0
            if term or trunc:
                break
        assert term and info["is_success"]
        times.append(info["time"])
    assert abs(times[0] - times[1]) < 0.1 * times[1]
