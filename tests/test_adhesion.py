"""Adhesion and remeshing with walls: remesh passes never put a vertex inside a wall (property test over
splits and collapses next to a plane and wrapped around a ball obstacle), the remesher's energy includes
the contact term, and a cell spreads on an adhesive plane to the Young–Dupré angle with 0 crossings."""
import math

import numpy as np
import pytest

import solver
from solver.physics.walls import WallTerm
from solver.remesh.remesher import RemeshParams, Remesher
from solver.remesh.walls import FLOOR_FRACTION, WallGuard
from solver.walls import Plane, Sphere
from solver.walls.checks import crossings
from solver.walls.distance import signed_distance

R = 10.0


def _pressed(X, wall, gap, rng):
    """X with every vertex that is closer than ``gap`` to ``wall`` (or inside it) moved on to the level
    d = gap·u, u uniform in [0.5, 1]: a membrane flattened on a plane or wrapped round a ball."""
    X = X.copy()
    d = np.empty(X.shape[0])
    g = np.empty_like(X)
    signed_distance(wall, X, d, g)
    idx = np.flatnonzero(d < gap)
    target = gap * rng.uniform(0.5, 1.0, idx.size)
    X[idx] += ((target - d[idx]) / np.einsum("ij,ij->i", g[idx], g[idx]))[:, None] * g[idx]
    return X


def _remeshed(wall, l_ratio, seed, gap, passes=3):
    """Passes with the target length ``l_ratio`` × the mean edge on a level-3 cell pressed on ``wall`` to
    within ``gap``; yields (X, faces, report, the floors before the pass) after each pass (first the start: no report)."""
    rng = np.random.default_rng(seed)
    m = solver.icosphere(3, R)
    X = m.vertices + rng.normal(scale=0.05, size=m.vertices.shape)
    X = _pressed(X, wall, gap, rng)
    faces, topo = m.faces, m.topology
    term = WallTerm([wall], range=0.5, adhesion=0.4)
    mean = float(np.linalg.norm(X[topo.edges[:, 0]] - X[topo.edges[:, 1]], axis=1).mean())
    rem = Remesher(RemeshParams(l_d=l_ratio * mean, lam_relax=0.3, lam_acc=1.0), kappa=0.1, pi0=0.2, v_ref=4000.0,
                   terms=[term])
    guard = WallGuard([wall])
    yield X, faces, None, None
    for _ in range(passes):
        floors = guard.floors(X, faces)
        res = rem.run(X, faces, topo)
        X, faces, topo = res.vertices, res.faces, res.topology
        yield X, faces, res.report, floors


PLANE = Plane((0.0, 0.0, -R - 0.05), (0.0, 0.3, 1.0))
BALL = Sphere((R + 2.5, 0.0, 0.0), 3.5)


@pytest.mark.parametrize("wall, gap", [(PLANE, 0.1), (BALL, 0.3)], ids=["plane", "ball"])
@pytest.mark.parametrize("l_ratio", [0.6, 1.6], ids=["splits", "collapses"])
def test_remeshing_near_a_wall_never_puts_a_vertex_inside(wall, gap, l_ratio):
    """Passes that split (l_d = 0.6 × the mean edge) or collapse (1.6 ×) the edges of a membrane pressed
    flat on a tilted plane, or wrapped round a ball obstacle: every vertex stays above the floor (half the
    smallest gap before the pass), no face is pierced, and no pass is refused."""
    projected = ops = 0
    for X, faces, rep, floors in _remeshed(wall, l_ratio, 0, gap):
        assert crossings([wall], X, faces) == 0
        d = np.empty(X.shape[0])
        signed_distance(wall, X, d, np.empty_like(X))
        if rep is not None:
            assert rep.refused == ""
            assert d.min() >= floors[0, 0] * (1 - 1e-12) > 0      # never inside, never in the hard core
            projected += rep.wall_projections
            ops += rep.counts["split"] + rep.counts["collapse"]
    assert ops > 100                                           # the passes did split / collapse at the wall
    if wall is BALL and l_ratio > 1:
        assert projected > 0           # collapses round the ball made faces through it, moved back out


