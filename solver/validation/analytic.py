"""Closed-form solutions the solver is validated against (docs/theory/model.md §4)."""
from __future__ import annotations

import numpy as np


def sphere_area(radius: float) -> float:
    return 4.0 * np.pi * radius ** 2


def sphere_volume(radius: float) -> float:
    return 4.0 / 3.0 * np.pi * radius ** 3


def sphere_total_mean_curvature(radius: float) -> float:
    """∫ H dA = 4πR with H = 1/R."""
    return 4.0 * np.pi * radius


def sphere_bending_energy(kappa: float) -> float:
    """(κ/2)∫(2H)² dA = 8πκ, independent of R."""
    return 8.0 * np.pi * kappa


def migration_speed(gamma1: float, xi: float, radius: float, zeta_s: float = 0.0) -> float:
    """Speed of a sphere under Γ = Γ₀ − Γ₁ p̂·r̂ (docs/theory/model.md §4b): 2Γ₁R/(ξR² + 6ζ_s).

    Independent of Γ₀, κ and the shear viscosity η_s.  ξ = 0 gives the limit Γ₁R/(3ζ_s).
    """
    denom = xi * radius ** 2 + 6.0 * zeta_s
    if denom == 0:
        raise ValueError("migration speed undefined for xi = 0 and zeta_s = 0")
    return 2.0 * gamma1 * radius / denom


def poiseuille_profile(y: np.ndarray, f: float, ly: float, eta_s: float) -> np.ndarray:
    """Counter-flowing slab Poiseuille profile v_x(y) (docs/theory/model.md §4a), zero-mean gauge.

    v = f/(2η_s)·y(L_y/2 − y) on [0, L_y/2] and its negative mirror on [L_y/2, L_y];
    y is wrapped into [0, L_y).
    """
    y = np.mod(np.asarray(y, dtype=np.float64), ly)
    h = ly / 2.0
    upper = y > h
    yy = np.where(upper, y - h, y)
    v = f / (2.0 * eta_s) * yy * (h - yy)
    return np.where(upper, -v, v)


def poiseuille_vmax(f: float, ly: float, eta_s: float) -> float:
    """v_max = f L_y²/(32 η_s) at y = L_y/4."""
    return f * ly ** 2 / (32.0 * eta_s)


def shape_relaxation_rate(l: int, gamma0: float, kappa: float, xi: float, radius: float) -> float:
    """Decay rate of an l-th shape mode of a sphere with friction only (docs/theory/numerics.md §4.1, S1).

    σ_l = (l − 1)(l + 2)[Γ₀ + κ l(l + 1)/R²]/(ξR²), with the Laplace pressure Δp = 2Γ₀/R.
    """
    return (l - 1) * (l + 2) * (gamma0 + kappa * l * (l + 1) / radius ** 2) / (xi * radius ** 2)


def shear_angular_velocity(rate: float) -> np.ndarray:
    """Angular velocity of a sphere in u_e = (q z, 0, 0): (0, q/2, 0) (docs/theory/model.md §4c.1)."""
    return np.array([0.0, rate / 2.0, 0.0])


def shear_deformation(rate: float, xi: float, radius: float, gamma0: float, kappa: float) -> float:
    """Peak relative l = 2 deformation u_max/R = qξR⁴/(8(Γ₀R² + 6κ)) of a sphere in simple shear
    (dimensionless; docs/theory/model.md §4c.3)."""
    return rate * xi * radius ** 4 / (8.0 * (gamma0 * radius ** 2 + 6.0 * kappa))


def observed_order(h: np.ndarray, err: np.ndarray) -> np.ndarray:
    """Observed convergence orders log(e_k/e_{k+1}) / log(h_k/h_{k+1}) between successive levels."""
    h = np.asarray(h, dtype=np.float64)
    err = np.abs(np.asarray(err, dtype=np.float64))
    return np.log(err[:-1] / err[1:]) / np.log(h[:-1] / h[1:])
