"""cellenv/CellMigration-v0: the Gymnasium contract, determinism, failures, the baseline."""
import math
import os
import subprocess
import sys
import textwrap

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import cellenv
import solver
from cellenv.envs.actions import InvalidActionError
from cellenv.envs.baseline import PolarityController, ZeroController, evaluate_controller
from cellenv.envs import ENV_ID, MAX_EPISODE_STEPS, CellMigrationEnv

INF_BOUNDS = "ignore:.*Box observation space.*infinity"
CODECS = [("polarity", None), ("harmonics", None), ("harmonics", {"degree": 3}), ("patches", None)]
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _run_python(code: str, timeout=240, **env_overrides):
    """Run ``code`` in a fresh interpreter (without the threading layer this process selected)."""
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_THREADING_LAYER", "CELLENV_KEEP_NUMBA_THREADING")}
    env.update(OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", **env_overrides)
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO, env=env)


# -- registration --------------------------------------------------------------------------------

def test_import_registers_the_env():
    assert cellenv.__version__
    assert ENV_ID in gym.registry
    spec = gym.spec(ENV_ID)
    assert spec.max_episode_steps == MAX_EPISODE_STEPS
    assert isinstance(spec.entry_point, str)                 # cheap registration: nothing built on import
    env = gym.make(ENV_ID)
    assert isinstance(env.unwrapped, CellMigrationEnv)
    assert isinstance(env.unwrapped.scene, solver.Scene)
    env.reset(seed=0)
    assert isinstance(env.unwrapped.sim, solver.Simulation)
    env.close()


def test_module_prefixed_id_works_without_importing_cellenv_first():
    r = _run_python("""
        import sys, gymnasium as gym
        assert "cellenv" not in sys.modules
        env = gym.make("cellenv:cellenv/CellMigration-v0")
        obs, info = env.reset(seed=1)
        print(sorted(obs), env.unwrapped.sim.mesh.n_vertices)
    """)
    assert r.returncode == 0, r.stderr
    assert "['centroid', 'shape', 'target'] 642" in r.stdout


# -- spaces and the env checker --------------------------------------------------------------------

