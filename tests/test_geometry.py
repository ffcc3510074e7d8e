"""Energy terms: exact gradients, invariances and the sphere's closed forms."""
import numpy as np
import pytest

from solver import icosphere, periodic_patch
from solver.mesh import geometry as geo
from solver.validation.analytic import observed_order
from solver.physics.terms import ForceModel, virial_pi0


def _jittered_sphere(level=2, radius=10.0, seed=0):
    rng = np.random.default_rng(seed)
    m = icosphere(level, radius)
    x = m.vertices * (1 + 0.03 * rng.standard_normal((m.n_vertices, 1)))
    x += 0.05 * m.edge_lengths().mean() * rng.standard_normal(x.shape)
    return m, x, rng


def _energy_and_forces(m, x, term, gamma):
    A = geo.vertex_areas(x, m.faces)
    V = geo.volume(x, m.faces)
    fm = ForceModel(m.topology, kappa=1.3 if term == "bending" else 0.0,
                    pi0=0.2 if term == "osmotic" else 0.0, v_ref=4000.0, tension_on=term == "tension")
    out = np.zeros_like(x)
    en = fm.evaluate(x, A, V, gamma, out)
    return en.total, out


@pytest.mark.parametrize("term", ["tension", "bending", "osmotic"])
def test_forces_are_exact_negative_gradients(term):
    """Every term's force equals −∂U/∂x from central differences (Richardson-extrapolated)."""
    m, x, rng = _jittered_sphere()
    gamma = 1.0 + 0.3 * rng.standard_normal(m.n_vertices)       # frozen, non-uniform
    _, F = _energy_and_forces(m, x, term, gamma)
    idx = rng.choice(m.n_vertices, 25, replace=False)
    worst = 0.0
    for i in idx:
        for c in range(3):
            def U(h):
                xp = x.copy()
                xp[i, c] += h
                return _energy_and_forces(m, xp, term, gamma)[0]
            h = 1e-3
            d1 = (U(h) - U(-h)) / (2 * h)
            d2 = (U(h / 2) - U(-h / 2)) / h
            grad = (4 * d2 - d1) / 3                            # O(h⁴) central difference
            worst = max(worst, abs(grad + F[i, c]))
    assert worst <= 1e-6 * np.abs(F).max()


@pytest.mark.parametrize("term", ["tension", "bending", "osmotic"])
def test_internal_forces_have_no_net_force_or_torque(term):
    m, x, rng = _jittered_sphere(seed=1)
    gamma = np.full(m.n_vertices, 1.0) if term != "tension" else 1 + 0.4 * rng.standard_normal(m.n_vertices)
    _, F = _energy_and_forces(m, x, term, gamma)
    scale = np.abs(F).sum()
    assert np.abs(F.sum(axis=0)).max() <= 1e-13 * scale
    assert np.abs(np.cross(x, F).sum(axis=0)).max() <= 1e-13 * scale * np.abs(x).max()


def test_virial_identities():
    """Σ x·∂V = 3V, Σ x·∂A = 2A, Σ x·∂U_b = 0 (homogeneity, docs/theory/model.md §2.2.4)."""
    m, x, _ = _jittered_sphere(seed=2)
    V = geo.volume(x, m.faces)
    A = geo.total_area(x, m.faces)
    assert np.isclose(np.einsum("ij,ij->", x, geo.volume_gradient(x, m.faces)), 3 * V, rtol=1e-13)
    assert np.isclose(np.einsum("ij,ij->", x, geo.area_gradient(x, m.faces)), 2 * A, rtol=1e-13)
    _, Fb = _energy_and_forces(m, x, "bending", None)
    assert abs(np.einsum("ij,ij->", x, Fb)) <= 1e-12 * np.abs(x * Fb).sum()


def test_virial_pi0_makes_the_initial_sphere_an_equilibrium_of_breathing():
    m = icosphere(3, 10.0)
    x = m.vertices
    A = geo.vertex_areas(x, m.faces)
    V = geo.volume(x, m.faces)
    pi0 = virial_pi0(1.0, A.sum(), V)
    assert np.isclose(pi0, 2.0 / 10.0, rtol=1e-2)                # 2Γ₀/R up to discretisation
    fm = ForceModel(m.topology, kappa=1.0, pi0=pi0, v_ref=V, tension_on=True)
    F = np.zeros_like(x)
    fm.evaluate(x, A, V, np.ones(m.n_vertices), F)
    assert abs(np.einsum("ij,ij->", x, F)) <= 1e-10 * np.abs(x * F).sum()


def test_frozen_linear_tension_on_a_flat_mesh_gives_the_marangoni_force_exactly():
    """On any flat triangulation, F_i = A_i ∇Γ for linear Γ held fixed (docs/theory/model.md §2.2.2).

    Tested on the interior of a jittered periodic lattice treated as an open flat sheet: the
    tension force kernel on interior vertices only sees their full one-ring.
    """
    rng = np.random.default_rng(3)
    m = periodic_patch(10.0, 10.0 * np.sqrt(3) / 2 * 12 / 10, 10, 12, jitter=0.2, rng=rng)
    p = m.corner_positions()
    # keep faces that do not wrap: a flat open sheet with consistent unwrapped coordinates
    inside = (np.abs(m.face_shifts).sum(axis=(1, 2)) == 0)
    faces = m.faces[inside]
    x = m.vertices
    g = np.array([0.3, -0.7, 0.0])
    gamma = 2.0 + x @ g
    F = np.zeros_like(x)
    A = np.zeros(x.shape[0])
    n = np.cross(p[inside, 1] - p[inside, 0], p[inside, 2] - p[inside, 0])
    np.add.at(A, faces.reshape(-1), np.repeat(np.linalg.norm(n, axis=1) / 6, 3))
    from solver.mesh.geometry import add_area_volume_gradient
    add_area_volume_gradient(x, faces, gamma, -1.0, 0.0, F)
    # interior vertices: all six incident faces kept
    counts = np.bincount(faces.reshape(-1), minlength=x.shape[0])
    interior = counts == 6
    assert interior.sum() > 20
    expected = A[interior, None] * g[None, :]
    assert np.abs(F[interior] - expected).max() <= 1e-12 * np.abs(expected).max()


def test_sphere_quantities_converge_at_second_order():
    R, kappa = 10.0, 1.0
    h, errs = [], {"area": [], "volume": [], "M": [], "Ub": []}
    for level in [2, 3, 4, 5]:
        m = icosphere(level, R)
        x = m.vertices
        t = m.topology
        A = geo.vertex_areas(x, m.faces)
        M = geo.julicher_curvature(x, t.edges, t.edge_opposite)
        h.append(m.edge_lengths().mean())
        errs["area"].append(A.sum() / (4 * np.pi * R ** 2) - 1)
        errs["volume"].append(geo.volume(x, m.faces) / (4 / 3 * np.pi * R ** 3) - 1)
        errs["M"].append(M.sum() / (4 * np.pi * R) - 1)
        errs["Ub"].append(2 * kappa * (M ** 2 / A).sum() / (8 * np.pi * kappa) - 1)
    for q, e in errs.items():
        orders = observed_order(h, e)
        assert np.all(np.abs(orders - 2.0) < 0.1), (q, orders)
        assert abs(e[-1]) < 1e-3, (q, e)


def test_volume_centroid_of_a_shifted_sphere():
    m = icosphere(3, 2.0, center=(1.0, -2.0, 0.5))
    assert np.allclose(geo.volume_centroid(m.vertices, m.faces), [1.0, -2.0, 0.5], atol=1e-12)
