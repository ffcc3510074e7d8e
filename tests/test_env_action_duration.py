"""An action lasts exactly ``action_period`` (0.2 τ) in every env and preset, and the ``draft``
preset (162 vertices, one explicit step per action) steps stably."""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import cellenv  # noqa: F401  (registers the envs)
from cellenv.envs.cell_migration import CellMigrationEnv

CASES = [("cellenv/CellMigration-v0", {"preset": "draft"}), ("cellenv/CellMigration-v0", {"preset": "fast"}),
         ("cellenv/CellMigration-v0", {"preset": "accurate"}), ("cellenv/FlowNavigation-v0", {}),
         ("cellenv/ShapeControl-v0", {}), ("cellenv/SelfPolarizingCell-v0", {}),
         ("cellenv/CellMigration-v0", {"action_period": 0.3})]


@pytest.mark.parametrize("env_id,kw", CASES)
def test_an_action_lasts_exactly_the_action_period(env_id, kw):
    env = gym.make(env_id, **kw)
    period = kw.get("action_period", 0.2)
    _, info = env.reset(seed=2)
    t0 = info["time"]
    env.action_space.seed(2)
    for k in range(1, 13):
        _, _, term, trunc, info = env.step(env.action_space.sample())
        assert not trunc, info.get("failure")
        assert info["time"] - t0 == pytest.approx(k * period, rel=1e-12, abs=1e-12)
        if term:
            break
    u = env.unwrapped
    assert u.scene.dt is None or u.scene.dt <= u.dt_stability * 0.8 + 1e-12 or u.scene.stepper != "explicit"
    env.close()


def test_the_step_is_the_period_split_evenly_never_above_the_given_dt():
    env = CellMigrationEnv(dt=0.03)
    assert env.substeps == 7 and env.scene.dt == pytest.approx(0.2 / 7) and env.scene.dt <= 0.03
    env = CellMigrationEnv(dt=0.03, substeps=5)          # substeps given: the action lasts 5 dt
    assert env.substeps == 5 and env.scene.dt == 0.03


def test_draft_preset_defaults():
    env = CellMigrationEnv(preset="draft")
    s = env.scene
    assert s.level == 2 and not s.has_viscosity and s.stepper == "explicit"
    assert env.substeps == 2 and s.dt == pytest.approx(0.1) and s.dt < 0.8 * env.dt_stability
    obs, _ = env.reset(seed=0)
    assert env.sim.mesh.n_vertices == 162 and obs["shape"].shape == (162,)


@pytest.mark.parametrize("codec,opts", [("polarity", None), ("harmonics", {"degree": 2}), ("patches", None)])
def test_draft_preset_is_stable_under_random_actions(codec, opts):
    env = CellMigrationEnv(preset="draft", codec=codec, codec_options=opts, target_distance=1e3)
    env.reset(seed=1)
    rng = np.random.default_rng(0)
    for i in range(2000):                          # 4000 solver steps, 400 τ, a new pattern every action
        *_, trunc, info = env.step(rng.uniform(-1, 1, env.action_space.shape))
        assert not trunc, info.get("failure")
    assert env.diagnostics()["min_angle_deg"] > 40


def test_draft_preset_migrates_near_the_closed_form_speed():
    """Coarser mesh, larger spatial error, same physics: within 5 % of 2ΔΓR/(ξR²)."""
    env = CellMigrationEnv(preset="draft", initial_perturbation=0.0, target_distance=1e3)
    s = env.scene
    env.reset(seed=0)
    up = np.array([0.0, 0.0, 1.0], np.float32)
    for _ in range(25):
        *_, mid = env.step(up)
    for _ in range(50):
        *_, info = env.step(up)
    v = (info["centroid"][2] - mid["centroid"][2]) / (info["time"] - mid["time"])
    assert v == pytest.approx(2 * 0.5 * s.radius / (s.xi * s.radius ** 2), rel=0.05)
