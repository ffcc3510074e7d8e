"""Walls that move in time (Scene.wall_motion): the schedule and its validation, round trips through
scene.json and checkpoints (a resumed run is bitwise the uninterrupted one), the no-crossing guarantee
under relative motion (crossings counted: 0), the named failure of an impossible squeeze, the
friction of a moving wall, the composition with the other steppers and models, and render()."""
import json
import math

import numpy as np
import pytest

import solver
from solver.scene import _plates
from solver.walls import Plane, Sphere, WallMotion
from solver.walls.checks import crossings
from solver.walls.motion import SQUEEZE_FRACTION, opposed_plane_gap, translated


def _plates_scene(gap, speed, level=1, **kw):
    kw = {"dt_control": "displacement", "kappa": 0.1, **kw}
    return solver.Scene(radius=10.0, level=level, wall_range=0.5, **_plates(10.0, 0.5, gap, speed), **kw)


# -- the schedule -------------------------------------------------------------------------------
@pytest.mark.parametrize("make, field", [
    (lambda: WallMotion(-1, (0, 1), ((0, 0, 0), (0, 0, 1))), "WallMotion.wall"),
    (lambda: WallMotion(True, (0, 1), ((0, 0, 0), (0, 0, 1))), "WallMotion.wall"),
    (lambda: WallMotion(0, (), ()), "WallMotion.times"),
    (lambda: WallMotion(0, (1, 1), ((0, 0, 0), (0, 0, 1))), r"WallMotion.times\[1\]"),
    (lambda: WallMotion(0, (-1, 1), ((0, 0, 0), (0, 0, 1))), r"WallMotion.times\[0\]"),
    (lambda: WallMotion(0, (0, float("nan")), ((0, 0, 0), (0, 0, 1))), r"WallMotion.times\[1\]"),
    (lambda: WallMotion(0, (0, 1), ((0, 0, 0),)), "WallMotion.offsets"),
    (lambda: WallMotion(0, (0, 1), ((0, 0, 0), (0, 1))), r"WallMotion.offsets\[1\]"),
    (lambda: WallMotion(0, (0, 1), ((0, 0, 0), (0, 0, math.inf))), r"WallMotion.offsets\[1\]"),
    (lambda: solver.Scene(walls=(Plane((0, 0, -11), (0, 0, 1)),),
                          wall_motion=(WallMotion.linear(1, (0, 0, 1), 0, 1),)), r"Scene.wall_motion\[0\].wall"),
    (lambda: solver.Scene(walls=(Plane((0, 0, -11), (0, 0, 1)),),
                          wall_motion=(WallMotion.linear(0, (0, 0, 1), 0, 1),) * 2), r"Scene.wall_motion\[1\].wall"),
    (lambda: solver.Scene(wall_motion=(WallMotion.linear(0, (0, 0, 1), 0, 1),)), r"Scene.wall_motion\[0\]"),
    (lambda: solver.Scene(walls=(Plane((0, 0, -11), (0, 0, 1)),), wall_motion=({"wall": 0},)),
     r"Scene.wall_motion\[0\]"),
    (lambda: solver.Population([_plates_scene(14.0, 0.2, dt_control="fixed")], [(0, 0, 0)]),
     r"Population scenes\[0\].wall_motion"),
])
def test_bad_motion_names_the_field(make, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        make()


def test_the_offset_is_piecewise_linear_and_continuous():
    m = WallMotion(0, (1.0, 3.0, 4.0), ((0, 0, 0), (0, 0, 2.0), (1.0, 0, 2.0)))
    assert m.offset(0.0) == (0, 0, 0) and m.offset(10.0) == (1.0, 0, 2.0)      # held outside the schedule
    assert m.offset(2.0) == pytest.approx((0, 0, 1.0))
    for t in m.times:                                                          # continuous at the breakpoints
        assert np.allclose(m.offset(t - 1e-9), m.offset(t + 1e-9), atol=1e-8)
    rng = np.random.default_rng(0)
    for t in rng.uniform(0, 5, 50):                                            # ȯ is the slope
        h = 1e-6
        if any(abs(t - s) < 2 * h for s in m.times):
            continue
        fd = (np.subtract(m.offset(t + h), m.offset(t - h))) / (2 * h)
        assert np.allclose(fd, m.velocity(t), atol=1e-6)
    disp, linear, speed = m.step(2.0, 3.5)                     # a step across a breakpoint
    assert not linear and speed == pytest.approx(1.0) and np.allclose(disp, (0.5, 0, 1.0))


def test_translated_walls_keep_their_shape():
    x = np.linspace(-3, 3, 7)
    X, Y, Z = np.meshgrid(x, x, x, indexing="ij")
    g = solver.Grid(2.0 - np.sqrt(X ** 2 + Y ** 2 + Z ** 2), (-3, -3, -3), 1.0)
    P = np.random.default_rng(1).uniform(-2, 2, (40, 3))
    o = np.array([0.3, -0.2, 0.5])
    from solver.walls.distance import signed_distance
    for w in (Plane((0, 0, -1), (0, 1, 1)), solver.Cylinder(2.0, (1, 1, 0)), Sphere((1, 0, 0), 1.0),
              solver.Box((-1, -1, -1), (1, 2, 1), rounding=0.3), g):
        d0, d1 = np.empty(40), np.empty(40)
        signed_distance(w, P, d0, np.empty_like(P))
        signed_distance(translated(w, o), P + o, d1, np.empty_like(P))
        assert np.allclose(d0, d1, atol=1e-12), type(w).__name__


def test_motion_round_trips_scene_json_and_set():
    scene = solver.preset("plates")
    d = json.loads(json.dumps(scene.to_dict()))
    back = solver.Scene(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})
    assert back == scene and back.wall_motion == scene.wall_motion
    s = solver.Scene(walls=scene.walls).with_overrides([f"wall_motion={json.dumps(d['wall_motion'])}"])
    assert s.wall_motion == scene.wall_motion
    assert "wall_motion" in scene.terms


