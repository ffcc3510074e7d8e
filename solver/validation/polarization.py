"""Validation of the membrane-bound regulator (docs/theory/regulator.md): linear growth of the polarity
mode, its threshold, pure diffusion, conservation, and spontaneous migration with its bifurcation diagram.

Cases (registered in :mod:`solver.validation.registry`):

* ``polarization-linear`` (fast, level 3): l = 1 growth rate below/above threshold (ALE, and Lagrangian
  with remeshing) vs σ₁ = 6Γ_a/(ξR² + 6ζ_s) − 2D/R² − k; the threshold Γ_a* for two (D, k, ζ_s) sets;
  Y_lm diffusion on a fixed sphere vs D l(l+1)/R²; numerical diffusivity of the ALE flux.
* ``polarization`` (slow): the same growth rates at levels 3 and 4 with the observed order (2 % at
  level 4), thresholds at level 4, conservation of ∫c dA over a long remeshing run (k = s = 0),
  spontaneous migration from noise over seeds, and the bifurcation diagram (steady speed vs Γ_a).
"""
from __future__ import annotations

import numpy as np

from solver.mesh.geometry import vertex_areas
from solver.mesh.mesh import icosphere
from solver.physics.regulator import Regulator, exchange, upwind_exchange
from solver.scene import preset
from solver.simulation import Simulation, build_mesh
from solver.validation import analytic
from solver.validation.result import CaseResult

#: the parameter sets (D [l²/τ], k [1/τ], η_s, ζ_s [Γ₀τ]) of the threshold check; R = 10, ξ = 0.5
PARAMETER_SETS = ({"regulator_diffusion": 2.0, "regulator_turnover": 0.02, "eta_s": 0.0, "zeta_s": 0.0},
                  {"regulator_diffusion": 1.0, "regulator_turnover": 0.0, "eta_s": 1.0, "zeta_s": 2.0})


def polarity_vector(x: np.ndarray, c: np.ndarray, A: np.ndarray, centroid: np.ndarray) -> np.ndarray:
    """P = Σ_i A_i (c_i − c̄) r̂_i (3,) [l²]: the l = 1 part of c (|P| ∝ its amplitude; the rear of a
    migrating cell, where c gathers, lies along +P)."""
    r = x - centroid
    rh = r / np.linalg.norm(r, axis=1)[:, None]
    cbar = float((c * A).sum() / A.sum())
    return ((c - cbar) * A) @ rh


def base_scene(level=3, **changes):
    """The regulator scene of the checks: the migration preset's cell (R = 10, ξ = 0.5, κ = 1, ALE)
    with Γ₁ = 0 and the regulator on (first parameter set)."""
    s = preset("migration").replace(name="polarization", gamma1=0.0, level=level, regulator=True,
                                    **PARAMETER_SETS[0])
    return s.replace(**changes) if changes else s


def measure_growth_rate(scene, t_end=30.0, amplitude=1e-3, every=20):
    """Growth rate [1/τ] of |P| from c = 1 + amplitude·ẑ·r̂ (least squares of ln|P| over the last two
    thirds of the run, after the other discrete modes have decayed)."""
    x = build_mesh(scene).vertices
    sim = Simulation(scene, regulator=1.0 + amplitude * x[:, 2] / np.linalg.norm(x, axis=1))
    ts, ps = [], []

    def observe(s):
        ts.append(s.time)
        ps.append(np.linalg.norm(polarity_vector(np.asarray(s.vertices), s._regulator.c, s._A, s.centroid)))
    sim.run(t_end=t_end, observer=observe, every=every)
    ts, ps = np.array(ts), np.array(ps)
    k = len(ts) // 3
    return float(np.polyfit(ts[k:], np.log(ps[k:]), 1)[0]), sim


def _sigma1(scene):
    return analytic.regulator_growth_rate_l1(scene.regulator_gain, scene.regulator_diffusion,
                                             scene.regulator_turnover, scene.xi, scene.radius, scene.zeta_s)


def _threshold(scene):
    return analytic.regulator_threshold(scene.regulator_diffusion, scene.regulator_turnover, scene.xi,
                                        scene.radius, scene.zeta_s)


def _motion_scene(scene, motion):
    if motion == "lagrangian+remesh":
        return scene.replace(mesh_motion="lagrangian", remesh=True, remesh_every=50)
    return scene.replace(mesh_motion="ale")


def growth_rate_rows(res, levels, motions, tolerance_at, t_end=30.0, overrides=()):
    """Rows of σ₁ below (Γ_a = Γ_a*/2) and above (Γ_a = 1.6 Γ_a*) threshold for each level and motion."""
    for motion in motions:
        for factor in (0.5, 1.6):
            h, errs = [], []
            for L in levels:
                s = base_scene(L).with_overrides(list(overrides))
                s = _motion_scene(s.replace(regulator_gain=factor * _threshold(s)), motion)
                got, sim = measure_growth_rate(s, t_end)
                exp = _sigma1(s)
                q = f"sigma1 {motion} gain={factor:g}x"
                res.add(L, sim.mesh.n_vertices, q, got, exp, tolerance=tolerance_at.get(L))
                h.append(float(sim.mesh.edge_lengths().mean()))
                errs.append(got / exp - 1.0)
                res.series.setdefault("growth", []).append(dict(level=L, motion=motion, factor=factor,
                                                                gain=s.regulator_gain, measured=got,
                                                                expected=exp))
            if len(levels) > 1:
                orders = analytic.observed_order(h, errs)
                rows = [r for r in res.rows if r["quantity"] == q]
                for r, p in zip(rows[1:], orders):
                    r["order"] = float(p)


