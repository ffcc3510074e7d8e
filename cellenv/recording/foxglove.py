"""Foxglove 3D-scene messages (``foxglove.SceneUpdate``, ``foxglove.FrameTransform``) as wire bytes.

The schemas (``FileDescriptorSet``s) come from ``foxglove-schemas-protobuf``; the messages
are laid out directly with numpy (:mod:`.protowire`) because the object API costs
milliseconds per 2562-vertex mesh.  Tests decode the bytes with the generated classes.

Scene layout written per frame (all in frame ``world``): entity ``membrane`` (a triangle list
coloured by tension, the colour map of :mod:`.colormap`), entity ``velocity`` (one
``ArrowPrimitive`` with a head per sampled vertex, lengths as in :mod:`.arrows`), entity ``path``
(the centroid's path as a line strip), entity ``centroid`` (a small sphere) and, when the
recording knows one, entity ``target`` (a green sphere of the target's radius labelled "target",
a billboard text on the target itself), entity ``flow``
(teal arrows of the external flow around the cell, when the run has one), entity ``target_shape`` (a
translucent violet ghost of ShapeControl-v0's target shape, in frame ``cell``); a transform
``world`` → ``cell`` at the centroid lets the 3D panel follow the cell.  Walls go on a topic of their
own (:func:`walls_update`: entities ``wall/<i>``, written when they change).  A population (k cells in
contact) draws each cell as its own entity ``cells/<i>`` (frame ``world``, rerun's ``world/cells/<i>``:
a triangle list of that cell's vertices and local triangles, coloured on the recording's one range)
instead of ``membrane``; its centroid and path are the population's.
"""
from __future__ import annotations

import numpy as np

from . import protowire as pw

SCENE_UPDATE = "foxglove.SceneUpdate"
FRAME_TRANSFORM = "foxglove.FrameTransform"

_POINT = np.dtype([("t", "u1"), ("n", "u1"), ("tx", "u1"), ("x", "<f8"), ("ty", "u1"), ("y", "<f8"),
                   ("tz", "u1"), ("z", "<f8")])                     # one `repeated Point3 points` item
_COLOR = np.dtype([("t", "u1"), ("n", "u1"), ("tr", "u1"), ("r", "<f8"), ("tg", "u1"), ("g", "<f8"),
                   ("tb", "u1"), ("b", "<f8"), ("ta", "u1"), ("a", "<f8")])
_POSE = pw.field_len(2, pw.field_double(4, 1.0))                   # Pose{orientation: {w: 1}}


def schema_data(full_name: str) -> bytes:
    """``FileDescriptorSet`` for a foxglove message, with its dependencies first."""
    from google.protobuf import descriptor_pb2
    if full_name == SCENE_UPDATE:
        from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate as cls
    elif full_name == FRAME_TRANSFORM:
        from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform as cls
    else:
        raise KeyError(full_name)
    seen, files = set(), []

    def visit(fd):
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            visit(dep)
        p = descriptor_pb2.FileDescriptorProto()
        fd.CopyToProto(p)
        files.append(p)

    visit(cls.DESCRIPTOR.file)
    return descriptor_pb2.FileDescriptorSet(file=files).SerializeToString()


def _timestamp(ns: int) -> bytes:
    s, n = divmod(int(ns), 1_000_000_000)
    return (pw.field_varint(1, s) if s else b"") + (pw.field_varint(2, n) if n else b"")


def _points(number: int, X: np.ndarray) -> bytes:
    a = np.empty(len(X), _POINT)
    a["t"], a["n"], a["tx"], a["ty"], a["tz"] = (number << 3) | 2, 27, 0x09, 0x11, 0x19
    a["x"], a["y"], a["z"] = X[:, 0], X[:, 1], X[:, 2]
    return a.tobytes()


