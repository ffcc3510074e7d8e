"""cellenv/FlowNavigation-v0: the flow advects the cell, is hidden from the observation, and the API holds."""
import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import cellenv  # noqa: F401  (registers the envs)
from cellenv.envs.flow_baseline import AimController, DriftCompensatingController, compensating_polarity
from cellenv.envs.flow_navigation import ENV_ID, FlowNavigationEnv
from solver.physics.flows import LinearFlow


def _make(**kw):
    return gym.make(ENV_ID, **kw)


def test_registered_with_threshold_and_time_limit():
    spec = gym.spec(ENV_ID)
    assert spec.reward_threshold == 1.0
    assert spec.max_episode_steps == 1000
    env = _make()
    assert isinstance(env.unwrapped, FlowNavigationEnv)
    # fast preset: 2ΔΓR/(ξR² + 6ζ_s) = 2·0.5·10/(0.5·100) = 0.2 l/τ
    assert env.unwrapped.top_speed == pytest.approx(0.2)
    env.close()


@pytest.mark.parametrize("mode", ["dict", "flat"])
def test_gymnasium_check_env(mode):
    env = _make(observation_mode=mode, shear_fraction=0.5)
    check_env(env.unwrapped)
    env.close()


def test_sb3_check_env():
    sb3 = pytest.importorskip("stable_baselines3.common.env_checker")
    for mode in ("dict", "flat"):
        env = FlowNavigationEnv(observation_mode=mode)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            sb3.check_env(env, warn=True)
        env.close()


def test_flat_observation_is_the_flattened_dict():
    d, f = _make(), _make(observation_mode="flat")
    od, _ = d.reset(seed=4)
    of, _ = f.reset(seed=4)
    np.testing.assert_array_equal(of, d.unwrapped.flatten_observation(od))
    a = np.array([0.3, -0.5, 0.9], dtype=np.float32)
    od, *_ = d.step(a)
    of, *_ = f.step(a)
    np.testing.assert_array_equal(of, d.unwrapped.flatten_observation(od))
    assert of.shape == f.observation_space.shape == (3 + 3 + 162 + 3 + 3,)
    d.close(), f.close()


def test_zero_action_is_advected_at_the_drift():
    """Uniform tension on an exact sphere: the passive forces balance, v = F/(ξA) + u_e = U₀."""
    env = _make(initial_perturbation=0.0)
    obs, info = env.reset(seed=0, options={"flow": [0.1, -0.05, 0.08]})
    np.testing.assert_array_equal(obs["velocity"], 0)
    np.testing.assert_array_equal(obs["last_action"], 0)
    start = info["centroid"]
    for _ in range(10):
        obs, reward, terminated, truncated, info = env.step(np.zeros(3, dtype=np.float32))
    np.testing.assert_allclose(obs["velocity"], [0.1, -0.05, 0.08], atol=1e-6)
    np.testing.assert_allclose((info["centroid"] - start) / info["time"], [0.1, -0.05, 0.08], atol=1e-6)
    np.testing.assert_allclose(info["flow"], [0.1, -0.05, 0.08])
    env.close()


def test_polarity_velocity_adds_to_the_drift():
    env = _make()
    u = np.array([0.0, 0.12, 0.0])
    obs, _ = env.reset(seed=1, options={"flow": u})
    p = np.array([1.0, 0.0, 0.0], dtype=np.float32)
    for _ in range(10):
        obs, *_ = env.step(p)
    np.testing.assert_allclose(obs["velocity"], env.unwrapped.top_speed * p + u, atol=0.01)
    np.testing.assert_array_equal(obs["last_action"], p)
    env.close()


def test_the_flow_is_not_observed():
    """Same seed, different flows: identical reset observations; they differ only once the cell moves."""
    env = _make()
    o1, i1 = env.reset(seed=7, options={"flow": [0.1, 0, 0]})
    o2, i2 = env.reset(seed=7, options={"flow": [0, 0, -0.15]})
    for k in o1:
        np.testing.assert_array_equal(o1[k], o2[k])
    assert not np.allclose(i1["flow"], i2["flow"])
    env.close()


def test_drawn_flows_cover_the_range():
    env = _make()
    vmax = env.unwrapped.top_speed
    drifts = [env.reset(seed=s)[1]["flow_drift"] for s in range(12)]
    speeds = np.linalg.norm(drifts, axis=1) / vmax
    assert ((speeds >= 0.5 - 1e-12) & (speeds <= 0.8 + 1e-12)).all()
    assert speeds.max() - speeds.min() > 0.1
    units = np.asarray(drifts) / np.linalg.norm(drifts, axis=1)[:, None]
    assert (units @ units.T).min() < 0          # some drifts point in opposite half-spaces
    env.close()


