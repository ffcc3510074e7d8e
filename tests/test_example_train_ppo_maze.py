"""examples/train_ppo_maze.py: the policy's action and observation wrappers, and (slow) PPO end to end."""
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "examples" / "train_ppo_maze.py"


@pytest.fixture(scope="module")
def tp():
    spec = importlib.util.spec_from_file_location("train_ppo_maze", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["train_ppo_maze"] = mod
    spec.loader.exec_module(mod)
    yield mod
    sys.modules.pop("train_ppo_maze", None)


def test_policy_wrappers_rescale_stack_and_keep_the_cell_in_the_plane(tp):
    env = tp.make_env(frames=3, frame="world", grid_spacing=2.0)
    base = env.unwrapped
    obs, info = env.reset(seed=3)
    w = 5 + base.n_rays
    assert obs.shape == env.observation_space.shape == (3 * w,)
    np.testing.assert_array_equal(obs[:w], obs[w:2 * w])            # the first observation fills the stack
    first = obs[-w:].copy()
    obs, _, _, _, info = env.step(np.array([0.6, -0.8], dtype=np.float32))
    np.testing.assert_array_equal(obs[w:2 * w], first)               # shifted by one frame
    t = info["target"] - info["centroid"]
    d = np.hypot(t[0], t[1])
    assert obs[-w] == pytest.approx(d / base.pitch, rel=1e-5)
    np.testing.assert_allclose(obs[-w + 1:-w + 3], t[:2] / d, atol=1e-5)
    assert (obs[-base.n_rays:] >= 0).all() and (obs[-base.n_rays:] <= 1).all()
    np.testing.assert_array_equal(env.env.action(np.array([0.6, -0.8])), np.float32([0.6, -0.8, 0.0]))   # p_z = 0
    assert env.action_space.shape == (2,)
    env.close()


def test_target_frame_rotates_observation_and_action_by_the_target_direction(tp):
    env = tp.make_env(frames=2, frame="target", grid_spacing=2.0)
    base = env.unwrapped
    obs, info = env.reset(seed=5)
    w, K = 5 + base.n_rays, base.n_rays
    for action in ([1.0, 0.0], [0.3, -0.9], [-2.0, 0.5]):
        t = base.target[:2] - base._centroid[:2]
        that = t / np.hypot(t[0], t[1])
        sent = env.action(np.array(action))                         # what the planar wrapper receives
        a = np.clip(action, -1, 1)
        np.testing.assert_allclose(sent, a[0] * that + a[1] * np.array([-that[1], that[0]]), atol=1e-6)
        obs, _, _, _, info = env.step(np.array(action, dtype=np.float32))
        t = base.target[:2] - base._centroid[:2]
        d = np.hypot(t[0], t[1])
        that = t / d
        new = obs[-w:]
        assert new[0] == pytest.approx(d / base.pitch, rel=1e-5)
        v = base._velocity[:2]
        np.testing.assert_allclose(new[1:3], [v @ that / base.top_speed,
                                              (-that[1] * v[0] + that[0] * v[1]) / base.top_speed], atol=1e-5)
        np.testing.assert_allclose(new[3:5], a, atol=1e-6)          # the previous action, in its frame
        # ray j of the policy looks along φ + 2πj/K: a periodic linear interpolation of the env's rays
        gaps = base.wall_gaps()
        phi = np.arctan2(that[1], that[0])
        angles = 2 * np.pi * np.arange(K) / K
        want = np.interp((phi + angles) % (2 * np.pi), np.append(angles, 2 * np.pi), np.append(gaps, gaps[0]))
        np.testing.assert_allclose(new[5:], want / base.ray_range, atol=1e-5)
    with pytest.raises(ValueError, match="frame = 'polar' is invalid"):
        tp.make_env(frame="polar")
    env.close()


def test_bad_frames_are_rejected(tp, tmp_path, capsys):
    with pytest.raises(SystemExit):
        tp.main(["--frames", "0", "--timesteps", "8", "--out", str(tmp_path / "x")])
    assert "--frames" in capsys.readouterr().err and not (tmp_path / "x").exists()


@pytest.mark.parametrize("flag, value", [("--train-path-length", "0:3"), ("--train-path-length", "4:2"),
                                         ("--train-path-length", "a"), ("--ppo", "gamma"), ("--ppo", "beta=1"),
                                         ("--ppo", "gamma=x"), ("--max-train-minutes", "-1"),
                                         ("--max-train-minutes", "nan"), ("--frame", "polar")])
def test_bad_training_options_are_rejected(tp, tmp_path, capsys, flag, value):
    with pytest.raises(SystemExit):
        tp.main([flag, value, "--timesteps", "8", "--out", str(tmp_path / "x")])
    assert flag in capsys.readouterr().err and not (tmp_path / "x").exists()


def test_ppo_overrides_keep_the_types(tp):
    assert tp._ppo_arg("n_steps=64") == ("n_steps", 64) and isinstance(tp._ppo_arg("n_steps=64")[1], int)
    assert tp._ppo_arg("gamma=0.99") == ("gamma", 0.99)
    assert tp._path_length_arg("2") == (2, 2) and tp._path_length_arg("1:5") == (1, 5)


@pytest.mark.slow
def test_train_ppo_maze_smoke(tp, tmp_path):
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "ppo"
    assert tp.main(["--timesteps", "256", "--n-envs", "1", "--eval-seeds", "1", "--out", str(out)]) == 0
    report = json.loads((out / "evaluation.json").read_text())
    assert report["eval_seeds"] == [10_000]
    for name in ("ppo", "random", "aim", "bug"):
        r = report[name]
        assert r["n"] == 1 and all(1 <= e["steps"] <= 1500 for e in r["episodes"])
    assert report["bug"]["success_rate"] == 1.0
    assert (out / "learning_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "policy.zip").is_file()


@pytest.mark.slow
def test_the_aim_start_acts_like_the_aim_controller(tp):
    sb3 = pytest.importorskip("stable_baselines3")
    from cellenv.envs.maze_baseline import MazeAimController
    env = tp.make_env(frames=2, frame="target", grid_spacing=2.0)
    model = sb3.PPO("MlpPolicy", env, seed=0, device="cpu", n_steps=64, batch_size=64)
    tp.start_at_aim(model)
    obs, _ = env.reset(seed=7)
    aim = MazeAimController()
    for _ in range(3):
        t = env.unwrapped.target - env.unwrapped._centroid
        want = aim({"target": t})[:2]
        action, _ = model.predict(obs, deterministic=True)
        np.testing.assert_allclose(env.action(action), want, atol=0.05)    # SB3's head: weights ~0.01
        obs, *_ = env.step(action)
    env.close()