@pytest.mark.filterwarnings(INF_BOUNDS)
@pytest.mark.parametrize("codec,opts", CODECS)
def test_check_env_passes_for_every_codec(codec, opts):
    env = gym.make(ENV_ID, codec=codec, codec_options=opts, render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    env.close()


@pytest.mark.filterwarnings(INF_BOUNDS)
def test_check_env_passes_for_the_flat_observation():
    env = gym.make(ENV_ID, observation_mode="flat").unwrapped
    check_env(env)
    assert env.observation_space.shape == (3 + 162 + 3,)


def test_spaces_and_observation_contents():
    env = CellMigrationEnv(codec="harmonics", codec_options={"degree": 2}, n_shape_directions=42)
    assert env.action_space.shape == (8,) and env.action_space.dtype == np.float32
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    assert obs["shape"].shape == (42,) and obs["shape"].dtype == np.float32
    # small initial perturbation (2 % RMS) of a sphere of radius R
    assert np.all(np.abs(obs["shape"] - 1) < 0.1)
    np.testing.assert_allclose(obs["centroid"], info["centroid"], atol=1e-5)
    np.testing.assert_allclose(obs["target"], info["target"] - info["centroid"], atol=1e-5)
    assert 8.0 <= np.linalg.norm(obs["target"]) <= 12.0          # documented U(8, 12) l


def test_flat_observation_is_the_flattened_dict():
    a = CellMigrationEnv()
    b = CellMigrationEnv(observation_mode="flat")
    oa, _ = a.reset(seed=5)
    ob, _ = b.reset(seed=5)
    np.testing.assert_array_equal(a.flatten_observation(oa), ob)
    np.testing.assert_array_equal(gym.spaces.flatten(a.observation_space, oa), ob)
    for _ in range(3):
        oa, *_ = a.step([0.5, 0.0, -0.5])
        ob, *_ = b.step([0.5, 0.0, -0.5])
    np.testing.assert_array_equal(a.flatten_observation(oa), ob)
    assert np.array_equal(PolarityController()(oa), PolarityController()(ob))


def test_info_carries_the_full_mesh_on_request():
    env = gym.make(ENV_ID, info_arrays=True)
    obs, info = env.reset(seed=0)
    n = env.unwrapped.sim.mesh.n_vertices
    for step in range(2):
        assert info["vertices"].shape == (n, 3) and info["vertices"].dtype == np.float64
        assert info["faces"].shape == (2 * n - 4, 3) and info["faces"].dtype == np.int64
        assert info["tension"].shape == (n,) and info["tension"].dtype == np.float64
        assert info["velocities"].shape == (n, 3)
        assert info["centroid"].shape == (3,)
        assert isinstance(info["time"], float) and isinstance(info["sim_step"], int)
        assert "failure" not in info
        # copies, not views into the solver's state
        info["vertices"][:] = 0.0
        assert np.abs(env.unwrapped.sim.vertices).max() > 1.0
        obs, r, term, trunc, info = env.step(np.array([1.0, 0.0, 0.0], np.float32))
    assert info["sim_step"] == 2 * env.unwrapped.substeps
    np.testing.assert_allclose(info["time"], info["sim_step"] * env.unwrapped.scene.dt)
    np.testing.assert_allclose(info["centroid"], env.unwrapped.sim.diagnostics()["centroid"], atol=1e-9)
    np.testing.assert_array_equal(info["tension"], env.unwrapped.sim.tension_values)
    env.close()


def test_info_velocities_are_the_last_substeps_and_exact_on_request():
    fast = CellMigrationEnv(info_arrays=True)
    exact = CellMigrationEnv(exact_velocities=True, info_arrays=True)
    fast.reset(seed=2)
    exact.reset(seed=2)
    a = np.array([0.0, 1.0, 0.0])
    for _ in range(3):
        of, _, _, _, info_f = fast.step(a)
        oe, _, _, _, info_e = exact.step(a)
    # same trajectory either way (reading the velocity early only reuses the solver's cache)
    np.testing.assert_array_equal(info_f["vertices"], info_e["vertices"])
    np.testing.assert_array_equal(info_e["velocities"], exact.sim.velocities)
    # the last substep's velocity is one dt old: close to the current one, cell moves along +y
    scale = np.abs(info_e["velocities"]).max()
    np.testing.assert_allclose(info_f["velocities"], info_e["velocities"], atol=0.02 * scale)


def test_diagnostics_on_reset_at_the_end_and_on_request():
    env = gym.make(ENV_ID)
    _, info = env.reset(seed=0, options={"target": [0.0, 0.0, 1.5]})
    assert {"volume", "area", "energy", "centroid"} <= set(info["diagnostics"])
    _, _, term, _, info = env.step(np.zeros(3, np.float32))
    assert "diagnostics" not in info and not term
    for _ in range(100):
        _, _, term, _, info = env.step(np.array([0.0, 0.0, 1.0], np.float32))
        if term:
            break
    assert term and info["is_success"] and "diagnostics" in info   # the env ended the episode
    every = gym.make(ENV_ID, diagnostics_every=2)
    every.reset(seed=0)
    assert ["diagnostics" in every.step(np.zeros(3, np.float32))[4] for _ in range(4)] == [False, True] * 2


# -- actions --------------------------------------------------------------------------------------

def test_invalid_actions_raise_through_the_wrappers():
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    with pytest.raises(InvalidActionError, match="non-finite"):
        env.step(np.array([np.nan, 0, 0], np.float32))
    with pytest.raises(InvalidActionError, match="shape"):
        env.step(np.zeros(5, np.float32))
    env.step(np.array([3.0, 0, 0], np.float32))                     # out of range: clipped, fine


@pytest.mark.parametrize("codec,opts", CODECS)
def test_tension_in_info_respects_the_bound(codec, opts):
    env = CellMigrationEnv(codec=codec, codec_options=opts, max_delta=0.45, info_arrays=True)
    env.reset(seed=0)
    lo, hi = 1.0 - 0.45, 1.0 + 0.45
    for _ in range(5):
        *_, info = env.step(env.action_space.sample() * 3)
        assert info["tension"].min() >= lo - 1e-12 and info["tension"].max() <= hi + 1e-12


@pytest.mark.parametrize("codec,action", [
    ("polarity", [-1.0, 0.0, 0.0]),                                 # front faces −x
    ("harmonics", [0, 0, 1.0, 0, 0, 0, 0, 0]),                      # a_11 > 0: high tension at +x
    ("patches", [1.0, -1.0, 0, 0, 0, 0]),                           # +x patch high, −x patch low
])
def test_every_codec_steers_the_cell(codec, action):
    env = CellMigrationEnv(codec=codec, target_distance=1e3)
    obs0, _ = env.reset(seed=0)
    for _ in range(40):
        obs, *_ = env.step(np.asarray(action, np.float32))
    d = obs["centroid"] - obs0["centroid"]
    assert d[0] < -0.3 and abs(d[1]) < 0.1 * abs(d[0]) and abs(d[2]) < 0.1 * abs(d[0])


def test_polarity_speed_matches_the_closed_form():
    env = CellMigrationEnv(initial_perturbation=0.0, target_distance=1e3)
    env.reset(seed=0)
    up = np.array([0.0, 0.0, 1.0], np.float32)
    for _ in range(30):                                             # start-up transient (~6 τ)
        *_, mid = env.step(up)
    for _ in range(30):
        *_, info = env.step(up)
    s = env.scene
    v_theory = 2 * 0.5 * s.radius / (s.xi * s.radius ** 2 + 6 * s.zeta_s)        # 0.2 l/τ
    v = (info["centroid"][2] - mid["centroid"][2]) / (info["time"] - mid["time"])
    assert v == pytest.approx(v_theory, rel=0.03)


# -- reward and episode --------------------------------------------------------------------------

def test_reward_is_progress_minus_action_cost():
    free = CellMigrationEnv(action_cost=0.0)
    obs, info = free.reset(seed=4)
    d0, total = info["distance"], 0.0
    for _ in range(10):
        obs, r, term, trunc, info = free.step(PolarityController()(obs))
        total += r
    assert total == pytest.approx((d0 - info["distance"]) / free.radius, rel=1e-9)
    assert total > 0
    costly = CellMigrationEnv(action_cost=0.5)
    obs, info = costly.reset(seed=4)
    _, r_costly, *_ = costly.step(PolarityController()(obs))
    free.reset(seed=4)
    _, r_free, _, _, info = free.step(PolarityController()(obs))
    # effort of a unit polarity is ⟨cos²⟩ ≈ 1/3 over the vertices; Δt = substeps·dt
    dt_step = costly.substeps * costly.scene.dt
    assert r_free - r_costly == pytest.approx(0.5 * dt_step / 3, rel=0.05)


def test_zero_action_keeps_the_cell_in_place():
    env = CellMigrationEnv()
    obs0, _ = env.reset(seed=7)
    for _ in range(100):
        obs, r, term, trunc, info = env.step(np.zeros(3, np.float32))
        assert not term and not trunc
    assert np.linalg.norm(obs["centroid"] - obs0["centroid"]) < 0.05
    assert np.abs(obs["shape"] - 1).max() < np.abs(obs0["shape"] - 1).max()   # the perturbation relaxes


def test_reset_options_target():
    env = CellMigrationEnv()
    obs, info = env.reset(seed=0, options={"target": [0.0, 0.0, 5.0]})
    np.testing.assert_allclose(info["target"], [0, 0, 5])
    with pytest.raises(ValueError, match="target"):
        env.reset(options={"target": [np.nan, 0, 0]})


def test_step_before_reset_raises():
    with pytest.raises(gym.error.ResetNeeded):
        CellMigrationEnv().step(np.zeros(3))


# -- determinism --------------------------------------------------------------------------------

@pytest.mark.parametrize("codec", ["polarity", "patches"])
def test_same_seed_same_actions_same_observations(codec):
    a, b = gym.make(ENV_ID, codec=codec), gym.make(ENV_ID, codec=codec)
    oa, _ = a.reset(seed=42)
    ob, _ = b.reset(seed=42)
    actions = np.random.default_rng(0).uniform(-1, 1, (25, a.action_space.shape[0])).astype(np.float32)
    for act in actions:
        for k in oa:
            np.testing.assert_array_equal(oa[k], ob[k])
        oa, ra, *_ = a.step(act)
        ob, rb, *_ = b.step(act)
        assert ra == rb
    # a second episode in the same env object is independent of the first
    oa, _ = a.reset(seed=42)
    oc, _ = gym.make(ENV_ID, codec=codec).reset(seed=42)
    for k in oa:
        np.testing.assert_array_equal(oa[k], oc[k])


def test_different_seeds_draw_different_tasks():
    env = CellMigrationEnv()
    t = [env.reset(seed=s)[1]["target"] for s in range(3)]
    assert not np.allclose(t[0], t[1]) and not np.allclose(t[1], t[2])
    s0 = env.reset(seed=0)[0]["shape"]
    s1 = env.reset(seed=1)[0]["shape"]
    assert not np.array_equal(s0, s1)
    env.reset(seed=0)
    unseeded = env.reset()[1]["target"]                          # continues the seeded stream
    assert not np.allclose(unseeded, t[0])


# -- vector envs ----------------------------------------------------------------------------------

@pytest.mark.filterwarnings(INF_BOUNDS)
@pytest.mark.parametrize("mode", ["sync", "async"])
def test_make_vec_runs_50_steps_with_autoreset(mode):
    venv = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode=mode, max_episode_steps=20)
    obs, info = venv.reset(seed=[1, 2])
    assert obs["shape"].shape == (2, 162) and venv.action_space.shape == (2, 3)
    ends, resets = 0, 0
    prev_done = np.zeros(2, bool)
    for _ in range(50):
        obs, reward, term, trunc, info = venv.step(venv.action_space.sample())
        assert reward.shape == (2,) and np.isfinite(reward).all()
        assert np.isfinite(obs["shape"]).all()
        resets += int(prev_done.sum())                             # NEXT_STEP autoreset happens now
        prev_done = term | trunc
        ends += int(prev_done.sum())
    venv.close()
    assert ends >= 4 and resets >= 2                                # 50 steps = 2 full episodes per env


