"""``cellenv bench tradeoff``: error against a closed form versus wall time (docs/theory/numerics.md §4.2).

Grid: icosphere level × time step × stepper.  Explicit steps are fractions of the explicit
stability estimate Δt_s of the seed's mesh (:meth:`solver.Simulation.stability_limit`),
semi-implicit steps multiples of it; every step is capped at 0.1/σ₂ (σ₂ the slowest shape rate,
≈ 1.2 τ here), so no point is "accurate" only because the observable is steady.  Observables:

* ``migration``  volume-centroid speed of the ``migration`` preset (friction, polarized tension,
  ALE mesh motion as in the preset) along p̂, measured over a window after a short transient,
  against 2Γ₁R/(ξR² + 6ζ_s) (:func:`solver.validation.analytic.migration_speed`);
* ``relaxation`` decay rate of a small P2 shape mode (ε = 2e-3) fitted over t ∈ [0.4, 1.7]/σ₂
  as :func:`solver.validation.cases.measure_relaxation_rate` does, against
  σ₂ = 4(Γ₀ + 6κ/R²)/(ξR²) (:func:`solver.validation.analytic.shape_relaxation_rate`).

Seeds: each is a random rotation of the icosphere relative to the polarity (or the P2 axis) plus a
tangential jitter of 0.05 mean edge lengths per vertex (back-projected onto the sphere), so errors
of opposite sign cannot hide each other; a point reports the mean signed error and the mean and
max |error| over seeds.  Wall time counts only ``Simulation.step`` calls (no setup, no observer),
one thread, after JIT warm-up, and is the minimum over the seeds (identical work) of wall / τ
(``cpu_per_tau``: the same with the thread's CPU time, which other processes disturb less).

The Pareto front is the set of points not dominated in (max |error|, wall per τ); the presets
(fast / balanced / accurate) are the cheapest points under 5 %, 1 % and 0.2 % max |error|.
Points whose predicted wall time per seed exceeds ``max_point_s`` are skipped (listed in the
result with the reason).
"""
from __future__ import annotations

import math
import platform
import sys
import time
import warnings

import numpy as np

import solver
from solver.validation import analytic
from solver.mesh.mesh import icosphere
from solver.validation.cases import p2_amplitude
from .bench import resolve_steppers

CASES = ("migration", "relaxation")
THRESHOLDS = (("fast", 0.05), ("balanced", 0.01), ("accurate", 0.002))
#: every point's dt is at most this many 1/σ₂
DT_CAP_SIGMA = 0.1
RELAXATION_EPSILON = 2e-3
JITTER = 0.05

FULL = dict(levels=(2, 3, 4, 5), explicit=(0.8, 0.4, 0.2), semi=(2.0, 8.0, 32.0, 128.0),
            transient=1.0, window=2.0, max_point_s=20.0)
QUICK = dict(levels=(2, 3), explicit=(0.8, 0.4), semi=(2.0, 8.0), transient=0.5, window=1.5, max_point_s=2.0)


def case_scene(case: str, level: int) -> solver.Scene:
    """The scene of a trade-off case at an icosphere level (dt and stepper set per point)."""
    if case == "migration":
        return solver.preset("migration", level=int(level))
    if case == "relaxation":
        return solver.Scene(name="relaxation", gamma0=1.0, kappa=1.0, xi=0.5, level=int(level))
    raise ValueError(f"unknown trade-off case {case!r}: allowed are {', '.join(CASES)}")


def expected_value(case: str, scene: solver.Scene) -> float:
    if case == "migration":
        return analytic.migration_speed(scene.gamma1, scene.xi, scene.radius, scene.zeta_s)
    return analytic.shape_relaxation_rate(2, scene.gamma0, scene.kappa, scene.xi, scene.radius)


def slowest_rate(scene: solver.Scene) -> float:
    """σ₂ of the scene's sphere [1/τ] (the slowest shape mode)."""
    return analytic.shape_relaxation_rate(2, scene.gamma0, scene.kappa, scene.xi, scene.radius)


