"""``cellenv bench step``: wall time of one solver step beside a numpy/scipy reference step.

For each scene (``VARIANTS``: the ``migration`` preset with friction only, the same with
Boussinesq–Scriven viscosity η_s = ζ_s = 1, and the ``shear`` preset; and on request ``regulator``,
timed against the friction scene instead of the reference, see :func:`time_regulator_pair`), each stepper and each mesh
level, a :class:`solver.Simulation` and a :class:`cellenv.bench.reference_step.ReferenceStep` of the same
physics start from the same state and are stepped alternately in one process (interleaved, the
order swapped every pair, so machine noise hits both).  Reported per row: median / min / p90 ms per
step, vertex-steps per second, the reference's median, the ratio reference ms / solver ms (of the medians,
of the minima, and of the median thread CPU times, which a shared machine disturbs least), and
the growth of both from N to 4N.  The solver's time is a full ``Simulation.step`` as users run it,
blow-up checks included; the reference does no checks.

Single thread (``OPENBLAS_NUM_THREADS=1``; the CLI sets it).  numpy's temporaries in the reference
would otherwise be handed back to the OS and page-faulted in again every step (glibc returns
blocks above 128 KiB by ``munmap``); that made the reference 1.3–3× slower and very noisy at
2562–10242 vertices, so :func:`steady_malloc` raises glibc's mmap/trim thresholds first — the
ratio is then the conservative one.  Numbers are medians after a warm-up (JIT excluded);
compare ratios, not absolute times, across machines.
"""
from __future__ import annotations

import ctypes
import platform
import sys
import time
import warnings

import numpy as np

import solver

from cellenv.bench.reference_step import ReferenceStep

#: scene name -> (preset, overrides)
VARIANTS = {
    "friction": ("migration", dict()),                      # polarized tension + bending + osmotic, ALE, diagonal solve
    "viscous": ("migration", dict(eta_s=1.0, zeta_s=1.0)),  # the same plus Boussinesq–Scriven viscosity
    "viscous-ssor": ("migration", dict(eta_s=1.0, zeta_s=1.0)),      # the same, single-level block SSOR (no multigrid)
    "viscous-natural": ("migration", dict(eta_s=1.0, zeta_s=1.0)),   # the same, icosphere vertex order (no RCM), SSOR
    "shear": ("shear", dict()),                             # uniform tension + bending + osmotic, shear flow, Lagrangian
    "friction-jacobi": ("migration", dict()),               # the friction scene, semi-implicit CG with Jacobi (no factor)
}
#: bench variant -> preconditioner forced on the semi-implicit stabilizer (others: its default, the lagged factor)
STABILIZER_PRECONDITIONER = {"friction-jacobi": "jacobi"}
#: bench variant -> (ViscousOperator ordering, VelocitySolver preconditioner) forced on the simulation
#: (others: the solver's "auto" for both: RCM from 5000 vertices on, the icosphere multigrid from 20000 (xi = 0: 2000))
VISCOUS_SOLVER = {"viscous-natural": ("natural", "ssor"), "viscous-ssor": ("auto", "ssor")}
#: bench variant -> ViscousOperator ordering (kept for callers of the first round)
VISCOUS_ORDERING = {k: v[0] for k, v in VISCOUS_SOLVER.items()}

#: rows at this level and above (40962 vertices) use ``large_budget_s`` and at least
#: ``LARGE_MIN_REPEATS`` pairs, and take dt from the friction-only estimate (see :func:`make_pair`)
LARGE_LEVEL = 6
LARGE_MIN_REPEATS = 3
#: untimed steps before each row, the same at every level: they fill the viscous solve's cubic warm
#: start (4 previous velocities) and pass its start-up transient, so that every level is timed in the
#: same regime (a 40962 row timed from its first steps compared start-up with 10242's steady state)
WARMUP_STEPS = 8