def test_shear_component_is_a_linear_flow_about_the_start():
    env = _make(shear_fraction=1.0)
    vmax, R = env.unwrapped.top_speed, env.unwrapped.radius
    rates = []
    for s in range(5):
        _, info = env.reset(seed=s)
        flow = env.unwrapped.flow
        rates.append(info["shear_rate"])
        G = flow.gradient
        assert np.linalg.matrix_rank(G) == 1 and abs(np.trace(G)) < 1e-12       # simple shear: f̂ ⟂ ĝ
        assert np.linalg.norm(G, 2) == pytest.approx(info["shear_rate"])
        np.testing.assert_allclose(flow.origin, info["centroid"])
    assert 0 < min(rates) and max(rates) <= vmax / R
    # the cell feels U₀ + G(x − x₀) at its vertices
    X = env.unwrapped.sim.vertices
    np.testing.assert_allclose(env.unwrapped.sim.flow.velocity(X), flow.u + (X - flow.origin) @ G.T)
    env.close()


def test_linear_flow_reduces_to_uniform_and_shear():
    X = np.random.default_rng(0).standard_normal((20, 3))
    from solver.physics.flows import ShearFlow, UniformFlow
    np.testing.assert_allclose(LinearFlow([1, 2, 3]).velocity(X), UniformFlow([1, 2, 3]).velocity(X))
    G = np.zeros((3, 3))
    G[0, 2] = 0.3
    np.testing.assert_allclose(LinearFlow([0, 0, 0], G).velocity(X), ShearFlow(0.3).velocity(X))
    assert LinearFlow([0, 0, 0]).is_zero and not LinearFlow([0, 0, 0], G).is_zero
    with pytest.raises(ValueError, match="gradient"):
        LinearFlow([0, 0, 0], np.full((3, 3), np.nan))


def test_success_adds_the_bonus_and_sets_is_success():
    env = _make()
    _, info = env.reset(seed=2, options={"flow": [0.15, 0, 0]})
    target = info["centroid"] + np.array([1.3, 0.0, 0.0])
    obs, info = env.reset(seed=2, options={"flow": [0.15, 0, 0], "target": target})
    assert not info["is_success"]
    for _ in range(20):
        d0 = info["distance"]
        obs, reward, terminated, truncated, info = env.step(np.array([1, 0, 0], dtype=np.float32))
        if terminated:
            break
    assert terminated and info["is_success"] and not truncated
    assert reward == pytest.approx(1.0 + (d0 - info["distance"]) / 10.0, abs=1e-3)
    env.close()


def test_seeded_determinism():
    runs = []
    for _ in range(2):
        env = _make(shear_fraction=0.5)
        obs, info = env.reset(seed=11)
        trace = [info["flow_drift"]]
        for k in range(5):
            obs, r, *_ = env.step(np.array([np.sin(k), np.cos(k), 0.2], dtype=np.float32))
            trace += [obs["centroid"], obs["velocity"], [r]]
        runs.append(np.concatenate([np.ravel(t) for t in trace]))
        env.close()
    np.testing.assert_array_equal(runs[0], runs[1])


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_make_vec(mode):
    venv = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode=mode, max_episode_steps=8)
    try:
        obs, info = venv.reset(seed=[3, 4])
        assert obs["velocity"].shape == (2, 3)
        assert not np.allclose(info["flow_drift"][0], info["flow_drift"][1])
        for _ in range(10):
            obs, r, term, trunc, info = venv.step(venv.action_space.sample())
        assert np.isfinite(r).all()
    finally:
        venv.close()


def test_solver_failure_truncates_with_info():
    with pytest.warns(Warning):
        env = _make(dt=5.0)
    env.reset(seed=0)
    for _ in range(50):
        obs, r, term, trunc, info = env.step(np.ones(3, dtype=np.float32))
        if trunc:
            break
    assert trunc and not term and "failure" in info and info["failure"]["reason"]
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(3, dtype=np.float32))
    env.close()


@pytest.mark.parametrize("kw, needle", [
    ({"flow_fraction": (0.5, 1.2)}, "flow_fraction = (0.5, 1.2) is invalid"),
    ({"flow_fraction": "fast"}, "flow_fraction = 'fast' is invalid"),
    ({"shear_fraction": -0.1}, "shear_fraction = -0.1 is invalid"),
    ({"success_bonus": math.nan}, "success_bonus = nan is invalid"),
    ({"target_distance": (3, 2)}, "target_distance"),
])
def test_bad_kwargs_name_the_field(kw, needle):
    with pytest.raises(ValueError, match=needle.replace("(", r"\(").replace(")", r"\)")):
        FlowNavigationEnv(**kw)


