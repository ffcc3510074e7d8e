"""Semi-implicit step time over the explicit step's, with the lagged-factor and the Jacobi CG side by side.

    OPENBLAS_NUM_THREADS=1 python examples/bench_semi_implicit.py [--levels 3 4 5] [--multiples 10 100]

For each icosphere level, the friction scene (``solver.preset("migration")``) runs explicitly at its
default dt and semi-implicitly at each multiple of the explicit stability estimate, once with the
stabilizer's default preconditioner (the lagged sparse factor) and once with Jacobi; the simulations
are stepped one step at a time in turn (interleaved, one process), so machine load hits all alike.
Printed per row: median thread-CPU ms per step, the ratio to the explicit step's median, the median
(min–max) stabilizer CG iterations, and the factor builds during the timed steps.
"""
from __future__ import annotations

import argparse
import os
import time
import warnings

for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

from solver import Simulation, preset  # noqa: E402

STEPS = {2: 200, 3: 100, 4: 60, 5: 20, 6: 6}


def bench(level: int, multiples, steps: int | None = None, warmup: int = 3) -> list[dict]:
    """Rows of one level: explicit, then (multiple, preconditioner) for each semi-implicit simulation."""
    base = preset("migration", level=level)
    explicit = Simulation(base)
    limit = explicit.dt_stability
    sims = {("explicit", None): explicit}
    for k in multiples:
        for pc in ("factor", "jacobi"):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                sim = Simulation(base.replace(stepper="semi-implicit", dt=k * limit), check_stability=False)
            sim._stabilizer.preconditioner = pc
            sims[(k, pc)] = sim
    for sim in sims.values():
        sim.step(warmup)
    builds0 = {key: s._stabilizer.factor_builds for key, s in sims.items() if s._stabilizer is not None}
    times = {key: [] for key in sims}
    its = {key: [] for key in sims}
    for _ in range(steps or STEPS.get(level, 10)):
        for key, sim in sims.items():
            t0 = time.thread_time()
            sim.step(1)
            times[key].append(time.thread_time() - t0)
            if sim._stabilizer is not None:
                its[key].append(sim._stabilizer.last_iterations)
    ref = float(np.median(times[("explicit", None)]))
    rows = []
    for key, sim in sims.items():
        med = float(np.median(times[key]))
        row = {"n_vertices": sim.mesh.n_vertices, "multiple": key[0], "preconditioner": key[1],
               "cpu_median_ms": med * 1e3, "ratio": med / ref}
        if its[key]:
            row.update(iterations=float(np.median(its[key])), iterations_min=min(its[key]),
                       iterations_max=max(its[key]),
                       factor_builds=sim._stabilizer.factor_builds - builds0[key])
        rows.append(row)
    return rows


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--levels", type=int, nargs="+", default=[3, 4, 5])
    p.add_argument("--multiples", type=float, nargs="+", default=[10.0, 100.0],
                   help="semi-implicit dt as multiples of the explicit stability estimate")
    p.add_argument("--steps", type=int, default=None, help="timed steps per simulation (default by level)")
    a = p.parse_args(argv)
    for level in a.levels:
        for r in bench(level, a.multiples, a.steps):
            if r["preconditioner"] is None:
                print(f"N = {r['n_vertices']:6d}  explicit               {r['cpu_median_ms']:8.3f} ms/step")
                continue
            print(f"N = {r['n_vertices']:6d}  {r['multiple']:5g}x  {r['preconditioner']:7s}  "
                  f"{r['cpu_median_ms']:8.3f} ms/step  x{r['ratio']:5.2f} the explicit step  "
                  f"CG {r['iterations']:.0f} ({r['iterations_min']}-{r['iterations_max']}) it, "
                  f"{r['factor_builds']} factor builds", flush=True)


if __name__ == "__main__":
    main()
