"""The paper's appendix checks (Okuda, Sato & Hiraiwa 2022, A1 and A2), with plots.

    python examples/validate_paper_appendix.py --quick          # < 1 min: A1 at one lattice, A2 at l_d = 2, 1
    python examples/validate_paper_appendix.py                  # full: A1 at 3 lattices, A2 at l_d = 2, 1, 0.5
    python examples/validate_paper_appendix.py --out DIR --l-d 1 0.5 --lambdas 0.01 --passes 20

A1  planar Poiseuille flow: a flat doubly periodic membrane (ξ = 0, η_s = ζ_s = 1) driven by a
    counter-flowing slab force f; the velocity profile v_x(y) against the closed form
    f/(2η_s)·y(L_y/2 − y) (v_max = f L_y²/(32η_s)), on the regular lattice (where the P1 operator
    is nodally exact) and on a lattice jittered in-plane by 0.2 × the spacing.  Tolerances are
    those of ``cellenv validate poiseuille`` (``solver.validation.cases.case_poiseuille``, which this runs).
A2  a cell rotating in simple shear (q = 0.05/τ, Lagrangian vertices) with dynamic remeshing: the
    relative jumps ΔV, ΔA_t, ΔM_t, ΔU of every remesh pass, against the target edge length l_d, for
    several relaxation fractions λ, gap correction on and off (the paper's Fig. 9; the machinery
    of ``cellenv validate remesh-gaps``: ``prepared_sphere`` and ``run_gap_experiment``).  Targets,
    as there: every mean gap ≤ 1e-5 at l_d ≤ 1, λ ≤ 0.01 with the correction; the correction at
    least halves every mean gap.

Writes ``DIR/a1_poiseuille.png``, ``DIR/a2_remesh_gaps.png`` and ``DIR/appendix.json`` (every
number: rows with tolerances, per-pass gaps), prints a table, exits 1 if a check fails.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import warnings
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

import solver  # noqa: E402
from solver.validation import analytic  # noqa: E402
from solver.validation.cases import (GAP_LABELS, GAP_QUANTITIES, REMESH_GAPS_SHEAR, CaseResult,  # noqa: E402
                               case_poiseuille, prepared_sphere, run_gap_experiment)

#: A2 targets (as in ``solver.validation.cases.case_remesh_gaps``)
GAP_TARGET = 1e-5            # every mean |gap| at l_d <= 1, λ <= 0.01, correction on
RATIO_TARGET = 0.5           # mean |gap| with correction / without, every quantity
QUICK = {"levels": [2], "l_d": [2.0, 1.0], "lambdas": [0.1, 0.01, 0.001], "passes": 12}
FULL = {"levels": [2, 3, 4], "l_d": [2.0, 1.0, 0.5], "lambdas": [0.1, 0.01, 0.001], "passes": 12}


# ------------------------------------------------------------------------------------------------
# A1
# ------------------------------------------------------------------------------------------------

def run_a1(levels, jitter: float = 0.2) -> CaseResult:
    """``case_poiseuille`` at ``levels`` (lattice 3·2^L × 6·2^L vertices), regular and jittered."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return case_poiseuille(levels, jitter=jitter)


