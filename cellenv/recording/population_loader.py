"""Read a population recording back (:mod:`.population`): ``load_population(path)``.

Returns a :class:`PopulationTrajectory` whose ``cells`` is a list of k per-cell
:class:`~.loaders.Trajectory` objects (``traj.cells[i].vertices[t]`` is cell i's (N_i, 3) vertices at
frame t, ``traj.cells[i].faces[t]`` its faces, local to the cell; ``centroid`` (T, 3), ``tension``,
``velocities`` where recorded, ``diagnostics`` the cell's own entry), plus the shared ``time``, ``step``,
``walls`` and the contact matrices.  An MCAP file gives every cell's float64 state bitwise; a ``.rrd``
file the float32 positions and tension of its preview frames (no contact matrices: NaN), each cell's
frame and triangle list checked against its CRC-32 (:mod:`.integrity`).  A corrupt file raises
:class:`~.errors.RecordingFormatError` naming it, as for a single cell's recording.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .cell_metrics import split_faces
from .errors import RecordingFormatError
from .loaders import Trajectory, _diagnostic_centroid, _walls_per_frame, rrd_wall_changes, sniff
from .metadata import check_metadata, parse_value
from .metrics import mesh_geometry


@dataclass
class PopulationTrajectory:
    """k cells recorded together; ``len(traj)`` frames."""

    path: Path
    format: str
    metadata: dict
    time: np.ndarray                        # (T,)
    step: np.ndarray                        # (T,) int64
    cells: list                             # k Trajectory objects, one per cell
    contact_forces: np.ndarray              # (T, k, k, 3) [Γ₀ l]: [t, a, b] the force of cell b on cell a (NaN: none)
    contact_area: np.ndarray                # (T, k, k) [l²] (NaN: none)
    walls: list = field(default_factory=list)   # T tuples of solver walls (shared while unchanged)
    summary: dict = field(default_factory=dict)
    recovered: bool = False

    def __len__(self) -> int:
        return len(self.time)

    @property
    def k(self) -> int:
        return len(self.cells)

    @property
    def centroids(self) -> np.ndarray:
        """(T, k, 3) the cells' volume centroids."""
        return np.stack([c.centroid for c in self.cells], axis=1)

    @property
    def failure(self):
        return self.summary.get("failure")


def load_population(path, *, recover: bool = False) -> PopulationTrajectory:
    """Read a population ``.mcap`` or ``.rrd`` recording (a single cell's recording is refused by name:
    read it with :func:`~.loaders.load_trajectory`)."""
    p = Path(path)
    kind = sniff(p)
    return _from_mcap(p, recover) if kind == "mcap" else _from_rrd(p, recover)


def _k(p, meta) -> int:
    pop = meta.get("population") if isinstance(meta, dict) else None
    k = pop.get("k") if isinstance(pop, dict) else None
    if not pop:
        raise RecordingFormatError(p, "is a single cell's recording, not a population's: read it with "
                                      "cellenv.recording.load_trajectory")
    if not (isinstance(k, int) and not isinstance(k, bool) and k >= 1):
        raise RecordingFormatError(p, f"metadata.population.k = {k!r} is invalid: allowed is an integer >= 1")
    return k


def _cell_trajectory(p, fmt, meta, time, step, X, F, T, V, C, D, walls, summary, recovered, index):
    return Trajectory(path=p, format=fmt, metadata=meta, time=time, step=step, vertices=X, faces=F, tension=T,
                      velocities=V, centroid=np.array(C, dtype=float).reshape(-1, 3), action=[None] * len(X),
                      reward=np.full(len(X), math.nan), diagnostics=D,
                      topology_id=np.zeros(len(X), dtype=np.int64), summary=summary, recovered=recovered,
                      frame_index=index, regulator=[None] * len(X), walls=walls)