@pytest.mark.filterwarnings(INF_BOUNDS)
def test_same_step_autoreset_reports_final_info():
    venv = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="sync", max_episode_steps=5,
                        vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP})
    venv.reset(seed=[0, 1])
    for _ in range(5):
        obs, r, term, trunc, info = venv.step(np.zeros((2, 3), np.float32))
    assert trunc.all() and "final_info" in info
    assert info["final_info"]["distance"].shape == (2,) and (info["final_info"]["sim_step"] > 0).all()
    assert info["sim_step"].tolist() == [0, 0]                       # already reset
    venv.close()


_PARALLEL_KERNEL = """
    import numba, numpy as np

    @numba.njit(parallel=True)
    def kernel(n):
        s = 0.0
        for i in numba.prange(n):
            s += np.sqrt(i)
        return s
"""


def _with_parallel_kernel(code: str) -> str:
    return textwrap.dedent(_PARALLEL_KERNEL) + textwrap.dedent(code)


def test_import_leaves_numba_threading_configuration_alone():
    """issue #12: importing cellenv must not change the process's numba threading layer."""
    r = _run_python("""
        import os, numba
        before = (str(numba.config.THREADING_LAYER), os.environ.get("NUMBA_THREADING_LAYER"))
        import cellenv, gymnasium as gym
        env = gym.make("cellenv/CellMigration-v0")
        env.reset(seed=0)
        env.step(env.action_space.sample())
        after = (str(numba.config.THREADING_LAYER), os.environ.get("NUMBA_THREADING_LAYER"))
        print(before == after, after)
    """)
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.split()[0] == "True", r.stdout


