"""A recording as a ParaView time series: ``DIR/run.pvd`` listing one ``.vtu`` per frame.

Each ``run_NNNNN.vtu`` (XML unstructured grid, zlib-compressed binary, written by meshio) holds
the frame's triangles and the per-vertex arrays ``tension`` [Γ units], ``velocity`` (3 components)
[l/τ] and ``regulator`` when the recording has them.  The ``.pvd`` collection gives each file its
simulated time [τ], so ParaView's time controls play the run.  The ``.pvd`` is written last (to a
temporary name, then renamed): when it exists, every file it lists is complete.

A recording with walls adds one block (``part="1"`` of each time step): ``walls_NNNNN.vtu``, the walls of
the placement that frame NNNNN introduced (one file per placement, shared by the frames that keep it),
drawn by :func:`solver.walls.display.display_mesh` in the box around every exported frame's cell
widened by :data:`cellenv.recording.walls.MARGIN_R` radii, with the cell array ``wall`` (the wall's
index).  A population recording (:func:`export_population_paraview`) has one block per cell.
"""
from __future__ import annotations

import os
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from cellenv.files import atomic_write_text

from .mesh_io import write_mesh


def export_paraview(trajectory, out_dir, *, every: int = 1, name: str = "run") -> Path:
    """Write frames ``0, every, 2·every, ...`` (and the last) of ``trajectory`` (a
    :class:`cellenv.recording.Trajectory`, or a path to a recording) to ``out_dir``; returns the
    ``.pvd`` path."""
    if not (isinstance(every, (int, np.integer)) and not isinstance(every, bool) and every >= 1):
        raise ValueError(f"every = {every!r} is invalid: allowed is an integer >= 1")
    if isinstance(trajectory, (str, os.PathLike)):
        from cellenv.recording import load_trajectory
        trajectory = load_trajectory(trajectory)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"paraview output {str(out)!r} is a file: allowed is a folder (created if missing)")
    out.mkdir(parents=True, exist_ok=True)
    n = len(trajectory)
    if n == 0:
        raise ValueError(f"recording {str(trajectory.path)!r} has no frames to export")
    frames = sorted(set(range(0, n, every)) | {n - 1})
    regulator = getattr(trajectory, "regulator", None)
    entries = []
    walls = _wall_blocks(trajectory, frames, out, name)
    for i in frames:
        data = {}
        if trajectory.tension[i] is not None:
            data["tension"] = trajectory.tension[i]
        if trajectory.velocities[i] is not None:
            data["velocity"] = trajectory.velocities[i]
        if regulator is not None and regulator[i] is not None:
            data["regulator"] = regulator[i]
        fname = f"{name}_{i:05d}.vtu"
        write_mesh(out / fname, trajectory.vertices[i], trajectory.faces[i], point_data=data, file_format="vtu")
        entries.append((float(trajectory.time[i]), 0, fname))
        if walls.get(i) is not None:
            entries.append((float(trajectory.time[i]), 1, walls[i]))
    return write_pvd(out / f"{name}.pvd", entries)


def write_pvd(pvd: Path, entries) -> Path:
    """The ``.pvd`` collection of ``entries`` [(time, part, file name), ...], written atomically."""
    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">', "  <Collection>"]
    lines += [f'    <DataSet timestep="{t!r}" group="" part="{part}" file={quoteattr(f)}/>' for t, part, f in entries]
    lines += ["  </Collection>", "</VTKFile>", ""]
    atomic_write_text(pvd, "\n".join(lines))
    return pvd


