"""Geometric multigrid on the icosphere hierarchy (solver/physics/multigrid.py, issue #15)."""
import numpy as np
import pytest
import scipy.sparse as sp

from solver.mesh.mesh import icosphere, periodic_patch
from solver.mesh.topology import build_topology
from solver.physics.dissipation import MG_MIN_VERTICES, MG_MIN_VERTICES_XI0, VelocitySolver, ViscousOperator
from solver.physics.multigrid import MultigridPreconditioner, icosphere_hierarchy


def _setup(level, radius=10.0, noise=1e-3, seed=0):
    m = icosphere(level, radius)
    rng = np.random.default_rng(seed)
    x = m.vertices * (1.0 + noise * rng.normal(size=(m.n_vertices, 1)))
    op = ViscousOperator(m.topology, 1.0, 1.0)
    op.assemble_from_vertices(x)
    a = op.vertex_areas()
    u = x / radius
    b = a[:, None] * np.stack([u[:, 1] * u[:, 2] + 0.3, u[:, 0] ** 2, u[:, 0] * u[:, 1] + u[:, 2]], 1)
    return m, x, op, a, b


def test_hierarchy_is_the_subdivision_and_prolongation_is_its_linear_interpolation():
    fine = icosphere(4)
    h = icosphere_hierarchy(fine.topology)
    assert h.sizes == [2562, 642, 162, 42]
    x = fine.vertices
    for lev, n_c in enumerate(h.sizes[1:]):
        coarse = icosphere(4 - lev - 1)
        np.testing.assert_array_equal(x[:n_c], coarse.vertices)          # coarse vertices come first
        par = h.parents[lev]
        # every midpoint's parents are the two ends of one coarse edge, and every coarse edge is split once
        two = par[:, 1] >= 0
        edges = {tuple(sorted(e)) for e in par[two].tolist()}
        t = coarse.topology
        coarse_edges = {(min(i, j), max(i, j)) for i in range(n_c)
                        for j in t.neighbor_idx[t.neighbor_ptr[i]:t.neighbor_ptr[i + 1]] if i != j}
        assert edges == coarse_edges
        # P reproduces linear fields exactly at the chord midpoints (and copies the coarse vertices)
        P = h.prolongation(lev)
        f = np.array([0.3, -1.2, 2.0])
        xf = x[:h.sizes[lev]]
        chord = np.where(two[:, None], 0.5 * (x[par[:, 0]] + x[np.maximum(par[:, 1], 0)]), xf)
        np.testing.assert_allclose(P @ (x[:n_c] @ f + 0.7), chord @ f + 0.7, rtol=0, atol=1e-14)
        np.testing.assert_allclose(P @ np.ones(n_c), 1.0, rtol=0, atol=0)


def test_no_hierarchy_for_other_topologies():
    assert icosphere_hierarchy(periodic_patch(4.0, 4.0, 8, 8).topology) is None
    m = icosphere(4)
    perm = np.random.default_rng(1).permutation(m.n_vertices)            # e.g. a relabelled / remeshed mesh
    inv = np.empty_like(perm)
    inv[perm] = np.arange(m.n_vertices)
    topo = build_topology(inv[m.faces], m.n_vertices)
    assert icosphere_hierarchy(topo) is None
    op = ViscousOperator(topo, 1.0, 1.0)
    assert VelocitySolver(op, preconditioner="auto").preconditioner == "ssor"
    with pytest.raises(ValueError, match="icosphere"):
        VelocitySolver(op, preconditioner="mg")
    # auto picks the multigrid from MG_MIN_VERTICES on, and for xi = 0 from MG_MIN_VERTICES_XI0 on
    assert VelocitySolver(ViscousOperator(icosphere(3).topology, 1.0, 1.0)).preconditioner == "ssor"
    m, x, op, a, b = _setup(4, noise=0.0)
    assert MG_MIN_VERTICES_XI0 <= op.n_vertices < MG_MIN_VERTICES
    s = VelocitySolver(op)
    s.solve(b, 0.5 * a, areas=a)
    assert s.last_preconditioner == "ssor"
    s.solve(b, 0.0 * a, areas=a, gauge="rigid", positions=x)
    assert s.last_preconditioner == "mg"
    assert MG_MIN_VERTICES <= 40962