def _from_mcap(p: Path, recover: bool) -> PopulationTrajectory:
    from .loaders import _load_mcap
    u = _load_mcap(p, recover, population=True)
    k = _k(p, u.metadata)
    T = len(u)
    out = [{"X": [], "F": [], "T": [], "V": [], "C": [], "D": []} for _ in range(k)]
    forces = np.full((T, k, k, 3), np.nan)
    area = np.full((T, k, k), np.nan)
    cache = (None, None)
    for t in range(T):
        o = u.cell_offsets[t]
        if o is None or len(o) != k + 1:
            raise RecordingFormatError(p, f"frame {t}: its cell_offsets are {None if o is None else o.tolist()}: "
                                          f"allowed are k + 1 = {k + 1} vertex offsets")
        faces = u.faces[t]
        if cache[0] is not faces:
            try:
                cache = (faces, split_faces(faces, o))
            except ValueError as e:
                raise RecordingFormatError(p, f"frame {t}: {e}") from None
        d = u.diagnostics[t]
        per = d.get("cells") if isinstance(d.get("cells"), list) and len(d.get("cells")) == k else [{}] * k
        for i in range(k):
            c = out[i]
            X = u.vertices[t][o[i]:o[i + 1]]
            Fi = cache[1][i]
            c["X"].append(X)
            c["F"].append(Fi)
            c["T"].append(None if u.tension[t] is None else u.tension[t][o[i]:o[i + 1]])
            c["V"].append(None if u.velocities[t] is None else u.velocities[t][o[i]:o[i + 1]])
            di = per[i] if isinstance(per[i], dict) else {}
            cen = di.get("centroid")
            c["C"].append(_diagnostic_centroid(p, t, cen) if cen is not None else mesh_geometry(X, Fi)[2])
            c["D"].append(di)
        try:
            if d.get("contact_forces") is not None:
                forces[t] = np.asarray(d["contact_forces"], dtype=float).reshape(k, k, 3)
            if d.get("contact_area") is not None:
                area[t] = np.asarray(d["contact_area"], dtype=float).reshape(k, k)
        except (TypeError, ValueError):
            raise RecordingFormatError(p, f"frame {t}: its contact_forces/contact_area are not (k, k, 3)/(k, k) "
                                          f"with k = {k}") from None
        if not (np.isfinite(forces[t]).all() or d.get("contact_forces") is None) \
                or not (np.isfinite(area[t]).all() or d.get("contact_area") is None):
            raise RecordingFormatError(p, f"frame {t}: its contact_forces/contact_area hold NaN or inf (a recording "
                                          f"holds finite values only: the file is corrupt)")
    cells = [_cell_trajectory(p, "mcap", u.metadata, u.time, u.step, c["X"], c["F"], c["T"], c["V"], c["C"],
                              c["D"], u.walls, u.summary, u.recovered, u.frame_index) for c in out]
    return PopulationTrajectory(path=p, format="mcap", metadata=u.metadata, time=u.time, step=u.step, cells=cells,
                                contact_forces=forces, contact_area=area, walls=u.walls, summary=u.summary,
                                recovered=u.recovered)


