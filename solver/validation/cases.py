"""The closed-form validation cases (docs/theory/model.md §4): run the solver and compare.

Each case is a function ``case(levels, overrides) -> CaseResult`` returning table rows
(case, level, n_vertices, quantity, simulated, expected, rel_error, order, tolerance, passed)
and, for plotting, the raw series.  ``overrides`` are ``--set NAME=VALUE`` strings applied to
the case's preset scene; the closed form is always computed from the overridden scene.
The registry of named cases is :mod:`solver.validation.registry`.
"""
from __future__ import annotations

import numpy as np

from solver.validation import analytic
from solver.mesh.geometry import julicher_curvature
from solver.mesh.mesh import icosphere
from solver.scene import Scene, preset
from solver.simulation import Simulation
from solver.physics.terms import ForceModel
from solver.validation.result import CaseResult


def _add_orders(result: CaseResult, quantity: str, h, errors, lo=1.7, hi=2.4):
    """Attach the observed order between successive levels to the rows of ``quantity``."""
    if len(h) < 2:
        return
    orders = analytic.observed_order(h, errors)
    rows = [r for r in result.rows if r["quantity"] == quantity]
    for r, p in zip(rows[1:], orders):
        r["order"] = float(p)
    # the order criterion applies to the finest pair
    rows[-1]["order_range"] = (lo, hi)
    ok = lo <= orders[-1] <= hi
    rows[-1]["passed"] = rows[-1]["passed"] and bool(ok)
    if not ok:
        rows[-1]["note"] = f"observed order {orders[-1]:.2f} outside [{lo}, {hi}]"


# ----------------------------------------------------------------------------------------------

def case_sphere(levels=None, overrides=()):
    """Discrete sphere quantities vs closed forms, order ≈ 2 (no time stepping)."""
    levels = levels or [2, 3, 4, 5]
    scene = preset("migration").with_overrides(list(overrides))
    R, kappa = scene.radius, scene.kappa if scene.kappa > 0 else 1.0
    res = CaseResult("sphere")
    h, errs = [], {q: [] for q in ("area", "volume", "total_mean_curvature", "bending_energy")}
    for L in levels:
        m = icosphere(L, R)
        t = m.topology
        X = m.vertices
        A = np.empty(m.n_vertices)
        fm = ForceModel(t, kappa=kappa, pi0=0.0, v_ref=1.0, tension_on=False)
        from solver.mesh.geometry import face_pass
        nrm = np.empty((m.n_faces, 3))
        area, vol, *_ = face_pass(X, m.faces, A, nrm, nrm, False, np.empty(len(nrm)), np.empty_like(X))
        en = fm.evaluate(X, A, vol, None, np.empty_like(X))
        Mt = julicher_curvature(X, t.edges, t.edge_opposite).sum()
        h.append(m.edge_lengths().mean())
        final = L == levels[-1]          # the finest level carries the error bound
        for q, sim_v, exp_v in (("area", area, analytic.sphere_area(R)),
                                ("volume", vol, analytic.sphere_volume(R)),
                                ("total_mean_curvature", Mt, analytic.sphere_total_mean_curvature(R)),
                                ("bending_energy", en.bending, analytic.sphere_bending_energy(kappa))):
            res.add(L, m.n_vertices, q, sim_v, exp_v, tolerance=1e-3 if final and L >= 5 else None)
            errs[q].append(sim_v / exp_v - 1.0)
    for q, e in errs.items():
        _add_orders(res, q, h, e)
    res.series["h"] = h
    res.series["errors"] = errs
    return res


def _migration_speed(scene, t_end):
    sim = Simulation(scene)
    c0 = np.array(sim.diagnostics()["centroid"])
    sim.run(t_end=t_end)
    d = sim.diagnostics()
    disp = np.array(d["centroid"]) - c0
    return sim, disp / sim.time


