"""Read recordings back: ``load_trajectory(path)`` for ``.mcap`` and ``.rrd`` files.

The MCAP raw channel gives the recorded float64 state bitwise; a ``.rrd`` file gives float32
positions (what rerun stores), the tension and the regulator, without velocities.  Both give the
external flow exactly (``traj.flow``, (T, 15) [U₀, G, x₀]; ``flow_drift``, ``flow_gradient``,
``flow_origin``, ``flow_velocity(i, points)``); a ``.rrd`` file holds it from the preview frame
where it was logged on.  Vertex and face counts
may change between frames, so per-vertex data come as lists of arrays; per-frame scalars as
arrays.  Nothing from a file is unpickled or evaluated: the readers parse MCAP records,
protobuf wire bytes, Arrow data and JSON only.
"""
from __future__ import annotations

import json
import math
import struct
import warnings
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import rawstate
from .errors import RecordingFormatError
from .limits import check_mcap_sizes
from .metadata import check_metadata, parse_value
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
    regulator: list = field(default_factory=list)  # T arrays (N_t,) or None (Scene.regulator runs; rrd: float32 values)
    flow: np.ndarray | None = None                # (T, 15) [U₀, G row-major, x₀] of u_e; NaN rows: no flow
    walls: list = field(default_factory=list)     # T tuples of solver walls (shared while unchanged)
    cell_offsets: list = field(default_factory=list)  # a population's frames: T arrays (k + 1,); else empty

    def __post_init__(self):
        if self.flow is None:
            self.flow = np.full((len(self.time), 15), np.nan)

    def __len__(self) -> int:
        return len(self.time)

    # -- the external flow u_e(x) = U₀ + G (x − x₀) (FlowNavigation, Scene.flow runs) -----------
    @property
    def has_flow(self) -> np.ndarray:
        """(T,) bool: frames that carry an external flow."""
        return np.isfinite(self.flow).all(axis=1)

    @property
    def flow_drift(self) -> np.ndarray:
        """(T, 3) U₀ [l/τ] (NaN where a frame has no flow)."""
        return self.flow[:, :3]

    @property
    def flow_gradient(self) -> np.ndarray:
        """(T, 3, 3) G [1/τ] (NaN where a frame has no flow)."""
        return self.flow[:, 3:12].reshape(-1, 3, 3)

    @property
    def flow_origin(self) -> np.ndarray:
        """(T, 3) x₀ [l] (NaN where a frame has no flow)."""
        return self.flow[:, 12:15]

    def flow_velocity(self, frame: int, points) -> np.ndarray:
        """u_e (k, 3) [l/τ] of frame ``frame`` at ``points`` (k, 3) [l], computed as the solver's
        ``LinearFlow.velocity`` does; a ValueError if that frame carries no flow."""
        from .arrows import flow_velocity
        if not self.has_flow[frame]:
            raise ValueError(f"{self.path}: frame {frame} carries no external flow")
        return flow_velocity(self.flow[frame], np.atleast_2d(points))

    @property
    def scene(self):
        """The recorded :class:`solver.Scene` (``None`` if the metadata holds none)."""
        d = self.metadata.get("scene")
        if not d:
            return None
        import dataclasses

        import solver
        kinds = {f.name: f.default for f in dataclasses.fields(solver.Scene)}
        if not isinstance(d, dict):
            raise RecordingFormatError(self.path, f"metadata.scene is a {type(d).__name__}: allowed is an object")
        unknown = sorted(set(d) - set(kinds))
        if unknown:
            raise RecordingFormatError(self.path, f"metadata.scene.{unknown[0]} is not a Scene field")
        d = {k: (tuple(v) if isinstance(v, list) and isinstance(kinds.get(k), tuple) else v) for k, v in d.items()}
        try:
            return solver.Scene(**d)
        except (TypeError, ValueError) as e:
            raise RecordingFormatError(self.path, f"metadata.scene is not a valid scene: {e}") from None

    @property
    def wall_forces(self) -> np.ndarray:
        """(T, n_walls, 3) force [Γ₀ l] the cell exerted on each wall, from the frames' diagnostics (NaN
        where a frame has none; an MCAP file holds them every frame, a ``.rrd`` file their magnitudes only,
        see :meth:`wall_series`)."""
        n = max((len(w) for w in self.walls), default=0)
        out = np.full((len(self), n, 3), np.nan)
        for i, d in enumerate(self.diagnostics):
            f = d.get("wall_forces") if isinstance(d, dict) else None
            if f is not None:
                a = np.asarray(f, dtype=float).reshape(-1, 3)[:n]
                out[i, :len(a)] = a
        return out

    def wall_series(self, name: str = "contact_area") -> np.ndarray:
        """(T, n_walls) of ``contact_area`` [l²] or ``force`` (|F| [Γ₀ l]) per wall (NaN where missing)."""
        if name not in ("contact_area", "force"):
            raise ValueError(f"wall_series name {name!r} is invalid: allowed are 'contact_area', 'force'")
        n = max((len(w) for w in self.walls), default=0)
        out = np.full((len(self), n), np.nan)
        for i, d in enumerate(self.diagnostics):
            if not isinstance(d, dict):
                continue
            if name == "contact_area" and d.get("contact_area") is not None:
                a = np.asarray(d["contact_area"], dtype=float).reshape(-1)[:n]
                out[i, :len(a)] = a
            elif name == "force" and d.get("wall_forces") is not None:
                a = np.linalg.norm(np.asarray(d["wall_forces"], dtype=float).reshape(-1, 3), axis=1)[:n]
                out[i, :len(a)] = a
            else:
                for j in range(n):
                    key = f"wall_{'force' if name == 'force' else 'contact_area'}_{j}"
                    if key in d:
                        out[i, j] = d[key]
        return out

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


