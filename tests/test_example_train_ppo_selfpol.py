"""examples/train_ppo_selfpol.py: PPO on SelfPolarizingCell-v0 runs end to end at a tiny budget."""
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "examples" / "train_ppo_selfpol.py"


@pytest.fixture(scope="module")
def tp():
    spec = importlib.util.spec_from_file_location("train_ppo_selfpol", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["train_ppo_selfpol"] = mod
    spec.loader.exec_module(mod)
    yield mod
    sys.modules.pop("train_ppo_selfpol", None)


def test_policy_observation_rescales_the_flat_observation(tp):
    env = tp.make_env()
    base = env.unwrapped
    obs, info = env.reset(seed=3)
    for _ in range(3):
        obs, _, _, _, info = env.step(np.array([0.2, -0.4, 0.6], dtype=np.float32))
    R, k = base.radius, base.shape_descriptor.n_directions
    t = info["target"] - info["centroid"]
    np.testing.assert_allclose(obs[:3], info["centroid"] / R, rtol=1e-5, atol=1e-6)
    assert obs[3 + 2 * k] == pytest.approx(np.linalg.norm(t) / R, rel=1e-5)
    np.testing.assert_allclose(obs[-6:-3], t / np.linalg.norm(t), atol=1e-5)
    assert np.degrees(np.arccos(np.clip(obs[-3:] @ info["polarity"], -1, 1))) < 5   # p̂ read off c
    assert obs.shape == env.observation_space.shape == (3 + 2 * k + 4 + 3,)
    env.close()


def test_train_ppo_selfpol_smoke(tp, tmp_path):
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "ppo"
    assert tp.main(["--timesteps", "256", "--n-envs", "1", "--eval-seeds", "1", "--out", str(out)]) == 0
    report = json.loads((out / "evaluation.json").read_text())
    assert report["eval_seeds"] == [10_000]
    for name in ("ppo", "random", "aim", "steer"):
        r = report[name]
        assert r["n"] == 1 and r["success_rate"] == np.mean([e["success"] for e in r["episodes"]])
        assert all(1 <= e["steps"] <= 1500 for e in r["episodes"])
    assert report["training"]["timesteps"] >= 256
    assert (out / "learning_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "policy.zip").is_file()


def test_bad_flags_are_rejected(tp, tmp_path, capsys):
    for argv, needle in ((["--timesteps", "0"], "--timesteps"), (["--seed", "9999", "--n-envs", "2"], "--seed")):
        with pytest.raises(SystemExit):
            tp.main(argv + ["--out", str(tmp_path / "never")])
        assert needle in capsys.readouterr().err
    assert not (tmp_path / "never").exists()
