"""wall_crossings() checks edges against the walls whose free side is not convex (Grid, Pore): an edge
whose two corners are free can still cut through such a wall between them, and the check finds it."""
import numpy as np
import pytest

from solver.walls import Grid, Plane
from solver.walls.checks import crossings, edges_crossing, mesh_edges
from solver.walls.distance import signed_distance
from solver.walls.shapes import Pore


def _slab(thickness=0.3, lo=-3.0, h=0.25):
    # a thin wall |x| < thickness/2 as a sampled signed distance (free on both sides)
    n = int(round(-2 * lo / h)) + 1
    x = lo + h * np.arange(n)
    X = np.broadcast_to(x[:, None, None], (n, n, n))
    return Grid(np.abs(X) - thickness / 2, (lo, lo, lo), h)


def test_an_edge_through_a_thin_grid_wall_is_a_crossing_its_corners_are_not():
    wall = _slab()
    X = np.array([[-0.6, 0.0, 0.0], [0.6, 0.1, 0.0], [-0.6, 1.0, 0.0], [-1.5, 0.5, 0.3]])
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    edges = mesh_edges(faces)
    hit = edges_crossing(wall, X, edges)
    assert [tuple(edges[i]) for i in hit] == [(0, 1), (1, 2)]   # the two edges from x = 0.6 to x = −0.6
    assert crossings([wall], X, faces) == 2                 # no vertex is inside: the edges are the crossings


def test_edges_near_a_grid_wall_but_clear_of_it_are_not_crossings():
    wall = _slab()
    rng = np.random.default_rng(2)
    P = rng.uniform(-2.0, 2.0, size=(1000, 3))
    d = np.empty(P.shape[0])
    signed_distance(wall, P, d, np.empty_like(P))
    P = P[d > 1e-3][:400]                               # free points (the interpolant's slab is |x| ≤ x* < 0.25)
    E = rng.integers(0, 400, size=(3000, 2))
    E = E[E[:, 0] != E[:, 1]]
    hit = set(edges_crossing(wall, P, E).tolist())
    same_side = np.sign(P[E[:, 0], 0]) == np.sign(P[E[:, 1], 0])
    assert hit == set(np.flatnonzero(~same_side).tolist())   # exactly the edges that go from one side to the other
    assert 0 < len(hit) < len(E)


def test_a_chord_across_the_pores_taper_is_a_crossing():
    pore = Pore(axis=(1.0, 0.0, 0.0), channel_radius=6.0, pore_radius=3.0, pore_length=4.0, taper_length=4.0)
    # two points in the wide channel on either side of the pore, at a radius larger than the pore's
    X = np.array([[-8.0, 4.5, 0.0], [8.0, 4.5, 0.0], [-8.0, 0.0, 0.0], [8.0, 0.0, 0.0]])
    E = np.array([[0, 1], [2, 3], [0, 2]])
    assert edges_crossing(pore, X, E).tolist() == [0]      # the off-axis chord cuts the wall; the axis does not


@pytest.mark.parametrize("wall", [Plane((0, 0, -1.0), (0, 0, 1))])
def test_convex_free_sides_need_no_edge_check(wall):
    X = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    assert edges_crossing(wall, X, np.array([[0, 1]])).size == 0
