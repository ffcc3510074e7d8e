"""Dynamic remeshing: half-edge structure, local operations, gap correction, simulation hook."""
import numpy as np
import pytest

import solver
from solver import Scene, Simulation, preset
from solver.mesh.halfedge import HalfEdgeMesh
from solver.mesh.checks import check_combinatorics, check_geometry
from solver.remesh.remesher import (RemeshParams, Remesher, RemeshTrigger, StepSizeTracker, nonrigid_max_speed,
                           remesh_to_target)
from solver.remesh.ops import collapse_edge, flip_edge, split_edge
from solver.mesh.topology import build_topology

GAPS = ("volume", "area", "total_mean_curvature", "energy")


def _edge_sets(t):
    return set(map(tuple, np.c_[t.edges, t.edge_opposite].tolist()))


def _valid(X, F):
    check_combinatorics(F, X.shape[0])
    check_geometry(np.asarray(X), F)


def _sheared(X, amount, seed=0):
    """A smooth tangential deformation of a sphere-like mesh (moves vertices along the surface)."""
    r = X / np.linalg.norm(X, axis=1, keepdims=True)
    u = amount * np.sin(0.3 * X[:, [1, 2, 0]] + seed)
    u -= (u * r).sum(axis=1, keepdims=True) * r
    return X + u


@pytest.fixture(scope="module")
def sphere_l1():
    """An icosphere remeshed to l_d = 1 at R = 10 (about 1370 vertices)."""
    m = solver.icosphere(3, 10.0)
    X, F, topo, _ = remesh_to_target(m.vertices, m.faces, 1.0, kappa=1.0)
    return X, F, topo


# -- half-edge structure ------------------------------------------------------------------------

def test_halfedge_round_trip_matches_build_topology():
    m = solver.icosphere(3, 10.0)
    he = HalfEdgeMesh(m.vertices, m.faces)
    assert he.invariant_violation() is None
    he.dirty = True
    vmap = he.compact()
    assert (vmap == np.arange(m.n_vertices)).all()
    faces, topo = he.dense_arrays()
    ref = build_topology(m.faces, m.n_vertices)
    assert (faces == m.faces).all()
    assert _edge_sets(topo) == _edge_sets(ref)
    assert (topo.neighbor_ptr == ref.neighbor_ptr).all() and (topo.neighbor_idx == ref.neighbor_idx).all()
    f, c = topo.edge_faces, topo.edge_face_corner
    assert (faces[f[:, 0], c[:, 0]] == topo.edges[:, 0]).all()
    assert (faces[f[:, 1], c[:, 1]] == topo.edges[:, 1]).all()


def test_single_operations_keep_invariants_and_exact_chord_split():
    m = solver.icosphere(2, 1.0)
    he = HalfEdgeMesh(m.vertices, m.faces, fields=np.arange(m.n_vertices, dtype=float)[:, None])
    V0 = solver.mesh.geometry.volume(m.vertices, m.faces)
    e = 5
    a, b = he.hv[2 * e], he.hv[2 * e + 1]
    mnew = split_edge(he, e)
    assert he.invariant_violation() is None
    assert he.fields[mnew, 0] == 0.5 * (a + b)                   # intensive field: P1 midpoint value
    he.compact()
    faces, topo = he.dense_arrays()
    X = he.vertices()
    assert abs(solver.mesh.geometry.volume(X, faces) - V0) < 1e-14 * V0     # chord midpoint: no volume change
    assert flip_edge(he, 3) and he.invariant_violation() is None
    assert collapse_edge(he, 7) >= 0 and he.invariant_violation() is None
    he.compact()
    faces, _ = he.dense_arrays()
    _valid(he.vertices(), faces)


def test_flip_changes_volume_by_the_tetrahedron():
    m = solver.icosphere(2, 1.0)
    he = HalfEdgeMesh(m.vertices, m.faces)
    e = 11
    h0, h1 = 2 * e, 2 * e + 1
    a, b = he.hv[h0], he.hv[h1]
    c, d = he.hv[he.hn[he.hn[h0]]], he.hv[he.hn[he.hn[h1]]]
    X = m.vertices
    tet = np.dot(X[b] - X[a], np.cross(X[c] - X[a], X[d] - X[a])) / 6.0
    V0 = solver.mesh.geometry.volume(X, m.faces)
    assert flip_edge(he, e)
    he.compact()
    faces, _ = he.dense_arrays()
    assert abs(abs(solver.mesh.geometry.volume(X, faces) - V0) - abs(tet)) < 1e-12


# -- passes ----------------------------------------------------------------------------------------

