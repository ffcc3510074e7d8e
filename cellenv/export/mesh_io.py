"""Triangle meshes from and to files through meshio (.obj, .ply, .stl, .off, .vtk, .vtu, .msh, ...).

>>> vertices, faces = read_mesh("cell.ply")                         # doctest: +SKIP
>>> sim = solver.Simulation(scene, mesh=(vertices, faces))          # validated there
>>> write_mesh("final.vtu", sim.vertices, sim.faces, point_data={"tension": sim.tension_values})
"""
from __future__ import annotations

from pathlib import Path

import numpy as np


def read_mesh(path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (N, 3) float64 [l], faces (F, 3) int64) of the triangles in ``path``.

    Raises ValueError naming the file when it cannot be read, holds no triangles, or holds cells
    of another kind as well (a closed surface mesh must be triangles only); unreferenced points are
    kept (``Simulation(mesh=...)`` then names them)."""
    import meshio
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"mesh file {str(p)!r} does not exist (or is not a file)")
    try:
        m = meshio.read(p)
    except (Exception, SystemExit) as e:   # meshio raises many kinds, and exits on some unreadable files
        raise ValueError(f"mesh file {str(p)!r} cannot be read by meshio: {type(e).__name__}: {e}") from None
    kinds = sorted({c.type for c in m.cells})
    if kinds != ["triangle"]:
        raise ValueError(f"mesh file {str(p)!r} holds cells {kinds or 'none'}: allowed are triangles only "
                         f"(a closed triangulated surface)")
    faces = np.concatenate([c.data for c in m.cells]).astype(np.int64)
    X = np.asarray(m.points, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] not in (2, 3):
        raise ValueError(f"mesh file {str(p)!r} has points of shape {X.shape}: allowed is (N, 3)")
    if X.shape[1] == 2:
        X = np.column_stack([X, np.zeros(len(X))])
    return np.ascontiguousarray(X), np.ascontiguousarray(faces)


def write_mesh(path, vertices, faces, point_data: dict | None = None, file_format: str | None = None) -> Path:
    """Write a triangle mesh (and optional per-vertex arrays, (N,) or (N, 3)) to ``path``; the format
    follows the suffix unless ``file_format`` names a meshio format.  Written to a temporary file
    first and renamed, so a failure leaves no half-written file."""
    import meshio
    X = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces)
    if X.ndim != 2 or X.shape[1] != 3:
        raise ValueError(f"vertices must have shape (N, 3), got {X.shape}")
    if F.ndim != 2 or F.shape[1] != 3 or not np.issubdtype(F.dtype, np.integer):
        raise ValueError(f"faces must be an integer array of shape (F, 3), got {F.dtype} {F.shape}")
    if F.size and (F.min() < 0 or F.max() >= len(X)):
        raise ValueError(f"faces index vertices outside 0..{len(X) - 1}")
    data = {}
    for k, v in (point_data or {}).items():
        a = np.asarray(v, dtype=np.float64)
        if a.shape[:1] != (len(X),) or a.ndim > 2:
            raise ValueError(f"point_data[{k!r}] has shape {a.shape}: allowed is ({len(X)},) or ({len(X)}, k)")
        data[k] = a
    from cellenv.files import removed_on_failure, temp_path
    p = Path(path)
    tmp = temp_path(p, suffix=p.suffix)         # exclusive, never through a planted symlink
    with removed_on_failure(tmp, p):
        meshio.write(tmp, meshio.Mesh(X, [("triangle", F.astype(np.int64))], point_data=data),
                     file_format=file_format)
        tmp.replace(p)
    return p
