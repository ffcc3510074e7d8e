"""``cellenv bench``: the numpy reference step reproduces the solver; smoke runs of both commands.

No timing is asserted: only that the reference is the same physics (so the speed ratio compares
like with like), that the outputs have their keys and finite values, and that the Pareto front
is exactly the non-dominated set.
"""
import json
import math
import warnings

import numpy as np
import pytest

import solver
from cellenv import cli
from cellenv.bench.step import VARIANTS, available_steppers, bench_step
from cellenv.bench.tradeoff import CASES, THRESHOLDS, bench_tradeoff, pareto_front, presets_from, seeded_sphere
from cellenv.bench.reference_step import ReferenceStep, edge_tables

SEMI = "semi-implicit" in available_steppers()


def _pair(scene, stepper="explicit", multiple=8.0, ref_rtol=None):
    sim = solver.Simulation(scene)
    if stepper != "explicit":
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sim = solver.Simulation(scene.replace(stepper=stepper, dt=multiple * sim.dt_stability),
                                    check_stability=False)
    return sim, ReferenceStep.from_simulation(sim, rtol=ref_rtol)


def _lockstep(sim, ref, steps):
    """Largest relative velocity and step-velocity differences, and position difference, over ``steps``."""
    dv = dw = dx = 0.0
    for _ in range(steps):
        v_sim, v_ref = sim.velocities, ref.velocity()
        dv = max(dv, np.abs(v_sim - v_ref).max() / np.abs(v_sim).max())
        x_sim, x_ref = np.asarray(sim.vertices).copy(), ref.x.copy()
        sim.step(1)
        ref.step(1)
        w_sim = (np.asarray(sim.vertices) - x_sim) / sim.dt
        w_ref = (ref.x - x_ref) / ref.dt
        dw = max(dw, np.abs(w_sim - w_ref).max() / np.abs(w_sim).max())
        dx = max(dx, np.abs(np.asarray(sim.vertices) - ref.x).max() / sim.scene.radius)
    return dv, dw, dx


def test_edge_tables_match_solver_topology():
    m = solver.icosphere(2, 1.0)
    E, O = edge_tables(m.faces, m.n_vertices)
    t = m.topology
    mine = {(int(a), int(b)): (int(k), int(l)) for (a, b), (k, l) in zip(E, O)}
    theirs = {(int(a), int(b)): (int(k), int(l)) for (a, b), (k, l) in zip(t.edges, t.edge_opposite)}
    assert mine == theirs


def test_reference_forces_are_minus_the_energy_gradient():
    """Independent of the solver: F = −∂U/∂x (Γ frozen) by central differences on a rough shape."""
    sc = solver.preset("migration", level=2)
    sim = solver.Simulation(sc)
    rng = np.random.default_rng(3)
    x = np.asarray(sim.vertices) + 0.05 * rng.standard_normal((sim.mesh.n_vertices, 3))
    ref = ReferenceStep(sc, x, sim.faces, dt=sim.dt, pi0=sim.pi0, v_ref=sim.v_ref)
    g = ref.geometry(x)
    gamma = ref.tension(x, g["centroid"])
    f = ref.forces(x, g)
    d = rng.standard_normal(x.shape)
    eps = 1e-5
    fd = (ref.energy(x + eps * d, gamma) - ref.energy(x - eps * d, gamma)) / (2 * eps)
    assert abs(fd + np.sum(f * d)) <= 1e-7 * abs(fd)


@pytest.mark.parametrize("name", ["friction", "shear"])
def test_reference_step_matches_solver_friction(name):
    preset, over = VARIANTS[name]
    sim, ref = _pair(solver.preset(preset, level=3, **over))
    dv, dw, dx = _lockstep(sim, ref, 6)
    assert dv < 1e-10 and dw < 1e-10 and dx < 1e-12


def test_reference_step_matches_solver_viscous():
    # the reference solves to 1e-13, so the gap is the solver's own CG tolerance (solve_rtol 1e-10)
    sim, ref = _pair(solver.preset("migration", level=3, eta_s=1.0, zeta_s=1.0), ref_rtol=1e-13)
    dv, dw, dx = _lockstep(sim, ref, 6)
    assert dv < 1e-8 and dw < 1e-8 and dx < 1e-10


