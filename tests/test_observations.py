"""Shape descriptor and centroid: closed forms and invariances."""
import numpy as np
import pytest

import solver
from cellenv.envs.observations import ShapeDescriptor, fixed_directions, volume_centroid


@pytest.mark.parametrize("k", [12, 42, 162, 100, 7])
def test_fixed_directions_are_distinct_unit_vectors(k):
    d = fixed_directions(k)
    assert d.shape == (k, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-14)
    dots = d @ d.T - 2 * np.eye(k)
    assert dots.max() < 1 - 1e-6
    np.testing.assert_array_equal(d, fixed_directions(k))            # deterministic


def test_volume_centroid_closed_forms():
    m = solver.icosphere(3, 10.0)
    shift = np.array([1.5, -2.0, 7.0])
    np.testing.assert_allclose(volume_centroid(m.vertices + shift, m.faces), shift, atol=1e-12)
    # a solid tetrahedron's centroid is its vertex mean
    X = np.array([[0.0, 0, 0], [4, 0, 0], [0, 3, 0], [0, 0, 2]]) + 5.0
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    np.testing.assert_allclose(volume_centroid(X, F), X.mean(axis=0), atol=1e-12)
    # hemisphere (x < 0) + half-ellipsoid stretched 2x along +x: x_c = [(2/3)(-3R/8) + (4/3)(3R/4)] / 2 = 3R/8
    Y = solver.icosphere(4, 10.0).vertices.copy()
    Y[:, 0] = np.where(Y[:, 0] > 0, 2 * Y[:, 0], Y[:, 0])
    c = volume_centroid(Y, solver.icosphere(4, 10.0).faces)
    np.testing.assert_allclose(c, [3.75, 0, 0], atol=0.03)


def test_shape_descriptor_of_a_sphere_is_ones_and_translation_invariant():
    m = solver.icosphere(3, 10.0)
    sd = ShapeDescriptor(162, reference_radius=10.0)
    for shift in ([0, 0, 0], [30.0, -4.0, 2.5]):
        X = m.vertices + np.array(shift)
        r = sd.descriptor(X, m.faces, volume_centroid(X, m.faces))
        assert r.shape == (162,)
        # directions that are not vertices hit a flat face slightly inside the sphere
        assert np.all(r <= 1 + 1e-12) and np.all(r > 0.99)


def test_shape_descriptor_matches_an_ellipsoid():
    sd = ShapeDescriptor(162, reference_radius=10.0)
    axes = np.array([12.0, 10.0, 8.0])
    for level, tol in ((3, 0.006), (4, 0.0016)):                   # chordal error falls as h²
        m = solver.icosphere(level, 1.0)
        X = m.vertices * axes
        r = sd.radii(X, m.faces, volume_centroid(X, m.faces))
        d = sd.directions
        exact = 1.0 / np.sqrt(((d / axes) ** 2).sum(axis=1))
        assert np.abs(r - exact).max() / 10.0 < tol
        assert r.shape == (162,)                                      # fixed size whatever N is


def test_warm_start_does_not_change_the_result():
    m = solver.icosphere(3, 10.0)
    rng = np.random.default_rng(0)
    sd = ShapeDescriptor(162, 10.0)
    fresh = ShapeDescriptor(162, 10.0)
    X = m.vertices.copy()
    for _ in range(5):
        X = X * (1 + 0.02 * rng.standard_normal((X.shape[0], 1))) + rng.normal(0, 0.5, 3)
        c = volume_centroid(X, m.faces)
        fresh.reset()
        np.testing.assert_array_equal(sd.radii(X, m.faces, c), fresh.radii(X, m.faces, c))
    assert sd.fallbacks == 0


def test_new_topology_rebuilds_the_tables():
    sd = ShapeDescriptor(42, 10.0)
    for level in (2, 3, 2):
        m = solver.icosphere(level, 10.0)
        r = sd.descriptor(m.vertices, m.faces, np.zeros(3))
        assert r.shape == (42,) and np.all(np.abs(r - 1) < 0.02)


def _nearest_crossings(X, F, c, D):
    """The nearest crossing of every face by each ray c + t d_k (Möller–Trumbore, plain numpy)."""
    a, b, q = X[F[:, 0]], X[F[:, 1]], X[F[:, 2]]
    e1, e2 = b - a, q - a
    out = np.empty(len(D))
    for k, d in enumerate(D):
        p = np.cross(d, e2)
        det = np.einsum("ij,ij->i", e1, p)
        tv = c - a
        u = np.einsum("ij,ij->i", tv, p) / det
        qv = np.cross(tv, e1)
        v = qv @ d / det
        t = np.einsum("ij,ij->i", e2, qv) / det
        ok = (u >= 0) & (u <= 1) & (v >= 0) & (u + v <= 1) & (t > 0)
        out[k] = t[ok].min()
    return out


def test_first_crossing_of_the_warm_face_is_the_nearest_crossing_on_star_shaped_surfaces():
    """The kernel stops at the previous call's face (or the first crossed face of the one-ring); on
    a star-shaped surface that is the nearest crossing of all faces, step after step of a moving,
    deforming mesh (so the warm faces go stale and the one-ring scan and walk are exercised)."""
    m = solver.icosphere(3, 10.0)
    u = m.vertices / np.linalg.norm(m.vertices, axis=1)[:, None]
    rng = np.random.default_rng(5)
    sd = ShapeDescriptor(162, 10.0)
    for step in range(12):
        g = 1 + 0.15 * np.sin(3 * u[:, 0] + step) * np.cos(2 * u[:, 2]) + 0.01 * rng.standard_normal(len(u))
        X = m.vertices * g[:, None] + np.array([0.7 * step, -0.3 * step, 0.1])
        c = volume_centroid(X, m.faces)
        r = sd.radii(X, m.faces, c)
        np.testing.assert_allclose(r, _nearest_crossings(X, m.faces, c, sd.directions), rtol=1e-12)
    assert sd.fallbacks == 0
