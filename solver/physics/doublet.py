"""Closed form of the symmetric doublet (docs/theory/many_cells.md §7).

Two equal cells of tension Γ and volume V = 4πR³/3 each, adhering with energy W per contact area
(0 ≤ W ≤ 2Γ), minimise E = 2Γ A_free + (2Γ − W) A_c at fixed volume as two spheres of radius ρ
truncated by the contact plane at ρ cos φ from their centres:

    cos φ = 1 − W/(2Γ)                       (Young–Dupré for a doublet)
    ρ = R [4 / (2 + 3 cos φ − cos³ φ)]^{1/3}  (the volume kept)
    contact-disc radius a = ρ sin φ,   doublet length L = 2ρ(1 + cos φ).
"""
from __future__ import annotations

import math


def doublet_shape(adhesion: float, tension: float = 1.0, radius: float = 1.0) -> dict:
    """The doublet's ``cos_phi``, ``phi_deg``, cap radius ``rho`` [l], contact-disc radius ``disc`` [l]
    and ``length`` [l] for adhesion W [Γ₀] ≤ 2Γ, tension Γ [Γ₀], cell radius R [l]."""
    W, G, R = float(adhesion), float(tension), float(radius)
    if not (G > 0 and R > 0 and 0 <= W <= 2 * G):
        raise ValueError(f"doublet_shape(adhesion={adhesion!r}, tension={tension!r}, radius={radius!r}): "
                         f"allowed are tension > 0, radius > 0 and 0 <= adhesion <= 2 tension")
    c = 1.0 - W / (2.0 * G)
    rho = R * (4.0 / (2.0 + 3.0 * c - c ** 3)) ** (1.0 / 3.0)
    s = math.sqrt(max(0.0, 1.0 - c * c))
    return dict(cos_phi=c, phi_deg=math.degrees(math.acos(c)), rho=rho, disc=rho * s, length=2.0 * rho * (1.0 + c))
