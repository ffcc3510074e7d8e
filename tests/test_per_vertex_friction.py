"""Per-vertex friction ζ_i = ξ_i A_i in every friction path, and the stabilizer's per-vertex normal stiffness."""
from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy.sparse as sp

import solver
from solver.mesh import geometry as geo
from solver.mesh.mesh import icosphere
from solver.physics.dissipation import VelocitySolver, ViscousOperator
from solver.stepping.semi_implicit import NormalStabilizer


def _rough(level, seed=0, noise=1e-3):
    m = icosphere(level, 10.0)
    rng = np.random.default_rng(seed)
    x = m.vertices * (1.0 + noise * rng.standard_normal(m.vertices.shape[0]))[:, None]
    return m, x


def _nonuniform_zeta(A, seed=1):
    """ζ_i = ξ_i A_i with ξ_i varying by a factor 20 over the surface (contact friction on a patch)."""
    rng = np.random.default_rng(seed)
    return A * (0.05 + rng.random(A.shape[0]))


def test_friction_velocity_is_force_over_zeta_per_vertex():
    m, x = _rough(3)
    rng = np.random.default_rng(2)
    F = rng.standard_normal(x.shape)
    A = np.full(x.shape[0], 0.7) + rng.random(x.shape[0])
    zeta = _nonuniform_zeta(A)
    v = np.empty_like(F)
    geo.friction_velocity(F, zeta, v)
    np.testing.assert_allclose(v * zeta[:, None], F, rtol=4e-16, atol=0)
    # a scene's scalar ξ: ζ = ξA gives the bits of the former F_i · (1 / (ξ A_i))
    xi = 0.37
    geo.friction_velocity(F, xi * A, v)
    assert np.array_equal(v, F * (1.0 / (xi * A))[:, None])


@pytest.mark.parametrize("pre, level", [("ssor", 3), ("jacobi", 3), ("mg", 4)])
def test_viscous_solve_with_nonuniform_zeta_satisfies_the_discrete_system(pre, level):
    m, x = _rough(level)
    op = ViscousOperator(m.topology, 1.0, 0.5)
    op.assemble_from_vertices(x)
    A = op.vertex_areas()
    zeta = _nonuniform_zeta(A)
    rng = np.random.default_rng(3)
    b = A[:, None] * rng.standard_normal(x.shape)
    rtol = 1e-10
    res = VelocitySolver(op, rtol=rtol, preconditioner=pre).solve(b, zeta)
    assert res.converged and res.rel_residual <= rtol
    system = op.to_scipy() + sp.diags(np.repeat(zeta, 3))      # (Z + K), Z = diag(ζ) ⊗ I3
    r = b.reshape(-1) - system @ res.v.reshape(-1)
    assert np.linalg.norm(r) <= 1.01 * rtol * np.linalg.norm(b)
    # not the uniform-friction answer: the per-vertex ζ matters
    uni = VelocitySolver(op, rtol=rtol, preconditioner=pre).solve(b, zeta.mean() / A.mean() * A)
    assert np.abs(uni.v - res.v).max() > 1e-3 * np.abs(res.v).max()


def test_friction_on_part_of_the_surface_needs_no_gauge():
    m, x = _rough(3)
    op = ViscousOperator(m.topology, 1.0, 1.0)
    op.assemble_from_vertices(x)
    A = op.vertex_areas()
    zeta = np.where(x[:, 2] < -5.0, 0.5 * A, 0.0)             # a contact patch at the bottom only
    assert 0 < np.count_nonzero(zeta) < zeta.shape[0]
    b = A[:, None] * np.random.default_rng(4).standard_normal(x.shape)
    res = VelocitySolver(op, preconditioner="ssor").solve(b, zeta)
    assert res.converged
    system = op.to_scipy() + sp.diags(np.repeat(zeta, 3))
    assert np.linalg.norm(b.reshape(-1) - system @ res.v.reshape(-1)) <= 1.01e-10 * np.linalg.norm(b)


def test_bad_zeta_is_named():
    m, x = _rough(2)
    op = ViscousOperator(m.topology, 1.0, 1.0)
    op.assemble_from_vertices(x)
    A = op.vertex_areas()
    s = VelocitySolver(op)
    b = np.zeros_like(x)
    with pytest.raises(ValueError, match=r"zeta\[3\] = -1"):
        s.solve(b, np.where(np.arange(A.shape[0]) == 3, -1.0, A))
    with pytest.raises(ValueError, match="zeta"):
        s.solve(b, A[:-1])


