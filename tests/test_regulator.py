"""The membrane-bound regulator (solver/physics/regulator.py, docs/theory/regulator.md)."""
import math

import numpy as np
import pytest

import solver
from solver import RegulatorError, Simulation
from solver.mesh.geometry import vertex_areas
from solver.mesh.mesh import icosphere
from solver.physics import regulator as regmod
from solver.physics.regulator import Regulator
from solver.validation import analytic
from solver.validation.polarization import base_scene, diffusion_decay, measure_growth_rate


def _above(level=3, **kw):
    """A scene above the polarity threshold (Γ_a = 1.6 Γ_a*), ALE unless changed."""
    s = base_scene(level)
    g = 1.6 * analytic.regulator_threshold(s.regulator_diffusion, s.regulator_turnover, s.xi, s.radius)
    return s.replace(**{"regulator_gain": g, "regulator_noise": 0.2, **kw})


# -- conservation ----------------------------------------------------------------------------------

@pytest.mark.parametrize("changes", [dict(mesh_motion="ale"),
                                     dict(mesh_motion="lagrangian", remesh=True, remesh_every=10)])
def test_total_amount_is_conserved_to_round_off_without_turnover(changes):
    sim = Simulation(_above(regulator_turnover=0.0, **changes))
    m0 = sim.regulator_amount
    sim.step(200)
    if changes.get("remesh"):
        assert len(sim.remesh_history) >= 15
        assert any(r.topology_changed for r in sim.remesh_history)
    assert abs(sim.regulator_amount - m0) <= 1e-13 * m0
    assert sim.regulator.std() > 0.01                 # the field really moved


def test_each_remesh_pass_transfers_the_total_amount():
    sim = Simulation(_above(regulator_turnover=0.0, mesh_motion="lagrangian", remesh=True, l_d=1.2))
    for _ in range(4):
        m0 = sim.regulator_amount
        rep = sim.remesh()
        assert rep.topology_changed
        assert sim.regulator.shape == (sim.mesh.n_vertices,)
        assert abs(sim.regulator_amount - m0) <= 1e-14 * m0 * 10


@pytest.mark.filterwarnings("ignore::solver.IllPosedWarning")   # D = 0 on purpose: exact transport, short run
def test_lagrangian_vertices_carry_amounts_exactly_without_diffusion():
    sim = Simulation(_above(regulator_diffusion=0.0, regulator_turnover=0.0, mesh_motion="lagrangian"))
    n0, c0 = sim._regulator.n.copy(), sim.regulator
    sim.step(50)
    assert np.array_equal(sim._regulator.n, n0)             # advection and dilution are exact
    np.testing.assert_array_equal(sim.regulator, n0 / sim.vertex_areas)
    assert np.abs(sim.regulator - c0).max() > 1e-6          # c follows the changing vertex areas


# -- diffusion and turnover -------------------------------------------------------------------------

@pytest.mark.parametrize("l", [1, 2])
def test_diffusion_of_ylm_decays_at_d_l_lplus1_over_r2_with_order_two(l):
    expected = analytic.regulator_diffusion_rate(l, 1.0, 10.0)
    (r3, h3), (r4, h4) = diffusion_decay(3, l, t_end=5.0), diffusion_decay(4, l, t_end=5.0)
    assert abs(r4 / expected - 1) < 2e-3
    order = math.log(abs(r3 / expected - 1) / abs(r4 / expected - 1)) / math.log(h3 / h4)
    assert 1.8 < order < 2.2


def test_turnover_and_source_are_integrated_exactly():
    m = icosphere(2, 10.0)
    X, F = m.vertices, m.faces
    A = vertex_areas(X, F)
    c0 = 1.0 + 0.3 * X[:, 0] / 10.0
    k, s, t_end = 0.7, 0.2, 3.0
    exact = 1.0 + s / k + (c0 - 1.0 - s / k) * math.exp(-k * t_end)
    for steps in (1, 7, 60):
        reg = Regulator(c0, A, gamma0=1.0, gain=0.0, diffusion=0.0, turnover=k)
        reg.source = lambda x, t: np.full(len(x), s)
        for i in range(steps):
            reg.advance(X, F, None, None, t_end / steps, A, i * t_end / steps)
        np.testing.assert_allclose(reg.c, exact, rtol=1e-13, atol=1e-13)


def test_a_source_adds_its_rate_times_the_area():
    # D large enough that every step is an exchange step (dt = dt_safety × the diffusion limit)
    sim = Simulation(base_scene(3).replace(regulator_gain=0.0, regulator_diffusion=200.0, regulator_turnover=0.0,
                                           regulator_noise=0.0))
    m0 = sim.regulator_amount
    sim.set_regulator_source(lambda x, t: 0.01)
    added = 0.0
    for _ in range(20):
        sim.step()
        added += 0.01 * sim.dt * sim.area
    assert abs(sim.regulator_amount - m0 - added) <= 1e-12 * m0