def _not_population(p, meta, population: bool) -> None:
    pop = meta.get("population") if isinstance(meta, dict) else None
    if pop and not population:
        k = pop.get("k") if isinstance(pop, dict) else "?"
        raise RecordingFormatError(p, f"is a population recording ({k} cells): read it with "
                                      f"cellenv.recording.load_population (a list of per-cell trajectories)")


def load_trajectory(path, *, recover: bool = False) -> Trajectory:
    """Read an ``.mcap`` or ``.rrd`` recording.

    A torn MCAP file (writer killed before it finished) raises :class:`RecordingFormatError`
    unless ``recover=True``, which reads every complete chunk (see :func:`.recovery.recover_mcap`
    to rewrite such a file).  An ``.rrd`` file is parsed in a child process (rerun's reader
    aborts on some corrupt files; :mod:`.rrd_reader`); one without its footer (writer killed
    between messages) loads as is, one torn mid-message needs ``recover=True``, which reads the
    complete messages before the tear."""
    kind = sniff(path)
    return _load_mcap(Path(path), recover) if kind == "mcap" else _load_rrd(Path(path), recover)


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
        check_mcap_sizes(p, f)                   # before anything is inflated (also for recover)
        try:
            _verify_mcap_crcs(f)
            reader = make_reader(f, validate_crcs=True)
            s = reader.get_summary()
            if s is None:
                raise McapError("no summary section")
            schemas.update(s.schemas)
            channels.update(s.channels)
            for m in reader.iter_metadata():
                _take_metadata(p, m.name, m.metadata, meta, summary)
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
        except MemoryError:
            raise _out_of_memory(p) from None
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
            for rec in StreamReader(f, skip_magic=False, validate_crcs=True).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Metadata):
                    _take_metadata(p, rec.name, rec.metadata, meta, summary)
                elif isinstance(rec, Message):
                    ch = channels.get(rec.channel_id)
                    if ch is None:
                        continue
                    if ch.topic == STATE_TOPIC and schemas.get(ch.schema_id) is not None \
                            and schemas[ch.schema_id].name == rawstate.SCHEMA_NAME:
                        states.append(rec.data)
                    elif ch.topic == METRICS_TOPIC:
                        _take_metrics(rec.data, metrics)
        except RecordingFormatError:
            raise
        except MemoryError:
            raise _out_of_memory(p) from None
        except Exception:
            pass                                     # the tear (or a bad CRC): keep what came before it
    if not states and not channels:
        raise RecordingFormatError(p, "holds no readable MCAP records")
    _state_channels(p, channels, schemas)
    return meta, summary, states, metrics, torn


def _walls_per_frame(p, changes, meta) -> list:
    """T tuples of walls: the metadata scene's walls, replaced by each frame's placement change
    (``changes``: per frame a list of wall configs, or None where unchanged)."""
    from solver.walls.shapes import wall_from_config
    scene = meta.get("scene") if isinstance(meta, dict) else None
    current = (scene or {}).get("walls") if isinstance(scene, dict) else None
    out, walls = [], None

    def build(cfgs, where):
        if not isinstance(cfgs, list):
            raise RecordingFormatError(p, f"{where} is a {type(cfgs).__name__}: allowed is a list of wall configs")
        try:
            return tuple(wall_from_config(c, f"{where}[{k}]") for k, c in enumerate(cfgs))
        except (ValueError, TypeError) as e:
            raise RecordingFormatError(p, f"{where} is not a valid wall placement: {e}") from None

    walls = build(current, "metadata.scene.walls") if current else ()
    for i, cfg in enumerate(changes):
        if cfg is not None:
            walls = build(cfg, f"frame {i}: walls")
        out.append(walls)
    return out


