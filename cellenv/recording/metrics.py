"""Per-frame scalars for plots: the producer's diagnostics plus what the arrays give cheaply.

Computed in the background writer, never on the simulation's thread: volume, area and
volume centroid of the mesh (unless the producer gave them), the centroid speed between
recorded frames, the largest vertex speed, the reward, and the quantities the plots show:

* ``volume_change``, ``area_change``, ``energy_change`` [%]: 100 (V/V₀ − 1), 100 (A/A₀ − 1),
  100 (E − E₀)/|E₀| relative to the first frame that has them;
* ``tension_polarity`` [Γ units]: |P|, P = 3 Σ_i A_i (Γ̄ − Γ_i) r̂_i / Σ_i A_i (A_i the vertex
  area, r̂_i the unit vector from the centroid, Γ̄ the area-weighted mean); P = Γ₁ p̂ for
  Γ = Γ₀ − Γ₁ p̂·r̂ on a sphere, so it reads as the polarity amplitude and points to the
  low-tension front;
* ``regulator_polarity`` [1]: |Σ_i c_i A_i r̂_i| / Σ_i c_i A_i of the regulator c (when present);
* ``distance_to_target`` [l]: when the recording knows a target;
* ``return``: the cumulative reward so far (when frames carry rewards).
"""
from __future__ import annotations

import math

import numpy as np

from .frame import Frame


def mesh_geometry(X: np.ndarray, faces: np.ndarray, vertex_areas_out: np.ndarray | None = None
                  ) -> tuple[float, float, np.ndarray]:
    """Enclosed volume, area and volume centroid of a closed triangle mesh (the vertex mean
    when the enclosed volume is not positive, e.g. an open or periodic patch).

    Uses the solver's compiled face loop (tens of microseconds at 2562 vertices); the same pass
    writes the (N,) barycentric vertex areas into ``vertex_areas_out`` when one is given."""
    from solver.mesh.geometry import face_pass
    X = np.ascontiguousarray(X, dtype=np.float64)
    F = faces if (isinstance(faces, np.ndarray) and faces.dtype == np.int64 and faces.flags.c_contiguous) \
        else np.ascontiguousarray(faces, dtype=np.int64)
    if not len(F):
        if vertex_areas_out is not None:
            vertex_areas_out[:] = 0.0
        return 0.0, 0.0, X.mean(axis=0) if len(X) else np.zeros(3)
    normals = np.empty((len(F), 3))
    A = np.empty(len(X)) if vertex_areas_out is None else vertex_areas_out
    area, vol, cx, cy, cz, _, _ = face_pass(X, F, A, normals, normals, False,
                                            np.empty(len(normals)), np.empty((len(X), 3)))
    if vol > 0 and np.isfinite(vol):
        return float(vol), float(area), np.array([cx, cy, cz])
    return float(vol), float(area), X.mean(axis=0)