def test_simulation_velocity_is_the_solve_with_zeta_xi_a():
    sim = solver.Simulation(solver.preset("migration", level=3, eta_s=1.0, zeta_s=1.0))
    sim.step(3)
    v = np.asarray(sim.velocities)
    op = sim._viscous
    system = op.to_scipy() + sp.diags(np.repeat(sim.scene.xi * sim._A, 3))
    r = sim._forces.reshape(-1) - system @ v.reshape(-1)
    assert np.linalg.norm(r) <= 1.01 * sim.scene.solve_rtol * np.linalg.norm(sim._forces)


# -- the stabilizer's per-vertex normal stiffness -------------------------------------------

def _stabilizer_state():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = solver.Simulation(solver.preset("migration", level=2, stepper="semi-implicit", dt=2.0))
    sim.step(2)
    v = np.asarray(sim.velocities) + 0.05 * np.random.default_rng(5).standard_normal(sim._x.shape)
    return sim, v


def _dense_stabilized_normal_velocity(st, n, A, d, k, gamma, kappa, dt, ae):
    """a solving (d + dt (Π'ᵀ S̃ Π' + diag k)) a = d a_e, S̃ = Γ L̂ + κ L̂ D⁻¹ L̂, Π' = I − T G⁻¹ Tᵀ diag(d')
    with d' = d + dt k, written out densely (the documented system of NormalStabilizer.correct)."""
    N = A.shape[0]
    lh = sp.csr_matrix((st._lh, st._idx, st._ptr), shape=(N, N)).toarray()
    S = gamma * lh + kappa * lh @ np.diag(1.0 / A) @ lh
    dp = d + dt * k
    T = n                                                        # T_i = n_iᵀ: normal parts of translations
    G = T.T @ (dp[:, None] * T)
    P = np.eye(N) - T @ np.linalg.solve(G, T.T) @ np.diag(dp)
    M = np.diag(d + dt * k) + dt * P.T @ S @ P
    return np.linalg.solve(M, d * ae)


@pytest.mark.parametrize("pre", ["factor", "jacobi"])
def test_extra_stiffness_enters_the_stabilized_system_as_the_linear_algebra_says(pre):
    sim, v = _stabilizer_state()
    n, A, x = sim._vertex_normals, sim._A, sim._x
    d = sim.scene.xi * A
    dt, gamma = 2.0, 1.3
    k = 0.4 * np.where(x[:, 2] < 0.0, 1.0, 0.0) * (1.0 + np.random.default_rng(6).random(A.shape[0]))
    st = NormalStabilizer(sim.topology, sim.scene.kappa, True, rtol=1e-12, preconditioner=pre)
    w = st.correct(x, sim.faces, A, v, d, gamma, dt, normals=n, extra_stiffness=k)
    ae = np.einsum("ij,ij->i", v, n)
    want = _dense_stabilized_normal_velocity(st, n, A, d, k, gamma, sim.scene.kappa, dt, ae)
    got = np.einsum("ij,ij->i", w, n)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9 * np.abs(want).max())
    # only the normal component changes; the stiffness slows the normal motion where it acts
    np.testing.assert_allclose(w - got[:, None] * n, v - ae[:, None] * n, rtol=0, atol=1e-12 * np.abs(v).max())
    free = NormalStabilizer(sim.topology, sim.scene.kappa, True, rtol=1e-12, preconditioner=pre).correct(
        x, sim.faces, A, v, d, gamma, dt, normals=n)
    a_free = np.einsum("ij,ij->i", free, n)
    stiff = k > 0
    assert np.linalg.norm(got[stiff]) < np.linalg.norm(a_free[stiff])


def test_no_extra_stiffness_and_zero_stiffness_systems_agree_and_none_keeps_the_bits():
    sim, v = _stabilizer_state()
    n, A, x = sim._vertex_normals, sim._A, sim._x
    d = sim.scene.xi * A
    mk = lambda: NormalStabilizer(sim.topology, sim.scene.kappa, True, rtol=1e-12)      # noqa: E731
    base = mk().correct(x, sim.faces, A, v, d, 1.3, 2.0, normals=n)
    none = mk().correct(x, sim.faces, A, v, d, 1.3, 2.0, normals=n, extra_stiffness=None)
    zero = mk().correct(x, sim.faces, A, v, d, 1.3, 2.0, normals=n, extra_stiffness=np.zeros_like(A))
    assert np.array_equal(base, none)
    np.testing.assert_allclose(zero, base, rtol=0, atol=1e-10 * np.abs(base).max())
    with pytest.raises(ValueError, match="extra_stiffness"):
        mk().correct(x, sim.faces, A, v, d, 1.3, 2.0, normals=n, extra_stiffness=-np.ones_like(A))
