"""RecordTrajectory: one file per episode (per sub-env under vector envs), actions and rewards
stored, and ``--verify`` re-simulation of env recordings; with a stand-in env and the real one."""
import gymnasium as gym
import numpy as np
import pytest

import solver
from cellenv.recording import RecordTrajectory, load_trajectory
from cellenv.cli.replay import verify


class StandIn(gym.Env):
    """A tiny env following the info contract of cellenv/CellMigration-v0."""

    def __init__(self, level=2, substeps=2, fail_at=None):
        self.scene = solver.preset("migration", level=level, gamma1=0.0)
        self.substeps, self.fail_at = substeps, fail_at
        self.action_space = gym.spaces.Box(-1, 1, (3,), np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (3,), np.float64)

    def _info(self):
        s = self.sim
        return {"vertices": np.array(s.vertices), "faces": s.faces.copy(), "tension": s.tension_values,
                "velocities": s.velocities, "time": s.time, "sim_step": s.step_count,
                "centroid": np.asarray(s.vertices).mean(axis=0), "diagnostics": {"energy": s.energies.total}}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        rng = self.np_random
        m = solver.icosphere(self.scene.level, self.scene.radius)
        x = m.vertices * (1 + 0.01 * rng.standard_normal((len(m.vertices), 1)))
        self.sim = solver.Simulation(self.scene, mesh=(x, m.faces))
        self.t = 0
        info = self._info()
        return info["centroid"], info

    def step(self, action):
        a = np.clip(np.asarray(action, dtype=float), -1, 1)
        n = np.linalg.norm(a)
        self.sim.set_tension(solver.PolarizedTension(1.0, 0.4 * min(n, 1.0), a / n if n else (1.0, 0.0, 0.0)))
        before = np.asarray(self.sim.vertices).mean(axis=0)
        self.sim.step(self.substeps)
        self.t += 1
        info = self._info()
        if self.fail_at is not None and self.t >= self.fail_at:
            info["failure"] = {"reason": "test", "step": self.sim.step_count}
            return info["centroid"], 0.0, False, True, info
        return info["centroid"], float(info["centroid"][0] - before[0]), False, False, info


gym.register("cellenv-test/StandIn-v0", entry_point=StandIn, max_episode_steps=6)


def test_one_file_per_episode_with_actions_and_rewards(tmp_path):
    env = RecordTrajectory(gym.make("cellenv-test/StandIn-v0"), tmp_path, instance="a")
    rewards, actions = [], []
    for ep in range(2):
        env.reset(seed=ep)
        done, r_ep, a_ep = False, [], []
        while not done:
            a = env.action_space.sample()
            _, r, term, trunc, _ = env.step(a)
            done = term or trunc
            r_ep.append(r)
            a_ep.append(a)
        rewards.append(r_ep)
        actions.append(a_ep)
    env.close()
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["cellenv-a-ep00000.mcap", "cellenv-a-ep00000.rrd", "cellenv-a-ep00001.mcap",
                     "cellenv-a-ep00001.rrd"]
    for ep in range(2):
        tr = load_trajectory(tmp_path / f"cellenv-a-ep{ep:05d}.mcap")
        assert len(tr) == 7 and np.isnan(tr.reward[0]) and tr.action[0] is None
        assert np.array_equal(tr.reward[1:], rewards[ep])
        assert np.array_equal(np.array(tr.action[1:]), np.array(actions[ep], dtype=np.float64))
        assert tr.metadata["source"]["env_id"] == "cellenv-test/StandIn-v0" and tr.metadata["source"]["seed"] == ep
        assert tr.summary["ended"] == "truncated"
        assert len(load_trajectory(tmp_path / f"cellenv-a-ep{ep:05d}.rrd")) == 7


def test_verify_re_simulates_an_env_recording(tmp_path):
    env = RecordTrajectory(gym.make("cellenv-test/StandIn-v0"), tmp_path, instance="v", formats=("mcap",))
    env.reset(seed=3)
    for _ in range(6):
        env.step(env.action_space.sample())
    env.close()
    res = verify(tmp_path / "cellenv-v-ep00000.mcap", env_ids={"cellenv-test/StandIn-v0"})   # trusted here
    assert res["ok"] and res["frames_compared"] == 7 and res["max_deviation"] <= 1e-12


def test_failure_is_stored(tmp_path):
    env = RecordTrajectory(StandIn(fail_at=2), tmp_path, instance="f", formats=("mcap",))
    env.reset(seed=0)
    env.step(np.ones(3, np.float32))
    *_, trunc, info = env.step(np.ones(3, np.float32))
    assert trunc and info["failure"]
    env.close()
    tr = load_trajectory(tmp_path / "cellenv-f-ep00000.mcap")
    assert tr.failure == {"reason": "test", "step": 4} and len(tr) == 3


def test_vector_env_sub_envs_write_separate_files(tmp_path):
    envs = gym.vector.SyncVectorEnv([lambda: RecordTrajectory(StandIn(), tmp_path, formats=("mcap",))
                                     for _ in range(2)])
    envs.reset(seed=[1, 2])
    for _ in range(3):
        envs.step(envs.action_space.sample())
    envs.close()
    files = sorted(tmp_path.glob("*.mcap"))
    assert len(files) == 2 and len({f.name for f in files}) == 2
    c0 = [load_trajectory(f).vertices[0] for f in files]
    assert not np.array_equal(c0[0], c0[1])                        # different seeds, different files


def test_with_the_real_env(tmp_path):
    pytest.importorskip("cellenv.envs")
    env = gym.make("cellenv/CellMigration-v0")
    env = RecordTrajectory(env, tmp_path, instance="real")
    env.reset(seed=0)
    for _ in range(5):
        env.step(env.action_space.sample())
    env.close()
    tr = load_trajectory(tmp_path / "cellenv-real-ep00000.mcap")
    assert len(tr) == 6 and tr.scene is not None
    assert tr.metadata["source"]["env_id"] == "cellenv/CellMigration-v0"
    assert len(load_trajectory(tmp_path / "cellenv-real-ep00000.rrd")) == 6
    res = verify(tmp_path / "cellenv-real-ep00000.mcap")
    assert res["ok"], res
