"""Read recordings back: ``load_trajectory(path)`` for ``.mcap`` and ``.rrd`` files.

The MCAP raw channel gives the recorded float64 state bitwise; a ``.rrd`` file gives float32
positions (what rerun stores) and the tension, without velocities.  Vertex and face counts
may change between frames, so per-vertex data come as lists of arrays; per-frame scalars as
arrays.  Nothing from a file is unpickled or evaluated: the readers parse MCAP records,
protobuf wire bytes, Arrow data and JSON only.
"""
from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import rawstate
from .errors import RecordingFormatError
from .metrics import mesh_geometry
from .protowire import WireError

MCAP_MAGIC = b"\x89MCAP0\r\n"
RRD_MAGIC = b"RRF"


@dataclass
class Trajectory:
    """A recording read back.  ``len(traj)`` frames; frame ``i`` is ``traj.vertices[i]`` etc."""

    path: Path
    format: str                                   # "mcap" or "rrd"
    metadata: dict
    time: np.ndarray                              # (T,)
    step: np.ndarray                              # (T,) int64
    vertices: list                                # T arrays (N_t, 3) float64
    faces: list                                   # T arrays (F_t, 3) int64 (shared while unchanged)
    tension: list                                 # T arrays (N_t,) or None
    velocities: list                              # T arrays (N_t, 3) or None (rrd: all None)
    centroid: np.ndarray                          # (T, 3)
    action: list                                  # T arrays or None
    reward: np.ndarray                            # (T,), NaN where none was recorded
    diagnostics: list                             # T dicts
    topology_id: np.ndarray                       # (T,) int; changes where the mesh was remeshed
    summary: dict = field(default_factory=dict)   # written on close (frames, failure); {} if killed
    recovered: bool = False                       # read from a torn file
    frame_index: np.ndarray | None = None
    regulator: list = field(default_factory=list)  # T arrays (N_t,) or None (Scene.regulator runs; rrd: all None)

    def __len__(self) -> int:
        return len(self.time)

    @property
    def scene(self):
        """The recorded :class:`solver.Scene` (``None`` if the metadata holds none)."""
        d = self.metadata.get("scene")
        if not d:
            return None
        import dataclasses

        import solver
        kinds = {f.name: f.default for f in dataclasses.fields(solver.Scene)}
        d = {k: (tuple(v) if isinstance(v, list) and isinstance(kinds.get(k), tuple) else v) for k, v in d.items()}
        return solver.Scene(**d)

    @property
    def failure(self):
        return self.summary.get("failure")

    @property
    def n_vertices(self) -> np.ndarray:
        return np.array([len(x) for x in self.vertices])

    def stacked(self, name: str = "vertices") -> np.ndarray:
        """A per-vertex quantity as one (T, N, ...) array; needs a constant vertex count."""
        arrs = getattr(self, name)
        if any(a is None for a in arrs):
            raise ValueError(f"{self.path}: {name} is missing from some frames")
        if len({a.shape for a in arrs}) > 1:
            raise ValueError(f"{self.path}: {name} changes shape between frames (remeshing); use the list")
        return np.stack(arrs)

    def distance_travelled(self) -> float:
        return float(np.linalg.norm(self.centroid[-1] - self.centroid[0])) if len(self) > 1 else 0.0

    def duration(self) -> float:
        return float(self.time[-1] - self.time[0]) if len(self) > 1 else 0.0