def test_prepared_mesh_is_within_the_band(sphere_l1):
    X, F, topo = sphere_l1
    _valid(X, F)
    e = X[topo.edges[:, 1]] - X[topo.edges[:, 0]]
    lengths = np.linalg.norm(e, axis=1)
    assert 0.6 <= lengths.min() and lengths.max() <= 4 / 3 + 1e-9
    from solver.remesh.remesher import mesh_quality
    assert mesh_quality(X, F, topo)["min_angle_deg"] > 30.0


def test_passes_on_a_deformed_mesh_keep_invariants_and_restore_quality(sphere_l1):
    X, F, topo = sphere_l1
    params = RemeshParams(l_d=1.0, lam_relax=0.1, lam_acc=0.1, check=True)
    rm = Remesher(params, kappa=1.0)
    x = _sheared(X, 0.5)
    q0 = None
    for it in range(8):
        res = rm.run(x, F, topo)
        x, F, topo = res.vertices, res.faces, res.topology
        _valid(x, F)
        q0 = q0 or res.report
        x = _sheared(x, 0.1, seed=it) if it < 4 else x
    q = res.report.quality
    assert q["min_angle_deg"] > 25.0
    assert 0.5 < q["edge_length_min"] and q["edge_length_max"] < 2.0
    assert 3 <= q["valence_min"] and q["valence_max"] <= 9


def test_correction_removes_gaps_and_off_mode_shows_them(sphere_l1):
    X, F, topo = sphere_l1
    out = {}
    for corr in ("full", "project", "off"):
        rm = Remesher(RemeshParams(l_d=1.0, lam_relax=0.01, lam_acc=0.01, correction=corr), kappa=1.0,
                      pi0=0.2, v_ref=4000.0)
        x, f, t = X, F, topo
        gaps = []
        for it in range(6):
            x = _sheared(x, 0.2, seed=it)
            res = rm.run(x, f, t, gamma_fn=lambda X_, F_, fl, c: (np.ones(X_.shape[0]), None))
            x, f, t = res.vertices, res.faces, res.topology
            gaps.append([abs(res.report.gaps[k]) for k in GAPS])
        out[corr] = np.mean(gaps, axis=0)
    assert (out["full"] < 1e-6).all()
    assert (out["full"] <= 0.5 * out["off"]).all()
    # the exact collapse volume alone already removes most of the volume gap
    assert out["project"][0] <= 0.5 * out["off"][0]


def test_projected_relaxation_gaps_are_second_order(sphere_l1):
    X, F, topo = sphere_l1
    x = _sheared(X, 0.05)
    rel = {}
    for corr in ("project", "off"):
        g = []
        for lam in (0.04, 0.004):
            rm = Remesher(RemeshParams(l_d=1.0, lam_relax=lam, lam_acc=0.0, correction=corr,
                                       split_ratio=10.0, collapse_ratio=0.01, min_angle_deg=0.0, flip_sweeps=0))
            res = rm.run(x, F, topo)
            assert not res.report.topology_changed
            g.append(abs(res.report.gaps["area"]))
        rel[corr] = g[0] / g[1]
    assert rel["off"] < 20            # first order: ratio ~10 for a 10x smaller λ
    assert rel["project"] > 40        # second order: ratio ~100


def test_passes_are_deterministic(sphere_l1):
    X, F, topo = sphere_l1
    x = _sheared(X, 0.4)
    outs = []
    for _ in range(2):
        rm = Remesher(RemeshParams(l_d=1.0))
        res = rm.run(x, F, topo)
        res = rm.run(_sheared(res.vertices, 0.1), res.faces, res.topology)
        outs.append(res)
    assert (outs[0].faces == outs[1].faces).all()
    assert np.array_equal(outs[0].vertices, outs[1].vertices)


def test_fields_and_labels_follow_the_rules(sphere_l1):
    X, F, topo = sphere_l1
    x = _sheared(X, 0.6)
    f0 = (x[:, 2] / 10.0)[:, None]                     # an intensive field in [-1, 1]
    labels = (x[:, 0] > 0).astype(np.int64) + 1        # two material labels
    rm = Remesher(RemeshParams(l_d=1.0, lam_relax=0.2, lam_acc=0.1))
    res = rm.run(x, F, topo, fields=f0, labels=labels)
    assert res.report.counts["collapse"] > 0 and res.report.counts["split"] > 0
    assert f0.min() - 1e-12 <= res.fields.min() and res.fields.max() <= f0.max() + 1e-12
    # interpolated, so still close to the smooth function it samples
    assert np.abs(res.fields[:, 0] - res.vertices[:, 2] / 10.0).max() < 0.02
    kept = res.vertex_map >= 0
    assert (res.labels[res.vertex_map[kept]] == labels[kept]).all()     # survivors keep their labels
    assert set(np.unique(res.labels)) <= {1, 2}


