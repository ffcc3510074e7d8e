"""One recorded frame: the state a recorder receives and a loader gives back."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Frame:
    """The state of one recorded instant.

    ``vertices`` (N, 3) float64; ``faces`` (F, 3) integer indices into ``vertices``, present on
    the first frame of each topology (``topology_id`` counts topology changes; a frame whose
    ``faces`` is None reuses the last one); ``tension`` (N,), ``velocities`` (N, 3),
    ``centroid`` (3,), ``action`` (any shape, stored as float64), ``reward`` and
    ``diagnostics`` (a JSON-able dict) are optional.
    """

    time: float
    step: int
    vertices: np.ndarray
    faces: np.ndarray | None = None
    tension: np.ndarray | None = None
    velocities: np.ndarray | None = None
    centroid: np.ndarray | None = None
    action: np.ndarray | None = None
    reward: float | None = None
    diagnostics: dict = field(default_factory=dict)
    index: int = 0
    topology_id: int = 0

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])


def as_vertex_array(name: str, value, n: int | None = None, width: int | None = 3) -> np.ndarray:
    """``value`` as a C-contiguous float64 array of shape (n, width) (or (n,) for width None)."""
    a = np.ascontiguousarray(value, dtype=np.float64)
    want = (n if n is not None else a.shape[0] if a.ndim else -1,) + ((width,) if width else ())
    if a.ndim != len(want) or (width and a.shape[1] != width) or (n is not None and a.shape[0] != n):
        shape = "(N, 3)" if width else "(N,)"
        raise ValueError(f"{name} must have shape {shape} with N = {n if n is not None else 'the vertex count'}, "
                         f"got {a.shape}")
    return a


def as_faces(value, n_vertices: int) -> np.ndarray:
    f = np.asarray(value)
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"faces must be an integer array of shape (F, 3), got {f.dtype} {f.shape}")
    if f.size and (f.min() < 0 or f.max() >= n_vertices):
        raise ValueError(f"faces index vertices outside 0..{n_vertices - 1}")
    return np.ascontiguousarray(f, dtype="<u4")
