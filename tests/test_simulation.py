"""Time stepping against closed forms, stability, blow-up detection, cost of unused terms."""
import numpy as np
import pytest

import solver
from solver import Scene, Simulation, SolverError, StabilityWarning, preset
from solver.validation.analytic import migration_speed
from solver.validation.cases import case_migration, case_relaxation, case_shear


def test_migration_speed_converges_to_closed_form_at_second_order():
    res = case_migration(levels=[2, 3, 4])
    speed = {r["level"]: r for r in res.rows if r["quantity"] == "centroid_speed"}
    direction = [r for r in res.rows if r["quantity"] == "direction_error_deg"]
    assert speed[4]["rel_error"] <= 0.01
    assert 1.7 <= speed[4]["order"] <= 2.4 and 1.7 <= speed[3]["order"] <= 2.4
    assert all(r["simulated"] < 0.1 for r in direction)
    assert res.passed


def test_migration_speed_is_independent_of_gamma0_and_kappa():
    base = preset("migration", level=3, polarity=(0.0, 0.0, 1.0))
    speeds = []
    for g0, k in [(1.0, 1.0), (2.0, 1.0), (1.0, 0.0)]:
        sim = Simulation(base.replace(gamma0=g0, kappa=k))
        c0 = sim.diagnostics()["centroid"][2]
        sim.run(t_end=2.0)
        speeds.append((sim.diagnostics()["centroid"][2] - c0) / sim.time)
    expected = migration_speed(0.4, 0.5, 10.0)
    for s in speeds:
        assert abs(s / expected - 1) < 0.025            # level-3 discretisation error ≈ 1.6 %
    assert np.ptp(speeds) < 0.005 * expected


def test_l2_shape_relaxation_rate():
    res = case_relaxation(levels=[3])
    assert res.rows[0]["rel_error"] <= 0.01


def test_shear_rotation_and_exact_identities_friction_only():
    res = case_shear(levels=[3], t_end=10.0)
    rows = {r["quantity"]: r for r in res.rows}
    assert rows["angular_velocity_y"]["rel_error"] <= 0.005
    assert rows["net_force_identity"]["simulated"] <= 1e-10
    assert rows["net_torque_identity"]["simulated"] <= 1e-10


def test_energy_decreases_monotonically_under_uniform_tension():
    m = solver.icosphere(3, 10.0)
    rng = np.random.default_rng(4)
    x = m.vertices * (1 + 0.02 * rng.standard_normal((m.n_vertices, 1)))
    sim = Simulation(Scene(level=3), mesh=(x, m.faces))
    energies = []
    sim.run(steps=200, observer=lambda s: energies.append(s.energies.total), every=10)
    assert np.all(np.diff(energies) < 0)


def test_uniform_flow_carries_the_cell_at_the_flow_speed():
    u = (0.3, -0.1, 0.2)
    sim = Simulation(Scene(level=2, flow="uniform", flow_velocity=u))
    v = sim.velocities
    A = sim.vertex_areas
    assert np.allclose((A[:, None] * v).sum(axis=0) / A.sum(), u, rtol=0, atol=1e-13)


def test_rigid_rotation_flow_gives_that_angular_velocity():
    omega = np.array([0.01, -0.02, 0.03])
    sim = Simulation(Scene(level=3), flow=lambda x: np.cross(omega, x))
    assert np.allclose(sim.diagnostics()["angular_velocity"], omega, rtol=1e-12, atol=0)


def test_stability_estimate_separates_stable_from_unstable_steps():
    scene = Scene(level=3, gamma0=1.0, kappa=1.0, xi=0.5)
    est = Simulation(scene).dt_stability
    # friction-only icosphere, R = 10: about 2ξ/(Γω + κω²) with ω ≈ 7.5/l² (docs/theory/numerics.md §3.1)
    assert 0.06 < est < 0.08
    sim = Simulation(scene.replace(dt=0.9 * est))
    sim.step(400)                                       # no error raised
    with pytest.warns(StabilityWarning):
        sim = Simulation(scene.replace(dt=1.5 * est))
    with pytest.raises(SolverError) as info:
        sim.step(2000)
    err = info.value
    assert err.step > 0 and err.time > 0 and "volume" in err.diagnostics
    # the state left behind is the last valid one: finite, untangled, a valid mesh
    assert np.isfinite(sim.vertices).all()
    solver.Mesh.from_arrays(np.array(sim.vertices), sim.faces)


def test_non_finite_tension_is_reported_with_step_and_time():
    class BadTension:
        is_uniform = False

        def __init__(self):
            self.calls = 0

        def evaluate(self, X, c, out):
            self.calls += 1
            out[:] = np.nan if self.calls > 5 else 1.0

    sim = Simulation(Scene(level=2, dt=0.1), tension=BadTension(), check_stability=False)
    with pytest.raises(solver.NonFiniteError) as info:
        sim.step(20)
    assert info.value.step == 5 and info.value.time == pytest.approx(0.5)
    assert np.isfinite(sim.vertices).all()


def test_terms_that_are_off_are_never_computed(monkeypatch):
    import solver.physics.terms

    def boom(*a, **k):
        raise AssertionError("bending kernel called with kappa = 0")

    monkeypatch.setattr(solver.physics.terms, "dihedral_pass", boom)
    monkeypatch.setattr(solver.physics.terms, "add_dihedral_gradient", boom)
    sim = Simulation(preset("migration", level=2, kappa=0.0))
    sim.step(5)
    assert sim._viscous is None                         # diagonal solve, no viscous operator built


