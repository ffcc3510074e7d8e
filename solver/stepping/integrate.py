"""Explicit time stepping support: the stability estimate and blow-up detection.

Stability (docs/theory/model.md §6, docs/theory/numerics.md §3.1): explicit Euler on (ξM + K_v) v = −∇U needs
dt < 2/λ_max(A⁻¹H), A = ξM + K_v, H the Hessian of U.  :func:`explicit_stability_limit`
estimates λ_max for the *current* mesh by power iteration on A⁻¹H with Hessian-vector products
taken as central differences of the exact forces (Γ frozen), so it covers every term of the
scene (tension, bending, osmotic, viscosity) and tracks mesh degradation.  The Rayleigh quotient
approaches λ_max from below, so the returned limit is an estimate, not a guarantee: run at a
safety factor ≤ 0.8 (the default ``dt`` of the presets is about half the limit).

Blow-up detection (docs/theory/numerics.md §3.4): :class:`BlowupMonitor` turns non-finite values, face
flips, volume jumps, energy increase under passive dynamics and period-2 flicker into named
:class:`~solver.errors.SolverError` subclasses.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from solver.errors import (EnergyIncreaseError, InvertedFaceError, NonFiniteError, OscillationError,
                     VolumeCollapseError)


#: neighbouring face normals with a smaller cosine are a tangled patch (as in solver.mesh.checks)
FOLD_COS = -0.5


class StabilityWarning(UserWarning):
    """The requested dt exceeds the explicit stability estimate of the current mesh."""


def explicit_stability_limit(force_at, mobility_solve, x: np.ndarray, length_scale: float,
                             iterations: int = 40, seed: int = 0) -> float:
    """Estimate the largest stable explicit-Euler dt, 2/λ_max(A⁻¹H).

    Parameters
    ----------
    force_at : callable x (N,3) -> forces (N,3) with the tension field frozen.
    mobility_solve : callable (rhs (N,3), inner (N,3)) -> (A⁻¹ rhs, its A-inner product with
        ``inner``); A = ξM + K_v.
    x : current positions (N, 3).
    length_scale : typical edge length, sets the finite-difference step.
    Returns ``inf`` when the forces do not depend on the positions (e.g. a pure body force).
    """
    rng = np.random.default_rng(seed)
    v = rng.standard_normal(x.shape)
    lam = 0.0
    for _ in range(iterations):
        v /= np.abs(v).max()
        eps = 1e-6 * length_scale
        hv = -(force_at(x + eps * v) - force_at(x - eps * v)) / (2.0 * eps)
        z, v_a_v = mobility_solve(hv, v)
        # generalized Rayleigh quotient vᵀHv / vᵀAv (A-inner product of v with itself)
        vhv = float(np.einsum("ij,ij->", v, hv))
        if v_a_v <= 0:
            break
        lam = max(lam, vhv / v_a_v)
        if not np.isfinite(z).all() or np.abs(z).max() == 0:
            break
        v = z
    return float("inf") if lam <= 0 else 2.0 / lam


@njit(cache=True)
def _norms_and_dot(a, b):
    """(|a|, |b|, a·b) of two (N, 3) arrays in one pass."""
    aa = bb = ab = 0.0
    for i in range(a.shape[0]):
        for k in range(3):
            aa += a[i, k] * a[i, k]
            bb += b[i, k] * b[i, k]
            ab += a[i, k] * b[i, k]
    return math.sqrt(aa), math.sqrt(bb), ab


class BlowupMonitor:
    """Per-step checks that stop a run cleanly when the numerics fail.

    ``passive`` is True when the dynamics is a gradient flow of U (uniform tension, no external
    flow, no body force): then U must not increase.  Every ``check_*`` method raises the matching
    :class:`~solver.errors.SolverError` with ``step``, ``time`` and the given diagnostics.
    """

    def __init__(self, passive: bool, flicker_threshold: float = -0.5, flicker_steps: int = 3,
                 max_volume_change: float = 0.05, energy_rtol: float = 1e-12):
        self.passive = passive
        self.flicker_threshold = flicker_threshold
        self.flicker_steps = flicker_steps
        self.max_volume_change = max_volume_change
        self.energy_rtol = energy_rtol
        self._flicker_run = 0
        self._last_energy = None

    def reset(self):
        self._flicker_run = 0
        self._last_energy = None

    def check_velocity(self, v, v_prev, step, time, diag):
        """Period-2 flicker of consecutive velocities.  ``v`` is finite: the simulation raises
        NonFiniteError where a velocity is computed, for every consumer, not only here."""
        if v_prev is None:
            return
        n1, n0, dot = _norms_and_dot(v, v_prev)
        if n1 == 0 or n0 == 0:
            self._flicker_run = 0
            return
        c = dot / (n1 * n0)
        # a decaying alternation is harmless; flicker that holds or grows is the instability
        if c < self.flicker_threshold and n1 >= 0.9 * n0:
            self._flicker_run += 1
            if self._flicker_run >= self.flicker_steps:
                raise OscillationError(
                    f"period-2 flicker: consecutive velocities anti-parallel (cos = {c:.2f}) for "
                    f"{self._flicker_run} steps while |v| does not decay; dt is above the stability limit of the "
                    f"current mesh (too large a dt, or a mesh that has degraded: smaller faces are stiffer)",
                    step=step, time=time, diagnostics=diag)
        else:
            self._flicker_run = 0

    def check_energy(self, energy, step, time, diag):
        if not np.isfinite(energy):
            raise NonFiniteError(f"energy is not finite ({energy})", step=step, time=time, diagnostics=diag)
        if self.passive and self._last_energy is not None:
            if energy > self._last_energy + self.energy_rtol * abs(self._last_energy):
                raise EnergyIncreaseError(
                    f"energy rose from {self._last_energy:.15g} to {energy:.15g} under passive dynamics "
                    f"(uniform tension, no flow): dt is too large", step=step, time=time, diagnostics=diag)
        self._last_energy = energy

    def check_geometry(self, n_flipped, min_face_area, area_floor, volume, volume_prev, closed,
                       step, time, diag, fold=None):
        """``fold``: optional (cos, face a, face b) of the sharpest fold between neighbouring faces."""
        if not np.isfinite(min_face_area) or (closed and not np.isfinite(volume)):
            raise NonFiniteError("positions became non-finite", step=step, time=time, diagnostics=diag)
        if n_flipped:
            raise InvertedFaceError(f"{n_flipped} face normal(s) flipped in one step (tangled mesh)",
                                    step=step, time=time, diagnostics=diag)
        if fold is not None and fold[0] < FOLD_COS:
            # a fold that built up over several steps (no single-step flip): the mesh is tangling
            raise InvertedFaceError(f"faces {fold[1]} and {fold[2]} fold onto each other (angle between their "
                                    f"normals {np.degrees(np.arccos(max(fold[0], -1.0))):.0f} deg > 120 deg): "
                                    f"tangled mesh", step=step, time=time, diagnostics=diag)
        if min_face_area <= area_floor:
            raise InvertedFaceError(f"a face degenerated to area {min_face_area:.3g} "
                                    f"(floor {area_floor:.3g})", step=step, time=time, diagnostics=diag)
        if closed:
            if volume <= 0:
                raise VolumeCollapseError(f"enclosed volume became {volume:.6g} <= 0",
                                          step=step, time=time, diagnostics=diag)
            if volume_prev is not None and abs(volume - volume_prev) > self.max_volume_change * volume_prev:
                raise VolumeCollapseError(
                    f"volume changed by {100 * (volume - volume_prev) / volume_prev:.2f} % in one step "
                    f"(limit {100 * self.max_volume_change:.0f} %)", step=step, time=time, diagnostics=diag)
