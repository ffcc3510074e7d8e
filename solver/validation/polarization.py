"""Validation of the membrane-bound regulator (docs/theory/regulator.md): linear growth of the polarity
mode, its threshold, pure diffusion, conservation, and spontaneous migration with its bifurcation diagram.

Cases (registered in :mod:`solver.validation.registry`):

* ``polarization-linear`` (fast, level 3): l = 1 growth rate below/above threshold (ALE, and Lagrangian
  with remeshing) vs σ₁ = 6Γ_a/(ξR² + 6ζ_s) − 2D/R² − k; the threshold Γ_a* for two (D, k, ζ_s) sets;
  Y_lm diffusion on a fixed sphere vs D l(l+1)/R²; numerical diffusivity of the ALE flux.
* ``polarization`` (slow): the same growth rates at levels 3 and 4 with the observed order (2 % at
  level 4), the coupled c–shape l = 2 pair (decay rate and frequency), thresholds at level 4, conservation of ∫c dA over a long remeshing run (k = s = 0),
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


def measure_l2_rates(scene, t_end=200.0, amplitude=1e-3, spacing=0.5):
    """Complex growth rate [1/τ] of the l = 2 mode from c = 1 + amplitude·P₂(cos θ): c and the shape
    exchange energy, so the amplitude is a damped oscillation; a two-term Prony fit
    (a_{n+1} = p a_n + q a_{n−1}) of samples every ``spacing`` τ over the last two thirds gives the pair
    of rates, returned as the root with the larger imaginary part."""
    x = build_mesh(scene).vertices
    z = x[:, 2] / np.linalg.norm(x, axis=1)
    sim = Simulation(scene, regulator=1.0 + amplitude * 0.5 * (3.0 * z * z - 1.0))
    every = max(1, int(round(spacing / sim.dt)))
    ts, amps = [], []

    def observe(s):
        r = np.asarray(s.vertices) - s.centroid
        zz = r[:, 2] / np.linalg.norm(r, axis=1)
        c, A = s._regulator.c, s._A
        ts.append(s.time)
        amps.append(float(((c - (c * A).sum() / A.sum()) * A) @ (0.5 * (3.0 * zz * zz - 1.0))))
    sim.run(t_end=t_end, observer=observe, every=every)
    a = np.array(amps)[len(amps) // 3:]
    p, q = np.linalg.lstsq(np.stack([a[1:-1], a[:-2]], axis=1), a[2:], rcond=None)[0]
    roots = np.log(np.roots([1.0, -p, -q]).astype(complex)) / (ts[1] - ts[0])
    return complex(roots[np.argmax(roots.imag)]), sim


def l2_rows(res, levels, tolerance_at, gain=0.8):
    """The coupled c–shape l = 2 pair vs the eigenvalues of :func:`analytic.regulator_mode_matrix`
    (measured at level 3 / 4: decay rate 8 % / 4 % off, frequency 1.0 % / 0.3 %)."""
    for L in levels:
        s = base_scene(L, regulator_gain=gain)
        got, sim = measure_l2_rates(s)
        J = analytic.regulator_mode_matrix(2, gain, s.regulator_diffusion, s.regulator_turnover, s.xi, s.radius,
                                           s.gamma0, s.kappa, s.eta_s, s.zeta_s)
        ev = np.linalg.eigvals(J)
        exp = complex(ev[np.argmax(ev.imag)])
        res.add(L, sim.mesh.n_vertices, f"sigma2 real part (c-shape pair), gain={gain:g}", got.real, exp.real,
                tolerance=tolerance_at.get(L))
        res.add(L, sim.mesh.n_vertices, f"sigma2 frequency (c-shape pair), gain={gain:g}", got.imag, exp.imag,
                tolerance=tolerance_at.get(L))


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
        reg.advance(X, F, None, None, dt, A, i * dt)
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
    zero, w = np.zeros((1, 3)), np.zeros_like(u)
    for _ in range(steps):
        dn[:] = 0.0
        if scheme == "central":
            exchange(X, F, c, diffusion, u, w, True, dt, dn)
        else:
            exchange(X, F, c, diffusion, zero, zero, False, dt, dn)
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


# -- nonlinear: conservation, spontaneous migration, bifurcation ------------------------------------------

def conservation_run(level=3, t_end=300.0):
    """Largest relative drift of ∫c dA over a long Lagrangian run with remeshing (k = s = 0, above
    threshold so the cell polarizes and migrates), sampled every 50 steps; also the number of passes."""
    s = base_scene(level, regulator_turnover=0.0, mesh_motion="lagrangian", remesh=True, regulator_noise=0.05)
    s = s.replace(regulator_gain=1.6 * _threshold(s))
    sim = Simulation(s)
    m0 = sim.regulator_amount
    drift = [0.0]

    def observe(x):
        drift.append(abs(x.regulator_amount / m0 - 1.0))
    sim.run(t_end=t_end, observer=observe, every=50)
    return max(drift), len(sim.remesh_history), sim


def steady_migration(scene, t_end, window=50.0, sim=None):
    """Run ``scene`` (or continue ``sim`` with its gain changed) to ``t_end`` and return the centroid speed
    over the last two windows (speed, previous window's speed), the direction of motion over the last
    window, the rear direction +P̂ (where c gathers) and the simulation."""
    if sim is None:
        sim = Simulation(scene)
    else:
        sim._regulator.gain = scene.regulator_gain
        t_end = sim.time + t_end
    marks = []
    for t in (t_end - 2 * window, t_end - window, t_end):
        if t > sim.time:
            sim.run(t_end=t)
        marks.append((sim.time, sim.centroid))
    (t0, c0), (t1, c1), (t2, c2) = marks
    v_prev = np.linalg.norm(c1 - c0) / (t1 - t0)
    d = c2 - c1
    speed = np.linalg.norm(d) / (t2 - t1)
    P = polarity_vector(np.asarray(sim.vertices), sim._regulator.c, sim._A, sim.centroid)
    return speed, v_prev, d / max(np.linalg.norm(d), 1e-300), P / np.linalg.norm(P), sim


def initial_polarity(scene):
    """+P̂ of the seeded initial noise (the direction the rear will take)."""
    sim = Simulation(scene)
    P = polarity_vector(np.asarray(sim.vertices), sim._regulator.c, sim._A, sim.centroid)
    return P / np.linalg.norm(P)


def migration_rows(res, level=3, seeds=range(8), t_end=400.0):
    """Above threshold (Γ_a = 1.6 Γ_a*) from noise: a steady speed, a direction set by the seed (the
    initial l = 1 part of the noise, opposite to the rear), isotropic over seeds; below (Γ_a*/2) no motion."""
    s = base_scene(level)
    g_star = _threshold(s)
    dirs, speeds = [], []
    for seed in seeds:
        sc = s.replace(regulator_gain=1.6 * g_star, regulator_seed=seed)
        v, v_prev, d, rear, _ = steady_migration(sc, t_end)
        p0 = initial_polarity(sc)
        dirs.append(d)
        speeds.append(v)
        res.add(level, 10 * 4 ** level + 2, f"seed {seed}: speed change over the last 50 tau", v, v_prev,
                tolerance=0.01)
        res.add(level, 10 * 4 ** level + 2, f"seed {seed}: cos(motion, -initial polarity)", float(-d @ p0), 1.0,
                tolerance=0.02)
        res.add(level, 10 * 4 ** level + 2, f"seed {seed}: cos(motion, -rear)", float(-d @ rear), 1.0,
                tolerance=1e-3)
    speeds, dirs = np.array(speeds), np.array(dirs)
    res.add(level, 10 * 4 ** level + 2, "steady speed spread over seeds", speeds.max(), speeds.min(), tolerance=0.01)
    n = len(dirs)
    # Rayleigh test of isotropy: 3n|mean|² is χ²(3) for uniform directions; its 99 % quantile is 11.34
    stat = 3.0 * n * float(np.sum(dirs.mean(axis=0) ** 2))
    res.add(level, 10 * 4 ** level + 2, "Rayleigh statistic 3n|mean dir|^2 (chi2_3, below 11.34)", stat, 11.34,
            tolerance=None)
    res.rows[-1]["passed"] = stat < 11.34
    res.rows[-1]["tolerance"] = 0.0
    sc = s.replace(regulator_gain=0.5 * g_star, regulator_noise=0.05)
    v, _, _, _, _ = steady_migration(sc, t_end)
    res.add(level, 10 * 4 ** level + 2, "speed below threshold [l/tau]", v, 0.0, tolerance=1e-5,
            error_kind="absolute")
    res.series["migration"] = dict(directions=dirs.tolist(), speeds=speeds.tolist(), seeds=list(seeds))


def converged_speed(sim, window=50.0, rtol=5e-4, t_max=3000.0):
    """Continue ``sim`` in windows of ``window`` τ until the centroid speed changes by less than ``rtol``
    (relative) between two windows, or ``t_max`` τ have passed; returns (speed, time run)."""
    t0 = sim.time
    prev = None
    while True:
        c, t = sim.centroid, sim.time
        sim.run(t_end=t + window)
        v = float(np.linalg.norm(sim.centroid - c) / (sim.time - t))
        if prev is not None and abs(v - prev) <= rtol * max(v, 1e-12) or sim.time - t0 >= t_max:
            return v, sim.time - t0
        prev = v


def bifurcation(level=3, factors=(1.04, 1.1, 1.2, 1.35, 1.5, 1.75, 1.9), below=(0.85,)):
    """Steady speed against Γ_a (factors × Γ_a*): "up" from 5 % noise at each gain, "down" by continuation
    from the converged state of the next larger gain; then, below threshold, the decay rate of the speed
    of the continued polarized state (a hysteresis loop would keep it at a finite speed instead).  Only
    just below onset: further below, the speed reaches the mesh's residual-flow floor (~1e-6 l/τ) before
    the rate can be measured."""
    s = base_scene(level, regulator_noise=0.05)
    g_star = _threshold(s)
    up = [converged_speed(Simulation(s.replace(regulator_gain=f * g_star)))[0] for f in factors]
    sim, down = None, []
    for f in sorted(factors, reverse=True):
        if sim is None:
            sim = Simulation(s.replace(regulator_gain=f * g_star))
        sim._regulator.gain = f * g_star
        down.append(converged_speed(sim)[0])
    down = down[::-1]
    decay = []
    for f in below:
        sim._regulator.gain = f * g_star
        sim.run(t_end=sim.time + 150.0)             # leave the nonlinear transient (amplitude → linear regime)
        ts, vs = [], []
        for _ in range(4):
            c, t = sim.centroid, sim.time
            sim.run(t_end=t + 50.0)
            ts.append(0.5 * (t + sim.time))
            vs.append(float(np.linalg.norm(sim.centroid - c) / (sim.time - t)))
        rate = float(np.polyfit(ts, np.log(vs), 1)[0])
        decay.append(dict(factor=f, rate=rate, speed=vs[-1],
                          sigma1=_sigma1(s.replace(regulator_gain=f * g_star))))
    return dict(gain_star=g_star, factors=list(factors), up=up, down=down, below=decay)


def bifurcation_rows(res, level=3):
    """Onset law: a supercritical (pitchfork) onset has V² linear in Γ_a, vanishing at Γ_a*; the fit's
    root over the three gains nearest onset is compared with the linear threshold.  The up and down
    branches must agree, and below Γ_a* the continued polarized state must die at the linear rate σ₁."""
    b = bifurcation(level)
    g = np.array(b["factors"]) * b["gain_star"]
    v = np.array(b["down"])
    slope, intercept = np.polyfit(g[:3], v[:3] ** 2, 1)
    res.add(level, 10 * 4 ** level + 2, "root of the V^2 = a(Γ_a − Γ_a*) fit vs linear Γ_a*", -intercept / slope,
            b["gain_star"], tolerance=0.03)
    for f, u, d in zip(b["factors"], b["up"], b["down"]):
        res.add(level, 10 * 4 ** level + 2, f"speed from noise vs by continuation at {f:g} Γ_a*", u, d,
                tolerance=0.01)
    for d in b["below"]:
        res.add(level, 10 * 4 ** level + 2, f"decay rate of the continued state at {d['factor']:g} Γ_a* vs σ₁",
                d["rate"], d["sigma1"], tolerance=0.1)
    res.series["bifurcation"] = b


def case_polarization(levels=None, overrides=()):
    """The full case (slow, a few minutes): levels 3 and 4, thresholds, conservation, migration, bifurcation."""
    levels = levels or [3, 4]
    res = CaseResult("polarization")
    growth_rate_rows(res, levels, ("ale", "lagrangian+remesh"), {4: 0.02, 3: 0.06}, overrides=overrides)
    l2_rows(res, levels, {})        # reported, no tolerance: the two-term Prony fit moves by ~4 % with the sampling
    for L in levels:
        threshold_rows(res, L, 0.02 if L >= 4 else 0.03)
    diffusion_rows(res, [3, 4, 5], {4: 0.01, 5: 0.002})
    numerical_diffusivity_rows(res, 3)
    drift, passes, _ = conservation_run()
    res.add(3, 642, f"relative drift of the total amount over {passes} remesh passes", drift, 0.0,
            tolerance=1e-12, error_kind="absolute")
    migration_rows(res)
    bifurcation_rows(res)
    return res
