"""The rerun sink: writes a ``.rrd`` file (no viewer needed) and optionally streams to a viewer.

Entities (timelines ``frame``, ``step`` and ``sim_time``; 1 τ of simulated time shows as 1 s):

* ``world/cell``           ``Mesh3D``: vertex positions and colours (tension on ``RdBu_r`` over a
  range fixed per recording, see :mod:`.colormap`) every preview frame, with vertex normals (shaded, so
  that a uniform cell's flattening shows) in a scene with a horizontal plane (:func:`eye_for_walls`); the triangle indices
  whenever the topology changes (temporal, never static: static data would hide later
  topologies); the tension (and the regulator, when frames carry one) as extra components;
* ``world/cells/<i>``      a population's cell i (``Mesh3D``, as ``world/cell`` is for one cell, with vertex
  normals: the cells are shaded), in place of ``world/cell``; each frame and triangle list with its CRC-32
  (:func:`.integrity.cell_checksum`, :func:`.integrity.faces_checksum`);
* ``world/cell/velocity``  ``Arrows3D`` at up to ``max_arrows`` vertices, the fastest so far
  ``arrow_fraction`` · R long (:mod:`.arrows`);
* ``world/flow``           ``Arrows3D`` (teal) of the external flow u_e, when frames carry one, on a
  horizontal lattice around the cell (:class:`.arrows.FlowArrows`; logged when the cell enters
  another lattice cell or the flow changes), with the exact flow [U₀, G, x₀] (float64) as the
  extra component ``flow``;
* ``world/cell_frame``     ``Transform3D`` to the centroid: the 3D view's origin, so the camera
  follows the cell while the path and target stay in the world frame;
* ``world/centroid``       ``Points3D``; ``world/path`` the centroid's path (``LineStrips3D``);
* ``world/target``         ``Ellipsoids3D`` (static): the target and its radius, when known, labelled
  "target" on the target itself; the label is drawn over the scene, so it stays visible when the
  target lies inside the membrane (as it mostly does: targets are 8–12 l away, R = 10), while the
  sphere is then hidden by the opaque membrane;
* ``world/walls/<i>``      ``Mesh3D`` (translucent grey, :data:`.walls.WALL_COLOR`): wall i drawn at the
  frame where its placement changed (or where the cell neared the side of an unbounded wall's
  drawing box, :mod:`.walls`), with vertex normals to the free side; ``world/walls`` holds the
  placement (``walls_json``, the wall configs as UTF-8 JSON bytes) at each change;
* ``walls/force/<i>``, ``walls/contact_area/<i>``  ``Scalars``: |F_i| [Γ₀ l] the cell exerts on wall i and the
  membrane area [l²] within its contact range (runs with walls);
* ``metrics/<name>``       ``Scalars``: volume, area, energy, speed, max_speed, reward, and what the
  plots show (volume_change, area_change, energy_change [%], tension_polarity,
  regulator_polarity, distance_to_target, return = the cumulative reward); ``action`` one series
  per action component;
* ``cellenv/metadata``     a static ``TextDocument`` holding the metadata JSON (scene, version);
  ``cellenv/legend`` the colour map, its range and the arrow scale.

Everything per frame is buffered and sent as columns (``send_columns``: one chunk per entity and
send) at each flush (every second: what a flush reported is on disk, even if the process is then
killed) and when the buffer holds ``chunk_bytes``.  At close the file is compacted (``rerun rrd
optimize``, to a temporary file that then replaces it): a finished recording holds few, large
chunks, about one per entity (:func:`.view_check.chunk_counts`).  The blueprint is sent again at close with y ranges
that include 0 (relative changes at least ±``MIN_PERCENT`` %), so a quantity that is constant
up to round-off reads as a flat line instead of autoscaled noise.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .frame import Frame
from .integrity import (CHECKSUM, FACES_CHECKSUM, cell_checksum, faces_checksum, frame_checksum, text_checksum,
                        time_ns)

METRICS = ("volume", "area", "energy", "speed", "max_speed", "reward", "return", "volume_change", "area_change",
           "energy_change", "tension_polarity", "regulator_polarity", "distance_to_target", "shape_error")
METADATA_ENTITY = "cellenv/metadata"
LEGEND_ENTITY = "cellenv/legend"
CELL_FRAME = "world/cell_frame"
FLOW_ENTITY = "world/flow"
FLOW_COLOR = (0, 190, 175, 255)       # teal: the flow (velocity arrows orange, target green, path magenta)
MIN_PERCENT = 0.5            # relative-change plots span at least ±0.5 %
MIN_FORCE = 1e-3             # force plots span at least [0, 0.001] Γ₀ l: round-off reads as a flat 0
MIN_POLARITY = 1e-3          # the polarity plot spans at least [0, 0.001]: a uniform cell's round-off reads as 0
# (view name, entities, y unit); a plot is left out when none of its entities was logged
PLOTS = (("volume ΔV/V₀ [%]", ("metrics/volume_change",), "percent"),
         ("area ΔA/A₀ [%]", ("metrics/area_change",), "percent"),
         ("energy ΔE/|E₀| [%]", ("metrics/energy_change",), "percent"),
         ("speed [l/τ]", ("metrics/speed", "metrics/max_speed"), "positive"),
         ("polarity", ("metrics/tension_polarity", "metrics/regulator_polarity"), "polarity"),
         ("action components", ("action",), "signed"),
         ("return (cumulative reward)", ("metrics/return",), "signed"),
         ("distance to the target [l]", ("metrics/distance_to_target",), "positive"),
         ("shape error ‖q − q*‖ (l = 2 coefficients)", ("metrics/shape_error",), "positive"))
#: plots of a group of series, one per wall (or cell): (view name, entity root, y unit); entities ``root/<i>``
GROUP_PLOTS = (("cell speed [l/τ]", "cells/speed", "positive"),
               ("cell volume ΔV/V₀ [%]", "cells/volume_change", "percent"),
               ("cell–cell contact area per cell [l²]", "cells/contact_area", "positive"),
               ("net contact force on each cell |Σ_j F_ij| [Γ₀ l]", "cells/contact_force", "force"),
               ("wall force |F| [Γ₀ l]", "walls/force", "force"),
               ("wall contact area [l²]", "walls/contact_area", "positive"))
#: a population frame's per-cell metric prefixes (.cell_metrics) and their entity roots
CELL_SERIES = (("cell_speed_", "cells/speed/"), ("cell_volume_change_", "cells/volume_change/"),
               ("cell_contact_area_", "cells/contact_area/"), ("cell_contact_force_", "cells/contact_force/"),
               ("wall_force_", "walls/force/"), ("wall_contact_area_", "walls/contact_area/"))
CELLS_ENTITY = "world/cells"
#: legend name and colour (RGBA) of each plotted series; the action's components take ACTION_COLORS
SERIES = {"metrics/volume_change": ("ΔV/V₀", (31, 119, 180, 255)),
          "metrics/area_change": ("ΔA/A₀", (44, 160, 44, 255)),
          "metrics/energy_change": ("ΔE/|E₀|", (214, 39, 40, 255)),
          "metrics/speed": ("centroid", (200, 0, 200, 255)),
          "metrics/max_speed": ("fastest vertex", (255, 170, 30, 255)),
          "metrics/tension_polarity": ("tension |P| [Γ]", (214, 39, 40, 255)),
          "metrics/regulator_polarity": ("regulator", (68, 1, 84, 255)),
          "metrics/return": ("return", (31, 119, 180, 255)),
          "metrics/distance_to_target": ("distance", (40, 200, 70, 255)),
          "metrics/shape_error": ("‖q − q*‖", (148, 103, 189, 255))}
#: matplotlib's tab10, one colour per action component (cycled beyond 10)
ACTION_COLORS = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
                 (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207))
#: a plot with several series runs its time axis this share of the run's duration past the last frame:
#: its legend (top right) sits in that empty strip, beside the data, whatever the number of series
LEGEND_MARGIN = 0.3
GHOST_ENTITY = CELL_FRAME + "/target_shape"
GHOST_COLOR = (150, 110, 230, 140)         # translucent violet: the target shape
#: drawn at 0.4 × the cell's size, 1.2 R to the right of and 1.3 R above the centroid as the camera sees it
GHOST_SCALE, GHOST_RIGHT, GHOST_UP = 0.4, 1.2, 1.3


def ghost_vertices(shape: dict, radius: float, eye=None) -> np.ndarray:
    """(K, 3) float32 vertices of a target shape (unit mean radius, centred) as drawn in the cell's frame:
    ``GHOST_SCALE`` × ``radius`` in size, in the top right corner of the view beside the cell (``GHOST_RIGHT``,
    ``GHOST_UP`` × ``radius`` from the centroid, in the plane facing the camera ``eye``, default
    :func:`eye_direction`).  Beside the cell, not around it: a shape the cell holds would coincide with
    its membrane and flicker through it."""
    e = eye_direction() if eye is None else np.asarray(eye, dtype=float)
    f = -e / np.linalg.norm(e)                              # the view direction
    right = np.cross(f, [0.0, 0.0, 1.0])
    right = right / np.linalg.norm(right) if np.linalg.norm(right) > 0 else np.array([1.0, 0.0, 0.0])
    up = np.cross(right, f)
    V = np.asarray(shape["vertices"], dtype=float) * (GHOST_SCALE * radius) \
        + radius * (GHOST_RIGHT * right + GHOST_UP * up)
    return V.astype(np.float32)


def action_names(dim: int) -> list[str]:
    """Legend names of an action's components: ``a[0]`` ... ``a[dim-1]``."""
    return [f"a[{i}]" for i in range(dim)]