def test_users_threaded_parallel_numba_code_runs_after_import():
    """Two Python threads launching parallel kernels at once: fine under OpenMP/TBB, but numba's
    workqueue layer (which cellenv used to force) aborts the process with "Concurrent access"."""
    r = _run_python(_with_parallel_kernel("""
        import threading
        import cellenv
        kernel(1000)
        layer = numba.threading_layer()
        if layer == "workqueue":
            print("SKIP", layer); raise SystemExit(0)
        def work():
            for _ in range(200):
                kernel(20000)
        threads = [threading.Thread(target=work) for _ in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        print("OK", layer)
    """))
    if "SKIP" in r.stdout:
        pytest.skip("neither OpenMP nor TBB is available to numba here")
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.startswith("OK")


def test_async_workers_survive_a_parallel_kernel_in_the_parent():
    """docs/theory/numerics.md §7: the parent ran a parallel kernel (OpenMP when available), then
    fork-based workers run cellenv (serial kernels only): no thread pool in the child, no abort."""
    r = _run_python(_with_parallel_kernel("""
        import cellenv, gymnasium as gym
        kernel(100000)
        venv = gym.make_vec("cellenv/CellMigration-v0", num_envs=2, vectorization_mode="async")
        venv.reset(seed=0)
        for _ in range(5):
            venv.step(venv.action_space.sample())
        venv.close()
        print("OK", numba.threading_layer())
    """))
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.startswith("OK")


