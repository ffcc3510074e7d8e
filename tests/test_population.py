"""solver.Population: k cells stepped with one dt and coupled by the contact term — no vertex ever
enters another cell, Newton's third law, exact gradients of each cell's contact energy, bad input."""
import dataclasses
import warnings

import numpy as np
import pytest

import solver
from solver.physics.cell_contact import GAP_FRACTION


def _scene(**kw):
    base = dict(level=2, radius=1.0, kappa=0.01, gamma1=0.0, mesh_motion="ale")
    base.update(kw)
    return solver.Scene(**base)


def test_contact_forces_obey_newtons_third_law():
    pop = solver.Population(_scene(), [[0, 0, 0], [2.05, 0, 0], [1.025, 1.776, 0.02]], cell_adhesion=0.4,
                            cell_range=0.15)
    pop.step(30)
    F = pop.contact_forces()
    assert np.abs(F).max() > 0
    scale = np.abs(F).max()
    assert np.abs(F + F.transpose(1, 0, 2)).max() <= 1e-13 * scale
    # the per-vertex contact forces of all cells sum to zero too (the area part excluded: it sums to
    # zero over each cell's own vertices)
    st = pop.field.state()
    assert np.abs(st.force.sum(axis=0)).max() <= 1e-13 * np.abs(st.force).sum()
    for a in range(3):
        o = st.offsets
        assert np.allclose(st.force[o[a]:o[a + 1]].sum(axis=0), F[a].sum(axis=0), rtol=0,
                           atol=1e-13 * np.abs(st.force).sum())


def test_each_cells_contact_force_is_the_gradient_of_its_contact_energy():
    """force_at(x) = −∂E/∂x with the other cells frozen, area part included (finite differences)."""
    pop = solver.Population(_scene(), [[0, 0, 0], [2.03, 0, 0]], cell_adhesion=0.5, cell_range=0.15)
    pop.step(20)
    sim = pop.cells[0]
    x = sim.vertices.copy()
    st = pop.field.state()
    n0 = x.shape[0]
    touched = np.flatnonzero(np.abs(st.force[:n0]).sum(axis=1) > 0)
    assert touched.size >= 3
    rng = np.random.default_rng(0)
    f = sim.force_at(x)
    for _ in range(4):
        u = np.zeros_like(x)
        u[touched] = rng.standard_normal((touched.size, 3))
        h = 1e-6
        dE = (sim.energy_at(x + h * u).total - sim.energy_at(x - h * u).total) / (2 * h)
        assert abs(-dE - np.einsum("ij,ij->", f, u)) <= 1e-6 * max(1.0, abs(dE))
    assert sim.energy_at(x)["cell_contact"] < 0          # adhesive contact


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_no_vertex_enters_another_cell_in_fuzzed_pushing_starts(seed):
    """Cells polarized towards each other (they migrate into one another) from random close starts:
    the winding-number count of vertices inside another cell stays 0 at every checked step, and the
    smallest membrane–membrane distance stays positive."""
    rng = np.random.default_rng(seed)
    k = 3
    centers = np.array([[0, 0, 0], [2.0, 0, 0], [1.0, 1.75, 0]], float) + rng.uniform(-0.015, 0.015, (k, 3))
    centers *= 1.0 + rng.uniform(0.03, 0.05)
    mid = centers.mean(axis=0)
    scenes = [_scene(gamma1=0.5, polarity=tuple((mid - c) / np.linalg.norm(mid - c))) for c in centers]
    pop = solver.Population(scenes, centers, cell_adhesion=float(rng.uniform(0, 0.5)), cell_range=0.15)
    assert (pop.interpenetrations() == 0).all()
    dmin = np.inf
    for _ in range(12):
        pop.step(25)
        assert (pop.interpenetrations() == 0).all(), pop.interpenetrations()
        assert (pop.edge_crossings() == 0).all(), pop.edge_crossings()
        d = pop.field.state().records[3]
        if d.size:
            dmin = min(dmin, float(d.min()))
    assert 0 < dmin < 0.15                               # they did touch
    # the step filter acted at least once or every step kept its gap fraction
    assert all(dt > 0 for _, dt in pop.dt_history)


