"""Per-cell series of a population's frames (computed in the background writer).

A population frame (``Frame.cell_offsets`` set, :mod:`.population`) concatenates k cells.  For each
cell i: ``cell_speed_<i>`` [l/τ] (its centroid's speed between recorded frames),
``cell_volume_change_<i>`` [%] (100 (V_i/V_i⁰ − 1)), ``cell_contact_area_<i>`` [l²] (Σ_j of the
frame's ``contact_area`` (k, k)) and ``cell_contact_force_<i>`` [Γ₀ l] (|Σ_j F_ij| of ``contact_forces``
(k, k, 3): the net contact force on the cell).  Centroids and volumes come from the producer's
``cells`` diagnostics when present, else from each cell's mesh.
"""
from __future__ import annotations

import numpy as np

from .metrics import mesh_geometry


def split_faces(faces: np.ndarray, offsets: np.ndarray) -> list:
    """The k per-cell face arrays (indices local to each cell) of faces indexing the concatenated
    vertices of cells ``offsets`` (k + 1,); a face must lie within one cell (ValueError otherwise)."""
    F = np.asarray(faces, dtype=np.int64)
    o = np.asarray(offsets, dtype=np.int64)
    owner = np.searchsorted(o, F, side="right") - 1
    if len(F) and not ((owner[:, 0] == owner[:, 1]) & (owner[:, 1] == owner[:, 2])).all():
        raise ValueError("a face joins vertices of two cells: allowed are faces within one cell")
    out = []
    for i in range(len(o) - 1):
        out.append(F[owner[:, 0] == i] - o[i] if len(F) else np.zeros((0, 3), np.int64))
    return out


class CellMetrics:
    """Turns population frames into the flat per-cell series of the module docstring."""

    def __init__(self):
        self.prev = None               # (time, (k, 3) centroids)
        self.v0 = None                 # (k,) first volumes
        self._faces_key = None
        self._faces = None

    def update(self, frame, faces) -> tuple[dict, np.ndarray]:
        """(metrics, (k, 3) centroids) of a population frame."""
        o = frame.cell_offsets
        k = len(o) - 1
        d = frame.diagnostics or {}
        cells = d.get("cells")
        C = V = None
        if isinstance(cells, list) and len(cells) == k:
            try:
                C = np.array([c["centroid"] for c in cells], dtype=float).reshape(k, 3)
                V = np.array([c["volume"] for c in cells], dtype=float).reshape(k)
            except (KeyError, TypeError, ValueError):
                C = V = None
        if C is None:
            if self._faces_key is not faces:
                self._faces, self._faces_key = split_faces(faces, o), faces
            geo = [mesh_geometry(frame.vertices[o[i]:o[i + 1]], self._faces[i]) for i in range(k)]
            V = np.array([g[0] for g in geo])
            C = np.array([g[2] for g in geo])
        out = {}
        if self.v0 is None or len(self.v0) != k:
            self.v0 = V.copy()
        for i in range(k):
            if self.v0[i]:
                out[f"cell_volume_change_{i}"] = 100.0 * (V[i] / self.v0[i] - 1.0)
        if self.prev is not None and frame.time > self.prev[0] and len(self.prev[1]) == k:
            sp = np.linalg.norm(C - self.prev[1], axis=1) / (frame.time - self.prev[0])
            for i in range(k):
                out[f"cell_speed_{i}"] = float(sp[i])
        self.prev = (float(frame.time), C)
        try:
            if d.get("contact_area") is not None:
                A = np.asarray(d["contact_area"], dtype=float).reshape(k, k)
                for i, a in enumerate(A.sum(axis=1)):
                    out[f"cell_contact_area_{i}"] = float(a)
            if d.get("contact_forces") is not None:
                F = np.asarray(d["contact_forces"], dtype=float).reshape(k, k, 3)
                for i, f in enumerate(np.linalg.norm(F.sum(axis=1), axis=1)):
                    out[f"cell_contact_force_{i}"] = float(f)
        except (TypeError, ValueError):
            pass
        return {n: v for n, v in out.items() if np.isfinite(v)}, C
