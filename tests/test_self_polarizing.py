"""cellenv/SelfPolarizingCell-v0: a self-polarized cell migrates by itself, a weak added tension turns it,
and the API holds (spaces, partial observation, determinism, vector envs, failures, bad input)."""
import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import cellenv  # noqa: F401  (registers the envs)
import solver
from cellenv.envs.self_polarizing import ENV_ID, SelfPolarizingCellEnv, polarity_of
from cellenv.envs.selfpol_baseline import SteerController
from solver.checkpoint import CheckpointError


def _make(**kw):
    return gym.make(ENV_ID, **kw)


def _angle(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return math.degrees(math.acos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))


def test_registered_with_threshold_and_time_limit():
    spec = gym.spec(ENV_ID)
    assert spec.reward_threshold == 2.0
    assert spec.max_episode_steps == 1500
    env = _make()
    u = env.unwrapped
    assert isinstance(u, SelfPolarizingCellEnv)
    s = u.scene
    assert s.regulator and s.regulator_gain == 0.8 and s.regulator_diffusion == 2.0
    # above threshold: Γ_a* = (2D/R² + k)(ξR² + 6ζ_s)/6 = 0.5 (fast preset, ζ_s = 0)
    assert (2 * s.regulator_diffusion / s.radius ** 2 + s.regulator_turnover) * s.xi * s.radius ** 2 / 6 \
        == pytest.approx(0.5)
    assert u.codec.max_delta == 0.2 and s.dt * u.substeps == pytest.approx(0.2, rel=0.2)
    env.close()


@pytest.mark.parametrize("kw", [{}, {"observation_mode": "flat"}, {"partial": True}])
def test_gymnasium_check_env(kw):
    env = _make(**kw)
    check_env(env.unwrapped)
    env.close()


def test_sb3_check_env():
    sb3 = pytest.importorskip("stable_baselines3.common.env_checker")
    for kw in ({}, {"observation_mode": "flat"}, {"partial": True, "observation_mode": "flat"}):
        env = SelfPolarizingCellEnv(**kw)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            sb3.check_env(env, warn=True)
        env.close()


def test_flat_and_partial_observations():
    d, f, p = _make(), _make(observation_mode="flat"), _make(partial=True)
    od, _ = d.reset(seed=4)
    of, _ = f.reset(seed=4)
    op, _ = p.reset(seed=4)
    assert set(od) == {"centroid", "shape", "target", "regulator"} and set(op) == {"centroid", "shape", "target"}
    np.testing.assert_array_equal(of, d.unwrapped.flatten_observation(od))
    assert of.shape == (3 + 162 + 162 + 3,)
    np.testing.assert_array_equal(of[3:165], od["regulator"])          # sorted keys: centroid, regulator, ...
    for k in op:
        np.testing.assert_array_equal(op[k], od[k])
    a = np.array([0.3, -0.5, 0.9], dtype=np.float32)
    od, *_ = d.step(a)
    of, *_ = f.step(a)
    np.testing.assert_array_equal(of, d.unwrapped.flatten_observation(od))
    for e in (d, f, p):
        e.close()


def test_regulator_observation_samples_c_along_the_shape_directions():
    env = _make(info_arrays=True)
    obs, info = env.reset(seed=5)
    u = env.unwrapped
    X = info["vertices"] - info["centroid"]
    nearest = np.argmax((X / np.linalg.norm(X, axis=1)[:, None]) @ u.shape_descriptor.directions.T, axis=0)
    np.testing.assert_array_equal(obs["regulator"], info["regulator"][nearest].astype(np.float32))
    # the polarity read off the K samples agrees with the one of the whole field
    p_obs = polarity_of(u.shape_descriptor.directions, obs["regulator"].astype(float))
    assert _angle(p_obs, info["polarity"]) < 5
    env.close()