def eye_direction(towards=None) -> np.ndarray:
    """Unit vector from the centroid to the camera: oblique from above, from the side of
    ``towards`` (the target direction) so that the cell and what lies ahead both show."""
    up = np.array([0.0, 0.0, 1.0])
    if towards is None or not np.linalg.norm(towards) > 0:
        e = np.array([0.4, -1.0, 0.5])
    else:
        d = np.asarray(towards, dtype=float) / np.linalg.norm(towards)
        side = np.cross(d, up) if abs(d[2]) < 0.95 else np.cross(d, [1.0, 0.0, 0.0])
        side /= np.linalg.norm(side)
        e = side - 0.35 * d + 0.45 * np.cross(side, d)
    return e / np.linalg.norm(e)


#: the camera's direction for a scene with a horizontal plane (the adhesion substrate, the plates): 7° above
#: the horizon, so that the view shows the cell's side, its contact with the plane (and, at 3.5 R, stays below
#: an upper plate instead of looking down through it onto a disc)
SIDE_EYE = (0.4, -1.0, 0.13)


def eye_for_walls(walls) -> np.ndarray | None:
    """The camera direction :data:`SIDE_EYE` (unit) when ``walls`` (wall configs, as in ``scene.json``) hold a
    plane whose normal is within 25° of vertical; else None (the default :func:`eye_direction`)."""
    for w in walls or ():
        n = np.asarray(w.get("normal", ()) if isinstance(w, dict) and w.get("type") == "plane" else (), dtype=float)
        if n.shape == (3,) and np.linalg.norm(n) > 0 and abs(n[2]) / np.linalg.norm(n) > np.cos(np.radians(25)):
            e = np.asarray(SIDE_EYE, dtype=float)
            return e / np.linalg.norm(e)
    return None


