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


# ------------------------------------------------------------------------------------------------
# the external flow u_e(x) = U₀ + G (x − x₀), drawn as arrows on a lattice around the cell
# ------------------------------------------------------------------------------------------------

#: a recorded flow is 15 float64 numbers: U₀ (3) [l/τ], G row-major (9) [1/τ], x₀ (3) [l]
FLOW_SIZE = 15
FLOW_ALLOWED = ("None, a linear flow (solver's LinearFlow, UniformFlow, ShearFlow or NoFlow) or 15 finite "
                "numbers [U₀ (3), G row-major (9), x₀ (3)] of u_e(x) = U₀ + G (x − x₀)")


def linear_flow_params(flow, *, strict: bool = True) -> np.ndarray | None:
    """``flow`` as the (15,) float64 array [U₀, G (row-major), x₀] of u_e(x) = U₀ + G (x − x₀).

    Takes the solver's ``LinearFlow`` (``u``, ``gradient``, ``origin``), ``UniformFlow`` (``u``),
    ``ShearFlow`` (``rate``: G = q e_x e_zᵀ), ``NoFlow`` / a zero flow (None: nothing to draw) or
    15 numbers.  A flow that is no linear flow (e.g. ``CallableFlow``) raises a ValueError, or
    gives None with ``strict=False``."""
    if flow is None or getattr(flow, "is_zero", False) is True:
        return None
    if hasattr(flow, "velocity"):
        if hasattr(flow, "u") and hasattr(flow, "gradient") and hasattr(flow, "origin"):
            parts = (flow.u, flow.gradient, flow.origin)
        elif hasattr(flow, "u") and not hasattr(flow, "gradient"):
            parts = (flow.u, np.zeros(9), np.zeros(3))
        elif hasattr(flow, "rate"):
            G = np.zeros((3, 3))
            G[0, 2] = float(flow.rate)
            parts = (np.zeros(3), G, np.zeros(3))
        elif strict:
            raise ValueError(f"flow = {type(flow).__name__} is invalid: allowed is {FLOW_ALLOWED}")
        else:
            return None
        try:
            a = np.concatenate([np.asarray(p, dtype=np.float64).reshape(-1) for p in parts])
        except (TypeError, ValueError):
            a = np.empty(0)
    else:
        try:
            a = np.asarray(flow, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            a = np.empty(0)
    if a.shape != (FLOW_SIZE,):
        if not strict:
            return None
        raise ValueError(f"flow = {flow!r:.80} is invalid: allowed is {FLOW_ALLOWED}")
    return np.ascontiguousarray(a)


def flow_velocity(params: np.ndarray, points: np.ndarray) -> np.ndarray:
    """u_e at ``points`` (k, 3) of a (15,) flow (:func:`linear_flow_params`), as the solver's
    ``LinearFlow.velocity`` computes it (bitwise: same operations)."""
    p = np.asarray(params, dtype=np.float64)
    return p[:3] + (np.asarray(points, dtype=np.float64) - p[12:15]) @ p[3:12].reshape(3, 3).T


HORIZONTAL = (np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))


def shear_plane(params) -> tuple[np.ndarray, np.ndarray]:
    """Two orthonormal directions of the shear plane span(f̂, ĝ) of the flow's velocity gradient G
    (its largest singular pair, G ≈ σ f̂ ĝᵀ), where arrows show how the flow changes (the paper's
    shear u = (q z, 0, 0): the x–z plane); horizontal (e_x, e_y) for a uniform flow."""
    G = np.asarray(params, dtype=np.float64)[3:12].reshape(3, 3)
    if not np.abs(G).max() > 0:
        return HORIZONTAL
    U, _, Vt = np.linalg.svd(G)
    f, g = U[:, 0], Vt[0]
    b = g - (g @ f) * f
    if np.linalg.norm(b) < 0.1:                      # f̂ ∥ ĝ (a stretching flow): f̂ and a horizontal direction
        b = np.cross([0.0, 0.0, 1.0], f)
        if np.linalg.norm(b) < 0.1:
            b = np.array([1.0, 0.0, 0.0])
        b = b - (b @ f) * f
    return f, b / np.linalg.norm(b)


