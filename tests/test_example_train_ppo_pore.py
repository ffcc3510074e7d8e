"""examples/train_ppo_pore.py: the policy observation rescales the flat observation, the policy controller
reads dict observations, and (slow) a smoke run trains, saves and evaluates."""
import importlib.util
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import cellenv  # noqa: F401

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "train_ppo_pore.py"


@pytest.fixture(scope="module")
def tp():
    spec = importlib.util.spec_from_file_location("train_ppo_pore", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_policy_observation_rescales_the_flat_observation(tp):
    env = tp.make_env(preset="draft")
    raw = env.unwrapped
    obs, _ = env.reset(seed=3)
    flat = raw._observation()                 # the env's flat observation of the same state
    R = raw.radius
    k = 162
    assert obs.shape == (3 + k + 3 + k,) and env.observation_space.contains(obs)
    np.testing.assert_allclose(obs[:3], flat[:3] / R, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(obs[3:3 + k], flat[3:3 + k] - 1.0, atol=1e-6)
    np.testing.assert_allclose(obs[3 + k:6 + k], flat[3 + k:6 + k] / R, rtol=1e-6)
    np.testing.assert_array_equal(obs[6 + k:], flat[6 + k:])
    assert np.all(obs[6 + k:] >= 0) and np.all(obs[6 + k:] <= 2)
    env.close()
    with pytest.raises(ValueError, match="flat"):
        tp.PorePolicyObservation(gym.make("cellenv/PoreCrossing-v0", preset="draft"))


@pytest.mark.slow
def test_train_ppo_pore_smoke(tp, tmp_path):
    out = tmp_path / "ppo"
    assert tp.main(["--timesteps", "256", "--n-envs", "1", "--eval-seeds", "1", "--out", str(out)]) == 0
    report = json.loads((out / "evaluation.json").read_text())
    assert report["training"]["timesteps"] >= 256
    assert {"ppo", "random", "aim", "laplace"} <= set(report)
    assert (out / "policy.zip").is_file() and (out / "learning_curve.png").is_file()


class _Still(gym.Env):
    """A stub whose centroid never moves and that touches the wall (wall_gap_min 0), or moves 1 l per step."""
    observation_space = gym.spaces.Box(-1, 1, (1,))
    action_space = gym.spaces.Box(-1, 1, (1,))

    def __init__(self, speed=0.0, gap=0.0):
        self.speed, self.gap, self.x = speed, gap, 0.0

    def reset(self, seed=None, options=None):
        self.x = 0.0
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.x += self.speed
        return np.zeros(1, np.float32), 0.0, False, False, {"centroid": np.array([self.x, 0, 0]),
                                                            "wall_gap_min": self.gap}


@pytest.mark.parametrize("speed, gap, cut", [(0.0, 0.0, True), (1.0, 0.0, False), (0.0, 0.5, False)])
def test_stall_truncation_uses_the_evaluation_rule(tp, speed, gap, cut):
    """Training episodes are cut exactly when the evaluation's stall rule fires: no advance over
    STALL_ACTIONS actions while touching the wall; a moving cell or one off the wall runs on."""
    from cellenv.envs.pore_baseline import STALL_ACTIONS
    env = tp.StallTruncation(_Still(speed, gap))
    env.reset()
    steps, truncated, info = 0, False, {}
    while not truncated and steps < 2 * STALL_ACTIONS:
        _, _, _, truncated, info = env.step(np.zeros(1, np.float32))
        steps += 1
    assert truncated is cut
    if cut:
        assert steps == STALL_ACTIONS + 1 and info["stalled"]