def _wall_blocks(trajectory, frames, out: Path, name: str, vertices=None) -> dict:
    """{frame: walls file name} for the exported ``frames`` of a recording with walls (files written)."""
    walls = getattr(trajectory, "walls", None) or []
    if not any(len(w) for w in walls):
        return {}
    from cellenv.recording.walls import MARGIN_R, RESOLUTION
    from solver.walls.display import display_box, display_mesh
    Xs = vertices if vertices is not None else [trajectory.vertices[i] for i in frames]
    lo = np.min([x.min(axis=0) for x in Xs], axis=0)
    hi = np.max([x.max(axis=0) for x in Xs], axis=0)
    first = trajectory.cells[0].vertices[frames[0]] if hasattr(trajectory, "cells") else Xs[0]
    R = float(np.max(first.max(axis=0) - first.min(axis=0))) / 2 or 1.0
    files, last, current = {}, None, None
    for i in frames:
        w = walls[i]
        if w is not last:
            last = w
            current = None
            if len(w):
                Vs, Fs, ids, off = [], [], [], 0
                for k, wall in enumerate(w):
                    blo, bhi = display_box(wall, lo, hi, MARGIN_R * R)
                    V, F = display_mesh(wall, blo, bhi, resolution=RESOLUTION)
                    Vs.append(V)
                    Fs.append(F.astype(np.int64) + off)
                    ids.append(np.full(len(F), k, dtype=np.int64))
                    off += len(V)
                current = f"walls_{i:05d}.vtu"
                _write_walls(out / current, np.concatenate(Vs), np.concatenate(Fs), np.concatenate(ids))
        files[i] = current
    return files


def _write_walls(path: Path, V, F, ids) -> None:
    import meshio
    from cellenv.files import removed_on_failure, temp_path
    tmp = temp_path(path, suffix=path.suffix)
    with removed_on_failure(tmp, path):
        meshio.write(tmp, meshio.Mesh(V, [("triangle", F)], cell_data={"wall": [ids.astype(np.float64)]}),
                     file_format="vtu")
        tmp.replace(path)


def export_population_paraview(trajectory, out_dir, *, every: int = 1, name: str = "run") -> Path:
    """Write frames ``0, every, ...`` (and the last) of a population recording (a
    :class:`cellenv.recording.population_loader.PopulationTrajectory`, or a path to one) to ``out_dir``:
    ``run.pvd`` with one block per cell (``part="i"``, files ``run_cell<i>_NNNNN.vtu`` holding that cell's
    triangles, ``tension`` and ``velocity`` where recorded) and, with walls, the walls block
    (``part="k"``, as :func:`export_paraview`); returns the ``.pvd`` path."""
    if not (isinstance(every, (int, np.integer)) and not isinstance(every, bool) and every >= 1):
        raise ValueError(f"every = {every!r} is invalid: allowed is an integer >= 1")
    if isinstance(trajectory, (str, os.PathLike)):
        from cellenv.recording.population_loader import load_population
        trajectory = load_population(trajectory)
    if not hasattr(trajectory, "cells"):
        raise ValueError(f"export_population_paraview: a {type(trajectory).__name__} is invalid: allowed is a "
                         f"population recording (cellenv.recording.load_population)")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"paraview output {str(out)!r} is a file: allowed is a folder (created if missing)")
    out.mkdir(parents=True, exist_ok=True)
    n, k = len(trajectory), trajectory.k
    if n == 0:
        raise ValueError(f"recording {str(trajectory.path)!r} has no frames to export")
    frames = sorted(set(range(0, n, every)) | {n - 1})
    allX = [np.concatenate([c.vertices[i] for c in trajectory.cells]) for i in frames]
    walls = _wall_blocks(trajectory, frames, out, name, vertices=allX)
    entries = []
    for i in frames:
        t = float(trajectory.time[i])
        for a, cell in enumerate(trajectory.cells):
            data = {}
            if cell.tension[i] is not None:
                data["tension"] = cell.tension[i]
            if cell.velocities[i] is not None:
                data["velocity"] = cell.velocities[i]
            fname = f"{name}_cell{a}_{i:05d}.vtu"
            write_mesh(out / fname, cell.vertices[i], cell.faces[i], point_data=data, file_format="vtu")
            entries.append((t, a, fname))
        if walls.get(i) is not None:
            entries.append((t, k, walls[i]))
    return write_pvd(out / f"{name}.pvd", entries)
