"""The exact raw-state message ``cellenv.RawState`` (protobuf), its schema and its codec.

Every recorded frame is one ``cellenv.RawState``: float64 arrays stored as packed doubles, so
the MCAP channel ``/cell/state`` round-trips bitwise.  The same bytes travel from the
simulation to the background writer, which stores them unchanged.

Fields (proto3)::

    double  time = 1;              int64  step = 2;            uint64 frame = 3;
    uint32  n_vertices = 4;        uint32 topology_id = 5;
    repeated double  vertices = 6;     // N*3, row-major
    repeated fixed32 faces = 7;        // F*3; only on the first frame of each topology
    repeated double  tension = 8;      // N
    repeated double  velocities = 9;   // N*3
    repeated double  centroid = 10;    // 3
    repeated double  action = 11;      repeated fixed32 action_shape = 12;
    double  reward = 13;           bool has_reward = 14;
    string  diagnostics_json = 15; // a JSON object
    repeated double  regulator = 16;   // N: regulator concentration c (Scene.regulator runs only)
    repeated double  flow = 17;        // 15: external flow [U₀ (3), G row-major (9), x₀ (3)], when there is one
    string  walls_json = 18;       // the wall placement (a JSON list of wall configs), where it changed
    repeated fixed32 cell_offsets = 19; // k + 1: a population's cells as vertex ranges (population runs)
"""
from __future__ import annotations

import json
import math

import numpy as np

from . import protowire as pw
from .frame import Frame

SCHEMA_NAME = "cellenv.RawState"

_FIELDS = [  # name, number, type, repeated
    ("time", 1, "double", False), ("step", 2, "int64", False), ("frame", 3, "uint64", False),
    ("n_vertices", 4, "uint32", False), ("topology_id", 5, "uint32", False),
    ("vertices", 6, "double", True), ("faces", 7, "fixed32", True), ("tension", 8, "double", True),
    ("velocities", 9, "double", True), ("centroid", 10, "double", True), ("action", 11, "double", True),
    ("action_shape", 12, "fixed32", True), ("reward", 13, "double", False), ("has_reward", 14, "bool", False),
    ("diagnostics_json", 15, "string", False), ("regulator", 16, "double", True),
    ("flow", 17, "double", True), ("walls_json", 18, "string", False), ("cell_offsets", 19, "fixed32", True),
]


def schema_data() -> bytes:
    """The serialized ``FileDescriptorSet`` declaring ``cellenv.RawState`` (MCAP schema data)."""
    from google.protobuf import descriptor_pb2 as d

    types = {"double": d.FieldDescriptorProto.TYPE_DOUBLE, "int64": d.FieldDescriptorProto.TYPE_INT64,
             "uint64": d.FieldDescriptorProto.TYPE_UINT64, "uint32": d.FieldDescriptorProto.TYPE_UINT32,
             "fixed32": d.FieldDescriptorProto.TYPE_FIXED32, "bool": d.FieldDescriptorProto.TYPE_BOOL,
             "string": d.FieldDescriptorProto.TYPE_STRING}
    f = d.FileDescriptorProto(name="cellenv/RawState.proto", package="cellenv", syntax="proto3")
    m = f.message_type.add(name="RawState")
    for name, number, typ, repeated in _FIELDS:
        m.field.add(name=name, number=number, type=types[typ],
                    label=d.FieldDescriptorProto.LABEL_REPEATED if repeated else d.FieldDescriptorProto.LABEL_OPTIONAL)
    return d.FileDescriptorSet(file=[f]).SerializeToString()


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"diagnostics value of type {type(o).__name__} is not JSON-serializable")


def _packed(number: int, arr: np.ndarray, parts: list) -> None:
    if arr.size:
        parts.append(pw.packed_header(number, arr.nbytes))
        parts.append(memoryview(arr).cast("B"))


def encode(frame: Frame, *, include_faces: bool) -> list:
    """The message as a list of buffers (``b"".join`` them, or hand them to ``os.writev``).

    The arrays must already be C-contiguous little-endian float64 / uint32 (see
    :func:`.frame.as_vertex_array`, :func:`.frame.as_faces`).  The buffers of the arrays are
    referenced, not copied.
    """
    head = [pw.field_double(1, float(frame.time)), pw.field_varint(2, int(frame.step)),
            pw.field_varint(3, int(frame.index)), pw.field_varint(4, frame.n_vertices),
            pw.field_varint(5, int(frame.topology_id))]
    parts = [b"".join(head)]
    _packed(6, frame.vertices, parts)
    if include_faces and frame.faces is not None:
        _packed(7, frame.faces, parts)
    if frame.tension is not None:
        _packed(8, frame.tension, parts)
    if frame.velocities is not None:
        _packed(9, frame.velocities, parts)
    if frame.regulator is not None:
        _packed(16, frame.regulator, parts)
    tail = []
    if frame.centroid is not None:
        tail.append(pw.field_len(10, np.asarray(frame.centroid, "<f8").tobytes()))
    if frame.action is not None:
        a = np.asarray(frame.action, dtype="<f8")
        if a.size:
            tail.append(pw.field_len(11, a.tobytes()))
        if a.ndim:
            tail.append(pw.field_len(12, np.asarray(a.shape, "<u4").tobytes()))
    if frame.reward is not None:
        tail.append(pw.field_double(13, float(frame.reward)) + pw.field_varint(14, 1))
    if frame.diagnostics:
        tail.append(pw.field_string(15, json.dumps(frame.diagnostics, default=_json_default, allow_nan=True)))
    if frame.flow is not None:
        tail.append(pw.field_len(17, np.asarray(frame.flow, "<f8").tobytes()))
    if frame.walls is not None:
        tail.append(pw.field_string(18, json.dumps(frame.walls, allow_nan=False)))
    if frame.cell_offsets is not None:
        tail.append(pw.field_len(19, np.asarray(frame.cell_offsets, "<u4").tobytes()))
    if tail:
        parts.append(b"".join(tail))
    return parts