#: the ``regulator`` scene: the ``self-polarization`` preset (the friction scene's cell with Γ set by the
#: membrane regulator c instead of the imposed Γ₁ pattern); its "reference" is the ``friction`` scene's
#: Simulation at the same level, so the ratio is the regulator's overhead
REGULATOR_SCENE = "regulator"
#: wall scenes, timed like the regulator against the friction scene at the same dt: ``walls`` adds two
#: analytic plates touching the cell (z = ±(R + δ/2)), ``walls-grid`` the same plates as one sampled
#: :class:`solver.Grid` (spacing 1 l); the ratio is the contact term's overhead
WALL_SCENES = ("walls", "walls-grid")
#: the contact term's budget at 2562 vertices (issue #21 item 8): overhead over the friction step
WALL_BUDGET = {"walls": 0.15, "walls-grid": 0.30}

#: semi-implicit rows run at this multiple of the explicit stability estimate
SEMI_IMPLICIT_DT_MULTIPLE = 8.0


def available_steppers() -> tuple[str, ...]:
    """The steppers this solver build offers (``Scene.stepper`` values)."""
    from solver import scene as scene_mod
    return tuple(getattr(scene_mod, "STEPPERS", ("explicit",)))


def resolve_steppers(steppers) -> tuple[str, ...]:
    """``steppers`` (None: all offered) checked against :func:`available_steppers`."""
    offered = available_steppers()
    steppers = tuple(offered if steppers is None else steppers)
    for st in steppers:
        if st not in offered:
            raise ValueError(f"unknown stepper {st!r}: allowed are {', '.join(offered)}")
    return steppers


def steady_malloc() -> bool:
    """Raise glibc's mmap and trim thresholds (32 MiB / 256 MiB) so numpy temporaries stay in the heap.

    Returns True when applied (glibc), False elsewhere (nothing changed)."""
    try:
        libc = ctypes.CDLL(None)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    m_trim_threshold, m_mmap_threshold = -1, -3
    return bool(mallopt(m_mmap_threshold, 32 * 1024 * 1024)) and bool(mallopt(m_trim_threshold, 256 * 1024 * 1024))


def bench_scene(name: str, level: int, stepper: str = "explicit") -> solver.Scene:
    """The scene of bench variant ``name`` at icosphere ``level`` (dt from the stability estimate later)."""
    if name not in VARIANTS:
        raise ValueError(f"unknown bench variant {name!r}: allowed are {', '.join(VARIANTS)}")
    preset, over = VARIANTS[name]
    sc = solver.preset(preset, level=int(level), **over)
    if stepper != "explicit":
        sc = sc.replace(stepper=stepper)
    return sc


def _force_viscous_ordering(sim, ordering: str, preconditioner: str = "auto") -> None:
    """Rebuild ``sim``'s viscous operator and solver with the given vertex ordering and
    preconditioner (benchmark controls: the side-by-side rows of the solver before the reverse
    Cuthill–McKee ordering and before the multigrid preconditioner)."""
    from solver.physics.dissipation import VelocitySolver, ViscousOperator
    sim._viscous = ViscousOperator(sim.topology, sim.scene.eta_s, sim.scene.zeta_s, ordering=ordering)
    sim._velocity_solver = VelocitySolver(sim._viscous, rtol=sim.scene.solve_rtol, preconditioner=preconditioner)
    sim._v = None


def make_pair(name: str, level: int, stepper: str = "explicit"):
    """A Simulation and a ReferenceStep of the same scene and dt, starting from the same state.

    Explicit: dt = the preset's (dt_safety × the stability estimate); semi-implicit:
    dt = :data:`SEMI_IMPLICIT_DT_MULTIPLE` × the explicit estimate.  From :data:`LARGE_LEVEL` on,
    the estimate is the friction-only scene's (viscosity only adds dissipation, so that limit is
    the smaller one), which saves the power iteration through viscous solves (≈ 45 s at 40962)."""
    sc = bench_scene(name, level)
    if int(level) >= LARGE_LEVEL and sc.has_viscosity:
        est = solver.Simulation(sc.replace(eta_s=0.0, zeta_s=0.0)).dt_stability
        sim = solver.Simulation(sc.replace(dt=sc.dt_safety * est), check_stability=False)
        sim.dt_stability = est
    else:
        sim = solver.Simulation(sc)
    if stepper != "explicit":
        dt = SEMI_IMPLICIT_DT_MULTIPLE * sim.dt_stability
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sim = solver.Simulation(sc.replace(stepper=stepper, dt=dt), check_stability=False)
    if name in VISCOUS_SOLVER:
        _force_viscous_ordering(sim, *VISCOUS_SOLVER[name])
    if name in STABILIZER_PRECONDITIONER and sim._stabilizer is not None:
        sim._stabilizer.preconditioner = STABILIZER_PRECONDITIONER[name]
    return sim, ReferenceStep.from_simulation(sim)