def test_dt_none_uses_a_safety_fraction_of_the_estimate():
    sim = Simulation(Scene(level=2, dt_safety=0.4))
    assert sim.dt == pytest.approx(0.4 * sim.dt_stability)


@pytest.mark.parametrize("motion", ["lagrangian", "ale"])
def test_both_mesh_motions_give_the_closed_form_speed(motion):
    res = case_migration(levels=[3, 4], overrides=[f"mesh_motion={motion}"])
    speed = [r for r in res.rows if r["quantity"] == "centroid_speed"]
    assert speed[-1]["rel_error"] <= 0.01


def test_ale_keeps_the_mesh_healthy_over_two_diameters_of_travel():
    """Lagrangian vertices crowd the rear until the run flickers (t ≈ 13 τ at 642 vertices);
    ALE mesh motion carries the mesh along: the same scene runs 250 τ with the mesh unchanged."""
    scene = preset("migration", level=3)
    lag = Simulation(scene.replace(mesh_motion="lagrangian"))
    with pytest.raises(SolverError):
        lag.run(t_end=60.0)
    assert lag.time < 30.0
    sim = Simulation(scene)                               # preset: ALE
    d0 = sim.diagnostics()
    sim.run(t_end=250.0)
    d = sim.diagnostics()
    travel = d["centroid"][0] - d0["centroid"][0]
    assert travel > 2 * 2 * scene.radius * 0.98           # ≈ two diameters at 0.159 l/τ
    assert abs(travel / sim.time / migration_speed(0.4, 0.5, 10.0) - 1) < 0.01
    assert d["min_angle_deg"] > d0["min_angle_deg"] - 0.5
    assert abs(d["volume"] / d0["volume"] - 1) < 1e-4


def _centroid_rate(sim, eps=1e-4):
    """Instantaneous volume-centroid velocity d x_c/dt (central difference along v)."""
    from solver.mesh.geometry import volume_centroid
    x = np.array(sim.vertices)
    v = sim.velocities
    return (volume_centroid(x + eps * v, sim.faces) - volume_centroid(x - eps * v, sim.faces)) / (2 * eps)


def test_zero_friction_with_viscosity_uses_the_gauge_and_gives_the_xi_to_zero_limit():
    """ξ = 0, η_s = ζ_s = 1: V → Γ₁R/(3ζ_s) (docs/theory/model.md §4b), Σ A v = 0, no rotation."""
    p = np.array([0.48, 0.6, 0.64])
    errs = []
    for level in (2, 3):
        sim = Simulation(preset("migration", level=level, xi=0.0, eta_s=1.0, zeta_s=1.0, polarity=tuple(p)))
        errs.append(_centroid_rate(sim) @ p / migration_speed(0.4, 0.0, 10.0, zeta_s=1.0) - 1)
        A, v = sim.vertex_areas, sim.velocities
        assert np.abs((A[:, None] * v).sum(axis=0)).max() <= 1e-10 * np.abs(A[:, None] * v).sum()
        assert np.abs(sim.diagnostics()["angular_velocity"]).max() <= 1e-12
    assert abs(errs[-1]) < 0.02
    assert 3.5 < errs[0] / errs[1] < 4.5                      # second order


def test_viscous_membrane_co_rotates_exactly_with_a_rigid_rotation_flow():
    """Boussinesq–Scriven viscosity exerts no torque on rigid rotation (docs/theory/model.md §4d.4)."""
    omega = np.array([0.0, 0.0, 0.02])
    sim = Simulation(Scene(level=3, eta_s=1.0, zeta_s=1.0), flow=lambda x: np.cross(omega, x))
    assert np.allclose(sim.diagnostics()["angular_velocity"], omega, rtol=1e-9, atol=1e-11)


def test_viscous_speed_matches_closed_form_with_dilatational_viscosity_only_entering():
    base = preset("migration", level=3, polarity=(0.0, 0.0, 1.0))
    speeds = {}
    for eta, zeta in [(1.0, 1.0), (5.0, 1.0), (1.0, 5.0)]:
        sim = Simulation(base.replace(eta_s=eta, zeta_s=zeta))
        speeds[(eta, zeta)] = _centroid_rate(sim)[2]
    assert abs(speeds[(1.0, 1.0)] / speeds[(5.0, 1.0)] - 1) < 5e-3      # η_s drops out
    for (eta, zeta), s in speeds.items():
        assert abs(s / migration_speed(0.4, 0.5, 10.0, zeta_s=zeta) - 1) < 0.03


def test_cached_geometry_accessors_match_the_kernels():
    from solver.mesh.geometry import total_area, volume, volume_centroid
    sim = Simulation(preset("migration", level=2))
    sim.step(10)
    x = np.array(sim.vertices)
    assert np.allclose(sim.centroid, volume_centroid(x, sim.faces), rtol=0, atol=1e-12)
    assert sim.volume == pytest.approx(volume(x, sim.faces), rel=1e-14)
    assert sim.area == pytest.approx(total_area(x, sim.faces), rel=1e-14)
    assert sim.centroid[0] > 0                                   # it moved along +x
