"""The population validation's pieces (solver/validation/population.py): the truncated-sphere start,
the doublet measurement, the Newton row, the closed form; `cellenv bench population` and the
population sweep on the local process backend (examples/population_migration.py)."""
import json
import math
import os
import sys
from pathlib import Path

import numpy as np
import pytest

import solver
from solver.mesh.mesh import Mesh, icosphere
from solver.physics.doublet import doublet_shape
from solver.validation import population as P

REPO = Path(__file__).resolve().parents[1]


def test_doublet_closed_form_limits_and_volume():
    touch, hemi = doublet_shape(0.0), doublet_shape(2.0)
    assert touch["cos_phi"] == 1.0 and touch["disc"] == 0.0 and math.isclose(touch["length"], 4.0)
    assert hemi["cos_phi"] == 0.0 and math.isclose(hemi["rho"], 2 ** (1 / 3))        # a hemisphere of volume 4π/3
    for W in (0.3, 1.0, 1.7):
        d = doublet_shape(W, tension=1.0, radius=2.0)
        c, rho = d["cos_phi"], d["rho"]
        assert math.isclose(math.pi * rho ** 3 * (2 + 3 * c - c ** 3) / 3, 4 * math.pi * 8 / 3, rel_tol=1e-12)
    with pytest.raises(ValueError, match=r"adhesion=2.5.*allowed are .*0 <= adhesion <= 2 tension"):
        doublet_shape(2.5)


@pytest.mark.parametrize("cos_phi", [0.9, 0.5, 0.2])
def test_lens_mesh_is_a_truncated_sphere_of_the_spheres_volume(cos_phi):
    x, f = P.lens_mesh(3, cos_phi)
    m = Mesh.from_arrays(x, f)                      # closed, outward, no degenerate triangle
    sphere = icosphere(3)
    d = doublet_shape(2 * (1 - cos_phi))
    assert x[:, 0].max() == 0.0
    assert math.isclose(solver.Simulation(solver.Scene(level=3, radius=1.0), (x, f)).volume,
                        solver.Simulation(solver.Scene(level=3, radius=1.0), (sphere.vertices, sphere.faces)).volume,
                        rel_tol=0.02)
    free = x[:, 0] < -1e-12
    r = np.linalg.norm(x[free] - [-d["rho"] * cos_phi, 0, 0], axis=1)
    assert np.allclose(r, d["rho"], rtol=1e-12)
    rim = np.hypot(x[~free, 1], x[~free, 2]).max()          # the disc's outermost vertices: within one edge
    assert d["disc"] - m.edge_lengths().max() < rim <= d["disc"] * (1 + 1e-12)
    assert m.edge_lengths().min() > 0.4 * m.edge_lengths().mean()


def test_measure_doublet_reads_back_the_starting_lens():
    phi = 50.0
    pop = P.doublet_population(1.0, level=3, cell_range=0.25, start_cos=math.cos(math.radians(phi)))
    m = P.measure_doublet(pop)
    assert abs(math.degrees(math.acos(m["cos_phi"])) - phi) < 0.3
    c = m["cos_phi"]
    R = (3 * np.mean([x["volume"] for x in m["cells"]]) / (4 * math.pi)) ** (1 / 3)
    rho = R * (4 / (2 + 3 * c - c ** 3)) ** (1 / 3)
    assert math.isclose(m["length"], 2 * rho * (1 + c), rel_tol=5e-3)
    assert m["inside"] == 0 and m["crossings"] == 0


def test_newton_rows_hold_at_low_resolution():
    res = P.case_newton(levels=[1], steps=60)
    assert res.passed, [r for r in res.rows if not r["passed"]]
    assert res.series["newton"]["moved"] > 0                 # the cells did move


def test_validate_registry_lists_the_population_cases():
    from solver.validation import registry
    assert "population-fast" in registry.CASES and "population" in registry.SLOW_CASES
    with pytest.raises(ValueError, match="no --set overrides"):
        P.case_doublet(overrides=["gamma0=2"])


def test_bench_population_cli_prints_rows(capsys):
    from cellenv import cli
    assert cli.main(["bench", "population", "--cells", "1", "2", "--level", "1", "--rounds", "1", "--steps", "2",
                     "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    assert [r["cells"] for r in rows] == [1, 2] and rows[0]["ratio"] == 1.0
    assert rows[1]["contact_pairs"] > 0 and all(r["inside"] == 0 for r in rows)
    assert cli.main(["bench", "population", "--cells", "0"]) == 2
    assert "cells = [0] is invalid: allowed are integers >= 1" in capsys.readouterr().err


def _migration_example():
    import importlib.util
    name = "example_population_migration"
    if name not in sys.modules:                # registered, so that worker processes unpickle its tasks
        spec = importlib.util.spec_from_file_location(name, REPO / "examples" / "population_migration.py")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
    return sys.modules[name]


@pytest.mark.slow
def test_population_sweep_on_local_processes(tmp_path, capsys):
    """examples/population_migration.py: clusters of k polarized cells on two local worker processes:
    every cluster migrates along p̂ = x̂ near the lone cell's speed, with nothing inside another cell."""
    ex = _migration_example()
    assert ex.main(["--cells", "1", "2", "--adhesion", "0.3", "--level", "1", "--t-end", "0.15", "--t-settle", "0.05",
                    "--workers", "2", "--out", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "population-migration.json").read_text())
    assert doc["executor"] == "local, 2 processes"
    rows = {r["k"]: r for r in doc["rows"]}
    assert set(rows) == {1, 2}
    for r in rows.values():
        assert 0.5 < r["ratio"] < 1.5 and r["inside"] == 0 and r["crossings"] == 0
    assert rows[2]["contact_area_per_cell"] > 0
    assert (tmp_path / "many-cells-migration.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the same task in this process gives the same numbers (the solver is deterministic)
    again = ex.run_cluster(2, 0.3, 0.15, 0.05, 1)
    assert again["speed"] == rows[2]["speed"]
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        ex.main(["--cells", "0"])
    assert e.value.code == 2 and "hexagonal_cluster(k=0)" in capsys.readouterr().err


@pytest.mark.slow
def test_cluster_row_passes_beyond_the_pinning_range_and_fails_inside_it():
    """The triplet reaches the equilateral triangle (spread ≤ 0.01, stationary) at the row's δ; at
    δ = 0.25 its contact lines pin and the spread stalls above the tolerance."""
    from solver.validation.population import case_cluster
    ok = case_cluster()
    assert all(r["passed"] for r in ok.rows)
    assert ok.series["clusters"][0]["end"] < 0.1 * ok.series["clusters"][0]["start"]
    pinned = case_cluster(cell_range=0.25)
    assert not pinned.rows[0]["passed"]
    assert pinned.rows[2]["passed"]                      # still no vertex inside, no crossing
