"""examples/train_ppo_shape.py: PPO on ShapeControl-v0 runs end to end at a tiny budget."""
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "examples" / "train_ppo_shape.py"


@pytest.fixture(scope="module")
def tp():
    spec = importlib.util.spec_from_file_location("train_ppo_shape", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["train_ppo_shape"] = mod
    spec.loader.exec_module(mod)
    yield mod
    sys.modules.pop("train_ppo_shape", None)


def test_policy_observation_rescales_the_flat_observation(tp):
    env = tp.make_env()
    base = env.unwrapped
    obs, info = env.reset(seed=2)
    obs, _, _, _, info = env.step(np.zeros(15, dtype=np.float32))
    R = base.radius
    q, qt = base._q, base.target_shape
    assert obs.shape == env.observation_space.shape == (3 + 162 + 5 + 3 + 5 + 5,)
    np.testing.assert_allclose(obs[:3], info["centroid"] / R, atol=1e-6)
    np.testing.assert_allclose(obs[-18:-13], q, atol=1e-6)
    np.testing.assert_allclose(obs[-13:-10], -info["centroid"] / R, atol=1e-6)
    np.testing.assert_allclose(obs[-10:-5], qt, atol=1e-6)
    np.testing.assert_allclose(obs[-5:], (qt - q) / 0.1, atol=1e-5)
    env.close()


def test_train_ppo_shape_smoke(tp, tmp_path):
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "ppo"
    assert tp.main(["--timesteps", "256", "--n-envs", "1", "--eval-seeds", "1", "--out", str(out)]) == 0
    report = json.loads((out / "evaluation.json").read_text())
    assert report["eval_seeds"] == [10_000]
    for name in ("ppo", "random", "p", "pi"):
        r = report[name]
        assert r["n"] == 1 and all(1 <= e["steps"] <= 400 for e in r["episodes"])
    assert report["pi"]["success_rate"] == 1.0
    assert (out / "learning_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "policy.zip").is_file()


def test_zero_residual_is_the_pi_controller_step_for_step(tp):
    """ResidualOnPI with a zero policy reproduces ShapeController on the dict env: same rewards, same end."""
    from cellenv.envs.shape_baseline import ShapeController
    res_env = tp.make_residual_env(max_episode_steps=40)
    dict_env = tp.gym.make(tp.ENV_ID, max_episode_steps=40)
    pi = ShapeController()
    pi.reset()
    res_env.reset(seed=10003)
    d, _ = dict_env.reset(seed=10003)
    for _ in range(40):
        _, r1, t1, u1, i1 = res_env.step(np.zeros(15, dtype=np.float32))
        d, r2, t2, u2, i2 = dict_env.step(pi(d))
        assert r1 == r2 and (t1, u1) == (t2, u2)
        if t1 or u1:
            break
    np.testing.assert_array_equal(i1["centroid"], i2["centroid"])
    res_env.close()
    dict_env.close()


def test_residual_is_added_to_pi_and_clipped(tp):
    env = tp.ResidualOnPI(tp.gym.make(tp.ENV_ID, **tp.ENV_KWARGS))
    obs, _ = env.reset(seed=1)
    d = tp.spaces.unflatten(env.unwrapped.dict_observation_space, obs)
    from cellenv.envs.shape_baseline import ShapeController
    pi = ShapeController()
    a_pi = pi(d)
    a = np.linspace(-1, 1, 15)
    np.testing.assert_allclose(env.combine(d, a), np.clip(a_pi + tp.RESIDUAL_SCALE * a, -1, 1), atol=1e-7)
    with pytest.raises(ValueError, match="observation_mode"):
        tp.ResidualOnPI(tp.gym.make(tp.ENV_ID))
    env.close()


def test_train_ppo_shape_residual_smoke(tp, tmp_path):
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "ppo-residual"
    assert tp.main(["--residual", "--timesteps", "256", "--n-envs", "1", "--eval-seeds", "1", "--out", str(out)]) == 0
    report = json.loads((out / "evaluation.json").read_text())
    assert report["residual_on_pi"] is True
    assert report["ppo"]["n"] == 1 and report["pi"]["success_rate"] == 1.0


@pytest.mark.slow
def test_documented_budget_holds_most_targets(tp, tmp_path):
    """The default budget (300k timesteps, README "Task suite"): PPO holds the target shape on >= 60 % of
    the 20 held-out seeds (the run there: 15/20), far above random (0/20)."""
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "ppo"
    assert tp.main(["--out", str(out)]) == 0
    report = json.loads((out / "evaluation.json").read_text())
    assert report["training"]["timesteps"] >= tp.DEFAULT_TIMESTEPS
    assert report["ppo"]["success_rate"] >= 0.6
    assert report["ppo"]["success_rate"] > report["random"]["success_rate"] + 0.5
