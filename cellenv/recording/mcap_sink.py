"""The MCAP sink: a Foxglove 3D scene plus the exact raw state, in one ``.mcap`` file.

Channels (log time = simulated time, 1 τ = 1 s, in nanoseconds):

* ``/cell/state``    ``cellenv.RawState`` (protobuf): the frame exactly as recorded, float64 (with
  the regulator c and the external flow [U₀, G, x₀] when the run has them);
* ``/cell/mesh``     ``foxglove.SceneUpdate``: membrane coloured by tension (or the regulator),
  velocity arrows (``ArrowPrimitive``), the flow's arrows (entity ``flow``), centroid path and
  centroid, the target (frame ``world``); a population's cells as the entities ``cells/<i>`` (one per
  cell, in place of ``membrane``);
* ``/tf``            ``foxglove.FrameTransform`` world → cell (the centroid); a target shape (ShapeControl-v0)
  shows as the translucent entity ``target_shape`` in frame ``cell``, beside the cell;
* ``/walls``         ``foxglove.SceneUpdate``: the walls (entities ``wall/<i>``, translucent grey), a
  message holding all of them at every frame where one was (re)drawn (:mod:`.walls`);
* ``/cell/metrics``  JSON (schema ``cellenv.Metrics``): volume, area, energy, speed, reward, ...

Metadata records: ``cellenv`` (written first: format, version, scene, dt, ...),
``cellenv.legend`` (at the first coloured frame: colour map, range, arrow scale) and
``cellenv.summary`` (written on close: frames, failure).  Values are strings; JSON where
structured.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from . import colormap, foxglove, rawstate
from .frame import Frame

FORMAT = "cellenv-trajectory/1"
STATE_TOPIC, MESH_TOPIC, TF_TOPIC, METRICS_TOPIC = "/cell/state", "/cell/mesh", "/tf", "/cell/metrics"
WALLS_TOPIC = "/walls"
METRICS_SCHEMA = {"title": "cellenv.Metrics", "type": "object",
                  "additionalProperties": {"type": ["number", "null"]}}


#: zstd level of the chunks: the fast level −1 compresses this data (float64 arrays, repeated face lists and
#: colour rows) about three times as fast as the library's default 3, for files about 10 % larger
ZSTD_LEVEL = -1


class _Zstd:
    """What ``mcap.writer`` calls as ``zstandard.compress``, at :data:`ZSTD_LEVEL`."""

    def __init__(self, level: int):
        import zstandard
        self._compress, self.level = zstandard.compress, level

    def compress(self, data) -> bytes:
        return self._compress(data, self.level)       # a compressor per call: safe across threads


def _use_zstd_level(level: int) -> None:
    """Make the mcap library's chunk compression use ``level`` (it offers no option for it)."""
    import mcap.writer
    if not isinstance(mcap.writer.zstandard, _Zstd) and mcap.writer.zstandard is not None:
        mcap.writer.zstandard = _Zstd(level)


def time_ns(t: float) -> int:
    return max(int(round(float(t) * 1e9)), 0)


def metadata_strings(metadata: dict) -> dict[str, str]:
    return {k: v if isinstance(v, str) else json.dumps(v, default=str) for k, v in metadata.items()}


def _finite_or_none(m: dict) -> dict:
    return {k: (v if isinstance(v, (int, float)) and math.isfinite(v) else None) for k, v in m.items()}