def test_step_filter_keeps_every_gap():
    """Over a pushing run no vertex–triangle distance of a pair within range drops below
    (1 − GAP_FRACTION) of its value at the start of the step."""
    scenes = [_scene(gamma1=0.6, polarity=(1, 0, 0)), _scene(gamma1=0.6, polarity=(-1, 0, 0))]
    pop = solver.Population(scenes, [[0, 0, 0], [2.05, 0, 0]], cell_range=0.15)
    for _ in range(120):
        st = pop.field.state()
        rp, rb, rt, rd = st.records
        X = np.vstack([c.vertices for c in pop.cells])
        T = np.vstack([pop.cells[0].faces, pop.cells[1].faces + pop.cells[0].vertices.shape[0]])
        pop.step(1)
        if rp.size:
            X1 = np.vstack([c.vertices for c in pop.cells])
            from solver.primitives.closest import point_triangle
            _, d2, _ = point_triangle(X1[rp], X1[T[rt, 0]], X1[T[rt, 1]], X1[T[rt, 2]])
            assert (np.sqrt(d2) >= (1 - GAP_FRACTION) * rd - 1e-12).all()
    assert (pop.interpenetrations() == 0).all()


def test_shared_time_and_run():
    pop = solver.Population(_scene(), [[0, 0, 0], [2.1, 0, 0]], cell_range=0.15)
    pop.run(steps=5)
    assert pop.step_count == 5 and all(c.step_count == 5 for c in pop.cells)
    assert all(abs(c.time - pop.time) <= 1e-12 * pop.time for c in pop.cells)
    seen = []
    pop.run(t_end=pop.time + 10 * pop.dt_history[-1][1], observer=lambda p: seen.append(p.time), every=2)
    assert len(seen) >= 5 and pop.time >= seen[0]
    assert pop.contact_area(0, 1) == pop.contact_area(1, 0) >= 0 and pop.contact_area(0, 0) == 0


def test_bad_input_is_refused_with_clear_errors():
    s = _scene()
    with pytest.raises(ValueError, match="overlap"):
        solver.Population(s, [[0, 0, 0], [1.5, 0, 0]])
    with pytest.raises(ValueError, match="k = 0"):
        solver.Population(s, np.zeros((0, 3)))
    with pytest.raises(ValueError, match=r"2 scenes but 3 centers"):
        solver.Population([s, s], [[0, 0, 0], [3, 0, 0], [6, 0, 0]])
    with pytest.raises(ValueError, match=r"shape"):
        solver.Population(s, [0, 0, 0])
    with pytest.raises(ValueError, match="periodic"):
        solver.Population([s, solver.preset("poiseuille")], [[0, 0, 0], [30, 0, 0]])
    with pytest.raises(ValueError, match="stepper"):
        solver.Population(_scene(stepper="semi-implicit"), [[0, 0, 0], [3, 0, 0]])
    with pytest.raises(ValueError, match="cell_range"):
        solver.Population(s, [[0, 0, 0], [3, 0, 0]], cell_range=0)
    with pytest.raises(ValueError, match="cell_adhesion"):
        solver.Population(s, [[0, 0, 0], [3, 0, 0]], cell_adhesion=-1)


def test_an_unstable_cell_stops_the_run_naming_its_index():
    stable = _scene(dt=2e-3)
    unstable = _scene(dt=2e-3, kappa=5.0)            # bending 500× stiffer: dt far above its limit
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", solver.StabilityWarning)
        pop = solver.Population([stable, unstable, stable], [[0, 0, 0], [3, 0, 0], [6, 0, 0]], cell_range=0.15)
    with pytest.raises(solver.CellError) as info:
        pop.step(500)
    assert info.value.cell == 1 and "cell 1" in str(info.value)
    assert len(pop.cells) == 3                         # never removed


