"""The contact kernels: point–triangle closest points against brute force (all Voronoi regions and
degenerate triangles), the hashed-grid broad phase against all pairs, the inside test, and the exact
gradient of the membrane–membrane contact energy (Newton's third law pair by pair)."""
import numpy as np
import pytest

from solver.primitives.closest import EDGE_AB, EDGE_BC, EDGE_CA, FACE, VERTEX_A, VERTEX_B, VERTEX_C, point_triangle
from solver.contact.grid import pairs_within
from solver.contact.winding import edge_crossings, inside, interpenetrations
from solver.mesh.mesh import icosphere
from solver.physics.cell_contact import ContactField


def _segment_closest(p, a, b):
    e = b - a
    ee = np.einsum("ij,ij->i", e, e)
    t = np.where(ee > 0, np.einsum("ij,ij->i", p - a, e) / np.where(ee > 0, ee, 1), 0.0)
    t = np.clip(t, 0, 1)
    return a + t[:, None] * e


def brute_force_distance(P, A, B, C):
    """min over the plane projection (when it falls inside) and the three segments, independently of
    the region tests."""
    cands = [_segment_closest(P, A, B), _segment_closest(P, B, C), _segment_closest(P, C, A)]
    n = np.cross(B - A, C - A)
    nn = np.einsum("ij,ij->i", n, n)
    ok = nn > 1e-20 * np.einsum("ij,ij->i", B - A, B - A) * np.einsum("ij,ij->i", C - A, C - A)
    safe = np.where(ok, nn, 1.0)
    q = P - (np.einsum("ij,ij->i", P - A, n) / safe)[:, None] * n
    # barycentrics of q
    l0 = np.einsum("ij,ij->i", np.cross(B - q, C - q), n) / safe
    l1 = np.einsum("ij,ij->i", np.cross(C - q, A - q), n) / safe
    l2 = 1 - l0 - l1
    inside_face = ok & (l0 >= 0) & (l1 >= 0) & (l2 >= 0)
    d = np.min([np.linalg.norm(P - c, axis=1) for c in cands], axis=0)
    dface = np.linalg.norm(P - q, axis=1)
    return np.where(inside_face, np.minimum(d, dface), d)


def test_closest_point_matches_brute_force_on_random_triangles():
    rng = np.random.default_rng(1)
    n = 20000
    A, B, C = (rng.normal(size=(n, 3)) for _ in range(3))
    P = rng.normal(size=(n, 3)) * 2
    W, d2, region = point_triangle(P, A, B, C)
    ref = brute_force_distance(P, A, B, C)
    assert np.allclose(np.sqrt(d2), ref, rtol=1e-10, atol=1e-12)
    # the weights are barycentric and reproduce the distance
    assert np.allclose(W.sum(axis=1), 1.0, atol=1e-12) and (W >= -1e-12).all()
    Q = W[:, :1] * A + W[:, 1:2] * B + W[:, 2:] * C
    assert np.allclose(np.einsum("ij,ij->i", P - Q, P - Q), d2, rtol=1e-9, atol=1e-14)
    # every Voronoi region occurs, and its weights have the region's zero pattern
    for code in (VERTEX_A, VERTEX_B, VERTEX_C, EDGE_AB, EDGE_BC, EDGE_CA, FACE):
        assert (region == code).sum() > 50, code
    zero = {VERTEX_A: [1, 2], VERTEX_B: [0, 2], VERTEX_C: [0, 1], EDGE_AB: [2], EDGE_BC: [0], EDGE_CA: [1], FACE: []}
    for code, cols in zero.items():
        if cols:
            assert (W[region == code][:, cols] == 0).all()
    assert (W[region == FACE] > 0).all()