# -- the coupling: linear growth of the polarity mode -------------------------------------------------

@pytest.mark.parametrize("factor", [0.5, 1.6])
def test_l1_growth_rate_matches_the_closed_form_at_level_3(factor):
    s = base_scene(3)
    s = s.replace(regulator_gain=factor * analytic.regulator_threshold(s.regulator_diffusion,
                                                                       s.regulator_turnover, s.xi, s.radius))
    got, _ = measure_growth_rate(s, t_end=20.0)
    expected = analytic.regulator_growth_rate_l1(s.regulator_gain, s.regulator_diffusion, s.regulator_turnover,
                                                 s.xi, s.radius)
    assert np.sign(got) == np.sign(expected)
    assert abs(got / expected - 1) < 0.04            # level-3 discretisation error (2 % at level 4)


def test_l1_closed_form_is_the_migration_speed_balance():
    # the l = 1 row of the mode matrix reproduces σ₁, and the normal response is the migration speed
    J = analytic.regulator_mode_matrix(1, 0.3, 1.0, 0.1, 0.5, 10.0, 1.0, 1.0, eta_s=2.0, zeta_s=1.5)
    assert J[0, 0] == pytest.approx(analytic.regulator_growth_rate_l1(0.3, 1.0, 0.1, 0.5, 10.0, 1.5), rel=1e-12)
    # v_n per unit ε is −2Γ_aR/(ξR² + 6ζ_s): the cell moves away from where c (tension) is high
    assert J[1, 0] == pytest.approx(-analytic.migration_speed(0.3, 0.5, 10.0, 1.5), rel=1e-12)


# -- off costs nothing ---------------------------------------------------------------------------------

def test_regulator_off_runs_none_of_its_code(monkeypatch):
    def boom(*a, **k):
        raise AssertionError("regulator code ran with Scene.regulator = False")
    monkeypatch.setattr(regmod.Regulator, "__init__", boom)
    monkeypatch.setattr(regmod.Regulator, "advance", boom)
    scene = solver.preset("migration", remesh=True, remesh_every=5, mesh_motion="lagrangian")
    assert "regulator" not in scene.terms
    sim = Simulation(scene)
    sim.step(12)
    assert sim.regulator is None and sim._regulator is None and sim.dt_regulator is None
    assert "regulator_total" not in sim.diagnostics()


# -- composition, checkpoints, failures -----------------------------------------------------------------

@pytest.mark.parametrize("changes", [dict(stepper="semi-implicit"), dict(dt_control="error"),
                                     dict(eta_s=1.0, zeta_s=1.0), dict(xi=0.0, eta_s=1.0, zeta_s=1.0)])
def test_composes_with_steppers_adaptive_dt_and_viscosity(changes):
    sim = Simulation(_above(regulator_turnover=0.0, **changes))
    m0 = sim.regulator_amount
    sim.step(15)
    assert np.isfinite(sim.regulator).all()
    assert abs(sim.regulator_amount - m0) <= 1e-13 * m0
    assert sim.dt <= sim.scene.dt_safety * sim.dt_regulator * (1 + 1e-12) or changes.get("stepper")


def test_dt_respects_the_regulator_diffusion_limit():
    sim = Simulation(_above(regulator_diffusion=200.0))
    assert sim.dt_regulator < sim.dt_stability
    assert sim.dt == pytest.approx(sim.scene.dt_safety * sim.dt_regulator)
    sim.step(20)
    assert np.isfinite(sim.regulator).all()


@pytest.mark.parametrize("changes", [dict(mesh_motion="ale"),
                                     dict(mesh_motion="lagrangian", remesh=True, remesh_every=7)])
def test_checkpoint_resumes_bitwise_with_the_field(tmp_path, changes):
    a = Simulation(_above(**changes))
    a.step(20)
    path = a.save_checkpoint(tmp_path / "reg")
    a.step(30)
    b = Simulation.from_checkpoint(path)
    b.step(30)
    assert np.array_equal(a.regulator, b.regulator)
    assert np.array_equal(np.asarray(a.vertices), np.asarray(b.vertices))
    assert a.time == b.time and a.dt == b.dt


def test_checkpoint_refuses_a_source_callable(tmp_path):
    from solver.checkpoint import CheckpointError
    sim = Simulation(_above())
    sim.set_regulator_source(lambda x, t: 0.0)
    with pytest.raises(CheckpointError, match="regulator source"):
        sim.save_checkpoint(tmp_path / "x")