def test_the_cell_polarizes_and_migrates_by_itself():
    """Zero action: the episode starts from the steady polarized profile along options['polarity']; the
    cell keeps it and migrates along it at the regulator's steady speed (≈ 0.18 l/τ, Γ_a = 1.6 Γ_a*)."""
    env = _make(info_arrays=True)
    obs, info = env.reset(seed=0, options={"polarity": [0, 0, 2.0]})
    assert _angle(info["polarity"], [0, 0, 1]) < 2
    pol0 = info["polarization"]
    for _ in range(50):                          # 10 τ start-up: the speed still decays from ≈ 0.23 l/τ
        obs, r, term, trunc, info = env.step(np.zeros(3, dtype=np.float32))
    c0, t0 = info["centroid"], info["time"]
    for _ in range(50):                          # then 10 τ
        obs, r, term, trunc, info = env.step(np.zeros(3, dtype=np.float32))
    v = (info["centroid"] - c0) / (info["time"] - t0)
    assert _angle(v, [0, 0, 1]) < 3
    assert 0.15 < np.linalg.norm(v) < 0.2
    assert _angle(info["polarity"], [0, 0, 1]) < 2
    assert info["polarization"] == pytest.approx(pol0, rel=0.1)
    # the tension is the regulator's: Γ₀ + Γ_a tanh(c − 1), no added pattern at a zero action
    np.testing.assert_allclose(info["tension"], 1.0 + 0.8 * np.tanh(info["regulator"] - 1.0), atol=1e-12)
    env.close()


def test_the_nudge_turns_the_polarity_only_when_not_antiparallel():
    """A push against the polarity (an unstable equilibrium by symmetry) does not turn it; a push
    perpendicular to it turns it towards the push."""
    env = _make(initial_perturbation=0.0, info_arrays=True)
    angles = {}
    for name, a in (("anti", [-1, 0, 0]), ("perp", [0, 1, 0])):
        obs, info = env.reset(seed=0, options={"polarity": [1, 0, 0]})
        for _ in range(100):                     # 20 τ
            obs, r, term, trunc, info = env.step(np.array(a, dtype=np.float32))
        angles[name] = info["polarity"]
    assert _angle(angles["anti"], [1, 0, 0]) < 1
    assert 5 < _angle(angles["perp"], [1, 0, 0]) < 90 and angles["perp"][1] > 0
    # the tension is the regulator's plus the added pattern δΓ = −ΔΓ a·r̂ (bounded by ΔΓ = 0.2)
    r = info["vertices"] - info["centroid"]
    rh = r / np.linalg.norm(r, axis=1)[:, None]
    np.testing.assert_allclose(info["tension"], 1.0 + 0.8 * np.tanh(info["regulator"] - 1.0) - 0.2 * rh[:, 1],
                               atol=1e-12)
    env.close()


def test_steering_reaches_a_target_behind_the_cell():
    """Target 18 l straight behind the cell: pushing perpendicular to the polarity turns the cell round
    (on a circle of radius ≈ 6.5 l) and reaches it within the episode."""
    env = _make()
    p = np.array([1.0, 0.0, 0.0])
    _, info = env.reset(seed=3, options={"polarity": p})
    ctrl = SteerController(env.unwrapped.shape_descriptor.directions)
    obs, info = env.reset(seed=3, options={"polarity": p, "target": info["centroid"] - 18 * p})
    for _ in range(1500):
        obs, r, term, trunc, info = env.step(ctrl(obs))
        if term or trunc:
            break
    assert term and 100 < info["time"] < 250
    env.close()


def test_success_adds_the_bonus_and_sets_is_success():
    env = _make()
    _, info = env.reset(seed=2, options={"polarity": [1, 0, 0]})
    target = info["centroid"] + np.array([1.5, 0.0, 0.0])
    obs, info = env.reset(seed=2, options={"polarity": [1, 0, 0], "target": target})
    assert not info["is_success"]
    for _ in range(40):
        d0 = info["distance"]
        obs, reward, terminated, truncated, info = env.step(np.zeros(3, dtype=np.float32))
        if terminated:
            break
    assert terminated and info["is_success"] and not truncated
    assert reward == pytest.approx(2.0 + (d0 - info["distance"]) / 10.0, abs=1e-12)
    env.close()