def _out_of_memory(p) -> RecordingFormatError:
    return RecordingFormatError(p, "needs more memory than this process may use (MemoryError while reading "
                                   "it): the file is not known to be corrupt; read it with more memory")


class McapCrcError(ValueError):
    """A CRC stored in an MCAP file does not match its bytes."""


def _crc32(f, start: int, end: int) -> int:
    f.seek(start)
    crc, left = 0, end - start
    while left > 0:
        block = f.read(min(left, 1 << 20))
        if not block:
            break
        crc = zlib.crc32(block, crc)
        left -= len(block)
    return crc


def _verify_mcap_crcs(f) -> None:
    """Check the data-section CRC (DataEnd) and the summary CRC (Footer) where the writer stored
    them (0: not computed); the chunk CRCs are checked by the reader (``validate_crcs``)."""
    size = f.seek(0, 2)
    tail = 1 + 8 + 8 + 8 + 4 + len(MCAP_MAGIC)
    if size < len(MCAP_MAGIC) + tail:
        raise McapCrcError("too short for an MCAP file with a footer")
    f.seek(size - tail)
    op, _, summary_start, _, summary_crc = struct.unpack("<BQQQI", f.read(tail - len(MCAP_MAGIC)))
    if op != 0x02 or f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
        raise McapCrcError("no MCAP footer at the end of the file")
    if summary_start > size - tail or (summary_start and summary_start < len(MCAP_MAGIC) + 13):
        raise McapCrcError(f"the footer's summary start {summary_start} lies outside the file")
    if summary_crc and _crc32(f, summary_start, size - len(MCAP_MAGIC) - 4) != summary_crc:
        raise McapCrcError("the summary section fails its CRC")
    if summary_start:
        f.seek(summary_start - 13)
        op, length, data_crc = struct.unpack("<BQI", f.read(13))
        if op == 0x0F and length == 4 and data_crc and _crc32(f, 0, summary_start - 13) != data_crc:
            raise McapCrcError("the data section fails its CRC")
    f.seek(0)


def _state_channels(p, channels, schemas) -> set[int]:
    from .mcap_sink import STATE_TOPIC
    ids = {c.id for c in channels.values()
           if c.topic == STATE_TOPIC and c.schema_id in schemas and schemas[c.schema_id].name == rawstate.SCHEMA_NAME}
    if not ids:
        topics = sorted({c.topic for c in channels.values()}) or ["none"]
        raise RecordingFormatError(p, f"is an MCAP file but not a cellenv recording: no {STATE_TOPIC} channel "
                                      f"with schema {rawstate.SCHEMA_NAME} (topics: {', '.join(topics)})")
    return ids


def _take_metadata(p, name, values, meta, summary):
    if name == "cellenv":
        target = meta
    elif name == "cellenv.summary":
        target = summary
    else:
        return
    for k, v in values.items():
        target[k] = parse_value(p, name, k, v)


def _take_metrics(data, metrics):
    try:
        m = json.loads(bytes(data))
        metrics[int(m["frame"])] = m
    except (ValueError, KeyError, TypeError, RecursionError, OverflowError):
        pass


def _finite(p, i, name, a):
    if a is not None and not np.isfinite(a).all():
        raise RecordingFormatError(p, f"frame {i}: {name} holds NaN or inf (a recording holds finite values "
                                      f"only: the file is corrupt or was not written by cellenv)")


def _check_frame(p, i, fr):
    """Finite values and consistent shapes in one decoded raw-state frame."""
    for name in ("vertices", "tension", "velocities", "action", "regulator", "flow"):
        _finite(p, i, name, getattr(fr, name))
    if not math.isfinite(fr.time):
        raise RecordingFormatError(p, f"frame {i}: time = {fr.time} is not finite")
    if fr.reward is not None and not math.isfinite(fr.reward):
        raise RecordingFormatError(p, f"frame {i}: reward = {fr.reward} is not finite")
    if fr.centroid is not None:
        if fr.centroid.shape != (3,):
            raise RecordingFormatError(p, f"frame {i}: centroid has {fr.centroid.size} values: allowed are 3")
        _finite(p, i, "centroid", fr.centroid)
    try:
        from solver.schema import AnyJSON, SchemaError, check
        check(fr.diagnostics, AnyJSON(max_items=100_000), f"frame {i}: diagnostics")
    except SchemaError as e:
        raise RecordingFormatError(p, str(e)) from None