def test_closest_point_never_beats_a_dense_sampling():
    rng = np.random.default_rng(2)
    u, v = np.meshgrid(np.linspace(0, 1, 201), np.linspace(0, 1, 201))
    m = (u + v) <= 1
    u, v = u[m], v[m]
    for _ in range(30):
        a, b, c = rng.normal(size=(3, 3))
        p = rng.normal(size=3)
        S = a + u[:, None] * (b - a) + v[:, None] * (c - a)
        dmin = np.linalg.norm(S - p, axis=1).min()
        _, d2, _ = point_triangle(p, a, b, c)
        assert np.sqrt(d2[0]) <= dmin + 1e-12
        assert np.sqrt(d2[0]) >= dmin - 1.5 * np.linalg.norm([b - a, c - a], axis=1).max() / 200


@pytest.mark.parametrize("kind", ["repeated_vertex", "all_same", "collinear", "sliver", "point_in_plane"])
def test_closest_point_on_degenerate_configurations(kind):
    rng = np.random.default_rng(3)
    n = 3000
    A = rng.normal(size=(n, 3))
    B = rng.normal(size=(n, 3))
    C = rng.normal(size=(n, 3))
    P = rng.normal(size=(n, 3)) * 2
    if kind == "repeated_vertex":
        C = B.copy()
    elif kind == "all_same":
        B = A.copy()
        C = A.copy()
    elif kind == "collinear":
        C = A + rng.uniform(-2, 3, size=(n, 1)) * (B - A)
    elif kind == "sliver":
        C = A + 0.5 * (B - A) + 1e-9 * rng.normal(size=(n, 3))
    elif kind == "point_in_plane":
        w = rng.dirichlet([1, 1, 1], size=n) * rng.uniform(0.5, 1.5, size=(n, 1))
        P = w[:, :1] * A + w[:, 1:2] * B + (1 - w[:, :1] - w[:, 1:2]) * C
    W, d2, _ = point_triangle(P, A, B, C)
    ref = brute_force_distance(P, A, B, C)
    assert np.isfinite(d2).all() and np.isfinite(W).all()
    assert np.allclose(np.sqrt(d2), ref, rtol=1e-7, atol=1e-9)
    Q = W[:, :1] * A + W[:, 1:2] * B + W[:, 2:] * C
    assert np.allclose(np.linalg.norm(P - Q, axis=1), np.sqrt(d2), atol=1e-9)


def _two_spheres(gap, rng, level=2, jitter=0.02):
    m = icosphere(level, 1.0)
    V0 = m.vertices * (1 + jitter * rng.standard_normal((m.n_vertices, 1)))
    V1 = m.vertices * (1 + jitter * rng.standard_normal((m.n_vertices, 1))) + [2.0 + gap, 0, 0]
    return V0, V1, m.faces


def test_broad_phase_finds_exactly_the_pairs_within_range():
    rng = np.random.default_rng(4)
    for gap, delta in [(0.05, 0.1), (-0.2, 0.15), (0.08, 0.2), (0.0, 0.06)]:
        V0, V1, F = _two_spheres(gap, rng)
        V = np.vstack([V0, V1])
        T = np.vstack([F, F + len(V0)])
        po = np.repeat([0, 1], len(V0))
        to = np.repeat([0, 1], len(F))
        p, t, d = pairs_within(V, V, T, delta, po, to)
        # brute force over all point–triangle pairs of different cells
        ii, tt = np.meshgrid(np.arange(len(V)), np.arange(len(T)), indexing="ij")
        ii, tt = ii.ravel(), tt.ravel()
        keep = po[ii] != to[tt]
        ii, tt = ii[keep], tt[keep]
        dd = brute_force_distance(V[ii], V[T[tt, 0]], V[T[tt, 1]], V[T[tt, 2]])
        want = set(zip(ii[dd < delta].tolist(), tt[dd < delta].tolist()))
        got = list(zip(p.tolist(), t.tolist()))
        assert len(got) == len(set(got)), "a pair reported twice"
        assert set(got) == want
        assert len(want) > 0