def test_shared_walls_hold_every_cell_and_the_cells_each_other():
    """Two cells polarized down into a shared plane and towards each other: no vertex crosses the
    wall, none enters the other cell."""
    from solver.walls import Plane
    wall = Plane(point=(0, 0, -1.06), normal=(0, 0, 1))
    scenes = [_scene(gamma1=0.5, polarity=(0.6, 0, -0.8), wall_range=0.15, wall_adhesion=0.2),
              _scene(gamma1=0.5, polarity=(-0.6, 0, -0.8), wall_range=0.15, wall_adhesion=0.2)]
    plain = [dataclasses.replace(s, walls=()) for s in scenes]
    pop = solver.Population(plain, [[0, 0, 0], [2.06, 0, 0]], cell_adhesion=0.3, cell_range=0.15, walls=[wall])
    for _ in range(8):
        pop.step(30)
        assert (pop.interpenetrations() == 0).all()
        assert all(c.wall_crossings() == 0 for c in pop.cells)
    assert all(c.contact_area()[0] > 0 for c in pop.cells)      # both reached the wall
    with pytest.raises(ValueError, match="both set"):
        solver.Population(dataclasses.replace(scenes[0], walls=(wall,)), [[0, 0, 0], [3, 0, 0]], walls=[wall],
                          cell_range=0.15)


def test_contact_friction_acts_on_the_relative_velocity():
    """A pair carried by a uniform flow: contact friction ξ_c does not slow cells that move together
    (it acts on the velocity relative to the other membrane), while each cell's own friction carries it."""
    def drift(xi_c):
        s = _scene(flow="uniform", flow_velocity=(0.0, 0.5, 0.0))
        pop = solver.Population(s, [[0, 0, 0], [2.04, 0, 0]], cell_adhesion=0.3, cell_range=0.15,
                                cell_friction=xi_c)
        c0 = pop.centroids.copy()
        pop.step(150)
        assert (pop.interpenetrations() == 0).all()
        return (pop.centroids - c0)[:, 1] / pop.time
    free, rubbing = drift(0.0), drift(5.0)
    assert np.allclose(free, 0.5, rtol=2e-2)
    assert np.allclose(rubbing, free, rtol=5e-4)        # friction on the absolute velocity: 2.4e-3 slower


def test_checkpoint_resumes_bitwise(tmp_path):
    scenes = [_scene(gamma1=0.4, polarity=(1, 0, 0)), _scene(gamma1=0.4, polarity=(-1, 0, 0))]
    a = solver.Population(scenes, [[0, 0, 0], [2.05, 0, 0]], cell_adhesion=0.3, cell_range=0.15, cell_friction=1.0)
    a.step(20)
    a.save_checkpoint(tmp_path / "pop")
    b = solver.Population.from_checkpoint(tmp_path / "pop")
    a.step(25)
    b.step(25)
    assert a.time == b.time and a.step_count == b.step_count
    for ca, cb in zip(a.cells, b.cells):
        assert np.array_equal(ca.vertices, cb.vertices)
    assert np.array_equal(a.contact_forces(), b.contact_forces())
    with pytest.raises(solver.checkpoint.CheckpointError, match="does not exist"):
        solver.Population.from_checkpoint(tmp_path / "nothing")


@pytest.mark.slow
def test_no_interpenetration_in_a_long_run_of_a_seven_cell_cluster():
    """Six cells around a seventh, all polarized towards the middle and adhering, 2,000 steps: the
    count of vertices inside another cell is 0 at every check."""
    ring = [[2.06 * np.cos(t), 2.06 * np.sin(t), 0.0] for t in np.arange(6) * np.pi / 3]
    centers = np.array([[0.0, 0.0, 0.0], *ring])
    scenes = [_scene()] + [_scene(gamma1=0.5, polarity=tuple(-c / np.linalg.norm(c))) for c in centers[1:]]
    pop = solver.Population(scenes, centers, cell_adhesion=0.3, cell_range=0.15)
    counts = []
    for _ in range(20):
        pop.step(100)
        counts.append(int(pop.interpenetrations().sum() + pop.edge_crossings().sum()))
    assert counts == [0] * 20
    assert pop.contact_area(0, 1) > 0