def _from_rrd(p: Path, recover: bool) -> PopulationTrajectory:
    from .integrity import cell_checksum, faces_checksum, text_checksum
    from .rrd_reader import read_rrd
    (meta_text, meta_sum), rows, legacy, salvaged_at = read_rrd(p, recover=recover)
    if meta_text is None:
        raise RecordingFormatError(p, "holds no cellenv/metadata document: not a cellenv recording, or corrupt")
    if meta_sum is not None and float(meta_sum) != text_checksum(meta_text):
        raise RecordingFormatError(p, "its metadata document fails its checksum: the file is corrupt")
    meta = parse_value(p, "metadata", "document", meta_text)
    if not isinstance(meta, dict):
        raise RecordingFormatError(p, f"its metadata document is a {type(meta).__name__}, not a JSON object")
    check_metadata(p, meta)
    k = _k(p, meta)
    order = sorted(f for f, r in rows.items() if all(f"c{i}:vertices" in r for i in range(k)))
    if not order:
        raise RecordingFormatError(p, f"holds no frame with all {k} cells (world/cells/<i>)")
    out = [{"X": [], "F": [], "T": [], "C": []} for _ in range(k)]
    faces = [None] * k
    kept, times, steps, wall_cfg = [], [], [], []
    walls_at = rrd_wall_changes(p, rows, order)
    # a recording that checksums a cell's frames (or triangle lists) checksums every one of them: a frame
    # without its checksum is then corrupt, not an old file's
    summed = [any(f"c{i}:checksum" in rows[f] for f in order) for i in range(k)]
    faces_summed = [any(f"c{i}:faces_checksum" in r for r in rows.values()) for i in range(k)]
    carry = None
    for n_, f in enumerate(order):
        r = rows[f]
        carry = walls_at[n_] if walls_at[n_] is not None else carry
        for i in range(k):
            if f"c{i}:faces" in r:
                Fi = r[f"c{i}:faces"]
                if Fi.ndim != 2 or Fi.shape[1] != 3 or Fi.dtype.kind not in "ui":
                    raise RecordingFormatError(p, f"frame {f}: cell {i}'s triangles are not an (F, 3) integer array")
                if faces_summed[i] and (f"c{i}:faces_checksum" not in r or float(
                        r[f"c{i}:faces_checksum"].reshape(-1)[0]) != faces_checksum(Fi)):
                    raise RecordingFormatError(p, f"frame {f}: cell {i}'s triangle indices fail their checksum "
                                                  f"(corrupt file)")
                faces[i] = Fi.astype(np.int64)
        if any(F is None for F in faces):
            if salvaged_at is not None:
                continue
            raise RecordingFormatError(p, f"frame {f} has a cell without triangles and no earlier frame gave them")
        for i in range(k):
            X = r[f"c{i}:vertices"]
            if X.ndim != 2 or X.shape[1] != 3 or X.dtype != np.float32 or not np.isfinite(X).all() \
                    or faces[i].max() >= len(X):
                raise RecordingFormatError(p, f"frame {f}: cell {i}'s vertices are not (N, 3) finite float32 "
                                              f"positions for its triangles")
            t = r.get(f"c{i}:tension")
            if t is not None and (t.shape != (len(X),) or t.dtype != np.float32 or not np.isfinite(t).all()):
                raise RecordingFormatError(p, f"frame {f}: cell {i}'s tension is not {len(X)} finite float32 values")
            if summed[i] and (f"c{i}:checksum" not in r or float(r[f"c{i}:checksum"].reshape(-1)[0]) != cell_checksum(
                    f, r.get("step", -1), r.get("time_ns", -1), i, X, t)):
                raise RecordingFormatError(p, f"frame {f}: cell {i} fails its checksum: the file is corrupt")
            X = X.astype(np.float64)
            out[i]["X"].append(X)
            out[i]["F"].append(faces[i])
            out[i]["T"].append(None if t is None else t.astype(np.float64))
            out[i]["C"].append(mesh_geometry(X, faces[i])[2])
        kept.append(f)
        wall_cfg.append(carry)
        carry = None
        times.append(r["time_ns"] * 1e-9 if "time_ns" in r else math.nan)
        steps.append(r.get("step", -1))
    time, step = np.array(times, dtype=float), np.array(steps, dtype=np.int64)
    walls = _walls_per_frame(p, wall_cfg, meta)
    index = np.array(kept, dtype=np.int64)
    n = len(kept)
    cells = [_cell_trajectory(p, "rrd", meta, time, step, c["X"], c["F"], c["T"], [None] * n, c["C"], [{}] * n,
                              walls, {}, legacy or salvaged_at is not None, index) for c in out]
    return PopulationTrajectory(path=p, format="rrd", metadata=meta, time=time, step=step, cells=cells,
                                contact_forces=np.full((n, k, k, 3), np.nan), contact_area=np.full((n, k, k), np.nan),
                                walls=walls, recovered=legacy or salvaged_at is not None)