@pytest.mark.skipif(not SEMI, reason="solver has no semi-implicit stepper")
@pytest.mark.parametrize("name", ["friction", "viscous"])
def test_reference_step_matches_solver_semi_implicit(name):
    preset, over = VARIANTS[name]
    # reference CG to 1e-12; the solver stops its stabilizer CG at a relative residual of 1e-8, which
    # bounds the step velocities' agreement (measured 7e-9); the explicit velocities then differ by the
    # stiff forces' response to the resulting 1e-10·R position gap (measured 3e-8)
    sim, ref = _pair(solver.preset(preset, level=3, **over), "semi-implicit", ref_rtol=1e-12)
    dv, dw, dx = _lockstep(sim, ref, 6)
    assert dw < 1e-7 and dx < 1e-9 and dv < 1e-6
    assert ref.last_semi_iterations > 0


def test_reference_rejects_unsupported_scenes():
    with pytest.raises(ValueError, match="geometry"):
        ReferenceStep(solver.preset("poiseuille"), np.zeros((3, 3)), np.zeros((1, 3), int), dt=0.1, pi0=0, v_ref=1)
    sc = solver.preset("migration", level=1)
    m = solver.icosphere(1, 10.0)
    with pytest.raises(ValueError, match="dt"):
        ReferenceStep(sc, m.vertices, m.faces, dt=-1.0, pi0=0.1, v_ref=1.0)


def test_bench_step_smoke():
    steppers = available_steppers()
    out = bench_step(levels=(2, 3), repeats=3, scenes=("friction", "viscous"), verbose=False)
    assert set(out["results"]) == {"friction", "viscous"}
    for name, rows in out["results"].items():
        assert len(rows) == 2 * len(steppers)
        for r in rows:
            for key in ("stepper", "level", "n_vertices", "median_ms", "min_ms", "p90_ms", "vertex_steps_per_s",
                        "reference_median_ms", "ratio", "solve_iterations", "max_position_difference"):
                assert key in r, key
            assert math.isfinite(r["ratio"]) and r["ratio"] > 0
            assert r["n_vertices"] == 10 * 4 ** r["level"] + 2
            # the timed trajectories are the same physics
            assert r["max_position_difference"] < 1e-8 * 10.0
            if r["level"] == 3:
                assert math.isfinite(r["growth_from_previous"]) and r["growth_from_previous"] > 0
                assert r["reference_growth_from_previous"] > 0
        if name == "viscous":
            assert all(r["solve_iterations"] > 0 and r["reference_cg_iterations"] > 0 for r in rows)