def test_guard_projects_a_point_back_to_its_floor_and_refuses_a_pierced_face():
    guard = WallGuard([BALL])
    X = np.array([[R + 2.5 - 3.6, 0.0, 0.0], [R + 2.5 - 3.4, 0.1, 0.0]])    # gap 0.1, and inside by 0.1
    floors = guard.floors(X[:1])
    assert floors[0, 0] == pytest.approx(FLOOR_FRACTION * 0.1)
    assert guard.project(X, floors) == 1
    d, _ = guard.distances(X)
    assert d[0, 1] == pytest.approx(floors[0, 0], rel=1e-6) and d[0, 0] == pytest.approx(0.1)
    # a face spanning the ball, its corners outside
    c = np.array(BALL.center)
    tri = np.array([c + [-4, -4, -4], c + [-4, 8, -4], c + [-4, -4, 8]]) + [5.0, 0, 0]
    assert "pierced" in guard.refusal(tri, np.array([[0, 1, 2]]), np.zeros((1, 2)))


def test_remesher_energy_includes_the_contact_term():
    m = solver.icosphere(2, R)
    wall = Plane((0.0, 0.0, -R - 0.1), (0.0, 0.0, 1.0))
    term = WallTerm([wall], range=0.5, adhesion=0.4)
    with_wall = Remesher(RemeshParams(l_d=3.0), terms=[term])
    without = Remesher(RemeshParams(l_d=3.0))
    u1 = with_wall._constraints(m.faces, m.topology, m.n_vertices).values(m.vertices, lambda *a: (None, None),
                                                                          np.zeros((m.n_vertices, 0)), np.zeros(3))
    u0 = without._constraints(m.faces, m.topology, m.n_vertices).values(m.vertices, lambda *a: (None, None),
                                                                        np.zeros((m.n_vertices, 0)), np.zeros(3))
    geo_A = solver.Simulation(solver.Scene(level=2, radius=R)).vertex_areas
    d = term.distances(m.vertices)[0]
    from solver.walls.law import evaluate
    expected = float(geo_A @ evaluate(d, 0.5, 0.4)[0])
    assert expected < 0
    assert u1[3] - u0[3] == pytest.approx(expected, rel=1e-9)


def _spread(start_deg, level=3, t=40.0):
    from solver.validation.confinement_adhesion import adhesion_scene, apparent_angle, spread_cell
    scene = adhesion_scene(0.4, level=level)
    sim, history, _ = spread_cell(scene, start_deg, t_relax=t, quality_passes=3)
    return apparent_angle(sim), history


@pytest.mark.slow
@pytest.mark.parametrize("start, direction", [(140.0, -1), (112.0, 1)], ids=["advances", "recedes"])
def test_contact_line_moves_towards_young_dupre_without_crossings(start, direction):
    """A cap less spread than Young–Dupré's 126.9° (W = 0.4) spreads, one more spread retracts (Lagrangian
    vertices with remeshing, level 3, 40 τ); no vertex or face ever crosses the wall."""
    st, history = _spread(start)
    assert st["crossings"] == 0
    angles = [a for _, a in history]
    assert direction * (angles[-1] - start) > 1.0          # the line moved (the angle's noise is ~0.2°)


@pytest.mark.slow
def test_spread_cell_angle_approaches_young_dupre_with_the_level():
    """The validation row at W = 0.4 (levels 3 and 4, δ = 3): the apparent angle at both levels is within 2°
    of the soft-law continuum at the measured pressure and, shifted by the continuum's finite-δ correction,
    of Young–Dupré; the level-4 error is the smaller; no vertex or face crosses the wall
    (docs/theory/confinement.md §5.4, §6 (b))."""
    from solver.validation.confinement_adhesion import case_adhesion
    res = case_adhesion(adhesions=(0.4,))
    err = {r["level"]: abs(r["rel_error"]) for r in res.rows if r["quantity"].startswith("contact_angle_deg vs")}
    assert err[4] < err[3]
    assert all(r["simulated"] == 0 for r in res.rows if r["quantity"].startswith("wall_crossings"))
    assert res.passed, [r for r in res.rows if not r["passed"]]
