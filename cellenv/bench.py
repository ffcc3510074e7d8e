"""``cellenv bench step``: wall time of one solver step, reported as medians and growth factors.

Set ``OPENBLAS_NUM_THREADS=1`` (the CLI does) — on a 2-core machine thread oversubscription
made sparse solves up to 50x slower.  Numbers are medians over ``repeats`` single steps after a
warm-up (JIT compilation excluded); compare ratios, not absolute times, across machines.
"""
from __future__ import annotations

import platform
import sys
import time

import numpy as np

import solver

VARIANTS = {
    "friction": dict(),                             # tension (polarized) + bending + osmotic, diagonal solve
    "viscous": dict(eta_s=1.0, zeta_s=1.0),         # the same plus Boussinesq–Scriven viscosity
}


def time_steps(scene, repeats: int, warmup: int = 20) -> dict:
    sim = solver.Simulation(scene)
    sim.step(warmup)
    times = np.empty(repeats)
    for k in range(repeats):
        t0 = time.perf_counter()
        sim.step(1)
        times[k] = time.perf_counter() - t0
    return {"n_vertices": sim.mesh.n_vertices, "median_ms": float(np.median(times) * 1e3),
            "min_ms": float(times.min() * 1e3), "p90_ms": float(np.quantile(times, 0.9) * 1e3),
            "solve_iterations": int(sim.last_solve_iterations)}


def bench_step(levels=(3, 4, 5), repeats=200, scenes=("friction", "viscous"), verbose=True, stream=None) -> dict:
    """Median ms per step for each variant and level, and the cost growth from N to 4N.

    Progress lines go to ``stream`` (default stdout)."""
    stream = sys.stdout if stream is None else stream
    out = {"machine": {"python": platform.python_version(), "processor": platform.processor() or platform.machine()},
           "results": {}}
    base = solver.preset("migration")
    for name in scenes:
        if name not in VARIANTS:
            raise ValueError(f"unknown bench variant {name!r}: allowed are {', '.join(VARIANTS)}")
        rows = []
        for L in levels:
            r = time_steps(base.replace(level=L, **VARIANTS[name]), repeats)
            rows.append(r)
            if verbose:
                print(f"{name:9s} N = {r['n_vertices']:6d}: median {r['median_ms']:.3f} ms/step "
                      f"(min {r['min_ms']:.3f}, p90 {r['p90_ms']:.3f})"
                      + (f", {r['solve_iterations']} CG iterations" if name == "viscous" else ""), file=stream, flush=True)
        for a, b in zip(rows, rows[1:]):
            b["growth_from_previous"] = b["median_ms"] / a["median_ms"]
            if verbose:
                print(f"{name:9s} cost {a['n_vertices']} -> {b['n_vertices']}: x{b['growth_from_previous']:.2f}",
                      file=stream)
        out["results"][name] = rows
    return out
