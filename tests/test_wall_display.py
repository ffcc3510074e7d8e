"""Wall drawings (solver/walls/display.py): every vertex on the wall's zero set, faces oriented to
the free side, closed where the surface is closed, clipped to the box, bad input named."""
import numpy as np
import pytest

from solver.walls import Box, Cylinder, Grid, Plane, Sphere
from solver.walls.display import bounded, display_box, display_mesh, marching_tetrahedra
from solver.walls.distance import signed_distance

LO, HI = np.array([-20.0, -18.0, -16.0]), np.array([20.0, 18.0, 16.0])


def _grid_sphere(radius=10.6, n=29, lo=-14.0):
    x = np.linspace(lo, -lo, n)
    X, Y, Z = np.meshgrid(x, x, x, indexing="ij")
    return Grid(radius - np.sqrt(X ** 2 + Y ** 2 + Z ** 2), (lo, lo, lo), x[1] - x[0])


def _d(wall, X):
    d, g = np.empty(len(X)), np.empty((len(X), 3))
    signed_distance(wall, np.ascontiguousarray(X, dtype=float), d, g)
    return d, g


def _edge_uses(F):
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    return np.unique(e, axis=0, return_counts=True)[1]


def _check(wall, V, F, closed):
    assert V.dtype == np.float64 and V.ndim == 2 and V.shape[1] == 3
    assert F.dtype == np.int32 and F.ndim == 2 and F.shape[1] == 3 and len(F)
    assert F.min() >= 0 and F.max() < len(V)
    assert len(np.unique(F)) == len(V)                                   # no unused vertex
    d, _ = _d(wall, V)
    scale = float(np.max(np.abs(V))) or 1.0
    assert np.abs(d).max() < 1e-9 * scale                                # on the zero set
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    assert (np.linalg.norm(n, axis=1) > 0).all()                         # no degenerate face
    _, g = _d(wall, V[F].mean(axis=1))
    assert (np.einsum("ij,ij->i", n, g) > 0).all()                       # normals to the free side
    directed = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    assert len(np.unique(directed, axis=0)) == len(directed)             # consistent orientation
    uses = _edge_uses(F)
    assert uses.max() == 2
    if closed:
        assert (uses == 2).all()
        assert len(V) - len(uses) + len(F) == 2                          # a sphere's Euler characteristic


@pytest.mark.parametrize("wall", [Sphere((11.0, 0, 0), 0.5), Sphere((0, 0, 0), 10.6, inside=True),
                                  Box((10.3, -2, -2), (14, 2, 2), rounding=0.5), Box((-1, -1, -1), (1, 2, 3)),
                                  Box((-10.6, -10.6, -10.6), (10.6, 10.6, 10.6), inside=True, rounding=3.0)],
                         ids=["ball", "container", "rounded-box", "box", "rounded-container"])
def test_closed_shapes_are_closed_and_exact(wall):
    V, F = display_mesh(wall, LO, HI)
    _check(wall, V, F, closed=True)


def test_plane_is_the_cut_polygon_of_the_box():
    wall = Plane((0, 0, -10.6), (0, 0.1, 1))
    V, F = display_mesh(wall, LO, HI)
    _check(wall, V, F, closed=False)
    assert ((V >= LO - 1e-9) & (V <= HI + 1e-9)).all()
    # the polygon spans the box: its x extent is the box's
    assert V[:, 0].min() == pytest.approx(LO[0]) and V[:, 0].max() == pytest.approx(HI[0])
    assert display_mesh(Plane((0, 0, 30.0), (0, 0, 1)), LO, HI)[0].shape == (0, 3)     # misses the box


def test_cylinder_tube_spans_the_box_along_its_axis():
    wall = Cylinder(10.5, (1, 0, 0))
    V, F = display_mesh(wall, LO, HI, resolution=32)
    _check(wall, V, F, closed=False)
    assert V[:, 0].min() <= LO[0] + 1e-9 and V[:, 0].max() >= HI[0] - 1e-9
    assert len(np.unique(np.round(np.arctan2(V[:, 2], V[:, 1]), 9))) == 32        # 32 segments around


@pytest.mark.parametrize("wall", [Sphere((0, 0, 0), 10.6, inside=True), _grid_sphere(),
                                  Box((-5, -4, -3), (5, 4, 3), rounding=1.5)], ids=["sphere", "grid", "box"])
def test_marching_tetrahedra_is_a_closed_consistent_surface(wall):
    V, F = marching_tetrahedra(wall, LO, HI, resolution=40)
    h = float(np.max(HI - LO)) / 39                       # the lattice spacing
    d, _ = _d(wall, V)
    assert np.abs(d).max() < 0.05 * h                     # on the zero set up to a sliver's corners
    assert np.median(np.abs(d)) < 1e-9                    # Newton-projected onto it
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    _, g = _d(wall, V[F].mean(axis=1))
    ok = np.linalg.norm(n, axis=1) > 0
    assert (np.einsum("ij,ij->i", n[ok], g[ok]) > 0).all()
    assert (_edge_uses(F) == 2).all()                     # closed (every edge in two faces)
    directed = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    assert len(np.unique(directed, axis=0)) == len(directed)


def test_grid_uses_the_fallback_and_stays_in_its_samples():
    wall = _grid_sphere()
    V, F = display_mesh(wall, LO, HI)
    assert len(F) and (_edge_uses(F) == 2).all()
    assert np.abs(_d(wall, V)[0]).max() < 0.05 * 28.0 / 47
    lo, hi = display_box(wall, [0, 0, 0], [1, 1, 1], 5.0)
    assert np.allclose(lo, -14.0) and np.allclose(hi, 14.0) and bounded(wall)
    assert not bounded(Plane()) and not bounded(Cylinder())


def test_open_fallback_surface_ends_at_the_box():
    wall = Plane((0, 0, 0.3), (0, 0, 1))                  # drawn by the fallback: edges only on the box faces
    V, F = marching_tetrahedra(wall, LO, HI, resolution=12)
    assert np.abs(V[:, 2] - 0.3).max() < 1e-12
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    u, c = np.unique(e, axis=0, return_counts=True)
    rim = np.unique(u[c == 1])
    on_side = (np.isclose(V[rim, 0], LO[0]) | np.isclose(V[rim, 0], HI[0]) | np.isclose(V[rim, 1], LO[1])
               | np.isclose(V[rim, 1], HI[1]))
    assert on_side.all()


@pytest.mark.parametrize("args, field", [((LO, LO), "upper"), (([0, 0], HI), "lower"), ((LO, [np.nan, 1, 1]), "upper")])
def test_bad_box_is_named(args, field):
    with pytest.raises(ValueError, match=field):
        display_mesh(Sphere(), *args)


@pytest.mark.parametrize("res", [3, 2.5, True, "48"])
def test_bad_resolution_is_named(res):
    with pytest.raises(ValueError, match="resolution"):
        display_mesh(Sphere(), LO, HI, resolution=res)


def test_not_a_wall_is_named():
    with pytest.raises(ValueError, match="wall"):
        display_mesh(object(), LO, HI)
