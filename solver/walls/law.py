"""The contact law: energy per unit membrane area φ(d) and the contact-friction switch s(d)
(docs/theory/confinement.md §2).

With x = d/δ (δ = ``wall_range``), x₀ = :data:`WELL_POSITION` and S(t) = 1 − 10t³ + 15t⁴ − 6t⁵ (a C²
step from 1 to 0)::

    φ(d) = −W + ε b(x/x₀),            0 < x ≤ x₀      b(y) = −(1 − y)² ln y   (a barrier, +∞ at y → 0)
    φ(d) = −W S((x − x₀)/(1 − x₀)),   x₀ ≤ x < 1      (the adhesion well, depth W at x₀)
    φ(d) = 0,                          x ≥ 1

φ is C² everywhere on d > 0 (b, b', b'' vanish at y = 1; S', S'' vanish at both ends), its minimum
is exactly −W at d = x₀δ, and it diverges at contact.  ε = :data:`BARRIER_ENERGY` Γ₀ sets the
barrier's strength; W = 0 leaves a pure barrier of range x₀δ.
The contact friction adds ξ_w s(d), s(d) = S(d/δ) for d < δ (1 at contact, 0 beyond δ, C²).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

#: position of the adhesion minimum as a fraction of the range δ
WELL_POSITION = 0.5
#: barrier strength ε [Γ₀] (energy per area)
BARRIER_ENERGY = 1.0


@njit(cache=True, inline="always")
def law_point(d, delta, W, eps, x0):
    """(φ, φ', φ'', s) at one distance d (the scalar body of :func:`contact_law`, inlined by the
    fused wall kernels; the same expressions, so the same bits)."""
    if d >= delta:                        # x ≥ 1 (what d/δ would give; saves the division)
        return 0.0, 0.0, 0.0, 0.0
    x = d / delta
    if x >= 1.0:
        return 0.0, 0.0, 0.0, 0.0
    if x <= 0.0:
        return np.inf, -np.inf, np.inf, 1.0
    x2 = x * x
    sw = max(0.0, 1.0 - x2 * x * (10.0 - 15.0 * x + 6.0 * x2))
    if x < x0:
        y = x / x0
        ly = math.log(y)
        om = 1.0 - y
        b = -om * om * ly
        db = 2.0 * om * ly - om * om / y
        ddb = -2.0 * ly + 4.0 * om / y + om * om / (y * y)
        s = 1.0 / (x0 * delta)
        return -W + eps * b, eps * db * s, eps * ddb * s * s, sw
    t = (x - x0) / (1.0 - x0)
    t2 = t * t
    S = 1.0 - t2 * t * (10.0 - 15.0 * t + 6.0 * t2)
    dS = -30.0 * t2 * (1.0 - t) * (1.0 - t)
    ddS = -60.0 * t * (1.0 - t) * (1.0 - 2.0 * t)
    s = 1.0 / ((1.0 - x0) * delta)
    return -W * S, -W * dS * s, -W * ddS * s * s, sw


@njit(cache=True)
def contact_law(d, delta, W, eps, x0, phi, dphi, ddphi, sw):
    """φ, φ', φ'' [per area, per l, per l²] and the friction switch s at distances d (N,);
    d ≤ 0 gives φ = +∞ (a vertex inside a wall)."""
    for i in range(d.shape[0]):
        phi[i], dphi[i], ddphi[i], sw[i] = law_point(d[i], delta, W, eps, x0)


def evaluate(d, delta, W, eps=BARRIER_ENERGY, x0=WELL_POSITION):
    """(φ, φ', φ'', s) at distances d, as new arrays (tests, plots)."""
    d = np.ascontiguousarray(d, dtype=np.float64)
    out = [np.empty_like(d) for _ in range(4)]
    contact_law(d, float(delta), float(W), float(eps), float(x0), *out)
    return tuple(out)


def equilibrium_distance(pressure, delta, W, eps=BARRIER_ENERGY, x0=WELL_POSITION):
    """The distance at which a flat contact patch under a normal load ``pressure`` [Γ₀/l] (pushing the
    membrane into the wall) rests: −φ'(d) = pressure in the barrier (bisection)."""
    lo, hi = 1e-12 * delta, x0 * delta
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        dp = evaluate(np.array([mid]), delta, W, eps, x0)[1][0]
        if -dp > pressure:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)