def time_regulator_pair(level: int, repeats: int, budget_s: float = 6.0, warmup: int = 5) -> dict:
    """Alternate single steps of the regulator scene and the friction scene (both explicit, ALE, one
    process, the order swapped every pair); ``overhead`` = median regulator ms / median friction ms − 1."""
    reg = solver.Simulation(solver.preset("self-polarization", level=int(level)))
    fric = solver.Simulation(bench_scene("friction", level))
    return _time_overhead(reg, fric, repeats, budget_s, warmup)


def wall_scene(name: str, level: int) -> solver.Scene:
    """The friction scene with the plates of :data:`WALL_SCENES` (its dt left to the caller)."""
    from solver.walls import Grid, Plane
    base = bench_scene("friction", level)
    z = base.radius + 0.25
    if name == "walls":
        walls = (Plane((0, 0, -z), (0, 0, 1)), Plane((0, 0, z), (0, 0, -1)))
    else:
        n, lo = 26, -13.0
        ax = lo + np.arange(n)
        zz = np.broadcast_to(ax[None, None, :], (n, n, n))
        walls = (Grid(np.minimum(zz + z, z - zz), (lo, lo, lo), 1.0),)
    return base.replace(walls=walls, wall_range=0.5)


def time_walls_pair(name: str, level: int, repeats: int, budget_s: float = 6.0, warmup: int = 5) -> dict:
    """Alternate single steps of a wall scene and the friction scene (same dt, one process, the order
    swapped every pair); ``overhead`` = median wall ms / median friction ms − 1."""
    fric = solver.Simulation(bench_scene("friction", level))
    walls = solver.Simulation(wall_scene(name, level).replace(dt=fric.dt), check_stability=False)
    return _time_overhead(walls, fric, repeats, budget_s, warmup)


def _time_overhead(a, b, repeats, budget_s, warmup):
    """Alternate single steps of simulations ``a`` and ``b`` (the order swapped every pair) until
    ``repeats`` pairs or ``budget_s`` of ``a``'s time; the row of ``a`` with ``b`` as its reference."""
    a.step(warmup)
    b.step(warmup)
    ts, tr, cs, cr = [], [], [], []
    spent = 0.0
    for k in range(int(repeats)):
        for which in ((0, 1) if k % 2 == 0 else (1, 0)):
            c0, t0 = time.thread_time(), time.perf_counter()
            (a if which == 0 else b).step(1)
            (ts if which == 0 else tr).append(time.perf_counter() - t0)
            (cs if which == 0 else cr).append(time.thread_time() - c0)
            spent += ts[-1] if which == 0 else 0.0
        if spent > budget_s and k >= 10:
            break
    ts, tr = np.array(ts), np.array(tr)
    n = a.mesh.n_vertices
    row = {"n_vertices": int(n), **_stats(ts), "repeats": int(ts.size), "dt": float(a.dt),
           "solve_iterations": 0, "reference_cg_iterations": 0}
    row["vertex_steps_per_s"] = float(n / (row["median_ms"] * 1e-3))
    row.update({f"reference_{k}": v for k, v in _stats(tr).items()})
    row["ratio"] = float(row["reference_median_ms"] / row["median_ms"])
    row["ratio_min"] = float(row["reference_min_ms"] / row["min_ms"])
    row["cpu_median_ms"] = float(np.median(cs) * 1e3)
    row["reference_cpu_median_ms"] = float(np.median(cr) * 1e3)
    row["ratio_cpu"] = float(np.median(cr) / np.median(cs))
    row["overhead"] = float(row["median_ms"] / row["reference_median_ms"] - 1.0)
    row["overhead_cpu"] = float(np.median(cs) / np.median(cr) - 1.0)
    row["max_position_difference"] = 0.0
    return row


