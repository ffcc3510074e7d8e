"""The scalar-L̂ CG of the semi-implicit step against the field form it replaced (same system)."""
from __future__ import annotations

import warnings

import numpy as np
import pytest

import solver
import solver.stepping.semi_implicit as si


def _state(level=3, kappa=1.0):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = solver.preset("migration", level=level, kappa=kappa)
        dts = solver.Simulation(sc).dt_stability
        sim = solver.Simulation(sc.replace(stepper="semi-implicit", dt=10 * dts), check_stability=False)
    sim.step(5)
    st = sim._stabilizer
    n, A = sim._vertex_normals, sim._A
    d = sc.xi * A * (1.0 + 0.3 * np.random.default_rng(0).random(A.shape[0]))   # not proportional to A
    return st, n, A, d, 10 * dts


@pytest.mark.parametrize("kappa,gamma", [(1.0, 1.5), (0.0, 1.2), (2.0, 0.0)])
def test_scalar_operator_and_diagonal_equal_the_field_form(kappa, gamma):
    st, n, A, d, dt = _state(kappa=kappa)
    N = A.shape[0]
    si._deflation(n, d, st._G)
    rho, lhat_diag, work = np.empty(N), np.empty(N), np.empty((N, 3))
    si._normal_laplacian(st._ptr, st._idx, st._data, n, rho, work, lhat_diag)
    si._normal_laplacian_scalar(st._ptr, st._idx, st._data, n, st._lh)
    a = np.random.default_rng(1).standard_normal(N)
    w = [np.empty(N) for _ in range(3)]
    field = np.empty(N)
    fs = si.FieldSystem(st._ptr, st._idx, st._data, n, rho, A, d, st._G, gamma, kappa, dt)
    si._operator(fs, a, si.FieldWork(*[np.empty(N) for _ in range(4)], *w, np.empty((N, 3)), np.empty((N, 3))),
                 field)
    scalar = np.empty(N)
    ns = si.NormalSystem(st._ptr, st._idx, st._lh, n, A, d, st._G, gamma, kappa, dt)
    aq = si._apply_scalar(ns, a, *si._deflation_rhs(n, d, st._G, a), *w, scalar)
    np.testing.assert_allclose(scalar, field, rtol=0, atol=1e-13 * np.abs(field).max())
    assert aq == pytest.approx(a @ field, rel=1e-12)
    diag_field = np.empty(N)
    si._stabilizer_diagonal(st._ptr, st._idx, st._data, n, A, lhat_diag, gamma, kappa, diag_field)
    diag_scalar = np.empty(N)
    si._scalar_diagonal(st._ptr, st._idx, st._lh, A, gamma, kappa, d, dt, diag_scalar)
    np.testing.assert_allclose(diag_scalar, d + dt * diag_field, rtol=1e-13)


def test_scalar_cg_takes_the_same_iterates_as_the_field_cg():
    st, n, A, d, dt = _state()
    N = A.shape[0]
    si._deflation(n, d, st._G)
    rho, lhat_diag = np.empty(N), np.empty(N)
    si._normal_laplacian(st._ptr, st._idx, st._data, n, rho, np.empty((N, 3)), lhat_diag)
    si._normal_laplacian_scalar(st._ptr, st._idx, st._data, n, st._lh)
    diag = np.empty(N)
    si._scalar_diagonal(st._ptr, st._idx, st._lh, A, 1.5, 1.0, d, dt, diag)
    b = d * np.random.default_rng(2).standard_normal(N)
    x_field, x_scalar = np.zeros(N), np.zeros(N)
    fs = si.FieldSystem(st._ptr, st._idx, st._data, n, rho, A, d, st._G, 1.5, 1.0, dt)
    it_f, rel_f = si._pcg(fs, diag, b, x_field,
                          si.FieldWork(*[np.empty(N) for _ in range(7)], np.empty((N, 3)), np.empty((N, 3))), 1e-8, 2000)
    ns = si.NormalSystem(st._ptr, st._idx, st._lh, n, A, d, st._G, 1.5, 1.0, dt)
    it_s, rel_s = si._pcg_normal(ns, False, st._no_factor, diag, b, x_scalar,
                                 si.NormalWork(*[np.empty(N) for _ in range(9)]), 1e-8, 2000)
    assert it_s == it_f and rel_s <= 1e-8 and rel_f <= 1e-8
    np.testing.assert_allclose(x_scalar, x_field, rtol=0, atol=1e-10 * np.abs(x_field).max())
