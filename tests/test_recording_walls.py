"""Walls in recordings: drawn once per placement (rerun ``world/walls/<i>``, the MCAP ``/walls`` scene), the
placement in the raw state and back from both loaders, the wall series and their plots, ParaView blocks,
bad input."""
import json

import numpy as np
import pytest

import solver
from cellenv.recording import Recorder, load_trajectory, rawstate
from cellenv.recording.observer import RecordingObserver
from cellenv.recording.view_check import blueprint_layout
from solver.walls import Cylinder, Plane
from solver.walls.distance import signed_distance

NEW = Cylinder(10.6, (1.0, 0.0, 0.0))


@pytest.fixture(scope="module")
def channel_run(tmp_path_factory):
    """A level-2 channel cell recorded for 12 steps, the channel widened by set_walls after 6; the state
    (walls, wall forces, contact areas) of every recorded frame as the solver had it."""
    out = tmp_path_factory.mktemp("walls")
    sim = solver.Simulation(solver.preset("channel", level=2))
    rec = Recorder(rrd=out / "run.rrd", mcap=out / "run.mcap", scene=sim.scene, backend="thread")
    obs = RecordingObserver(rec)
    truth = []

    def observe(s):
        obs(s)
        truth.append((s.scene.walls, s.wall_forces().copy(), s.contact_area().copy()))

    sim.run(steps=6, observer=observe, every=2)
    sim.set_walls([NEW])
    sim.run(steps=6, observer=observe, every=2)
    rec.close()
    return out, truth


def _wall_meshes_logged(path):
    from rerun.chunk import RrdReader
    rows = {}
    for ch in RrdReader(str(path)).stream():
        if ch.entity_path.startswith("/world/walls/") and not ch.is_static:
            rb = ch.to_record_batch()
            if "Mesh3D:vertex_positions" in rb.schema.names:
                frames = rb.column("frame").to_pylist()
                pos = rb.column("Mesh3D:vertex_positions").to_pylist()
                for f, p in zip(frames, pos):
                    rows.setdefault(ch.entity_path, []).append((f, np.array(p, dtype=float)))
    return rows


@pytest.mark.parametrize("fmt", ["mcap", "rrd"])
def test_loaders_return_the_walls_of_every_frame(channel_run, fmt):
    out, truth = channel_run
    tr = load_trajectory(out / f"run.{fmt}")
    assert len(tr) == len(truth) == 8
    for k, (walls, forces, area) in enumerate(truth):
        assert tr.walls[k] == walls
        assert np.allclose(tr.wall_series("contact_area")[k], area, rtol=1e-12, atol=0)
        assert np.allclose(tr.wall_series("force")[k], np.linalg.norm(forces, axis=1), rtol=1e-12, atol=1e-300)
    assert tr.walls[0] is tr.walls[3] and tr.walls[-1] == (NEW,)       # shared while unchanged
    if fmt == "mcap":
        assert np.array_equal(tr.wall_forces[-1], truth[-1][1])        # exact (the raw state's diagnostics)


def test_rerun_draws_each_placement_once_on_the_zero_set(channel_run):
    out, truth = channel_run
    rows = _wall_meshes_logged(out / "run.rrd")
    assert list(rows) == ["/world/walls/0"]
    logged = rows["/world/walls/0"]
    assert [f for f, _ in logged] == [0, 4]                  # the first frame and the set_walls frame only
    for (_, V), wall in zip(logged, (truth[0][0][0], NEW)):
        d, g = np.empty(len(V)), np.empty((len(V), 3))
        signed_distance(wall, V, d, g)
        assert np.abs(d).max() < 1e-4                        # float32 positions on the cylinder
    layout = blueprint_layout(out / "run.rrd")
    assert layout["stores"] == 1
    views = layout["views"]
    assert "wall force |F| [Γ₀ l]" in views and "wall contact area [l²]" in views
    assert views["wall contact area [l²]"]["contents"]


def test_mcap_walls_scene_holds_every_wall_at_each_change(channel_run):
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from mcap.reader import make_reader
    out, _ = channel_run
    msgs = []
    with open(out / "run.mcap", "rb") as f:
        for _, ch, m in make_reader(f).iter_messages(topics=["/walls"]):
            msgs.append((m.log_time, SceneUpdate.FromString(m.data)))
    assert len(msgs) == 2
    for (_, su), wall in zip(msgs, (Cylinder(10.25, (1.0, 0.0, 0.0)), NEW)):
        assert [d.type for d in su.deletions] == [1]         # ALL: the message alone is the wall set
        assert [e.id for e in su.entities] == ["wall/0"]
        tri = su.entities[0].triangles[0]
        P = np.array([[p.x, p.y, p.z] for p in tri.points])
        d, g = np.empty(len(P)), np.empty((len(P), 3))
        signed_distance(wall, P, d, g)
        assert np.abs(d).max() < 1e-9 and len(tri.indices) % 3 == 0 and tri.color.a < 1.0