@pytest.mark.parametrize("options, needle", [
    ({"wind": 1}, "'wind' is invalid: allowed keys are 'target', 'flow', 'shear_rate'"),
    ({"flow": [1, 2]}, r"options\['flow'\] must be 3 finite numbers"),
    ({"flow": [0, 0, np.inf]}, r"options\['flow'\]"),
    ({"shear_rate": -1.0}, r"options\['shear_rate'\] = -1.0 is invalid"),
    ({"target": "here"}, r"options\['target'\]"),
])
def test_bad_reset_options_name_the_key(options, needle):
    env = FlowNavigationEnv()
    with pytest.raises(ValueError, match=needle):
        env.reset(seed=0, options=options)


def test_compensating_polarity_points_the_ground_velocity_at_the_target():
    rng = np.random.default_rng(3)
    vmax = 0.2
    for _ in range(50):
        t = rng.standard_normal(3)
        u = rng.standard_normal(3)
        u *= rng.uniform(0, 0.95) * vmax / np.linalg.norm(u)
        p = compensating_polarity(t, u, vmax)
        g = vmax * p + u
        assert np.linalg.norm(p) == pytest.approx(1.0)
        np.testing.assert_allclose(g / np.linalg.norm(g), t / np.linalg.norm(t), atol=1e-9)
        # the fastest such heading: no full-strength polarity gives more progress along t̂ without side drift
        assert g @ t / np.linalg.norm(t) >= vmax - np.linalg.norm(u) - 1e-12
    # a drift faster than the cell, straight against the target: push straight at it
    np.testing.assert_allclose(compensating_polarity([1, 0, 0], [-0.3, 0, 0], vmax), [1, 0, 0])
    # no drift: aim at the target
    np.testing.assert_allclose(compensating_polarity([0, 3, 0], [0, 0, 0], vmax), [0, 1, 0])


def _time_to_target(env, ctrl, options):
    ctrl.reset()
    obs, info = env.reset(seed=0, options=options)
    for k in range(1000):
        obs, r, term, trunc, info = env.step(ctrl(obs))
        if term or trunc:
            break
    assert term
    return info["time"]


def _pursuit_time(r0, u, v, radius=1.0, dt=0.005):
    """Kinematic pursuit: the target offset r obeys dr/dt = −v r̂ − u until |r| < radius."""
    r, t = np.array(r0, float), 0.0
    while np.linalg.norm(r) >= radius:
        r += dt * (-v * r / np.linalg.norm(r) - np.asarray(u))
        t += dt
    return t


def test_drift_compensation_beats_aiming_in_a_strong_cross_flow():
    """Target 6 l along y, drift 0.8 v_max along x: compensating holds sqrt(1 − 0.8²) v_max = 0.12 l/τ
    along the target ((6 − 1)/0.12 ≈ 42 τ); aiming is swept downstream along a pursuit curve."""
    env = _make()
    c = env.reset(seed=0)[1]["centroid"]
    u = np.array([0.16, 0, 0])
    options = {"flow": u, "target": c + [0, 6, 0]}
    t_comp = _time_to_target(env, DriftCompensatingController(env.unwrapped.top_speed), options)
    t_aim = _time_to_target(env, AimController(), options)
    assert t_comp == pytest.approx(5.0 / 0.12, rel=0.1)
    assert t_aim == pytest.approx(_pursuit_time([0, 6, 0], u, 0.2), rel=0.1)
    assert t_aim > 1.3 * t_comp
    env.close()


def test_accurate_preset_advects_and_migrates_at_the_viscous_closed_form():
    """η_s = ζ_s = 1: a rigid drift costs no viscous dissipation, so the cell still moves at U₀, and a
    full polarity adds 2ΔΓR/(ξR² + 6ζ_s) = 10/56 l/τ on top."""
    env = _make(preset="accurate", initial_perturbation=0.0)
    u = np.array([0.1, 0.0, -0.05])
    env.reset(seed=0, options={"flow": u})
    for _ in range(2):
        obs, *_ = env.step(np.zeros(3, dtype=np.float32))
    np.testing.assert_allclose(obs["velocity"], u, atol=1e-6)
    for _ in range(2):
        obs, *_ = env.step(np.array([0, 1, 0], dtype=np.float32))
    assert env.unwrapped.top_speed == pytest.approx(10 / 56)
    np.testing.assert_allclose(obs["velocity"], u + [0, 10 / 56, 0], atol=0.003)
    env.close()


def test_reset_info_velocities_include_the_flow():
    """Without viscosity v = F/(ξA) + u_e: the reset velocities with and without a flow differ by U₀
    on every vertex (the sphere's own radial relaxation is the same in both)."""
    env = _make(initial_perturbation=0.0, info_arrays=True)
    _, still = env.reset(seed=0, options={"flow": [0.0, 0.0, 0.0]})
    _, info = env.reset(seed=0, options={"flow": [0.0, 0.1, 0.0]})
    np.testing.assert_allclose(info["velocities"] - still["velocities"],
                               np.broadcast_to([0.0, 0.1, 0.0], info["vertices"].shape), atol=1e-12)
    env.close()