def case_migration(levels=None, overrides=(), viscous=False, t_end=2.0):
    """Volume-centroid speed of a polarized sphere vs the closed form (order ≈ 2 over levels)."""
    levels = levels or [2, 3, 4]
    base = preset("migration")
    if viscous:
        base = base.replace(eta_s=1.0, zeta_s=1.0)
    base = base.with_overrides(list(overrides))
    if not any(o.strip().startswith("polarity") for o in overrides):
        # a direction off every mirror plane of the icosphere, so the direction check can fail
        base = base.replace(polarity=(0.48, 0.6, 0.64))
    name = "migration-viscous" if viscous else "migration"
    res = CaseResult(name)
    expected = analytic.migration_speed(base.gamma1, base.xi, base.radius, base.zeta_s)
    p = np.asarray(base.polarity) / np.linalg.norm(base.polarity)
    h, errs, speeds = [], [], []
    for L in levels:
        scene = base.replace(level=L)
        sim, vel = _migration_speed(scene, t_end)
        speed = float(vel @ p)
        angle = float(np.degrees(np.arctan2(np.linalg.norm(np.cross(vel, p)), speed)))
        h.append(sim.mesh.edge_lengths().mean())
        errs.append(speed / expected - 1.0)
        speeds.append(speed)
        tol = 0.01 if L >= 4 else None
        res.add(L, sim.mesh.n_vertices, "centroid_speed", speed, expected, tolerance=tol)
        res.add(L, sim.mesh.n_vertices, "direction_error_deg", angle, 0.0, tolerance=0.1,
                error_kind="absolute")
    _add_orders(res, "centroid_speed", h, errs)
    res.series.update(h=h, errors=errs, speeds=speeds, expected=expected)
    return res


def case_poiseuille(levels=None, overrides=(), steps=20, jitter=0.2, seed=1):
    """A1 planar Poiseuille flow: v_max and the RMS profile error (level = lattice refinement).

    Each level runs the regular A1 lattice (where the P1 operator is nodally exact) and a lattice
    whose vertices are jittered in-plane by ``jitter`` × spacing (mesh heterogeneity, as after
    remeshing; the errors then come from the discretisation).
    """
    from solver.mesh.mesh import periodic_patch
    levels = levels or [2]
    base = preset("poiseuille").with_overrides(list(overrides))
    res = CaseResult("poiseuille")
    lx, ly = base.box
    vmax_exp = analytic.poiseuille_vmax(base.body_force, ly, base.eta_s)
    for L in levels:
        nx = 3 * 2 ** L                       # level 2 -> 12 vertices per row (the A1-like lattice)
        scene = base.replace(patch_nx=nx)
        for jit in (0.0, jitter):
            mesh = periodic_patch(lx, ly, nx, 2 * nx, jitter=jit, rng=np.random.default_rng(seed))
            sim = Simulation(scene, mesh=mesh)
            sim.step(steps)
            x = np.asarray(sim.vertices)
            v = sim.velocities
            prof = analytic.poiseuille_profile(x[:, 1], base.body_force, ly, base.eta_s)
            vmax_sim = 0.5 * (v[:, 0].max() - v[:, 0].min())
            rms = float(np.sqrt(np.mean((v[:, 0] - prof) ** 2)))
            tag = "" if jit == 0 else f" (jitter {jit:g})"
            # tolerances hold from the A1 resolution (level 2: 12 x 24 vertices) up
            tol_v, tol_rms = (0.01, 0.02) if (L >= 2 or jit == 0) else (None, None)
            res.add(L, sim.mesh.n_vertices, "v_max" + tag, vmax_sim, vmax_exp, tolerance=tol_v)
            res.add(L, sim.mesh.n_vertices, "profile_rms/v_max" + tag, rms / vmax_exp, 0.0, tolerance=tol_rms,
                    error_kind="absolute")
            res.add(L, sim.mesh.n_vertices, "max|v_z|/v_max" + tag, np.abs(v[:, 2]).max() / vmax_exp, 0.0,
                    tolerance=1e-10, error_kind="absolute")
            res.series.setdefault("profiles", []).append((x[:, 1].copy(), v[:, 0].copy(), sim.mesh.n_vertices, jit))
    res.series["vmax_expected"] = vmax_exp
    res.series["ly"] = ly
    return res