def test_bench_step_cli_json(capsys):
    assert cli.main(["bench", "step", "--levels", "2", "--repeats", "2", "--scenes", "shear", "--steppers",
                     "explicit", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    (row,) = data["results"]["shear"]
    assert row["stepper"] == "explicit" and row["ratio"] > 0


def test_bench_step_bad_input():
    with pytest.raises(ValueError, match="bench variant 'nope'.*friction"):
        bench_step(levels=(2,), scenes=("nope",), verbose=False)
    with pytest.raises(ValueError, match="level 9"):
        bench_step(levels=(9,), verbose=False)
    with pytest.raises(ValueError, match="stepper 'rk4'"):
        bench_step(levels=(2,), steppers=("rk4",), verbose=False)
    assert cli.main(["bench", "step", "--levels", "2", "--repeats", "0"]) == 2


def test_pareto_front_synthetic():
    pts = [dict(max_abs_error=e, wall_per_tau=w) for e, w in
           [(0.1, 1.0), (0.04, 2.0), (0.2, 0.5), (0.04, 3.0), (0.3, 0.6), (0.01, 10.0), (0.1, 1.0)]]
    front = pareto_front(pts)
    # (0.04, 3.0) is dominated by (0.04, 2.0); (0.3, 0.6) by (0.2, 0.5); the two (0.1, 1.0) tie: both kept
    assert sorted(front) == [0, 1, 2, 5, 6]
    pres = presets_from(pts)
    # cheapest strictly under 5 %: (0.04, 2.0); nothing strictly under 1 % or 0.2 %
    assert pres["fast"]["wall_per_tau"] == 2.0 and pres["balanced"] is None and pres["accurate"] is None
    assert pareto_front([]) == []


def _dominates(q, p):
    return (q["max_abs_error"] <= p["max_abs_error"] and q["wall_per_tau"] <= p["wall_per_tau"]
            and (q["max_abs_error"] < p["max_abs_error"] or q["wall_per_tau"] < p["wall_per_tau"]))


def test_bench_tradeoff_quick_cli(capsys):
    assert cli.main(["bench", "tradeoff", "--quick", "--seeds", "2", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert set(data["cases"]) == set(CASES)
    for case, c in data["cases"].items():
        pts = c["points"]
        assert pts and c["front"]
        front = set(c["front"])
        for i, p in enumerate(pts):
            assert len(p["errors"]) == 2
            assert math.isfinite(p["max_abs_error"]) and p["max_abs_error"] >= abs(p["mean_error"])
            assert p["wall_per_tau"] > 0 and math.isclose(p["tau_per_s"], 1.0 / p["wall_per_tau"])
            dominated = any(_dominates(q, p) for j, q in enumerate(pts) if j != i)
            assert dominated == (i not in front), (case, p)
        for name, thr in THRESHOLDS:
            pr = c["presets"][name]
            if pr is not None:
                assert pr["max_abs_error"] < thr
                assert all(q["wall_per_tau"] >= pr["wall_per_tau"] for q in pts if q["max_abs_error"] < thr)
    # the coarse explicit migration error is the discretisation's (about -3 % at N = 162), not noise
    coarse = [p for p in data["cases"]["migration"]["points"] if p["n_vertices"] == 162]
    assert coarse and all(-0.05 < p["mean_error"] < -0.01 for p in coarse)
    assert "target" in data and isinstance(data["target"]["met"], bool)


def test_bench_tradeoff_bad_input():
    with pytest.raises(ValueError, match="seeds = 0"):
        bench_tradeoff(quick=True, seeds=0, verbose=False)
    with pytest.raises(ValueError, match="case 'speed'"):
        bench_tradeoff(quick=True, cases=("speed",), verbose=False)
    with pytest.raises(ValueError, match="level 9"):
        bench_tradeoff(quick=True, levels=(9,), verbose=False)


def test_seeded_sphere_is_a_jittered_rotation():
    x0 = solver.icosphere(2, 10.0).vertices
    x, f = seeded_sphere(2, 10.0, seed=1)
    assert np.allclose(np.linalg.norm(x, axis=1), 10.0)
    assert not np.allclose(x, x0)
    x2, _ = seeded_sphere(2, 10.0, seed=1)
    assert np.array_equal(x, x2)
    solver.Mesh.from_arrays(x, f)           # still a valid closed, outward-oriented surface


def test_bench_step_viscous_rows_name_their_ordering_and_the_large_level_path(monkeypatch):
    import cellenv.bench.step as bs
    out = bench_step(levels=(2,), repeats=3, scenes=("viscous", "viscous-ssor", "viscous-natural"), steppers=("explicit",),
                     verbose=False)
    assert out["results"]["viscous-natural"][0]["viscous_ordering"] == "natural"
    assert out["results"]["viscous-natural"][0]["viscous_preconditioner"] == "ssor"
    assert out["results"]["viscous-ssor"][0]["viscous_preconditioner"] == "ssor"
    assert out["results"]["viscous"][0]["viscous_preconditioner"] in ("ssor", "mg")      # the solver's "auto"
    assert out["results"]["viscous"][0]["viscous_ordering"] in ("natural", "rcm")        # the solver's "auto"
    # from LARGE_LEVEL on the viscous dt comes from the friction-only estimate, which is the smaller limit
    monkeypatch.setattr(bs, "LARGE_LEVEL", 2)
    sim, ref = bs.make_pair("viscous", 2)
    friction = solver.Simulation(bs.bench_scene("friction", 2))
    assert sim.dt_stability == pytest.approx(friction.dt_stability, rel=1e-12)
    assert sim.dt == pytest.approx(sim.scene.dt_safety * friction.dt_stability, rel=1e-12)
    assert solver.Simulation(bs.bench_scene("viscous", 2)).dt_stability >= 0.999 * friction.dt_stability
    sim.step(5)
    ref.step(5)
    assert np.abs(np.asarray(sim.vertices) - ref.x).max() < 1e-8 * 10.0
