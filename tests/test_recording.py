"""Recorder, sinks and loaders: round trips (bitwise MCAP, float32 rerun), file validity, bad input."""
import json
import subprocess
import sys

import numpy as np
import pytest

import solver
from cellenv.recording import (Recorder, RecordingError, RecordingFormatError, load_trajectory,
                               rawstate)
from cellenv.recording.mcap_sink import MESH_TOPIC, METRICS_TOPIC, STATE_TOPIC, TF_TOPIC

MESHES = {2: solver.icosphere(2, 10.0), 3: solver.icosphere(3, 10.0)}


def synthetic_frames(n=50, switch_every=10, seed=0):
    """A migrating, wobbling cell whose mesh alternates between icosphere levels 2 and 3
    (a stand-in for remeshing: vertex and face counts change)."""
    rng = np.random.default_rng(seed)
    frames = []
    for k in range(n):
        m = MESHES[2 if (k // switch_every) % 2 == 0 else 3]
        V0 = m.vertices
        shift = np.array([0.05 * k, 0.0, 0.0])
        X = V0 * (1 + 0.01 * np.sin(0.3 * k) * V0[:, [0]] / 10) + shift + 1e-6 * rng.standard_normal(V0.shape)
        r = V0 / np.linalg.norm(V0, axis=1, keepdims=True)
        frames.append(dict(time=0.25 * k, step=10 * k, vertices=X, faces=m.faces,
                           tension=1.0 - 0.4 * r[:, 0] + 1e-3 * rng.standard_normal(len(V0)),
                           velocities=0.02 * r + rng.standard_normal(V0.shape) * 1e-4,
                           action=np.array([np.cos(0.1 * k), np.sin(0.1 * k), 0.5]),
                           reward=float(-k) if k else None,
                           diagnostics={"energy": 100.0 + k, "note": "synthetic"}))
    return frames


def record(frames, tmp_path, name="rt", **opts):
    rec = Recorder(rrd=tmp_path / f"{name}.rrd", mcap=tmp_path / f"{name}.mcap",
                   scene=solver.preset("migration", level=2), **opts)
    for f in frames:
        rec.record(**f)
    rec.close()
    return tmp_path / f"{name}.rrd", tmp_path / f"{name}.mcap"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    frames = synthetic_frames()
    rrd, mcap = record(frames, tmp_path_factory.mktemp("rec"))
    return frames, rrd, mcap


def test_mcap_round_trip_is_bitwise_with_topology_changes(recorded):
    frames, _, mcap = recorded
    tr = load_trajectory(mcap)
    assert tr.format == "mcap" and len(tr) == 50
    for k, f in enumerate(frames):
        assert tr.vertices[k].dtype == np.float64
        assert tr.vertices[k].tobytes() == np.asarray(f["vertices"], float).tobytes()
        assert tr.tension[k].tobytes() == f["tension"].tobytes()
        assert tr.velocities[k].tobytes() == f["velocities"].tobytes()
        assert np.array_equal(tr.faces[k], f["faces"])
        assert tr.action[k].tobytes() == f["action"].tobytes()
        assert tr.time[k] == f["time"] and tr.step[k] == f["step"]
        assert (np.isnan(tr.reward[k]) if f["reward"] is None else tr.reward[k] == f["reward"])
        assert tr.diagnostics[k] == f["diagnostics"]
    assert list(tr.n_vertices[[0, 10, 20]]) == [162, 642, 162]
    assert list(tr.topology_id[[0, 9, 10, 19, 20, 49]]) == [0, 0, 1, 1, 2, 4]
    assert tr.metadata["scene"]["name"] == "migration" and tr.metadata["version"] == solver.__version__
    assert tr.scene == solver.preset("migration", level=2)
    assert tr.summary["frames"] == 50 and not tr.recovered
    with pytest.raises(ValueError, match="changes shape"):
        tr.stacked("vertices")


def test_rerun_round_trip_within_float32(recorded):
    frames, rrd, _ = recorded
    tr = load_trajectory(rrd)
    assert tr.format == "rrd" and len(tr) == 50
    for k, f in enumerate(frames):
        assert np.array_equal(tr.vertices[k], f["vertices"].astype(np.float32).astype(np.float64))
        assert np.array_equal(tr.faces[k], f["faces"])
        assert np.array_equal(tr.tension[k], f["tension"].astype(np.float32))
        assert np.array_equal(tr.action[k], f["action"])
        assert tr.step[k] == f["step"] and abs(tr.time[k] - f["time"]) < 1e-9
    assert list(tr.n_vertices[[9, 10, 20]]) == [162, 642, 162]
    assert tr.metadata["scene"]["name"] == "migration"


def test_rrd_has_a_blueprint_and_the_documented_entities(recorded):
    from rerun.chunk import RrdReader
    _, rrd, _ = recorded
    reader = RrdReader(str(rrd))
    assert len(reader.blueprints()) == 1           # one layout, sent at close (see test_recording_blueprint.py)
    entities = {c.entity_path for c in reader.stream().collect().stream()}
    assert {"/world/cell", "/world/cell/velocity", "/world/centroid", "/world/path", "/world/cell_frame",
            "/metrics/volume", "/metrics/volume_change", "/cellenv/legend",
            "/metrics/area", "/metrics/energy", "/metrics/speed", "/metrics/reward", "/action",
            "/cellenv/metadata"} <= entities


def test_rrd_passes_rerun_rrd_verify(recorded):
    _, rrd, _ = recorded
    proc = subprocess.run([sys.executable, "-m", "rerun_cli", "rrd", "verify", str(rrd)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "verified without error" in proc.stdout + proc.stderr


def _message_class(schema):
    """A message class built from the FileDescriptorSet stored in the file (what Foxglove does)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def test_mcap_summary_and_foxglove_scene(recorded):
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from mcap.reader import make_reader
    frames, _, mcap = recorded
    with open(mcap, "rb") as fh:
        r = make_reader(fh)
        s = r.get_summary()
        topics = {c.topic: s.schemas[c.schema_id].name for c in s.channels.values()}
        assert topics == {STATE_TOPIC: "cellenv.RawState", MESH_TOPIC: "foxglove.SceneUpdate",
                          TF_TOPIC: "foxglove.FrameTransform", METRICS_TOPIC: "cellenv.Metrics"}
        counts = {s.channels[c].topic: n for c, n in s.statistics.channel_message_counts.items()}
        assert counts == {STATE_TOPIC: 50, MESH_TOPIC: 50, TF_TOPIC: 50, METRICS_TOPIC: 50}
        meta = {m.name: m.metadata for m in r.iter_metadata()}
        assert json.loads(meta["cellenv"]["scene"])["gamma1"] == 0.4 and meta["cellenv"]["version"]
        seen = 0
        for schema, ch, msg in r.iter_messages(topics=[MESH_TOPIC, TF_TOPIC, STATE_TOPIC]):
            k = msg.sequence
            f = frames[k]
            dyn = _message_class(schema).FromString(msg.data)        # decodes with the stored schema
            if ch.topic == MESH_TOPIC:
                su = SceneUpdate.FromString(msg.data)
                assert su == SceneUpdate.FromString(dyn.SerializeToString())
                ent = {e.id: e for e in su.entities}
                assert set(ent) == ({"membrane", "velocity", "path", "centroid"} if k
                                    else {"membrane", "velocity", "centroid"})
                tri = ent["membrane"].triangles[0]
                pts = np.array([(p.x, p.y, p.z) for p in tri.points])
                assert np.array_equal(pts, f["vertices"])
                assert np.array_equal(np.array(tri.indices).reshape(-1, 3), f["faces"])
                assert len(tri.colors) == len(pts) and 0 <= min(c.r for c in tri.colors) <= 1
                assert ent["membrane"].frame_id == "world" and ent["membrane"].timestamp.ToNanoseconds() == msg.log_time
                assert tri.pose.orientation.w == 1.0
                seen += 1
            elif ch.topic == TF_TOPIC:
                tf = FrameTransform.FromString(msg.data)
                assert (tf.parent_frame_id, tf.child_frame_id) == ("world", "cell") and tf.rotation.w == 1.0
            else:
                st = rawstate.decode(msg.data)
                assert np.array_equal(np.array(dyn.vertices).reshape(-1, 3), st.vertices)
                assert dyn.step == st.step == f["step"] and dyn.time == f["time"]
                assert json.loads(dyn.diagnostics_json) == f["diagnostics"]
        assert seen == 50


def test_stride_preview_every_and_close_twice(tmp_path):
    frames = synthetic_frames(30, switch_every=100)
    rec = Recorder(mcap=tmp_path / "s.mcap", rrd=tmp_path / "s.rrd", stride=3, preview_every=2, backend="thread")
    recorded = [rec.record(**f) for f in frames]
    assert recorded == [k % 3 == 0 for k in range(30)]
    assert rec.close() == rec.close()
    tr = load_trajectory(tmp_path / "s.mcap")
    assert list(tr.step) == [f["step"] for f in frames[::3]]
    assert len(load_trajectory(tmp_path / "s.rrd")) == 5              # previews of frames 0, 2, 4, 6, 8
    with pytest.raises(RecordingError, match="closed"):
        rec.record(**frames[0])


def test_lean_mode_keeps_exact_state_and_thins_previews(tmp_path):
    frames = synthetic_frames(12, switch_every=100)
    rec = Recorder(mcap=tmp_path / "l.mcap", rrd=tmp_path / "l.rrd", preview_every=4, store_velocities=False,
                   mcap_compression="none", backend="thread")
    for f in frames:
        rec.record(**f)
    rec.close()
    tr = load_trajectory(tmp_path / "l.mcap")
    assert len(tr) == 12 and all(tr.vertices[k].tobytes() == f["vertices"].tobytes() for k, f in enumerate(frames))
    assert [v is not None for v in tr.velocities] == [k % 4 == 0 for k in range(12)]
    from cellenv.recording.metrics import mesh_geometry
    assert np.allclose(tr.centroid, [mesh_geometry(f["vertices"], f["faces"])[2] for f in frames], rtol=0, atol=1e-12)
    assert list(load_trajectory(tmp_path / "l.rrd").frame_index) == [0, 4, 8]


def test_full_queue_blocks_instead_of_dropping(tmp_path, monkeypatch):
    import time

    from cellenv.recording import writer
    slow = writer.FrameWriter.write

    def write(self, raw):
        time.sleep(0.01)
        slow(self, raw)

    monkeypatch.setattr(writer.FrameWriter, "write", write)
    rec = Recorder(mcap=tmp_path / "q.mcap", backend="thread", queue_size=2)
    t0 = time.perf_counter()
    for f in synthetic_frames(20, switch_every=100):
        rec.record(**f)
    assert time.perf_counter() - t0 > 0.1                   # the producer waited for the writer
    rec.close()
    assert len(load_trajectory(tmp_path / "q.mcap")) == 20


def test_writer_failure_is_reported(tmp_path):
    (tmp_path / "taken").mkdir()
    with pytest.raises(RecordingError, match="taken"):
        Recorder(mcap=tmp_path / "taken")                      # a directory: cannot be opened
    with pytest.raises(ValueError, match="stride"):
        Recorder(mcap=tmp_path / "x.mcap", stride=0)
    with pytest.raises(ValueError, match="at least one output"):
        Recorder()


def test_record_rejects_bad_frames(tmp_path):
    rec = Recorder(mcap=tmp_path / "b.mcap", backend="thread")
    m = MESHES[2]
    with pytest.raises(ValueError, match="faces index"):
        rec.record(time=0, step=0, vertices=m.vertices, faces=m.faces + 1000)
    with pytest.raises(ValueError, match="tension"):
        rec.record(time=0, step=0, vertices=m.vertices, faces=m.faces, tension=np.ones(3))
    rec.close()


# ------------------------------------------------------------------------------------------------
# bad input
# ------------------------------------------------------------------------------------------------

def test_missing_empty_and_foreign_files_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.mcap"):
        load_trajectory(tmp_path / "nope.mcap")
    (tmp_path / "empty.mcap").write_bytes(b"")
    with pytest.raises(RecordingFormatError, match="empty.mcap.*empty"):
        load_trajectory(tmp_path / "empty.mcap")
    (tmp_path / "notes.rrd").write_text("hello, not a recording")
    with pytest.raises(RecordingFormatError, match="notes.rrd.*not an MCAP or rerun"):
        load_trajectory(tmp_path / "notes.rrd")
    import pickle
    (tmp_path / "evil.mcap").write_bytes(pickle.dumps({"x": 1}))
    with pytest.raises(RecordingFormatError, match="evil.mcap"):
        load_trajectory(tmp_path / "evil.mcap")


def test_foreign_mcap_is_refused(tmp_path):
    from mcap.writer import Writer
    p = tmp_path / "other.mcap"
    with open(p, "wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema("x.Y", "jsonschema", b"{}")
        cid = w.register_channel("/robot/odom", "json", sid)
        w.add_message(cid, 0, b"{}", 0)
        w.finish()
    with pytest.raises(RecordingFormatError, match=r"other.mcap.*not a cellenv recording.*/robot/odom"):
        load_trajectory(p)


def test_truncated_files_give_clear_errors(recorded, tmp_path):
    _, rrd, mcap = recorded
    data = mcap.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(RecordingFormatError, match="cut.mcap.*truncated"):
        load_trajectory(cut)
    part = load_trajectory(cut, recover=True)
    assert part.recovered and 0 < len(part) < 50
    assert part.vertices[-1].tobytes() == load_trajectory(mcap).vertices[len(part) - 1].tobytes()
    head = tmp_path / "head.mcap"
    head.write_bytes(data[:40])
    with pytest.raises(RecordingFormatError, match="head.mcap"):
        load_trajectory(head, recover=True)
    rdata = rrd.read_bytes()
    rcut = tmp_path / "cut.rrd"
    rcut.write_bytes(rdata[:64])
    with pytest.raises(RecordingFormatError, match="cut.rrd"):
        load_trajectory(rcut)


def test_corrupt_raw_message_names_the_file(tmp_path):
    from mcap.writer import Writer
    p = tmp_path / "bad.mcap"
    with open(p, "wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema(rawstate.SCHEMA_NAME, "protobuf", rawstate.schema_data())
        cid = w.register_channel(STATE_TOPIC, "protobuf", sid)
        w.add_message(cid, 0, b"\x22\xff\xff\x03abc", 0)             # a length running past the end
        w.finish()
    with pytest.raises(RecordingFormatError, match="bad.mcap.*malformed"):
        load_trajectory(p)


def test_loading_never_unpickles(recorded, monkeypatch):
    import pickle

    def refuse(*a, **k):
        raise AssertionError("a loader tried to unpickle")

    monkeypatch.setattr(pickle, "loads", refuse)
    monkeypatch.setattr(pickle, "load", refuse)
    monkeypatch.setattr(np, "load", refuse)
    _, rrd, mcap = recorded
    assert len(load_trajectory(mcap)) == len(load_trajectory(rrd)) == 50
