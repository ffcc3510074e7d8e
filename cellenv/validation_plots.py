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
    from solver.analytic import poiseuille_profile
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


def write_plots(results, out_dir) -> list[str]:
    """One PNG per case into ``out_dir``; returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for res in results:
        path = out / f"{res.case}.png"
        if res.case == "sphere" or res.case.startswith("migration"):
            if len(res.series.get("h", [])) < 2:
                continue
            _convergence(res, path, "centroid speed")
        elif res.case == "poiseuille":
            _poiseuille(res, path)
        elif res.case.startswith("shear"):
            _shear(res, path)
        else:
            continue
        paths.append(str(path))
    return paths
