"""Seeded bit flips and truncations of real MCAP, .rrd and checkpoint files (a single cell's and a population's).

Every case either loads data bitwise identical to the intact file's, or raises the documented
error (``RecordingFormatError`` for recordings, ``CheckpointError`` for checkpoints): no other
exception, no abort (the .rrd reader runs in a child process), no hang, no silent change.  A torn
file read with ``recover=True`` gives a prefix of the intact file's frames, bitwise.  The default
run tries a few hundred cases; ``pytest -m slow`` tries thousands.  Each test prints its outcome
counts (``pytest -s``).
"""
import collections
from pathlib import Path

import numpy as np
import pytest

from cellenv.recording import RecordingFormatError, load_trajectory
from solver import Simulation, preset
from solver.checkpoint import CheckpointError

FAST = {"mcap": (150, 30), "rrd": (80, 20), "checkpoint": (150, 30)}      # (bit flips, truncations)
SLOW = {"mcap": (2000, 300), "rrd": (1000, 200), "checkpoint": (2000, 300)}


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A real recording (both formats) and two real checkpoints (one with remeshing state)."""
    from cellenv.cli.run import run_scene
    d = tmp_path_factory.mktemp("fuzz")
    run_scene("migration", d / "run", steps=30, every=10, overrides=["level=2"], progress=False,
              handle_signals=False)
    sim = Simulation(preset("migration", level=2, mesh_motion="lagrangian", remesh=True, remesh_every=5))
    sim.step(12)
    assert len(sim.remesh_history) == 2
    sim.save_checkpoint(d / "remesh.npz")
    return {"mcap": d / "run" / "run.mcap", "rrd": d / "run" / "run.rrd",
            "checkpoint": [d / "run" / "checkpoint.npz", d / "remesh.npz"]}


def _same_trajectory(a, b, prefix=False) -> bool:
    if prefix:
        if not 0 < len(a) <= len(b):
            return False
        b_index = {int(k): i for i, k in enumerate(b.frame_index)}
        idx = [b_index.get(int(k)) for k in a.frame_index]
        if None in idx:
            return False
    else:
        if len(a) != len(b) or a.metadata != b.metadata or a.summary != b.summary:
            return False
        idx = list(range(len(b)))
    for i, j in enumerate(idx):
        for name in ("vertices", "faces", "tension", "velocities", "action"):
            x, y = getattr(a, name)[i], getattr(b, name)[j]
            if (x is None) != (y is None) or (x is not None and (x.shape != y.shape or not np.array_equal(x, y))):
                return False
        if not (a.time[i] == b.time[j] and a.step[i] == b.step[j] and np.array_equal(a.centroid[i], b.centroid[j])
                and (a.reward[i] == b.reward[j] or (np.isnan(a.reward[i]) and np.isnan(b.reward[j])))
                and a.diagnostics[i] == b.diagnostics[j]):
            return False
    return True


def _raw(frame):
    """The raw-state message of a hand-made frame."""
    from cellenv.recording import rawstate
    frame.faces = np.ascontiguousarray(frame.faces, dtype="<u4")
    return b"".join(bytes(b) for b in rawstate.encode(frame, include_faces=True))


def _cases(n_flips, n_cuts, size, seed):
    rng = np.random.default_rng(seed)
    for _ in range(n_flips):
        yield "flip", int(rng.integers(size)), int(rng.integers(8))
    for _ in range(n_cuts):
        yield "cut", int(rng.integers(1, size)), 0


def _mutate(data, case):
    kind, pos, bit = case
    if kind == "cut":
        return data[:pos]
    b = bytearray(data)
    b[pos] ^= 1 << bit
    return bytes(b)


def _fuzz(path, tmp_path, n_flips, n_cuts, seed, load, same, label=""):
    """Load every mutated copy of ``path`` with ``load``: each must raise RecordingFormatError or give
    data ``same`` as the original (a cut read with ``recover=True``: a bitwise prefix); returns the counts."""
    data = path.read_bytes()
    ref = load(path)
    counts = collections.Counter()
    target = tmp_path / f"fuzzed{path.suffix}"
    for case in _cases(n_flips, n_cuts, len(data), seed):
        target.write_bytes(_mutate(data, case))
        try:
            t = load(target)
        except RecordingFormatError:
            counts[f"{case[0]}: RecordingFormatError"] += 1
        else:
            assert same(t, ref), f"{case} loaded changed data silently"
            counts[f"{case[0]}: identical"] += 1
        if case[0] == "cut":
            try:
                t = load(target, recover=True)
            except RecordingFormatError:
                counts["cut, recover=True: RecordingFormatError"] += 1
            else:
                assert same(t, ref, prefix=True), f"{case}: recover=True gave frames that differ"
                counts["cut, recover=True: a bitwise prefix"] += 1
    print(f"\n{label}{path.name}: {dict(sorted(counts.items()))}")
    return counts


def _fuzz_recording(path, tmp_path, n_flips, n_cuts, seed):
    return _fuzz(path, tmp_path, n_flips, n_cuts, seed, load_trajectory, _same_trajectory)


@pytest.fixture(scope="module")
def population_files(tmp_path_factory):
    """A real population recording (a doublet of 42-vertex cells, both formats)."""
    from cellenv.recording import record_population_run
    from solver.population_presets import population_preset
    d = tmp_path_factory.mktemp("fuzz-pop")
    res = record_population_run(population_preset("doublet", level=1).build(), d / "run", steps=12, every=3,
                                backend="thread", preview_interval=0.0)
    assert res["failure"] is None
    return {"mcap": d / "run.mcap", "rrd": d / "run.rrd"}


def _same_population(a, b, prefix=False) -> bool:
    """Whether population trajectories ``a`` and ``b`` hold the same frames bitwise (``a`` a prefix of ``b``)."""
    if a.k != b.k:
        return False
    n = len(a)
    if prefix:
        if not 0 < n <= len(b) or not np.array_equal(a.step, b.step[:n]):
            return False
    elif n != len(b) or a.metadata != b.metadata or a.summary != b.summary:
        return False
    if not (np.array_equal(a.time, b.time[:n]) and np.array_equal(a.contact_forces, b.contact_forces[:n], equal_nan=True)
            and np.array_equal(a.contact_area, b.contact_area[:n], equal_nan=True)):
        return False
    for ca, cb in zip(a.cells, b.cells):
        for t in range(n):
            for name in ("vertices", "faces", "tension", "velocities"):
                x, y = getattr(ca, name)[t], getattr(cb, name)[t]
                if (x is None) != (y is None) or (x is not None and (x.shape != y.shape or not np.array_equal(x, y))):
                    return False
            if not np.array_equal(ca.centroid[t], cb.centroid[t]) or ca.diagnostics[t] != cb.diagnostics[t]:
                return False
    return True


def _fuzz_population(path, tmp_path, n_flips, n_cuts, seed):
    from cellenv.recording import load_population
    return _fuzz(path, tmp_path, n_flips, n_cuts, seed, load_population, _same_population, "population ")


#: (bit flips, truncations) of a population's files
POP_FAST = {"mcap": (60, 12), "rrd": (16, 4)}
POP_SLOW = {"mcap": (1000, 150), "rrd": (600, 100)}


@pytest.mark.parametrize("kind", ["mcap", "rrd"])
def test_fuzzed_population_recordings_load_identically_or_raise(population_files, tmp_path, kind):
    counts = _fuzz_population(population_files[kind], tmp_path, *POP_FAST[kind], seed=21)
    assert sum(counts.values()) >= sum(POP_FAST[kind])


def test_a_flipped_cell_position_in_an_rrd_fails_its_checksum(population_files, tmp_path):
    """One low mantissa bit flipped inside a cell's stored float32 positions decodes to other valid floats:
    only the cell's CRC-32 can refuse it.  The positions are found in the file where its LZ4 compression
    left their first 24 bytes as a literal run (copied verbatim when the chunk is decompressed)."""
    from cellenv.recording import load_population
    path = population_files["rrd"]
    data = path.read_bytes()
    ref = load_population(path)
    hits = collections.Counter()
    target = tmp_path / "flipped.rrd"
    for i, cell in enumerate(ref.cells):
        for t in range(len(ref)):
            at = data.find(cell.vertices[t].astype(np.float32).tobytes()[:24])
            if at < 0 or data.find(cell.vertices[t].astype(np.float32).tobytes()[:24], at + 1) >= 0:
                continue                                      # not stored verbatim, or not only there
            target.write_bytes(_mutate(data, ("flip", at + 4 * 4 + 1, 0)))      # y of vertex 1, a mantissa bit
            with pytest.raises(RecordingFormatError, match=f"cell {i} fails its checksum"):
                load_population(target)
            hits[i] += 1
            break                                             # one position block per cell
    assert set(hits) == {0, 1}, f"positions found uncompressed for cells {sorted(hits)} only"


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["mcap", "rrd"])
def test_many_fuzzed_population_recordings(population_files, tmp_path, kind):
    _fuzz_population(population_files[kind], tmp_path, *POP_SLOW[kind], seed=201)


def _state(sim):
    return (np.array(sim.vertices), sim.faces.copy(), sim.time, sim.step_count, sim.dt, sim.dt_history,
            sim.dt_summary, None if sim._v_prev is None else sim._v_prev.copy(), len(sim.remesh_history))


def _same_state(a, b) -> bool:
    for x, y in zip(a, b):
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if x is None or y is None or x.shape != y.shape or not np.array_equal(x, y):
                return False
        elif x != y:
            return False
    return True


def _fuzz_checkpoint(path, tmp_path, n_flips, n_cuts, seed):
    data = path.read_bytes()
    ref = Simulation.from_checkpoint(path)
    ref.step(3)
    ref_state = _state(ref)
    counts = collections.Counter()
    target = tmp_path / "fuzzed.npz"
    for case in _cases(n_flips, n_cuts, len(data), seed):
        target.write_bytes(_mutate(data, case))
        try:
            sim = Simulation.from_checkpoint(target)
        except CheckpointError:
            counts[f"{case[0]}: CheckpointError"] += 1
            continue
        sim.step(3)                                  # the continuation too, not only the header
        assert _same_state(_state(sim), ref_state), f"{case} loaded a changed state silently"
        counts[f"{case[0]}: identical"] += 1
    print(f"\n{path.name}: {dict(sorted(counts.items()))}")
    return counts


@pytest.mark.parametrize("kind", ["mcap", "rrd"])
def test_fuzzed_recordings_load_identically_or_raise(files, tmp_path, kind):
    counts = _fuzz_recording(files[kind], tmp_path, *FAST[kind], seed=11)
    assert sum(counts.values()) >= sum(FAST[kind])


@pytest.mark.parametrize("which", [0, 1], ids=["migration", "remeshing"])
def test_fuzzed_checkpoints_load_identically_or_raise(files, tmp_path, which):
    counts = _fuzz_checkpoint(files["checkpoint"][which], tmp_path, *FAST["checkpoint"], seed=12 + which)
    assert counts["flip: CheckpointError"] > 0


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["mcap", "rrd"])
def test_many_fuzzed_recordings(files, tmp_path, kind):
    _fuzz_recording(files[kind], tmp_path, *SLOW[kind], seed=101)


@pytest.mark.slow
@pytest.mark.parametrize("which", [0, 1], ids=["migration", "remeshing"])
def test_many_fuzzed_checkpoints(files, tmp_path, which):
    _fuzz_checkpoint(files["checkpoint"][which], tmp_path, *SLOW["checkpoint"], seed=102 + which)


def test_nan_frames_in_a_crafted_mcap_are_refused(tmp_path):
    """A hand-made MCAP (valid CRCs) whose raw state holds NaN: RecordingFormatError, not NaN data."""
    from mcap.writer import Writer

    from cellenv.recording import rawstate
    from cellenv.recording.frame import Frame
    from cellenv.recording.mcap_sink import STATE_TOPIC
    m = Simulation(preset("migration", level=1)).mesh
    for field in ("vertices", "tension", "centroid"):
        x = m.vertices.copy()
        tension = np.ones(len(x))
        centroid = np.zeros(3)
        {"vertices": x, "tension": tension, "centroid": centroid}[field][0] = np.nan
        frame = Frame(time=0.0, step=0, vertices=x, faces=m.faces, tension=tension, velocities=None,
                      centroid=centroid, action=None, reward=None, diagnostics={}, index=0, topology_id=0)
        p = tmp_path / f"nan-{field}.mcap"
        with open(p, "wb") as fh:
            w = Writer(fh, enable_data_crcs=True)
            w.start()
            sid = w.register_schema(rawstate.SCHEMA_NAME, "protobuf", rawstate.schema_data())
            cid = w.register_channel(STATE_TOPIC, "protobuf", sid)
            w.add_message(cid, 0, _raw(frame), 0)
            w.finish()
        with pytest.raises(RecordingFormatError, match=f"frame 0: {field} holds NaN"):
            load_trajectory(p)


@pytest.mark.parametrize("doc, needle", [("[1, 2]", "metadata.source = 'list'"), ("[" * 5000 + "]" * 5000, "nested"),
                                         ('{"source": {"stride": 0}}', "metadata.source.stride"),
                                         ('{"scene": 5}', "metadata.scene")])
def test_bad_metadata_documents_are_named(tmp_path, doc, needle):
    from mcap.writer import Writer

    from cellenv.recording import rawstate
    from cellenv.recording.frame import Frame
    from cellenv.recording.mcap_sink import STATE_TOPIC
    m = Simulation(preset("migration", level=1)).mesh
    frame = Frame(time=0.0, step=0, vertices=m.vertices, faces=m.faces, tension=None, velocities=None,
                  centroid=None, action=None, reward=None, diagnostics={"centroid": [0.0, 1.0]}, index=0,
                  topology_id=0)
    p = tmp_path / "meta.mcap"
    with open(p, "wb") as fh:
        w = Writer(fh, enable_data_crcs=True)
        w.start()
        key, text = ("document", doc) if doc.startswith("[") else (None, doc)
        if key:
            w.add_metadata("cellenv", {"source": doc})
        else:
            import json
            w.add_metadata("cellenv", {k: json.dumps(v) for k, v in json.loads(doc).items()})
        sid = w.register_schema(rawstate.SCHEMA_NAME, "protobuf", rawstate.schema_data())
        cid = w.register_channel(STATE_TOPIC, "protobuf", sid)
        w.add_message(cid, 0, _raw(frame), 0)
        w.finish()
    with pytest.raises(RecordingFormatError, match=needle.replace("[", r"\[")):
        load_trajectory(p)


def test_a_two_value_centroid_is_a_clear_error(tmp_path):
    from mcap.writer import Writer

    from cellenv.recording import rawstate
    from cellenv.recording.frame import Frame
    from cellenv.recording.mcap_sink import STATE_TOPIC
    m = Simulation(preset("migration", level=1)).mesh
    for centroid, diag in ((np.zeros(2), {}), (None, {"centroid": [0.0, 1.0]})):
        frame = Frame(time=0.0, step=0, vertices=m.vertices, faces=m.faces, tension=None, velocities=None,
                      centroid=centroid, action=None, reward=None, diagnostics=diag, index=0, topology_id=0)
        p = tmp_path / "c.mcap"
        with open(p, "wb") as fh:
            w = Writer(fh, enable_data_crcs=True)
            w.start()
            sid = w.register_schema(rawstate.SCHEMA_NAME, "protobuf", rawstate.schema_data())
            cid = w.register_channel(STATE_TOPIC, "protobuf", sid)
            w.add_message(cid, 0, _raw(frame), 0)
            w.finish()
        with pytest.raises(RecordingFormatError, match="centroid"):
            load_trajectory(p)


#: a .rrd (rerun-sdk 0.41) with one bit flipped (byte 35833, bit 0) that makes rerun's native reader
#: abort with SIGABRT: found once by the seeded search below and stored, because the search's own file
#: differs per run (timestamps) and a given 400 flips did not always include an aborting one.
ABORTING_RRD = Path(__file__).resolve().parent / "data" / "rerun-abort.rrd"


def test_an_rrd_file_that_aborts_rerun_is_a_clean_error(tmp_path):
    """A file that makes rerun's native reader abort (it panics on some corrupt Arrow buffers):
    load_trajectory raises RecordingFormatError naming the file instead of taking the process down."""
    target = tmp_path / "abort.rrd"
    target.write_bytes(ABORTING_RRD.read_bytes())
    with pytest.raises(RecordingFormatError, match="crashed") as exc:
        load_trajectory(target)
    assert str(exc.value).startswith(str(target)) and "SIGABRT" in str(exc.value)
    assert target.read_bytes() == ABORTING_RRD.read_bytes()          # the reader left the file alone


@pytest.mark.slow
def test_seeded_flips_of_a_fresh_rrd_that_abort_rerun_are_clean_errors(files, tmp_path):
    """The search that found ABORTING_RRD, on this run's own recording: every flip that crashes rerun's
    reader is reported as RecordingFormatError naming the file and the signal."""
    data = files["rrd"].read_bytes()
    rng = np.random.default_rng(5)
    target = tmp_path / "abort.rrd"
    crashes = 0
    for _ in range(400):
        target.write_bytes(_mutate(data, ("flip", int(rng.integers(len(data))), int(rng.integers(8)))))
        try:
            load_trajectory(target)
        except RecordingFormatError as e:
            if "crashed" in str(e):
                assert str(e).startswith(str(target)) and "SIGABRT" in str(e)
                crashes += 1
    print(f"{crashes} of 400 flips made rerun's reader abort")
