"""examples/train_ppo.py: PPO on CellMigration-v0 runs end to end and (slow) learns to reach the target."""
import importlib.util
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "examples" / "train_ppo.py"


@pytest.fixture(scope="module")
def tp():
    """The example script as a module (its functions, without running main)."""
    spec = importlib.util.spec_from_file_location("train_ppo", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["train_ppo"] = mod
    spec.loader.exec_module(mod)
    yield mod
    sys.modules.pop("train_ppo", None)


def _need_sb3():
    pytest.importorskip("stable_baselines3", reason="stable-baselines3 is not installed (pip install -e '.[rl]')")


def _check_outputs(out: Path, tp, n_seeds: int) -> dict:
    from stable_baselines3 import PPO

    report = json.loads((out / "evaluation.json").read_text())
    for name in ("ppo", "random", "scripted"):
        r = report[name]
        assert 0.0 <= r["success_rate"] <= 1.0
        assert len(r["episodes"]) == n_seeds
        assert [e["seed"] for e in r["episodes"]] == report["eval_seeds"]
        # the success rate is the fraction of episodes that terminated at the target
        assert r["success_rate"] == pytest.approx(np.mean([e["success"] for e in r["episodes"]]))
        for e in r["episodes"]:
            assert (e["final_distance"] < 1.0) == e["success"]     # target_radius = 1 l
            assert 1 <= e["steps"] <= 400
        if r["success_rate"] > 0:
            assert 0 < r["mean_time_to_target"] <= 400 * 0.2 + 1e-6
        else:
            assert r["mean_time_to_target"] is None
    assert min(report["eval_seeds"]) >= 10_000           # disjoint from the training seeds 0, 1
    assert report["training"]["timesteps"] >= 1

    curve = json.loads((out / "learning_curve.json").read_text())
    assert all(c["length"] <= 400 for c in curve)
    png = (out / "learning_curve.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 1000

    model = PPO.load(out / "policy.zip", device="cpu")
    env = tp.make_env()
    try:
        obs, _ = env.reset(seed=123)
        assert model.observation_space.shape == obs.shape
        action = tp.PolicyController(model)(obs)
        assert action.shape == (3,) and np.isfinite(action).all()
        obs, reward, terminated, truncated, info = env.step(action)
        assert math.isfinite(reward)
    finally:
        env.close()
    return report


def test_train_ppo_smoke(tp, tmp_path):
    """A tiny budget: trains, saves policy + PNG + JSON, evaluates PPO/random/scripted on 3 seeds."""
    _need_sb3()
    out = tmp_path / "ppo"
    rc = tp.main(["--timesteps", "2048", "--n-envs", "2", "--eval-seeds", "3", "--out", str(out),
                  "--progress-every", "5"])
    assert rc == 0
    report = _check_outputs(out, tp, n_seeds=3)
    assert report["eval_seeds"] == [10_000, 10_001, 10_002]
    assert report["scripted"]["success_rate"] == 1.0      # the scripted baseline reaches every target


def test_policy_observation_is_the_flat_observation_in_radius_units_and_polar_target(tp):
    """[centroid/R, shape − 1, |t|/R, t̂] from the env's own info, at reset and after steps."""
    from cellenv.envs.baseline import PolarityController

    env = tp.make_env()
    raw = env.unwrapped
    try:
        obs, info = env.reset(seed=5)
        R = raw.radius
        k = raw.shape_descriptor.n_directions
        assert obs.shape == env.observation_space.shape == (3 + k + 4,)
        for step in range(3):
            t = info["target"] - info["centroid"]
            np.testing.assert_allclose(obs[:3], info["centroid"] / R, rtol=1e-5, atol=1e-6)
            assert obs[-4] == pytest.approx(np.linalg.norm(t) / R, rel=1e-5)
            np.testing.assert_allclose(obs[-3:], t / np.linalg.norm(t), rtol=1e-5, atol=1e-6)
            # shape entries: distance to the surface / R − 1, a few percent for the perturbed sphere
            assert 0 < np.abs(obs[3:-4]).max() < 0.2
            # the scripted controller reads the last 3 entries: same action as on the raw flat observation
            flat = np.concatenate([info["centroid"], obs[3:-4] + 1.0, t]).astype(np.float32)
            np.testing.assert_allclose(PolarityController()(obs), PolarityController()(flat), atol=1e-5)
            obs, _, _, _, info = env.step(PolarityController()(obs))
        # targets are drawn 8..12 l from the initial centroid
        d0 = np.linalg.norm(info["target"] - raw.start)
        assert 8.0 - 1e-9 <= d0 <= 12.0 + 1e-9
    finally:
        env.close()


def test_policy_observation_rejects_dict_observations(tp):
    import gymnasium as gym

    env = gym.make("cellenv/CellMigration-v0", observation_mode="dict")
    with pytest.raises(ValueError, match="observation_mode"):
        tp.PolicyObservation(env)
    env.close()


def test_parse_seeds(tp):
    assert tp.parse_seeds("3") == [10_000, 10_001, 10_002]
    assert tp.parse_seeds("20:23") == [20, 21, 22]
    assert tp.parse_seeds("7, 9") == [7, 9]
    for bad in ("0", "5:5", "x", "-1,2", ""):
        with pytest.raises(ValueError, match="--eval-seeds"):
            tp.parse_seeds(bad)


def test_main_rejects_bad_flags(tp, tmp_path, capsys):
    for argv, needle in ((["--eval-seeds", "0:5"], "overlap the training seeds"),
                         (["--timesteps", "0"], "--timesteps"),
                         (["--n-envs", "0"], "--n-envs"),
                         (["--seed", "-1"], "--seed"),
                         (["--progress-every", "0"], "--progress-every"),
                         (["--eval-seeds", "abc"], "--eval-seeds")):
        with pytest.raises(SystemExit) as exc:
            tp.main(argv + ["--out", str(tmp_path / "never")])
        assert exc.value.code == 2
        assert needle in capsys.readouterr().err
    assert not (tmp_path / "never").exists()


@pytest.mark.slow
def test_train_ppo_documented_budget_reaches_the_target(tp, tmp_path):
    """The documented budget: PPO reaches the target on >= 80 % of 20 held-out seeds, far above random."""
    _need_sb3()
    out = tmp_path / "ppo"
    assert tp.main(["--out", str(out), "--progress-every", "60"]) == 0
    report = _check_outputs(out, tp, n_seeds=20)
    assert report["training"]["timesteps"] >= tp.DEFAULT_TIMESTEPS
    ppo, rnd = report["ppo"]["success_rate"], report["random"]["success_rate"]
    assert ppo >= 0.8
    assert ppo > rnd + 0.5


def test_train_with_subprocess_workers(tp):
    """--vec subproc: forked SubprocVecEnv workers step the env and report their episodes."""
    _need_sb3()
    model, episodes, stats = tp.train(timesteps=256, n_envs=2, seed=3, vec="subproc", stream=None)
    assert stats["vec"] == "SubprocVecEnv"
    assert stats["timesteps"] >= 256
    env = tp.make_env()
    assert model.observation_space.shape == env.observation_space.shape
    env.close()
    assert all(1 <= e["length"] <= 400 and e["timesteps"] <= stats["timesteps"] for e in episodes)