def test_trigger_ignores_rigid_motion():
    m = solver.icosphere(3, 10.0)
    X = m.vertices
    A = solver.mesh.geometry.vertex_areas(X, m.faces)
    omega, U = np.array([0.01, -0.03, 0.02]), np.array([0.5, 0.1, -0.2])
    W = U + np.cross(omega, X)
    assert nonrigid_max_speed(X, W, A) < 1e-12
    W2 = W + 0.01 * np.sin(X)
    assert nonrigid_max_speed(X, W2, A) > 1e-3
    tr = RemeshTrigger(0, 0.1, 1.0)
    assert not any(tr.advance(X, W, A, 1.0) for _ in range(100))
    tr = RemeshTrigger(7, 0.1, 1.0)
    assert [tr.advance(X, W, A, 1.0) for _ in range(7)] == [False] * 6 + [True]


def test_step_size_tracker_follows_the_full_estimate():
    scene = preset("shear", level=3, shear_rate=0.05, remesh=True)
    sim = Simulation(scene)
    tr = StepSizeTracker(scene.xi, scene.gamma0, scene.kappa)
    tr.calibrate(sim.dt_stability, sim._stiffness())
    m = solver.icosphere(3, 10.0)
    rng = np.random.default_rng(2)
    x = m.vertices + 0.25 * rng.standard_normal(m.vertices.shape) * np.array([1, 1, 1])
    sim2 = Simulation(preset("shear", level=3), mesh=(x, m.faces))
    est = tr.estimate(sim2._stiffness())
    assert 0.6 < est / sim2.dt_stability < 1.25


# -- simulation hook ------------------------------------------------------------------------------

def test_remeshing_off_costs_nothing():
    sim = Simulation(preset("shear", level=2))
    assert sim._remesher is None and sim._remesh_trigger is None
    sim.step(5)
    assert sim.remesh_history == []


def test_scene_remesh_fields_are_validated():
    for field, value in [("l_d", -1.0), ("l_d", 50.0), ("remesh_lambda", 0.0), ("remesh_lambda", 2.0),
                         ("remesh_every", -1), ("remesh_every", 1.5), ("remesh_displacement", 0.0),
                         ("remesh_min_angle", 50.0), ("remesh", 1), ("remesh_lambda_acc", 3.0)]:
        with pytest.raises(ValueError, match=f"Scene.{field}"):
            Scene(**{field: value})
    with pytest.raises(ValueError, match="Scene.remesh"):
        preset("poiseuille", remesh=True)
    assert "remesh" in preset("shear", remesh=True).terms
    assert Scene(remesh=True).with_overrides(["l_d=1.5", "remesh_every=10"]).remesh_every == 10


def test_simulation_after_remesh_matches_a_fresh_one():
    """Rebuilt force model, buffers, viscous operator and CG solver give the same velocity as a
    simulation built from scratch on the remeshed mesh."""
    scene = preset("shear", level=3, shear_rate=0.02, eta_s=1.0, zeta_s=1.0, remesh=True, remesh_every=20)
    m = solver.icosphere(3, 10.0)
    x = _sheared(m.vertices, 0.6)
    sim = Simulation(scene, mesh=(x, m.faces))
    sim.step(3)
    rep = sim.remesh()
    assert rep.topology_changed
    assert sim.topology.n_vertices == sim._x.shape[0] == sim._A.shape[0] == sim._forces.shape[0]
    assert sim.force_model.topology is sim.topology and sim._viscous.topology is sim.topology
    v = sim.velocities
    fresh = Simulation(scene.replace(remesh=False), mesh=(np.array(sim.vertices), sim.faces),
                       check_stability=False)
    fresh.pi0, fresh.v_ref = sim.pi0, sim.v_ref
    fresh.force_model = solver.physics.terms.ForceModel(fresh.topology, kappa=scene.kappa, pi0=sim.pi0,
                                                v_ref=sim.v_ref, tension_on=True)
    fresh._v = None
    assert np.allclose(v, fresh.velocities, rtol=0, atol=1e-8 * np.abs(v).max())
    assert abs(rep.gaps["volume"]) < 1e-9 and all(abs(rep.gaps[k]) < 1e-4 for k in GAPS)   # l_d = 1.5 here
    sim.step(40)                                        # keeps running, remeshing by the trigger
    assert len(sim.remesh_history) >= 2
    _valid(sim.vertices, sim.faces)


def test_passive_run_with_remeshing_raises_no_energy_error():
    m = solver.icosphere(3, 10.0)
    rng = np.random.default_rng(4)
    x = m.vertices * (1 + 0.02 * rng.standard_normal((m.n_vertices, 1)))
    sim = Simulation(Scene(level=3, remesh=True, remesh_every=10, remesh_lambda=0.1), mesh=(x, m.faces))
    assert sim.monitor.passive
    sim.step(200)
    assert len(sim.remesh_history) == 20