class ColorTable:
    """Per-vertex colour items (``repeated Color colors = 4``) for 256 colormap levels."""

    def __init__(self, rgb: np.ndarray, number: int = 4):
        t = np.empty(len(rgb), _COLOR)
        t["t"], t["n"], t["tr"], t["tg"], t["tb"], t["ta"] = (number << 3) | 2, 36, 0x09, 0x11, 0x19, 0x21
        t["r"], t["g"], t["b"], t["a"] = rgb[:, 0], rgb[:, 1], rgb[:, 2], 1.0
        self.items = t
        self._rows = t.view(np.uint8).reshape(len(rgb), _COLOR.itemsize)

    def encode(self, levels: np.ndarray) -> bytes:
        return np.take(self._rows, levels, axis=0).tobytes()      # a byte-row gather: ~20x a record gather


def _color(r, g, b, a=1.0) -> bytes:
    return b"".join(pw.field_double(i + 1, c) for i, c in enumerate((r, g, b, a)) if c)


def _entity(entity_id: str, ts: bytes, primitive_field: int, primitive: bytes, frame_id: str = "world") -> bytes:
    body = (pw.field_len(1, ts) + pw.field_string(2, frame_id) + pw.field_string(3, entity_id)
            + pw.field_varint(5, 1)                                   # frame_locked
            + pw.tag(primitive_field, pw.LEN) + pw.varint(len(primitive)))
    return b"".join((pw.tag(2, pw.LEN), pw.varint(len(body) + len(primitive)), body, primitive))   # one copy


def triangle_list(X: np.ndarray, faces_u4, colors: bytes | None, color=(0.6, 0.7, 0.9, 1.0)) -> bytes:
    """``TriangleListPrimitive``; ``faces_u4`` (F, 3) uint32 indices, or their bytes (kept per topology
    by the caller, so that an unchanged triangle list is not laid out again every frame)."""
    idx = faces_u4 if isinstance(faces_u4, bytes) else np.ascontiguousarray(faces_u4, "<u4").tobytes()
    return b"".join([pw.field_len(1, _POSE),                           # pose = 1
                     _points(2, X),
                     pw.field_len(3, _color(*color)) if colors is None else colors,
                     pw.packed_header(5, len(idx)), idx])


def line_primitive(kind: int, P: np.ndarray, color, thickness: float) -> bytes:
    """``LinePrimitive``: kind 0 = strip, 2 = list; ``thickness`` in pixels (scale invariant)."""
    return b"".join([pw.field_varint(1, kind) if kind else b"", pw.field_len(2, _POSE),
                     pw.field_double(3, thickness), pw.field_varint(4, 1),
                     _points(5, P), pw.field_len(6, _color(*color))])


def _pose(position, quaternion=None) -> bytes:
    """``Pose`` at ``position`` with orientation (x, y, z, w) (identity when None)."""
    q = pw.field_double(4, 1.0) if quaternion is None else b"".join(
        pw.field_double(i + 1, float(c)) for i, c in enumerate(quaternion) if c)
    return pw.field_len(1, pw.vector3(*(float(c) for c in position))) + pw.field_len(2, q)


def rotation_from_x(d: np.ndarray) -> np.ndarray:
    """(k, 4) quaternions (x, y, z, w) turning +x onto the unit vectors ``d`` (k, 3)."""
    q = np.zeros((len(d), 4))
    q[:, 1], q[:, 2] = -d[:, 2], d[:, 1]                  # x̂ × d
    q[:, 3] = 1.0 + d[:, 0]                               # 1 + x̂·d
    anti = q[:, 3] < 1e-9                                 # d = −x̂: half a turn about z
    q[anti] = (0.0, 0.0, 1.0, 0.0)
    return q / np.linalg.norm(q, axis=1)[:, None]