def _stats(times: np.ndarray) -> dict:
    return {"median_ms": float(np.median(times) * 1e3), "min_ms": float(times.min() * 1e3),
            "p90_ms": float(np.quantile(times, 0.9) * 1e3)}


def time_pair(sim, ref, repeats: int, warmup: int = WARMUP_STEPS, budget_s: float = 6.0, min_repeats: int = 10) -> dict:
    """Alternate single steps of ``sim`` and ``ref``; stop after ``repeats`` pairs, or earlier once
    the reference has used ``budget_s`` seconds (at least ``min_repeats`` pairs)."""
    sim.step(warmup)
    ref.step(warmup)
    ts, tr, cs, cr = [], [], [], []
    spent = 0.0
    for k in range(int(repeats)):
        order = (0, 1) if k % 2 == 0 else (1, 0)
        for which in order:
            c0 = time.thread_time()
            t0 = time.perf_counter()
            if which == 0:
                sim.step(1)
                ts.append(time.perf_counter() - t0)
                cs.append(time.thread_time() - c0)
            else:
                ref.step(1)
                tr.append(time.perf_counter() - t0)
                cr.append(time.thread_time() - c0)
                spent += tr[-1]
        if spent > budget_s and k + 1 >= min_repeats:
            break
    ts, tr = np.array(ts), np.array(tr)
    n = sim.mesh.n_vertices
    st = sim.scene.stepper if hasattr(sim.scene, "stepper") else "explicit"
    row = {"n_vertices": int(n), **_stats(ts), "repeats": int(ts.size), "dt": float(sim.dt)}
    row["solve_iterations"] = int(sim.last_solve_iterations)
    stab = getattr(sim, "_stabilizer", None)
    if stab is not None:
        row["stabilizer_iterations"] = int(stab.last_iterations)
        row["stabilizer_preconditioner"] = stab.preconditioner
        row["stabilizer_factor_builds"] = int(stab.factor_builds)   # the lagged factor (semi_implicit.py)
    row["vertex_steps_per_s"] = float(n / (row["median_ms"] * 1e-3))
    ref_stats = _stats(tr)
    row.update({f"reference_{k}": v for k, v in ref_stats.items()})
    row["reference_cg_iterations"] = int(ref.last_cg_iterations)
    if st != "explicit":
        row["reference_stabilizer_iterations"] = int(ref.last_semi_iterations)
    row["ratio"] = float(ref_stats["median_ms"] / row["median_ms"])
    # the minima, and the thread CPU times, are the least disturbed by other processes on a shared
    # machine (a step that is preempted takes longer in wall time, and the longer step more often)
    row["ratio_min"] = float(ref_stats["min_ms"] / row["min_ms"])
    row["cpu_median_ms"] = float(np.median(cs) * 1e3)
    row["reference_cpu_median_ms"] = float(np.median(cr) * 1e3)
    row["ratio_cpu"] = float(np.median(cr) / np.median(cs))
    # same physics: the two trajectories must still agree (a guard, not a timing)
    row["max_position_difference"] = float(np.abs(np.asarray(sim.vertices) - ref.x).max())
    return row