def group_plots(logged) -> tuple:
    """The :data:`GROUP_PLOTS` that have series among ``logged`` (entity names), as PLOTS-like
    ``(name, entities, kind)`` rows, entities sorted by index."""
    out = []
    for name, root, kind in GROUP_PLOTS:
        ents = [e for e in (logged or ()) if e.startswith(root + "/") and e[len(root) + 1:].isdigit()]
        if ents:
            out.append((name, tuple(sorted(ents, key=lambda e: int(e.rsplit("/", 1)[1]))), kind))
    return tuple(out)


def group_style(entity: str):
    """(legend name, RGBA) of a group series ``root/<i>`` (tab10 by index), or None."""
    for _, root, _ in GROUP_PLOTS:
        if entity.startswith(root + "/") and entity[len(root) + 1:].isdigit():
            i = int(entity[len(root) + 1:])
            label = "wall" if root.startswith("walls") else "cell"
            return f"{label} {i}", ACTION_COLORS[i % len(ACTION_COLORS)] + (255,)
    return None


#: a population's per-cell plots show one legend (every plot colours cell i alike), in the first of them, which
#: is k/LEGEND_ROWS_PER_SHARE plain plots tall for k cells (at least one), so that all k entries fit (rerun cuts
#: off a legend taller than its plot: 3 of 7 cells showed in four plain plots)
LEGEND_ROWS_PER_SHARE = 2.4


def plot_rows(logged=None, legends=()) -> list:
    """The time-series plots of the layout, top to bottom, as ``(name, entities, kind, legend, share)``:
    :data:`PLOTS` and the :func:`group_plots` with data in ``logged`` (all when None), ``legend`` whether the
    plot shows its legend (it is among ``legends``; of the per-cell ``cells/...`` plots only the first
    does) and ``share`` its height relative to a plain plot's (that legend plot: k/LEGEND_ROWS_PER_SHARE for
    k cells, at least 1)."""
    rows, cell_legend = [], False
    for name, entities, kind in PLOTS + group_plots(logged):
        if logged is not None and not any(e in logged for e in entities):
            continue
        legend, share = name in legends, 1.0
        if legend and all(e.startswith("cells/") for e in entities):
            legend, cell_legend = not cell_legend, True
            if legend:
                share = max(1.0, len(entities) / LEGEND_ROWS_PER_SHARE)
        rows.append((name, entities, kind, legend, share))
    return rows


