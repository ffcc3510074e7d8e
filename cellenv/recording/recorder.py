"""The recorder: takes frames on the simulation's thread, writes them in the background.

>>> rec = Recorder(rrd="run.rrd", mcap="run.mcap", scene=scene)        # doctest: +SKIP
>>> rec.record(time=t, step=k, vertices=X, faces=F, tension=g, velocities=v)
>>> rec.close()

``record`` costs the encoding of the arrays into one ``cellenv.RawState`` message (a few tens
of microseconds for 2562 vertices) and a pipe write; all else (colours, the Foxglove scene,
rerun's logging, compression, file I/O) happens in the background writer.  Only every
``stride``-th call is recorded.  The files are flushed every ``flush_interval`` seconds, so a
killed process loses at most that much; with the default process backend a killed
simulation does not even lose that (the writer sees the pipe close and finishes the files).
"""
from __future__ import annotations

import datetime as _dt
import math
import numbers
import uuid
from pathlib import Path

import numpy as np

from . import rawstate
from .arrows import DEFAULT_FRACTION, linear_flow_params
from .colormap import COLOR_BY, checked_range
from .errors import NonFiniteFrameError, RecordingError
from .frame import Frame, as_faces, as_vertex_array, non_finite
from .preview import PREVIEW_INTERVAL, PreviewSchedule, checked_interval
from .transport import make_transport

#: diagnostics that are undefined (NaN) for a periodic patch; recorded as None (null) there
PERIODIC_UNDEFINED = ("volume", "total_mean_curvature")


def positive_int(name: str, value) -> int:
    """``value`` if it is an integer >= 1 (Python or numpy; bools, floats such as 1.5, NaN,
    strings and None are refused with a ValueError naming ``name``)."""
    if not (isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_)) and value >= 1):
        raise ValueError(f"{name} {value!r} is invalid: allowed is an integer >= 1")
    return int(value)


def output_paths(rrd, mcap) -> dict:
    """``{"rrd": resolved path, "mcap": ...}`` of the outputs given, their parent folders created.

    Refuses one path for both outputs and a parent that is not a folder (a ValueError naming
    the output and its path)."""
    paths = {k: Path(p).resolve() for k, p in (("rrd", rrd), ("mcap", mcap)) if p is not None}
    if len(paths) == 2 and paths["rrd"] == paths["mcap"]:
        raise ValueError(f"rrd = mcap = {str(paths['rrd'])!r} is invalid: allowed are two different files "
                         f"(two writers cannot share one)")
    for key, p in paths.items():
        blocker = next((a for a in p.parents if a.exists() and not a.is_dir()), None)
        if blocker is not None:
            raise ValueError(f"{key} = {str(p)!r} is invalid: {str(blocker)!r} is a file, not a folder; "
                             f"allowed is a path whose parent folders exist or can be created")
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ValueError(f"{key} = {str(p)!r} is invalid: its folder {str(p.parent)!r} cannot be created "
                             f"({e.strerror or e})") from e
    return {k: str(v) for k, v in paths.items()}


def checked_target_shape(shape):
    """``{"vertices": [[x, y, z], ...], "faces": [[i, j, k], ...]}`` (JSON-able) of a target shape given as
    such a dict or a ``(vertices (K, 3), faces (M, 3))`` pair, or None; a ValueError names what is wrong."""
    if shape is None:
        return None
    try:
        V, F = (shape["vertices"], shape["faces"]) if isinstance(shape, dict) else shape
        V = np.asarray(V, dtype=float)
        F = np.asarray(F)
    except (TypeError, ValueError, KeyError):
        raise ValueError(f"target_shape of type {type(shape).__name__} is invalid: allowed is (vertices (K, 3), "
                         f"faces (M, 3)) or a dict with those keys, or None") from None
    if V.ndim != 2 or V.shape[1:] != (3,) or not len(V) or not np.isfinite(V).all():
        raise ValueError(f"target_shape vertices of shape {V.shape} are invalid: allowed is (K, 3) finite numbers")
    if (F.ndim != 2 or F.shape[1:] != (3,) or F.dtype.kind not in "iu" or not len(F)
            or F.min() < 0 or F.max() >= len(V)):
        raise ValueError(f"target_shape faces of shape {F.shape} are invalid: allowed is (M, 3) integer indices "
                         f"of its {len(V)} vertices")
    return {"vertices": V.tolist(), "faces": F.astype(int).tolist()}