def case_shear(levels=None, overrides=(), viscous=False, t_end=20.0, samples=20):
    """A2 cell in simple shear: Ω = (0, q/2, 0) and the exact force/torque identities."""
    levels = levels or [3, 4]
    base = preset("shear")
    if viscous:
        base = base.replace(eta_s=1.0, zeta_s=1.0)
    base = base.with_overrides(list(overrides))
    name = "shear-viscous" if viscous else "shear"
    res = CaseResult(name)
    omega_exp = analytic.shear_angular_velocity(base.shear_rate)[1]
    for L in levels:
        scene = base.replace(level=L)
        sim = Simulation(scene)
        times, omegas, f_res, t_res = [], [], [], []

        def observe(s):
            d = s.diagnostics()
            v = s.velocities
            x = np.asarray(s.vertices)
            A = s.vertex_areas
            scale_f = s.scene.xi * np.abs(A[:, None] * v).sum() if s.scene.xi else 1.0
            scale_t = s.scene.xi * np.abs(np.cross(x, A[:, None] * v)).sum() if s.scene.xi else 1.0
            times.append(s.time)
            omegas.append(d["angular_velocity"][1])
            f_res.append(np.abs(d["net_friction_force"]).max() / max(scale_f, 1e-300))
            t_res.append(np.abs(d["net_friction_torque"]).max() / max(scale_t, 1e-300))

        n_steps = int(np.ceil(t_end / sim.dt))
        sim.run(steps=n_steps, observer=observe, every=max(1, n_steps // samples))
        omega_mean = float(np.mean(omegas[1:]))
        res.add(L, sim.mesh.n_vertices, "angular_velocity_y", omega_mean, omega_exp, tolerance=0.005)
        res.add(L, sim.mesh.n_vertices, "net_force_identity", max(f_res), 0.0, tolerance=1e-10,
                error_kind="absolute")
        res.add(L, sim.mesh.n_vertices, "net_torque_identity", max(t_res), 0.0, tolerance=1e-10,
                error_kind="absolute")
        d = sim.diagnostics()
        res.add(L, sim.mesh.n_vertices, "min_angle_deg_end", d["min_angle_deg"], 0.0, tolerance=None,
                error_kind="absolute")
        res.series.setdefault("runs", []).append((np.array(times), np.array(omegas)))
    res.series["omega_expected"] = omega_exp
    return res


def p2_amplitude(x: np.ndarray, A: np.ndarray, centroid, axis=(0.0, 0.0, 1.0)) -> float:
    """Area-weighted least-squares P2(cos θ) coefficient of |x − c| about ``axis``."""
    d = x - np.asarray(centroid)
    r = np.linalg.norm(d, axis=1)
    cos = d @ np.asarray(axis) / r
    basis = np.stack([np.ones_like(cos), 0.5 * (3 * cos ** 2 - 1)], axis=1) * np.sqrt(A)[:, None]
    return float(np.linalg.lstsq(basis, r * np.sqrt(A), rcond=None)[0][1])


def measure_relaxation_rate(scene, epsilon=2e-3):
    """Fit the decay rate of a small P2 perturbation over t ∈ [0.4, 1.7]/σ₂ (docs/theory/numerics.md §4.1)."""
    m = icosphere(scene.level, scene.radius)
    x = m.vertices
    cos = x[:, 2] / np.linalg.norm(x, axis=1)
    x = x * (1 + epsilon * 0.5 * (3 * cos ** 2 - 1))[:, None]
    sim = Simulation(scene, mesh=(x, m.faces))
    sigma = analytic.shape_relaxation_rate(2, scene.gamma0, scene.kappa, scene.xi, scene.radius)
    ts, amps = [], []

    def observe(s):
        ts.append(s.time)
        amps.append(p2_amplitude(np.asarray(s.vertices), s.vertex_areas, s._geom["centroid"]))

    sim.run(t_end=1.7 / sigma, observer=observe, every=max(1, int(0.05 / sigma / sim.dt)))
    ts, amps = np.array(ts), np.array(amps)
    sel = ts >= 0.4 / sigma
    rate = -np.polyfit(ts[sel], np.log(np.abs(amps[sel])), 1)[0]
    return sim, float(rate), ts, amps


def case_relaxation(levels=None, overrides=()):
    """Decay rate of the l = 2 shape mode vs σ₂ = 4(Γ₀ + 6κ/R²)/(ξR²) (friction only)."""
    levels = levels or [2, 3]
    base = Scene(name="relaxation", gamma0=1.0, kappa=1.0, xi=0.5).with_overrides(list(overrides))
    res = CaseResult("relaxation")
    expected = analytic.shape_relaxation_rate(2, base.gamma0, base.kappa, base.xi, base.radius)
    for L in levels:
        sim, rate, ts, amps = measure_relaxation_rate(base.replace(level=L))
        res.add(L, sim.mesh.n_vertices, "l2_decay_rate", rate, expected, tolerance=0.01 if L >= 3 else None)
        res.series.setdefault("runs", []).append((ts, amps))
    res.series["expected"] = expected
    return res




# ----------------------------------------------------------------------------------------------
# Remeshing cases (slow)
# ----------------------------------------------------------------------------------------------

GAP_QUANTITIES = ("volume", "area", "total_mean_curvature", "energy")
GAP_LABELS = {"volume": "V", "area": "A_t", "total_mean_curvature": "M_t", "energy": "U"}
#: shear rate of the remesh-gaps case [1/τ].  The paper's q = 1/τ would stretch the cell by
#: u_max/R = qξR⁴/(8(Γ₀R² + 6κ)) ≈ 5.9 (docs/theory/model.md §4c.3), not "rotate keeping its
#: shape"; at q = 0.05/τ the steady deformation is u_max/R ≈ 0.29 (≈ 3 l), approached only over the
#: l = 2 relaxation time ≈ 12 τ, while the rotation (Ω = q/2) and the l = 2 strain move the Lagrangian vertices fast
#: enough for the displacement trigger (0.1 l_d) to fire every ≈ 0.4 l_d τ: the twelve passes per
#: run cost 2 τ at l_d = 0.5, where the explicit step is ≈ 2e-4 τ (the `shear` preset's
#: q = 0.0017 would need thirty times longer).
REMESH_GAPS_SHEAR = 0.05


def _add_bound(res, level, n, quantity, value, lo=None, hi=None):
    """A row that passes when ``lo <= value <= hi``; ``rel_error`` is the violation (0 inside)."""
    value = float(value)
    viol = 0.0
    bound = lo if lo is not None else hi
    if lo is not None and value < lo:
        viol = lo - value
    if hi is not None and value > hi:
        viol, bound = value - hi, hi
    op = ">=" if bound == lo else "<="
    res.rows.append(dict(case=res.case, level=level, n_vertices=int(n), quantity=quantity, simulated=value,
                         expected=float(bound), rel_error=viol, error_kind="bound", bound=op, order=None,
                         tolerance=0.0, passed=viol == 0.0,
                         note=None if viol == 0.0 else f"{quantity} = {value:.4g} outside "
                                                        f"[{lo if lo is not None else '-inf'}, {hi if hi is not None else 'inf'}]"))


def prepared_sphere(radius: float, l_d: float, kappa: float = 1.0):
    """An icosphere remeshed to edge length l_d without dynamics (deterministic)."""
    from solver.mesh.mesh import icosphere_by_edge_length
    from solver.remesh.remesher import remesh_to_target
    m = icosphere_by_edge_length(radius, l_d)
    X, F, _, _ = remesh_to_target(m.vertices, m.faces, l_d, kappa=kappa)
    return X, F


def _parse_values(overrides, name, default, cast=float):
    vals = [o.split("=", 1)[1] for o in overrides if o.split("=", 1)[0].strip() == name]
    if not vals:
        return default, [o for o in overrides]
    rest = [o for o in overrides if o.split("=", 1)[0].strip() != name]
    out = []
    for v in vals:
        out.extend(cast(x) for x in v.split(",") if x.strip())
    return tuple(out), rest


def run_gap_experiment(scene, mesh, passes: int = 12, max_steps: int = 200000):
    """Run ``scene`` from ``mesh`` until ``passes`` remesh passes; returns (sim, |gaps| (P, 4))."""
    sim = Simulation(scene, mesh=mesh)
    while len(sim.remesh_history) < passes and sim.step_count < max_steps:
        sim.step(50)
    sim.last_remesh                                  # completes the latest report
    gaps = np.array([[abs(r.gaps[q]) for q in GAP_QUANTITIES] for r in sim.remesh_history[:passes]])
    return sim, gaps


def case_remesh_gaps(levels=None, overrides=(), passes=12):
    """A2 remeshing gaps (the paper's Fig. 9): per-pass relative jumps of V, A_t, M_t and U.

    ``--set l_d=1`` / ``remesh_lambda=0.01`` / ``remesh_correction=true`` (comma-separated
    lists allowed) restrict the grid.  The closed form of every gap is 0.
    """
    overrides = list(overrides)
    l_ds, overrides = _parse_values(overrides, "l_d", (2.0, 1.0, 0.5))
    lams, overrides = _parse_values(overrides, "remesh_lambda", (0.1, 0.01, 0.001))
    corrs, overrides = _parse_values(overrides, "remesh_correction", (True, False),
                                     cast=lambda v: v.strip().lower() in ("1", "true", "yes", "on"))
    base = preset("shear").replace(name="remesh-gaps", shear_rate=REMESH_GAPS_SHEAR, remesh=True,
                                   mesh_motion="lagrangian").with_overrides(overrides)
    res = CaseResult("remesh-gaps")
    stats = {}
    for l_d in l_ds:
        mesh = prepared_sphere(base.radius, l_d, base.kappa)
        for lam in lams:
            for corr in corrs:
                sc = base.replace(l_d=float(l_d), remesh_lambda=float(lam), remesh_correction=bool(corr))
                sim, g = run_gap_experiment(sc, mesh, passes=passes)
                n_ops = float(np.mean([r.n_operations for r in sim.remesh_history[:passes]]))
                stats[(l_d, lam, corr)] = dict(mean=g.mean(axis=0), std=g.std(axis=0), max=g.max(axis=0),
                                               n_vertices=sim.mesh.n_vertices, passes=len(g), ops=n_ops,
                                               time=sim.time)
                target = l_d <= 1.0 and lam <= 0.01 and corr
                for k, q in enumerate(GAP_QUANTITIES):
                    res.add(l_d, sim.mesh.n_vertices,
                            f"mean |gap {GAP_LABELS[q]}| lambda={lam:g} corr={'on' if corr else 'off'}",
                            g[:, k].mean(), 0.0, tolerance=1e-5 if target else None, error_kind="absolute")
    if True in corrs and False in corrs:
        for l_d in l_ds:
            for lam in lams:
                on, off = stats[(l_d, lam, True)], stats[(l_d, lam, False)]
                for k, q in enumerate(GAP_QUANTITIES):
                    ratio = on["mean"][k] / off["mean"][k] if off["mean"][k] > 0 else 0.0
                    res.add(l_d, on["n_vertices"], f"gap ratio on/off {GAP_LABELS[q]} lambda={lam:g}",
                            ratio, 0.0, tolerance=0.5, error_kind="absolute")
    res.series.update(stats=stats, l_ds=list(l_ds), lams=list(lams), corrs=list(corrs), passes=passes,
                      shear_rate=base.shear_rate)
    return res


def case_migration_long(levels=None, overrides=(), diameters=2.0, sample_every=20):
    """A migrating cell with Lagrangian vertices and remeshing over ``diameters`` diameters."""
    import dataclasses
    from solver.mesh.checks import check_combinatorics, check_geometry
    base = preset("migration").replace(name="migration-long", mesh_motion="lagrangian", remesh=True, l_d=1.0,
                                       remesh_lambda=0.1, polarity=(0.48, 0.6, 0.64))
    base = base.with_overrides(list(overrides))
    l_d = float(base.l_d)
    expected = analytic.migration_speed(base.gamma1, base.xi, base.radius, base.zeta_s)
    t_end = 1.02 * diameters * 2.0 * base.radius / expected
    X, F = prepared_sphere(base.radius, l_d, base.kappa)
    sim = Simulation(base, mesh=(X, F))
    sim._remesher.params = dataclasses.replace(sim._remesher.params, check=True)   # half-edge invariants
    p = np.asarray(base.polarity) / np.linalg.norm(base.polarity)
    c0 = np.array(sim._geom["centroid"])
    rec = dict(time=[], n=[], min_angle=[], edge_min=[], edge_max=[], disp=[], dt=[])
    invariant_failures = []

    def observe(s):
        from solver.remesh.remesher import mesh_quality
        mq = mesh_quality(s._x, s.faces, s.topology)
        rec["time"].append(s.time)
        rec["n"].append(s.mesh.n_vertices)
        rec["min_angle"].append(mq["min_angle_deg"])
        rec["edge_min"].append(mq["edge_length_min"] / l_d)
        rec["edge_max"].append(mq["edge_length_max"] / l_d)
        rec["disp"].append(float((s._geom["centroid"] - c0) @ p))
        rec["dt"].append(s.dt)
        if len(s.remesh_history) and len(s.remesh_history) % 50 == 0 and not invariant_failures:
            try:
                check_combinatorics(s.faces, s.mesh.n_vertices)
                check_geometry(np.asarray(s.vertices), s.faces)
            except Exception as e:                      # pragma: no cover - reported as a row
                invariant_failures.append(f"t = {s.time:.1f}: {e}")

    try:
        sim.run(t_end=t_end, observer=observe, every=sample_every)
    except Exception as e:                              # a mesh or solver failure fails the case
        invariant_failures.append(f"{type(e).__name__}: {e}")
    try:
        check_combinatorics(sim.faces, sim.mesh.n_vertices)
        check_geometry(np.asarray(sim.vertices), sim.faces)
    except Exception as e:
        invariant_failures.append(f"end: {e}")
    sim.last_remesh
    hist = sim.remesh_history
    post_min_angle = min((r.quality["min_angle_deg"] for r in hist), default=90.0)
    post_edge_min = min((r.quality["edge_length_min"] for r in hist), default=l_d) / l_d
    post_edge_max = max((r.quality["edge_length_max"] for r in hist), default=l_d) / l_d
    dist = rec["disp"][-1]
    speed = dist / sim.time
    dv = np.array([r.gaps["volume"] for r in hist if r.gaps])
    N = sim.mesh.n_vertices
    res = CaseResult("migration-long")
    _add_bound(res, l_d, N, "distance / (2 diameters)", dist / (diameters * 2.0 * base.radius), lo=1.0)
    res.add(l_d, N, "mean_speed", speed, expected, tolerance=0.02)
    _add_bound(res, l_d, N, "min angle over run [deg]", min(min(rec["min_angle"]), post_min_angle), lo=20.0)
    _add_bound(res, l_d, N, "min edge / l_d over run", min(min(rec["edge_min"]), post_edge_min), lo=0.5)
    _add_bound(res, l_d, N, "max edge / l_d over run", max(max(rec["edge_max"]), post_edge_max), hi=2.0)
    _add_bound(res, l_d, N, "invariant violations", len(invariant_failures), hi=0.0)
    if invariant_failures:
        res.rows[-1]["note"] = "; ".join(invariant_failures[:3])
    _add_bound(res, l_d, N, "|volume drift from remeshing| (sum of pass gaps)", abs(dv.sum()) if dv.size else 0.0,
               hi=1e-4)
    res.add(l_d, N, "remesh passes", len(hist), 0.0, tolerance=None, error_kind="absolute")
    res.add(l_d, N, "vertex count min/max ratio", min(rec["n"]) / max(rec["n"]), 1.0, tolerance=None)
    res.series.update({k: np.asarray(v) for k, v in rec.items()})
    res.series.update(expected=expected, l_d=l_d, volume_gaps=dv, radius=base.radius,
                      pass_time=np.array([r.seconds for r in hist]))
    return res