def seeded_sphere(level: int, radius: float, seed: int, jitter: float = JITTER):
    """Icosphere vertices (N, 3) under a random rotation plus a tangential jitter of ``jitter`` mean
    edge lengths per vertex in a random direction, projected back onto the sphere; and faces."""
    from scipy.spatial.transform import Rotation
    m = icosphere(int(level), radius)
    rng = np.random.default_rng(int(seed))
    rot = Rotation.random(random_state=rng).as_matrix()
    x = m.vertices @ rot.T
    ell = float(m.edge_lengths().mean())
    rhat = x / np.linalg.norm(x, axis=1, keepdims=True)
    d = rng.standard_normal(x.shape)
    d -= np.einsum("ij,ij->i", d, rhat)[:, None] * rhat
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    x = x + jitter * ell * d
    x *= radius / np.linalg.norm(x, axis=1, keepdims=True)
    return np.ascontiguousarray(x), m.faces


def initial_mesh(case: str, scene: solver.Scene, seed: int):
    x, f = seeded_sphere(scene.level, scene.radius, seed)
    if case == "relaxation":
        cos = x[:, 2] / np.linalg.norm(x, axis=1)
        x = x * (1.0 + RELAXATION_EPSILON * 0.5 * (3.0 * cos ** 2 - 1.0))[:, None]
    return x, f


class _Clock:
    """Accumulated wall (perf_counter) and thread CPU seconds of the timed stepping."""

    def __init__(self):
        self.wall = 0.0
        self.cpu = 0.0

    def steps(self, sim, n: int) -> None:
        c0, t0 = time.thread_time(), time.perf_counter()
        sim.step(int(n))
        self.wall += time.perf_counter() - t0
        self.cpu += time.thread_time() - c0


def measure_migration(sim, transient: float, window: float):
    """(speed along p̂ over the window, :class:`_Clock` of the stepping)."""
    dt = sim.dt
    clock = _Clock()
    clock.steps(sim, max(1, math.ceil(transient / dt - 1e-9)))
    c0, t0 = sim.centroid, sim.time
    clock.steps(sim, max(2, math.ceil(window / dt - 1e-9)))
    p = np.asarray(sim.scene.polarity, dtype=np.float64)
    p /= np.linalg.norm(p)
    return float((sim.centroid - c0) @ p / (sim.time - t0)), clock


def measure_relaxation(sim):
    """(fitted P2 decay rate over t ∈ [0.4, 1.7]/σ₂, :class:`_Clock` of the stepping)."""
    sigma = slowest_rate(sim.scene)
    dt = sim.dt
    n_total = math.ceil(1.7 / sigma / dt - 1e-9)
    every = max(1, int(0.05 / sigma / dt))
    ts, amps, done = [], [], 0
    clock = _Clock()

    def observe():
        ts.append(sim.time)
        amps.append(p2_amplitude(np.asarray(sim.vertices), sim.vertex_areas, sim.centroid))

    observe()
    while done < n_total:
        k = min(every, n_total - done)
        clock.steps(sim, k)
        done += k
        observe()
    ts, amps = np.array(ts), np.array(amps)
    sel = ts >= 0.4 / sigma
    if sel.sum() < 3:
        raise ValueError(f"dt = {dt:g} leaves {int(sel.sum())} samples in the fit window: allowed is dt <= "
                         f"{DT_CAP_SIGMA:g}/σ₂")
    return float(-np.polyfit(ts[sel], np.log(np.abs(amps[sel])), 1)[0]), clock