def threshold_rows(res, level, tolerance, t_end=30.0):
    """Γ_a* from σ₁ measured at two gains (σ₁ is linear in Γ_a) for each parameter set (ALE)."""
    for i, ps in enumerate(PARAMETER_SETS):
        s = base_scene(level, **ps)
        g_star = _threshold(s)
        gains = (0.5 * g_star, 1.5 * g_star)
        rates = [measure_growth_rate(s.replace(regulator_gain=g), t_end)[0] for g in gains]
        measured = gains[0] - rates[0] * (gains[1] - gains[0]) / (rates[1] - rates[0])
        res.add(level, 10 * 4 ** level + 2, f"threshold set {i} (D={ps['regulator_diffusion']:g}, "
                f"k={ps['regulator_turnover']:g}, zeta_s={ps['zeta_s']:g})", measured, g_star, tolerance=tolerance)
        res.series.setdefault("threshold", []).append(dict(level=level, set=i, gains=gains, rates=rates,
                                                           measured=measured, expected=g_star))


def diffusion_decay(level, l, diffusion=1.0, radius=10.0, t_end=20.0):
    """Measured decay rate of a Y_l0 pattern (the zonal Legendre P_l(cos θ)) of c on a fixed icosphere."""
    m = icosphere(level, radius)
    X, F = m.vertices, m.faces
    A = vertex_areas(X, F)
    z = X[:, 2] / radius
    p = {1: z, 2: 0.5 * (3 * z * z - 1), 3: 0.5 * (5 * z ** 3 - 3 * z)}[l]
    reg = Regulator(1.0 + 1e-2 * p, A, gamma0=1.0, gain=0.0, diffusion=diffusion, turnover=0.0)
    dt = 0.25 * reg.stability_limit(X, F, A)
    steps = int(np.ceil(t_end / dt))
    amp0 = float(((reg.c - 1.0) * A) @ p)
    for i in range(steps):
        reg.advance(X, F, None, dt, A, i * dt)
    amp = float(((reg.c - 1.0) * A) @ p)
    return -np.log(amp / amp0) / (steps * dt), float(m.edge_lengths().mean())


def numerical_diffusivity(level, scheme, diffusion=1.0, radius=10.0, omega=0.02, t_end=50.0):
    """Extra diffusivity [l²/τ] the advective flux adds: a Y_1 pattern in rigid rotation u = ω ẑ × x
    (|u| ≤ ωR) on a fixed sphere decays at 2(D + D_num)/R²; returns D_num (central or upwind flux)."""
    m = icosphere(level, radius)
    X, F = m.vertices, m.faces
    A = vertex_areas(X, F)
    u = np.cross(np.array([0.0, 0.0, omega]), X)
    c = 1.0 + 1e-2 * X[:, 0] / radius
    n = c * A
    reg = Regulator(c, A, gamma0=1.0, gain=0.0, diffusion=diffusion, turnover=0.0)
    dt = min(0.25 * reg.stability_limit(X, F, A), 0.1 / omega / 10)
    steps = int(np.ceil(t_end / dt))
    P0 = np.linalg.norm(polarity_vector(X, c, A, np.zeros(3)))
    dn = np.zeros_like(n)
    zero = np.zeros((1, 3))
    for _ in range(steps):
        dn[:] = 0.0
        if scheme == "central":
            exchange(X, F, c, diffusion, u, True, dt, dn)
        else:
            exchange(X, F, c, diffusion, zero, False, dt, dn)
            upwind_exchange(X, F, c, u, dt, dn)
        n = n + dn
        c = n / A
    P = np.linalg.norm(polarity_vector(X, c, A, np.zeros(3)))
    rate = -np.log(P / P0) / (steps * dt)
    d0, _ = diffusion_decay(level, 1, diffusion, radius, t_end=10.0)   # the discrete diffusion alone
    return (rate - d0) * radius ** 2 / 2.0, float(m.edge_lengths().mean())


def diffusion_rows(res, levels, tolerance_at):
    for l in (1, 2, 3):
        h, errs = [], []
        for L in levels:
            got, hl = diffusion_decay(L, l)
            exp = analytic.regulator_diffusion_rate(l, 1.0, 10.0)
            res.add(L, 10 * 4 ** L + 2, f"diffusion decay l={l}", got, exp, tolerance=tolerance_at.get(L))
            h.append(hl)
            errs.append(got / exp - 1.0)
        orders = analytic.observed_order(h, errs)
        rows = [r for r in res.rows if r["quantity"] == f"diffusion decay l={l}"]
        for r, p in zip(rows[1:], orders):
            r["order"] = float(p)


def numerical_diffusivity_rows(res, level):
    """Central flux: |D_num| ≤ 1 % of D (absolute row); upwind: reported against |u|h/2 (no tolerance)."""
    for scheme in ("central", "upwind"):
        d_num, h = numerical_diffusivity(level, scheme)
        expected = 0.0 if scheme == "central" else 0.02 * 10.0 * h / 2.0      # |u|_max h/2
        label = "central vs 0" if scheme == "central" else "upwind vs |u|max h/2"
        res.add(level, 10 * 4 ** level + 2, f"numerical diffusivity {label} [l^2/tau]", d_num, expected,
                tolerance=0.01 if scheme == "central" else None, error_kind="absolute")
        res.series.setdefault("numerical_diffusivity", {})[scheme] = d_num


def case_polarization_linear(levels=None, overrides=()):
    """The fast part (level 3, about 15 s): growth rates, thresholds, diffusion, numerical diffusivity."""
    res = CaseResult("polarization-linear")
    growth_rate_rows(res, levels or [3], ("ale", "lagrangian+remesh"), {3: 0.06}, overrides=overrides)
    threshold_rows(res, 3, 0.06)
    diffusion_rows(res, [3, 4], {4: 0.01})
    numerical_diffusivity_rows(res, 3)
    return res
