"""The semi-implicit stepper (solver/stepping/semi_implicit.py) and adaptive dt (Scene.dt_control).

Claims checked: stable at ≥ 10× the explicit limit at 642 and 2562 vertices; no Δt bias on
steady migration (rigid translations are deflated); a first-order-in-Δt bias on the l = 2
relaxation rate; energy decays monotonically under passive dynamics at large Δt; the error
controller's global error scales like tol^½; the displacement controller bounds the per-step
vertex displacement.
"""
import numpy as np
import pytest

from solver import Scene, Simulation, preset
from solver.validation.analytic import migration_speed, shape_relaxation_rate
from solver.validation.cases import measure_relaxation_rate

SIGMA2 = shape_relaxation_rate(2, 1.0, 1.0, 0.5, 10.0)


def _relaxation(level=3, **kw):
    return Scene(name="relaxation", gamma0=1.0, kappa=1.0, xi=0.5, level=level, **kw)


def _speed(scene, t0=2.0, t1=10.0):
    sim = Simulation(scene, check_stability=False)
    sim.run(t_end=t0)
    c0, ta = sim.centroid[2], sim.time
    sim.run(t_end=t1)
    return sim, (sim.centroid[2] - c0) / (sim.time - ta)


def test_stabilizer_leaves_a_rigid_translation_unchanged():
    """Π deflates a_i = n_i·U: the correction of a uniform velocity field is zero."""
    sim = Simulation(preset("migration", stepper="semi-implicit"))
    U = np.array([0.3, -0.2, 0.7])
    v = np.tile(U, (sim.mesh.n_vertices, 1))
    out = sim._stabilizer.correct(sim._x, sim.faces, sim._A, v, 0.5 * sim._A, 1.4, 50 * sim.dt)
    assert np.abs(out - v).max() < 1e-12 * np.abs(U).max()