def _arrow_dtype():
    """One ``repeated ArrowPrimitive arrows = 7`` item with every field present: fixed layout."""
    d = lambda *names: [x for n in names for x in ((f"t{n}", "u1"), (n, "<f8"))]   # noqa: E731
    return np.dtype([("t", "u1"), ("n0", "u1"), ("n1", "u1"),                         # tag 7, length 143
                     ("tpose", "u1"), ("npose", "u1"),                                # pose (67 bytes)
                     ("tpos", "u1"), ("npos", "u1"), *d("px", "py", "pz"),            # position (27)
                     ("tq", "u1"), ("nq", "u1"), *d("qx", "qy", "qz", "qw"),          # orientation (36)
                     *d("shaft_length", "shaft_diameter", "head_length", "head_diameter"),
                     ("tc", "u1"), ("nc", "u1"), *d("r", "g", "b", "a")])             # color (36)


_ARROW = _arrow_dtype()
_ARROW_TAGS = {"t": (7 << 3) | 2, "n0": 0x8F, "n1": 0x01, "tpose": 0x0A, "npose": 67, "tpos": 0x0A, "npos": 27,
               "tpx": 0x09, "tpy": 0x11, "tpz": 0x19, "tq": 0x12, "nq": 36, "tqx": 0x09, "tqy": 0x11, "tqz": 0x19,
               "tqw": 0x21, "tshaft_length": 0x11, "tshaft_diameter": 0x19, "thead_length": 0x21,
               "thead_diameter": 0x29, "tc": 0x32, "nc": 36, "tr": 0x09, "tg": 0x11, "tb": 0x19, "ta": 0x21}
assert _ARROW.itemsize == 146


def arrow_primitives(origins: np.ndarray, vectors: np.ndarray, width: float, color) -> bytes:
    """``repeated ArrowPrimitive arrows = 7`` of one entity: shaft 75 % and head 25 % of the length,
    shaft ``width`` [l] thick, head twice that; zero-length vectors are left out.  Laid out with
    numpy in one go (a Python loop over fields cost milliseconds per frame)."""
    length = np.linalg.norm(vectors, axis=1)
    keep = length > 0
    o, v, L = origins[keep], vectors[keep], length[keep]
    q = rotation_from_x(v / L[:, None])
    a = np.empty(len(o), _ARROW)
    for k, t in _ARROW_TAGS.items():
        a[k] = t
    a["px"], a["py"], a["pz"] = o[:, 0], o[:, 1], o[:, 2]
    a["qx"], a["qy"], a["qz"], a["qw"] = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    a["shaft_length"], a["head_length"] = 0.75 * L, 0.25 * L
    a["shaft_diameter"], a["head_diameter"] = width, 2.0 * width
    r, g, b, alpha = (tuple(color) + (1.0,))[:4]
    a["r"], a["g"], a["b"], a["a"] = r, g, b, alpha
    return a.tobytes()


def sphere_primitive(center, diameter: float, color) -> bytes:
    """``SpherePrimitive`` (field 9 of an entity) at ``center``, ``diameter`` [l] across."""
    body = pw.field_len(1, _pose(center)) + pw.field_len(2, pw.vector3(diameter, diameter, diameter)) \
        + pw.field_len(3, _color(*color))
    return pw.field_len(9, body)


def text_primitive(position, text: str, color, font_size: float = 14.0) -> bytes:
    """``TextPrimitive`` (field 13 of an entity) at ``position``: a billboard ``font_size`` pixels high."""
    body = (pw.field_len(1, _pose(position)) + pw.field_varint(2, 1) + pw.field_double(3, font_size)
            + pw.field_varint(4, 1) + pw.field_len(5, _color(*color)) + pw.field_string(6, text))
    return pw.field_len(13, body)


def _entity_raw(entity_id: str, ts: bytes, primitives: bytes) -> bytes:
    body = (pw.field_len(1, ts) + pw.field_string(2, "world") + pw.field_string(3, entity_id)
            + pw.field_varint(5, 1))
    return pw.field_len(2, body + primitives)