def test_broad_phase_on_random_triangle_soup_with_owners():
    rng = np.random.default_rng(5)
    V = rng.random((400, 3)) * [3, 1, 1]
    T = rng.integers(0, 400, (300, 3))
    po = rng.integers(0, 4, 400)
    to = rng.integers(0, 4, 300)
    delta = 0.07
    p, t, d = pairs_within(V, V, T, delta, po, to)
    ii, tt = np.meshgrid(np.arange(400), np.arange(300), indexing="ij")
    ii, tt = ii.ravel(), tt.ravel()
    dd = brute_force_distance(V[ii], V[T[tt, 0]], V[T[tt, 1]], V[T[tt, 2]])
    want = set(zip(ii[(dd < delta) & (po[ii] != to[tt])].tolist(), tt[(dd < delta) & (po[ii] != to[tt])].tolist()))
    assert set(zip(p.tolist(), t.tolist())) == want and len(p) == len(want)


def test_inside_test_and_interpenetration_count():
    m = icosphere(2, 1.0)
    rng = np.random.default_rng(6)
    P = rng.uniform(-1.3, 1.3, size=(4000, 3))
    r = np.linalg.norm(P, axis=1)
    got = inside(P, m.vertices, m.faces)
    clear = (r < 0.95) | (r > 1.01)         # away from the flat faces' band
    assert (got[clear] == (r[clear] < 1)).all()
    V1 = m.vertices + [1.5, 0, 0]
    c = interpenetrations([(m.vertices, m.faces), (V1, m.faces)])
    assert c[0, 1] == int(inside(m.vertices, V1, m.faces).sum()) > 0 and c[0, 0] == 0
    c = interpenetrations([(m.vertices, m.faces), (m.vertices + [2.1, 0, 0], m.faces)])
    assert (c == 0).all()


def _energy_and_force(V0, V1, F, A0, A1, field):
    r = field.evaluate([V0, V1], [F, F], [A0, A1])
    return float(r.pair_energy.sum()), r


@pytest.mark.parametrize("adhesion", [0.0, 0.8])
def test_contact_gradient_is_exact_for_vertex_and_triangle_sides(adhesion):
    rng = np.random.default_rng(7)
    V0, V1, F = _two_spheres(0.02, rng, level=2, jitter=0.005)
    assert not interpenetrations([(V0, F), (V1, F)]).any()
    A0 = rng.uniform(0.1, 0.3, len(V0))     # frozen areas: the distance part of the gradient alone
    A1 = rng.uniform(0.1, 0.3, len(V1))
    field = ContactField(0.2, adhesion=adhesion)
    U, r = _energy_and_force(V0, V1, F, A0, A1, field)
    assert r.records[0].size > 4
    force = r.force
    n0 = len(V0)
    active = np.flatnonzero(np.abs(force).sum(axis=1) > 0)
    assert active.size > 4
    h = 1e-6
    for i in active:
        for ax in range(3):
            Vp0, Vp1 = V0.copy(), V1.copy()
            Vm0, Vm1 = V0.copy(), V1.copy()
            if i < n0:
                Vp0[i, ax] += h
                Vm0[i, ax] -= h
            else:
                Vp1[i - n0, ax] += h
                Vm1[i - n0, ax] -= h
            dU = (_energy_and_force(Vp0, Vp1, F, A0, A1, field)[0]
                  - _energy_and_force(Vm0, Vm1, F, A0, A1, field)[0]) / (2 * h)
            assert abs(-dU - force[i, ax]) <= 1e-6 * max(1.0, abs(force[i, ax])), (i, ax)
    # Newton's third law: the forces on the two cells cancel, pair by pair and in the per-vertex sums
    f0, f1 = force[:n0].sum(axis=0), force[n0:].sum(axis=0)
    scale = np.abs(force).sum()
    assert np.abs(f0 + f1).max() <= 1e-13 * scale
    assert np.abs(r.pair_force[0, 1] + r.pair_force[1, 0]).max() <= 1e-13 * scale
    assert np.allclose(r.pair_force[0, 1], f0, rtol=0, atol=1e-13 * scale)