def _diagnostic_centroid(p, i, value):
    try:
        c = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        c = None
    if c is None or c.shape != (3,) or not np.isfinite(c).all():
        raise RecordingFormatError(p, f"frame {i}: diagnostics centroid = {value!r:.60} is invalid: allowed are "
                                      f"3 finite numbers")
    return c


def _load_mcap(p: Path, recover: bool, population: bool = False) -> Trajectory:
    meta, summary, states, metrics, torn = _mcap_records(p, recover)
    check_metadata(p, meta, summary)
    _not_population(p, meta, population)
    frames = []
    for i, raw in enumerate(states):
        try:
            fr = rawstate.decode(raw)
        except (WireError, RecursionError, ValueError, OverflowError) as e:
            raise RecordingFormatError(p, f"raw-state message {i} is malformed: {type(e).__name__}: {e}") from None
        _check_frame(p, i, fr)
        frames.append(fr)
    if len({fr.index for fr in frames}) != len(frames):
        raise RecordingFormatError(p, "two raw-state messages carry the same frame index")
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
            c = _diagnostic_centroid(p, fr.index, fr.diagnostics["centroid"])
        elif fr.index in metrics and metrics[fr.index].get("centroid_x") is not None:
            m = metrics[fr.index]
            c = _diagnostic_centroid(p, fr.index, [m.get("centroid_x"), m.get("centroid_y"), m.get("centroid_z")])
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
        regulator=[fr.regulator for fr in frames],
        flow=np.array([np.full(15, np.nan) if fr.flow is None else fr.flow for fr in frames],
                      dtype=float).reshape(-1, 15),
        walls=_walls_per_frame(p, [fr.walls for fr in frames], meta),
        cell_offsets=[fr.cell_offsets for fr in frames] if population else [])


# ------------------------------------------------------------------------------------------------
# rerun .rrd
# ------------------------------------------------------------------------------------------------