def test_opt_in_makes_user_parallel_kernels_in_fork_workers_safe():
    """A user's wrapper running parallel kernels in fork-based workers needs the explicit opt-in."""
    r = _run_python(_with_parallel_kernel("""
        import cellenv, gymnasium as gym
        print("opt-in", cellenv.envs.ensure_fork_safe_numba())
        kernel(100000)

        class ParallelKernel(gym.Wrapper):
            def step(self, action):
                kernel(100000)
                return super().step(action)

        venv = gym.make_vec("cellenv/CellMigration-v0", num_envs=2, vectorization_mode="async",
                            wrappers=[ParallelKernel])
        venv.reset(seed=0)
        for _ in range(5):
            venv.step(venv.action_space.sample())
        venv.close()
        print("OK", numba.threading_layer())
    """))
    assert r.returncode == 0, r.stdout + r.stderr
    assert "opt-in selected" in r.stdout
    assert "OK workqueue" in r.stdout


def test_a_users_threading_layer_choice_is_respected():
    r = _run_python("""
        import numba, cellenv
        print(numba.config.THREADING_LAYER, cellenv.envs.ensure_fork_safe_numba())
    """, NUMBA_THREADING_LAYER="omp")
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["omp", "user-choice"]


@pytest.mark.slow
def test_without_the_fix_fork_workers_die():
    """Control for the opt-in test: without it the pitfall reproduces where GNU OpenMP is present."""
    r = _run_python("""
        import numba, numpy as np
        import cellenv, gymnasium as gym
        @numba.njit(parallel=True)
        def kernel(n):
            s = 0.0
            for i in numba.prange(n):
                s += np.sqrt(i)
            return s
        kernel(100000)
        if numba.threading_layer() != "omp":
            print("SKIP no omp"); raise SystemExit(0)
        class ParallelKernel(gym.Wrapper):
            def step(self, action):
                kernel(100000)
                return super().step(action)
        venv = gym.make_vec("cellenv/CellMigration-v0", num_envs=2, vectorization_mode="async",
                            wrappers=[ParallelKernel])
        venv.reset(seed=0)
        try:
            for _ in range(5):
                venv.step(venv.action_space.sample())
        except EOFError:
            print("DIED")
    """)
    if "SKIP" in r.stdout:
        pytest.skip("numba's OpenMP layer is not available here")
    assert "DIED" in r.stdout


# -- failures ---------------------------------------------------------------------------------------

