"""k cells in recordings: each cell its own rerun entity, the MCAP raw state of every cell bitwise, per-cell
trajectories back from both loaders, the contact matrices, one blueprint, ParaView one block per cell,
``cellenv run doublet``, and clear errors for wrong input."""
import json

import numpy as np
import pytest

import solver
from cellenv.recording import (PopulationRecorder, RecordingFormatError, load_population, load_trajectory,
                               record_population_run)
from cellenv.recording.view_check import blueprint_layout
from solver.population_presets import population_preset


def _doublet():
    return population_preset("doublet", level=1).build()


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("pop")
    pop = _doublet()
    truth = []

    def keep(p):
        truth.append({"vertices": [c.vertices.copy() for c in p.cells], "faces": [c.faces.copy() for c in p.cells],
                      "area": p.contact_area(0, 1), "forces": p.contact_forces(), "time": p.time})
    res = record_population_run(pop, out / "run", steps=12, every=3, on_frame=keep, backend="thread",
                                preview_interval=0.0, preset="doublet")
    assert res["failure"] is None
    return out, truth


def test_mcap_gives_every_cell_bitwise(recorded):
    out, truth = recorded
    tr = load_population(out / "run.mcap")
    assert tr.k == 2 and len(tr) == len(truth) == 5
    assert tr.metadata["population"]["k"] == 2 and tr.metadata["population"]["preset"] == "doublet"
    for t, want in enumerate(truth):
        assert tr.time[t] == want["time"]
        for i in range(2):
            assert tr.cells[i].vertices[t].tobytes() == want["vertices"][i].tobytes()
            assert np.array_equal(tr.cells[i].faces[t], want["faces"][i])
        assert tr.contact_area[t, 0, 1] == want["area"] == tr.contact_area[t, 1, 0]
        assert np.array_equal(tr.contact_forces[t], want["forces"])
        assert np.allclose(tr.contact_forces[t] + tr.contact_forces[t].transpose(1, 0, 2), 0.0, atol=1e-12)
    assert tr.centroids.shape == (5, 2, 3)
    assert tr.contact_area[-1, 0, 1] > 0                 # the two cells touch


def test_rrd_has_one_entity_per_cell_and_loads_per_cell(recorded):
    from rerun.chunk import RrdReader
    out, truth = recorded
    ents = {ch.entity_path for ch in RrdReader(str(out / "run.rrd")).stream()}
    assert {"/world/cells/0", "/world/cells/1"} <= ents and "/world/cell" not in ents
    tr = load_population(out / "run.rrd")
    assert tr.k == 2 and len(tr) == len(truth)
    for t, want in enumerate(truth):
        for i in range(2):
            assert np.array_equal(tr.cells[i].vertices[t], want["vertices"][i].astype(np.float32).astype(np.float64))
            assert np.array_equal(tr.cells[i].faces[t], want["faces"][i])
    layout = blueprint_layout(out / "run.rrd")
    assert layout["stores"] == 1
    for name in ("cell speed [l/τ]", "cell–cell contact area per cell [l²]",
                 "net contact force on each cell |Σ_j F_ij| [Γ₀ l]"):
        assert layout["views"][name]["contents"], name


def test_each_loader_refuses_the_other_kind(recorded, tmp_path):
    out, _ = recorded
    for f in ("run.mcap", "run.rrd"):
        with pytest.raises(RecordingFormatError, match="load_population"):
            load_trajectory(out / f)
    from cellenv.recording import Recorder
    m = solver.icosphere(1, 1.0)
    rec = Recorder(mcap=tmp_path / "one.mcap", backend="thread")
    rec.record(time=0.0, step=0, vertices=m.vertices, faces=m.faces)
    rec.close()
    with pytest.raises(RecordingFormatError, match="load_trajectory"):
        load_population(tmp_path / "one.mcap")


def test_paraview_has_one_block_per_cell(recorded, tmp_path):
    import meshio
    from cellenv.export import export_paraview
    out, truth = recorded
    pvd = export_paraview(out / "run.mcap", tmp_path / "pv")       # a population's file: one block per cell
    text = pvd.read_text()
    assert text.count('part="0"') == text.count('part="1"') == len(truth) and 'part="2"' not in text
    m = meshio.read(tmp_path / "pv" / "run_cell1_00004.vtu")
    assert np.array_equal(m.points, truth[-1]["vertices"][1]) and "tension" in m.point_data


def _cells(pop):
    return [{"vertices": c.vertices, "faces": c.faces, "tension": c.tension_values} for c in pop.cells]


@pytest.mark.parametrize("change, match", [
    (lambda c: c[:1], r"k = 2"),
    (lambda c: [c[0], {**c[1], "faces": c[1]["faces"] + 1000}], r"cells\[1\]\.faces"),
    (lambda c: [{**c[0], "tension": c[0]["tension"][:-1]}, c[1]], r"cells\[0\]\.tension"),
    (lambda c: [{**c[0], "vertices": c[0]["vertices"][:, :2]}, c[1]], r"cells\[0\]\.vertices"),
    (lambda c: [c[0], {k: v for k, v in c[1].items() if k != "tension"}], r"cells\[1\]\.tension is missing"),
    (lambda c: "cells", "sequence"),
])
def test_bad_cells_are_named_and_nothing_is_written(tmp_path, change, match):
    pop = _doublet()
    rec = PopulationRecorder(mcap=tmp_path / "b.mcap", population=pop, backend="thread")
    with pytest.raises(ValueError, match=match):
        rec.record(time=0.0, step=0, cells=change(_cells(pop)))
    with pytest.raises(ValueError, match="contact_forces"):
        rec.record(time=0.0, step=0, cells=_cells(pop), contact_forces=np.zeros((2, 2)))
    assert rec.frames == 0
    rec.record_population(pop)
    rec.close()
    assert len(load_population(tmp_path / "b.mcap")) == 1