def test_ale_and_vertex_tension_with_remeshing():
    m = solver.icosphere(3, 10.0)
    x = _sheared(m.vertices, 0.7)
    gam = 1.0 + 0.2 * x[:, 2] / 10.0
    sim = Simulation(preset("migration", level=3, remesh=True, remesh_every=15),
                     mesh=(x, m.faces), tension=solver.VertexTension(gam))
    sim.step(60)
    assert sim.tension.values.shape == (sim.mesh.n_vertices,)
    assert 1.0 - 0.2 - 1e-9 <= sim.tension.values.min() and sim.tension.values.max() <= 1.2 + 1e-9
    _valid(sim.vertices, sim.faces)


def test_lagrangian_migration_stays_healthy_with_remeshing(sphere_l1):
    X, F, _ = sphere_l1
    scene = preset("migration", mesh_motion="lagrangian", remesh=True, l_d=1.0, remesh_lambda=0.1)
    sim = Simulation(scene, mesh=(X, F))
    sim.run(t_end=10.0)
    d = sim.diagnostics()
    assert len(sim.remesh_history) > 10
    assert d["min_angle_deg"] > 20.0
    assert 0.5 < d["edge_length_min"] and d["edge_length_max"] < 2.0
    assert abs(sum(r.gaps["volume"] for r in sim.remesh_history if r.gaps)) < 1e-5
    assert max(r.centroid_shift for r in sim.remesh_history if r.gaps) < 1e-4


@pytest.mark.parametrize("shear_rate", [0.01, 0.05])
def test_vertex_count_is_stable_over_1e4_steps_of_shear(shear_rate):
    """A sphere remeshed at fixed l_d (the initial mean edge) keeps its vertex density (vertices per
    area: what a target edge length fixes) within ±10 % over 10⁴ steps (~300 τ) of Lagrangian motion
    in shear (a few seconds: no slow marker).  At q = 0.05 the cell stretches (area +4 %) and the count
    follows it (measured: density 0.96–1.06, count 0.98–1.11)."""
    sim = Simulation(preset("shear", level=3, shear_rate=shear_rate, remesh=True))
    rows = []
    sim.run(steps=10_000, observer=lambda s: rows.append((s.mesh.n_vertices, s.area)), every=100)
    assert sim.step_count == 10_000 and len(sim.remesh_history) > 40
    density = np.array([n / a for n, a in rows]) / (rows[0][0] / rows[0][1])
    assert 0.9 <= density.min() and density.max() <= 1.1
    _valid(sim.vertices, sim.faces)


def test_manual_remesh_of_a_scene_without_remeshing():
    m = solver.icosphere(3, 10.0)
    sim = Simulation(preset("shear", level=3), mesh=(_sheared(m.vertices, 0.6), m.faces))
    rep = sim.remesh()
    assert rep.n_operations > 0 and sim._remesh_trigger is None
    sim.step(20)
    assert len(sim.remesh_history) == 1
    assert sim.last_remesh.gaps and abs(sim.last_remesh.gaps["volume"]) < 1e-9


def test_remesh_validation_cases_run_small(tmp_path):
    """The slow cases' machinery on a small grid (the full cases: ``cellenv validate remesh-gaps``
    and ``migration-long``, one to two minutes each)."""
    from cellenv.validation_plots import write_plots
    from solver.validation.cases import case_migration_long, case_remesh_gaps
    from solver.validation.registry import CASES, SLOW_CASES
    assert {"remesh-gaps", "migration-long"} <= set(SLOW_CASES) and not set(SLOW_CASES) & set(CASES)
    gaps = case_remesh_gaps(overrides=["l_d=2", "remesh_lambda=0.01"], passes=4)
    assert {r["quantity"] for r in gaps.rows} >= {"mean |gap U| lambda=0.01 corr=on", "gap ratio on/off V lambda=0.01"}
    ratios = [r["simulated"] for r in gaps.rows if r["quantity"].startswith("gap ratio")]
    assert len(ratios) == 4 and max(ratios) < 0.5
    mig = case_migration_long(diameters=0.1)
    rows = {r["quantity"]: r for r in mig.rows}
    assert rows["invariant violations"]["simulated"] == 0 and rows["min angle over run [deg]"]["passed"]
    assert rows["|volume drift from remeshing| (sum of pass gaps)"]["simulated"] < 1e-6
    paths = write_plots([gaps, mig], tmp_path)
    assert sorted(p.rsplit("/", 1)[1] for p in paths) == ["migration-long.png", "remesh-gaps.png"]
