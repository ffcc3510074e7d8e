"""cellenv/PoreCrossing-v0: the seeded pore and target, the contact map, success past the exit, the
reward as the sum of its terms, and the API (checkers, determinism, vector envs, failures, bad input)."""
import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import cellenv  # noqa: F401  (registers the envs)
import solver
from cellenv.envs.pore_baseline import LaplaceController, aim_action
from cellenv.envs.pore_crossing import ENV_ID, MAX_EPISODE_STEPS, REWARD_THRESHOLD, PoreCrossingEnv


def _make(**kw):
    kw.setdefault("preset", "draft")
    return gym.make(ENV_ID, **kw)


def test_registered_with_threshold_and_time_limit():
    spec = gym.spec(ENV_ID)
    assert spec.reward_threshold == REWARD_THRESHOLD and spec.max_episode_steps == MAX_EPISODE_STEPS
    env = gym.make(ENV_ID)
    u = env.unwrapped
    assert isinstance(u, PoreCrossingEnv) and u.preset == "fast"
    assert u.codec.name == "harmonics" and u.codec.degree == 2 and u.action_space.shape == (8,)
    lo, hi = u.codec.bounds
    assert lo > 0                                       # the action bound keeps Γ > 0 everywhere
    assert u.scene.dt_control == "displacement" and u.action_period == pytest.approx(0.2)
    env.close()


def test_gymnasium_check_env():
    env = _make()
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_sb3_check_env_and_flat_observation():
    """SB3's checker on the flat variant (what PPO's MlpPolicy reads); the flat observation is the
    flattened dict."""
    sb3 = pytest.importorskip("stable_baselines3.common.env_checker")
    env = PoreCrossingEnv(preset="draft", observation_mode="flat")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3.check_env(env, warn=True)
    d = PoreCrossingEnv(preset="draft")
    of, _ = env.reset(seed=4)
    od, _ = d.reset(seed=4)
    np.testing.assert_array_equal(of, d.flatten_observation(od))
    assert of.shape == (3 + 162 + 3 + 162,)
    env.close()
    d.close()


def test_seeded_pore_and_target_within_their_ranges():
    env = _make()
    u = env.unwrapped
    seen = []
    for seed in range(6):
        obs, info = env.reset(seed=seed)
        w = u.sim.scene.walls[0]
        assert isinstance(w, solver.Pore) and w.pore_radius == pytest.approx(info["pore_radius"] * u.radius)
        assert 0.5 <= info["pore_radius"] <= 0.8 and 2.0 <= info["pore_length"] <= 8.0
        assert 0.0 <= info["target_angle"] <= 60.0
        assert w.pore_radius < u.radius < w.channel_radius           # narrower than the cell
        assert info["exit_x"] == pytest.approx(w.point[0] + w.pore_length / 2)
        t = info["target"] - info["centroid"]
        assert t[0] > info["exit_x"] - info["centroid"][0]           # the target lies beyond the pore
        ang = math.degrees(math.atan2(np.hypot(t[1], t[2]), info["target"][0] - u.start[0]))
        assert ang == pytest.approx(info["target_angle"], abs=1e-6)
        assert u.sim.wall_crossings() == 0 and not info["is_success"]
        seen.append(info["pore_radius"])
    assert len(set(seen)) == 6
    env.close()


def test_wall_gap_is_the_wall_distance_at_the_membrane():
    env = _make()
    obs, info = env.reset(seed=3, options={"pore_radius": 0.5, "pore_length": 4.0})
    u = env.unwrapped
    radii = obs["shape"].astype(np.float64) * u.radius
    P = info["centroid"] + radii[:, None] * u.shape_descriptor.directions
    rho = np.hypot(P[:, 1], P[:, 2])
    assert np.all(rho < u.sim.scene.walls[0].channel_radius)
    # the cell starts in the wide channel: the sideways gap is R_c − ρ, the forward gap reaches the taper
    side = np.abs(u.shape_descriptor.directions[:, 0]) < 0.05
    np.testing.assert_allclose(obs["wall_gap"][side], (u.sim.scene.walls[0].channel_radius - rho[side]) / u.radius,
                               atol=1e-5)
    assert obs["wall_gap"].min() >= 0 and obs["wall_gap"].max() <= 2.0
    env.close()


