"""Edge–edge distances between membranes and their caps (solver/contact/edges.py,
docs/theory/many_cells.md §4.4): the segment distance against a dense sampling, the candidate set
against a brute force, and two ridges crossing within δ whose vertices are all far from the other
membrane: the edge pass lowers their caps, the vertex pass alone does not."""
import numpy as np

from solver.contact.edges import edge_table, segment_distance2
from solver.physics.cell_contact import ContactField


def _sampled(p0, p1, q0, q1, n=4001):
    """min over n points of segment p0p1 of their exact distance to segment q0q1."""
    P = p0 + np.linspace(0.0, 1.0, n)[:, None] * (p1 - p0)
    e = q1 - q0
    ee = e @ e
    t = np.zeros(n) if ee == 0 else np.clip((P - q0) @ e / ee, 0.0, 1.0)
    return float(np.linalg.norm(P - q0 - t[:, None] * e, axis=1).min())


def test_segment_distance_against_a_dense_sampling():
    rng = np.random.default_rng(3)
    cases = [rng.standard_normal((4, 3)) for _ in range(120)]
    a, b = rng.standard_normal(3), rng.standard_normal(3)
    u = rng.standard_normal(3)
    cases += [np.array([a, b, a + u * 0.1, b + u * 0.1]),                    # parallel
              np.array([a, b, b + (b - a) * 0.5, b + (b - a) * 2.0]),         # collinear, apart
              np.array([a, a, u, b]), np.array([a, a, u, u]),                # zero-length ends
              np.array([a, b, a + 0.3 * (b - a), a + 0.6 * (b - a)])]         # overlapping: distance 0
    for p0, p1, q0, q1 in cases:
        d = np.sqrt(segment_distance2(p0, p1, q0, q1))
        ref = _sampled(p0, p1, q0, q1)
        step = np.linalg.norm(p1 - p0) / 4000
        assert d <= ref + 1e-12                  # never above a distance actually attained
        assert ref - d <= step + 1e-12           # and within the sampling's resolution of it
        assert abs(d - np.sqrt(segment_distance2(q0, q1, p0, p1))) <= 1e-12


def _tetra(top_axis, z, up):
    """A tetrahedron with one edge along ``top_axis`` at height z, the rest on the side ``up`` (±1)."""
    e = np.eye(3)[top_axis]
    o = np.eye(3)[1 - top_axis]
    V = np.array([-e + [0, 0, z], e + [0, 0, z], o * 0.3 + [0, 0, z - up * 1.5], -o * 0.3 + [0, 0, z - up * 1.5]])
    F = np.array([[0, 1, 2], [1, 0, 3], [0, 2, 3], [1, 3, 2]])
    # outward orientation
    c = V.mean(axis=0)
    for k, f in enumerate(F):
        n = np.cross(V[f[1]] - V[f[0]], V[f[2]] - V[f[0]])
        if n @ (V[f].mean(axis=0) - c) < 0:
            F[k] = f[[0, 2, 1]]
    return V, F


def test_crossing_ridges_lower_the_caps_only_through_the_edge_pass():
    gap, delta = 0.05, 0.2
    A = _tetra(0, 0.5 * gap, -1)          # ridge along x at z = +gap/2, body above
    B = _tetra(1, -0.5 * gap, 1)          # ridge along y at z = −gap/2, body below
    field = ContactField(delta)
    off = field.evaluate([A[0], B[0]], [A[1], B[1]], [np.ones(4), np.ones(4)])
    assert np.all(off.cap == delta)        # the vertex pass alone does not see the ridges
    field.edge_caps = True
    r = field.evaluate([A[0], B[0]], [A[1], B[1]], [np.ones(4), np.ones(4)])
    # every vertex is ≈ 1 from the other tetrahedron: no vertex–triangle pair within δ
    assert r.records[0].size == 0
    # the two ridges are gap apart: their four end vertices take that cap
    ridge = [0, 1, 4, 5]
    assert np.allclose(r.cap[ridge], gap, rtol=0, atol=1e-12)
    assert np.all(r.cap[[2, 3, 6, 7]] == delta)


def test_edge_candidates_are_the_brute_force_set():
    from solver.contact.edges import edge_candidates
    from solver.contact.grid import TriangleGrid
    from solver.mesh.mesh import icosphere
    rng = np.random.default_rng(5)
    m = icosphere(1, 1.0)
    for gap in (0.02, 0.1, 0.3):
        R = np.linalg.qr(rng.standard_normal((3, 3)))[0]
        Xb = m.vertices @ R.T + [2.0 + gap, 0.0, 0.0]
        X = np.concatenate([m.vertices, Xb])
        T = np.concatenate([m.faces, m.faces + len(m.vertices)]).astype(np.int64)
        owner_v = np.repeat([0, 1], len(m.vertices))
        owner_t = np.repeat([0, 1], len(m.faces))
        E, TE = edge_table(T)
        owner_e = owner_v[E[:, 0]]
        reach = 0.25
        grid = TriangleGrid(X, T, reach)
        out_e, out_f = np.empty(100000, np.int64), np.empty(100000, np.int64)
        n = edge_candidates(X, E, owner_e, TE, owner_t, reach, grid.origin, grid.h, grid.mask, grid.dims,
                            grid.start, grid.entries, -1, out_e, out_f)
        found = set(zip(out_e[:n].tolist(), out_f[:n].tolist()))
        assert len(found) == n                                        # each pair once
        ea, eb = np.flatnonzero(owner_e == 0), np.flatnonzero(owner_e == 1)
        brute = {(int(i), int(j)) for i in ea for j in eb
                 if segment_distance2(X[E[i, 0]], X[E[i, 1]], X[E[j, 0]], X[E[j, 1]]) < reach * reach}
        assert found == brute and (gap > reach or brute)


def test_population_edge_filter_runs_keeps_every_gap_and_resumes(tmp_path):
    """Population(edge_filter=True): cells pushed into each other keep 0 vertices inside and 0 edge
    crossings (counted every 10 steps over 120), and the flag survives a checkpoint."""
    import pytest
    import solver
    s = solver.Scene(level=1, radius=1.0, kappa=0.01, gamma1=0.4, mesh_motion="ale", polarity=(1.0, 0.0, 0.0))
    t = s.replace(polarity=(-1.0, 0.0, 0.0))
    pop = solver.Population([s, t], [[0, 0, 0], [2.05, 0.3, 0.1]], cell_adhesion=0.3, cell_range=0.15,
                            edge_filter=True)
    assert pop.field.edge_caps
    touched = 0.0
    for _ in range(12):
        pop.step(10)
        assert int(pop.interpenetrations().sum() + pop.edge_crossings().sum()) == 0
        touched = max(touched, pop.contact_area(0, 1))
    assert touched > 0 and pop.field._edge_verlet["e"].size > 0      # in contact, edge pairs listed
    back = solver.Population.from_checkpoint(pop.save_checkpoint(tmp_path / "p"))
    assert back.edge_filter and back.field.edge_caps
    with pytest.raises(ValueError, match="edge_filter"):
        solver.Population(s, [[0, 0, 0]], edge_filter="yes")