def checked_walls(walls, where: str = "walls") -> list:
    """The wall ``config()`` dicts of ``walls`` (a sequence of solver walls or their config dicts), each
    validated (a ValueError names the wall and what is allowed)."""
    from solver.walls.shapes import WALL_CLASSES, wall_from_config
    if isinstance(walls, (dict, *WALL_CLASSES)):
        walls = (walls,)
    if isinstance(walls, (str, bytes)) or not hasattr(walls, "__iter__"):
        raise ValueError(f"{where} = {walls!r:.80} is invalid: allowed is a sequence of solver walls (Plane, "
                         f"Cylinder, Sphere, Box, Grid) or their config dicts")
    return [wall_from_config(w, f"{where}[{k}]").config() for k, w in enumerate(walls)]


def base_metadata(scene=None, extra: dict | None = None) -> dict:
    import solver
    meta = {"version": solver.__version__,
            "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}
    if scene is not None:
        meta["scene"] = scene.to_dict()
    meta.update(extra or {})
    return meta


class Recorder:
    """Record frames to a rerun ``.rrd`` file and/or an MCAP file.

    Parameters
    ----------
    rrd, mcap : path or None
        Output files (at least one).  Parent directories are created; existing files are
        replaced.
    scene : solver.Scene, optional
        Stored in the metadata (needed by ``cellenv replay --verify``).
    metadata : dict, optional
        More JSON-able metadata (merged over version, creation time and scene).
    stride : int
        Record every ``stride``-th call of :meth:`record` (the first one always).
    flush_interval : float
        Seconds between flushes of the files (bounds what a crash loses).
    queue_size : int
        Frames the writer may fall behind before :meth:`record` blocks.
    preview_every, preview_interval : int, float [τ]
        Draw the 3D previews (Foxglove scene, rerun mesh, arrows, centroid) for a recorded frame
        whose index is a multiple of ``preview_every`` once ``preview_interval`` of simulated time
        (default 0.02 τ) has passed since the last preview, and whenever the topology changes
        (:mod:`.preview`); the exact state and the scalar metrics are stored for every recorded
        frame regardless.
    store_velocities : bool
        Store the per-vertex velocities of every frame (default); ``False`` keeps them only on
        preview frames, where the velocity arrows need them (about 40 % less data per frame).
    backend : ``"process"`` (default) or ``"thread"``
        Where the writer runs; a thread shares the GIL with the simulation.
    viewer : bool
        Also stream to a live rerun viewer (spawned).
    mcap_compression : ``"zstd"``, ``"lz4"`` or ``"none"``
    max_arrows, arrow_fraction : velocity arrows drawn at most at ``max_arrows`` vertices; the
        fastest so far is ``arrow_fraction`` · R long (R from the first frame, see :mod:`.arrows`).
    tension_range : (lo, hi), optional
        Fixed colour range of the tension (RdBu_r); default: centred on the scene's Γ₀,
        Γ₀ ± Γ₁ (see :func:`.colormap.scene_tension_range`).  :class:`RecordTrajectory` passes
        the env's codec bounds.
    color_by : ``"tension"`` (default) or ``"regulator"`` (viridis, when frames carry one).
    regulator_range : (lo, hi), optional
        Fixed colour range of the regulator c (default (0, 3), :data:`.colormap.REGULATOR_RANGE`);
        :class:`RecordTrajectory` passes the span of SelfPolarizingCell-v0's steady profile.
    target, target_radius : (3,) array and float, optional
        The target's position (x, y, z) [l] and its radius [l], drawn in both viewers and plotted as
        ``distance_to_target``.
    target_shape : tuple of two arrays, optional
        ``(vertices (K, 3), faces (M, 3))`` of a shape to hold, in units of the scene's radius R and
        centred on 0 (ShapeControl-v0's target): drawn as a translucent ghost beside the cell.
    transport : a transport shared between recordings (see :func:`.transport.make_transport`);
        it is not shut down by :meth:`close`.
    """

    def __init__(self, rrd=None, mcap=None, *, scene=None, metadata: dict | None = None, stride: int = 1,
                 flush_interval: float = 1.0, queue_size: int = 64, backend: str = "process",
                 preview_every: int = 1, preview_interval: float = PREVIEW_INTERVAL, store_velocities: bool = True, viewer: bool = False, mcap_compression: str = "zstd", max_arrows: int = 128,
                 arrow_fraction: float = DEFAULT_FRACTION, tension_range=None, color_by: str = "tension",
                 regulator_range=None,
                 target=None, target_radius: float | None = None, target_shape=None, recording_id: str | None = None,
                 fsync: bool = False, transport=None):
        if rrd is None and mcap is None:
            raise ValueError("Recorder needs at least one output: rrd=PATH and/or mcap=PATH")
        stride = positive_int("stride", stride)
        real = isinstance(flush_interval, numbers.Real) and not isinstance(flush_interval, (bool, np.bool_))
        if not (real and math.isfinite(flush_interval) and flush_interval > 0):
            raise ValueError(f"flush_interval {flush_interval!r} is invalid: allowed is a finite number of "
                             f"seconds > 0")
        preview_every = positive_int("preview_every", preview_every)
        preview_interval = checked_interval(preview_interval)
        queue_size = positive_int("queue_size", queue_size)
        if mcap_compression not in ("zstd", "lz4", "none"):
            raise ValueError(f"mcap_compression {mcap_compression!r} is invalid: allowed are zstd, lz4, none")
        if tension_range is not None:
            tension_range = checked_range("tension_range", tension_range)
        if regulator_range is not None:
            regulator_range = checked_range("regulator_range", regulator_range)
        if color_by not in COLOR_BY:
            raise ValueError(f"color_by {color_by!r} is invalid: allowed are {', '.join(COLOR_BY)}")
        if not (isinstance(arrow_fraction, numbers.Real) and math.isfinite(arrow_fraction) and arrow_fraction > 0):
            raise ValueError(f"arrow_fraction {arrow_fraction!r} is invalid: allowed is a number > 0 (the longest "
                             f"arrow as a fraction of the cell radius R)")
        if target is not None:
            t = np.asarray(target, dtype=float) if np.size(target) == 3 else None
            if t is None or not np.isfinite(t).all():
                raise ValueError(f"target {target!r} is invalid: allowed is an (x, y, z) point [l] of 3 finite "
                                 f"numbers, or None")
            target = [float(v) for v in t.ravel()]
        if target_radius is not None and not (isinstance(target_radius, numbers.Real)
                                              and math.isfinite(target_radius) and target_radius > 0):
            raise ValueError(f"target_radius {target_radius!r} is invalid: allowed is a number > 0 [l], or None")
        target_shape = checked_target_shape(target_shape)
        paths = output_paths(rrd, mcap)
        self.paths = {k: Path(v) for k, v in paths.items()}
        self.stride = stride
        self.preview_every = preview_every
        self._previews = PreviewSchedule(preview_every, preview_interval)
        self.store_velocities = bool(store_velocities)
        self.recording_id = recording_id or str(uuid.uuid4())
        view = {"tension_range": None if tension_range is None else list(tension_range), "color_by": color_by,
                "regulator_range": None if regulator_range is None else list(regulator_range),
                "target": target, "target_radius": None if target_radius is None else float(target_radius),
                "arrow_fraction": float(arrow_fraction), "target_shape": target_shape,
                "preview_every": preview_every, "preview_interval": preview_interval}
        self.metadata = base_metadata(scene, {"recording_id": self.recording_id, "stride": self.stride,
                                              "view": view, **(metadata or {})})
        config = {**paths, "metadata": self.metadata, "recording_id": self.recording_id,
                  "flush_interval": float(flush_interval), "viewer": bool(viewer),
                  "preview_every": int(preview_every), "preview_interval": preview_interval,
                  "mcap_compression": mcap_compression, "max_arrows": int(max_arrows),
                  "arrow_fraction": float(arrow_fraction), "fsync": bool(fsync), "color_by": color_by,
                  "target": target, "target_radius": None if target_radius is None else float(target_radius),
                  "target_shape": target_shape,
                  "tension_range": None if tension_range is None else list(tension_range),
                  "regulator_range": None if regulator_range is None else list(regulator_range)}
        self._own_transport = transport is None
        self.transport = make_transport(backend, queue_size) if transport is None else transport
        self.calls = 0
        self.frames = 0
        self._faces = None              # uint32, as stored
        self._faces_given = None        # a copy of the last faces as given
        self._topology_id = -1
        self._walls_given = None        # the walls object last given (identity: the cheap per-frame check)
        self._walls_cfg = None          # its config dicts, as last recorded
        self._closed = False
        self.result = None
        try:
            self.transport.open(config)
        except Exception:
            if self._own_transport:
                self.transport.shutdown()
            self._closed = True
            raise

    # -- recording ---------------------------------------------------------------------------
    def record(self, *, time: float, step: int, vertices, faces, tension=None, velocities=None,
               centroid=None, action=None, reward=None, diagnostics: dict | None = None,
               force: bool = False, regulator=None, flow=None, walls=None, cell_offsets=None) -> bool:
        """Record one frame (or skip it, by the stride); returns whether it was recorded.

        ``force=True`` records it whatever the stride (e.g. the last frame of an episode).  A
        frame holding NaN or inf (time, vertices, tension, velocities, centroid, action, reward
        or any number in ``diagnostics``; None marks an undefined diagnostic) raises
        :class:`~.errors.NonFiniteFrameError` naming the field and the frame: nothing of it is
        written and the recording stays readable and usable.  ``regulator`` (N,) is the regulator
        concentration c; ``flow`` the external flow (a solver ``LinearFlow``/``UniformFlow``/
        ``ShearFlow`` or 15 numbers [U₀, G row-major, x₀], see :func:`.arrows.linear_flow_params`),
        stored exactly and drawn as arrows around the cell.  ``walls`` (a sequence of solver walls or
        their config dicts; None: unchanged) is stored on the frames where the placement changes and
        drawn in both viewers (``world/walls/<i>``, the ``/walls`` scene).  ``cell_offsets`` ((k + 1,)
        increasing integers from 0 to N) marks a population's frame: the vertices of k cells
        concatenated (:class:`.population.PopulationRecorder` builds such frames)."""
        if self._closed:
            raise RecordingError("record() on a closed Recorder")
        call = self.calls
        self.calls += 1
        if call % self.stride and not force:
            return False
        X = as_vertex_array("vertices", vertices)
        n = X.shape[0]
        F = np.asarray(faces)
        if F.ndim != 2 or F.shape[1:] != (3,):
            raise ValueError(f"faces must have shape (F, 3), got {F.shape}")
        tension = None if tension is None else as_vertex_array("tension", tension, n, None)
        velocities = None if velocities is None else as_vertex_array("velocities", velocities, n)
        regulator = None if regulator is None else as_vertex_array("regulator", regulator, n, None)
        centroid = None if centroid is None else np.asarray(centroid, dtype=float).reshape(3)
        flow = linear_flow_params(flow)
        action = None if action is None else np.asarray(action, dtype=float)
        reward = None if reward is None else float(reward)
        time, step = float(time), int(step)
        if cell_offsets is not None:
            o = np.asarray(cell_offsets)
            if (o.ndim != 1 or len(o) < 2 or o.dtype.kind not in "iu" or o[0] != 0 or o[-1] != n
                    or (np.diff(o) <= 0).any()):
                raise ValueError(f"cell_offsets {o.tolist()[:8]!r} are invalid: allowed are k + 1 increasing "
                                 f"integers from 0 to the vertex count {n}")
            cell_offsets = o.astype(np.int64)
        walls_cfg = None
        if walls is not None and walls is not self._walls_given:
            walls_cfg = checked_walls(walls)
            if walls_cfg == self._walls_cfg:
                walls_cfg = None                       # the same placement in a new object: nothing to store
        for name, value in (("time", time), ("vertices", X), ("tension", tension), ("velocities", velocities),
                            ("centroid", centroid), ("action", action), ("reward", reward),
                            ("diagnostics", diagnostics), ("regulator", regulator), ("flow", flow)):
            hit = non_finite(name, value)
            if hit is not None:                        # refused before any state of the recorder changes
                raise NonFiniteFrameError(hit[0], step, time, hit[1])
        last = self._faces_given                      # compared in the caller's dtype: no cast
        changed = last is None or F.shape != last.shape or F.dtype != last.dtype or not np.array_equal(F, last)
        if changed:
            self._faces = np.array(as_faces(F, n), copy=True)
            self._faces_given = F.copy()
            self._topology_id += 1
        preview = self._previews.take(self.frames, time, changed)        # the writer's rule, the same times
        if velocities is not None and not self.store_velocities and not preview:
            velocities = None                         # not a preview frame: no arrows to draw
        frame = Frame(time=time, step=step, vertices=X, faces=self._faces, tension=tension, velocities=velocities,
                      centroid=centroid, action=action, reward=reward,
                      diagnostics=diagnostics or {}, index=self.frames, topology_id=self._topology_id,
                      regulator=regulator, flow=flow, walls=walls_cfg, cell_offsets=cell_offsets)
        self.transport.send(rawstate.encode(frame, include_faces=changed))
        if walls is not None:
            self._walls_given = walls
            if walls_cfg is not None:
                self._walls_cfg = walls_cfg
        self.frames += 1
        return True

    def record_simulation(self, sim, *, action=None, reward=None, diagnostics: dict | None = None,
                          force: bool = False) -> bool:
        """Record a :class:`solver.Simulation`'s current state.

        Computing the state's velocities may raise the solver's ``SolverError`` (e.g.
        ``NonFiniteError``), a non-finite tension raises :class:`~.errors.NonFiniteFrameError`;
        either way nothing is written.  For a periodic patch the undefined (NaN) ``volume`` and
        ``total_mean_curvature`` of ``sim.diagnostics()`` are recorded as None.  The regulator
        (``sim.regulator``) and a linear external flow (``sim.flow``: a uniform or shear scene flow,
        a ``LinearFlow``; not a callable one) are recorded with the frame."""
        if not force and self.calls % self.stride:
            self.calls += 1
            return False
        walls = sim.scene.walls
        if diagnostics is None:
            en = sim.energies
            diagnostics = {"energy": en.total, **{"energy_" + k: e for k, e in en.items()}}
            if walls:                                  # the wall series of the plots
                diagnostics["wall_forces"] = sim.wall_forces().tolist()
                diagnostics["contact_area"] = sim.contact_area().tolist()
        elif sim.mesh.is_periodic and any(k in diagnostics for k in PERIODIC_UNDEFINED):
            diagnostics = {k: (None if k in PERIODIC_UNDEFINED and isinstance(v, float) and math.isnan(v) else v)
                           for k, v in diagnostics.items()}
        preview = self._previews.due(self.frames, float(sim.time), False)
        return self.record(time=sim.time, step=sim.step_count, vertices=sim.vertices, faces=sim.faces,
                           tension=sim.tension_values,
                           velocities=sim.velocities if self.store_velocities or preview else None, action=action,
                           reward=reward, diagnostics=diagnostics, force=True,
                           regulator=getattr(sim, "regulator", None),
                           flow=linear_flow_params(getattr(sim, "flow", None), strict=False),
                           walls=walls if walls or self._walls_cfg else None)

    # -- control ------------------------------------------------------------------------------
    @property
    def flushed_frames(self) -> int:
        """Frames known to be on disk (as of the writer's last report)."""
        return self.transport.flushed_frames

    def flush(self, wait: bool = True) -> int:
        """Ask the writer to flush now; with ``wait`` block until it has."""
        if self._closed:
            raise RecordingError("flush() on a closed Recorder")
        return self.transport.flush(wait)

    def close(self, *, failure: dict | None = None, **summary) -> dict:
        """Finish the files (waits for the writer to drain its queue); returns
        ``{"frames": n, "files": [...]}``.  ``failure`` (e.g. ``SolverError.as_dict()``) is
        stored in the files' summary metadata.  Calling it twice is harmless."""
        if self._closed:
            return self.result or {"frames": self.frames, "files": [str(p) for p in self.paths.values()]}
        self._closed = True
        try:
            if failure is not None:
                summary["failure"] = failure
            summary.setdefault("calls", self.calls)
            self.result = {k: v for k, v in self.transport.close_recording(summary).items() if k != "event"}
        finally:
            if self._own_transport:
                self.transport.shutdown()
        return self.result

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc is not None and not self._closed:
            try:
                self.close(ended=f"{exc_type.__name__}: {exc}")
            except Exception:
                pass
        else:
            self.close()
        return False
