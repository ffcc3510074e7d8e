"""A recording as a ParaView time series: ``DIR/run.pvd`` listing one ``.vtu`` per frame.

Each ``run_NNNNN.vtu`` (XML unstructured grid, zlib-compressed binary, written by meshio) holds
the frame's triangles and the per-vertex arrays ``tension`` [Γ units], ``velocity`` (3 components)
[l/τ] and ``regulator`` when the recording has them.  The ``.pvd`` collection gives each file its
simulated time [τ], so ParaView's time controls play the run.  The ``.pvd`` is written last (to a
temporary name, then renamed): when it exists, every file it lists is complete.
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
        entries.append((float(trajectory.time[i]), fname))
    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">', "  <Collection>"]
    lines += [f'    <DataSet timestep="{t!r}" group="" part="0" file={quoteattr(f)}/>' for t, f in entries]
    lines += ["  </Collection>", "</VTKFile>", ""]
    pvd = out / f"{name}.pvd"
    atomic_write_text(pvd, "\n".join(lines))
    return pvd
