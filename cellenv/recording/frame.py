"""One recorded frame: the state a recorder receives and a loader gives back."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass
class Frame:
    """The state of one recorded instant.

    ``vertices`` (N, 3) float64; ``faces`` (F, 3) integer indices into ``vertices``, present on
    the first frame of each topology (``topology_id`` counts topology changes; a frame whose
    ``faces`` is None reuses the last one); ``tension`` (N,), ``velocities`` (N, 3),
    ``centroid`` (3,), ``action`` (any shape, stored as float64), ``reward`` and
    ``diagnostics`` (a JSON-able dict) are optional, and so is ``regulator`` (N,) float64, the
    membrane regulator concentration c of a ``Scene.regulator`` run, and ``flow`` (15,) float64,
    the external flow u_e(x) = U₀ + G (x − x₀) as [U₀, G row-major, x₀] (:mod:`.arrows`).
    ``walls`` is the wall placement as a list of wall ``config()`` dicts (solver/walls/shapes.py) on
    the frames where it changed (the first frame of a run with walls, after ``set_walls`` or wall
    motion), None where it is unchanged.  ``cell_offsets`` (k + 1,) int64, on a population's frames
    only: cell i owns ``vertices[cell_offsets[i]:cell_offsets[i + 1]]`` (and the faces whose
    indices fall there; the faces index the concatenated vertices).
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
    regulator: np.ndarray | None = None
    flow: np.ndarray | None = None
    walls: list | None = None
    cell_offsets: np.ndarray | None = None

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


def non_finite(name: str, value) -> tuple[str, str] | None:
    """``(field, detail)`` of the first NaN/inf in ``value`` (an array, a number, or a dict/list of
    them, e.g. diagnostics), or None when everything numeric in it is finite.  Strings, bools,
    None and integers pass; ``name`` is the field's name, nested keys are appended
    (``diagnostics['centroid']``).  About 3 µs per (N, 3) array at N = 2562 and a few µs for
    ``sim.diagnostics()``."""
    hit = _first_non_finite(value)
    if hit is None:
        return None
    path, detail = hit
    return name + "".join(f"[{k!r}]" for k in reversed(path)), detail


_SCALARS = (float, int, np.floating, np.integer)


def _first_non_finite(value):
    """(reversed key path, detail) of the first NaN/inf in ``value``, or None."""
    if value is None or isinstance(value, (str, bool, int, np.integer, np.bool_)):
        return None
    if isinstance(value, (float, np.floating)):
        return None if math.isfinite(value) else ([], repr(float(value)))
    if isinstance(value, dict):
        items = value.items()
    elif isinstance(value, (list, tuple)):
        if all(isinstance(v, _SCALARS) for v in value):
            bad = [i for i, v in enumerate(value) if not math.isfinite(v)]
            if not bad:
                return None
            return [], (f"{len(bad)} of {len(value)} entries are not finite (first at index {bad[0]}: "
                        f"{float(value[bad[0]])!r})")
        items = enumerate(value)
    else:
        a = np.asarray(value)
        if a.dtype.kind not in "fc":
            return None
        finite = np.isfinite(a)
        if finite.all():
            return None
        if not a.ndim:
            return [], repr(a.item())
        bad = np.flatnonzero(~finite.reshape(-1))
        where = tuple(int(i) for i in np.unravel_index(int(bad[0]), a.shape))
        return [], (f"{bad.size} of {a.size} entries are not finite (first at index "
                    f"{where[0] if len(where) == 1 else where}: {a[where].item()!r})")
    for k, v in items:
        t = type(v)
        if t is int or t is str or t is bool or v is None or ((t is float or t is np.float64) and math.isfinite(v)):
            continue                                  # the common diagnostics entries, inline
        hit = _first_non_finite(v)
        if hit is not None:
            hit[0].append(k)
            return hit
    return None