def test_wrong_population_objects_are_refused(tmp_path):
    pop = _doublet()
    with pytest.raises(TypeError, match="solver.Population"):
        PopulationRecorder(mcap=tmp_path / "c.mcap", population=solver.Simulation(solver.preset("migration", level=1)))
    rec = PopulationRecorder(mcap=tmp_path / "c.mcap", population=pop, backend="thread")
    with pytest.raises(TypeError, match="solver.Population"):
        rec.record_population(pop.cells[0])
    three = population_preset("cluster", level=1).build()
    with pytest.raises(ValueError, match="k = 7 cells: allowed is this recording's k = 2"):
        rec.record_population(three)
    rec.close()


@pytest.mark.slow
def test_cli_runs_a_population_preset(tmp_path):
    from cellenv.cli.run import run_scene
    out = tmp_path / "db"
    s = run_scene("doublet", out, steps=4, every=2, overrides=["level=1"], progress=False, handle_signals=False)
    assert s["status"] == "finished" and s["k"] == 2 and s["frames"] == 3
    meta = json.loads((out / "scene.json").read_text())
    assert meta["status"] == "finished" and meta["population"]["preset"] == "doublet"
    assert all(sc["level"] == 1 for sc in meta["population"]["scenes"])
    tr = load_population(out / "run.mcap")
    back = solver.Population.from_checkpoint(out / "checkpoint")
    for i in range(2):
        assert tr.cells[i].vertices[-1].tobytes() == back.cells[i].vertices.tobytes()
    with pytest.raises(ValueError, match="--resume"):
        run_scene("doublet", tmp_path / "x", resume=out / "checkpoint", progress=False, handle_signals=False)


def test_foxglove_draws_each_cell_as_its_own_entity(recorded):
    """Foxglove's /cell/mesh holds one triangle list per cell (``cells/<i>``, frame ``world``): that cell's
    vertices bitwise, its own triangles (local indices) and one colour per vertex; no merged membrane."""
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from mcap.reader import make_reader

    from cellenv.recording.mcap_sink import MESH_TOPIC
    out, truth = recorded
    by_time = {round(w["time"] * 1e9): w for w in truth}
    seen = 0
    with open(out / "run.mcap", "rb") as fh:
        for _, _, msg in make_reader(fh).iter_messages(topics=[MESH_TOPIC]):
            want = by_time[msg.log_time]
            ent = {e.id: e for e in SceneUpdate.FromString(msg.data).entities}
            assert "membrane" not in ent and {"cells/0", "cells/1", "centroid"} <= set(ent)
            assert not {e for e in ent if e.startswith("cells/")} - {"cells/0", "cells/1"}
            for i in range(2):
                e = ent[f"cells/{i}"]
                assert e.frame_id == "world" and e.timestamp.ToNanoseconds() == msg.log_time
                tri = e.triangles[0]
                pts = np.array([(q.x, q.y, q.z) for q in tri.points])
                assert pts.tobytes() == want["vertices"][i].tobytes()
                assert np.array_equal(np.array(tri.indices).reshape(-1, 3), want["faces"][i])
                assert len(tri.colors) == len(pts) and all(0 <= c.r <= 1 for c in tri.colors)
            seen += 1
    assert seen == len(truth)


def test_rrd_cells_carry_checksums_that_the_loader_checks(recorded):
    """Every cell's frame and triangle list in the .rrd carries its CRC-32 (what the loader reads back), and
    the loader refuses a cell whose data no longer matches (here: the CRC of another cell's frame)."""
    from cellenv.recording import population_loader, rrd_reader
    from cellenv.recording.integrity import cell_checksum, faces_checksum
    out, truth = recorded
    (_, _), rows, _, _ = rrd_reader.read_rrd(out / "run.rrd")
    frames = sorted(f for f, r in rows.items() if "c0:vertices" in r)
    assert len(frames) == len(truth)
    for f in frames:
        r = rows[f]
        for i in range(2):
            assert float(r[f"c{i}:checksum"][0]) == cell_checksum(f, r["step"], r["time_ns"], i, r[f"c{i}:vertices"],
                                                                  r[f"c{i}:tension"])
    assert float(rows[frames[0]]["c1:faces_checksum"][0]) == faces_checksum(rows[frames[0]]["c1:faces"])

    read = rrd_reader.read_rrd

    def tampered(path, recover=False):                  # cell 1's frame 1 carries cell 0's checksum
        got = read(path, recover=recover)
        got[1][frames[1]]["c1:checksum"] = got[1][frames[1]]["c0:checksum"]
        return got
    import unittest.mock
    with unittest.mock.patch.object(rrd_reader, "read_rrd", tampered):
        with pytest.raises(RecordingFormatError, match=f"frame {frames[1]}: cell 1 fails its checksum"):
            population_loader.load_population(out / "run.rrd")
