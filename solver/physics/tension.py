"""Surface-tension fields Γ_i, evaluated per vertex from the current geometry every step.

Tension is an active stress attached to the cell frame (docs/theory/model.md §3.3): a pattern is defined
relative to the current volume centroid, so vertices created by remeshing get their tension from
the formula and nothing needs remapping.  Forces are computed with Γ held fixed (§3.2).

Every field implements ``evaluate(X, centroid, out)`` writing Γ_i (N,) into ``out`` and has
``is_uniform`` (True when Γ is the same everywhere; the blow-up detector then expects the energy
to decrease).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def polarized_tension(X, centroid, direction, gamma0, gamma1, out):
    """out_i = Γ₀ − Γ₁ p̂·(x_i − c)/|x_i − c|."""
    for i in range(X.shape[0]):
        dx = X[i, 0] - centroid[0]
        dy = X[i, 1] - centroid[1]
        dz = X[i, 2] - centroid[2]
        r = math.sqrt(dx * dx + dy * dy + dz * dz)
        out[i] = gamma0 - gamma1 * (dx * direction[0] + dy * direction[1] + dz * direction[2]) / r


class UniformTension:
    """Γ_i = Γ₀ everywhere (units of Γ₀, i.e. energy per area)."""

    is_uniform = True

    def __init__(self, gamma0: float):
        self.gamma0 = float(gamma0)

    def evaluate(self, X: np.ndarray, centroid: np.ndarray, out: np.ndarray) -> None:
        out[:] = self.gamma0

    def max_tension(self) -> float:
        return self.gamma0


class PolarizedTension:
    """Γ_i = Γ₀ − Γ₁ p̂·r̂_i, with r̂_i the unit vector from the volume centroid to vertex i.

    The front (low tension) faces ``direction`` p̂, so the cell migrates along +p̂ at speed
    2Γ₁R/(ξR² + 6ζ_s) (docs/theory/model.md §4b).  Bounded by Γ₀ ± Γ₁ on any shape.
    """

    is_uniform = False

    def __init__(self, gamma0: float, gamma1: float, direction):
        p = np.asarray(direction, dtype=np.float64).reshape(3)
        norm = np.linalg.norm(p)
        if not np.isfinite(norm) or norm == 0:
            raise ValueError(f"polarity direction must be a finite non-zero 3-vector, got {direction!r}")
        self.gamma0 = float(gamma0)
        self.gamma1 = float(gamma1)
        self.direction = p / norm
        self.is_uniform = self.gamma1 == 0.0

    def evaluate(self, X: np.ndarray, centroid: np.ndarray, out: np.ndarray) -> None:
        polarized_tension(X, centroid, self.direction, self.gamma0, self.gamma1, out)

    def max_tension(self) -> float:
        return self.gamma0 + abs(self.gamma1)


class VertexTension:
    """A fixed per-vertex tension array (for controllers that set Γ_i directly)."""

    def __init__(self, values):
        v = np.asarray(values, dtype=np.float64)
        if v.ndim != 1 or not np.isfinite(v).all():
            raise ValueError(f"vertex tension must be a finite 1-D array, got shape {v.shape}")
        self.values = v
        self.is_uniform = bool(np.all(v == v[0]))

    def evaluate(self, X: np.ndarray, centroid: np.ndarray, out: np.ndarray) -> None:
        if self.values.shape[0] != out.shape[0]:
            raise ValueError(f"vertex tension has {self.values.shape[0]} values but the mesh has "
                             f"{out.shape[0]} vertices")
        out[:] = self.values

    def max_tension(self) -> float:
        return float(np.abs(self.values).max())