def vertex_areas(X: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(N,) barycentric vertex areas (a third of each adjacent face's area)."""
    F = np.asarray(faces, dtype=np.int64)
    a = np.linalg.norm(np.cross(X[F[:, 1]] - X[F[:, 0]], X[F[:, 2]] - X[F[:, 0]]), axis=1) / 6.0
    n = len(X)
    return np.bincount(F[:, 0], a, n) + np.bincount(F[:, 1], a, n) + np.bincount(F[:, 2], a, n)


def polarities(X, faces, centroid, tension=None, regulator=None, areas=None) -> dict:
    """``tension_polarity`` and ``regulator_polarity`` (see the module docstring) of one frame;
    ``areas`` (N,) the vertex areas when already known (else computed)."""
    out = {}
    if tension is None and regulator is None:
        return out
    w = vertex_areas(X, faces) if areas is None else areas
    r = X - centroid
    r /= np.maximum(np.linalg.norm(r, axis=1), 1e-300)[:, None]
    total = w.sum()
    if tension is not None and total > 0:
        g_mean = float(w @ tension) / total
        out["tension_polarity"] = float(np.linalg.norm(3.0 * ((w * (g_mean - tension)) @ r) / total))
    if regulator is not None:
        cw = w * regulator
        s = cw.sum()
        if s > 0:
            out["regulator_polarity"] = float(np.linalg.norm(cw @ r) / s)
    return out


class MetricsTracker:
    """Turns frames into flat ``{name: float}`` dicts and keeps the centroid path."""

    RELATIVE = (("volume", "volume_change", "V"), ("area", "area_change", "A"), ("energy", "energy_change", "E"))

    def __init__(self, path_limit: int = 128, closed: bool = True, target=None):
        self.target = None if target is None else np.asarray(target, dtype=float).reshape(3)
        self.reference: dict[str, float] = {}     # V₀, A₀, E₀: the first values seen
        self.total_reward = 0.0
        self.closed = closed        # False for a periodic patch: no enclosed volume, wrapped faces
        self.prev = None            # (time, centroid) of the previous frame
        self.path: list[np.ndarray] = []
        self._path_stride = 1       # keep every k-th centroid; doubled whenever the path is full
        self._count = 0
        self.path_limit = max(int(path_limit), 4)

    def update(self, frame: Frame, faces: np.ndarray, geometry: bool = True) -> tuple[dict, np.ndarray | None]:
        """Metrics of ``frame``; ``geometry=False`` skips the mesh's volume, area and centroid (and so
        the speed) unless the producer gave them (the returned centroid is then None)."""
        d = frame.diagnostics or {}
        m: dict = {"time": float(frame.time), "step": int(frame.step), "frame": int(frame.index),
                   "n_vertices": frame.n_vertices, "n_faces": int(len(faces))}
        centroid = frame.centroid
        areas = None
        if centroid is None and "centroid" in d:
            centroid = np.asarray(d["centroid"], dtype=float)
        if centroid is None and not geometry:
            pass
        elif not self.closed:
            if centroid is None:
                centroid = frame.vertices.mean(axis=0) if frame.n_vertices else np.zeros(3)
        elif centroid is None or "volume" not in d or "area" not in d or self._wants_areas(frame):
            areas = np.empty(frame.n_vertices)
            vol, area, c = mesh_geometry(frame.vertices, faces, areas)
            m["volume"], m["area"] = vol, area            # the producer's diagnostics override below
            if centroid is None:
                centroid = c
        for k, v in d.items():
            if isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool):
                m[k] = float(v)
        if frame.velocities is not None and "max_speed" not in m and frame.n_vertices:
            v = frame.velocities
            m["max_speed"] = float(np.sqrt(np.einsum("ij,ij->i", v, v).max()))
        if frame.reward is not None:
            m["reward"] = float(frame.reward)
            self.total_reward += float(frame.reward)
            m["return"] = self.total_reward
        for name, change, _ in self.RELATIVE:
            v = m.get(name)
            if v is None or not math.isfinite(v):
                continue
            ref = self.reference.setdefault(name, v)
            if ref != 0:
                m[change] = 100.0 * (v - ref) / abs(ref)
        if centroid is None:
            return m, None
        centroid = np.asarray(centroid, dtype=float).reshape(3)
        if self.closed and len(faces):
            m.update(polarities(frame.vertices, faces, centroid, frame.tension, getattr(frame, "regulator", None),
                                areas))
        if self.target is not None:
            m["distance_to_target"] = float(np.linalg.norm(self.target - centroid))
        speed = math.nan
        if self.prev is not None and frame.time > self.prev[0]:
            speed = float(np.linalg.norm(centroid - self.prev[1]) / (frame.time - self.prev[0]))
        m["speed"] = speed
        m["centroid_x"], m["centroid_y"], m["centroid_z"] = (float(c) for c in centroid)
        self.prev = (float(frame.time), centroid)
        if self._count % self._path_stride == 0:
            self.path.append(centroid)
            if len(self.path) > self.path_limit:
                self.path = self.path[::2]
                self._path_stride *= 2
        self._count += 1
        return m, centroid

    def _wants_areas(self, frame) -> bool:
        """Whether the polarities will need the vertex areas (computed in the same face pass)."""
        return self.closed and (frame.tension is not None or getattr(frame, "regulator", None) is not None)

    def path_points(self) -> np.ndarray:
        """The centroid path so far, thinned to at most ``path_limit + 1`` points, ending at the
        latest centroid."""
        pts = self.path if self.prev is None or self.path[-1] is self.prev[1] else self.path + [self.prev[1]]
        return np.array(pts)
