"""The lagged sparse-factor preconditioner of the semi-implicit step (solver/stepping/semi_implicit.py).

Claims checked: the factor-preconditioned CG solves the same system as the Jacobi one (velocities agree
within the solve tolerance); a current factor with the deflation is the exact inverse (one iteration);
a factor lagged over many steps keeps the CG at a few iterations and is rebuilt when it stops doing so
(and with every new mesh after a remesh); a checkpoint saved while the factor lags resumes bitwise.
"""
import warnings

import numpy as np
import pytest

from solver import Simulation, preset
from solver.stepping import semi_implicit as si
from solver.stepping.semi_implicit import NormalStabilizer


def _sim(level=3, k=10.0, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        base = preset("migration", level=level, polarity=(0, 0, 1), **kw)
        limit = Simulation(base).dt_stability
        return Simulation(base.replace(stepper="semi-implicit", dt=k * limit), check_stability=False)


def _inputs(sim):
    v = sim._velocity().copy()
    n = sim._vertex_normals.copy()
    d = sim.scene.xi * sim._A * (1.0 + 0.3 * np.random.default_rng(0).random(sim._A.shape[0]))
    gamma = max(float(sim._gamma.max()), 0.0)
    return v, n, d, gamma


@pytest.mark.parametrize("k", [10.0, 100.0])
def test_factor_and_jacobi_cg_give_the_same_velocity(k):
    sim = _sim(k=k)
    sim.step(20)
    v, n, d, gamma = _inputs(sim)
    out = {}
    for pc in ("factor", "jacobi"):
        st = NormalStabilizer(sim.topology, sim.scene.kappa, True, rtol=1e-10, preconditioner=pc)
        out[pc] = st.correct(sim._x, sim.faces, sim._A, v, d, gamma, sim.dt, normals=n)
        assert st.last_residual <= 1e-10
    corr = np.abs(out["jacobi"] - v).max()
    assert corr > 0
    assert np.abs(out["factor"] - out["jacobi"]).max() <= 1e-7 * corr


def test_a_current_factor_is_the_exact_inverse_of_the_deflated_system():
    sim = _sim(k=30.0)
    sim.step(5)
    v, n, d, gamma = _inputs(sim)
    st = NormalStabilizer(sim.topology, sim.scene.kappa, True, rtol=1e-8)
    st.set_reference(dict(x=sim._x, normals=n, A=sim._A, d=d, gamma=gamma, dt=sim.dt))
    st._factor = si.build_factor(st._ptr, st._idx, _current_lhat(st, sim._x, n), sim._A, d, gamma, st.kappa,
                                 sim.dt, drop_tol=0.0)            # nothing dropped
    st.correct(sim._x, sim.faces, sim._A, v, d, gamma, sim.dt, normals=n)
    assert st.last_iterations <= 2 and st.last_residual <= 1e-8


def _current_lhat(st, x, n):
    t = st.topology
    data, lh = np.empty_like(st._data), np.empty_like(st._lh)
    si._cot_laplacian(x, t.edges, t.edge_opposite, st._ij, st._ji, st._dg, data)
    si._normal_laplacian_scalar(st._ptr, st._idx, data, n, lh)
    return lh


def test_a_lagged_factor_keeps_few_iterations_and_is_rebuilt_when_it_stops():
    sim = _sim(level=3, k=10.0)
    its = []
    for _ in range(150):
        sim.step(1)
        its.append(sim._stabilizer.last_iterations)
    st = sim._stabilizer
    assert np.median(its) <= 3
    assert st.factor_builds < 10                           # lagged: far fewer builds than steps
    # a factor built for a very different dt is a poor preconditioner: the CG still converges, and the
    # factor is rebuilt at the current state once the extra iterations add up
    ref = dict(st.reference, dt=st.reference["dt"] * 50)
    st.set_reference(ref)
    builds = st.factor_builds
    stale = []
    for _ in range(60):
        sim.step(1)
        assert st.last_residual <= st.rtol
        if st.factor_builds > builds:
            break
        stale.append(st.last_iterations)
    assert st.factor_builds == builds + 1 and st.reference["dt"] == sim.dt
    assert min(stale) > 6
    sim.step(1)
    assert st.last_iterations <= 3


def test_remeshing_builds_a_factor_for_each_new_mesh():
    base = preset("migration", level=3, mesh_motion="lagrangian", remesh=True, l_d=1.5, remesh_lambda=0.1,
                  polarity=(0, 0, 1))
    limit = Simulation(base).dt_stability
    sim = Simulation(base.replace(stepper="semi-implicit", dt=5 * limit), check_stability=False)
    stabilizers, built = set(), set()
    for _ in range(40):
        sim.run(t_end=sim.time + 0.5)
        st = sim._stabilizer
        stabilizers.add(id(st))
        assert st.topology is sim.topology
        if st.reference is None:                 # a remesh just made it; it builds at its first step
            continue
        assert st.reference["x"].shape == (sim.mesh.n_vertices, 3)
        assert st._factor[3].shape == (sim.mesh.n_vertices,)
        built.add(id(st))
    assert len(built) >= 3
    assert any(r.topology_changed for r in sim.remesh_history)


@pytest.mark.parametrize("lagrangian", [False, True])
def test_a_run_saved_while_the_factor_lags_resumes_bitwise(tmp_path, lagrangian):
    kw = dict(mesh_motion="lagrangian", remesh=True, l_d=1.5, remesh_lambda=0.1) if lagrangian else {}
    a = _sim(level=3, k=5.0 if lagrangian else 20.0, **kw)
    a.step(40)
    assert not np.array_equal(a._stabilizer.reference["x"], a._x)      # the factor is lagged
    path = a.save_checkpoint(tmp_path / "run")
    a.step(80)
    b = Simulation.from_checkpoint(path)
    b.step(80)
    assert np.array_equal(np.asarray(a.vertices), np.asarray(b.vertices))
    assert np.array_equal(a.velocities, b.velocities)
    assert a._stabilizer.last_iterations == b._stabilizer.last_iterations
    assert np.array_equal(a._stabilizer.reference["x"], b._stabilizer.reference["x"])


def test_unknown_preconditioner_is_named():
    sim = _sim()
    with pytest.raises(ValueError, match="preconditioner"):
        NormalStabilizer(sim.topology, 1.0, True, preconditioner="ilu")


def test_one_pass_assembly_with_face_areas_equals_the_cotangent_kernels():
    sim = _sim()
    sim.step(3)
    st = sim._stabilizer
    t = st.topology
    n = sim._vertex_normals
    si._cot_laplacian(sim._x, t.edges, t.edge_opposite, st._ij, st._ji, st._dg, st._data)
    lh = _current_lhat(st, sim._x, n)
    data = st._data.copy()
    si._assemble_with_areas(sim._x, t.edges, t.edge_opposite, t.edge_faces, sim._dbl, n, st._ij, st._ji, st._dg,
                            st._data, st._lh)
    np.testing.assert_allclose(st._data, data, rtol=0, atol=1e-13 * np.abs(data).max())
    np.testing.assert_allclose(st._lh, lh, rtol=0, atol=1e-13 * np.abs(lh).max())


def test_a_factor_that_cannot_be_built_leaves_the_jacobi_cg(monkeypatch):
    sim = _sim()
    sim.step(2)
    v, n, d, gamma = _inputs(sim)
    want = NormalStabilizer(sim.topology, sim.scene.kappa, True, rtol=1e-10, preconditioner="jacobi").correct(
        sim._x, sim.faces, sim._A, v, d, gamma, sim.dt, normals=n)

    def refuse(*args, **kwargs):
        raise RuntimeError("semi-implicit factor: a non-positive pivot")
    monkeypatch.setattr(si, "build_factor", refuse)
    st = NormalStabilizer(sim.topology, sim.scene.kappa, True, rtol=1e-10)
    got = st.correct(sim._x, sim.faces, sim._A, v, d, gamma, sim.dt, normals=n)
    assert st.preconditioner == "jacobi" and st._factor is None and st.reference is not None
    assert np.array_equal(got, want)
