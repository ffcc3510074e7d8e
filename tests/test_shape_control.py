"""cellenv/ShapeControl-v0: the l = 2 shape descriptor, the physics of the pattern, the API."""
import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import cellenv  # noqa: F401
from cellenv.envs.actions import real_harmonic_index
from cellenv.envs.observations import fixed_directions
from cellenv.envs.shape_baseline import ShapeController
from cellenv.envs.shape_control import (ENV_ID, ShapeControlEnv, axisymmetric_target, quadrupole,
                                        quadrupole_basis)

Y20 = real_harmonic_index(3).index((2, 0))


def test_registered_with_threshold_and_time_limit():
    spec = gym.spec(ENV_ID)
    assert spec.reward_threshold == 1.2 and spec.max_episode_steps == 400
    env = gym.make(ENV_ID)
    assert env.action_space.shape == (15,)                       # harmonics, degree 3
    assert env.unwrapped.scene.remesh and env.unwrapped.scene.mesh_motion == "lagrangian"
    env.close()


def test_quadrupole_recovers_an_axisymmetric_shape_along_any_axis():
    d = fixed_directions(162)
    B = quadrupole_basis(d)
    rng = np.random.default_rng(0)
    for _ in range(5):
        n = rng.standard_normal(3)
        n /= np.linalg.norm(n)
        s = rng.uniform(-0.2, 0.2)
        radii = 1.3 * (1 + s * (1.5 * (d @ n) ** 2 - 0.5)) + 0.05 * (d @ rng.standard_normal(3))   # + an l = 1 shift
        np.testing.assert_allclose(quadrupole(radii, B), axisymmetric_target(n, s), atol=1e-12)
    # the Schmidt addition theorem: |q*| for a unit amplitude is the norm of Y_2(n̂), the same on every axis
    norms = [np.linalg.norm(axisymmetric_target(v, 1.0)) for v in rng.standard_normal((4, 3))]
    np.testing.assert_allclose(norms, norms[0])


@pytest.mark.parametrize("mode", ["dict", "flat"])
def test_gymnasium_check_env(mode):
    env = gym.make(ENV_ID, observation_mode=mode)
    check_env(env.unwrapped)
    env.close()


def test_sb3_check_env():
    sb3 = pytest.importorskip("stable_baselines3.common.env_checker")
    env = ShapeControlEnv()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3.check_env(env, warn=True)


def test_observation_contents():
    env = gym.make(ENV_ID)
    obs, info = env.reset(seed=3)
    base = env.unwrapped
    np.testing.assert_allclose(obs["target"], -info["centroid"], atol=1e-6)
    np.testing.assert_allclose(obs["target_shape"], axisymmetric_target(base.target_axis, base.target_amplitude),
                               atol=1e-7)
    assert 0.06 <= abs(base.target_amplitude) <= 0.16
    np.testing.assert_allclose(obs["shape_l2"], quadrupole(obs["shape"], quadrupole_basis(
        base.shape_descriptor.directions)), atol=1e-6)
    assert info["shape_error"] == pytest.approx(np.linalg.norm(obs["shape_l2"] - obs["target_shape"]), rel=1e-5)
    flat = gym.make(ENV_ID, observation_mode="flat")
    of, _ = flat.reset(seed=3)
    np.testing.assert_array_equal(of, base.flatten_observation(obs))
    env.close(), flat.close()


def test_slack_poles_make_a_prolate_cell_and_the_mesh_is_remeshed():
    """−Y₂₀ (low tension at the poles) elongates the cell along z: q_20 > 0; the remesher changes
    the vertex count while the observation keeps its size."""
    env = gym.make(ENV_ID, initial_perturbation=0.0, info_arrays=True)
    obs, info = env.reset(seed=0)
    n0 = len(info["vertices"])
    a = np.zeros(15, dtype=np.float32)
    a[Y20] = -1.0
    counts = set()
    for _ in range(60):
        obs, r, term, trunc, info = env.step(a)
        counts.add(len(info["vertices"]))
        assert obs["shape"].shape == (162,)
    assert not trunc
    q = obs["shape_l2"]
    assert q[2] > 0.08                                          # Y_20 is the m = 0 entry
    assert np.abs(q[[0, 1, 3, 4]]).max() < 0.1 * q[2]           # axisymmetric about z
    assert counts != {n0}
    env.close()


def test_pi_controller_holds_a_fixed_target_and_earns_the_bonus():
    env = gym.make(ENV_ID)
    ctrl = ShapeController()
    obs, info = env.reset(seed=1, options={"axis": [1, 0, 0], "amplitude": 0.12})
    np.testing.assert_allclose(obs["target_shape"], axisymmetric_target([1, 0, 0], 0.12), atol=1e-7)
    holds = []
    for k in range(200):
        obs, reward, term, trunc, info = env.step(ctrl(obs))
        holds.append(info["hold"])
        if term or trunc:
            break
    assert term and info["is_success"] and not trunc
    assert info["shape_error"] < 0.03 and np.linalg.norm(info["centroid"]) < 2.0
    assert holds[-25:] == list(range(1, 26))                     # 25 consecutive actions inside
    assert reward > 1.0                                          # the success bonus
    env.close()


