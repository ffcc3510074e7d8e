"""PNG plots for ``cellenv validate --plots DIR`` (matplotlib, Agg backend, no display)."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _convergence(res, path, ylabel):
    plt = _plt()
    h = np.asarray(res.series["h"])
    fig, ax = plt.subplots(figsize=(5, 4))
    errs = res.series["errors"]
    if isinstance(errs, dict):
        for q, e in errs.items():
            ax.loglog(h, np.abs(e), "o-", label=q)
    else:
        ax.loglog(h, np.abs(errs), "o-", label=ylabel)
    ref = np.abs(np.asarray(errs[next(iter(errs))] if isinstance(errs, dict) else errs))[0] * (h / h[0]) ** 2
    ax.loglog(h, ref, "k--", lw=0.8, label="slope 2")
    ax.set_xlabel("mean edge length h")
    ax.set_ylabel("|relative error|")
    ax.set_title(res.case)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _poiseuille(res, path):
    from solver.validation.analytic import poiseuille_profile
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 4))
    ly = res.series["ly"]
    vmax = res.series["vmax_expected"]
    for y, vx, n, jit in res.series["profiles"]:
        ax.plot(np.mod(y, ly), vx, ".", ms=3, label=f"N = {n}" + (f", jitter {jit:g}" if jit else ""))
    yy = np.linspace(0, ly, 400)
    f = vmax * 32.0 / ly ** 2            # f/η_s from v_max
    ax.plot(yy, poiseuille_profile(yy, f, ly, 1.0), "k-", lw=1, label="closed form")
    ax.set_xlabel("y")
    ax.set_ylabel("v_x")
    ax.set_title("A1 planar Poiseuille (ξ = 0)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _shear(res, path):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 4))
    rows = [r for r in res.rows if r["quantity"] == "angular_velocity_y"]
    for (t, om), row in zip(res.series["runs"], rows):
        ax.plot(t, om, "o-", ms=3, label=f"N = {row['n_vertices']}")
    ax.axhline(res.series["omega_expected"], color="k", ls="--", lw=1, label="q/2")
    ax.set_xlabel("time [τ]")
    ax.set_ylabel("Ω_y")
    ax.set_title(res.case)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _remesh_gaps(res, path):
    """The paper's Fig. 9 layout: one panel per quantity (V, A_t, M_t, U), mean per-pass relative
    gap vs l_d with the spread (standard deviation) as error bars, one colour per λ, correction
    on (solid) and off (dashed)."""
    plt = _plt()
    from solver.validation.cases import GAP_LABELS, GAP_QUANTITIES
    st = res.series["stats"]
    l_ds, lams, corrs = res.series["l_ds"], res.series["lams"], res.series["corrs"]
    fig, axes = plt.subplots(2, 2, figsize=(9, 7), sharex=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, (q, ax) in enumerate(zip(GAP_QUANTITIES, axes.ravel())):
        for ci, lam in enumerate(lams):
            for corr in corrs:
                m = np.array([st[(l, lam, corr)]["mean"][k] for l in l_ds])
                sd = np.array([st[(l, lam, corr)]["std"][k] for l in l_ds])
                lo = np.minimum(sd, 0.999 * m)            # keep the lower bar positive on a log axis
                shift = 1.0 + 0.04 * (ci - 1) + (0.015 if corr else -0.015)
                ax.errorbar(np.asarray(l_ds) * shift, m, yerr=[lo, sd], fmt="o-" if corr else "s--",
                            color=colors[ci % len(colors)], ms=4, lw=1, capsize=2,
                            label=f"λ = {lam:g}, correction {'on' if corr else 'off'}")
        ax.axhline(1e-5, color="k", lw=0.8, ls=":")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(f"Δ{GAP_LABELS[q]} / {GAP_LABELS[q]} per pass")
        ax.minorticks_off()
        ax.set_xticks(l_ds)
        ax.set_xticklabels([f"{l:g}" for l in l_ds])
    for ax in axes[1]:
        ax.set_xlabel("l_d [l]  (R = 10 l)")
    axes[0, 0].legend(fontsize=6, loc="best")
    fig.suptitle(f"A2 remeshing gaps: cell in shear (q = {res.series['shear_rate']:g}/τ), "
                 f"{res.series['passes']} passes per run; dotted: 1e-5", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _migration_long(res, path):
    plt = _plt()
    s = res.series
    t = s["time"]
    fig, axes = plt.subplots(2, 2, figsize=(9, 6.5), sharex=True)
    ax = axes[0, 0]
    ax.plot(t, s["disp"], lw=1, label="volume centroid along p̂")
    ax.plot(t, s["expected"] * t, "k--", lw=0.8, label="2Γ₁R/(ξR²) t")
    ax.axhline(4 * s["radius"], color="gray", lw=0.6, ls=":")
    ax.set_ylabel("distance [l]")
    ax.legend(fontsize=7)
    ax = axes[0, 1]
    ax.plot(t, s["min_angle"], lw=1)
    ax.axhline(20.0, color="r", lw=0.8, ls=":")
    ax.set_ylabel("min angle [deg]")
    ax = axes[1, 0]
    ax.plot(t, s["edge_min"], lw=1, label="min")
    ax.plot(t, s["edge_max"], lw=1, label="max")
    for y in (0.5, 2.0):
        ax.axhline(y, color="r", lw=0.8, ls=":")
    ax.set_ylabel("edge length / l_d")
    ax.set_xlabel("time [τ]")
    ax.legend(fontsize=7)
    ax = axes[1, 1]
    ax.plot(t, s["n"], lw=1)
    ax.set_ylabel("vertices")
    ax.set_xlabel("time [τ]")
    fig.suptitle("migrating cell, Lagrangian vertices with dynamic remeshing", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _polarization(res, path):
    """Regulator case: measured vs closed-form σ₁ against Γ_a (per level and motion), and (full case)
    the bifurcation diagram, steady speed against Γ_a on the up and down branches."""
    plt = _plt()
    s = res.series
    bif = s.get("bifurcation")
    fig, axes = plt.subplots(1, 2 if bif else 1, figsize=(10 if bif else 5.2, 4), squeeze=False)
    ax = axes[0, 0]
    growth = s.get("growth", [])
    for key in sorted({(g["level"], g["motion"]) for g in growth}):
        pts = [g for g in growth if (g["level"], g["motion"]) == key]
        ax.plot([g["gain"] for g in pts], [g["measured"] for g in pts], "o", ms=5 if key[0] == 3 else 8,
                mfc="none" if key[0] == 4 else None, label=f"level {key[0]}, {key[1]}")
    from solver.validation import analytic
    from solver.validation.polarization import PARAMETER_SETS, base_scene
    for th in s.get("threshold", []):
        ax.plot(th["gains"], th["rates"], "x", color="k" if th["set"] == 0 else "gray", ms=6)
    if growth or s.get("threshold"):
        for i, style in ((0, "-"), (1, "--")):
            b = base_scene(3, **PARAMETER_SETS[i])
            g = np.linspace(0, 0.85, 50)
            ps = PARAMETER_SETS[i]
            ax.plot(g, [analytic.regulator_growth_rate_l1(x, b.regulator_diffusion, b.regulator_turnover, b.xi,
                                                          b.radius, b.zeta_s) for x in g], style, lw=1,
                    color="k" if i == 0 else "gray",
                    label=f"σ₁ closed form, D = {ps['regulator_diffusion']:g}, k = {ps['regulator_turnover']:g}, "
                          f"ζ_s = {ps['zeta_s']:g}")
    ax.axhline(0, color="gray", lw=0.6)
    ax.set_xlabel("Γ_a [Γ₀]")
    ax.set_ylabel("σ₁ [1/τ]")
    ax.set_title("l = 1 growth rate (ξ = 0.5, R = 10; ×: threshold runs)", fontsize=9)
    if growth or s.get("threshold"):
        ax.legend(fontsize=6)
    if bif:
        ax = axes[0, 1]
        g_star = bif["gain_star"]
        ax.plot(np.array(bif["factors"]) * g_star, bif["up"], "o-", label="from noise (up)")
        ax.plot(np.array(bif["factors"]) * g_star, bif["down"], "s--", mfc="none",
                label="continuation (down)")
        gg = np.linspace(g_star, max(bif["factors"]) * g_star, 100)
        g3 = np.array(bif["factors"][:3]) * g_star
        a, b0 = np.polyfit(g3, np.array(bif["down"][:3]) ** 2, 1)
        ax.plot(gg, np.sqrt(np.clip(a * gg + b0, 0, None)), "k:", lw=1, label="√(a(Γ_a − Γ_a*)) fit")
        ax.axvline(g_star, color="k", ls=":", lw=0.8, label="linear Γ_a*")
        ax.set_xlabel("Γ_a [Γ₀]")
        ax.set_ylabel("steady speed [l/τ]")
        ax.set_title("bifurcation diagram (level 3, ALE)", fontsize=9)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def channel_speed_plot(runs, free_speed, path) -> None:
    """Migration speed in a channel against the channel radius, one line per ξ_w/ξ (the runs of
    :func:`solver.validation.confinement.case_channel`: dicts with channel_radius, xi_w, xi, speed)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    groups = {}
    for r in runs:
        xi = r.get("xi", 0.5)
        key = ("∞ (ξ = 0, viscous)" if xi == 0 else f"{r['xi_w'] / xi:g}") + (" viscous" if r.get("visc") and xi else "")
        groups.setdefault(key, []).append((r["channel_radius"], r["speed"]))
    for key in sorted(groups):
        pts = sorted(groups[key])
        ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=f"ξ_w/ξ = {key}")
    ax.axhline(free_speed, color="k", ls="--", lw=1, label="free cell 2Γ₁R/(ξR² + 6ζ_s)")
    ax.set_xlabel("channel radius R_c [l] (cell radius R = 10)")
    ax.set_ylabel("migration speed [l/τ]")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    ax.set_title("A polarized cell in a channel (Γ₁ = 0.4, ξ = 0.5, level 3)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_plots(results, out_dir) -> list[str]:
    """One PNG per case into ``out_dir``; returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for res in results:
        path = out / f"{res.case}.png"
        if res.case == "remesh-gaps":
            _remesh_gaps(res, path)
        elif res.case == "migration-long":
            _migration_long(res, path)
        elif res.case == "sphere" or res.case.startswith("migration"):
            if len(res.series.get("h", [])) < 2:
                continue
            _convergence(res, path, "centroid speed")
        elif res.case == "poiseuille":
            _poiseuille(res, path)
        elif res.case.startswith("shear"):
            _shear(res, path)
        elif res.case.startswith("polarization"):
            _polarization(res, path)
        elif res.case == "confinement" and res.series.get("channel", {}).get("runs"):
            ch = res.series["channel"]
            channel_speed_plot(ch["runs"], ch["free_speed"], path)
        else:
            continue
        paths.append(str(path))
    return paths