def _step_cost(case, scene, mesh, stepper, dt) -> float:
    """Thread CPU seconds per step of ``stepper`` at ``dt`` on ``mesh`` (min of 5 after 2 warm-up
    steps, which also warm the JIT); CPU time, so that other processes do not change the grid."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = solver.Simulation(scene.replace(dt=dt, **_stepper_kw(stepper)), mesh=mesh, check_stability=False)
    sim.step(2)
    costs = []
    for _ in range(5):
        c0 = time.thread_time()
        sim.step(1)
        costs.append(time.thread_time() - c0)
    return float(min(costs))


def _stepper_kw(stepper):
    return {} if stepper == "explicit" else {"stepper": stepper}


def pareto_front(points, err="max_abs_error", cost="wall_per_tau"):
    """Indices of the points not dominated in (``err``, ``cost``), sorted by cost.

    q dominates p when q[err] <= p[err] and q[cost] <= p[cost] with at least one strict."""
    front = []
    for i, p in enumerate(points):
        dominated = any((q[err] <= p[err] and q[cost] <= p[cost]) and (q[err] < p[err] or q[cost] < p[cost])
                        for j, q in enumerate(points) if j != i)
        if not dominated:
            front.append(i)
    return sorted(front, key=lambda i: (points[i][cost], points[i][err]))


def presets_from(points, err="max_abs_error", cost="wall_per_tau"):
    """{name: point or None}: the cheapest point with ``err`` below each threshold of :data:`THRESHOLDS`."""
    out = {}
    for name, thr in THRESHOLDS:
        ok = [p for p in points if p[err] < thr]
        out[name] = dict(min(ok, key=lambda p: (p[cost], p[err])), threshold=thr) if ok else None
    return out


def bench_tradeoff(quick: bool = False, seeds: int = 3, levels=None, explicit=None, semi=None,
                   cases=CASES, steppers=None, max_point_s=None, transient=None, window=None,
                   plots=None, verbose=True, stream=None) -> dict:
    """Run the trade-off grid; returns the points, Pareto fronts and presets per case (module docstring).

    ``explicit`` / ``semi``: dt as fractions / multiples of the explicit estimate; ``None`` takes the
    full (or, with ``quick``, the quick) grid.  ``plots``: folder for ``bench_tradeoff.png``.
    """
    stream = sys.stdout if stream is None else stream
    grid = dict(QUICK if quick else FULL)
    for key, val in (("levels", levels), ("explicit", explicit), ("semi", semi), ("max_point_s", max_point_s),
                     ("transient", transient), ("window", window)):
        if val is not None:
            grid[key] = tuple(val) if isinstance(val, (list, tuple)) else val
    if not isinstance(seeds, int) or isinstance(seeds, bool) or seeds < 1:
        raise ValueError(f"seeds = {seeds!r} is invalid: allowed is an integer >= 1")
    for c in cases:
        if c not in CASES:
            raise ValueError(f"unknown trade-off case {c!r}: allowed are {', '.join(CASES)}")
    for L in grid["levels"]:
        if not isinstance(L, (int, np.integer)) or not 1 <= L <= 6:
            raise ValueError(f"trade-off level {L!r} is invalid: allowed is an integer in [1, 6]")
    for name, strict in (("max_point_s", True), ("window", True), ("transient", False)):
        v = grid[name]
        if not (isinstance(v, (int, float)) and math.isfinite(v) and (v > 0 if strict else v >= 0)):
            raise ValueError(f"trade-off {name} = {v!r} is invalid: allowed is a finite number "
                             f"{'> 0' if strict else '>= 0'}")
    for name in ("explicit", "semi"):
        for f in grid[name]:
            if not (isinstance(f, (int, float)) and math.isfinite(f) and f > 0):
                raise ValueError(f"trade-off {name} dt factor {f!r} is invalid: allowed is a finite number > 0")
    steppers = resolve_steppers(steppers)
    t_start = time.perf_counter()
    result = {"machine": {"python": platform.python_version(), "processor": platform.processor() or platform.machine()},
              "settings": {"quick": bool(quick), "seeds": seeds, "levels": list(grid["levels"]),
                           "explicit_dt_fractions": list(grid["explicit"]), "semi_implicit_dt_multiples": list(grid["semi"]),
                           "steppers": list(steppers), "dt_cap_over_sigma2": DT_CAP_SIGMA, "jitter_edge_lengths": JITTER,
                           "migration_transient_tau": grid["transient"], "migration_window_tau": grid["window"],
                           "max_point_s": grid["max_point_s"]},
              "cases": {}, "skipped": []}
    for case in cases:
        points = []
        for L in grid["levels"]:
            base = case_scene(case, L)
            expected = expected_value(case, base)
            sigma = slowest_rate(base)
            cap = DT_CAP_SIGMA / sigma
            meshes = [initial_mesh(case, base, s) for s in range(seeds)]
            dt_stab = []
            for m in meshes:
                sim0 = solver.Simulation(base, mesh=m)
                dt_stab.append(sim0.dt_stability)
            n_vertices = meshes[0][0].shape[0]
            for st in steppers:
                factors = grid["explicit"] if st == "explicit" else grid["semi"]
                cost = None
                capped_done = False
                for fac in factors:
                    dts = [fac * d for d in dt_stab]
                    label = dict(case=case, level=int(L), n_vertices=int(n_vertices), stepper=st, dt_factor=float(fac))
                    if max(dts) > cap * (1 + 1e-9):
                        if st == "explicit" or capped_done:
                            result["skipped"].append({**label, "reason": f"dt {max(dts):.3g} τ above the cap "
                                                                         f"{cap:.3g} τ = {DT_CAP_SIGMA:g}/σ₂"})
                            continue
                        # the first semi-implicit multiple above the cap runs at the cap itself
                        dts = [cap] * len(dts)
                        label.update(dt_factor=float(cap / np.mean(dt_stab)), capped=True)
                        capped_done = True
                    if cost is None:
                        cost = _step_cost(case, base, meshes[0], st, dts[0])
                    t_sim = (grid["transient"] + grid["window"]) if case == "migration" else 1.7 / sigma
                    predicted = cost * t_sim / min(dts)
                    if predicted > grid["max_point_s"]:
                        result["skipped"].append({**label, "reason": f"predicted {predicted:.0f} s per seed > "
                                                                     f"max_point_s {grid['max_point_s']:g}"})
                        continue
                    pt = _run_point(case, base, meshes, dts, st, expected, grid, label)
                    if "failure" in pt:
                        result["skipped"].append({**label, "reason": pt["failure"]})
                        continue
                    points.append(pt)
                    if verbose:
                        print(f"{case:10s} N = {pt['n_vertices']:6d} {st:13s} dt = {_fmt_dt(pt)}: "
                              f"error mean {100 * pt['mean_error']:+.3f} %, max |{100 * pt['max_abs_error']:.3f}| %;"
                              f" {1e3 * pt['wall_per_tau']:.3g} ms per τ ({pt['tau_per_s']:.3g} τ/s)",
                              file=stream, flush=True)
        front = pareto_front(points)
        for i, p in enumerate(points):
            p["on_front"] = i in front
        result["cases"][case] = {"expected": expected_value(case, case_scene(case, grid["levels"][0])),
                                 "quantity": "centroid speed [l/τ]" if case == "migration" else "P2 decay rate [1/τ]",
                                 "points": points, "front": front, "presets": presets_from(points)}
    if len(result["cases"]) == 2:
        result["combined"] = _combined(result["cases"]["migration"]["points"], result["cases"]["relaxation"]["points"])
    mig = result["cases"].get("migration")
    if mig is not None:
        best = mig["presets"]["balanced"]
        result["target"] = {"statement": "migration speed within 1 % at >= 50 simulated τ per wall second",
                            "met": bool(best is not None and best["tau_per_s"] >= 50.0),
                            "best_under_1_percent": best}
    result["elapsed_s"] = time.perf_counter() - t_start
    if plots:
        result["plots"] = [write_tradeoff_plot(result, plots)]
        if verbose:
            print(f"wrote {result['plots'][0]}", file=stream)
    return result


def _run_point(case, base, meshes, dts, stepper, expected, grid, label):
    errors, walls, cpus, times, steps = [], [], [], [], []
    for m, dt in zip(meshes, dts):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sim = solver.Simulation(base.replace(dt=dt, **_stepper_kw(stepper)), mesh=m, check_stability=False)
        try:
            if case == "migration":
                value, clock = measure_migration(sim, grid["transient"], grid["window"])
            else:
                value, clock = measure_relaxation(sim)
        except (solver.SolverError, ValueError) as e:
            return {"failure": f"{type(e).__name__}: {e}"}
        errors.append(value / expected - 1.0)
        walls.append(clock.wall / sim.time)
        cpus.append(clock.cpu / sim.time)
        times.append(sim.time)
        steps.append(sim.step_count)
    err = np.array(errors)
    wall = float(min(walls))
    steps_per_tau = float(np.mean(np.array(steps) / np.array(times)))
    return {**label, "dt": float(np.mean(dts)), "errors": [float(e) for e in err],
            "mean_error": float(err.mean()), "mean_abs_error": float(np.abs(err).mean()),
            "max_abs_error": float(np.abs(err).max()), "wall_per_tau": wall,
            "wall_per_tau_all": [float(w) for w in walls],
            "cpu_per_tau": float(min(cpus)),
            "tau_per_s": 1.0 / wall, "steps_per_tau": steps_per_tau, "ms_per_step": 1e3 * wall / steps_per_tau,
            "simulated_tau": float(np.mean(times))}


def _combined(mig, rel):
    """Points present in both cases: error = the larger max |error|, wall = the migration's."""
    key = lambda p: (p["level"], p["stepper"], "cap" if p.get("capped") else p["dt_factor"])  # noqa: E731
    rel_by = {key(p): p for p in rel}
    pts = []
    for p in mig:
        q = rel_by.get(key(p))
        if q is None:
            continue
        pts.append({"level": p["level"], "n_vertices": p["n_vertices"], "stepper": p["stepper"],
                    "dt_factor": p["dt_factor"], "capped": bool(p.get("capped")), "dt": p["dt"],
                    "migration_max_abs_error": p["max_abs_error"],
                    "relaxation_max_abs_error": q["max_abs_error"],
                    "max_abs_error": max(p["max_abs_error"], q["max_abs_error"]),
                    "wall_per_tau": p["wall_per_tau"], "tau_per_s": p["tau_per_s"]})
    front = pareto_front(pts)
    return {"note": "both observables: error = max of the two max |errors|, wall per τ of the migration scene",
            "points": pts, "front": front, "presets": presets_from(pts)}