def test_verlet_list_pass_equals_the_grid_pass():
    """The state's pass over the Verlet list (rebuilt after a vertex moves skin/2) gives the same records,
    forces and caps as a fresh grid pass, step after step."""
    scenes = [_scene(gamma1=0.5, polarity=(1, 0, 0)), _scene(gamma1=0.5, polarity=(-1, 0, 0)), _scene()]
    pop = solver.Population(scenes, [[0, 0, 0], [2.05, 0, 0], [1.02, 1.8, 0]], cell_adhesion=0.3, cell_range=0.15)
    f = pop.field
    for _ in range(40):
        pop.step(5)
        st = f.state()
        ref = f.evaluate([c._x for c in pop.cells], [c.mesh.faces for c in pop.cells], [c._A for c in pop.cells])
        key = lambda r: sorted(zip(r.records[0].tolist(), r.records[1].tolist(), r.records[2].tolist()))
        assert key(st) == key(ref)
        assert np.array_equal(st.cap, ref.cap)
        assert np.allclose(st.force, ref.force, rtol=0, atol=1e-14 * max(1.0, np.abs(ref.force).max()))
    assert 1 <= f.verlet_builds < 200


def test_bench_population_example_reports_its_rows(tmp_path):
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path
    repo = Path(__file__).resolve().parents[1]
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONPATH=str(repo))
    out = subprocess.run([sys.executable, str(repo / "examples" / "bench_population.py"), "--cells", "1", "8",
                          "--level", "2", "--rounds", "1", "--steps", "3", "--json"], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    rows = json.loads(out.stdout.strip().splitlines()[-1])
    assert [r["cells"] for r in rows] == [1, 8] and all(r["ms_per_step_per_cell"] > 0 for r in rows)
    assert rows[0]["ratio"] == 1.0 and rows[1]["contact_pairs"] > 0 and all(r["inside"] == 0 for r in rows)


def test_remeshing_cells_in_contact():
    """Cells that remesh while pressed together (the topology changes inside a shared step): the run
    goes on, and no vertex is inside the other cell and no edge pierces it."""
    scenes = [_scene(gamma1=0.5, polarity=p, remesh=True, remesh_every=20) for p in [(1, 0, 0), (-1, 0, 0)]]
    pop = solver.Population(scenes, [[0, 0, 0], [2.05, 0, 0]], cell_adhesion=0.3, cell_range=0.15)
    sizes = set()
    for _ in range(5):
        pop.step(100)
        sizes |= {c.vertices.shape[0] for c in pop.cells}
        assert (pop.interpenetrations() == 0).all() and (pop.edge_crossings() == 0).all()
    assert all(len(c.remesh_history) >= 10 for c in pop.cells)
    assert pop.contact_area(0, 1) > 0


def test_population_doublet_example_prints_its_measurement(tmp_path):
    import os
    import subprocess
    import sys
    from pathlib import Path
    repo = Path(__file__).resolve().parents[1]
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONPATH=str(repo))
    out = subprocess.run([sys.executable, str(repo / "examples" / "population_doublet.py"), "--level", "2",
                          "--range", "0.2", "--t-end", "0.01", "--every", "20"], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    line = out.stdout.strip().splitlines()[-1]
    assert "cos_phi=" in line and "inside=0" in line


def test_bad_meshes_are_refused_naming_the_cell():
    s = _scene()
    good = solver.icosphere(2, 1.0)
    with pytest.raises(ValueError, match=r"Population meshes\[1\] is invalid .*allowed is a solver.Mesh or a"):
        solver.Population(s, [[0, 0, 0], [3, 0, 0]], meshes=[good, (good.vertices[:, :2], good.faces)])
    with pytest.raises(ValueError, match=r"Population meshes\[1\] is periodic: allowed are closed meshes"):
        solver.Population(s, [[0, 0, 0], [3, 0, 0]], meshes=[good, solver.periodic_patch(4.0, 4.0, 4, 4)])
    with pytest.raises(ValueError, match=r"1 meshes but 2 centers"):
        solver.Population(s, [[0, 0, 0], [3, 0, 0]], meshes=[good])
    inner = (good.vertices * 0.5, good.faces)               # a cell wholly inside another
    with pytest.raises(ValueError, match=r"cells 1 and 0 overlap"):
        solver.Population(s, [[0, 0, 0], [0, 0, 0]], meshes=[good, inner])