def blueprint(ranges: dict | None = None, logged=None, radius: float = 10.0, duration: float | None = None,
              eye=None, legends=(), time_span=None):
    """The layout: the 3D view following the cell, and the plots on separate axes.

    ``ranges`` maps a plot's name to its y range; ``logged`` (entity names) drops empty plots;
    ``legends`` names the plots that show a legend (those with several series, :func:`plot_rows`: it sits in
    the top right corner, in the strip :data:`LEGEND_MARGIN` of the run's ``time_span`` (first, last [τ])
    past its end, so that it covers no data; every plot then spans that strip, so that one time lies at one
    x in all of them); ``radius`` (R [l]) places the camera
    3.5 R from the centroid along ``eye`` (a direction, default :func:`eye_direction`); ``duration``
    [τ] sets the playback speed so that the run plays in about 20 s on the ``sim_time`` timeline."""
    import rerun.blueprint as rrb
    whole = rrb.TimeAxis(view_range=rrb.TimeRange(start=rrb.TimeRangeBoundary.infinite(),
                                                  end=rrb.TimeRangeBoundary.infinite()))
    plots, shares = [], []
    rows = plot_rows(logged, legends)
    axis_x = whole
    if any(r[3] for r in rows) and time_span is not None and time_span[1] > time_span[0]:
        t0, t1 = (float(t) for t in time_span)
        axis_x = rrb.TimeAxis(view_range=rrb.TimeRange(
            start=rrb.TimeRangeBoundary.infinite(),
            end=rrb.TimeRangeBoundary.absolute(seconds=t1 + LEGEND_MARGIN * (t1 - t0))))
    for name, entities, _, shown, share in rows:
        rng = (ranges or {}).get(name)
        axis = rrb.ScalarAxis(range=rng, zoom_lock=False) if rng is not None else None
        legend = rrb.PlotLegend(corner=rrb.Corner2D.RightTop, visible=shown)
        plots.append(rrb.TimeSeriesView(name=name, origin="/", contents=[f"/{e}" for e in entities], axis_y=axis,
                                        axis_x=axis_x, plot_legend=legend))
        shares.append(share)
    e = (3.5 * radius * (eye_direction() if eye is None else np.asarray(eye, dtype=float))).tolist()
    eye = rrb.EyeControls3D(position=e, look_target=[0.0, 0.0, 0.0], eye_up=[0.0, 0.0, 1.0])
    speed = max(float(duration) / 20.0, 1.0) if duration else 10.0
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin=CELL_FRAME, contents=["/world/**"], name="cell (camera follows the centroid)",
                              eye_controls=eye),
            rrb.Vertical(*plots, row_shares=shares or None),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="sim_time", playback_speed=speed, state="collapsed"),   # the plots get the height
        collapse_panels=True,
    )


def y_range(values: np.ndarray, kind: str) -> tuple[float, float] | None:
    """A y range that includes 0 and the data (5 % margin); ±``MIN_PERCENT`` at least for %, up to
    ``MIN_FORCE`` at least for a force, up to ``MIN_POLARITY`` for the polarity."""
    v = values[np.isfinite(values)]
    if not v.size:
        return None
    lo, hi = min(float(v.min()), 0.0), max(float(v.max()), 0.0)
    if kind == "percent":
        lo, hi = min(lo, -MIN_PERCENT), max(hi, MIN_PERCENT)
    elif kind == "force":
        hi = max(hi, MIN_FORCE)
    elif kind == "polarity":
        hi = max(hi, MIN_POLARITY)
    if hi <= lo:
        hi = lo + 1.0
    pad = 0.05 * (hi - lo)
    return (lo - pad if lo < 0 else lo), hi + pad


def compact_rrd(path) -> bool:
    """Merge the chunks of a finished ``.rrd`` (``rerun rrd optimize``, chunks up to 8 MiB); the
    file is replaced only when that succeeded, so a failure leaves the original (valid) file."""
    import os
    import subprocess
    import sys
    path = Path(path)
    tmp = path.with_name(f".{path.name}.compact.rrd")
    cmd = [sys.executable, "-P", "-m", "rerun_cli", "rrd", "optimize", "--max-size", "8MiB", "--max-rows", "1000000",
           "--max-rows-if-unsorted", "1000000", str(path), "-o", str(tmp)]
    try:
        ok = subprocess.run(cmd, capture_output=True, timeout=300).returncode == 0 and tmp.is_file()
    except (OSError, subprocess.SubprocessError):
        ok = False
    if ok:
        os.replace(tmp, path)
    else:
        tmp.unlink(missing_ok=True)
    return ok



def _arrow_columns(batch, radius: float, colour) -> list:
    """rerun Arrows3D columns of a batch of ``(frame, origins (k, 3), vectors (k, 3), ...)`` entries,
    partitioned per frame; every arrow of radius ``radius`` in the RGBA ``colour``."""
    import rerun as rr
    n = [len(a[1]) for a in batch]
    total = sum(n)
    cols = rr.Arrows3D.columns(origins=np.concatenate([a[1] for a in batch]),
                               vectors=np.concatenate([a[2] for a in batch]),
                               radii=np.full(total, radius, np.float32),
                               colors=np.tile(np.array(colour, np.uint8), (total, 1)))
    return list(cols.partition(n))

