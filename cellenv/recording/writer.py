"""The writing side of a recorder: decodes frames and hands them to the sinks.

Runs in the background (a child process by default, see :mod:`.worker`, or a thread); the
simulation never waits for it unless its bounded queue is full.  Configuration is a plain
JSON-able dict so that it can cross a process boundary without pickling.
"""
from __future__ import annotations

import time

from . import rawstate
from . import colormap
from .arrows import DEFAULT_FRACTION, ArrowScale, FlowArrows
from .errors import RecordingError
from .metrics import MetricsTracker
from .preview import PREVIEW_INTERVAL, PreviewSchedule


class FrameWriter:
    """Owns the sinks of one recording (one ``.rrd`` and/or one ``.mcap`` file)."""

    def __init__(self, config: dict):
        meta = config.get("metadata", {})
        self.sinks = []
        self.rerun = self.mcap = None
        # display settings: the config's, else those the metadata describes (``cellenv replay --to-rerun``).
        # Metadata describes, it never directs: only the keys of VIEW_KEYS are taken from it, never an
        # output path, a viewer process or anything else a file could name.
        from .metadata import view_settings
        view = view_settings(meta.get("view"))
        config = {**view, **{k: v for k, v in config.items() if v is not None}}
        self.config = config
        target = config.get("target")
        common = {"target": target, "target_radius": config.get("target_radius"),
                  "target_shape": config.get("target_shape")}
        try:
            if config.get("mcap"):
                from .mcap_sink import McapSink
                self.mcap = McapSink(config["mcap"], meta, compression=config.get("mcap_compression", "zstd"),
                                     fsync=config.get("fsync", False), **common)
                self.sinks.append(self.mcap)
            if config.get("rrd"):
                from .rerun_sink import RerunSink
                self.rerun = RerunSink(config["rrd"], meta, recording_id=config.get("recording_id"),
                                       viewer=config.get("viewer", False), **common)
                self.sinks.append(self.rerun)
        except Exception:
            self._abort()
            raise
        self.color_by = config.get("color_by", "tension")
        self.colors = None                     # a ColorScale, fixed by the first frame
        self.arrows = ArrowScale(config.get("max_arrows", 128), config.get("arrow_fraction", DEFAULT_FRACTION))
        self.flow_arrows = FlowArrows()
        closed = (meta.get("scene") or {}).get("geometry", "sphere") != "periodic_patch"
        self.tracker = MetricsTracker(config.get("path_limit", 128), closed=closed, target=target)
        from .walls import WallDrawing
        self.walls = WallDrawing()
        self.cell_metrics = None               # a population's per-cell series (.cell_metrics)
        self.faces = None
        self.topology_id = None
        self.frames = 0
        self.flushed_frames = 0
        self.flush_interval = float(config.get("flush_interval", 1.0))
        self.preview_every = max(int(config.get("preview_every", 1)), 1)
        self.previews = PreviewSchedule(self.preview_every, float(config.get("preview_interval", PREVIEW_INTERVAL)))
        self.last_flush = time.monotonic()

    def write(self, raw) -> None:
        frame = rawstate.decode(raw)
        changed = frame.faces is not None
        if changed:
            self.faces = frame.faces
            self.topology_id = frame.topology_id
        elif self.faces is None:
            raise RecordingError("the first frame of a recording must carry its faces")
        preview = self.previews.take(frame.index, float(frame.time), changed)
        if self.arrows.radius is None:
            self.arrows.arrows(frame.vertices, None)            # fixes R from this frame
        population = frame.cell_offsets is not None
        metrics, centroid = self.tracker.update(frame, self.faces, geometry=preview)
        if population:                          # the union's polarity means nothing; each cell's series do
            metrics.pop("tension_polarity", None)
            metrics.pop("regulator_polarity", None)
            if self.cell_metrics is None:
                from .cell_metrics import CellMetrics
                self.cell_metrics = CellMetrics()
            metrics.update(self.cell_metrics.update(frame, self.faces)[0])
        if frame.walls is not None:
            self.walls.set(frame.walls)
        if self.walls.walls or self.walls.changed:
            from .walls import wall_series
            metrics.update(wall_series(frame.diagnostics, "contact_area_walls" if population else "contact_area"))
            draw, clear = self.walls.update(frame.vertices, self.arrows.radius)
            if draw or clear or frame.walls is not None:
                for sink in self.sinks:
                    sink.write_walls(frame, draw, clear, frame.walls)
        flow = self.flow_arrows.arrows(frame.flow, centroid, self.arrows.radius) if preview else None
        values = self._color_values(frame)
        if self.colors is None and values is not None:
            self._fix_colors(frame, values)
        levels = self.colors.levels(values) if values is not None and preview else None
        path = self.tracker.path_points() if preview else None
        arrows = self.arrows.arrows(frame.vertices, frame.velocities) if preview and not population else None
        if self.mcap is not None:
            self.mcap.write(frame, raw, self.faces, changed, preview, levels, metrics, centroid, path, arrows,
                            flow_arrows=flow)
        if self.rerun is not None:
            self.rerun.write(frame, self.faces, changed, preview, levels, metrics, centroid, path, arrows,
                             None if self.colors is None else self.colors.rgba32, flow_arrows=flow)
        self.frames += 1
        self.last_index = frame.index

    def _color_values(self, frame):
        if self.color_by == "regulator":
            reg = getattr(frame, "regulator", None)
            if reg is not None:
                return reg
        return frame.tension

    def _fix_colors(self, frame, values) -> None:
        """The colour map and its range, fixed for the whole recording by the first coloured frame."""
        if values is frame.tension:
            given = self.config.get("tension_range")
            scene = (self.config.get("metadata") or {}).get("scene")
            rng = tuple(given) if given is not None else colormap.scene_tension_range(scene, values)
            self.colors = colormap.ColorScale(rng, colormap.TENSION_MAP)
            field = "tension"
        else:
            given = self.config.get("regulator_range")
            rng = tuple(given) if given is not None else colormap.REGULATOR_RANGE
            self.colors = colormap.ColorScale(rng, colormap.REGULATOR_MAP)
            field = "regulator"
        legend = {"field": field, "colormap": self.colors.cmap, "range": list(self.colors.range),
                  "arrow_fraction": self.arrows.fraction, "arrow_max_length": None}
        self.arrows.arrows(frame.vertices, None)            # fixes R from this frame
        legend["arrow_max_length"] = self.arrows.max_length
        if self.flow_arrows.scale is not None:              # the first frame carried a flow
            legend["flow_spacing"] = self.flow_arrows.spacing * self.arrows.radius
            legend["flow_arrow_scale"] = self.flow_arrows.scale
        for s in self.sinks:
            s.write_legend(legend)

    def flush_due(self) -> bool:
        return self.frames > self.flushed_frames and time.monotonic() - self.last_flush >= self.flush_interval

    def flush(self) -> None:
        for s in self.sinks:
            s.flush()
        self.flushed_frames = self.frames
        self.last_flush = time.monotonic()

    def event(self, text: str, level: str = "WARN") -> None:
        for s in self.sinks:
            s.log_event(getattr(self, "last_index", 0), text, level)

    def close(self, summary: dict | None = None) -> dict:
        summary = {"frames": self.frames, **(summary or {})}
        if summary.get("failure"):
            self.event(f"solver failure: {summary['failure']}", "ERROR")
        if self.mcap is not None:
            self.mcap.close(summary)
        if self.rerun is not None:
            self.rerun.close()
        self.flushed_frames = self.frames
        return {"frames": self.frames, "files": [str(s.path) for s in self.sinks]}

    def _abort(self):
        for s in self.sinks:
            try:
                s.close()
            except Exception:
                pass

