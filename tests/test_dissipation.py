"""Physics tests of the P1 Boussinesq–Scriven viscosity operator and the velocity solver."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from solver.physics.dissipation import (CGConvergenceError, ViscousOperator, VelocitySolver,
                                rigid_motion_basis, vertex_areas_from_corners)
from solver.mesh.mesh import icosphere, periodic_patch


# ------------------------------------------------------------------------------------------
# helpers
# ------------------------------------------------------------------------------------------

def jittered_sphere(level=2, radius=2.0, seed=0, radial=0.03, tangential=0.05):
    """Icosphere with random radial and tangential noise (fractions of radius / mean edge)."""
    m = icosphere(level, radius)
    rng = np.random.default_rng(seed)
    x = m.vertices
    nrm = x / np.linalg.norm(x, axis=1, keepdims=True)
    t = rng.standard_normal(x.shape)
    t -= np.sum(t * nrm, axis=1, keepdims=True) * nrm
    h = m.edge_lengths().mean()
    x = x * (1 + radial * rng.standard_normal((len(x), 1))) + tangential * h * t
    return m, np.ascontiguousarray(x)


def assembled(mesh, x, eta, zeta):
    op = ViscousOperator(mesh.topology, eta, zeta)
    op.assemble(mesh.corner_positions(x))
    return op


def reference_dissipation(corners, faces, v, eta, zeta):
    """Σ_T R_T straight from the definition D = ½(P G + Gᵀ P), G = Σ_a v_a g_aᵀ (plain numpy)."""
    p0, p1, p2 = corners[:, 0], corners[:, 1], corners[:, 2]
    cr = np.cross(p1 - p0, p2 - p0)
    area = 0.5 * np.linalg.norm(cr, axis=1)
    n = cr / (2 * area[:, None])
    grads = []
    for a, b, c in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        grads.append(0.5 * np.cross(n, corners[:, c] - corners[:, b]) / area[:, None])
    g = np.stack(grads, axis=1)                                   # (F, 3 corners, 3)
    G = np.einsum("fai,faj->fij", v[faces], g)
    P = np.eye(3)[None] - n[:, :, None] * n[:, None, :]
    D = 0.5 * (P @ G + np.transpose(G, (0, 2, 1)) @ P)
    trD = np.trace(D, axis1=1, axis2=2)
    R = area * (eta * np.sum(D * D, axis=(1, 2)) + 0.5 * (zeta - eta) * trD ** 2)
    return R.sum()


def mass(areas):
    return sp.diags(np.repeat(areas, 3))


def m_project_out(v, basis, areas):
    """v - N (Nᵀ M N)⁻¹ Nᵀ M v  (v flat (3N,), basis (3N, k))."""
    w = np.repeat(areas, 3)
    return v - basis @ np.linalg.solve(basis.T @ (w[:, None] * basis), basis.T @ (w * v))


# ------------------------------------------------------------------------------------------
# the operator
# ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("eta,zeta", [(1.3, 0.7), (1.0, 0.0), (0.4, 2.5)])
def test_quadratic_form_equals_element_dissipation(eta, zeta):
    m, x = jittered_sphere(2, seed=1)
    op = assembled(m, x, eta, zeta)
    K = op.to_scipy().tocsr()
    rng = np.random.default_rng(2)
    for _ in range(3):
        v = rng.standard_normal((m.n_vertices, 3))
        ref = reference_dissipation(m.corner_positions(x), m.faces, v, eta, zeta)
        vkv = v.ravel() @ (K @ v.ravel())
        assert vkv == pytest.approx(2 * ref, rel=1e-12)
        assert op.dissipation(v) == pytest.approx(ref, rel=1e-12)
        kv = K @ v.ravel()
        np.testing.assert_allclose(op.matvec(v).ravel(), kv, rtol=0, atol=1e-13 * np.abs(kv).max())


def test_periodic_patch_uses_corner_shifts():
    """Non-flat periodic patch: K from the shifted corners still equals 2 Σ R_T, and a uniform
    translation (the same velocity at every copy of a vertex) costs nothing."""
    rng = np.random.default_rng(4)
    p = periodic_patch(6.0, 10.4, 6, 12, jitter=0.2, rng=rng)
    x = p.vertices.copy()
    x[:, 2] = 0.3 * rng.standard_normal(p.n_vertices)
    op = ViscousOperator(p.topology, 1.1, 0.6)
    op.assemble(p.corner_positions(x))
    v = rng.standard_normal((p.n_vertices, 3))
    ref = reference_dissipation(p.corner_positions(x), p.faces, v, 1.1, 0.6)
    assert op.dissipation(v) == pytest.approx(ref, rel=1e-12)
    k_norm = np.abs(op.blocks).max()
    for c in range(3):
        t = np.zeros((p.n_vertices, 3))
        t[:, c] = 1.0
        assert np.abs(op.matvec(t)).max() < 1e-13 * k_norm
    # the vertex-based assembly path gives the same matrix
    blocks = op.blocks.copy()
    op.assemble_from_vertices(x, p.face_shifts)
    np.testing.assert_array_equal(op.blocks, blocks)


def test_symmetric_psd_with_exactly_six_rigid_zero_modes():
    m, x = jittered_sphere(2, seed=3)
    op = assembled(m, x, 1.0, 0.8)
    K = op.to_scipy().toarray()
    assert np.array_equal(K, K.T)                                 # bitwise symmetric by construction
    ev = np.linalg.eigvalsh(K)
    assert ev[0] > -1e-13 * ev[-1]
    n_zero = int(np.sum(ev < 1e-10 * ev[-1]))
    assert n_zero == 6
    assert ev[6] > 1e-8 * ev[-1]                                  # a clear gap above round-off
    areas = op.vertex_areas()
    basis = rigid_motion_basis(x, areas).reshape(-1, 6)
    res = K @ basis
    assert np.abs(res).max() < 1e-13 * ev[-1] * np.abs(basis).max()
    # net force and torque of K v vanish for any v (internal viscous forces)
    v = np.random.default_rng(5).standard_normal(K.shape[0])
    f = (K @ v).reshape(-1, 3)
    scale = np.abs(f).sum() * np.abs(x).max()
    assert np.abs(f.sum(axis=0)).max() < 1e-12 * np.abs(f).sum()
    assert np.abs(np.cross(x, f).sum(axis=0)).max() < 1e-12 * scale


def test_zero_dilatational_viscosity_adds_uniform_scaling_mode():
    m, x = jittered_sphere(2, seed=6)
    op = assembled(m, x, 1.0, 0.0)
    K = op.to_scipy().toarray()
    ev = np.linalg.eigvalsh(K)
    assert int(np.sum(ev < 1e-10 * ev[-1])) == 7
    areas = op.vertex_areas()
    c = areas @ x / areas.sum()
    scaling = (x - c).ravel()
    assert np.abs(K @ scaling).max() < 1e-13 * ev[-1] * np.abs(scaling).max()
    # with zeta_s > 0 the same field costs zeta_s (tr D)²/2 · area = 2 zeta_s A_total
    op2 = assembled(m, x, 1.0, 0.5)
    assert op2.dissipation(x - c) == pytest.approx(2 * 0.5 * areas.sum(), rel=1e-12)


def test_diagonal_blocks_and_vertex_areas():
    m, x = jittered_sphere(1, seed=7)
    op = assembled(m, x, 0.9, 1.4)
    K = op.to_scipy().toarray()
    d = op.diagonal_blocks()
    for i in range(m.n_vertices):
        np.testing.assert_array_equal(d[i], K[3 * i:3 * i + 3, 3 * i:3 * i + 3])
    areas = op.vertex_areas()
    np.testing.assert_allclose(areas, vertex_areas_from_corners(m.faces, m.corner_positions(x), m.n_vertices),
                               rtol=1e-14)
    assert areas.sum() == pytest.approx(op.face_area.sum(), rel=1e-14)


@pytest.mark.parametrize("kind", ["shear_y", "shear_x", "compress_x"])
def test_flat_patch_matches_continuum_stokes_operator_second_order(kind):
    """−K v ≈ A_i [eta ∇²v + zeta ∇(∇·v)] on a flat periodic patch, error O(h²)."""
    eta, zeta = 1.3, 0.4
    lx, ly = 12.2, 21.1
    errs = []
    for nx in (8, 16, 32):
        p = periodic_patch(lx, ly, nx, 2 * nx)
        op = ViscousOperator(p.topology, eta, zeta)
        op.assemble(p.corner_positions())
        areas = op.vertex_areas()
        xv, yv = p.vertices[:, 0], p.vertices[:, 1]
        v = np.zeros((p.n_vertices, 3))
        if kind == "shear_y":        # v = (sin ky, 0, 0): force eta v''
            k = 2 * np.pi / ly
            v[:, 0] = np.sin(k * yv)
            comp, coef = 0, eta
        elif kind == "shear_x":      # v = (0, sin kx, 0)
            k = 2 * np.pi / lx
            v[:, 1] = np.sin(k * xv)
            comp, coef = 1, eta
        else:                        # v = (sin kx, 0, 0): force (eta + zeta) v''
            k = 2 * np.pi / lx
            v[:, 0] = np.sin(k * xv)
            comp, coef = 0, eta + zeta
        exact = -coef * k ** 2 * v[:, comp]
        f = -op.matvec(v)
        errs.append(np.abs(f[:, comp] / areas - exact).max() / (coef * k ** 2))
        other = [c for c in range(3) if c != comp]
        assert np.abs(f[:, other]).max() < 1e-10 * np.abs(f[:, comp]).max()
    errs = np.array(errs)
    assert errs[-1] < 3e-3
    order = np.log2(errs[:-1] / errs[1:])
    assert np.all((order > 1.8) & (order < 2.2)), order


# ------------------------------------------------------------------------------------------
# the solver
# ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("pre", ["ssor", "jacobi"])
def test_pcg_matches_direct_solve_and_warm_start(pre):
    m, x = jittered_sphere(3, radius=10.0, seed=8, radial=0.01, tangential=0.05)
    op = assembled(m, x, 1.0, 0.6)
    areas = op.vertex_areas()
    rng = np.random.default_rng(9)
    b = areas[:, None] * rng.standard_normal((m.n_vertices, 3))
    solver = VelocitySolver(op, preconditioner=pre)
    for xi in (0.5, 5.0, 0.01):
        ref = spla.spsolve((xi * mass(areas) + op.to_scipy()).tocsc(), b.ravel()).reshape(-1, 3)
        res = solver.solve(b, xi * areas, areas=areas)
        assert res.converged and res.rel_residual <= 1e-10
        assert np.linalg.norm(res.v - ref) <= 1e-9 * np.linalg.norm(ref)
        warm = solver.solve(b, xi * areas, areas=areas, x0=ref)
        assert warm.iterations <= 1
        assert np.linalg.norm(warm.v - ref) <= 1e-9 * np.linalg.norm(ref)
    # in-place output, warm start from the previous answer
    out = res.v.copy()
    again = solver.solve(b, 0.01 * areas, areas=areas, x0=out, out=out)
    assert again.v is out and again.iterations <= 1


@pytest.mark.parametrize("pre", ["ssor", "jacobi"])
def test_pcg_on_periodic_patch(pre):
    rng = np.random.default_rng(10)
    p = periodic_patch(12.2, 21.1, 12, 24, jitter=0.2, rng=rng)
    op = ViscousOperator(p.topology, 1.0, 1.0)
    op.assemble(p.corner_positions())
    areas = op.vertex_areas()
    b = rng.standard_normal((p.n_vertices, 3))
    res = VelocitySolver(op, preconditioner=pre).solve(b, 0.3 * areas, areas=areas)
    ref = spla.spsolve((0.3 * mass(areas) + op.to_scipy()).tocsc(), b.ravel()).reshape(-1, 3)
    assert res.converged
    assert np.linalg.norm(res.v - ref) <= 1e-9 * np.linalg.norm(ref)
    # no z coupling on a flat patch: normal motion feels only friction
    np.testing.assert_allclose(res.v[:, 2], b[:, 2] / (0.3 * areas), rtol=1e-9)


@pytest.mark.parametrize("pre", ["ssor", "jacobi"])
def test_rigid_gauge_is_the_zero_friction_limit(pre):
    # milder radial noise than elsewhere: strong noise makes nearly flat vertex stars whose
    # near-flex modes (7th eigenvalue ~1e-7 of the largest) slow the xi -> 0 convergence
    m, x = jittered_sphere(2, seed=11, radial=0.01)
    op = assembled(m, x, 1.0, 0.8)
    areas = op.vertex_areas()
    K = op.to_scipy().tocsr()
    basis = rigid_motion_basis(x, areas).reshape(-1, 6)
    rng = np.random.default_rng(12)
    b = rng.standard_normal(3 * m.n_vertices)
    b -= basis @ np.linalg.solve(basis.T @ basis, basis.T @ b)    # zero net force and torque
    res = VelocitySolver(op, preconditioner=pre).solve(b.reshape(-1, 3), 0.0 * areas, areas=areas,
                                                       gauge="rigid", positions=x)
    assert res.converged
    v = res.v
    assert np.linalg.norm(K @ v.ravel() - b) <= 1e-9 * np.linalg.norm(b)
    speed = np.linalg.norm(v, axis=1)
    assert np.abs(areas @ v).max() <= 1e-10 * (areas @ speed)                       # Σ A v = 0
    c = areas @ x / areas.sum()
    lever = np.linalg.norm(x - c, axis=1)
    assert np.abs(areas @ np.cross(x - c, v)).max() <= 1e-10 * (areas @ (lever * speed))  # Σ A x×v = 0
    assert np.abs(areas @ np.cross(x, v)).max() <= 1e-10 * (areas @ (np.linalg.norm(x, axis=1) * speed))
    # xi -> 0+: the friction solution tends to the gauge solution linearly in xi
    # (it satisfies Nᵀ M v = 0 exactly for consistent b); Richardson removes the O(xi) term.
    def friction(xi):
        return spla.spsolve((K + xi * mass(areas)).tocsc(), b)
    xi = 1e-8
    v1, v2 = friction(xi), friction(2 * xi)
    e1 = np.linalg.norm(m_project_out(v1, basis, areas) - v.ravel()) / np.linalg.norm(v)
    e2 = np.linalg.norm(m_project_out(v2, basis, areas) - v.ravel()) / np.linalg.norm(v)
    assert e1 < 1e-5 and 1.9 < e2 / e1 < 2.1
    extrap = m_project_out(2 * v1 - v2, basis, areas)
    assert np.linalg.norm(extrap - v.ravel()) <= 1e-8 * np.linalg.norm(v)
    # an inconsistent b (net force) is projected onto the range first
    b_bad = b.reshape(-1, 3) + np.array([1.0, -2.0, 0.5])
    res2 = VelocitySolver(op, preconditioner=pre).solve(b_bad, 0.0 * areas, areas=areas, gauge="rigid", positions=x)
    assert res2.converged
    assert np.linalg.norm(res2.v - v) <= 1e-8 * np.linalg.norm(v)


@pytest.mark.parametrize("pre", ["ssor", "jacobi"])
def test_planar_gauge(pre):
    rng = np.random.default_rng(13)
    p = periodic_patch(6.0, 10.4, 8, 16, jitter=0.2, rng=rng)
    op = ViscousOperator(p.topology, 1.0, 0.5)
    op.assemble(p.corner_positions())
    areas = op.vertex_areas()
    K = op.to_scipy().tocsr()
    ev = np.linalg.eigvalsh(K.toarray())
    assert int(np.sum(ev < 1e-10 * ev[-1])) == p.n_vertices + 2       # all z fields + x, y shifts
    b = rng.standard_normal((p.n_vertices, 3))
    b[:, 2] = 0.0
    b[:, :2] -= b[:, :2].mean(axis=0)
    res = VelocitySolver(op, preconditioner=pre).solve(b, 0.0 * areas, areas=areas, gauge="planar")
    assert res.converged
    v = res.v
    assert np.all(v[:, 2] == 0.0)
    assert np.abs(areas @ v).max() <= 1e-10 * (areas @ np.linalg.norm(v, axis=1))
    assert np.linalg.norm(K @ v.ravel() - b.ravel()) <= 1e-9 * np.linalg.norm(b)
    ref = spla.spsolve((K + 1e-8 * mass(areas)).tocsc(), b.ravel()).reshape(-1, 3)
    assert np.linalg.norm(ref - v) <= 1e-6 * np.linalg.norm(v)


def test_non_convergence_is_reported_and_bad_input_rejected():
    m, x = jittered_sphere(2, seed=14)
    op = assembled(m, x, 1.0, 1.0)
    areas = op.vertex_areas()
    b = areas[:, None] * np.random.default_rng(15).standard_normal((m.n_vertices, 3))
    solver = VelocitySolver(op)
    res = solver.solve(b, 0.5 * areas, areas=areas, maxiter=2)
    assert not res.converged and res.iterations == 2 and res.rel_residual > 1e-10
    with pytest.raises(CGConvergenceError) as info:
        solver.solve(b, 0.5 * areas, areas=areas, maxiter=2, raise_on_failure=True)
    assert info.value.result.iterations == 2
    # NaN input: reported, and the reused buffers do not poison the next solve
    bad = b.copy()
    bad[3, 1] = np.nan
    assert not solver.solve(bad, 0.5 * areas, areas=areas).converged
    good = solver.solve(b, 0.5 * areas, areas=areas)
    ref = spla.spsolve((0.5 * mass(areas) + op.to_scipy()).tocsc(), b.ravel()).reshape(-1, 3)
    assert good.converged and np.linalg.norm(good.v - ref) <= 1e-9 * np.linalg.norm(ref)
    # zero right-hand side
    zero = solver.solve(np.zeros_like(b), 0.5 * areas, areas=areas, x0=ref)
    assert zero.converged and np.all(zero.v == 0.0)
    with pytest.raises(ValueError):
        solver.solve(b, 0.0 * areas, areas=areas)                     # xi = 0 needs a gauge
    with pytest.raises(ValueError):
        solver.solve(b, 0.0 * areas, areas=areas, gauge="rigid")      # ... and positions
    op0 = assembled(m, x, 1.0, 0.0)
    with pytest.raises(ValueError):
        VelocitySolver(op0).solve(b, 0.0 * areas, areas=areas, gauge="rigid", positions=x)
    with pytest.raises(ValueError):
        ViscousOperator(m.topology, -1.0, 1.0)


# ------------------------------------------------------------------------------------------
# vertex ordering (reverse Cuthill–McKee inside the operator)
# ------------------------------------------------------------------------------------------

def test_auto_ordering_picks_rcm_only_for_large_meshes():
    from solver.physics.dissipation import RCM_MIN_VERTICES
    small, large = icosphere(3, 10.0), icosphere(5, 10.0)
    assert small.n_vertices < RCM_MIN_VERTICES <= large.n_vertices
    assert ViscousOperator(small.topology, 1.0, 1.0).ordering == "natural"
    op = ViscousOperator(large.topology, 1.0, 1.0)
    assert op.ordering == "rcm" and np.array_equal(np.sort(op.perm), np.arange(large.n_vertices))
    # RCM narrows the bandwidth of the block pattern
    rows = np.repeat(np.arange(op.n_vertices), np.diff(op.ptr))
    natural = large.topology
    rows0 = np.repeat(np.arange(op.n_vertices), np.diff(natural.neighbor_ptr))
    assert np.abs(op.idx - rows).max() < 0.2 * np.abs(natural.neighbor_idx - rows0).max()
    with pytest.raises(ValueError, match="ordering"):
        ViscousOperator(small.topology, 1.0, 1.0, ordering="metis")


@pytest.mark.parametrize("xi,gauge", [(0.5, None), (0.0, "rigid")])
def test_rcm_ordering_gives_the_same_operator_and_velocities_within_the_solve_tolerance(xi, gauge):
    m, x = jittered_sphere(3, radius=10.0, seed=21, radial=0.005, tangential=0.05)
    nat = ViscousOperator(m.topology, 1.0, 1.0, ordering="natural")
    rcm = ViscousOperator(m.topology, 1.0, 1.0, ordering="rcm")
    for op in (nat, rcm):
        op.assemble_from_vertices(x)
    K = nat.to_scipy().tocsr()
    scale = abs(K).max()
    assert abs(rcm.to_scipy().tocsr() - K).max() <= 1e-13 * scale          # same matrix, entries summed in another order
    np.testing.assert_allclose(rcm.diagonal_blocks(), nat.diagonal_blocks(), rtol=0, atol=1e-13 * scale)
    np.testing.assert_allclose(rcm.face_area, nat.face_area, rtol=1e-14)
    areas = nat.vertex_areas()
    np.testing.assert_allclose(rcm.vertex_areas(), areas, rtol=1e-14)
    rng = np.random.default_rng(22)
    v = rng.standard_normal((m.n_vertices, 3))
    np.testing.assert_allclose(rcm.matvec(v), nat.matvec(v), rtol=0, atol=1e-12 * np.abs(nat.matvec(v)).max())
    assert rcm.dissipation(v) == pytest.approx(nat.dissipation(v), rel=1e-12)
    b = areas[:, None] * rng.standard_normal((m.n_vertices, 3))
    rtol = 1e-10
    kw = dict(gauge=gauge, positions=x) if gauge else {}
    r_nat = VelocitySolver(nat, rtol=rtol).solve(b, xi * areas, areas=areas, **kw)
    x0 = r_nat.v + 1e-3 * rng.standard_normal(b.shape)
    out = np.empty_like(b)
    r_rcm = VelocitySolver(rcm, rtol=rtol).solve(b, xi * areas, areas=areas, x0=x0, out=out, **kw)
    assert r_nat.converged and r_rcm.converged and r_rcm.v is out
    # both meet the tolerance in the natural-order system, and differ by less than it allows
    A = xi * mass(areas) + K
    if gauge:
        basis = rigid_motion_basis(x, areas).reshape(3 * m.n_vertices, 6)
        bb = b.ravel() - basis @ np.linalg.lstsq(basis, b.ravel(), rcond=None)[0]
        for r in (r_nat, r_rcm):                        # the gauge N^T M v = 0 holds in both
            assert np.abs(basis.T @ (np.repeat(areas, 3) * r.v.ravel())).max() <= 1e-9 * np.abs(r.v).max()
    else:
        bb = b.ravel()
    for r in (r_nat, r_rcm):
        assert np.linalg.norm(A @ r.v.ravel() - bb) <= 1.01 * rtol * np.linalg.norm(bb)
    assert np.linalg.norm(A @ (r_rcm.v - r_nat.v).ravel()) <= 2.02 * rtol * np.linalg.norm(bb)


def test_rcm_ordering_on_a_periodic_patch():
    rng = np.random.default_rng(23)
    p = periodic_patch(12.2, 21.1, 12, 24, jitter=0.2, rng=rng)
    nat = ViscousOperator(p.topology, 1.0, 1.0, ordering="natural")
    rcm = ViscousOperator(p.topology, 1.0, 1.0, ordering="rcm")
    for op in (nat, rcm):
        op.assemble_from_vertices(p.vertices, p.face_shifts)
    assert abs(rcm.to_scipy().tocsr() - nat.to_scipy().tocsr()).max() <= 1e-13 * abs(nat.to_scipy()).max()
    areas = nat.vertex_areas()
    b = rng.standard_normal((p.n_vertices, 3))
    v_nat = VelocitySolver(nat).solve(b, 0.3 * areas, areas=areas).v
    v_rcm = VelocitySolver(rcm).solve(b, 0.3 * areas, areas=areas).v
    assert np.linalg.norm(v_rcm - v_nat) <= 1e-9 * np.linalg.norm(v_nat)


# ------------------------------------------------------------------------------------------
# warm start: polynomial extrapolation of the previous velocities
# ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("k", [2, 3, 4])
def test_extrapolation_is_exact_for_polynomials_of_degree_k_minus_1(k):
    from solver.physics.dissipation import extrapolate_velocity
    rng = np.random.default_rng(k)
    coef = rng.normal(size=(k, 7, 3))                         # v(t) = Σ_p coef[p] t^p, degree k-1
    v = lambda t: sum(coef[p] * t ** p for p in range(k))
    hist = [v(float(-j)) for j in range(1, k + 1)]           # v(-1), v(-2), ..., newest first
    np.testing.assert_allclose(extrapolate_velocity(hist), v(0.0), rtol=1e-12, atol=1e-12)
    if k == 2:
        assert np.array_equal(extrapolate_velocity(hist), 2.0 * hist[0] - hist[1])


def test_viscous_fixed_dt_run_keeps_the_velocity_history_and_resumes_bitwise(tmp_path):
    from solver import Simulation, preset
    from solver.physics.dissipation import WARM_START_ORDER
    scene = preset("migration", level=2, eta_s=1.0, zeta_s=1.0)
    a = Simulation(scene)
    a.step(8)
    assert len(a._v_older) == WARM_START_ORDER - 2
    # the history is the previous steps' velocities, newest first
    b0 = Simulation(scene)
    vs = []
    for _ in range(8):
        vs.append(np.asarray(b0.velocities).copy())
        b0.step(1)
    for j, v in enumerate([a._v_prev, a._v_prev2, *a._v_older]):
        assert np.array_equal(v, vs[-1 - j])
    path = a.save_checkpoint(tmp_path / "run")
    a.step(10)
    b = Simulation.from_checkpoint(path)
    b.step(10)
    assert np.array_equal(np.asarray(a.vertices), np.asarray(b.vertices))
    assert np.array_equal(a.velocities, b.velocities)


def test_extrapolated_warm_start_gives_the_velocities_of_a_cold_solve_within_tolerance():
    from solver import Simulation, preset
    sim = Simulation(preset("migration", level=3, eta_s=1.0, zeta_s=1.0))
    sim.step(12)
    assert len(sim._v_older) > 0
    v = np.asarray(sim.velocities)                           # warm-started from the extrapolation
    rhs = sim._forces.copy()                                 # no flow: b = the membrane forces
    op, vsol, xi = sim._viscous, sim._velocity_solver, sim.scene.xi
    A = op.vertex_areas()
    a = op.to_scipy() + sp.diags(np.repeat(xi * A, 3))
    res = np.linalg.norm(rhs.reshape(-1) - a @ v.reshape(-1)) / np.linalg.norm(rhs)
    assert res <= 1.01 * sim.scene.solve_rtol
    cold = spla.spsolve(a.tocsc(), rhs.reshape(-1)).reshape(-1, 3)
    assert np.abs(cold - v).max() <= 1e-7 * np.abs(v).max()