class RerunSink:
    """Writes frames to ``path`` (a ``.rrd`` file); ``viewer=True`` also spawns a live viewer."""

    suffix = ".rrd"

    def __init__(self, path, metadata: dict, *, recording_id: str | None = None, viewer: bool = False,
                 target=None, target_radius: float | None = None, target_shape=None, path_every: int = 10,
                 chunk_bytes: int = 8 << 20, compact: bool = True):
        import rerun as rr
        self.rr = rr
        self.path = Path(path)
        self.path_every = max(int(path_every), 1)
        self.chunk_bytes = int(chunk_bytes)
        self.compact = bool(compact)
        self._previews = 0
        self._sends = 0
        self._cell_faces = None              # a population's per-cell triangles in force
        walls = (metadata.get("scene") or {}).get("walls")
        # one cell is drawn with vertex normals (shaded) against a horizontal plane (plates, a substrate), where
        # its flattening is the picture; elsewhere unshaded, where its colours read truest
        self._shaded = eye_for_walls(walls if isinstance(walls, list) else None) is not None
        self._new_batch()
        self._scalars: dict[str, tuple[list, list, list, list]] = {}
        self._series: dict[str, list] = {}   # every value per scalar entity, for the plots' y ranges
        self._t_first = self._t_last = None
        scene_radius = (metadata.get("scene") or {}).get("radius")
        self._radius = float(scene_radius) if isinstance(scene_radius, (int, float)) and scene_radius > 0 else None
        self._eye = None
        self._has_target = target is not None
        if target is not None:
            start = (metadata.get("source") or {}).get("start")
            self._eye = eye_direction(np.asarray(target, dtype=float) - np.asarray(start if start is not None
                                                                                    else np.zeros(3)))
        else:
            walls = (metadata.get("scene") or {}).get("walls")
            self._eye = eye_for_walls(walls if isinstance(walls, list) else None)
        rec = rr.RecordingStream("cellenv", recording_id=recording_id)
        # One blueprint per file, sent at close (empty plots dropped, y ranges set): a file holding two
        # blueprint stores opens with either of them, depending on the order compaction leaves.
        if viewer:
            rec.spawn(connect=False)
            rec.set_sinks(rr.FileSink(str(self.path)), rr.GrpcSink())
            self._live_layout(rr, recording_id)
        else:
            rec.save(str(self.path))
        self.rec = rec
        text = json.dumps(metadata, default=str)
        rec.log(METADATA_ENTITY, rr.TextDocument(text, media_type="text/plain"),
                rr.AnyValues(**{CHECKSUM: float(text_checksum(text))}), static=True)
        if target is not None:
            r = float(target_radius) if target_radius else 1.0
            # the label sits on the target itself; it is drawn over the 3D scene, so it stays visible when the
            # target lies inside the membrane (as it mostly does: targets are 8–12 l away, R = 10)
            rec.log("world/target", rr.Ellipsoids3D(centers=[target], half_sizes=[[r, r, r]], colors=[40, 200, 70],
                                                    fill_mode="solid", labels=["target"], show_labels=True),
                    static=True)
        if target_shape is not None:
            self._log_target_shape(target_shape)

    def _log_target_shape(self, shape) -> None:
        """The target shape as a translucent mesh beside the cell that follows the centroid (:func:`ghost_vertices`)."""
        V = ghost_vertices(shape, self._radius or 10.0, self._eye)
        rr = self.rr
        self.rec.log(GHOST_ENTITY, rr.Mesh3D(vertex_positions=V, triangle_indices=np.asarray(shape["faces"], np.uint32),
                                             albedo_factor=GHOST_COLOR), static=True)
        top = V[np.argmax(V[:, 2])]
        self.rec.log(GHOST_ENTITY + "/label", rr.Points3D([top], radii=0.0, labels=["target shape"], show_labels=True,
                                                          colors=[GHOST_COLOR[:3]]), static=True)

    def _live_layout(self, rr, recording_id) -> None:
        """The initial layout for a live viewer only (a blueprint-only stream, not in the file)."""
        expected = {e for _, entities, _ in PLOTS for e in entities}
        if not self._has_target:
            expected.discard("metrics/distance_to_target")
        try:
            live = rr.RecordingStream("cellenv", recording_id=recording_id)
            live.connect_grpc(default_blueprint=blueprint(logged=expected, radius=self._radius or 10.0,
                                                          eye=self._eye))
            live.flush()
            live.disconnect()
        except Exception:            # the viewer then starts with its own layout until the close
            pass

    def write_legend(self, legend: dict) -> None:
        """The colour map, its fixed range and the arrow scale (static, once)."""
        lo, hi = legend["range"]
        text = (f"colour: {legend['field']} on matplotlib's {legend['colormap']} over [{lo:.4g}, {hi:.4g}] "
                f"(end colours saturate)\nvelocity arrows: the fastest so far is {legend['arrow_fraction']:g} R "
                f"= {legend['arrow_max_length']:.3g} l long\n"
                + (f"flow arrows (teal): u_e on a lattice of spacing {legend['flow_spacing']:.3g} l, "
                   f"{legend['flow_arrow_scale']:.3g} l long per l/τ\n" if legend.get("flow_arrow_scale") else "")
                + json.dumps(legend))
        self._radius = legend["arrow_max_length"] / legend["arrow_fraction"] if legend["arrow_fraction"] else None
        self.rec.log(LEGEND_ENTITY, self.rr.TextDocument(text, media_type="text/plain"), static=True)

    def write_walls(self, frame: Frame, draw, clear, configs=None) -> None:
        """Wall meshes ``draw`` [(i, V, F), ...] and ``clear`` (indices) at ``frame``; ``configs`` the new
        placement (stored as ``world/walls``'s ``walls_json``) when it changed."""
        rr, rec = self.rr, self.rec
        idx = self._indexes([(int(frame.index), int(frame.step), float(frame.time))])
        from .walls import WALL_COLOR, vertex_normals
        for i, V, F in draw:
            ent = f"world/walls/{i}"
            pos = rr.Mesh3D.columns(vertex_positions=V.astype(np.float32),
                                    vertex_normals=vertex_normals(V, F).astype(np.float32)).partition([len(V)])
            tri = rr.Mesh3D.columns(triangle_indices=F.astype(np.uint32)).partition([len(F)])
            col = rr.Mesh3D.columns(albedo_factor=[WALL_COLOR])
            rr.send_columns(ent, indexes=idx, columns=[*pos, *tri, *col], recording=rec)
        for i in clear:
            rr.send_columns(f"world/walls/{i}", indexes=idx, columns=rr.Clear.columns(is_recursive=[False]),
                            recording=rec)
        if configs is not None:
            blob = np.frombuffer(json.dumps(configs).encode(), np.uint8)
            rr.send_columns("world/walls", indexes=idx, columns=[self._list_column("walls_json", [(None, blob)])],
                            recording=rec)
        self._sends += 1

    # -- per frame --------------------------------------------------------------------------
    def write(self, frame: Frame, faces: np.ndarray, topology_changed: bool, preview: bool,
              levels: np.ndarray | None, metrics: dict, centroid: np.ndarray, path: np.ndarray | None,
              arrows, colors=None, flow_arrows=None) -> None:
        """Buffer one frame: scalars always; the mesh, arrows, centroid and path if ``preview``.
        ``levels`` index the writer's colour table ``colors`` (rgba32, (256,)); ``flow_arrows``
        (origins, vectors, changed) of the external flow (logged when changed)."""
        if self._t_first is None:
            self._t_first = float(frame.time)
        self._t_last = float(frame.time)
        scalars, a = {}, None
        for name in METRICS:
            v = metrics.get(name)
            if v is not None and np.isfinite(v):
                self._push(f"metrics/{name}", frame, v)
                scalars[name] = float(v)
        for name, v in metrics.items():
            if (name.startswith("wall_") or name.startswith("cell_")) and v is not None and np.isfinite(v):
                for prefix, root in CELL_SERIES:
                    if name.startswith(prefix) and name[len(prefix):].isdigit():
                        self._push(root + name[len(prefix):], frame, v)
                        break
        if frame.action is not None:
            a = np.asarray(frame.action, dtype=float).ravel()
            if a.size:
                self._push("action", frame, a)
        if preview:
            self._buffer_preview(frame, faces, topology_changed, levels, centroid, path, arrows, colors)
            if flow_arrows is not None and flow_arrows[2] and frame.flow is not None:
                self._batch["flow"].append(((frame.index, frame.step, float(frame.time)),
                                            flow_arrows[0].astype(np.float32), flow_arrows[1].astype(np.float32),
                                            np.asarray(frame.flow, dtype=np.float64)))
            # what the loader will read back of this frame, so that corruption cannot load silently
            if frame.cell_offsets is None:
                self._batch[CHECKSUM].append(((frame.index, frame.step, float(frame.time)), float(frame_checksum(
                    frame.index, frame.step, time_ns(frame.time), frame.vertices, frame.tension, centroid, scalars, a))))
        if self._bytes >= self.chunk_bytes:
            self._send()

    def _buffer_preview(self, frame, faces, topology_changed, levels, centroid, path, arrows, colors):
        b = self._batch
        X = frame.vertices
        row = (frame.index, frame.step, float(frame.time))
        rgba = colors[levels] if levels is not None and colors is not None else None
        if frame.cell_offsets is not None:          # a population: each cell its own entity
            b["cells"].append((row, X.astype(np.float32), rgba, frame.cell_offsets,
                               faces if topology_changed else None,
                               None if frame.tension is None else frame.tension.astype(np.float32)))
        else:
            normals = None
            if self._shaded:                            # a cell against walls: shaded, so that its shape shows
                from .walls import vertex_normals
                normals = vertex_normals(np.asarray(X, dtype=np.float64), np.asarray(faces)).astype(np.float32)
            b["mesh"].append((row, X.astype(np.float32), rgba, normals))
            if topology_changed:
                b["faces"].append((row, np.asarray(faces, dtype=np.uint32), float(faces_checksum(faces))))
            if frame.tension is not None:
                b["tension"].append((row, frame.tension.astype(np.float32)))
        reg = getattr(frame, "regulator", None)
        if reg is not None:
            b["regulator"].append((row, np.asarray(reg, dtype=np.float32)))
        if arrows is not None:
            b["arrows"].append((row, arrows[0].astype(np.float32), arrows[1].astype(np.float32)))
        if centroid is not None:
            b["centroid"].append((row, np.asarray(centroid, dtype=np.float32)))
            if self._previews % self.path_every == 0 and path is not None and len(path) >= 2:
                b["path"].append((row, np.asarray(path, dtype=np.float32)))
        self._previews += 1
        self._bytes += 20 * len(X)

    def _new_batch(self):
        self._batch = {k: [] for k in ("mesh", "faces", "tension", "regulator", "arrows", "centroid", "path",
                                       "flow", "cells", CHECKSUM)}
        self._bytes = 0

    def _indexes(self, rows):
        rr = self.rr
        return [rr.TimeColumn("frame", sequence=[r[0] for r in rows]),
                rr.TimeColumn("step", sequence=[r[1] for r in rows]),
                rr.TimeColumn("sim_time", duration=[r[2] for r in rows])]

    def _send_frames(self):
        rr, b, rec = self.rr, self._batch, self.rec
        R = self._radius or 1.0
        mesh = b["mesh"]
        extra = {name: b[name] for name in ("tension", "regulator") if b[name]}
        if mesh:
            rows = [m[0] for m in mesh]
            lengths = [len(m[1]) for m in mesh]
            X = np.concatenate([m[1] for m in mesh])
            kw = {}
            if all(m[2] is not None for m in mesh):
                kw["vertex_colors"] = np.concatenate([m[2] for m in mesh])
            if all(m[3] is not None for m in mesh):
                kw["vertex_normals"] = np.concatenate([m[3] for m in mesh])
            cols = rr.Mesh3D.columns(vertex_positions=X, **kw)
            cols = list(cols.partition(lengths))
            if [r for r, _ in b[CHECKSUM]] == rows:
                cols.append(rr.AnyBatchValue.column(CHECKSUM, np.array([c for _, c in b[CHECKSUM]], np.float64)))
            for name in [n for n, items in extra.items() if [r for r, _ in items] == rows]:
                cols.append(self._list_column(name, extra.pop(name)))     # same rows: the same chunk
            rr.send_columns("world/cell", indexes=self._indexes(rows), columns=cols, recording=rec)
        for name, items in extra.items():
            rr.send_columns("world/cell", indexes=self._indexes([r for r, _ in items]),
                            columns=[self._list_column(name, items)], recording=rec)
        if b["faces"]:
            F = b["faces"]
            cols = rr.Mesh3D.columns(triangle_indices=np.concatenate([f[1] for f in F]))
            rr.send_columns("world/cell", indexes=self._indexes([f[0] for f in F]),
                            columns=[*cols.partition([len(f[1]) for f in F]),
                                     rr.AnyBatchValue.column(FACES_CHECKSUM, np.array([f[2] for f in F], np.float64))],
                            recording=rec)
        if b["cells"]:
            self._send_cells(b["cells"])
        if b["arrows"]:
            A = b["arrows"]
            rr.send_columns("world/cell/velocity", indexes=self._indexes([a[0] for a in A]),
                            columns=_arrow_columns(A, 0.012 * R, (255, 170, 30, 255)), recording=rec)
        if b["flow"]:
            W = b["flow"]
            rr.send_columns("world/flow", indexes=self._indexes([w[0] for w in W]),
                            columns=[*_arrow_columns(W, 0.012 * R, FLOW_COLOR),
                                     self._list_column("flow", [(w[0], w[3]) for w in W])],
                            recording=rec)
        if b["centroid"]:
            C = b["centroid"]
            pos = np.array([c[1] for c in C])
            idx = self._indexes([c[0] for c in C])
            rr.send_columns("world/centroid", indexes=idx,
                            columns=rr.Points3D.columns(positions=pos, radii=np.full(len(C), 0.08 * R, np.float32),
                                                        colors=np.tile(np.array([200, 0, 200, 255], np.uint8),
                                                                       (len(C), 1)),
                                                        labels=["centroid"] * len(C), show_labels=[True] * len(C)),
                            recording=rec)
            rr.send_columns(CELL_FRAME, indexes=idx, columns=rr.Transform3D.columns(translation=pos), recording=rec)
        if b["path"]:
            P = b["path"]
            cols = rr.LineStrips3D.columns(strips=[p[1] for p in P], radii=np.full(len(P), 0.02 * R, np.float32),
                                           colors=np.tile(np.array([200, 0, 200, 255], np.uint8), (len(P), 1)))
            rr.send_columns("world/path", indexes=self._indexes([p[0] for p in P]),
                            columns=cols.partition([1] * len(P)), recording=rec)
        self._new_batch()

    def _send_cells(self, rows) -> None:
        """A population's preview frames: cell i's vertices, their normals (the cells are shaded) and
        colours, tension, and triangles where the topology changed, to ``world/cells/<i>``."""
        from .cell_metrics import split_faces
        from .walls import vertex_normals
        rr, rec = self.rr, self.rec
        k = len(rows[0][3]) - 1
        per_row = []                                  # the per-cell faces in force at each row
        for r, X, c, o, F, t in rows:
            if F is not None or self._cell_faces is None:
                if F is None:
                    continue                          # no triangles yet (cannot happen: the first frame has them)
                self._cell_faces = split_faces(F, o)
                for i, Fi in enumerate(self._cell_faces):
                    cols = rr.Mesh3D.columns(triangle_indices=Fi.astype(np.uint32)).partition([len(Fi)])
                    crc = rr.AnyBatchValue.column(FACES_CHECKSUM, np.array([faces_checksum(Fi)], np.float64))
                    rr.send_columns(f"{CELLS_ENTITY}/{i}", indexes=self._indexes([r]), columns=[*cols, crc],
                                    recording=rec)
            per_row.append((r, X, c, o, t, self._cell_faces))
        for i in range(k):
            sel = [(r, X[o[i]:o[i + 1]], None if c is None else c[o[i]:o[i + 1]],
                    None if t is None else t[o[i]:o[i + 1]], fs[i]) for r, X, c, o, t, fs in per_row if len(o) == k + 1]
            if not sel:
                continue
            X = np.concatenate([s_[1] for s_ in sel])
            N = np.concatenate([vertex_normals(s_[1].astype(np.float64), s_[4]) for s_ in sel]).astype(np.float32)
            if all(s_[2] is not None for s_ in sel):
                cols = rr.Mesh3D.columns(vertex_positions=X, vertex_normals=N,
                                         vertex_colors=np.concatenate([s_[2] for s_ in sel]))
            else:
                cols = rr.Mesh3D.columns(vertex_positions=X, vertex_normals=N)
            cols = list(cols.partition([len(s_[1]) for s_ in sel]))
            if all(s_[3] is not None for s_ in sel):
                cols.append(self._list_column("tension", [(s_[0], s_[3]) for s_ in sel]))
            # what the loader will read back of this cell at each frame, so that corruption cannot load silently
            crc = [cell_checksum(r[0], r[1], time_ns(r[2]), i, Xi, ti) for r, Xi, _, ti, _ in sel]
            cols.append(rr.AnyBatchValue.column(CHECKSUM, np.array(crc, np.float64)))
            rr.send_columns(f"{CELLS_ENTITY}/{i}", indexes=self._indexes([s_[0] for s_ in sel]), columns=cols,
                            recording=rec)

    def _list_column(self, name, items):
        """An extra component ``name`` (one list per row, float32 or float64 as given) from
        ``[(row, values), ...]``."""
        import pyarrow as pa
        t = pa.array(np.concatenate([v for _, v in items]))
        offsets = pa.array(np.concatenate([[0], np.cumsum([len(v) for _, v in items])]).astype(np.int32))
        return self.rr.AnyBatchValue.column(name, pa.ListArray.from_arrays(offsets, t))

    def _series_style(self, entity, value) -> None:
        """Static legend names and colours of a series, logged with its first value."""
        rr = self.rr
        if entity == "action":
            n = int(np.size(value))
            cols = [ACTION_COLORS[i % len(ACTION_COLORS)] + (255,) for i in range(n)]
            style = rr.SeriesLines(names=action_names(n), colors=cols)
        elif entity in SERIES:
            name, colour = SERIES[entity]
            style = rr.SeriesLines(names=[name], colors=[colour])
        elif group_style(entity) is not None:
            name, colour = group_style(entity)
            style = rr.SeriesLines(names=[name], colors=[colour])
        else:
            return
        self.rec.log(entity, style, static=True)

    def legend_plots(self) -> set:
        """Names of the plots with several series (these show a legend)."""
        out = set()
        for name, entities, _ in PLOTS + group_plots(self._series):
            n = sum(int(np.size(self._series[e][0])) for e in entities if self._series.get(e))
            if n > 1:
                out.add(name)
        return out

    def _push(self, entity, frame, value):
        if entity not in self._scalars:
            self._series_style(entity, value)
        cols = self._scalars.setdefault(entity, ([], [], [], []))
        cols[0].append(frame.index)
        cols[1].append(frame.step)
        cols[2].append(float(frame.time))
        cols[3].append(value)
        self._series.setdefault(entity, []).append(value)
        self._bytes += 24 + 8 * np.size(value)

    def _send_scalars(self):
        rr = self.rr
        for entity, (idx, steps, times, values) in self._scalars.items():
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

    def _send(self):
        if self._bytes or any(c[0] for c in self._scalars.values()):
            self._sends += 1                      # each send adds about one chunk per entity
        self._send_frames()
        self._send_scalars()

    def plot_ranges(self) -> dict:
        """{plot name: (lo, hi)} for the plots that have data."""
        out = {}
        for name, entities, kind in PLOTS + group_plots(self._series):
            vals = [np.concatenate([np.ravel(np.asarray(v, dtype=float)) for v in self._series[e]])
                    for e in entities if self._series.get(e)]
            if vals:
                rng = y_range(np.concatenate(vals), kind)
                if rng is not None:
                    out[name] = rng
        return out

    def log_event(self, frame_index: int, text: str, level: str = "WARN") -> None:
        self.rec.set_time("frame", sequence=frame_index)
        self.rec.log("events", self.rr.TextLog(text, level=level))

    def flush(self) -> None:
        self._send()
        self.rec.flush()

    def close(self) -> None:
        self._send()
        duration = None if self._t_first is None else self._t_last - self._t_first
        plotted = {e for e, v in self._series.items() if len(v) >= 2}       # a single point is no plot
        self.rec.send_blueprint(blueprint(self.plot_ranges(), logged=plotted, radius=self._radius or 10.0,
                                          duration=duration, eye=self._eye, legends=self.legend_plots(),
                                          time_span=None if self._t_first is None else (self._t_first, self._t_last)),
                                make_active=True, make_default=True)
        self.rec.flush()
        self.rec.disconnect()
        if self.compact and self._sends > 2:      # one or two sends: already about one chunk per entity
            compact_rrd(self.path)
