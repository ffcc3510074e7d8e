"""Numerically extreme regimes (physics.md §6): each runs and meets its closed form or invariant,
or stops with a named SolverError whose state is still finite and untangled."""
import numpy as np
import pytest

import solver
from solver import SolverError, Simulation, preset
from solver.analytic import migration_speed


def _speed_along_z(scene, t_end):
    sim = Simulation(scene)
    c0 = sim.diagnostics()["centroid"][2]
    sim.run(t_end=t_end)
    return sim, (sim.diagnostics()["centroid"][2] - c0) / sim.time


@pytest.mark.parametrize("gamma1", [0.9, 1.2])
def test_strong_polarization_including_negative_front_tension_migrates_at_the_closed_form(gamma1):
    """Γ₁ = 1.2Γ₀ makes the front tension negative (Γ = −0.2); bending keeps it stable."""
    sim, v = _speed_along_z(preset("migration", gamma1=gamma1, polarity=(0, 0, 1)), 50.0)
    assert abs(v / migration_speed(gamma1, 0.5, 10.0) - 1) < 0.01        # level 3: −0.76 %
    assert sim.diagnostics()["min_angle_deg"] > 50


def test_large_dilatational_viscosity_saturates_the_speed():
    """6ζ_s ≫ ξR²: V → Γ₁R/(3ζ_s), independent of friction."""
    sim, v = _speed_along_z(preset("migration", eta_s=1.0, zeta_s=1000.0, polarity=(0, 0, 1)), 20.0)
    expected = migration_speed(0.4, 0.5, 10.0, zeta_s=1000.0)
    assert abs(v / expected - 1) < 0.01
    assert abs(expected / (0.4 * 10.0 / 3000.0) - 1) < 0.01                # saturation value


def test_zero_bending_rigidity_with_positive_tension_runs():
    sim, v = _speed_along_z(preset("migration", kappa=0.0, polarity=(0, 0, 1)), 20.0)
    assert abs(v / migration_speed(0.4, 0.5, 10.0) - 1) < 0.01


@pytest.mark.parametrize("rate", [0.3, 1.0])
def test_shear_at_large_capillary_number_stops_cleanly(rate):
    """q ξR²/Γ₀ ≫ 1 stretches the cell (u_max ≈ 6 at q = 1, physics.md §4c.3); Lagrangian vertices
    then tangle.  The run must stop with a named error and leave a finite, untangled state."""
    sim = Simulation(preset("shear", shear_rate=rate))
    with pytest.raises(SolverError) as info:
        sim.run(t_end=100.0)
    assert info.value.reason in {"oscillation", "inverted_face", "volume_jump", "energy_increase"}
    assert np.isfinite(sim.vertices).all()
    solver.Mesh.from_arrays(np.array(sim.vertices), sim.faces)


def test_finest_mesh_steps_and_keeps_its_invariants():
    sim = Simulation(preset("migration", level=5))
    d0 = sim.diagnostics()
    sim.step(20)
    d = sim.diagnostics()
    assert sim.mesh.n_vertices == 10242
    assert abs(d["volume"] / d0["volume"] - 1) < 1e-6
    assert np.abs(d["net_friction_force"]).max() < 1e-12 * d["area"]


@pytest.mark.parametrize("factor, fails", [(0.5, False), (2.0, True)])
def test_dt_relative_to_the_explicit_limit(factor, fails):
    scene = preset("migration", level=3)
    limit = Simulation(scene).dt_stability
    if fails:
        with pytest.warns(solver.StabilityWarning):
            sim = Simulation(scene.replace(dt=factor * limit))
        with pytest.raises(SolverError):
            sim.run(t_end=50.0)
        assert np.isfinite(sim.vertices).all()
    else:
        sim = Simulation(scene.replace(dt=factor * limit))
        sim.run(t_end=50.0)
        assert sim.diagnostics()["min_angle_deg"] > 50
