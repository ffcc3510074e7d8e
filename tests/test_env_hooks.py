"""The task variants run on CellMigrationEnv's step/reset through hooks; the reward is the sum of
``info["reward_terms"]``; ShapeControl's axis and huge Python ints get the env's own errors."""
from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import cellenv  # noqa: F401  (registers the envs)
from cellenv.envs.actions import InvalidActionError
from cellenv.envs.cell_migration import CellMigrationEnv
from cellenv.envs.flow_navigation import FlowNavigationEnv
from cellenv.envs.self_polarizing import SelfPolarizingCellEnv
from cellenv.envs.shape_control import ShapeControlEnv

ENV_IDS = ("cellenv/CellMigration-v0", "cellenv/FlowNavigation-v0", "cellenv/ShapeControl-v0",
           "cellenv/SelfPolarizingCell-v0")


@pytest.mark.parametrize("cls", [FlowNavigationEnv, ShapeControlEnv, SelfPolarizingCellEnv])
def test_task_variants_override_hooks_not_step(cls):
    assert "step" not in cls.__dict__
    # reset is only re-declared for its docstring: it must be CellMigrationEnv.reset's body
    if "reset" in cls.__dict__:
        assert set(cls.__dict__["reset"].__code__.co_names) <= {"super", "reset"}
    assert any(h in cls.__dict__ for h in ("_reward", "_terminal_bonus"))
    for hook in ("_apply_action", "_action_effort", "_terminal_bonus", "_task_info", "_reset_options",
                 "_new_simulation", "_start_task", "_after_step", "_is_terminated", "_reward", "_observation"):
        assert hook in CellMigrationEnv.__dict__


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_reward_is_the_sum_of_its_terms(env_id):
    """As Gymnasium's MuJoCo tests do: info['reward_terms'] adds up to the reward, on every step."""
    env = gym.make(env_id, action_cost=0.3)
    env.reset(seed=4)
    env.action_space.seed(4)
    keys = None
    for _ in range(12):
        _, r, term, trunc, info = env.step(env.action_space.sample())
        terms = info["reward_terms"]
        assert terms and all(isinstance(v, float) and math.isfinite(v) for v in terms.values())
        assert keys is None or list(terms) == keys          # the same names every step
        keys = list(terms)
        assert r == pytest.approx(sum(terms.values()), rel=0, abs=1e-15)
        if term or trunc:
            break
    env.close()


def test_reward_terms_include_the_success_bonus_on_reaching_the_target():
    env = gym.make("cellenv/FlowNavigation-v0")
    env.reset(seed=0, options={"target": [1.2, 0.0, 0.0], "flow": [0.0, 0.0, 0.0]})
    a = np.array([1.0, 0.0, 0.0], np.float32)
    for _ in range(60):
        _, r, term, trunc, info = env.step(a)
        if term:
            break
    assert term
    assert info["reward_terms"]["success_bonus"] == 1.0
    assert r == pytest.approx(sum(info["reward_terms"].values()), abs=1e-15)
    env.close()


@pytest.mark.parametrize("axis", [[1e300, 0, 0], [1e-300, 0, 0], [10 ** 400, 0, 0], [0, 0, 0],
                                  [float("nan"), 0, 0], [1, 2], ["1", 0, 0], [True, 0, 0]])
def test_shape_axis_out_of_range_is_a_clear_error(axis):
    env = gym.make("cellenv/ShapeControl-v0")
    with pytest.raises(ValueError, match=r"options\['axis'\] = .* is invalid.*allowed is a \(3,\) vector"):
        env.reset(seed=0, options={"axis": axis})
    env.close()


def test_shape_axis_large_but_in_range_is_its_direction():
    env = gym.make("cellenv/ShapeControl-v0")
    obs, _ = env.reset(seed=0, options={"axis": [1e90, 0, 0], "amplitude": 0.1})
    np.testing.assert_array_equal(env.unwrapped.target_axis, [1.0, 0.0, 0.0])
    assert all(np.isfinite(v).all() for v in obs.values())
    env.close()


@pytest.mark.parametrize("env_id", ["cellenv/CellMigration-v0", "cellenv/ShapeControl-v0"])
def test_huge_python_int_action_is_the_envs_error(env_id):
    env = gym.make(env_id)
    env.reset(seed=0)
    a = [10 ** 400] + [0] * (env.action_space.shape[0] - 1)
    with pytest.raises(InvalidActionError, match=r"too large for float64"):
        env.step(a)
    env.step(np.zeros(env.action_space.shape, np.float32))        # the env is still usable
    env.close()


def test_the_env_centroid_and_effort_are_those_of_the_returned_state():
    """The env takes the volume centroid from the solver's last geometry pass and the effort from one
    numba pass: both equal the direct evaluation on the state it returns (to round-off)."""
    import gymnasium as gym

    from cellenv.envs.observations import volume_centroid

    env = gym.make("cellenv/CellMigration-v0", preset="draft", info_arrays=True)
    u = env.unwrapped
    _, info = env.reset(seed=2)
    rng = np.random.default_rng(0)
    for _ in range(5):
        _, _, _, _, info = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
        np.testing.assert_allclose(info["centroid"], volume_centroid(info["vertices"], info["faces"]),
                                   rtol=0, atol=1e-12)
        rel = (info["tension"] - u.codec.gamma0) / u.codec.max_delta
        effort = -info["reward_terms"]["action_cost"] / (u.action_cost * 0.2)
        np.testing.assert_allclose(effort, np.mean(rel * rel), rtol=1e-9)
    env.close()