def test_stabilizer_damps_the_stiffest_mode_and_keeps_a_smooth_one():
    """At Δt = 10× the explicit limit the checkerboard mode (top eigenvector of D⁻¹L) is cut by
    ≈ 1/(1 + Δt(Γλ + κλ²)/ξ) ≈ 0.05 while the P2 shape mode keeps ≈ 1/(1 + 0.09)."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import eigsh
    sim = Simulation(preset("migration", stepper="semi-implicit"))
    st = sim._stabilizer
    x = np.asarray(sim.vertices)
    n = x / np.linalg.norm(x, axis=1)[:, None]
    dt = 10 * sim.dt_stability
    st.correct(sim._x, sim.faces, sim._A, n, 0.5 * sim._A, 1.4, dt)          # assembles L
    N = sim.mesh.n_vertices
    L = sp.csr_matrix((st._data, st._idx, st._ptr), shape=(N, N))
    dm = sp.diags(1 / np.sqrt(sim._A))
    _, vec = eigsh(dm @ L @ dm, k=1, which="LA")
    modes = {"stiff": vec[:, 0] / np.sqrt(sim._A), "p2": 0.5 * (3 * n[:, 2] ** 2 - 1)}
    kept = {}
    for name, a in modes.items():
        v = n * a[:, None]
        st._x[:] = 0.0
        st._x_prev = None
        out = st.correct(sim._x, sim.faces, sim._A, v, 0.5 * sim._A, 1.4, dt)
        kept[name] = np.linalg.norm(out) / np.linalg.norm(v)
    assert kept["stiff"] < 0.1
    assert kept["p2"] > 0.85


@pytest.mark.parametrize("level, factors", [(3, (10, 30, 100)), (4, (10, 30))])
def test_migration_is_stable_far_above_the_explicit_limit_without_speed_bias(level, factors):
    base = preset("migration", level=level, polarity=(0, 0, 1))
    limit = Simulation(base).dt_stability
    _, v_explicit = _speed(base.replace(dt=0.5 * limit), t1=6.0)
    for k in factors:
        dt = k * limit
        t0 = max(2.0, 2 * dt)
        sim, v = _speed(base.replace(stepper="semi-implicit", dt=dt), t0=t0, t1=t0 + max(4.0, 5 * dt))
        assert abs(v / v_explicit - 1) < 2e-5, k          # measured ≤ 3e-6 at 100×
        assert abs(v / migration_speed(0.4, 0.5, 10.0) - 1) < 0.01
        assert sim.diagnostics()["min_angle_deg"] > 50


@pytest.mark.parametrize("k", [10, 30])
def test_semi_implicit_is_stable_at_10242_vertices(k):
    """The finest mesh (explicit limit 3.5e-4 τ): 40 steps at k× the limit keep the shape and the
    early migration speed (explicit Euler at 2× flickers out, tests/test_extremes.py)."""
    base = preset("migration", level=5, polarity=(0, 0, 1))
    sim = Simulation(base)
    sim = Simulation(base.replace(stepper="semi-implicit", dt=k * sim.dt_stability), check_stability=False)
    sim.step(10)
    c0, t0 = sim.centroid[2], sim.time
    sim.step(30)
    v = (sim.centroid[2] - c0) / (sim.time - t0)
    assert abs(v / migration_speed(0.4, 0.5, 10.0) - 1) < 0.01
    assert sim.diagnostics()["min_angle_deg"] > 50


def test_explicit_euler_at_the_same_large_step_fails():
    """Control: the scene the semi-implicit stepper survives blows up explicitly (named error)."""
    from solver import SolverError
    base = preset("migration", level=3)
    limit = Simulation(base).dt_stability
    sim = Simulation(base.replace(dt=10 * limit), check_stability=False)
    with pytest.raises(SolverError):
        sim.run(t_end=50 * limit)


def test_relaxation_rate_bias_is_first_order_in_dt_and_energy_decays():
    """σ₂ error = spatial + c·σΔt; the differences between Δt, Δt/2, Δt/4 halve (order 1).
    The scene is passive, so the blow-up monitor also checks U^{n+1} ≤ U^n at every step."""
    base = _relaxation(3)
    limit = Simulation(base).dt_stability
    rates = []
    for k in (40, 20, 10):
        _, rate, _, _ = measure_relaxation_rate(base.replace(stepper="semi-implicit", dt=k * limit))
        rates.append(rate)
    d1, d2 = rates[1] - rates[0], rates[2] - rates[1]
    assert 1.6 < d1 / d2 < 2.4                            # first order in Δt (measured ≈ 1.9)
    # the bias is an under-estimate, ≈ −σΔt: at 10× the limit (σΔt = 0.062) within 8 %
    err10 = rates[2] / SIGMA2 - 1
    assert -0.08 < err10 < 0


def test_semi_implicit_with_viscosity_and_without_friction_keeps_the_speed():
    for visc in (dict(eta_s=1.0, zeta_s=1.0), dict(xi=0.0, eta_s=1.0, zeta_s=1.0)):
        base = preset("migration", level=3, polarity=(0, 0, 1), **visc)
        limit = Simulation(base).dt_stability
        t1 = 10.0 if base.xi > 0 else 4.0
        _, v_explicit = _speed(base.replace(dt=0.5 * limit), t1=t1)
        _, v = _speed(base.replace(stepper="semi-implicit", dt=10 * limit), t1=t1)
        assert abs(v / v_explicit - 1) < 1e-3, visc


def test_error_controller_global_error_scales_like_the_square_root_of_the_tolerance():
    """Local error ∝ h² ⇒ h ∝ tol^½ ⇒ the (first-order) bias on σ₂ ∝ tol^½: ×√10 per decade."""
    errs = []
    for tol in (1e-4, 1e-5, 1e-6):
        sim, rate, _, _ = measure_relaxation_rate(
            _relaxation(3, stepper="semi-implicit", dt_control="error", dt_tolerance=tol, dt=5.0))
        errs.append(abs(rate / SIGMA2 - 1))
        assert abs(sim.time - 1.7 / SIGMA2) < 1e-9           # the last step lands on t_end
    for a, b in zip(errs, errs[1:]):
        assert 2.0 < a / b < 4.5                              # measured 2.7, 2.8


def test_displacement_controller_bounds_the_step_and_records_its_history():
    scene = preset("migration", level=3, stepper="semi-implicit", dt_control="displacement",
                   dt_displacement=0.05, dt=5.0)
    sim = Simulation(scene)
    ell = sim._length_scale
    steps = []

    def observe(s):
        steps.append(np.asarray(s.vertices).copy())

    sim.run(t_end=12.0, observer=observe, every=1)
    hist = sim.dt_history
    assert hist.shape == (sim.step_count, 2)
    assert np.allclose(np.cumsum(hist[:, 1])[:-1], hist[1:, 0])
    assert abs(sim.time - 12.0) < 1e-12
    moves = [np.linalg.norm(b - a, axis=1).max() for a, b in zip(steps, steps[1:])]
    # the bound uses the previous step's velocity, so allow the change of |w| over one step
    assert max(moves) <= 0.05 * ell * 1.05
    assert hist[:, 1].max() <= 5.0
    assert sim.diagnostics()["dt"] == sim.dt


def test_explicit_adaptive_dt_never_exceeds_the_stability_cap():
    scene = _relaxation(3, dt_control="error", dt_tolerance=1e-3, dt=5.0)
    sim = Simulation(scene)
    sim.run(t_end=3.0)
    assert sim.dt_history[:, 1].max() <= scene.dt_safety * sim.dt_stability * (1 + 1e-12)


def test_bad_stepper_fields_are_named():
    with pytest.raises(ValueError, match="stepper"):
        Scene(stepper="implicit")
    with pytest.raises(ValueError, match="dt_control"):
        Scene(dt_control="auto")
    with pytest.raises(ValueError, match="dt_tolerance"):
        Scene(dt_tolerance=0.0)
    with pytest.raises(ValueError, match="dt_displacement"):
        Scene(dt_displacement=float("nan"))
    with pytest.raises(ValueError, match="semi-implicit"):
        preset("poiseuille", stepper="semi-implicit")


def test_semi_implicit_with_remeshing_rebuilds_the_stabilizer():
    """Lagrangian vertices + remeshing at 5× the explicit limit: the stabilizer follows every new mesh
    (it is rebuilt with the topology) and the run stays healthy at the closed-form speed."""
    base = preset("migration", level=3, mesh_motion="lagrangian", remesh=True, l_d=1.5, remesh_lambda=0.1,
                  polarity=(0, 0, 1))
    limit = Simulation(base).dt_stability
    sim = Simulation(base.replace(stepper="semi-implicit", dt=5 * limit), check_stability=False)
    sim.run(t_end=2.0)
    c0, t0 = sim.centroid[2], sim.time
    sim.run(t_end=30.0)
    changed = [r for r in sim.remesh_history if r.topology_changed]
    assert len(changed) >= 3
    assert sim._stabilizer.topology is sim.topology
    # Lagrangian vertices remeshed at l_d = 1.5 are 2 % slow with either stepper (explicit at 0.5×: −2.01 %,
    # semi-implicit at 5×: −2.12 %): a spatial error, not the stepper's
    assert abs((sim.centroid[2] - c0) / (sim.time - t0) / migration_speed(0.4, 0.5, 10.0) - 1) < 0.03
    assert sim.diagnostics()["min_angle_deg"] > 20