class FlowArrows:
    """Arrows of the external flow on a planar lattice around the cell.

    The lattice lies in the horizontal plane, or in the shear plane (:func:`shear_plane`) when the
    flow on the horizontal lattice is under half as fast as there (the paper's shear u = (q z, 0, 0)
    is zero in the horizontal plane through the centroid); chosen once per flow.  It has spacing
    ``spacing`` · R and its centre is snapped to the world grid of that spacing, so the arrows stay
    put while the cell moves through them (they are redrawn when the cell has moved into another
    grid cell or the flow changed); it covers a disc of ``extent`` · R around the centre, without
    the points within 1.15 R of the centroid (hidden by the membrane).  Lengths: ``scale`` [l per l/τ], fixed by the
    first flow that moves somewhere on the lattice so that its fastest arrow then is
    ``fill`` · spacing · R long (the arrows of one recording compare).
    """

    def __init__(self, spacing: float = 0.4, extent: float = 2.2, fill: float = 0.8):
        self.spacing, self.extent, self.fill = float(spacing), float(extent), float(fill)
        self.scale = None               # [l per l/τ], fixed by the first flow
        self._key = None                # (lattice centre, flow) of the last arrows drawn
        self._last = None
        self._plane = None              # (flow, plane) chosen for that flow

    def offsets(self, R: float, plane=None) -> np.ndarray:
        """Lattice points relative to the centre [l], (k, 3), in ``plane`` (two unit vectors;
        default horizontal)."""
        h = self.spacing * R
        n = int(np.ceil(self.extent / self.spacing))
        i, j = np.meshgrid(np.arange(-n, n + 1), np.arange(-n, n + 1), indexing="ij")
        ij = np.stack([i.ravel() * h, j.ravel() * h], axis=1)
        r = np.linalg.norm(ij, axis=1)
        ij = ij[r <= self.extent * R + 1e-9]
        a, b = plane if plane is not None else (np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
        return ij[:, :1] * np.asarray(a)[None, :] + ij[:, 1:] * np.asarray(b)[None, :]

    def plane(self, params, centre, R: float):
        """The lattice plane for flow ``params`` (chosen at its first use, see the class doc)."""
        key = tuple(np.asarray(params).tolist())
        if self._plane is None or self._plane[0] != key:
            def fastest(plane):
                u = flow_velocity(params, centre + self.offsets(R, plane))
                return float(np.linalg.norm(u, axis=1).max()) if len(u) else 0.0
            shear = shear_plane(params)
            use = HORIZONTAL if fastest(HORIZONTAL) >= 0.5 * fastest(shear) else shear
            self._plane = (key, use)
        return self._plane[1]

    def arrows(self, params, centroid, R: float):
        """``(origins (k, 3), vectors (k, 3), changed)`` [l] for a frame with flow ``params`` (15,)
        and ``centroid``, or None without a flow; ``changed``: they differ from the last call's."""
        if params is None or centroid is None or not R > 0:
            self._key = self._last = None
            return None
        h = self.spacing * R
        centre = np.round(np.asarray(centroid, dtype=np.float64) / h) * h
        key = (tuple(centre.tolist()), tuple(np.asarray(params).tolist()))
        if key == self._key:
            return (*self._last, False)
        origins = centre + self.offsets(R, self.plane(params, centre, R))
        c = np.asarray(centroid, dtype=np.float64)
        origins = origins[np.linalg.norm(origins - c, axis=1) >= 1.15 * R]      # not inside the membrane
        u = flow_velocity(params, origins)
        if self.scale is None:
            vmax = float(np.linalg.norm(u, axis=1).max()) if len(u) else 0.0
            if vmax > 0:
                self.scale = self.fill * h / vmax
        self._key, self._last = key, (origins, (self.scale or 0.0) * u)
        return (*self._last, True)