def sniff(path) -> str:
    """``"mcap"`` or ``"rrd"`` from the file's first bytes; clear errors otherwise."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such recording")
    if p.is_dir():
        raise RecordingFormatError(p, "is a directory, not a recording")
    with open(p, "rb") as f:
        head = f.read(8)
    if head == MCAP_MAGIC:
        return "mcap"
    if head[:3] == RRD_MAGIC:
        return "rrd"
    if not head:
        raise RecordingFormatError(p, "is empty (0 bytes): not an MCAP or rerun .rrd recording")
    raise RecordingFormatError(p, f"is not an MCAP or rerun .rrd recording (it starts with {head!r})")


def load_trajectory(path, *, recover: bool = False) -> Trajectory:
    """Read an ``.mcap`` or ``.rrd`` recording.

    A torn MCAP file (writer killed before it finished) raises :class:`RecordingFormatError`
    unless ``recover=True``, which reads every complete chunk (see :func:`.recovery.recover_mcap`
    to rewrite such a file).  A torn ``.rrd`` file loads as is."""
    kind = sniff(path)
    return _load_mcap(Path(path), recover) if kind == "mcap" else _load_rrd(Path(path))


# ------------------------------------------------------------------------------------------------
# MCAP
# ------------------------------------------------------------------------------------------------

def _mcap_records(p: Path, recover: bool):
    """(metadata dict, summary dict, [raw state bytes], {frame: metrics}, recovered)"""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    from mcap.stream_reader import StreamReader
    from mcap.records import Channel, Message, Metadata, Schema

    from .mcap_sink import METRICS_TOPIC, STATE_TOPIC

    meta, summary, states, metrics = {}, {}, [], {}
    channels: dict[int, Channel] = {}
    schemas: dict[int, Schema] = {}
    torn = False
    with open(p, "rb") as f:
        try:
            reader = make_reader(f)
            s = reader.get_summary()
            if s is None:
                raise McapError("no summary section")
            schemas.update(s.schemas)
            channels.update(s.channels)
            for m in reader.iter_metadata():
                _take_metadata(m.name, m.metadata, meta, summary)
            state_ids = _state_channels(p, channels, schemas)
            wanted = [channels[c].topic for c in state_ids] + [METRICS_TOPIC]
            for _, ch, msg in reader.iter_messages(topics=wanted, log_time_order=False):
                if ch.id in state_ids:
                    states.append(msg.data)
                elif ch.topic == METRICS_TOPIC:
                    _take_metrics(msg.data, metrics)
            return meta, summary, states, metrics, False
        except RecordingFormatError:
            raise
        except Exception as e:                      # torn or corrupt: no usable summary/index
            if not recover:
                raise RecordingFormatError(
                    p, f"is truncated or corrupt ({type(e).__name__}: {e}); it may come from a killed "
                       f"writer: load it with load_trajectory(path, recover=True) or rewrite it with "
                       f"cellenv.recording.recover_mcap") from None
            torn = True
    meta, summary, states, metrics = {}, {}, [], {}
    with open(p, "rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Metadata):
                    _take_metadata(rec.name, rec.metadata, meta, summary)
                elif isinstance(rec, Message):
                    ch = channels.get(rec.channel_id)
                    if ch is None:
                        continue
                    if ch.topic == STATE_TOPIC and schemas.get(ch.schema_id) is not None \
                            and schemas[ch.schema_id].name == rawstate.SCHEMA_NAME:
                        states.append(rec.data)
                    elif ch.topic == METRICS_TOPIC:
                        _take_metrics(rec.data, metrics)
        except Exception:
            pass                                     # the tear: keep what came before it
    if not states and not channels:
        raise RecordingFormatError(p, "holds no readable MCAP records")
    _state_channels(p, channels, schemas)
    return meta, summary, states, metrics, torn


def _state_channels(p, channels, schemas) -> set[int]:
    from .mcap_sink import STATE_TOPIC
    ids = {c.id for c in channels.values()
           if c.topic == STATE_TOPIC and c.schema_id in schemas and schemas[c.schema_id].name == rawstate.SCHEMA_NAME}
    if not ids:
        topics = sorted({c.topic for c in channels.values()}) or ["none"]
        raise RecordingFormatError(p, f"is an MCAP file but not a cellenv recording: no {STATE_TOPIC} channel "
                                      f"with schema {rawstate.SCHEMA_NAME} (topics: {', '.join(topics)})")
    return ids


def _take_metadata(name, values, meta, summary):
    if name == "cellenv":
        target = meta
    elif name == "cellenv.summary":
        target = summary
    else:
        return
    for k, v in values.items():
        try:
            target[k] = json.loads(v)
        except (json.JSONDecodeError, TypeError):
            target[k] = v


def _take_metrics(data, metrics):
    try:
        m = json.loads(bytes(data))
        metrics[int(m["frame"])] = m
    except (ValueError, KeyError, TypeError):
        pass


def _load_mcap(p: Path, recover: bool) -> Trajectory:
    meta, summary, states, metrics, torn = _mcap_records(p, recover)
    frames = []
    for i, raw in enumerate(states):
        try:
            frames.append(rawstate.decode(raw))
        except WireError as e:
            raise RecordingFormatError(p, f"raw-state message {i} is malformed: {e}") from None
    frames.sort(key=lambda fr: fr.index)
    faces, out_faces, centroids = None, [], []
    for fr in frames:
        if fr.faces is not None:
            faces = fr.faces
        elif faces is None:
            raise RecordingFormatError(p, f"frame {fr.index} has no faces and no earlier frame gave any")
        if len(faces) and faces.max() >= fr.n_vertices:
            raise RecordingFormatError(p, f"frame {fr.index}: faces index beyond its {fr.n_vertices} vertices")
        out_faces.append(faces)
        if fr.centroid is not None:
            c = fr.centroid
        elif fr.diagnostics.get("centroid") is not None:
            c = np.asarray(fr.diagnostics["centroid"], dtype=float)
        elif fr.index in metrics and metrics[fr.index].get("centroid_x") is not None:
            m = metrics[fr.index]
            c = np.array([m["centroid_x"], m["centroid_y"], m["centroid_z"]], dtype=float)
        else:
            c = mesh_geometry(fr.vertices, faces)[2]
        centroids.append(c)
    return Trajectory(
        path=p, format="mcap", metadata=meta, summary=summary, recovered=torn,
        time=np.array([fr.time for fr in frames], dtype=float), step=np.array([fr.step for fr in frames], dtype=np.int64),
        vertices=[fr.vertices for fr in frames], faces=out_faces, tension=[fr.tension for fr in frames],
        velocities=[fr.velocities for fr in frames], centroid=np.array(centroids).reshape(-1, 3),
        action=[fr.action for fr in frames],
        reward=np.array([math.nan if fr.reward is None else fr.reward for fr in frames], dtype=float),
        diagnostics=[fr.diagnostics for fr in frames], topology_id=np.array([fr.topology_id for fr in frames]),
        frame_index=np.array([fr.index for fr in frames], dtype=np.int64),
        regulator=[fr.regulator for fr in frames])


# ------------------------------------------------------------------------------------------------
# rerun .rrd
# ------------------------------------------------------------------------------------------------

def _list_rows(col, width: int | None):
    """A pyarrow list column as a list of numpy arrays (None for null rows)."""
    offsets = col.offsets.to_numpy()
    child = col.values
    if width:
        child = child.flatten()
    vals = child.to_numpy(zero_copy_only=False)
    w = width or 1
    valid = col.is_valid().to_numpy(zero_copy_only=False)
    out = []
    for i in range(len(col)):
        if not valid[i]:
            out.append(None)
            continue
        a = vals[offsets[i] * w:offsets[i + 1] * w]
        out.append(a.reshape(-1, width) if width else a)
    return out


def _load_rrd(p: Path) -> Trajectory:
    try:
        from rerun.chunk import RrdReader
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            store = RrdReader(str(p)).stream().collect()
            chunks = list(store.stream())
        legacy = any("legacy" in str(w.message).lower() or "footer" in str(w.message).lower() for w in caught)
    except Exception as e:
        raise RecordingFormatError(p, f"is not a readable rerun recording ({type(e).__name__}: {e})") from None
    rows: dict[int, dict] = {}
    meta: dict = {}
    for ch in chunks:
        rb = ch.to_record_batch()
        names = rb.schema.names
        ent = ch.entity_path
        if ent == "/cellenv/metadata" and "TextDocument:text" in names:
            for v in rb.column("TextDocument:text").to_pylist():
                if v:
                    try:
                        meta = json.loads(v[0])
                    except json.JSONDecodeError:
                        raise RecordingFormatError(p, "its metadata document is not JSON") from None
            continue
        if ch.is_static or "frame" not in names:
            continue
        frames = rb.column("frame").to_numpy(zero_copy_only=False)
        steps = rb.column("step").to_numpy(zero_copy_only=False) if "step" in names else None
        times = (rb.column("sim_time").cast("int64").to_numpy(zero_copy_only=False)
                 if "sim_time" in names else None)

        def put(key, values):
            for i, v in enumerate(values):
                if v is None:
                    continue
                r = rows.setdefault(int(frames[i]), {})
                r[key] = v
                if steps is not None:
                    r["step"] = int(steps[i])
                if times is not None:
                    r["time"] = times[i] * 1e-9
        if ent == "/world/cell":
            if "Mesh3D:vertex_positions" in names:
                put("vertices", _list_rows(rb.column("Mesh3D:vertex_positions"), 3))
            if "Mesh3D:triangle_indices" in names:
                put("faces", _list_rows(rb.column("Mesh3D:triangle_indices"), 3))
            if "tension" in names:
                put("tension", _list_rows(rb.column("tension"), None))
        elif ent == "/world/centroid" and "Points3D:positions" in names:
            put("centroid", _list_rows(rb.column("Points3D:positions"), 3))
        elif ent.startswith("/metrics/") and "Scalars:scalars" in names:
            put(ent[len("/metrics/"):], _list_rows(rb.column("Scalars:scalars"), None))
        elif ent == "/action" and "Scalars:scalars" in names:
            put("action", _list_rows(rb.column("Scalars:scalars"), None))
    if not meta and not rows:
        raise RecordingFormatError(p, "is a rerun recording but not a cellenv one (no cellenv/metadata, no world/cell)")
    order = sorted(k for k, r in rows.items() if "vertices" in r)
    if not order:
        raise RecordingFormatError(p, "holds no mesh frames (world/cell)")
    faces, topo, tid = None, [], -1
    out = {k: [] for k in ("vertices", "faces", "tension", "centroid", "action", "reward", "time", "step", "diag")}
    for k in order:
        r = rows[k]
        if "faces" in r:
            faces = r["faces"].astype(np.int64)
            tid += 1
        if faces is None:
            raise RecordingFormatError(p, f"frame {k} has no triangle indices and no earlier frame gave any")
        X = r["vertices"].astype(np.float64)
        out["vertices"].append(X)
        out["faces"].append(faces)
        topo.append(tid)
        out["tension"].append(None if "tension" not in r else r["tension"].astype(np.float64))
        out["centroid"].append(r["centroid"][0].astype(np.float64) if "centroid" in r else mesh_geometry(X, faces)[2])
        out["action"].append(None if "action" not in r else r["action"].astype(np.float64))
        out["reward"].append(float(r["reward"][0]) if "reward" in r else math.nan)
        out["time"].append(r.get("time", math.nan))
        out["step"].append(r.get("step", -1))
        out["diag"].append({name: float(r[name][0]) for name in ("volume", "area", "energy", "speed", "max_speed")
                            if name in r})
    return Trajectory(path=p, format="rrd", metadata=meta, recovered=legacy,
                      time=np.array(out["time"], dtype=float), step=np.array(out["step"], dtype=np.int64),
                      vertices=out["vertices"], faces=out["faces"], tension=out["tension"],
                      velocities=[None] * len(order), centroid=np.array(out["centroid"]).reshape(-1, 3),
                      action=out["action"], reward=np.array(out["reward"], dtype=float), diagnostics=out["diag"],
                      topology_id=np.array(topo), frame_index=np.array(order, dtype=np.int64),
                      regulator=[None] * len(order))
