"""examples/train_ppo_flow.py: PPO on FlowNavigation-v0 runs end to end at a tiny budget."""
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "examples" / "train_ppo_flow.py"


@pytest.fixture(scope="module")
def tp():
    spec = importlib.util.spec_from_file_location("train_ppo_flow", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["train_ppo_flow"] = mod
    spec.loader.exec_module(mod)
    yield mod
    sys.modules.pop("train_ppo_flow", None)


def test_policy_observation_rescales_the_flat_observation(tp):
    env = tp.make_env()
    base = env.unwrapped
    obs, info = env.reset(seed=3)
    for _ in range(3):
        obs, _, _, _, info = env.step(np.array([0.2, -0.4, 0.6], dtype=np.float32))
    R, vmax = base.radius, base.top_speed
    t = info["target"] - info["centroid"]
    np.testing.assert_allclose(obs[:3], info["centroid"] / R, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(obs[3:6], [0.2, -0.4, 0.6], atol=1e-6)
    assert obs[-7] == pytest.approx(np.linalg.norm(t) / R, rel=1e-5)
    np.testing.assert_allclose(obs[-6:-3], t / np.linalg.norm(t), atol=1e-5)
    # velocity/v_max ≈ last action + drift/v_max (the flow the policy must infer)
    np.testing.assert_allclose(obs[-3:], obs[3:6] + info["flow_drift"] / vmax, atol=0.1)
    assert obs.shape == env.observation_space.shape == (3 + 3 + 162 + 4 + 3,)
    env.close()


def test_train_ppo_flow_smoke(tp, tmp_path):
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "ppo"
    assert tp.main(["--timesteps", "256", "--n-envs", "1", "--eval-seeds", "1", "--out", str(out)]) == 0
    report = json.loads((out / "evaluation.json").read_text())
    assert report["eval_seeds"] == [10_000]
    for name in ("ppo", "random", "aim", "compensating"):
        r = report[name]
        assert r["n"] == 1 and r["success_rate"] == np.mean([e["success"] for e in r["episodes"]])
        assert all(1 <= e["steps"] <= 1000 for e in r["episodes"])
    assert report["compensating"]["success_rate"] == 1.0
    assert report["training"]["timesteps"] >= 256
    assert (out / "learning_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "policy.zip").is_file()


def test_bad_flags_are_rejected(tp, tmp_path, capsys):
    for argv, needle in ((["--timesteps", "0"], "--timesteps"), (["--seed", "9999", "--n-envs", "2"], "--seed")):
        with pytest.raises(SystemExit):
            tp.main(argv + ["--out", str(tmp_path / "never")])
        assert needle in capsys.readouterr().err
    assert not (tmp_path / "never").exists()


@pytest.mark.slow
def test_documented_budget_reaches_every_target(tp, tmp_path):
    """The default budget (500k timesteps, README "Task suite"): PPO reaches the target on >= 90 % of
    the 20 held-out seeds despite the unobserved drift, far above random."""
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "ppo"
    assert tp.main(["--out", str(out)]) == 0
    report = json.loads((out / "evaluation.json").read_text())
    assert report["training"]["timesteps"] >= tp.DEFAULT_TIMESTEPS
    assert report["ppo"]["success_rate"] >= 0.9
    assert report["ppo"]["success_rate"] > report["random"]["success_rate"] + 0.5


def test_learning_curve_puts_return_and_success_on_their_own_labelled_axes(tp):
    episodes = [{"timesteps": 100 * i, "return": -1.0 + 0.01 * i, "success": i % 3 == 0} for i in range(1, 61)]
    fig = tp.learning_curve_figure(episodes, "PPO on X")
    ax_r, ax_s = fig.axes
    assert ax_r.get_ylabel() == "episode return" and ax_s.get_ylabel() == "success rate"
    assert ax_s.get_xlabel().startswith("timesteps") and ax_r.get_title() == "PPO on X"
    (returns,) = ax_r.get_lines()
    (success,) = ax_s.get_lines()
    assert np.allclose(returns.get_ydata(), [e["return"] for e in episodes])
    k = len(episodes) // 20                                   # the trailing mean over full windows
    expect = np.convolve([float(e["success"]) for e in episodes], np.ones(k) / k, mode="valid")
    assert np.allclose(success.get_ydata(), expect) and 0.0 <= success.get_ydata().min() <= 1.0
    import matplotlib.pyplot as plt
    plt.close(fig)