def plot_a1(res: CaseResult, path: Path) -> None:
    """v_x(y) and (v_x − closed form)/v_max against y, regular (left) and jittered (right) lattices."""
    plt = _plt()
    ly, vmax = res.series["ly"], res.series["vmax_expected"]
    f_over_eta = 32.0 * vmax / ly ** 2
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.5), sharex=True, sharey="row")
    yy = np.linspace(0.0, ly, 400)
    jitters = sorted({p[3] for p in res.series["profiles"]})
    for col, jit in enumerate(jitters):
        top, bot = axes[0, col], axes[1, col]
        top.plot(yy, analytic.poiseuille_profile(yy, f_over_eta, ly, 1.0), "k-", lw=1, label="closed form")
        for k, (y, vx, n, j) in enumerate(p for p in res.series["profiles"] if p[3] == jit):
            y = np.mod(y, ly)
            top.plot(y, vx, ".", ms=2.5, color=f"C{k}", label=f"N = {n}")
            bot.plot(y, (vx - analytic.poiseuille_profile(y, f_over_eta, ly, 1.0)) / vmax, ".", ms=2.5,
                     color=f"C{k}", label=f"N = {n}")
        top.set_title("regular lattice" if jit == 0 else f"lattice jittered by {jit:g} × spacing", fontsize=9)
        top.legend(fontsize=7)
        bot.set_xlabel("y [l]")
        bot.axhline(0.0, color="k", lw=0.6)
    axes[0, 0].set_ylabel("v_x [l/τ]")
    axes[1, 0].set_ylabel("(v_x − closed form) / v_max")
    fig.suptitle(f"A1 planar Poiseuille flow (ξ = 0): v_max = f L_y²/(32 η_s) = {vmax:.6g}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------------------------------------
# A2
# ------------------------------------------------------------------------------------------------

def a2_scene():
    """The remesh-gaps scene: the ``shear`` preset at q = 0.05/τ, Lagrangian vertices, remeshing on."""
    return solver.preset("shear").replace(name="remesh-gaps", shear_rate=REMESH_GAPS_SHEAR, remesh=True,
                                          mesh_motion="lagrangian")


def run_a2(l_ds, lambdas, passes: int) -> tuple[CaseResult, list[dict]]:
    """Every (l_d, λ, correction) run: rows (targets) and per-run records with the per-pass gaps."""
    base = a2_scene()
    res = CaseResult("A2 remesh gaps")
    runs = []
    for l_d in l_ds:
        mesh = prepared_sphere(base.radius, l_d, base.kappa)
        for lam in lambdas:
            for corr in (True, False):
                scene = base.replace(l_d=float(l_d), remesh_lambda=float(lam), remesh_correction=corr)
                t0 = time.perf_counter()
                sim, g = run_gap_experiment(scene, mesh, passes=passes)
                runs.append({"l_d": float(l_d), "lambda": float(lam), "correction": corr,
                             "n_vertices": int(sim.mesh.n_vertices), "passes": int(len(g)),
                             "sim_time": float(sim.time), "steps": int(sim.step_count),
                             "ops_per_pass": float(np.mean([r.n_operations for r in sim.remesh_history[:passes]])),
                             "gaps": g.tolist(), "mean": g.mean(axis=0).tolist(), "std": g.std(axis=0).tolist(),
                             "max": g.max(axis=0).tolist(), "seconds": time.perf_counter() - t0})
                if len(g) < passes:
                    res.add(l_d, sim.mesh.n_vertices, f"passes reached lambda={lam:g} corr={'on' if corr else 'off'}",
                            len(g), passes, tolerance=0.0)
                target = l_d <= 1.0 and lam <= 0.01 and corr
                for k, q in enumerate(GAP_QUANTITIES):
                    res.add(l_d, sim.mesh.n_vertices,
                            f"mean |gap {GAP_LABELS[q]}| lambda={lam:g} corr={'on' if corr else 'off'}",
                            g[:, k].mean(), 0.0, tolerance=GAP_TARGET if target else None, error_kind="absolute")
    by = {(r["l_d"], r["lambda"], r["correction"]): r for r in runs}
    for l_d in l_ds:
        for lam in lambdas:
            on, off = by[(float(l_d), float(lam), True)], by[(float(l_d), float(lam), False)]
            for k, q in enumerate(GAP_QUANTITIES):
                ratio = on["mean"][k] / off["mean"][k] if off["mean"][k] > 0 else 0.0
                res.add(l_d, on["n_vertices"], f"gap ratio on/off {GAP_LABELS[q]} lambda={lam:g}", ratio, 0.0,
                        tolerance=RATIO_TARGET, error_kind="absolute")
    return res, runs


def plot_a2(runs, path: Path, passes: int) -> None:
    """Fig. 9 layout: one panel per quantity; every pass's |gap| (small dots) and the mean (large
    markers, joined) against l_d; colour = λ, correction on (filled, solid) / off (open, dashed)."""
    plt = _plt()
    l_ds = sorted({r["l_d"] for r in runs}, reverse=True)
    lams = sorted({r["lambda"] for r in runs}, reverse=True)
    fig, axes = plt.subplots(2, 2, figsize=(10, 7.5), sharex=True)
    for k, (q, ax) in enumerate(zip(GAP_QUANTITIES, axes.ravel())):
        for ci, lam in enumerate(lams):
            for corr in (True, False):
                sel = sorted((r for r in runs if r["lambda"] == lam and r["correction"] == corr),
                             key=lambda r: -r["l_d"])
                shift = 1.0 + 0.05 * (ci - (len(lams) - 1) / 2) + (0.02 if corr else -0.02)
                x = np.array([r["l_d"] for r in sel]) * shift
                m = np.array([max(r["mean"][k], 1e-18) for r in sel])
                for xi, r in zip(x, sel):
                    pts = np.maximum(np.array(r["gaps"])[:, k], 1e-18)
                    ax.plot(np.full(len(pts), xi), pts, ".", ms=2, color=f"C{ci}", alpha=0.5)
                ax.plot(x, m, "o-" if corr else "s--", color=f"C{ci}", ms=5, lw=1,
                        mfc=f"C{ci}" if corr else "none",
                        label=f"λ = {lam:g}, correction {'on' if corr else 'off'}")
        ax.axhline(GAP_TARGET, color="k", lw=0.8, ls=":")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.minorticks_off()
        ax.set_xticks(l_ds)
        ax.set_xticklabels([f"{v:g}" for v in l_ds])
        ax.set_title(f"|Δ{GAP_LABELS[q]}| / {GAP_LABELS[q]} per remesh pass", fontsize=9)
    for ax in axes[1]:
        ax.set_xlabel("l_d [l]  (R = 10 l)")
    axes[0, 0].legend(fontsize=6)
    fig.suptitle(f"A2: cell in simple shear (q = {REMESH_GAPS_SHEAR:g}/τ), Lagrangian vertices, {passes} passes per "
                 f"run; dots: every pass, markers: mean; dotted: {GAP_TARGET:g}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------------------------------------

def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def print_rows(title: str, rows) -> None:
    print(title)
    print(f"  {'l_d/level':>9} {'N':>6}  {'quantity':44s} {'simulated':>12} {'closed form':>11} {'error':>10} "
          f"{'tol':>7}  ok")
    for r in rows:
        tol = "" if r["tolerance"] is None else f"{r['tolerance']:.0e}"
        print(f"  {r['level']:>9g} {r['n_vertices']:>6}  {r['quantity']:44s} {r['simulated']:12.5g} "
              f"{r['expected']:11.5g} {r['rel_error']:10.2e} {tol:>7}  {'ok' if r['passed'] else 'FAIL'}")


def print_a2(runs, rows, passes: int) -> None:
    """One line per run (mean |gap| per quantity) with the on/off ratio, then any failed row."""
    labels = [GAP_LABELS[q] for q in GAP_QUANTITIES]
    print(f"A2 remeshing gaps: mean |relative gap| over {passes} passes (closed form 0); target {GAP_TARGET:g} "
          f"at l_d <= 1, λ <= 0.01 with correction; ratio on/off <= {RATIO_TARGET:g}")
    print(f"  {'l_d':>4} {'λ':>6} {'corr':>4} {'N':>5} {'ops/pass':>8}  "
          + " ".join(f"{'|Δ' + l + '|':>9}" for l in labels) + "   " + " ".join(f"{l + ' on/off':>10}" for l in labels))
    by = {(r["l_d"], r["lambda"], r["correction"]): r for r in runs}
    for r in runs:
        ratio = ""
        off = by.get((r["l_d"], r["lambda"], False))
        if r["correction"] and off is not None:
            ratio = "   " + " ".join(f"{(m / o if o > 0 else 0.0):10.2e}" for m, o in zip(r["mean"], off["mean"]))
        print(f"  {r['l_d']:4g} {r['lambda']:6g} {'on' if r['correction'] else 'off':>4} {r['n_vertices']:5d} "
              f"{r['ops_per_pass']:8.1f}  " + " ".join(f"{m:9.2e}" for m in r["mean"]) + ratio)
    bad = [r for r in rows if not r["passed"]]
    if bad:
        print_rows("  failed checks:", bad)


def _floats(name):
    def parse(v):
        try:
            x = float(v)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} {v!r} is invalid: allowed is a number > 0") from None
        if not (math.isfinite(x) and x > 0):
            raise argparse.ArgumentTypeError(f"{name} {v!r} is invalid: allowed is a number > 0")
        return x
    return parse


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="small budget (< 1 min): " + json.dumps(QUICK))
    p.add_argument("--out", default="runs/appendix", metavar="DIR", help="output folder (default runs/appendix)")
    p.add_argument("--levels", type=int, nargs="+", help="A1 lattice levels (3·2^L × 6·2^L vertices)")
    p.add_argument("--l-d", type=_floats("--l-d"), nargs="+", help="A2 target edge lengths [l]")
    p.add_argument("--lambdas", type=_floats("--lambdas"), nargs="+", help="A2 relaxation fractions λ")
    p.add_argument("--passes", type=int, help="A2 remesh passes per run (default 12)")
    p.add_argument("--skip", choices=["A1", "A2"], help="leave one check out")
    a = p.parse_args(argv)
    cfg = dict(QUICK if a.quick else FULL)
    for key, val in (("levels", a.levels), ("l_d", a.l_d), ("lambdas", a.lambdas), ("passes", a.passes)):
        if val is not None:
            cfg[key] = val
    if cfg["passes"] < 1:
        p.error(f"--passes {cfg['passes']} is invalid: allowed is an integer >= 1")
    if any(L < 0 for L in cfg["levels"]):
        p.error(f"--levels {cfg['levels']} is invalid: allowed are integers >= 0")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    doc = {"settings": cfg, "files": []}
    ok = True
    t0 = time.perf_counter()
    if a.skip != "A1":
        a1 = run_a1(cfg["levels"])
        plot_a1(a1, out / "a1_poiseuille.png")
        doc["A1"] = {"rows": a1.rows, "vmax_expected": a1.series["vmax_expected"], "ly": a1.series["ly"],
                     "seconds": time.perf_counter() - t0}
        doc["files"].append(str(out / "a1_poiseuille.png"))
        print_rows("A1 planar Poiseuille flow (v_x(y) vs f/(2η_s)·y(L_y/2 − y))", a1.rows)
        ok &= a1.passed
    if a.skip != "A2":
        t1 = time.perf_counter()
        a2, runs = run_a2(cfg["l_d"], cfg["lambdas"], cfg["passes"])
        plot_a2(runs, out / "a2_remesh_gaps.png", cfg["passes"])
        doc["A2"] = {"rows": a2.rows, "runs": runs, "gap_quantities": list(GAP_QUANTITIES),
                     "shear_rate": REMESH_GAPS_SHEAR, "seconds": time.perf_counter() - t1}
        doc["files"].append(str(out / "a2_remesh_gaps.png"))
        print_a2(runs, a2.rows, cfg["passes"])
        ok &= a2.passed
    doc["seconds"] = time.perf_counter() - t0
    doc["passed"] = bool(ok)
    (out / "appendix.json").write_text(json.dumps(doc, indent=1))
    print(f"{'all checks passed' if ok else 'FAILED'} in {doc['seconds']:.1f} s; wrote "
          f"{', '.join(doc['files'] + [str(out / 'appendix.json')])}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