class McapSink:
    suffix = ".mcap"

    def __init__(self, path, metadata: dict, *, compression: str = "zstd", chunk_size: int = 1 << 20,
                 target=None, target_radius: float | None = None, target_shape=None, fsync: bool = False):
        from mcap.writer import CompressionType, Writer
        from mcap.well_known import MessageEncoding, SchemaEncoding
        self.path = Path(path)
        self.fsync = fsync
        self.target = None if target is None else np.asarray(target, dtype=float).reshape(3)
        self.target_radius = float(target_radius) if target_radius else 1.0
        self.radius = 1.0                   # R [l], from the legend
        self._target_shape = target_shape
        self._ghost = None                  # its TriangleListPrimitive, laid out once R is known
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        if compression not in comp:
            raise ValueError(f"mcap compression {compression!r} is invalid: allowed are {', '.join(comp)}")
        if compression == "zstd":
            _use_zstd_level(ZSTD_LEVEL)
        self._file = open(self.path, "wb")
        w = Writer(self._file, chunk_size=chunk_size, compression=comp[compression],
                   enable_data_crcs=True)            # the metadata records lie outside the CRC'd chunks
        w.start(profile="", library=f"cellenv {metadata.get('version', '')}".strip())
        pb = SchemaEncoding.Protobuf
        self.state = w.register_channel(STATE_TOPIC, MessageEncoding.Protobuf,
                                        w.register_schema(rawstate.SCHEMA_NAME, pb, rawstate.schema_data()))
        self._scene_schema = w.register_schema(foxglove.SCENE_UPDATE, pb, foxglove.schema_data(foxglove.SCENE_UPDATE))
        self.mesh = w.register_channel(MESH_TOPIC, MessageEncoding.Protobuf, self._scene_schema)
        self.walls = None                   # the /walls channel, registered with the first walls
        self._wall_meshes = {}
        self.tf = w.register_channel(TF_TOPIC, MessageEncoding.Protobuf,
                                     w.register_schema(foxglove.FRAME_TRANSFORM, pb,
                                                       foxglove.schema_data(foxglove.FRAME_TRANSFORM)))
        self.metrics = w.register_channel(METRICS_TOPIC, MessageEncoding.JSON,
                                          w.register_schema("cellenv.Metrics", SchemaEncoding.JSONSchema,
                                                            json.dumps(METRICS_SCHEMA).encode()))
        w.add_metadata("cellenv", metadata_strings({"format": FORMAT, **metadata}))
        self.writer = w
        self.colors = None                  # a foxglove.ColorTable, from the legend
        self._faces_u4 = None
        self._cell_faces = None             # a population's per-cell triangles (local uint32 bytes), per topology
        self.flush()

    def write_legend(self, legend: dict) -> None:
        """Fixes the colour table and R; stored as the ``cellenv.legend`` metadata record."""
        self.colors = foxglove.ColorTable(colormap.table(legend["colormap"]))
        if legend["arrow_fraction"]:
            self.radius = legend["arrow_max_length"] / legend["arrow_fraction"]
        self.writer.add_metadata("cellenv.legend", metadata_strings(legend))

    def write(self, frame: Frame, raw: bytes, faces: np.ndarray, topology_changed: bool, preview: bool,
              levels: np.ndarray | None, metrics: dict, centroid: np.ndarray, path: np.ndarray | None,
              arrows=None, colors=None, flow_arrows=None) -> None:
        """The raw state and the metrics always; the 3D scene and transform if ``preview``."""
        w, t = self.writer, time_ns(frame.time)
        seq = int(frame.index) & 0xFFFFFFFF
        w.add_message(self.state, t, raw, t, seq)
        w.add_message(self.metrics, t, json.dumps(_finite_or_none(metrics)).encode(), t, seq)
        if topology_changed or self._faces_u4 is None:
            self._faces_u4 = np.ascontiguousarray(faces, dtype="<u4").tobytes()     # laid out once per topology
            self._cell_faces = None
        if not preview:
            return
        X = frame.vertices
        vc = self.colors.encode(levels) if levels is not None and self.colors is not None \
            and frame.cell_offsets is None else None
        if self._target_shape is not None and self._ghost is None:
            from .rerun_sink import ghost_vertices
            self._ghost = foxglove.ghost_primitive(ghost_vertices(self._target_shape, self.radius),
                                                   self._target_shape["faces"])
        cells = None if frame.cell_offsets is None else self._cells(frame, faces, levels)
        w.add_message(self.mesh, t, foxglove.scene_update(t, X, self._faces_u4, vc, arrows, path, centroid=centroid,
                                                          target=self.target, target_radius=self.target_radius,
                                                          radius=self.radius,
                                                          flow=None if flow_arrows is None else flow_arrows[:2],
                                                          ghost=self._ghost, cells=cells),
                      t, seq)
        w.add_message(self.tf, t, foxglove.frame_transform(t, centroid), t, seq)

    def _cells(self, frame: Frame, faces: np.ndarray, levels) -> list:
        """(vertices, local faces bytes, colour items) of each cell of a population frame (entities
        ``cells/<i>``); the per-cell triangle lists are laid out once per topology and offsets."""
        o = np.asarray(frame.cell_offsets, dtype=np.int64)
        key = tuple(o.tolist())
        if self._cell_faces is None or self._cell_faces[0] != key:
            from .cell_metrics import split_faces
            self._cell_faces = (key, [np.ascontiguousarray(F, dtype="<u4").tobytes() for F in split_faces(faces, o)])
        X = frame.vertices
        out = []
        for i, Fi in enumerate(self._cell_faces[1]):
            ci = None if levels is None or self.colors is None else self.colors.encode(levels[o[i]:o[i + 1]])
            out.append((X[o[i]:o[i + 1]], Fi, ci))
        return out

    def write_walls(self, frame: Frame, draw, clear, configs=None) -> None:
        """The ``/walls`` scene (every current wall) after the meshes ``draw`` [(i, V, F)] replaced theirs and
        the walls ``clear`` were removed.  (The placement itself is in the raw state.)"""
        from mcap.well_known import MessageEncoding
        from .walls import WALL_COLOR
        for i in clear:
            self._wall_meshes.pop(i, None)
        for i, V, F in draw:
            self._wall_meshes[i] = (V, F)
        if configs is not None:
            n = len(configs)
            self._wall_meshes = {i: m for i, m in self._wall_meshes.items() if i < n}
        if self.walls is None:
            self.walls = self.writer.register_channel(WALLS_TOPIC, MessageEncoding.Protobuf, self._scene_schema)
        t = time_ns(frame.time)
        color = tuple(c / 255.0 for c in WALL_COLOR)
        self.writer.add_message(self.walls, t, foxglove.walls_update(t, self._wall_meshes, color), t,
                                int(frame.index) & 0xFFFFFFFF)

    def log_event(self, frame_index: int, text: str, level: str = "WARN") -> None:
        self.writer.add_metadata(f"cellenv.event.{frame_index}", {"level": level, "text": text})

    def flush(self) -> None:
        self.writer.flush()
        if self.fsync:
            import os
            os.fsync(self._file.fileno())

    def close(self, summary: dict | None = None) -> None:
        if summary:
            self.writer.add_metadata("cellenv.summary", metadata_strings(summary))
        self.writer.finish()
        self._file.close()
