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


def test_world_frame_observation_rescales_the_flat_observation(tp):
    env = tp.SelfPolPolicyObservation(tp.gym.make(tp.ENV_ID, **tp.ENV_KWARGS))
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


def test_polarity_frame_geometry_and_action_map(tp):
    env = tp.make_env()
    obs, info = env.reset(seed=3)
    assert obs.shape == env.observation_space.shape == (6,) and env.action_space.shape == (2,)
    assert obs[3] == pytest.approx(1.0) and obs[4] == obs[5] == 0.0          # P/P₀ = 1, no action yet
    a = np.array([0.3, -0.5], dtype=np.float32)
    wrapper = env
    e1, e2 = wrapper._frame
    world = wrapper.world_action(a)
    np.testing.assert_allclose(world, 0.3 * e1 - 0.5 * e2, atol=1e-6)
    obs, _, _, _, info = env.step(a)
    t = info["target"] - info["centroid"]
    e1, e2 = wrapper._frame
    assert abs(e1 @ e2) < 1e-12 and np.linalg.norm(e1) == pytest.approx(1) and np.linalg.norm(e2) == pytest.approx(1)
    assert obs[0] == pytest.approx(np.linalg.norm(t) / env.unwrapped.radius, rel=1e-5)
    # t̂ lies in the (e₁, e₂) plane on the side of +e₂: cos θ, sin θ ≥ 0 describe it whole
    that = t / np.linalg.norm(t)
    np.testing.assert_allclose(obs[1] * e1 + obs[2] * e2, that, atol=1e-5)
    assert obs[2] >= 0 and obs[1] ** 2 + obs[2] ** 2 == pytest.approx(1, rel=1e-5)
    assert np.degrees(np.arccos(np.clip(e1 @ info["polarity"], -1, 1))) < 5      # e₁ = the cell's polarity
    np.testing.assert_allclose(obs[4:], a, atol=1e-7)
    env.close()


def test_polarity_frame_steering_equals_the_scripted_steer_controller(tp):
    """The frame rule a = (cos φ, sin φ), φ = min(θ, 90°) is SteerController: the same episode, step for step."""
    from cellenv.envs.selfpol_baseline import SteerController
    frame_env, dict_env = tp.make_env(max_episode_steps=60), tp.gym.make(tp.ENV_ID, preset="fast", codec="polarity",
                                                                         max_episode_steps=60)
    steer = SteerController(dict_env.unwrapped.shape_descriptor.directions)
    o, _ = frame_env.reset(seed=10001)
    d, _ = dict_env.reset(seed=10001)
    for _ in range(60):
        th = np.arctan2(o[2], o[1])
        phi = th if np.degrees(th) < 10 else min(th, np.pi / 2)
        o, r1, _, _, i1 = frame_env.step(np.array([np.cos(phi), np.sin(phi)]))
        d, r2, _, _, i2 = dict_env.step(steer(d))
        assert r1 == pytest.approx(r2, rel=1e-6, abs=1e-9)
    np.testing.assert_allclose(i1["centroid"], i2["centroid"], rtol=1e-6, atol=1e-9)
    frame_env.close()
    dict_env.close()


def test_polarity_frame_rejects_other_set_ups(tp):
    with pytest.raises(ValueError, match="codec"):
        tp.PolarityFrame(tp.gym.make(tp.ENV_ID, preset="fast", codec="harmonics", observation_mode="flat"))
    with pytest.raises(ValueError, match="partial"):
        tp.PolarityFrame(tp.gym.make(tp.ENV_ID, preset="fast", codec="polarity", observation_mode="flat",
                                     partial=True))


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


@pytest.mark.slow
def test_documented_budget_beats_the_scripts(tp, tmp_path):
    """The default budget (400k timesteps in the polarity frame, README "Task suite"): PPO reaches more
    of the 20 held-out targets than either scripted controller (the run there: 20/20 against 13/20)."""
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "ppo"
    assert tp.main(["--out", str(out)]) == 0
    report = json.loads((out / "evaluation.json").read_text())
    assert report["training"]["timesteps"] >= tp.DEFAULT_TIMESTEPS
    best_script = max(report["aim"]["n_success"], report["steer"]["n_success"])
    assert report["ppo"]["n_success"] >= best_script + 3
