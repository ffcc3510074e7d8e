"""Velocity arrows a viewer can see: a subset of vertices, lengths scaled to a stated fraction of R.

The scale is ``fraction · R / v_max`` with R half the largest extent of the first frame's
bounding box (the radius for a sphere) and v_max the largest vertex speed seen so far in the
recording: the fastest arrow so far is ``fraction · R`` long (default 0.3 R), none is longer,
and a velocity field that decays shows shorter arrows instead of being blown up to full length.
"""
from __future__ import annotations

import numpy as np

DEFAULT_FRACTION = 0.3


class ArrowScale:
    """Picks up to ``max_arrows`` vertices per frame and scales their velocities to arrows."""

    def __init__(self, max_arrows: int = 128, fraction: float = DEFAULT_FRACTION):
        if not (np.isfinite(fraction) and fraction > 0):
            raise ValueError(f"arrow_fraction = {fraction!r} is invalid: allowed is a number > 0 (arrow length "
                             f"as a fraction of the cell radius R)")
        self.max_arrows = int(max_arrows)
        self.fraction = float(fraction)
        self.radius = None          # R [l], fixed by the first frame
        self.v_max = 0.0            # largest vertex speed seen so far [l/τ]

    @property
    def max_length(self) -> float:
        """The longest an arrow can be [l]: ``fraction · R``."""
        return self.fraction * (self.radius or 0.0)

    def arrows(self, X: np.ndarray, V: np.ndarray | None) -> tuple[np.ndarray, np.ndarray] | None:
        """(origins (k, 3), vectors (k, 3)) [l] for frame positions ``X`` and velocities ``V``, or None."""
        if self.radius is None and len(X):
            self.radius = 0.5 * float(np.ptp(X, axis=0).max())
        if V is None or self.max_arrows <= 0 or not len(X):
            return None
        k = max(1, -(-len(X) // self.max_arrows))
        o, v = X[::k], V[::k]
        speed = np.sqrt(np.einsum("ij,ij->i", v, v))
        self.v_max = max(self.v_max, float(speed.max()) if len(speed) else 0.0)
        scale = self.max_length / self.v_max if self.v_max > 0 else 0.0
        return o, scale * v