@pytest.mark.parametrize("level", [3, 5])          # 5: the fine level in reverse Cuthill–McKee order
def test_coarse_operator_is_the_galerkin_product(level):
    m, x, op, a, _ = _setup(level)
    xi = 0.5
    mg = MultigridPreconditioner(op, icosphere_hierarchy(m.topology))
    xia = np.ascontiguousarray(op.to_internal(a)) * xi
    mg.build(xia, np.zeros(m.n_vertices))
    A = op.to_scipy().tocsr() + sp.diags(np.repeat(xi * a, 3))               # topology order
    h = icosphere_hierarchy(m.topology)
    P = sp.kron(h.prolongation(0), sp.eye(3)).tocsr()
    Ac = (P.T @ A @ P).toarray()                                             # coarse natural order
    ptr, idx, blocks = mg.level_blocks(1)
    got = sp.bsr_matrix((blocks, idx, ptr), shape=Ac.shape).toarray()
    # the coarse level may be relabelled (RCM on big levels): map through its parents
    par1 = mg.par[mg.paro[0]:mg.paro[1]]
    par_nat = h.parents[0] if op.perm is None else h.parents[0][op.perm]
    lab = np.full(h.sizes[1], -1)
    lab[par_nat[:, 0][par_nat[:, 1] < 0]] = par1[:, 0][par_nat[:, 1] < 0]    # natural -> internal
    dof = (3 * lab[:, None] + np.arange(3)).reshape(-1)
    np.testing.assert_allclose(got[np.ix_(dof, dof)], Ac, rtol=0, atol=1e-12 * np.abs(Ac).max())
    np.testing.assert_allclose(got, got.T, rtol=0, atol=1e-13 * np.abs(got).max())
    assert np.linalg.eigvalsh(got)[0] > 0                                    # friction: SPD


def test_coarse_viscosity_operator_is_psd_with_the_translations_as_null_space():
    m, x, op, a, _ = _setup(3, noise=0.0)
    K = op.to_scipy().tocsr()
    P = sp.kron(icosphere_hierarchy(m.topology).prolongation(0), sp.eye(3)).tocsr()
    Kc = (P.T @ K @ P).toarray()
    np.testing.assert_allclose(Kc, Kc.T, rtol=0, atol=1e-13 * np.abs(Kc).max())
    w = np.linalg.eigvalsh(Kc)
    assert w[0] > -1e-13 * w[-1]
    n_c = Kc.shape[0] // 3
    for d in range(3):                                                     # translations: exactly null
        t = np.zeros((n_c, 3))
        t[:, d] = 1.0
        assert np.abs(Kc @ t.reshape(-1)).max() < 1e-12 * np.abs(Kc).max()
    # exactly three zero modes; the coarse rotations are only nearly null (P ω×x is not rigid on
    # the sphere, the midpoints being projected): 7e-5 of the largest eigenvalue, far below the rest
    assert np.all(np.abs(w[:3]) < 1e-13 * w[-1])
    assert np.all(w[3:6] > 1e-8 * w[-1]) and np.all(w[3:6] < 1e-2 * w[6])


@pytest.mark.parametrize("level", [4, 5])
@pytest.mark.parametrize("xi, gauge", [(0.5, None), (0.0, "rigid")])
def test_multigrid_velocities_equal_the_ssor_solver_within_the_solve_tolerance(level, xi, gauge):
    # xi = 0: radial noise near the vertex sagitta makes K itself nearly singular (dissipation.py
    # docstring), so that case uses a small one
    m, x, op, a, b = _setup(level, noise=1e-3 if xi > 0 else 1e-5)
    rtol = 1e-10
    rs = VelocitySolver(op, rtol=rtol, preconditioner="ssor").solve(b, xi * a, areas=a, gauge=gauge, positions=x)
    rm = VelocitySolver(op, rtol=rtol, preconditioner="mg").solve(b, xi * a, areas=a, gauge=gauge, positions=x)
    assert rs.converged and rm.converged
    assert rm.rel_residual <= rtol
    assert rm.iterations < rs.iterations
    scale = np.abs(rs.v).max()
    assert np.abs(rm.v - rs.v).max() <= 1e3 * rtol * scale         # both within rtol of the exact answer
    # warm start from the answer: no iterations; from a perturbed answer: a few
    s = VelocitySolver(op, rtol=rtol, preconditioner="mg")
    assert s.solve(b, xi * a, rm.v, areas=a, gauge=gauge, positions=x).iterations <= 1
    if gauge == "rigid":                                             # the gauge holds exactly
        from solver.physics.dissipation import rigid_motion_basis
        nb = rigid_motion_basis(x, a)
        assert np.abs(np.einsum("i,ijk,ij->k", a, nb, rm.v)).max() < 1e-10 * scale * a.sum() * 10


@pytest.mark.parametrize("xi, gauge", [(0.5, None), (0.0, "rigid")])
def test_multigrid_iterations_are_mesh_independent(xi, gauge):
    """Cold solves on a smooth sphere: measured 10 / 10 / 10 (friction) and 26 / 28 / 31 (xi = 0)
    iterations at 2562 / 10242 / 40962 vertices, where the block SSOR takes 32 / 53 / 107 and
    128 / 362 / 788.  Not on a rough mesh: radial noise far above the vertex sagitta h²/2R (1e-3 R at
    40962 vertices, 5× the sagitta) took 10 / 12 / 29 — fine-scale normal modes nearly null in K."""
    its = {}
    for level in (4, 5, 6):
        m, x, op, a, b = _setup(level, noise=1e-4 if xi > 0 else 1e-5)
        r = VelocitySolver(op, preconditioner="mg").solve(b, xi * a, areas=a, gauge=gauge, positions=x)
        assert r.converged
        its[level] = r.iterations
    assert its[6] <= 1.5 * its[4], its
    assert its[5] <= 1.5 * its[4], its
