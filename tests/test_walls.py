"""Walls: shapes and their validation, signed distances, the contact law, exact forces, the wall
forces as −∂E/∂(wall position), scene/checkpoint round trips, and wall crossings (always 0)."""
import json
import math

import numpy as np
import pytest

import solver
from solver.walls import Box, Cylinder, Grid, Plane, Sphere, wall_from_config
from solver.walls.checks import crossings, faces_piercing
from solver.walls.distance import signed_distance
from solver.walls.law import WELL_POSITION, evaluate

R = 10.0


def _grid_sphere(radius=10.6, n=29, lo=-14.0):
    x = np.linspace(lo, -lo, n)
    X, Y, Z = np.meshgrid(x, x, x, indexing="ij")
    return Grid(radius - np.sqrt(X ** 2 + Y ** 2 + Z ** 2), (lo, lo, lo), x[1] - x[0])


WALLS = [Plane((0, 0, -10.6), (0, 0.1, 1)), Cylinder(10.5, (1, 0, 0)), Sphere((11.0, 0, 0), 0.5),
         Sphere((0, 0, 0), 10.6, inside=True), Box((10.3, -2, -2), (14, 2, 2), rounding=0.5),
         Box((-10.6, -10.6, -10.6), (10.6, 10.6, 10.6), inside=True, rounding=3.0), _grid_sphere()]


