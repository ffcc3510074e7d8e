"""The writing side of a recorder: decodes frames and hands them to the sinks.

Runs in the background (a child process by default, see :mod:`.worker`, or a thread); the
simulation never waits for it unless its bounded queue is full.  Configuration is a plain
JSON-able dict so that it can cross a process boundary without pickling.
"""
from __future__ import annotations

import time

from . import rawstate
from .colormap import TensionColors
from .errors import RecordingError
from .metrics import MetricsTracker


class FrameWriter:
    """Owns the sinks of one recording (one ``.rrd`` and/or one ``.mcap`` file)."""

    def __init__(self, config: dict):
        self.config = config
        meta = config.get("metadata", {})
        self.sinks = []
        self.rerun = self.mcap = None
        common = {"max_arrows": config.get("max_arrows", 128), "arrow_scale": config.get("arrow_scale", 1.0)}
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
        self.colors = TensionColors(config.get("tension_range"))
        # a regulator run is coloured by c (fixed range: the first frame's noise would saturate it)
        self.regulator_colors = TensionColors(config.get("regulator_range", (0.0, 3.0)))
        closed = (meta.get("scene") or {}).get("geometry", "sphere") != "periodic_patch"
        self.tracker = MetricsTracker(config.get("path_limit", 128), closed=closed)
        self.faces = None
        self.topology_id = None
        self.frames = 0
        self.flushed_frames = 0
        self.flush_interval = float(config.get("flush_interval", 1.0))
        self.preview_every = max(int(config.get("preview_every", 1)), 1)
        self.last_flush = time.monotonic()

    def write(self, raw) -> None:
        frame = rawstate.decode(raw)
        changed = frame.faces is not None
        if changed:
            self.faces = frame.faces
            self.topology_id = frame.topology_id
        elif self.faces is None:
            raise RecordingError("the first frame of a recording must carry its faces")
        preview = changed or frame.index % self.preview_every == 0
        levels = None
        if preview and frame.regulator is not None:
            levels = self.regulator_colors.levels(frame.regulator)
        elif preview and frame.tension is not None:
            levels = self.colors.levels(frame.tension)
        metrics, centroid = self.tracker.update(frame, self.faces, geometry=preview)
        path = self.tracker.path_points() if preview else None
        if self.mcap is not None:
            self.mcap.write(frame, raw, self.faces, changed, preview, levels, metrics, centroid, path)
        if self.rerun is not None:
            self.rerun.write(frame, self.faces, changed, preview, levels, metrics, centroid, path)
        self.frames += 1
        self.last_index = frame.index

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