@pytest.mark.parametrize("rate", [np.nan, -1e4])
def test_non_finite_or_negative_c_raises_regulator_error_and_keeps_the_state(rate):
    sim = Simulation(_above())
    sim.step(3)
    sim.set_regulator_source(lambda pos, time: np.full(len(pos), rate))
    with pytest.raises(RegulatorError) as e:
        for _ in range(10):            # the source acts at the next exchange step (multirate)
            c, x, t, k = sim.regulator, np.asarray(sim.vertices).copy(), sim.time, sim.step_count
            sim.step()
    assert e.value.reason == "regulator" and e.value.step == k
    assert np.array_equal(sim.regulator, c) and np.array_equal(np.asarray(sim.vertices), x) and sim.time == t


def test_too_large_dt_is_a_named_failure_not_nan():
    sim = Simulation(_above(regulator_diffusion=20.0))
    sim.dt = 30 * sim.dt_regulator
    with pytest.raises((RegulatorError, solver.SolverError)):
        sim.step(40)
    assert np.isfinite(sim.regulator).all() and sim.regulator.min() >= 0


# -- bad input ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("field,value", [("regulator_diffusion", -1.0), ("regulator_turnover", float("nan")),
                                         ("regulator_gain", 1.0), ("regulator_gain", -1.5),
                                         ("regulator_noise", 1.5), ("regulator_seed", -1),
                                         ("regulator", "yes"), ("gamma1", 0.2)])
def test_bad_scene_values_name_the_field(field, value):
    with pytest.raises(ValueError, match=rf"Scene\.{field} = {value!r}".replace("(", r"\(").replace(")", r"\)")):
        base_scene(3).replace(**{field: value})


def test_bad_initial_fields_are_refused():
    s = _above()
    n = solver.build_mesh(s).n_vertices
    with pytest.raises(ValueError, match=r"shape \(642,\)"):
        Simulation(s, regulator=np.ones(n - 1))
    with pytest.raises(ValueError, match=r"regulator\[5\] = -0.1"):
        c = np.ones(n)
        c[5] = -0.1
        Simulation(s, regulator=c)
    with pytest.raises(ValueError, match="Scene.regulator = False"):
        Simulation(solver.preset("migration"), regulator=np.ones(n))
    with pytest.raises(ValueError, match="geometry"):
        solver.preset("poiseuille", regulator=True)


def test_initial_noise_is_seeded_smooth_and_of_the_requested_rms():
    s = _above(regulator_noise=0.05)
    a, b = Simulation(s).regulator, Simulation(s).regulator
    c = Simulation(s.replace(regulator_seed=1)).regulator
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert np.sqrt(np.mean((a - 1) ** 2)) == pytest.approx(0.05, rel=1e-12)


# -- preset and recording --------------------------------------------------------------------------------

def test_self_polarization_preset_is_above_threshold():
    s = solver.preset("self-polarization")
    assert s.regulator and "regulator" in s.terms
    g_star = analytic.regulator_threshold(s.regulator_diffusion, s.regulator_turnover, s.xi, s.radius, s.zeta_s)
    assert s.regulator_gain > g_star
    # and below the friction-only well-posedness bound Γ_a < ξD (docs/theory/regulator.md §2)
    assert s.regulator_gain < s.xi * s.regulator_diffusion
    assert max(analytic.regulator_growth_rate(l, s.regulator_gain, s.regulator_diffusion, s.regulator_turnover,
                                              s.xi, s.radius, s.gamma0, s.kappa) for l in range(2, 12)) < 0


def test_recordings_carry_the_field_bitwise(tmp_path):
    from cellenv.recording import Recorder, RecordingObserver, load_trajectory
    sim = Simulation(solver.preset("self-polarization"))
    rec = Recorder(mcap=tmp_path / "run.mcap", scene=sim.scene)
    seen = []

    def observe(s):
        RecordingObserver(rec)(s)
        seen.append(s.regulator)
    sim.run(steps=6, observer=observe, every=3)
    rec.close()
    t = load_trajectory(tmp_path / "run.mcap")
    assert len(t.regulator) == len(seen) == 3
    for a, b in zip(t.regulator, seen):
        assert a.dtype == np.float64 and np.array_equal(a, b)


def test_bench_has_a_regulator_row_timed_against_the_friction_scene():
    from cellenv.bench.step import bench_step, step_table
    out = bench_step(levels=(2,), repeats=3, scenes=("regulator",), steppers=("explicit",), verbose=False)
    (row,) = out["results"]["regulator"]
    assert row["n_vertices"] == 162 and row["median_ms"] > 0 and row["reference_median_ms"] > 0
    assert row["overhead"] == pytest.approx(row["median_ms"] / row["reference_median_ms"] - 1)
    assert "| regulator | explicit | 162 |" in step_table(out)