def bench_step(levels=(3, 4, 5, 6), repeats=200, scenes=("friction", "viscous", "viscous-ssor", "viscous-natural", "shear"),
               steppers=None, verbose=True, stream=None, budget_s: float = 6.0, plots=None,
               large_budget_s: float = 3.0) -> dict:
    """Median ms per step for each scene, stepper and level, beside the numpy/scipy reference.

    ``steppers`` defaults to every stepper the solver offers.  Returns
    ``{"machine": {...}, "results": {scene: [row, ...]}}``; each row has ``stepper``, ``level``,
    ``n_vertices``, ``median_ms``, ``min_ms``, ``p90_ms``, ``vertex_steps_per_s``,
    ``reference_median_ms``, ``ratio`` (reference / solver), ``growth_from_previous`` and
    ``reference_growth_from_previous`` (N → 4N, from the second level on), ``solve_iterations``.
    Progress lines go to ``stream`` (default stdout).  ``plots``: a folder for ``bench_step.png``.
    Rows from :data:`LARGE_LEVEL` (40962 vertices) on stop after ``large_budget_s`` of reference
    time (at least :data:`LARGE_MIN_REPEATS` pairs), so the level stays short; every level first runs
    :data:`WARMUP_STEPS` untimed steps.
    """
    stream = sys.stdout if stream is None else stream
    for name in scenes:
        if name not in VARIANTS and name != REGULATOR_SCENE and name not in WALL_SCENES:
            raise ValueError(f"unknown bench variant {name!r}: allowed are {', '.join(VARIANTS)}, "
                             f"{REGULATOR_SCENE}, {', '.join(WALL_SCENES)}")
    steppers = resolve_steppers(steppers)
    levels = [int(L) for L in levels]
    for L in levels:
        if not 0 <= L <= 6:
            raise ValueError(f"bench level {L} is invalid: allowed is an integer in [0, 6]")
    if int(repeats) < 1:
        raise ValueError(f"repeats = {repeats} is invalid: allowed is an integer >= 1")
    for label, val in (("budget_s", budget_s), ("large_budget_s", large_budget_s)):
        if not (isinstance(val, (int, float)) and np.isfinite(val) and val > 0):
            raise ValueError(f"{label} = {val!r} is invalid: allowed is a finite number of seconds > 0")
    tuned = steady_malloc()
    out = {"machine": {"python": platform.python_version(), "processor": platform.processor() or platform.machine(),
                       "numpy": np.__version__, "malloc_thresholds_raised": tuned,
                       "semi_implicit_dt_multiple": SEMI_IMPLICIT_DT_MULTIPLE},
           "results": {}}
    for name in scenes:
        rows = []
        for st in steppers:
            st_rows = []
            if (name == REGULATOR_SCENE or name in WALL_SCENES) and st != "explicit":
                continue
            for L in levels:
                if name in WALL_SCENES:
                    r = {"scene": name, "stepper": st, "level": L, **time_walls_pair(name, L, repeats, budget_s)}
                    st_rows.append(r)
                    if verbose:
                        print(f"{name:8s} {st:13s} N = {r['n_vertices']:6d}: {r['median_ms']:8.3f} ms/step "
                              f"(min {r['min_ms']:.3f}); friction scene {r['reference_median_ms']:8.3f} ms; "
                              f"wall overhead {100 * r['overhead']:+.1f} % (CPU time {100 * r['overhead_cpu']:+.1f} %, "
                              f"minima {100 * (1 / r['ratio_min'] - 1):+.1f} %; "
                              f"walls / friction ×{1 + r['overhead']:.3f}; budget {100 * WALL_BUDGET[name]:+.0f} % "
                              f"at 2562 vertices)", file=stream, flush=True)
                    continue
                if name == REGULATOR_SCENE:
                    r = {"scene": name, "stepper": st, "level": L, **time_regulator_pair(L, repeats, budget_s)}
                    st_rows.append(r)
                    if verbose:
                        print(f"{name:8s} {st:13s} N = {r['n_vertices']:6d}: {r['median_ms']:8.3f} ms/step "
                              f"(min {r['min_ms']:.3f}); friction scene {r['reference_median_ms']:8.3f} ms; "
                              f"regulator overhead {100 * r['overhead']:+.1f} % (CPU time {100 * r['overhead_cpu']:+.1f} %)",
                              file=stream, flush=True)
                    continue
                sim, ref = make_pair(name, L, st)
                kw = dict(budget_s=budget_s) if L < LARGE_LEVEL else \
                    dict(budget_s=large_budget_s, min_repeats=LARGE_MIN_REPEATS)
                r = {"scene": name, "stepper": st, "level": L, **time_pair(sim, ref, repeats, **kw)}
                if sim._viscous is not None:
                    r["viscous_ordering"] = sim._viscous.ordering
                    r["viscous_preconditioner"] = sim._velocity_solver.last_preconditioner
                st_rows.append(r)
                if verbose:
                    iters = (f", CG {r['solve_iterations']}/{r['reference_cg_iterations']} ({r['viscous_ordering']}, {r['viscous_preconditioner']})"
                             if "viscous_ordering" in r else "")
                    print(f"{name:8s} {st:13s} N = {r['n_vertices']:6d}: {r['median_ms']:8.3f} ms/step "
                          f"(min {r['min_ms']:.3f}, p90 {r['p90_ms']:.3f}), "
                          f"{r['vertex_steps_per_s'] / 1e6:6.2f} M vertex-steps/s; "
                          f"reference {r['reference_median_ms']:8.3f} ms, ratio x{r['ratio']:.2f} "
                          f"(minima x{r['ratio_min']:.2f}, CPU time x{r['ratio_cpu']:.2f}){iters}",
                          file=stream, flush=True)
            for a, b in zip(st_rows, st_rows[1:]):
                b["growth_from_previous"] = b["median_ms"] / a["median_ms"]
                b["reference_growth_from_previous"] = b["reference_median_ms"] / a["reference_median_ms"]
                if verbose:
                    print(f"{name:8s} {st:13s} cost {a['n_vertices']} -> {b['n_vertices']}: "
                          f"x{b['growth_from_previous']:.2f} (reference x{b['reference_growth_from_previous']:.2f})",
                          file=stream)
            rows.extend(st_rows)
        out["results"][name] = rows
    if plots:
        out["plots"] = [write_step_plot(out, plots)]
        if verbose:
            print(f"wrote {out['plots'][0]}", file=stream)
    return out