# -- bad input ------------------------------------------------------------------------------------
@pytest.mark.parametrize("make, field", [
    (lambda: Plane((0, 0, 0), (0, 0, 0)), "Plane.normal"),
    (lambda: Plane((0, float("nan"), 0), (0, 0, 1)), "Plane.point"),
    (lambda: Cylinder(-1.0), "Cylinder.radius"),
    (lambda: Cylinder(1.0, (0, 0, 0)), "Cylinder.axis"),
    (lambda: Sphere((0, 0, 0), 0.0), "Sphere.radius"),
    (lambda: Box((0, 0, 0), (1, -1, 1)), "Box.upper"),
    (lambda: Box((0, 0, 0), (1, 1, 1), rounding=0.7), "Box.rounding"),
    (lambda: Grid(np.full((4, 4, 4), np.nan)), "Grid.values"),
    (lambda: Grid(np.ones((4, 4, 4)), spacing=0.0), "Grid.spacing"),
    (lambda: Grid(np.ones((4, 4, 4)), spacing=-1.0), "Grid.spacing"),
    (lambda: Grid(np.ones((3, 4, 4))), "Grid.values"),
    (lambda: solver.Scene(walls=(Plane((0, 0, -11), (0, 0, 1)),), wall_range=-1.0), "Scene.wall_range"),
    (lambda: solver.Scene(walls=(Plane((0, 0, -11), (0, 0, 1)),), wall_adhesion=-0.1), "Scene.wall_adhesion"),
    (lambda: solver.Scene(walls=(Plane((0, 0, -11), (0, 0, 1)),), wall_friction=-1.0), "Scene.wall_friction"),
    (lambda: solver.Scene(walls=({"type": "torus"},)), "Scene.walls[0]"),
    (lambda: solver.Scene(walls=3), "Scene.walls"),
])
def test_bad_wall_input_names_the_field(make, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.").replace("[", r"\[").replace("]", r"\]")):
        make()


def test_a_wall_through_the_initial_cell_is_refused():
    scene = solver.Scene(walls=(Plane((0, 0, 9.0), (0, 0, -1)),))
    with pytest.raises(ValueError, match=r"Scene\.walls\[0\].*vertex \d+ of the cell lies inside"):
        solver.Simulation(scene)
    sim = solver.Simulation(scene.replace(walls=(Plane((0, 0, -10.3), (0, 0, 1)),)))
    with pytest.raises(ValueError, match=r"set_walls: walls\[0\].*inside"):
        sim.set_walls((Plane((0, 0, -9.0), (0, 0, 1)),))
    assert sim.scene.walls[0].point[2] == -10.3           # a refused placement changes nothing


# -- distances, law, forces ---------------------------------------------------------------------------
@pytest.mark.parametrize("wall", WALLS, ids=lambda w: type(w).__name__)
def test_distance_gradient_is_the_derivative(wall):
    rng = np.random.default_rng(3)
    P = rng.normal(size=(300, 3)) * 8
    d, g = np.empty(300), np.empty((300, 3))
    signed_distance(wall, P, d, g)
    h = 1e-6
    for c in range(3):
        dp, dm = np.empty(300), np.empty(300)
        Pp, Pm = P.copy(), P.copy()
        Pp[:, c] += h
        Pm[:, c] -= h
        signed_distance(wall, Pp, dp, np.empty_like(P))
        signed_distance(wall, Pm, dm, np.empty_like(P))
        ok = np.isfinite(d) & np.isfinite(dp) & np.isfinite(dm)
        assert np.allclose((dp - dm)[ok] / (2 * h), g[ok, c], atol=1e-6)


def test_analytic_distances_are_exact_and_the_grid_converges_to_them():
    rng = np.random.default_rng(4)
    P = rng.normal(size=(400, 3)) * 5
    d, g = np.empty(400), np.empty((400, 3))
    signed_distance(Sphere((0, 0, 0), 10.6, inside=True), P, d, g)
    assert np.allclose(d, 10.6 - np.linalg.norm(P, axis=1))
    assert np.allclose(np.linalg.norm(g, axis=1), 1.0)
    errs = []
    keep = (np.linalg.norm(P, axis=1) > 3.0) & (np.abs(P).max(axis=1) < 13.0)   # inside the grid, off the kink
    for n in (29, 57):
        dg = np.empty(400)
        signed_distance(_grid_sphere(n=n), P, dg, np.empty((400, 3)))
        errs.append(np.abs(dg - d)[keep].max())
    assert errs[1] < errs[0] / 4                          # cubic interpolation: error falls ≥ 4× per halving
    signed_distance(Box((-1, -1, -1), (1, 1, 1), rounding=0.5), np.array([[3.0, 0, 0], [2.0, 2.0, 0]]), d[:2], g[:2])
    assert np.allclose(d[:2], [2.0, math.hypot(1.5, 1.5) - 0.5])


def test_contact_law_is_c2_with_a_well_of_depth_w_and_a_diverging_barrier():
    delta, W = 0.8, 0.6
    d = np.linspace(1e-4, 1.5 * delta, 20001)
    phi, dphi, ddphi, s = evaluate(d, delta, W)
    assert phi.min() == pytest.approx(-W, abs=1e-6)
    assert d[np.argmin(phi)] == pytest.approx(WELL_POSITION * delta, abs=2 * (d[1] - d[0]))
    assert phi[0] > 5.0 and np.all(phi[d >= delta] == 0) and np.all(s[d >= delta] == 0)
    for f, df in ((phi, dphi), (dphi, ddphi)):            # derivatives consistent, no jumps (C²)
        fd = np.gradient(f, d)
        mid = (d > 0.05 * delta) & (d < 1.4 * delta)
        assert np.allclose(fd[mid], df[mid], atol=1e-3 * np.abs(df[mid]).max())
    assert np.abs(np.diff(ddphi[d > 0.1 * delta])).max() < 0.05 * np.abs(ddphi[d > 0.1 * delta]).max()
    assert s[0] == pytest.approx(1.0, abs=1e-9) and np.all(np.diff(s) <= 1e-15)


def _scene(**kw):
    walls = (Plane((0, 0, -10.4), (0, 0, 1)), Plane((0, 0, 10.3), (0, 0.05, -1)), Sphere((10.6, 0, 0), 0.4))
    return solver.Scene(kappa=0.5, walls=walls, wall_range=1.0, **kw)


def test_forces_are_the_exact_gradient_of_the_energy_with_walls():
    sim = solver.Simulation(_scene(wall_adhesion=0.3, wall_friction=1.0))
    x = np.array(sim.vertices) + np.random.default_rng(5).normal(size=sim.vertices.shape) * 0.05
    F = sim.force_at(x)
    d = sim._wall_term().distances(x).min(axis=0)
    h = 1e-6
    for i in np.argsort(d)[:6]:
        for c in range(3):
            xp, xm = x.copy(), x.copy()
            xp[i, c] += h
            xm[i, c] -= h
            fd = -(sim.energy_at(xp).total - sim.energy_at(xm).total) / (2 * h)
            assert fd == pytest.approx(F[i, c], rel=1e-5, abs=1e-6)
    assert "contact" in sim.energies and sim.energies["contact"] < 0


def test_wall_force_is_minus_the_energy_derivative_in_the_wall_position():
    sim = solver.Simulation(_scene(wall_adhesion=0.3))
    F = sim.wall_forces()
    x = np.array(sim.vertices)
    h = 1e-6
    walls = sim.scene.walls
    for k, w in enumerate(walls[:2]):
        for c in range(3):
            e = []
            for sgn in (1, -1):
                off = np.zeros(3)
                off[c] = sgn * h
                moved = list(walls)
                moved[k] = w.translated(off)
                sim.set_walls(moved)
                e.append(sim.energy_at(x)["contact"])
            assert -(e[0] - e[1]) / (2 * h) == pytest.approx(F[k, c], rel=1e-5, abs=1e-7)
    sim.set_walls(walls)
    area = sim.contact_area()
    assert area.shape == (3,) and area[0] > 0 and np.all(area <= sim.area)


# -- round trips ---------------------------------------------------------------------------------------
def test_scene_with_every_wall_type_round_trips_through_json():
    scene = solver.Scene(walls=tuple(WALLS[:6]) + (_grid_sphere(n=8),), wall_range=0.5, wall_adhesion=0.2,
                         wall_friction=1.5)
    d = json.loads(json.dumps(scene.to_dict()))
    back = solver.Scene(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})
    assert back == scene
    assert all(wall_from_config(w.config()) == w for w in scene.walls)
    over = solver.Scene().with_overrides(['walls=[{"type": "plane", "point": [0, 0, -11], "normal": [0, 0, 1]}]'])
    assert over.walls == (Plane((0, 0, -11), (0, 0, 1)),)