def test_reward_is_progress_along_the_axis_and_sums_its_terms():
    env = _make()
    env.reset(seed=0, options={"target_angle": 0.0})
    u = env.unwrapped
    x0 = u._centroid[0]
    push = aim_action(np.array([1.0, 0.0, 0.0]))
    total = 0.0
    for _ in range(10):
        obs, r, term, trunc, info = env.step(push)
        assert r == pytest.approx(sum(info["reward_terms"].values()), abs=1e-12)
        total += info["reward_terms"]["progress"]
    assert total == pytest.approx((info["centroid"][0] - x0) / u.radius, rel=1e-9)
    assert info["centroid"][0] > x0 + 0.3                      # a full-strength a_11 < 0 moves it along +x
    env.close()


def test_success_terminates_with_the_bonus_past_the_exit():
    """A wide, short pore (r_p = 0.9 R): pushing along the axis gets the centroid past the exit."""
    env = _make(pore_radius=(0.9, 0.9), pore_length=(0.5, 0.5), taper_length=3.0)
    obs, info = env.reset(seed=1)
    ctrl = LaplaceController()
    for _ in range(MAX_EPISODE_STEPS):
        obs, r, term, trunc, info = env.step(ctrl(obs))
        if term or trunc:
            break
    assert term and not trunc and info["is_success"] and info["crossed"]
    assert info["centroid"][0] > info["exit_x"] and info["reward_terms"]["success_bonus"] == 5.0
    assert env.unwrapped.sim.wall_crossings() == 0
    env.close()


def test_seeded_determinism():
    a, b = _make(), _make()
    oa, _ = a.reset(seed=11)
    ob, _ = b.reset(seed=11)
    rng = np.random.default_rng(0)
    for _ in range(5):
        act = rng.uniform(-1, 1, 8).astype(np.float32)
        oa, ra, *_ = a.step(act)
        ob, rb, *_ = b.step(act)
        assert ra == rb
        for k in oa:
            np.testing.assert_array_equal(oa[k], ob[k])
    a.close()
    b.close()


@pytest.mark.parametrize("mode", ["sync"])
def test_make_vec(mode):
    envs = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode=mode, preset="draft")
    obs, info = envs.reset(seed=[1, 2])
    assert obs["wall_gap"].shape == (2, 162) and info["pore_radius"][0] != info["pore_radius"][1]
    obs, r, term, trunc, info = envs.step(np.zeros((2, 8), dtype=np.float32))
    assert r.shape == (2,)
    envs.close()


def test_solver_failure_truncates_with_info(monkeypatch):
    """A solver failure during an action (here raised by the simulation's run) truncates the
    episode with info["failure"], keeps the last valid observation and needs a reset."""
    from solver.errors import OscillationError
    env = _make()
    env.reset(seed=0)
    u = env.unwrapped
    sim = u.sim
    env.step(np.zeros(8, dtype=np.float32))
    real = sim.run

    def failing(t_end):
        real(t_end=sim.time + 0.5 * (t_end - sim.time))
        raise OscillationError("period-2 flicker", step=sim.step_count, time=sim.time)
    monkeypatch.setattr(sim, "run", failing)
    obs, r, term, trunc, info = env.step(np.ones(8, dtype=np.float32))
    assert trunc and not term and not info["is_success"] and info["failure"]["reason"] == OscillationError.reason
    assert {"reason", "message", "step", "time"} <= set(info["failure"])
    assert all(np.isfinite(v).all() for v in obs.values())
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(8, dtype=np.float32))
    env.close()


@pytest.mark.parametrize("kw, needle", [
    ({"pore_radius": (0.8, 0.4)}, "pore_radius"),
    ({"pore_radius": (0.5, 1.2)}, "pore_radius"),
    ({"pore_length": -1.0}, "pore_length"),
    ({"target_angle": (0, 95)}, "target_angle"),
    ({"channel_radius": 1.0}, "channel_radius"),
    ({"taper_length": 1.0}, "taper_length"),
    ({"success_bonus": float("nan")}, "success_bonus"),
    ({"codec": "polarity"}, "codec"),
    ({"codec_options": {"degree": 3}}, "codec"),
    ({"wall_range": 0.0}, "wall_range"),
])
def test_bad_kwargs_name_the_field(kw, needle):
    with pytest.raises(ValueError, match=needle):
        PoreCrossingEnv(preset="draft", **kw)


@pytest.mark.parametrize("options, needle", [
    ({"flow": 1}, "flow"), ({"pore_radius": 1.5}, "pore_radius"), ({"pore_radius": "wide"}, "pore_radius"),
    ({"pore_length": -2}, "pore_length"), ({"target_angle": 90}, "target_angle"),
])
def test_bad_reset_options_name_the_key(options, needle):
    env = _make()
    with pytest.raises(ValueError, match=needle):
        env.reset(seed=0, options=options)
    env.close()