def test_paraview_export_has_one_walls_block_per_placement(channel_run, tmp_path):
    import meshio
    from cellenv.export import export_paraview
    out, truth = channel_run
    pvd = export_paraview(out / "run.mcap", tmp_path / "pv")
    text = pvd.read_text()
    assert text.count('part="1"') == len(truth)
    files = sorted(p.name for p in (tmp_path / "pv").glob("walls_*.vtu"))
    assert files == ["walls_00000.vtu", "walls_00004.vtu"]
    m = meshio.read(tmp_path / "pv" / "walls_00004.vtu")
    d, g = np.empty(len(m.points)), np.empty((len(m.points), 3))
    signed_distance(NEW, np.ascontiguousarray(m.points, dtype=float), d, g)
    assert np.abs(d).max() < 1e-9 and set(m.cell_data["wall"][0]) == {0.0}


def test_no_walls_no_wall_data(tmp_path):
    sim = solver.Simulation(solver.preset("migration", level=2))
    rec = Recorder(mcap=tmp_path / "a.mcap", scene=sim.scene, backend="thread")
    rec.record_simulation(sim)
    rec.close()
    tr = load_trajectory(tmp_path / "a.mcap")
    assert tr.walls == [()] and tr.wall_series("force").shape == (1, 0)
    from mcap.reader import make_reader
    with open(tmp_path / "a.mcap", "rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert "/walls" not in topics


def test_raw_state_round_trips_a_placement():
    from cellenv.recording.frame import Frame
    cfg = [Plane((0, 0, -1.0), (0, 0, 1)).config(), NEW.config()]
    fr = Frame(time=1.0, step=2, vertices=np.zeros((3, 3)), walls=cfg)
    back = rawstate.decode(b"".join(rawstate.encode(fr, include_faces=False)))
    assert back.walls == json.loads(json.dumps(cfg))


@pytest.mark.parametrize("walls, field", [("plane", "walls"), ([{"type": "wedge"}], r"walls\[0\]"),
                                          ([Plane(), {"type": "sphere", "radius": -1.0}], "radius")])
def test_bad_walls_are_named_and_nothing_is_written(tmp_path, walls, field):
    m = solver.icosphere(1, 1.0)
    rec = Recorder(mcap=tmp_path / "b.mcap", backend="thread")
    with pytest.raises(ValueError, match=field):
        rec.record(time=0.0, step=0, vertices=m.vertices, faces=m.faces, walls=walls)
    assert rec.frames == 0
    rec.record(time=0.0, step=0, vertices=m.vertices, faces=m.faces, walls=[Plane((0, 0, -2.0))])
    rec.close()
    assert load_trajectory(tmp_path / "b.mcap").walls == [(Plane((0, 0, -2.0)),)]


def _cell_normals(path):
    """The unit vertex normals logged for world/cell in each frame (None where a frame has none)."""
    from rerun.chunk import RrdReader
    out = []
    for ch in RrdReader(str(path)).stream():
        if ch.entity_path == "/world/cell" and not ch.is_static:
            rb = ch.to_record_batch()
            if "Mesh3D:vertex_positions" in rb.schema.names:
                col = rb.column("Mesh3D:vertex_normals").to_pylist() if "Mesh3D:vertex_normals" in rb.schema.names \
                    else [None] * rb.num_rows
                out += [None if n is None else np.array(n, dtype=float) for n in col]
    return out


def test_a_cell_against_a_horizontal_plane_is_shaded_and_one_in_a_channel_is_not(channel_run, tmp_path):
    """Plates: world/cell carries outward unit vertex normals every frame (rerun shades it, so a uniform cell's
    flattening shows); the channel's cell carries none (its tension colours read unshaded)."""
    out, _ = channel_run
    assert _cell_normals(out / "run.rrd") and all(n is None for n in _cell_normals(out / "run.rrd"))
    sim = solver.Simulation(solver.preset("plates", level=1))
    rec = Recorder(rrd=tmp_path / "p.rrd", scene=sim.scene, backend="thread", preview_interval=0.0)
    sim.run(steps=4, observer=RecordingObserver(rec), every=2)
    rec.close()
    normals = _cell_normals(tmp_path / "p.rrd")
    X = sim.vertices - sim.centroid
    assert len(normals) == 3 and all(n is not None and n.shape == X.shape for n in normals)
    assert np.allclose(np.linalg.norm(normals[-1], axis=1), 1.0, atol=1e-6)
    assert (np.sum(normals[-1] * X, axis=1) > 0).all()                       # outward