def test_set_walls_is_refused_with_motion_and_the_start_placement_is_checked():
    sim = solver.Simulation(_plates_scene(14.0, 0.2))
    with pytest.raises(ValueError, match="set_walls is invalid for a scene with Scene.wall_motion"):
        sim.set_walls(sim.walls)
    # a motion whose first offset puts a plate into the cell is refused at construction
    walls = (Plane((0, 0, -10.25), (0, 0, 1)),)
    with pytest.raises(ValueError, match=r"Scene\.walls\[0\].*inside"):
        solver.Simulation(solver.Scene(level=1, walls=walls, wall_range=0.5,
                                       wall_motion=(WallMotion(0, (0.0,), ((0, 0, 3.0),)),)))


# -- the guarantee under motion ---------------------------------------------------------------------
def _run_counting(sim, t_end, max_steps):
    """Step to t_end counting crossings at every step; (outcome, steps, crossings)."""
    n, bad = 0, 0
    try:
        while sim.time < t_end - 1e-9 and n < max_steps:
            sim.step(1)
            n += 1
            bad += sim.wall_crossings()
            assert np.isfinite(np.asarray(sim.vertices)).all()
    except solver.WallSqueezeError as e:
        return e, n, bad + sim.wall_crossings()
    return None, n, bad


def test_plates_follow_their_schedule_without_crossing():
    scene = _plates_scene(14.0, 1.0, level=2)
    sim = solver.Simulation(scene)
    err, n, bad = _run_counting(sim, 4.0, 5000)
    assert err is None and bad == 0 and sim.time >= 4.0 - 1e-9
    assert sim.walls == scene.walls_at(sim.time)                 # the placement is the schedule's
    assert sim.walls[1].point[2] == pytest.approx(7.0)           # at the final gap 14 since t = 3.25
    assert sim.scene.walls == scene.walls                        # the scene keeps the reference placement
    F = sim.wall_forces()
    assert F[1, 2] > 0 > F[0, 2]                                 # the cell pushes both plates apart
    assert np.asarray(sim.vertices)[:, 2].max() < 7.0


@pytest.mark.parametrize("seed", range(6))
def test_fuzzed_squeezes_never_cross(seed):
    """Random plate speeds and final gaps (some impossible), both steppers: every step is counted; a run
    either reaches its end or stops with a WallSqueezeError, never a crossing, NaN or endless steps."""
    rng = np.random.default_rng(100 + seed)
    speed, gap = float(rng.uniform(0.3, 6.0)), float(rng.uniform(-3.0, 12.0))
    stepper = ("explicit", "semi-implicit")[seed % 2]
    sim = solver.Simulation(_plates_scene(gap, speed, stepper=stepper, dt_control="displacement"))
    t_end = (10.25 - gap / 2) / speed + 1.0
    err, n, bad = _run_counting(sim, t_end, 4000)
    assert bad == 0
    assert err is not None or sim.time >= t_end - 1e-9, f"{n} steps reached only t = {sim.time}"
    if gap < 2 * 0.5 * 0.5:                                      # below the barriers' range: impossible
        assert err is not None