def test_dt_through_the_scene_is_honoured_and_checked():
    assert CellMigrationEnv(scene={"dt": 0.01}).scene.dt == 0.01
    assert CellMigrationEnv(scene=solver.preset("migration", dt=0.02)).substeps == 10
    with pytest.warns(solver.StabilityWarning):
        CellMigrationEnv(scene={"dt": 1.0})
    with pytest.raises(ValueError, match="render_size"):
        CellMigrationEnv(render_size=(0, 10))


def test_absurd_dt_truncates_with_a_failure_instead_of_raising():
    with pytest.warns(solver.StabilityWarning, match="exceeds the explicit stability estimate"):
        env = gym.make(ENV_ID, dt=5.0)
    obs, info = env.reset(seed=0)
    for k in range(MAX_EPISODE_STEPS):
        obs, reward, terminated, truncated, info = env.step(np.array([1.0, 0.0, 0.0], np.float32))
        if truncated:
            break
    assert truncated and not terminated
    assert k < 50
    f = info["failure"]
    assert f["reason"] in {"oscillation", "inverted_face", "non_finite", "volume_collapse", "energy_increase"}
    assert {"message", "step", "time", "diagnostics"} <= set(f)
    assert all(np.isfinite(v).all() for v in obs.values()) and np.isfinite(reward)
    assert env.observation_space.contains(obs)
    assert "diagnostics" in info
    with pytest.raises(gym.error.ResetNeeded, match="solver failure"):
        env.step(np.zeros(3, np.float32))
    obs, info = env.reset(seed=1)                                      # a fresh episode starts cleanly
    assert "failure" not in info


@pytest.mark.filterwarnings("ignore::solver.StabilityWarning")
def test_failure_in_a_vector_env_autoresets():
    venv = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="sync", dt=5.0)
    venv.reset(seed=[0, 1])
    failed = False
    for _ in range(60):
        obs, r, term, trunc, info = venv.step(np.tile([1.0, 0.0, 0.0], (2, 1)).astype(np.float32))
        failed |= bool(info.get("_failure", np.zeros(2, bool)).any())
    assert failed
    venv.close()


# -- construction kwargs ----------------------------------------------------------------------------

def test_scene_kwargs_and_their_validation():
    env = CellMigrationEnv(scene={"kappa": 0.5}, level=2, substeps=3)
    env.reset(seed=0)
    assert env.scene.kappa == 0.5 and env.sim.mesh.n_vertices == 162 and env.substeps == 3
    assert env.scene.gamma1 == 0.0                                   # the actions own the tension pattern
    *_, info = env.step(np.zeros(3))
    assert info["sim_step"] == 3
    with pytest.raises(ValueError, match="Scene.kappa"):
        CellMigrationEnv(scene={"kappa": -1.0})
    with pytest.raises(ValueError, match="preset"):
        CellMigrationEnv(preset="turbo")
    with pytest.raises(ValueError, match="substeps"):
        CellMigrationEnv(substeps=0)
    with pytest.raises(ValueError, match="observation_mode"):
        CellMigrationEnv(observation_mode="pixels")
    with pytest.raises(ValueError, match="max_delta"):
        CellMigrationEnv(max_delta=1.0)


def test_fast_preset_defaults():
    env = CellMigrationEnv()
    assert env.scene.level == 3 and not env.scene.has_viscosity and env.scene.mesh_motion == "ale"
    # an action is exactly 0.2 τ: the fewest equal substeps of at most 0.8 × the stability estimate
    assert env.substeps * env.scene.dt == pytest.approx(0.2, rel=1e-14)
    assert env.scene.dt <= 0.8 * env.dt_stability and (env.substeps - 1) * 0.8 * env.dt_stability < 0.2


