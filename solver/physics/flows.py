"""External flows u_e(x) that the membrane is coupled to by friction ξ(v − u_e).

Each flow has ``velocity(X) -> (N, 3)`` and ``is_zero``.  Units: length / time.
"""
from __future__ import annotations

from typing import Callable

import numpy as np


class NoFlow:
    """Quiescent environment, u_e = 0."""

    is_zero = True

    def velocity(self, X: np.ndarray) -> np.ndarray:
        return np.zeros_like(X)


class UniformFlow:
    """u_e = U₀ (a constant 3-vector)."""

    is_zero = False

    def __init__(self, u):
        self.u = np.asarray(u, dtype=np.float64).reshape(3)
        self.is_zero = bool(np.all(self.u == 0))

    def velocity(self, X: np.ndarray) -> np.ndarray:
        return np.broadcast_to(self.u, X.shape).copy()


class ShearFlow:
    """Simple shear u_e = (q z, 0, 0) (the paper's A2 flow); vorticity (0, q/2, 0)."""

    is_zero = False

    def __init__(self, rate: float):
        self.rate = float(rate)
        self.is_zero = self.rate == 0.0

    def velocity(self, X: np.ndarray) -> np.ndarray:
        u = np.zeros_like(X)
        u[:, 0] = self.rate * X[:, 2]
        return u


class CallableFlow:
    """A user function ``fn(X (N,3)) -> (N,3)``; its output is checked every call."""

    is_zero = False

    def __init__(self, fn: Callable[[np.ndarray], np.ndarray]):
        if not callable(fn):
            raise ValueError(f"flow must be callable, got {type(fn).__name__}")
        self.fn = fn

    def velocity(self, X: np.ndarray) -> np.ndarray:
        u = np.asarray(self.fn(X), dtype=np.float64)
        if u.shape != X.shape:
            raise ValueError(f"flow callable returned shape {u.shape}, expected {X.shape}")
        if not np.isfinite(u).all():
            raise ValueError("flow callable returned non-finite velocities")
        return u


class LinearFlow:
    """u_e(x) = U₀ + G (x − x₀): a uniform drift plus a constant velocity gradient.

    ``u`` (3,) [l/τ], ``gradient`` G (3, 3) [1/τ] (G = q f̂ ĝᵀ with f̂ ⟂ ĝ is a simple shear of
    rate q), ``origin`` x₀ (3,) [l].  ``UniformFlow`` is G = 0; ``ShearFlow(q)`` is G = q e_x e_zᵀ.
    """

    def __init__(self, u, gradient=None, origin=(0.0, 0.0, 0.0)):
        self.u = np.asarray(u, dtype=np.float64).reshape(3)
        self.gradient = np.zeros((3, 3)) if gradient is None else np.asarray(gradient, dtype=np.float64).reshape(3, 3)
        self.origin = np.asarray(origin, dtype=np.float64).reshape(3)
        for name, value in (("u", self.u), ("gradient", self.gradient), ("origin", self.origin)):
            if not np.isfinite(value).all():
                raise ValueError(f"LinearFlow {name} = {value.tolist()} is invalid: allowed are finite numbers")
        self.is_zero = bool(np.all(self.u == 0) and np.all(self.gradient == 0))

    def velocity(self, X: np.ndarray) -> np.ndarray:
        return self.u + (X - self.origin) @ self.gradient.T