def test_checkpoint_with_walls_continues_bitwise(tmp_path):
    sim = solver.Simulation(_scene(wall_adhesion=0.3, wall_friction=1.0, dt_control="displacement"))
    sim.step(5)
    sim.set_walls((Plane((0, 0, -10.35), (0, 0, 1)),))
    sim.step(3)
    path = sim.save_checkpoint(tmp_path / "c.npz")
    back = solver.Simulation.from_checkpoint(path)
    assert back.scene.walls == sim.scene.walls
    sim.step(10)
    back.step(10)
    assert np.array_equal(np.asarray(sim.vertices), np.asarray(back.vertices))
    assert np.array_equal(sim.wall_forces(), back.wall_forces())


# -- non-penetration -----------------------------------------------------------------------------------
def test_faces_pierced_by_a_convex_obstacle_are_found():
    X = np.array([[-1.0, -1, 0], [2.0, -1, 0], [-1.0, 2, 0]])
    F = np.array([[0, 1, 2]])
    ball = Sphere((0.2, 0.2, 0.1), 0.3)                    # all three corners are outside it
    d = np.empty(3)
    signed_distance(ball, X, d, np.empty((3, 3)))
    assert np.all(d > 0)
    assert list(faces_piercing(ball, X, F)) == [0]
    assert list(faces_piercing(Box((0.0, 0.0, -0.1), (0.3, 0.3, 0.1)), X, F)) == [0]
    assert len(faces_piercing(Sphere((0.2, 0.2, 0.5), 0.3), X, F)) == 0


def test_no_crossing_while_plates_squeeze_hard():
    from solver.validation.confinement import plates_scene, squeeze
    sim = solver.Simulation(plates_scene(level=2))
    counts = []
    sim.run(t_end=0.5, observer=lambda s: counts.append(s.wall_crossings()), every=1)
    squeeze(sim, 9.0, rate=1.0)
    for _ in range(40):
        sim.step(5)
        counts.append(sim.wall_crossings())
    assert sum(counts) == 0
    assert sim.wall_forces()[1, 2] > 0                     # the cell pushes the top plate up


@pytest.mark.parametrize("seed", range(6))
def test_fuzzed_walls_and_steps_never_cross(seed):
    """Random walls near the cell, random law, steps far above the stability limit: 0 crossings."""
    rng = np.random.default_rng(seed)
    walls = []
    for _ in range(3):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        walls.append(Plane(tuple(-(R + rng.uniform(0.05, 0.6)) * n), tuple(n)))
    c = rng.normal(size=3)
    c *= (R + 1.2) / np.linalg.norm(c)
    walls.append(Sphere(tuple(c), 1.0))
    scene = solver.Scene(level=2, kappa=0.5, walls=tuple(walls), wall_range=float(rng.uniform(0.3, 1.5)),
                         wall_adhesion=float(rng.uniform(0, 1.5)), wall_friction=float(rng.uniform(0, 2)),
                         gamma1=float(rng.uniform(0, 0.5)), polarity=tuple(rng.normal(size=3)),
                         dt=float(rng.uniform(0.05, 0.5)))
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = solver.Simulation(scene, detect_blowup=False)
    total = 0
    for _ in range(60):
        try:
            sim.step(1)
        except solver.SolverError:
            break
        total += sim.wall_crossings()
    assert total == 0


@pytest.mark.slow
def test_no_crossing_over_a_long_channel_migration():
    from solver.validation.confinement import channel_scene, narrow
    sim = solver.Simulation(channel_scene(8.0, wall_friction=1.0))
    narrow(sim, 8.0)
    counts = []
    sim.run(t_end=sim.time + 100.0, observer=lambda s: counts.append(s.wall_crossings()), every=10)
    assert sum(counts) == 0 and len(counts) > 50