@pytest.mark.parametrize("stepper", ["explicit", "semi-implicit"])
def test_an_impossible_squeeze_is_a_named_failure(stepper):
    """Plates driven through each other: the run stops with a WallSqueezeError naming the step, the
    time, the wall, the gaps and what happened, at a valid state (0 crossings, finite)."""
    sim = solver.Simulation(_plates_scene(-2.0, 3.0, stepper=stepper))
    err, n, bad = _run_counting(sim, 10.0, 4000)
    assert isinstance(err, solver.WallSqueezeError) and isinstance(err, solver.SolverError)
    assert bad == 0 and np.isfinite(np.asarray(sim.vertices)).all()
    assert err.reason == "wall_squeeze" and err.step == sim.step_count and err.time == sim.time
    assert err.wall in (0, 1) and err.gap > 0
    gap = opposed_plane_gap(sim.walls)
    assert err.wall_gap == gap and gap > 0                       # stopped before the plates met
    text = str(err)
    for part in ("impossible squeeze", f"wall {err.wall}", "step", "t =", "opposed plates"):
        assert part in text
    assert err.as_dict()["reason"] == "wall_squeeze"


def test_a_ball_driven_through_the_cell_never_pierces_it():
    """A small ball obstacle pushed through the cell: faces are checked against it too, and the run stops
    with a WallSqueezeError when a face would have to let it through (the energy acts on vertices)."""
    ball = Sphere((0.0, 0.0, -12.0), 1.5)
    scene = solver.Scene(level=1, kappa=0.1, walls=(ball,), wall_range=0.5, dt_control="displacement",
                         wall_motion=(WallMotion.linear(0, (0, 0, 4.0), 0.0, 6.0),))
    sim = solver.Simulation(scene)
    err, n, bad = _run_counting(sim, 6.0, 4000)
    assert bad == 0 and crossings(sim.walls, np.asarray(sim.vertices), np.asarray(sim.faces)) == 0
    assert err is not None or sim.time >= 6.0 - 1e-9


def test_the_contact_friction_of_a_moving_wall_drags_the_cell():
    """The contact friction is relative to the wall: a vertex in contact with a plate sliding at V gets
    v − v_still = ξ_w s V / (ξ + ξ_w s) exactly (friction only; the same forces otherwise), and the
    run carries the contact region along the plate without crossing it."""
    from solver.walls.law import WELL_POSITION, evaluate
    z = -10.0 - WELL_POSITION * 0.5
    V = 0.5

    def sim_for(v):
        scene = solver.Scene(level=2, kappa=0.1, xi=0.05, wall_range=0.5, wall_adhesion=0.3, wall_friction=5.0,
                             dt_control="displacement", walls=(Plane((0, 0, z), (0, 0, 1)),),
                             wall_motion=(WallMotion.linear(0, (v, 0, 0), 0.0, 100.0),))
        return solver.Simulation(scene)

    still, moving = sim_for(0.0), sim_for(V)
    X = np.asarray(moving.vertices)
    d = X[:, 2] - z
    s = evaluate(d, 0.5, 0.3)[3]
    expected = 5.0 * s * V / (0.05 + 5.0 * s)
    dv = moving.velocities - still.velocities
    assert (s > 0).sum() >= 1
    assert np.allclose(dv[:, 0], expected, rtol=1e-12, atol=1e-15)
    assert np.allclose(dv[:, 1:], 0.0, atol=1e-15)
    bottom = int(np.argmin(X[:, 2]))
    moving.run(t_end=2.0)
    assert moving.wall_crossings() == 0
    assert 0.5 * V * moving.time < np.asarray(moving.vertices)[bottom, 0] < V * moving.time


# -- checkpoints ------------------------------------------------------------------------------------
@pytest.mark.parametrize("kw", [dict(), dict(stepper="semi-implicit"), dict(wall_friction=0.5, eta_s=1.0, zeta_s=1.0),
                                dict(dt_control="fixed", dt=0.02)],
                         ids=["explicit", "semi-implicit", "viscous+friction", "fixed-dt"])