def test_seeded_determinism():
    runs = []
    for _ in range(2):
        env = _make()
        obs, info = env.reset(seed=11)
        trace = [info["polarity"], obs["regulator"]]
        for k in range(5):
            obs, r, *_ = env.step(np.array([np.sin(k), np.cos(k), 0.2], dtype=np.float32))
            trace += [obs["centroid"], obs["regulator"], [r]]
        runs.append(np.concatenate([np.ravel(t) for t in trace]))
        env.close()
    np.testing.assert_array_equal(runs[0], runs[1])
    env = _make()
    p = [env.reset(seed=s)[1]["polarity"] for s in range(6)]
    assert min(_angle(a, b) for i, a in enumerate(p) for b in p[i + 1:]) > 1     # the seed picks the polarity
    env.close()


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_make_vec(mode):
    venv = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode=mode, max_episode_steps=8)
    try:
        obs, info = venv.reset(seed=[3, 4])
        assert obs["regulator"].shape == (2, 162)
        assert not np.allclose(info["polarity"][0], info["polarity"][1])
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
    ({"max_delta": 0.4}, "max_delta = 0.4 is invalid: allowed is 0 <= max_delta < regulator_gain / 2 = 0.4"),
    ({"partial": "yes"}, "partial = 'yes' is invalid: allowed is True or False"),
    ({"success_bonus": math.nan}, "success_bonus = nan is invalid"),
    ({"scene": {"regulator_noise": 0.2}}, r"scene\['regulator_noise'\] is invalid for SelfPolarizingCell"),
    ({"scene": {"regulator_gain": 1.5}}, r"scene\['regulator_gain'\] = 1.5 is invalid"),
    ({"scene": {"bogus": 1}}, "'bogus' is not a Scene field"),
    ({"target_distance": (3, 2)}, "target_distance"),
])
def test_bad_kwargs_name_the_field(kw, needle):
    with pytest.raises(ValueError, match=needle.replace("(", r"\(").replace(")", r"\)") if "[" not in needle
                       else needle):
        SelfPolarizingCellEnv(**kw)


@pytest.mark.parametrize("options, needle", [
    ({"wind": 1}, "'wind' is invalid: allowed keys are 'target', 'polarity'"),
    ({"polarity": [0, 0, 0]}, r"options\['polarity'\] = \[0, 0, 0\] is invalid"),
    ({"polarity": [1, 2]}, r"options\['polarity'\]"),
    ({"target": "here"}, r"options\['target'\]"),
])
def test_bad_reset_options_name_the_key(options, needle):
    env = SelfPolarizingCellEnv()
    with pytest.raises(ValueError, match=needle):
        env.reset(seed=0, options=options)


# -- the solver's added tension ------------------------------------------------------------------
class _Bump:
    max_delta = 0.1

    def evaluate(self, X, centroid, out):
        out[:] = 0.1 * np.tanh(X[:, 0] - centroid[0])


def test_added_tension_adds_to_the_regulator_and_is_refused_elsewhere(tmp_path):
    scene = solver.preset("self-polarization", level=2)
    sim = solver.Simulation(scene)
    base = sim.tension_values
    np.testing.assert_allclose(base, 1.0 + 0.8 * np.tanh(sim.regulator - 1.0), rtol=0, atol=1e-15)
    sim.set_added_tension(_Bump())
    X = np.asarray(sim.vertices)
    got = sim.tension_values
    extra = np.empty(len(base))
    _Bump().evaluate(X, sim._geom["centroid"], extra)
    np.testing.assert_array_equal(got, base + extra)
    assert sim._regulator.max_tension() == pytest.approx(1.0 + 0.8 + 0.1)
    with pytest.raises(CheckpointError, match="added tension pattern"):
        sim.save_checkpoint(tmp_path / "x.npz")
    sim.step(3)
    sim.set_added_tension(None)
    np.testing.assert_allclose(sim.tension_values, 1.0 + 0.8 * np.tanh(sim.regulator - 1.0), rtol=0, atol=1e-15)
    sim.save_checkpoint(tmp_path / "x.npz")                # a plain regulator run saves again
    with pytest.raises(ValueError, match="evaluate"):
        sim.set_added_tension(3.0)
    plain = solver.Simulation(solver.preset("migration", level=2))
    with pytest.raises(ValueError, match="set_added_tension needs Scene.regulator = True"):
        plain.set_added_tension(_Bump())


def test_recordings_carry_the_target(tmp_path):
    from cellenv.recording import RecordTrajectory, load_trajectory
    env = RecordTrajectory(_make(max_episode_steps=3), tmp_path, instance="sp", formats=("mcap",))
    _, info = env.reset(seed=1)
    done = False
    while not done:
        _, r, term, trunc, info = env.step(np.zeros(3, dtype=np.float32))
        done = term or trunc
    env.close()
    tr = load_trajectory(tmp_path / "cellenv-sp-ep00000.mcap")
    assert len(tr) == 4
    np.testing.assert_allclose(tr.metadata["view"]["target"], info["target"])