def test_seeded_determinism():
    runs = []
    for _ in range(2):
        env = gym.make(ENV_ID)
        obs, _ = env.reset(seed=5)
        trace = [obs["target_shape"]]
        for k in range(8):
            obs, r, *_ = env.step(np.full(15, 0.3 * np.sin(k), dtype=np.float32))
            trace += [obs["shape_l2"], obs["centroid"], [r]]
        runs.append(np.concatenate([np.ravel(t) for t in trace]))
        env.close()
    np.testing.assert_array_equal(runs[0], runs[1])


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_make_vec(mode):
    venv = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode=mode, max_episode_steps=6)
    try:
        obs, info = venv.reset(seed=[1, 2])
        assert obs["shape_l2"].shape == (2, 5)
        for _ in range(8):
            obs, r, term, trunc, info = venv.step(venv.action_space.sample())
        assert np.isfinite(r).all()
    finally:
        venv.close()


def test_solver_failure_truncates_with_info():
    with pytest.warns(Warning):
        env = gym.make(ENV_ID, dt=5.0)
    env.reset(seed=0)
    for _ in range(50):
        obs, r, term, trunc, info = env.step(np.ones(15, dtype=np.float32))
        if trunc:
            break
    assert trunc and not term and info["failure"]["reason"] and not info["is_success"]
    env.close()


@pytest.mark.parametrize("kw, needle", [
    ({"amplitude": (0.1, 0.5)}, r"amplitude = \(0.1, 0.5\) is invalid"),
    ({"amplitude": 0.0}, "amplitude = 0.0 is invalid"),
    ({"tolerance": -1}, "tolerance = -1 is invalid"),
    ({"hold_steps": 2.5}, "hold_steps = 2.5 is invalid"),
    ({"origin_radius": math.inf}, "origin_radius = inf is invalid"),
    ({"target_distance": 5}, "target_distance = 5 is invalid for ShapeControl"),
])
def test_bad_kwargs_name_the_field(kw, needle):
    with pytest.raises(ValueError, match=needle):
        ShapeControlEnv(**kw)


@pytest.mark.parametrize("options, needle", [
    ({"target": [1, 2, 3]}, "allowed keys are 'axis', 'amplitude'"),
    ({"axis": [0, 0, 0]}, r"options\['axis'\]"),
    ({"axis": [1, 2]}, r"options\['axis'\]"),
    ({"amplitude": 0.5}, r"options\['amplitude'\] = 0.5 is invalid"),
])
def test_bad_reset_options_name_the_key(options, needle):
    env = ShapeControlEnv()
    with pytest.raises(ValueError, match=needle):
        env.reset(seed=0, options=options)


def test_recordings_follow_the_changing_vertex_count(tmp_path):
    from cellenv.recording import RecordTrajectory, load_trajectory

    env = RecordTrajectory(gym.make(ENV_ID, max_episode_steps=40), tmp_path, formats=("mcap",), instance="shape")
    env.reset(seed=0)
    a = np.zeros(15, dtype=np.float32)
    a[Y20] = -1.0
    counts = []
    while True:
        obs, r, term, trunc, info = env.step(a)
        counts.append(len(info["vertices"]))
        if term or trunc:
            break
    env.close()
    traj = load_trajectory(next(tmp_path.glob("*.mcap")))
    assert len(traj) == 41                                     # the reset state + 40 actions
    assert [len(v) for v in traj.vertices[1:]] == counts
    assert len(set(counts)) > 1 and len(set(traj.topology_id.tolist())) > 1
    for v, f in zip(traj.vertices, traj.faces):
        assert f.max() == len(v) - 1


def test_actions_keep_their_duration_while_the_step_follows_the_mesh():
    """The substeps split the time left in the action evenly into steps of at most the solver's dt
    of the current mesh: every action lasts exactly 0.2 τ, also where a remesh pass changes dt inside it."""
    env = gym.make(ENV_ID)
    base = env.unwrapped
    obs, info = env.reset(seed=0)
    assert base.scene.dt is None and base.action_duration == 0.2
    a = np.zeros(15, dtype=np.float32)
    a[Y20] = -1.0
    durations, dts = [], []
    for _ in range(60):
        t0, dt0 = info["time"], base.sim.dt
        obs, r, term, trunc, info = env.step(a)
        durations.append(info["time"] - t0)
        dts.append((dt0, base.sim.dt))
    assert len({round(d[0], 12) for d in dts}) > 1                      # the step did change with the mesh
    assert all(abs(d - 0.2) < 1e-12 for d in durations)
    env.close()