def test_a_resumed_run_with_moving_walls_is_bitwise_the_same(tmp_path, kw):
    scene = _plates_scene(12.0, 1.0, **kw)
    a = solver.Simulation(scene)
    a.step(30)
    a.save_checkpoint(tmp_path / "c.npz")
    a.step(40)
    b = solver.Simulation.from_checkpoint(tmp_path / "c.npz")
    assert b.walls == scene.walls_at(b.time)
    b.step(40)
    assert b.time == a.time and b.step_count == a.step_count
    assert np.array_equal(np.asarray(a.vertices), np.asarray(b.vertices))
    assert a.walls == b.walls and a.wall_crossings() == 0


# -- composition ------------------------------------------------------------------------------------
@pytest.mark.parametrize("kw", [
    dict(stepper="semi-implicit"),
    dict(stepper="semi-implicit", dt_control="fixed"),
    dict(eta_s=1.0, zeta_s=1.0, wall_friction=0.5),
    dict(regulator=True, regulator_gain=0.2, regulator_turnover=0.02, mesh_motion="ale"),
    dict(dt_control="error"),
], ids=["semi-implicit", "semi-implicit-fixed", "viscous", "regulator-ale", "error-control"])
def test_moving_plates_compose(kw):
    """Plates pressed in at 1 l/τ to a gap 15 (level 1) with each stepper and model: no crossing, the plates' gap
    reached, the squeeze guard never fired, the semi-implicit step follows the plates."""
    sim = solver.Simulation(_plates_scene(15.0, 1.0, level=1, **kw))
    err, n, bad = _run_counting(sim, 4.0, 3000)
    assert err is None and bad == 0 and sim.time >= 4.0 - 1e-9
    assert opposed_plane_gap(sim.walls) == pytest.approx(15.0)
    d = sim._wall_term().distances(np.asarray(sim.vertices))
    assert d.min() > SQUEEZE_FRACTION * sim.scene.wall_range
    assert np.asarray(sim.vertices)[:, 2].max() < 7.5


def test_the_semi_implicit_step_follows_a_moving_wall():
    """Contact stiffness in the stabilizer: without the moving wall's source the implicit normal velocity
    of a pressed vertex is damped to ≈ 0 and the plate closes in on it; with it, the pole keeps its gap."""
    sim = solver.Simulation(_plates_scene(15.0, 1.0, level=2, stepper="semi-implicit"))
    sim.step(20)
    d = sim._wall_term().distances(np.asarray(sim.vertices)).min()
    assert d > 0.1 * sim.scene.wall_range


def test_adaptive_dt_counts_the_walls_speed():
    """dt ≤ dt_displacement · l̄ / max(|w|, |V_wall|): a fast wall shortens the step even far from the cell."""
    far = (Plane((0, 0, -14.0), (0, 0, 1)),)
    base = solver.Scene(level=1, kappa=0.1, walls=far, wall_range=0.5, dt_control="displacement")
    still = solver.Simulation(base)
    fast = solver.Simulation(base.replace(wall_motion=(WallMotion.linear(0, (0, 0, 50.0), 0, 0.01),)))
    still.step(1)
    fast.step(1)
    ell = fast._length_scale
    assert fast.dt_history[0, 1] <= base.dt_displacement * ell / 50.0 * (1 + 1e-12)
    assert still.dt_history[0, 1] > fast.dt_history[0, 1]


def test_render_draws_the_walls():
    from cellenv.envs.render import render_cell
    sim = solver.Simulation(_plates_scene(14.0, 0.5, level=2))
    X, F, g = np.asarray(sim.vertices), np.asarray(sim.faces), sim.tension_values
    bare = render_cell(X, F, g, size=(96, 96))
    walled = render_cell(X, F, g, size=(96, 96), walls=sim.walls)
    assert bare.shape == walled.shape == (96, 96, 3)
    changed = np.any(bare != walled, axis=2)
    assert changed[:8].any() and changed[-8:].any()              # both plates, clipped to the frame
    tint = walled[changed].astype(float).mean(axis=0)
    assert tint[2] > tint[0]                                     # the slate tint (more blue than red)
    assert not changed.all()                                     # clipped: not the whole frame


@pytest.mark.slow
def test_the_moved_in_plates_relax_to_the_cmc_squeeze():
    """The ``plates`` preset (plates moved in over time to h = 14, then held): the relaxed plate force,
    equator radius and pressure match the constant-mean-curvature squeeze at the final gap (the
    ``plates-moving`` validation rows, tolerances 5 %, 1 %, 1 %), crossings counted every step: 0."""
    from solver.validation.confinement import case_plates_moving
    res = case_plates_moving()
    assert res.rows and all(r["passed"] for r in res.rows), res.rows