def step_table(result: dict) -> str:
    """The results as a markdown table (one row per scene, stepper and N)."""
    lines = ["| scene | stepper | N | cellenv ms/step (median / min) | vertex-steps/s | reference ms/step (median / min) "
             "| ratio: medians / minima / CPU-time medians (regulator and wall rows: the overhead over the "
             "friction scene, wall time / CPU time) | growth N→4N (cellenv / reference) |",
             "|---|---|---|---|---|---|---|---|"]
    for name, rows in result["results"].items():
        for r in rows:
            g = r.get("growth_from_previous")
            growth = "" if g is None else f"×{g:.2f} / ×{r['reference_growth_from_previous']:.2f}"
            ratio = (f"overhead {100 * r['overhead']:+.1f} % / {100 * r['overhead_cpu']:+.1f} %" if "overhead" in r
                     else f"×{r['ratio']:.2f} / ×{r['ratio_min']:.2f} / ×{r['ratio_cpu']:.2f}")
            lines.append(f"| {name} | {r['stepper']} | {r['n_vertices']} | {r['median_ms']:.3f} / {r['min_ms']:.3f} | "
                         f"{r['vertex_steps_per_s'] / 1e6:.2f} M | {r['reference_median_ms']:.3f} / {r['reference_min_ms']:.3f} "
                         f"| {ratio} | {growth} |")
    return "\n".join(lines)


def write_step_plot(result: dict, folder) -> str:
    """Thread-CPU ms per step vs N (log-log; wall ms for rows without CPU times), solver solid and
    reference dashed, legend beside the axes; returns the PNG path."""
    from pathlib import Path
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(9, 4.8))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    k = 0
    for name, rows in result["results"].items():
        for st in dict.fromkeys(r["stepper"] for r in rows):
            rr = [r for r in rows if r["stepper"] == st]
            n = [r["n_vertices"] for r in rr]
            c = colours[k % len(colours)]
            k += 1
            ax.loglog(n, [r.get("cpu_median_ms", r["median_ms"]) for r in rr], "o-", color=c,
                      label=f"{name} {st} (cellenv)")
            ax.loglog(n, [r.get("reference_cpu_median_ms", r["reference_median_ms"]) for r in rr], "s--",
                      color=c, alpha=0.6,
                      label=f"{name} {st} (numpy ref.)")
    ax.set_xlabel("vertices N")
    ax.set_ylabel("ms per step (median thread CPU)")
    ax.set_title("cellenv bench step")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    path = folder / "bench_step.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return str(path)