def _load_rrd(p: Path, recover: bool = False) -> Trajectory:
    from .integrity import faces_checksum, frame_checksum, text_checksum
    from .rrd_reader import read_rrd
    (meta_text, meta_sum), rows, legacy, salvaged_at = read_rrd(p, recover=recover)
    meta = {}
    if meta_text is not None:
        if meta_sum is not None and float(meta_sum) != text_checksum(meta_text):
            raise RecordingFormatError(p, "its metadata document fails its checksum: the file is corrupt")
        meta = parse_value(p, "metadata", "document", meta_text)
        if not isinstance(meta, dict):
            raise RecordingFormatError(p, f"its metadata document is a {type(meta).__name__}, not a JSON object")
        check_metadata(p, meta)
        _not_population(p, meta, False)
    if not meta and not rows:
        raise RecordingFormatError(p, "is a rerun recording but not a cellenv one (no cellenv/metadata, no world/cell)")
    if meta_text is None:                      # the recorder logs it before any frame: a corrupt chunk lost it
        raise RecordingFormatError(p, "holds frames but no cellenv/metadata document: the file is corrupt")
    order = sorted(k for k, r in rows.items() if "vertices" in r)
    if not order:
        raise RecordingFormatError(p, "holds no mesh frames (world/cell)")
    faces, topo, tid, kept = None, [], -1, []
    out = {k: [] for k in ("vertices", "faces", "tension", "centroid", "action", "reward", "time", "step", "diag",
                           "regulator", "flow", "walls")}
    flow = None                                # the latest flow logged (world/flow holds it from then on)
    wall_changes = sorted(k for k, r in rows.items() if "walls_json" in r)
    walls_at, pending_walls = [], list(wall_changes)
    for k in order:
        cfg = None
        while pending_walls and pending_walls[0] <= k:       # logged at a frame without a mesh: applies from here
            w = pending_walls.pop(0)
            try:
                cfg = json.loads(np.asarray(rows[w]["walls_json"], dtype=np.uint8).tobytes().decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError) as e:
                raise RecordingFormatError(p, f"frame {w}: its walls_json is not JSON ({e})") from None
        walls_at.append(cfg)
        r = rows[k]
        if "faces" in r:
            f = r["faces"]
            if f.ndim != 2 or f.shape[1] != 3 or f.dtype.kind not in "ui":
                raise RecordingFormatError(p, f"frame {k}: its triangle indices are not an (F, 3) integer array")
            if "faces_checksum" in r and float(r["faces_checksum"].reshape(-1)[0]) != faces_checksum(f):
                raise RecordingFormatError(p, f"frame {k}: its triangle indices fail their checksum (corrupt file)")
            faces = f.astype(np.int64)
            tid += 1
        if faces is None:
            if salvaged_at is not None:
                continue                       # a torn file: frames whose triangles were cut away
            raise RecordingFormatError(p, f"frame {k} has no triangle indices and no earlier frame gave any")
        X32 = r["vertices"]
        if X32.ndim != 2 or X32.shape[1] != 3 or X32.dtype != np.float32:
            raise RecordingFormatError(p, f"frame {k}: its vertex positions are not an (N, 3) float32 array")
        if len(faces) and (faces.min() < 0 or faces.max() >= len(X32)):
            raise RecordingFormatError(p, f"frame {k}: faces index beyond its {len(X32)} vertices")
        t32 = r.get("tension")
        reg32 = r.get("regulator")
        if "flow" in r:
            flow = np.asarray(r["flow"], dtype=np.float64).reshape(-1)
            if flow.shape != (15,) or not np.isfinite(flow).all():
                raise RecordingFormatError(p, f"frame {k}: its flow is not 15 finite numbers (U₀, G, x₀)")
        c32 = r["centroid"][0] if "centroid" in r and len(r["centroid"]) else None
        scalars = {n[2:]: float(v.reshape(-1)[0]) for n, v in r.items() if n.startswith("m:") and v.size}
        action = r.get("action")
        if "checksum" in r:
            stored = float(r["checksum"].reshape(-1)[0])
            if c32 is None or stored != frame_checksum(k, r.get("step", -1), r.get("time_ns", -1), X32, t32, c32,
                                                       scalars, action):
                raise RecordingFormatError(p, f"frame {k} fails its checksum: the file is corrupt")
        if t32 is not None and t32.shape != (len(X32),):
            raise RecordingFormatError(p, f"frame {k}: {t32.size} tension values for {len(X32)} vertices")
        if reg32 is not None and (reg32.shape != (len(X32),) or not np.isfinite(reg32).all()):
            raise RecordingFormatError(p, f"frame {k}: its regulator is not {len(X32)} finite values")
        X = X32.astype(np.float64)
        for name, a in (("vertices", X), ("tension", t32), ("centroid", c32), ("action", action)):
            if a is not None and not np.isfinite(a).all():
                raise RecordingFormatError(p, f"frame {k}: {name} holds NaN or inf (the file is corrupt)")
        kept.append(k)
        out["walls"].append(walls_at[-1])
        out["vertices"].append(X)
        out["faces"].append(faces)
        topo.append(tid)
        out["tension"].append(None if t32 is None else t32.astype(np.float64))
        out["regulator"].append(None if reg32 is None else reg32.astype(np.float64))
        out["flow"].append(np.full(15, np.nan) if flow is None else flow)
        out["centroid"].append(c32.astype(np.float64) if c32 is not None else mesh_geometry(X, faces)[2])
        out["action"].append(None if action is None else action.astype(np.float64))
        out["reward"].append(scalars.get("reward", math.nan))
        out["time"].append(r["time_ns"] * 1e-9 if "time_ns" in r else math.nan)
        out["step"].append(r.get("step", -1))
        out["diag"].append({name: scalars[name] for name in ("volume", "area", "energy", "speed", "max_speed")
                            if name in scalars})
        out["diag"][-1].update({f"wall_{n.split('/')[1]}_{n.split('/')[2]}": float(v.reshape(-1)[0])
                                for n, v in r.items() if n.startswith("w:") and v.size})
    if not kept:
        raise RecordingFormatError(p, "holds no complete mesh frame before the tear")
    return Trajectory(path=p, format="rrd", metadata=meta, recovered=legacy or salvaged_at is not None,
                      time=np.array(out["time"], dtype=float), step=np.array(out["step"], dtype=np.int64),
                      vertices=out["vertices"], faces=out["faces"], tension=out["tension"],
                      velocities=[None] * len(out["vertices"]), centroid=np.array(out["centroid"]).reshape(-1, 3),
                      action=out["action"], reward=np.array(out["reward"], dtype=float), diagnostics=out["diag"],
                      topology_id=np.array(topo), frame_index=np.array(kept, dtype=np.int64),
                      regulator=out["regulator"], flow=np.array(out["flow"], dtype=float).reshape(-1, 15),
                      walls=_walls_per_frame(p, out["walls"], meta))
