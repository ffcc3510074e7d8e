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


# -- the membrane-bound regulator (docs/theory/regulator.md) -------------------------------------------

def regulator_growth_rate_l1(gain: float, diffusion: float, turnover: float, xi: float, radius: float,
                             zeta_s: float = 0.0) -> float:
    """Linear growth rate σ₁ [1/τ] of the l = 1 (polarity) mode of c about c = 1 on a sphere
    (docs/theory/regulator.md §2): σ₁ = 6Γ_a/(ξR² + 6ζ_s) − 2D/R² − k.

    Independent of Γ₀, κ and η_s: the l = 1 flow is a rigid translation plus a gradient flow with no
    shear.  The 6 is 2 (tangential Marangoni flow, ∇_s·v_t) + 4 (dilution 2H v_n of the normal part).
    """
    denom = xi * radius ** 2 + 6.0 * zeta_s
    if denom == 0:
        raise ValueError("σ₁ undefined for xi = 0 and zeta_s = 0")
    return 6.0 * gain / denom - 2.0 * diffusion / radius ** 2 - turnover


def regulator_threshold(diffusion: float, turnover: float, xi: float, radius: float, zeta_s: float = 0.0) -> float:
    """Gain Γ_a* [Γ₀] where σ₁ changes sign: (2D/R² + k)(ξR² + 6ζ_s)/6."""
    return (2.0 * diffusion / radius ** 2 + turnover) * (xi * radius ** 2 + 6.0 * zeta_s) / 6.0


def regulator_mode_matrix(l: int, gain: float, diffusion: float, turnover: float, xi: float, radius: float,
                          gamma0: float, kappa: float, eta_s: float = 0.0, zeta_s: float = 0.0) -> np.ndarray:
    """Linear dynamics d/dt (ε, u) = J (ε, u) of a mode δc = ε Y_lm, normal displacement u Y_lm (l ≥ 1).

    The velocity v_n = a Y, v_t = R b ∇_s Y minimises the Rayleighian (docs/theory/regulator.md §2):

        (ξR² + 4ζ_s) a − 2Lζ_s b = −2Γ_a R ε − E_l R² u,
        −2ζ_s a + (ξR² + η_s(L − 2) + Lζ_s) b = Γ_a R ε,       L = l(l + 1),

    with the shape stiffness E_l = (l − 1)(l + 2)(Γ₀ + κL/R²)/R²; then u̇ = a and
    ε̇ = −(2a − Lb)/R − (DL/R² + k) ε.  For l = 1, E_1 = 0 and u is a rigid translation.
    """
    L = l * (l + 1)
    R = radius
    E = (l - 1) * (l + 2) * (gamma0 + kappa * L / R ** 2) / R ** 2
    M = np.array([[xi * R ** 2 + 4.0 * zeta_s, -2.0 * L * zeta_s],
                  [-2.0 * zeta_s, xi * R ** 2 + eta_s * (L - 2) + L * zeta_s]])
    # columns: response (a, b) to ε = 1 and to u = 1
    rhs = np.array([[-2.0 * gain * R, -E * R ** 2], [gain * R, 0.0]])
    ab = np.linalg.solve(M, rhs)
    div = 2.0 * ab[0] - L * ab[1]                  # R ∇_s·v per unit ε and per unit u
    J = np.empty((2, 2))
    J[0] = -div / R
    J[0, 0] -= diffusion * L / R ** 2 + turnover
    J[1] = ab[0]
    return J


def regulator_growth_rate(l: int, gain: float, diffusion: float, turnover: float, xi: float, radius: float,
                          gamma0: float, kappa: float, eta_s: float = 0.0, zeta_s: float = 0.0) -> float:
    """Largest real part of the eigenvalues of :func:`regulator_mode_matrix` [1/τ] (l ≥ 2: c and shape
    coupled); l = 1 gives :func:`regulator_growth_rate_l1`."""
    if l == 1:
        return regulator_growth_rate_l1(gain, diffusion, turnover, xi, radius, zeta_s)
    J = regulator_mode_matrix(l, gain, diffusion, turnover, xi, radius, gamma0, kappa, eta_s, zeta_s)
    return float(np.linalg.eigvals(J).real.max())


def regulator_diffusion_rate(l: int, diffusion: float, radius: float) -> float:
    """Decay rate D l(l + 1)/R² [1/τ] of a Y_lm pattern of c on a fixed sphere."""
    return diffusion * l * (l + 1) / radius ** 2