def decode(buf) -> Frame:
    """Parse one message (raises :class:`~.protowire.WireError` on malformed bytes).

    Arrays are read-only views of ``buf`` where possible (``faces`` as int64)."""
    vals: dict = {}
    for number, wt, value in pw.iter_fields(buf):
        vals[number] = (wt, value)

    def scalar(num, kind, default):
        if num not in vals:
            return default
        wt, v = vals[num]
        if kind == "double":
            if wt != pw.I64:
                raise pw.WireError(f"field {num} should be a double")
            return pw.as_double(v)
        if wt != pw.VARINT:
            raise pw.WireError(f"field {num} should be a varint")
        return pw.as_int64(v) if kind == "int64" else v

    def array(num, dtype):
        if num not in vals:
            return None
        wt, v = vals[num]
        if wt != pw.LEN:
            raise pw.WireError(f"field {num} should be a packed array")
        dt = np.dtype(dtype)
        if len(v) % dt.itemsize:
            raise pw.WireError(f"field {num}: {len(v)} bytes is not a whole number of {dt} values")
        return np.frombuffer(v, dtype=dt)

    n = scalar(4, "uint", 0)
    x = array(6, "<f8")
    x = np.empty((0, 3)) if x is None else x
    if x.size != 3 * n:
        raise pw.WireError(f"{x.size} vertex coordinates for n_vertices = {n}")
    x = x.reshape(n, 3)
    faces = array(7, "<u4")
    if faces is not None:
        if faces.size % 3:
            raise pw.WireError("face index count is not a multiple of 3")
        faces = faces.reshape(-1, 3).astype(np.int64)
        if faces.size and faces.max() >= n:
            raise pw.WireError("a face indexes a vertex beyond n_vertices")
    tension = array(8, "<f8")
    if tension is not None and tension.size != n:
        raise pw.WireError(f"{tension.size} tension values for {n} vertices")
    vel = array(9, "<f8")
    if vel is not None:
        if vel.size != 3 * n:
            raise pw.WireError(f"{vel.size} velocity components for {n} vertices")
        vel = vel.reshape(n, 3)
    regulator = array(16, "<f8")
    if regulator is not None and regulator.size != n:
        raise pw.WireError(f"{regulator.size} regulator values for {n} vertices")
    centroid = array(10, "<f8")
    flow = array(17, "<f8")
    if flow is not None and flow.size != 15:
        raise pw.WireError(f"{flow.size} flow values: a flow is 15 (U₀, G, x₀)")
    action = array(11, "<f8")
    shape = array(12, "<u4")
    if shape is not None:
        action = (np.empty(0) if action is None else action)
        if int(np.prod(shape)) != action.size:
            raise pw.WireError(f"action of {action.size} values does not fit its shape {tuple(shape)}")
        action = action.reshape(tuple(int(s) for s in shape))
    elif action is not None:
        if action.size != 1:
            raise pw.WireError("a scalar action must hold exactly one value")
        action = action.reshape(())
    reward = scalar(13, "double", math.nan) if scalar(14, "uint", 0) else None
    diagnostics = {}
    if 15 in vals:
        try:
            diagnostics = json.loads(bytes(vals[15][1]).decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise pw.WireError(f"diagnostics_json is not JSON: {e}")
        if not isinstance(diagnostics, dict):
            raise pw.WireError("diagnostics_json is not a JSON object")
    walls = None
    if 18 in vals:
        try:
            walls = json.loads(bytes(vals[18][1]).decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise pw.WireError(f"walls_json is not JSON: {e}")
        if not isinstance(walls, list) or not all(isinstance(w, dict) for w in walls):
            raise pw.WireError("walls_json is not a JSON list of wall configs")
    offsets = array(19, "<u4")
    if offsets is not None:
        offsets = offsets.astype(np.int64)
        if len(offsets) < 2 or offsets[0] != 0 or offsets[-1] != n or (np.diff(offsets) <= 0).any():
            raise pw.WireError(f"cell_offsets {offsets.tolist()[:8]} are not increasing vertex ranges from 0 to {n}")
    return Frame(time=scalar(1, "double", 0.0), step=scalar(2, "int64", 0), vertices=x, faces=faces,
                 tension=tension, velocities=vel, centroid=centroid, action=action, reward=reward,
                 diagnostics=diagnostics, index=scalar(3, "uint", 0), topology_id=scalar(5, "uint", 0),
                 regulator=regulator, flow=flow, walls=walls, cell_offsets=offsets)
