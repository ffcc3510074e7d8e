"""The continuum apparent contact angle of a tense membrane on an adhesive plane under the soft contact
law at a finite range δ (docs/theory/confinement.md §5.4): the axisymmetric equilibrium profile, solved
by shooting.

A membrane of tension Γ on the plane z = 0 stores Γ + φ(z) per area (φ the law of
:mod:`solver.walls.law`, z the distance to the plane), and encloses a volume under the pressure
difference p.  Its axisymmetric equilibrium, meridian (r(s), z(s)) by arclength s from the top, tangent
angle ψ (0 at the top, π on the adhered plateau), outward normal (sin ψ, cos ψ):

    σ(z) (dψ/ds + sin ψ / r) + σ'(z) cos ψ = p,   σ = Γ + φ(z),   dr/ds = cos ψ,   dz/ds = −sin ψ.

Above the band (z ≥ δ, φ = 0) this is a sphere of radius ρ = 2Γ/p; its centre height z_c is the one
unknown.  Too high a centre and the profile turns back up before reaching the plateau, too low and it
reaches the plateau's height still descending; the equilibrium is the separatrix between the two, which
lands on the plateau z = d₀ (−φ'(d₀) = p).  The apparent angle is the one at which that sphere meets
the plane z = d₀: cos θ = −(z_c − d₀)/ρ, the same construction
:func:`solver.validation.confinement_adhesion.apparent_angle` applies to the simulated cap.  Bending is
not in this profile.
"""
from __future__ import annotations

import math

from scipy.integrate import solve_ivp

from solver.walls.law import BARRIER_ENERGY, WELL_POSITION, equilibrium_distance, law_point


def _shoot(zc, rho, p, gamma, delta, W, eps, x0, d0):
    """+1 when the profile from the sphere centred at height zc turns up above the plateau, −1 when it
    reaches the plateau's height still descending."""
    cos_e = (delta - zc) / rho                 # where the sphere enters the band (lower half: ψ > π/2)
    if cos_e <= -1.0:                          # the whole sphere lies above the band: it never comes down
        return 1
    psi_e = math.acos(max(-1.0, min(1.0, cos_e)))
    y0 = [rho * math.sin(psi_e), delta, psi_e]

    def rhs(s, y):
        r, z, psi = y
        phi, dphi, _, _ = law_point(max(z, 1e-300), delta, W, eps, x0)
        sig = gamma + phi
        return [math.cos(psi), -math.sin(psi), (p - dphi * math.cos(psi)) / sig - math.sin(psi) / max(r, 1e-12)]

    def up(s, y):                               # the profile turns horizontal (ψ = π) above the plateau
        return y[2] - math.pi
    up.terminal = True

    def down(s, y):                             # the profile reaches the plateau's height
        return y[1] - d0
    down.terminal = True
    sol = solve_ivp(rhs, (0.0, 20.0 * delta + rho), y0, events=(up, down), rtol=1e-11, atol=1e-13,
                    method="LSODA")
    if sol.t_events[0].size:
        return 1
    if sol.t_events[1].size:
        return -1
    return 1 if sol.y[1, -1] > d0 else -1


def soft_contact_angle(pressure: float, delta: float, adhesion: float, gamma: float = 1.0,
                       eps: float = BARRIER_ENERGY, x0: float = WELL_POSITION, iterations: int = 40) -> dict:
    """The apparent contact angle [deg] of the axisymmetric soft-law equilibrium (module docstring) at
    pressure ``pressure`` [Γ₀/l], range ``delta`` [l], adhesion ``adhesion`` W [Γ₀] and tension
    ``gamma`` [Γ₀]; a dict of ``angle_deg``, ``cos``, ``radius`` ρ = 2Γ/p, ``centre`` z_c and ``d0``
    (heights above the plane).  Bisection on the angle (z_c = d₀ − ρ cos θ) within Young–Dupré ± 25°, ``iterations`` halvings."""
    for name, v in (("pressure", pressure), ("delta", delta), ("gamma", gamma)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"soft_contact_angle: {name} = {v!r} is invalid: allowed is a finite number > 0")
    if not (math.isfinite(adhesion) and 0 < adhesion < 2 * gamma):
        raise ValueError(f"soft_contact_angle: adhesion = {adhesion!r} is invalid: allowed is 0 < W < 2Γ")
    rho = 2.0 * gamma / pressure
    d0 = equilibrium_distance(pressure, delta, adhesion, eps, x0)
    young = math.degrees(math.acos(adhesion / gamma - 1.0))

    def sign(theta):
        return _shoot(d0 - rho * math.cos(math.radians(theta)), rho, pressure, gamma, delta, adhesion, eps, x0, d0)
    lo, hi = max(1.0, young - 25.0), min(179.0, young + 25.0)      # bracket the angle about Young–Dupré
    if sign(lo) > 0 or sign(hi) < 0:
        raise ValueError(f"soft_contact_angle: no equilibrium profile between {lo:g}° and {hi:g}° "
                         f"(pressure {pressure:g}, delta {delta:g}, adhesion {adhesion:g})")
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if sign(mid) > 0:
            hi = mid
        else:
            lo = mid
    theta = 0.5 * (lo + hi)
    c = math.cos(math.radians(theta))
    zc = d0 - rho * c
    return dict(angle_deg=math.degrees(math.acos(max(-1.0, min(1.0, c)))), cos=c, radius=rho, centre=zc, d0=d0)