# ------------------------------------------------------------------------------------------------
# tables and the plot
# ------------------------------------------------------------------------------------------------

def _fmt_dt(p):
    if p.get("capped"):
        return f"cap {DT_CAP_SIGMA:g}/σ₂ = {p['dt']:.3g} τ ({p['dt_factor']:.3g} × Δt_s)"
    return f"{p['dt_factor']:g} × Δt_s = {p['dt']:.3g} τ"


def _fmt_point(p):
    return (f"| {p['n_vertices']} | {p['stepper']} | {_fmt_dt(p)} | "
            f"{100 * p['mean_error']:+.3f} % | {100 * p['max_abs_error']:.3f} % | "
            f"{1e3 * p['wall_per_tau']:.3g} ({1e3 * p.get('cpu_per_tau', float('nan')):.3g}) | "
            f"{p['tau_per_s']:.3g} |")


_HEAD = ("| N | stepper | dt | mean error | max \\|error\\| | wall (CPU) ms per τ | τ per wall s |\n"
         "|---|---|---|---|---|---|---|")


def points_table(result, case, front_only=False) -> str:
    """Markdown table of a case's points (all, with a front column, or the front only)."""
    c = result["cases"][case]
    if front_only:
        return "\n".join([_HEAD] + [_fmt_point(c["points"][i]) for i in c["front"]])
    head, rule = _HEAD.split("\n")
    lines = [head + " front |", rule + "---|"]
    lines += [_fmt_point(p) + (" yes |" if p.get("on_front") else " |") for p in c["points"]]
    return "\n".join(lines)