def scene_update(log_time_ns: int, X: np.ndarray, faces_u4: np.ndarray, vertex_colors: bytes | None,
                 arrows: tuple[np.ndarray, np.ndarray] | None, path: np.ndarray | None, *,
                 centroid=None, target=None, target_radius: float = 1.0, radius: float = 1.0,
                 flow: tuple[np.ndarray, np.ndarray] | None = None, ghost: bytes | None = None,
                 cells=None) -> bytes:
    """One ``SceneUpdate``: the membrane, its velocity arrows, the centroid path, the centroid, the
    target and the external flow's arrows (``flow``: origins, vectors); ``radius`` (R [l]) sizes the
    arrows' shafts and the centroid's sphere; ``ghost`` a :func:`ghost_primitive` (entity ``target_shape``,
    in frame ``cell``: it follows the centroid).  ``cells`` (a population): k tuples ``(vertices (N_i, 3),
    faces_u4 (F_i, 3) local to the cell or their bytes, colour items or None)``, drawn as the entities
    ``cells/<i>`` in place of ``membrane`` (``X``, ``faces_u4`` and ``vertex_colors`` are then unused)."""
    ts = _timestamp(log_time_ns)
    if cells is None:
        out = [_entity("membrane", ts, 12, triangle_list(X, faces_u4, vertex_colors))]
    else:
        out = [_entity(f"cells/{i}", ts, 12, triangle_list(Xi, Fi, ci)) for i, (Xi, Fi, ci) in enumerate(cells)]
    if arrows is not None and len(arrows[0]):
        prims = arrow_primitives(arrows[0], arrows[1], 0.024 * radius, (1.0, 0.67, 0.12))
        if prims:
            out.append(_entity_raw("velocity", ts, prims))
    if flow is not None and len(flow[0]):
        prims = arrow_primitives(flow[0], flow[1], 0.03 * radius, (0.0, 0.75, 0.69))
        if prims:
            out.append(_entity_raw("flow", ts, prims))
    if path is not None and len(path) >= 2:
        out.append(_entity("path", ts, 11, line_primitive(0, path, (1.0, 0.9, 0.0), 3.0)))
    if centroid is not None:
        out.append(_entity_raw("centroid", ts, sphere_primitive(centroid, 0.16 * radius, (1.0, 0.9, 0.0))))
    if target is not None:
        green = (0.16, 0.78, 0.27, 1.0)
        out.append(_entity_raw("target", ts, sphere_primitive(target, 2.0 * target_radius, green)
                               + text_primitive(target, "target", green)))
    if ghost is not None:
        out.append(_entity("target_shape", ts, 12, ghost, frame_id="cell"))
    return b"".join(out)


def walls_update(log_time_ns: int, meshes: dict, color) -> bytes:
    """One ``SceneUpdate`` of the ``/walls`` topic: a deletion of every earlier entity, then entity
    ``wall/<i>`` (a triangle list in frame ``world``, uniform ``color`` RGBA 0–1) per mesh of
    ``meshes`` {i: (V (M, 3), F (K, 3))}.  Each message holds all the walls, so that the latest one
    alone (what Foxglove shows after a seek) draws them."""
    ts = _timestamp(log_time_ns)
    out = [pw.field_len(1, pw.field_len(1, ts) + pw.field_varint(2, 1))]      # deletions: type ALL
    for i in sorted(meshes):
        V, F = meshes[i]
        out.append(_entity(f"wall/{i}", ts, 12, triangle_list(np.asarray(V, dtype=float), F, None, color)))
    return b"".join(out)


def ghost_primitive(vertices: np.ndarray, faces: np.ndarray, color=(0.59, 0.43, 0.9, 0.3)) -> bytes:
    """A translucent ``TriangleListPrimitive`` of a fixed shape (the target shape), laid out once."""
    return triangle_list(np.asarray(vertices, dtype=float), np.ascontiguousarray(faces, "<u4"), None, color)


def frame_transform(log_time_ns: int, translation) -> bytes:
    """``FrameTransform`` world → cell, translated to ``translation``, no rotation."""
    x, y, z = (float(c) for c in translation)
    return b"".join([pw.field_len(1, _timestamp(log_time_ns)), pw.field_string(2, "world"),
                     pw.field_string(3, "cell"), pw.field_len(4, pw.vector3(x, y, z)),
                     pw.field_len(5, pw.field_double(4, 1.0))])

