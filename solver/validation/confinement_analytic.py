"""Closed forms of confinement (docs/theory/confinement.md §4–5): the plate squeeze and Young–Dupré.

Plate squeeze.  A non-adhesive cell of volume V between parallel plates a gap h apart, tension Γ,
no bending: the free membrane is a constant-mean-curvature surface of revolution (Laplace,
Δp = 2ΓH) that leaves each plate tangentially at the contact radius r_c and is vertical at the
equator r_m.  The vertical force balance of the part above height z, with α the angle of the
meridian to the horizontal, is the first integral

    Δp π r² − 2πΓ r sin α = F          (F: the force on each plate)

so F = Δp π r_c² (α = 0) = Δp π r_m² − 2πΓ r_m (α = π/2).  With a = Δp/(2Γ), b = F/(2πΓ),
r(α) = (sin α + √(sin²α + 4ab)) / (2a) and dz/dα = tan α dr/dα = sin α (1 + sin α/√(sin²α + 4ab))/(2a):

    h/2 = ∫₀^{π/2} dz/dα dα,     V/2 = ∫₀^{π/2} π r² dz/dα dα.

In β = 4ab these are h·a = Hh(β) and V·a³ = Hv(β); V/h³ = Hv/Hh³ fixes β (bisection; β = 0 is the
sphere, V/h³ = π/6), then a = Hh(β)/h, Δp = 2Γa, F = πΓβ/(2a).

Young–Dupré.  A cell adhering with energy W per area keeps its free membrane a spherical cap
(radius ρ, height H above the substrate) meeting the substrate at the contact angle θ,
cos θ = W/Γ − 1; V = πH²(3ρ − H)/3 and H = ρ(1 − cos θ).
"""
from __future__ import annotations

import math

import numpy as np

_GL_X, _GL_W = np.polynomial.legendre.leggauss(96)
_ALPHA = 0.25 * math.pi * (_GL_X + 1.0)          # Gauss–Legendre nodes on [0, π/2]
_WEIGHT = 0.25 * math.pi * _GL_W


def _integrals(beta: float) -> tuple[float, float]:
    s = np.sin(_ALPHA)
    root = np.sqrt(s * s + beta)
    rho = 0.5 * (s + root)                       # r·a
    dz = 0.5 * s * (1.0 + s / np.where(root > 0, root, 1.0))   # a·dz/dα
    return float(2.0 * (_WEIGHT @ dz)), float(2.0 * math.pi * (_WEIGHT @ (rho * rho * dz)))


def plate_squeeze(h: float, volume: float, gamma: float = 1.0) -> dict:
    """The constant-mean-curvature squeeze at gap ``h`` [l] and ``volume`` [l³]: a dict of
    ``pressure`` Δp [Γ₀/l], ``force`` F on each plate [Γ₀ l], ``r_m`` (equator) and ``r_c``
    (contact) radii [l], ``area`` of the membrane [l²].  Raises ``ValueError`` when the volume does
    not fit (h ≥ the free sphere's diameter: no contact)."""
    h, volume, gamma = float(h), float(volume), float(gamma)
    if not (h > 0 and volume > 0 and gamma > 0):
        raise ValueError(f"plate_squeeze(h={h!r}, volume={volume!r}, gamma={gamma!r}): allowed are h, volume, "
                         f"gamma > 0")
    target = volume / h ** 3
    if target <= math.pi / 6:
        raise ValueError(f"plate_squeeze: gap h = {h:g} is at least the free sphere's diameter "
                         f"{2 * (3 * volume / (4 * math.pi)) ** (1 / 3):g} of volume {volume:g}: the plates do not touch")

    def ratio(beta):
        hh, vv = _integrals(beta)
        return vv / hh ** 3

    lo, hi = 0.0, 1.0
    while ratio(hi) < target:
        hi *= 4.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if ratio(mid) < target:
            lo = mid
        else:
            hi = mid
    beta = 0.5 * (lo + hi)
    hh, _ = _integrals(beta)
    a = hh / h
    b = beta / (4.0 * a)
    r_m = (1.0 + math.sqrt(1.0 + beta)) / (2.0 * a)
    r_c = math.sqrt(b / a)
    # membrane area: the two flat contact discs plus the free profile, ds = dr/cos α
    s = np.sin(_ALPHA)
    root = np.sqrt(s * s + beta)
    rho = 0.5 * (s + root) / a
    ds = (1.0 + s / np.where(root > 0, root, 1.0)) / (2.0 * a)       # |dr/dα| / cos α
    area = 2.0 * math.pi * r_c ** 2 + 2.0 * float(_WEIGHT @ (2.0 * math.pi * rho * ds))
    return {"pressure": 2.0 * gamma * a, "force": 2.0 * math.pi * gamma * b, "r_m": r_m, "r_c": r_c,
            "area": area, "beta": beta}


def young_dupre_cos(adhesion: float, gamma: float = 1.0) -> float:
    """cos θ = W/Γ − 1 (θ the contact angle inside the cell; W ≤ 2Γ)."""
    return float(adhesion) / float(gamma) - 1.0


def cap_cos_angle(height: float, volume: float) -> float:
    """cos θ of a spherical cap of ``height`` H and ``volume`` V: ρ = (3V/(πH²) + H)/3, cos θ = 1 − H/ρ."""
    rho = (3.0 * volume / (math.pi * height ** 2) + height) / 3.0
    return 1.0 - height / rho
