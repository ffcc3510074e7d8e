"""The rerun sink: writes a ``.rrd`` file (no viewer needed) and optionally streams to a viewer.

Entities (timelines ``frame``, ``step`` and ``sim_time``; 1 τ of simulated time shows as 1 s):

* ``world/cell``           ``Mesh3D``: vertex positions and tension colours every frame; the
  triangle indices whenever the topology changes (temporal, never static: static data
  would hide later topologies); the tension itself as the extra component ``tension``;
* ``world/cell/velocity``  ``Arrows3D`` at up to ``max_arrows`` vertices;
* ``world/centroid``       ``Points3D``, and ``world/path`` the centroid's path (``LineStrips3D``);
* ``metrics/<name>``       ``Scalars``: volume, area, energy, speed, max_speed, reward (sent in
  columns at each flush);  ``action``  one series per action component;
* ``cellenv/metadata``     a static ``TextDocument`` holding the metadata JSON (scene, version).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from . import colormap
from .frame import Frame
from .integrity import CHECKSUM, FACES_CHECKSUM, faces_checksum, frame_checksum, text_checksum, time_ns

METRICS = ("volume", "area", "energy", "speed", "max_speed", "reward")
METADATA_ENTITY = "cellenv/metadata"


def default_blueprint():
    import rerun.blueprint as rrb
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="world", name="cell"),
            rrb.Vertical(
                rrb.TimeSeriesView(name="shape", contents=["metrics/volume", "metrics/area"]),
                rrb.TimeSeriesView(name="energy", contents=["metrics/energy"]),
                rrb.TimeSeriesView(name="motion", contents=["metrics/speed", "metrics/max_speed"]),
                rrb.TimeSeriesView(name="control", contents=["metrics/reward", "action"]),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=False,
    )


class RerunSink:
    """Writes frames to ``path`` (a ``.rrd`` file); ``viewer=True`` also spawns a live viewer."""

    suffix = ".rrd"

    def __init__(self, path, metadata: dict, *, recording_id: str | None = None, viewer: bool = False,
                 max_arrows: int = 128, arrow_scale: float = 1.0, path_every: int = 10, batch: int = 32):
        import rerun as rr
        self.rr = rr
        self.path = Path(path)
        self.max_arrows = int(max_arrows)
        self.arrow_scale = float(arrow_scale)
        self.path_every = max(int(path_every), 1)
        self.batch = max(int(batch), 1)
        self._previews = 0
        self._new_batch()
        rec = rr.RecordingStream("cellenv", recording_id=recording_id)
        bp = default_blueprint()
        if viewer:
            rec.spawn(connect=False)
            rec.set_sinks(rr.FileSink(str(self.path)), rr.GrpcSink(), default_blueprint=bp)
        else:
            rec.save(str(self.path), default_blueprint=bp)
        self.rec = rec
        text = json.dumps(metadata, default=str)
        rec.log(METADATA_ENTITY, rr.TextDocument(text, media_type="text/plain"),
                rr.AnyValues(**{CHECKSUM: float(text_checksum(text))}), static=True)
        self._columns: dict[str, tuple[list, list, list, list]] = {}
        # constant styling, static (only components that are never logged over time)
        rec.log("world/cell/velocity", rr.Arrows3D.from_fields(colors=[255, 140, 26]), static=True)
        rec.log("world/centroid", rr.Points3D.from_fields(radii=0.15, colors=[230, 30, 30]), static=True)
        rec.log("world/path", rr.LineStrips3D.from_fields(colors=[230, 30, 30]), static=True)

    # -- per frame --------------------------------------------------------------------------
    def write(self, frame: Frame, faces: np.ndarray, topology_changed: bool, preview: bool,
              levels: np.ndarray | None, metrics: dict, centroid: np.ndarray, path: np.ndarray | None) -> None:
        """Buffer one frame; buffered frames go out as columns (``send_columns``, much cheaper
        than one ``log`` per entity and frame) every ``batch`` frames and at each flush.
        Scalars always; the mesh, arrows and centroid only if ``preview``."""
        scalars, a = {}, None
        for name in METRICS:
            v = metrics.get(name)
            if v is not None and np.isfinite(v):
                self._push(f"metrics/{name}", frame, v)
                scalars[name] = float(v)
        if frame.action is not None:
            a = np.asarray(frame.action, dtype=float).ravel()
            if a.size:
                self._push("action", frame, a)
        if not preview:
            return
        X = frame.vertices
        if topology_changed:                 # rare: logged at once, at its own time
            self._set_time(frame)
            self.rec.log("world/cell", self.rr.Mesh3D.from_fields(triangle_indices=faces),
                         self.rr.AnyValues(**{FACES_CHECKSUM: float(faces_checksum(faces))}))
        b = self._batch
        b["frame"].append(frame.index)
        b["step"].append(frame.step)
        b["time"].append(float(frame.time))
        b["X"].append(X)
        b["colors"].append(colormap.RGBA32[levels] if levels is not None else None)
        b["tension"].append(frame.tension)
        if frame.velocities is not None and self.max_arrows > 0 and len(X):
            k = max(1, -(-len(X) // self.max_arrows))
            b["arrows"].append((X[::k], self.arrow_scale * frame.velocities[::k]))
        else:
            b["arrows"].append(None)
        b["centroid"].append(centroid)
        b[CHECKSUM].append(float(frame_checksum(frame.index, frame.step, time_ns(frame.time), X, frame.tension,
                                                centroid, scalars, a)))
        self._previews += 1
        if (self._previews - 1) % self.path_every == 0 and path is not None and len(path) >= 2:
            self._set_time(frame)
            self.rec.log("world/path", self.rr.LineStrips3D([path]))
        if len(b["frame"]) >= self.batch:
            self._send_frames()

    def _set_time(self, frame):
        self.rec.set_time("frame", sequence=frame.index)
        self.rec.set_time("step", sequence=frame.step)
        self.rec.set_time("sim_time", duration=float(frame.time))

    def _new_batch(self):
        self._batch = {k: [] for k in ("frame", "step", "time", "X", "colors", "tension", "arrows", "centroid",
                                       CHECKSUM)}

    def _indexes(self, rows):
        rr, b = self.rr, self._batch
        return [rr.TimeColumn("frame", sequence=[b["frame"][i] for i in rows]),
                rr.TimeColumn("step", sequence=[b["step"][i] for i in rows]),
                rr.TimeColumn("sim_time", duration=[b["time"][i] for i in rows])]

    def _send_frames(self):
        rr, b, rec = self.rr, self._batch, self.rec
        n = len(b["frame"])
        if not n:
            return
        everything = list(range(n))
        lengths = [len(x) for x in b["X"]]
        X = np.concatenate(b["X"]).astype(np.float32)
        if all(c is not None for c in b["colors"]):
            cols = rr.Mesh3D.columns(vertex_positions=X, vertex_colors=np.concatenate(b["colors"]))
        else:
            cols = rr.Mesh3D.columns(vertex_positions=X)
        rr.send_columns("world/cell", indexes=self._indexes(everything), columns=cols.partition(lengths),
                        recording=rec)
        rows = [i for i in everything if b["tension"][i] is not None]
        if rows:
            import pyarrow as pa
            t = pa.array(np.concatenate([b["tension"][i] for i in rows]).astype(np.float32))
            offsets = pa.array(np.concatenate([[0], np.cumsum([lengths[i] for i in rows])]).astype(np.int32))
            col = rr.AnyBatchValue.column("tension", pa.ListArray.from_arrays(offsets, t))
            rr.send_columns("world/cell", indexes=self._indexes(rows), columns=[col], recording=rec)
        rows = [i for i in everything if b["arrows"][i] is not None]
        if rows:
            o = np.concatenate([b["arrows"][i][0] for i in rows]).astype(np.float32)
            v = np.concatenate([b["arrows"][i][1] for i in rows]).astype(np.float32)
            rr.send_columns("world/cell/velocity", indexes=self._indexes(rows),
                            columns=rr.Arrows3D.columns(origins=o, vectors=v).partition(
                                [len(b["arrows"][i][0]) for i in rows]), recording=rec)
        rr.send_columns("world/centroid", indexes=self._indexes(everything),
                        columns=rr.Points3D.columns(positions=np.array(b["centroid"])), recording=rec)
        rr.send_columns("world/cell", indexes=self._indexes(everything),
                        columns=[rr.AnyBatchValue.column(CHECKSUM, np.array(b[CHECKSUM], dtype=np.float64))],
                        recording=rec)
        self._new_batch()

    def _push(self, entity, frame, value):
        cols = self._columns.setdefault(entity, ([], [], [], []))
        cols[0].append(frame.index)
        cols[1].append(frame.step)
        cols[2].append(float(frame.time))
        cols[3].append(value)

    def _send_columns(self):
        rr = self.rr
        for entity, (idx, steps, times, values) in self._columns.items():
            if not idx:
                continue
            indexes = [rr.TimeColumn("frame", sequence=idx), rr.TimeColumn("step", sequence=steps),
                       rr.TimeColumn("sim_time", duration=times)]
            if entity == "action":
                cols = rr.Scalars.columns(scalars=np.concatenate(values)).partition([len(v) for v in values])
            else:
                cols = rr.Scalars.columns(scalars=np.asarray(values, dtype=float))
            rr.send_columns(entity, indexes=indexes, columns=cols, recording=self.rec)
            for c in (idx, steps, times, values):
                c.clear()

    def log_event(self, frame_index: int, text: str, level: str = "WARN") -> None:
        self._send_frames()
        self.rec.set_time("frame", sequence=frame_index)
        self.rec.log("events", self.rr.TextLog(text, level=level))

    def flush(self) -> None:
        self._send_frames()
        self._send_columns()
        self.rec.flush()

    def close(self) -> None:
        self.flush()
        self.rec.disconnect()
