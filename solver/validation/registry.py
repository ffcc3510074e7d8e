"""The named validation cases that ``cellenv validate`` runs.

Cases (``CASES``):

* ``sphere``      area, volume, total mean curvature, bending energy of icospheres vs 4πR², 4πR³/3,
                  4πR, 8πκ; observed order ≈ 2 over the levels.
* ``migration``   volume-centroid speed of a polarized sphere vs 2Γ₁R/(ξR² + 6ζ_s) (friction only
                  by default; ``--set eta_s=1 --set zeta_s=1`` or the ``migration-viscous`` case adds
                  viscosity); direction along p̂; order ≈ 2.
* ``relaxation``  decay rate of a small l = 2 shape mode vs σ₂ = 4(Γ₀ + 6κ/R²)/(ξR²).
* ``poiseuille``  A1 planar flow, ξ = 0: v_max vs f L_y²/(32 η_s) and the RMS profile error.
* ``shear``       A2 cell in simple shear: angular velocity vs q/2 and the exact force/torque
                  identities; ``shear-viscous`` adds membrane viscosity.
* ``polarization-linear``  the regulator's l = 1 growth rate vs 6Γ_a/(ξR² + 6ζ_s) − 2D/R² − k at
                  level 3 (ALE; Lagrangian + remeshing), thresholds, Y_lm diffusion, the numerical
                  diffusivity of the ALE flux (:mod:`solver.validation.polarization`).

* ``confinement-fast``  a cell squeezed between plates (one gap, level 3): plate force, equator radius
                  and pressure vs the constant-mean-curvature closed form; wall crossings = 0
                  (:mod:`solver.validation.confinement`).

* ``population-fast``  many cells (level 3): a symmetric doublet relaxed from below and above the
                  Young–Dupré angle (the angle in the band, the band's midpoint, the truncated-sphere
                  shape), Newton's third law (pair forces, the summed friction force of an unequal
                  pair, a symmetric pair's common centroid), a triplet relaxing to the equilateral
                  triangle; vertices inside another cell = 0 (:mod:`solver.validation.population`).

Slow cases (``SLOW_CASES``, run only when named, e.g. ``cellenv validate remesh-gaps``; each takes
one to three minutes on one core):

* ``remesh-gaps``     the paper's A2 experiment: a cell rotating in simple shear with dynamic
                      remeshing (Lagrangian vertices), l_d ∈ {2, 1, 0.5}, λ ∈ {0.1, 0.01, 0.001},
                      correction on/off; mean and spread of the per-pass relative gaps in V, A_t, M_t
                      and U.  Targets: every mean gap ≤ 1e-5 at l_d ≤ 1, λ ≤ 0.01 with correction;
                      the correction at least halves every mean gap.
* ``migration-long``  a migrating cell with Lagrangian vertices and remeshing over two diameters:
                      minimum angle ≥ 20°, edges within [0.5, 2] l_d, no invariant violated, mean
                      speed within 2 % of 2Γ₁R/(ξR² + 6ζ_s), volume drift from remeshing < 1e-4.
* ``polarization``    the regulator at levels 3 and 4 (σ₁ within 2 % at level 4, observed order),
                      thresholds, conservation over a long remeshing run, spontaneous migration over
                      seeds and the bifurcation diagram (about 5 minutes).
* ``extremes``        the extremes matrix (:mod:`solver.validation.extremes`, ~10 s): μ = 0, ξ = 0, κ = 0, Γ₁ > Γ₀,
                      ζ_s = 1000, 10242 vertices, dt 0.5×/2× the explicit limit, large-capillary shear,
                      semi-implicit steps, env truncation, recordings of failing runs; ``--set
                      rows=NAME,NAME`` selects rows.
* ``confinement``     plates at two gaps (CMC force/radius/pressure, F = −dE/dh), adhesion (below), channel
                      migration (force-free, speed vs channel radius and ξ_w/ξ)
                      (:mod:`solver.validation.confinement`; several minutes).
* ``adhesion``        the adhesion rows alone: the apparent contact angle at levels 3 and 4, δ = 3, two W,
                      against the soft-law continuum at the measured pressure and, with its finite-δ shift,
                      Young–Dupré (:mod:`solver.validation.confinement_adhesion`; part of ``confinement``;
                      several minutes).
* ``plates-moving``   the ``plates`` preset: plates moved in over time to h = 0.7·2R and held; the relaxed
                      plate force, equator radius and pressure vs the CMC squeeze at that gap, crossings
                      counted every step (part of ``confinement``; about half a minute).
* ``population``      the doublet at W = 0.5 and 1 Γ₀ (4 τ each side), Newton, the triplet over 3 τ
                      (:mod:`solver.validation.population`; about two minutes of CPU).
"""
from __future__ import annotations

import warnings

from solver.validation.cases import (case_migration, case_migration_long, case_poiseuille, case_relaxation,
                                     case_remesh_gaps, case_shear, case_sphere)
from solver.validation.confinement import case_confinement, case_confinement_fast, case_plates_moving
from solver.validation.confinement_adhesion import case_adhesion
from solver.validation.extremes import case_extremes
from solver.validation.polarization import case_polarization, case_polarization_linear
from solver.validation.population import case_population, case_population_fast

CASES = {
    "sphere": case_sphere,
    "migration": case_migration,
    "migration-viscous": lambda levels=None, overrides=(): case_migration(levels, overrides, viscous=True),
    "relaxation": case_relaxation,
    "poiseuille": case_poiseuille,
    "shear": case_shear,
    "shear-viscous": lambda levels=None, overrides=(): case_shear(levels, overrides, viscous=True),
    "polarization-linear": case_polarization_linear,
    "confinement-fast": case_confinement_fast,
    "population-fast": case_population_fast,
}

#: cases that take minutes; run only when named (``run_cases(None)`` and a bare
#: ``cellenv validate`` use :data:`CASES`)
SLOW_CASES = {
    "remesh-gaps": case_remesh_gaps,
    "migration-long": case_migration_long,
    "extremes": case_extremes,
    "polarization": case_polarization,
    "confinement": case_confinement,
    "plates-moving": case_plates_moving,
    "adhesion": case_adhesion,
    "population": case_population,
}


def run_cases(names=None, levels=None, overrides=()):
    """Run the named cases (default: every case in :data:`CASES`, not the :data:`SLOW_CASES`)
    and return their :class:`CaseResult` list."""
    names = list(names or CASES)
    known = {**CASES, **SLOW_CASES}
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ValueError(f"unknown validation case(s) {unknown}: allowed are {', '.join(known)}")
    out = []
    for n in names:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            out.append(known[n](levels, overrides))
    return out