def test_accurate_preset_migrates_at_the_viscous_closed_form_speed():
    env = CellMigrationEnv(preset="accurate", initial_perturbation=0.0, target_distance=1e3)
    s = env.scene
    assert s.level == 4 and s.eta_s == 1.0 and s.zeta_s == 1.0 and s.stepper == "semi-implicit"
    assert s.dt == pytest.approx(0.2) and env.substeps == 1 and s.dt > 30 * env.dt_stability
    obs, info = env.reset(seed=0)
    assert env.sim.mesh.n_vertices == 2562 and obs["shape"].shape == (162,)
    up = np.array([0.0, 0.0, 1.0], np.float32)
    for _ in range(15):                                             # 3 τ start-up transient
        *_, mid = env.step(up)
    for _ in range(15):
        *_, trunc, info = env.step(up)
        assert not trunc
    v = (info["centroid"][2] - mid["centroid"][2]) / (info["time"] - mid["time"])
    assert v == pytest.approx(2 * 0.5 * s.radius / (s.xi * s.radius ** 2 + 6 * s.zeta_s), rel=0.003)  # −0.18 %


def test_accurate_preset_is_stable_under_random_actions():
    env = CellMigrationEnv(preset="accurate", codec="harmonics", target_distance=1e3)
    env.reset(seed=1)
    rng = np.random.default_rng(0)
    for i in range(60):                                              # 12 τ, a new pattern every 1 τ
        if i % 5 == 0:
            a = rng.uniform(-1, 1, env.action_space.shape)
        *_, trunc, info = env.step(a)
        assert not trunc, info.get("failure")
    assert env.diagnostics()["min_angle_deg"] > 40


def test_accurate_preset_falls_back_to_explicit_steps_when_asked():
    env = CellMigrationEnv(preset="accurate", scene={"stepper": "explicit"})
    assert env.substeps == math.ceil(0.2 / (0.5 * env.dt_stability)) and env.substeps > 30
    assert env.scene.dt * env.substeps == pytest.approx(0.2, rel=1e-14) and env.scene.dt <= 0.5 * env.dt_stability


# -- rendering --------------------------------------------------------------------------------------

def test_rgb_array_render_is_coloured_by_tension():
    env = gym.make(ENV_ID, render_mode="rgb_array", render_size=(120, 160))
    assert env.metadata["render_fps"] > 0
    env.reset(seed=0)
    img0 = env.render()
    assert img0.shape == (120, 160, 3) and img0.dtype == np.uint8
    across = np.array([1.6, 1.0, 0.0], np.float32) / np.float32(np.hypot(1.6, 1.0))   # the camera's "right"
    for _ in range(3):
        env.step(across)
    img = env.render()
    r, g, b = (img[..., i].astype(int) for i in range(3))
    assert ((r - b) > 60).sum() > 50 and ((b - r) > 60).sum() > 50   # high (red) and low (blue) tension
    assert img.std() > 10
    plain = CellMigrationEnv()                                       # no render_mode: None (and a warning)
    plain.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert plain.render() is None


# -- the scripted baseline --------------------------------------------------------------------------

def test_polarity_baseline_reaches_the_target_and_zero_action_does_not():
    base = evaluate_controller(PolarityController(), seeds=range(20))
    assert base["success_rate"] >= 0.9
    assert all(e["failure"] is None for e in base["episodes"])
    assert base["mean_steps_to_target"] < 0.8 * MAX_EPISODE_STEPS
    zero = evaluate_controller(ZeroController(), seeds=range(20))
    assert zero["success_rate"] == 0.0
    assert all(e["steps"] == MAX_EPISODE_STEPS for e in zero["episodes"])


# -- stability of the fast preset's dt (0.8 x the estimate) ------------------------------------

@pytest.mark.parametrize("codec,opts", CODECS + [("harmonics", {"degree": 4})])
def test_fast_preset_is_stable_under_random_actions(codec, opts):
    env = CellMigrationEnv(codec=codec, codec_options=opts, target_distance=1e3)
    env.reset(seed=1)
    rng = np.random.default_rng(0)
    for i in range(1250):                                            # 5000 solver steps, 260 τ
        if i % 10 == 0:
            a = rng.uniform(-1, 1, env.action_space.shape)
        *_, trunc, info = env.step(a)
        assert not trunc, info.get("failure")
    assert env.diagnostics()["min_angle_deg"] > 40