def test_contact_step_cap_bounds_every_pair():
    """The cap of each vertex is at most the distance of every pair within δ it is part of."""
    rng = np.random.default_rng(8)
    V0, V1, F = _two_spheres(0.02, rng, level=2, jitter=0.02)
    field = ContactField(0.1)
    r = field.evaluate([V0, V1], [F, F], [np.ones(len(V0)), np.ones(len(V1))])
    V = np.vstack([V0, V1])
    T = np.vstack([F, F + len(V0)])
    p, t, d = pairs_within(V, V, T, 0.1, np.repeat([0, 1], len(V0)), np.repeat([0, 1], len(F)))
    assert (r.cap <= 0.1).all()
    for q in range(3):
        assert (r.cap[T[t, q]] <= d + 1e-15).all()
    assert (r.cap[p] <= d + 1e-15).all()


def test_broad_phase_hashed_grid_on_a_sparse_domain():
    """Two clusters 500 apart: the dense grid would be huge, so buckets are hashed; same pairs."""
    from solver.contact.grid import TriangleGrid
    rng = np.random.default_rng(9)
    V = rng.random((300, 3))
    V[150:] += 500.0
    T = np.vstack([rng.integers(0, 150, (100, 3)), rng.integers(150, 300, (100, 3))])
    po = rng.integers(0, 3, 300)
    to = rng.integers(0, 3, 200)
    delta = 0.08
    assert not TriangleGrid(V, T, delta).dims.any()          # hashed
    p, t, d = pairs_within(V, V, T, delta, po, to)
    ii, tt = np.meshgrid(np.arange(300), np.arange(200), indexing="ij")
    ii, tt = ii.ravel(), tt.ravel()
    dd = brute_force_distance(V[ii], V[T[tt, 0]], V[T[tt, 1]], V[T[tt, 2]])
    keep = (dd < delta) & (po[ii] != to[tt])
    assert set(zip(p.tolist(), t.tolist())) == set(zip(ii[keep].tolist(), tt[keep].tolist())) and len(p) == keep.sum()
    assert keep.sum() > 20
    # and a point query outside the grid finds nothing
    p2, _, _ = pairs_within(np.array([[-50.0, 0, 0]]), V, T, delta)
    assert p2.size == 0


def test_friction_switch_is_never_negative_just_inside_the_range():
    """The law's switch S(x) rounds to −1e-16 just inside δ; the summed switch stays ≥ 0."""
    delta = 0.1
    tri = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    d = delta * (1 - np.logspace(-15, -1, 400))
    P = np.c_[np.full_like(d, 0.2), np.full_like(d, 0.2), d]
    field = ContactField(delta, adhesion=0.5, friction=1.0)
    r = field.evaluate([P, tri], [np.zeros((0, 3), np.int64), np.array([[0, 1, 2]])], [np.ones(len(P)), np.ones(3)])
    assert r.records[0].size == len(P)
    assert (r.switch >= 0).all()


def test_edge_crossing_count():
    m = icosphere(2, 1.0)
    near = [(m.vertices, m.faces), (m.vertices + [2.05, 0, 0], m.faces)]
    assert (edge_crossings(near) == 0).all()
    over = [(m.vertices, m.faces), (m.vertices + [1.8, 0, 0], m.faces)]
    c = edge_crossings(over)
    assert c[0, 1] > 0 and c[1, 0] > 0 and c[0, 0] == 0
    # a single edge through a single triangle, and one that stops short of it
    V = np.array([[0, 0, -1.0], [0.2, 0.2, 1.0]])
    tri = np.array([[-1, -1, 0.0], [2, -1, 0], [-1, 2, 0]])
    F = np.array([[0, 1, 2]])
    assert edge_crossings([(V, np.array([[0, 1, 1]])), (tri, F)])[0, 1] == 1
    V2 = np.array([[0, 0, -1.0], [0.2, 0.2, -0.01]])
    assert edge_crossings([(V2, np.array([[0, 1, 1]])), (tri, F)])[0, 1] == 0
