"""Foxglove 3D-scene messages (``foxglove.SceneUpdate``, ``foxglove.FrameTransform``) as wire bytes.

The schemas (``FileDescriptorSet``s) come from ``foxglove-schemas-protobuf``; the messages
are laid out directly with numpy (:mod:`.protowire`) because the object API costs
milliseconds per 2562-vertex mesh.  Tests decode the bytes with the generated classes.

Scene layout written per frame (all in frame ``world``): entity ``membrane`` (a triangle list
coloured by tension), entity ``velocity`` (a line list of velocity arrows at a subset of
vertices) and entity ``path`` (the centroid's path as a line strip); a transform
``world`` → ``cell`` at the centroid lets the 3D panel follow the cell.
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


def _entity(entity_id: str, ts: bytes, primitive_field: int, primitive: bytes) -> bytes:
    body = (pw.field_len(1, ts) + pw.field_string(2, "world") + pw.field_string(3, entity_id)
            + pw.field_varint(5, 1))                                  # frame_locked
    return pw.field_len(2, body + pw.tag(primitive_field, pw.LEN) + pw.varint(len(primitive)) + primitive)


def triangle_list(X: np.ndarray, faces_u4: np.ndarray, colors: bytes | None, color=(0.6, 0.7, 0.9)) -> bytes:
    idx = faces_u4.tobytes()
    return b"".join([pw.field_len(1, _POSE),                           # pose = 1
                     _points(2, X),
                     pw.field_len(3, _color(*color)) if colors is None else colors,
                     pw.packed_header(5, len(idx)), idx])


def line_primitive(kind: int, P: np.ndarray, color, thickness: float) -> bytes:
    """``LinePrimitive``: kind 0 = strip, 2 = list; ``thickness`` in pixels (scale invariant)."""
    return b"".join([pw.field_varint(1, kind) if kind else b"", pw.field_len(2, _POSE),
                     pw.field_double(3, thickness), pw.field_varint(4, 1),
                     _points(5, P), pw.field_len(6, _color(*color))])


def scene_update(log_time_ns: int, X: np.ndarray, faces_u4: np.ndarray, vertex_colors: bytes | None,
                 arrows: tuple[np.ndarray, np.ndarray] | None, path: np.ndarray | None) -> bytes:
    """One ``SceneUpdate`` with the membrane, its velocity arrows and the centroid path."""
    ts = _timestamp(log_time_ns)
    out = [_entity("membrane", ts, 12, triangle_list(X, faces_u4, vertex_colors))]
    if arrows is not None and len(arrows[0]):
        o, v = arrows
        seg = np.empty((2 * len(o), 3))
        seg[0::2], seg[1::2] = o, o + v
        out.append(_entity("velocity", ts, 11, line_primitive(2, seg, (1.0, 0.55, 0.1), 1.5)))
    if path is not None and len(path) >= 2:
        out.append(_entity("path", ts, 11, line_primitive(0, path, (0.9, 0.1, 0.1), 3.0)))
    return b"".join(out)


def frame_transform(log_time_ns: int, translation) -> bytes:
    """``FrameTransform`` world → cell, translated to ``translation``, no rotation."""
    x, y, z = (float(c) for c in translation)
    return b"".join([pw.field_len(1, _timestamp(log_time_ns)), pw.field_string(2, "world"),
                     pw.field_string(3, "cell"), pw.field_len(4, pw.vector3(x, y, z)),
                     pw.field_len(5, pw.field_double(4, 1.0))])