def presets_table(result) -> str:
    lines = ["| observable | preset | max \\|error\\| < | N | stepper | dt | max \\|error\\| | τ per wall s | ms per step |",
             "|---|---|---|---|---|---|---|---|---|"]
    blocks = [(case, c["presets"]) for case, c in result["cases"].items()]
    if "combined" in result:
        blocks.append(("both", result["combined"]["presets"]))
    for case, pres in blocks:
        for name, thr in THRESHOLDS:
            p = pres[name]
            if p is None:
                lines.append(f"| {case} | {name} | {100 * thr:g} % | none on this grid | | | | | |")
                continue
            ms = f"{p['ms_per_step']:.3g}" if "ms_per_step" in p else ""
            lines.append(f"| {case} | {name} | {100 * thr:g} % | {p['n_vertices']} | {p['stepper']} | "
                         f"{_fmt_dt(p)} | {100 * p['max_abs_error']:.3f} % | "
                         f"{p['tau_per_s']:.3g} | {ms} |")
    return "\n".join(lines)


def print_report(result, stream=None):
    stream = sys.stdout if stream is None else stream
    for case in result["cases"]:
        print(f"\n## {case}: all points (closed form {result['cases'][case]['expected']:.6g}, "
              f"{result['cases'][case]['quantity']})", file=stream)
        print(points_table(result, case), file=stream)
        print(f"\n## {case}: Pareto front (max |error| vs wall per τ)", file=stream)
        print(points_table(result, case, front_only=True), file=stream)
    print("\n## recommended presets (cheapest point under each error bound)", file=stream)
    print(presets_table(result), file=stream)
    if result.get("skipped"):
        print("\nskipped:", file=stream)
        for s in result["skipped"]:
            print(f"  {s['case']} N = {s['n_vertices']} {s['stepper']} {s['dt_factor']:g} × Δt_s: {s['reason']}",
                  file=stream)
    t = result.get("target")
    if t is not None:
        b = t["best_under_1_percent"]
        got = "none under 1 %" if b is None else f"{b['tau_per_s']:.3g} τ/s at {100 * b['max_abs_error']:.3f} %"
        print(f"\ntarget ({t['statement']}): {'met' if t['met'] else 'NOT met'} ({got})", file=stream)
    print(f"elapsed {result['elapsed_s']:.1f} s", file=stream)


