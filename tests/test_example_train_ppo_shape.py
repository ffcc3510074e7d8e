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
