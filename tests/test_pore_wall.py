"""The Pore wall (solver.Pore): validation, the exact distance against brute-force sampling of the
surface, the gradient against finite differences (continuous across the profile's joints),
config round trips, and a cell driven into a pore narrower than itself without crossings."""
import json
import math

import numpy as np
import pytest

import solver
from solver.walls import Pore, wall_from_config
from solver.walls.distance import signed_distance

PORES = [Pore((1, 0, 0), (0, 0, 0), 12.0, 5.0, 10.0, 8.0),
         Pore((0.3, -0.5, 0.8), (1.0, 2.0, -3.0), 10.25, 4.0, 0.0, 6.25),
         Pore((0, 0, 1), (0, 0, 5), 8.0, 7.5, 3.0, 1.0)]


def _frame(w):
    a = np.array(w.axis)
    e1 = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    return a, e1, np.cross(a, e1)


def _surface_samples(w, step=2e-3):
    """The meridian profile sampled about every ``step`` of arc length, from its four pieces (the
    pore segment, arc A, arc B, the channel segment, 20 l of it) and their mirror images: (z, ρ)."""
    h, lt, a, th = 0.5 * w.pore_length, w.taper_length, w.arc_radius, w.taper_angle
    rp, rc = w.pore_radius, w.channel_radius
    n_arc = max(2, int(a * th / step))
    phi = np.linspace(0.0, th, n_arc)
    zs = [np.linspace(0.0, h, max(2, int(h / step))),
          h + a * np.sin(phi), h + lt - a * np.sin(phi),
          np.linspace(h + lt, h + lt + 20.0, int(20.0 / step))]
    rs = [np.full(len(zs[0]), rp), rp + a - a * np.cos(phi), rc - a + a * np.cos(phi), np.full(len(zs[3]), rc)]
    z, r = np.concatenate(zs), np.concatenate(rs)
    return np.concatenate([z, -z]), np.concatenate([r, r])


def _points(w, rng, n):
    a, e1, e2 = _frame(w)
    z = rng.uniform(-w.half_length - 6.0, w.half_length + 6.0, n)
    rho = rng.uniform(0.0, w.channel_radius + 2.0, n)
    phi = rng.uniform(0.0, 2 * np.pi, n)
    X = np.array(w.point) + z[:, None] * a + rho[:, None] * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
    return X, z, rho