def write_tradeoff_plot(result, folder) -> str:
    """log max |error| vs log wall per τ, colour by N, marker by stepper, front drawn; returns the path."""
    from pathlib import Path
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    cases = list(result["cases"])
    fig, axes = plt.subplots(1, len(cases), figsize=(5.5 * len(cases), 4.5), squeeze=False)
    ns = sorted({p["n_vertices"] for c in cases for p in result["cases"][c]["points"]})
    cmap = plt.get_cmap("viridis")
    colour = {n: cmap(i / max(1, len(ns) - 1)) for i, n in enumerate(ns)}
    markers = {"explicit": "o", "semi-implicit": "s"}
    for ax, case in zip(axes[0], cases):
        c = result["cases"][case]
        pts = c["points"]
        for p in pts:
            ax.loglog(p["wall_per_tau"], max(p["max_abs_error"], 1e-6), markers.get(p["stepper"], "^"),
                      color=colour[p["n_vertices"]], ms=7, mec="k", mew=0.4)
        fr = [pts[i] for i in c["front"]]
        if fr:
            ax.loglog([p["wall_per_tau"] for p in fr], [max(p["max_abs_error"], 1e-6) for p in fr], "k-", lw=1,
                      drawstyle="steps-post", label="Pareto front")
        x_text = min((p["wall_per_tau"] for p in pts), default=1e-3)
        for name, thr in THRESHOLDS:
            ax.axhline(thr, color="grey", lw=0.6, ls=":")
            ax.text(x_text, thr, f" {name} {100 * thr:g} %", fontsize=7, va="bottom", color="grey")
        for n in ns:
            ax.plot([], [], "o", color=colour[n], label=f"N = {n}")
        for st, mk in markers.items():
            if any(p["stepper"] == st for p in pts):
                ax.plot([], [], mk, color="w", mec="k", label=st)
        ax.set_xlabel("wall seconds per simulated τ (one thread, min over seeds)")
        ax.set_ylabel("max |relative error| over seeds")
        ax.set_title(f"{case}: {c['quantity']}")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    path = folder / "bench_tradeoff.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return str(path)