@pytest.mark.parametrize("make, field", [
    (lambda: Pore((0, 0, 0)), "Pore.axis"),
    (lambda: Pore(point=(0, float("nan"), 0)), "Pore.point"),
    (lambda: Pore(channel_radius=-1.0), "Pore.channel_radius"),
    (lambda: Pore(channel_radius=6.0, pore_radius=6.0), "Pore.pore_radius"),
    (lambda: Pore(pore_radius=0.0), "Pore.pore_radius"),
    (lambda: Pore(pore_length=-1.0), "Pore.pore_length"),
    (lambda: Pore(taper_length=0.0), "Pore.taper_length"),
    (lambda: Pore(taper_length=float("inf")), "Pore.taper_length"),
    (lambda: Pore(channel_radius=12.0, pore_radius=5.0, taper_length=6.9), "Pore.taper_length"),
])
def test_bad_pore_names_the_field(make, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        make()


def test_profile_is_c1_and_reaches_both_radii():
    w = PORES[0]
    z = np.linspace(0.0, w.half_length + 3, 200001)
    f = w.radius_at(z)
    assert math.isclose(f[0], w.pore_radius, rel_tol=1e-14) and f[-1] == w.channel_radius
    assert np.all(np.diff(f) >= -1e-15)                      # monotone taper
    slope = np.diff(f) / np.diff(z)
    assert np.abs(np.diff(slope)).max() < 1e-2               # no jump in the slope (C¹)
    assert np.all(w.radius_at(-z) == f)                      # mirror symmetric


@pytest.mark.parametrize("w", PORES)
def test_distance_matches_brute_force_sampling(w):
    rng = np.random.default_rng(3)
    X, z, rho = _points(w, rng, 150)
    d = np.empty(len(X))
    signed_distance(w, X, d, np.empty_like(X))
    zs, fs = _surface_samples(w)
    # the nearest surface point lies in the point's meridian half plane: a 2-D brute force
    brute = np.sqrt((z[:, None] - zs[None, :]) ** 2 + (rho[:, None] - fs[None, :]) ** 2).min(axis=1)
    sign = np.where(rho < w.radius_at(z), 1.0, -1.0)
    spacing = 2e-3
    assert np.all(np.abs(d - sign * brute) < spacing)          # the sampled curve is that fine
    # and in 3-D, against revolved samples, for a few points (the meridian reduction is exact)
    a, e1, e2 = _frame(w)
    phi = np.linspace(0, 2 * np.pi, 181)[:-1]
    zc = zs[::25]
    fc = fs[::25]
    S = (np.array(w.point) + zc[:, None, None] * a
         + fc[:, None, None] * (np.cos(phi)[None, :, None] * e1 + np.sin(phi)[None, :, None] * e2)).reshape(-1, 3)
    for i in range(2):
        b3 = np.linalg.norm(S - X[i], axis=1).min()
        assert abs(abs(d[i]) - b3) < 0.05 * max(1.0, abs(d[i])) + 20 * spacing


@pytest.mark.parametrize("w", PORES)
def test_gradient_is_unit_and_matches_finite_differences(w):
    rng = np.random.default_rng(5)
    X, z, rho = _points(w, rng, 300)
    X = X[rho > 0.5]                                  # off the axis, where ρ̂ is defined
    d = np.empty(len(X))
    g = np.empty_like(X)
    signed_distance(w, X, d, g)
    X = X[np.abs(d) < 2.0]                            # near the wall, away from the medial axis
    g = g[np.abs(d) < 2.0]
    assert np.allclose(np.linalg.norm(g, axis=1), 1.0, atol=1e-12)
    h = 1e-6
    fd = np.empty_like(X)
    dp, dm = np.empty(len(X)), np.empty(len(X))
    for k in range(3):
        E = np.zeros(3)
        E[k] = h
        signed_distance(w, X + E, dp, np.empty_like(X))
        signed_distance(w, X - E, dm, np.empty_like(X))
        fd[:, k] = (dp - dm) / (2 * h)
    assert np.abs(fd - g).max() < 1e-5


def test_gradient_is_continuous_across_the_joints():
    w = PORES[0]
    a, e1, _ = _frame(w)
    h = 0.5 * w.pore_length
    joints = [h, h + 0.5 * w.taper_length, h + w.taper_length]
    for zj in joints:
        for side in (1.0, -1.0):
            zz = side * zj
            n = 0.3                                    # a point 0.3 l off the wall, into the lumen
            base = np.array(w.point) + zz * a + (w.radius_at(zz) - n) * e1
            eps = 1e-7
            P = np.array([base - eps * a, base + eps * a])
            d, g = np.empty(2), np.empty((2, 3))
            signed_distance(w, P, d, g)
            assert np.abs(g[0] - g[1]).max() < 1e-5
            assert abs(d[0] - d[1]) < 1e-6


@pytest.mark.parametrize("w", PORES)
def test_config_round_trip(w):
    cfg = json.loads(json.dumps(w.config()))
    assert wall_from_config(cfg) == w
    scene = solver.Scene(walls=(w,), wall_range=0.5)
    d = json.loads(json.dumps(scene.to_dict()))
    back = solver.Scene(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})
    assert back == scene and back.walls == (w,)


def test_checkpoint_in_a_pore_continues_bitwise(tmp_path):
    w = Pore((1, 0, 0), (7.0, 0, 0), 5.2, 3.5, 2.0, 4.0)
    scene = solver.Scene(radius=5.0, level=2, gamma1=0.4, mesh_motion="ale", walls=(w,), wall_range=0.4,
                         dt_control="displacement")
    sim = solver.Simulation(scene)
    sim.step(20)
    back = solver.Simulation.from_checkpoint(sim.save_checkpoint(tmp_path / "c.npz"))
    assert back.scene.walls == (w,)
    sim.step(10)
    back.step(10)
    assert np.array_equal(np.asarray(sim.vertices), np.asarray(back.vertices))


def test_pore_is_a_solver_wall():
    assert solver.Pore is Pore
    assert math.isclose(PORES[0].taper_length, 2 * PORES[0].arc_radius * math.sin(PORES[0].taper_angle))


def test_cell_driven_into_a_narrower_pore_never_crosses():
    """A polarized cell (R = 5, level 2) pushed into a pore of radius 0.6 R: it enters, crossings 0."""
    w = Pore((1, 0, 0), (9.0, 0, 0), 5.2, 3.0, 2.0, 4.0)
    scene = solver.Scene(radius=5.0, level=2, gamma1=0.4, polarity=(1, 0, 0), mesh_motion="ale", xi=0.5,
                         dt_control="displacement", walls=(w,), wall_range=0.4, wall_friction=0.5)
    sim = solver.Simulation(scene)
    x0 = float(np.asarray(sim.vertices)[:, 0].max())
    for _ in range(8):
        sim.run(t_end=sim.time + 5.0)
        assert sim.wall_crossings() == 0
    front = float(np.asarray(sim.vertices)[:, 0].max())
    assert front > 9.0 - 1.0 and front > x0 + 2.0               # the front reached the pore's middle
    assert sim._wall_term().distances(np.asarray(sim.vertices)).min() > 0
