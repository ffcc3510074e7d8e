"""Scale row of solver.Population: time per shared step per cell for k cells in contact.

k cells of one icosphere level (default 3: 642 vertices) on a cubic lattice at spacing 2.04 R
(every neighbour within the contact range δ = 0.1 R, adhesion W = 0.3 Γ₀), stepped in the same
process in interleaved rounds; prints the median per-cell time of each k and its ratio to the
smallest k.  Run under load, the absolute numbers move; the ratios are the figure.

    python examples/bench_population.py                     # k = 1, 8, 64 at level 3
    python examples/bench_population.py --cells 1 8 --level 2 --rounds 2 --steps 5 --json
"""
from __future__ import annotations

import argparse
import itertools
import json
import time

import numpy as np

import solver


def lattice(k: int, spacing: float) -> np.ndarray:
    m = int(np.ceil(k ** (1 / 3) - 1e-9))
    return np.array(list(itertools.product(range(m), repeat=3)), float)[:k] * spacing


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cells", type=int, nargs="+", default=[1, 8, 64], help="population sizes k")
    ap.add_argument("--level", type=int, default=3, help="icosphere level of every cell (3: 642 vertices)")
    ap.add_argument("--rounds", type=int, default=4, help="interleaved timing rounds")
    ap.add_argument("--steps", type=int, default=40, help="steps per round (k >= 64: a fifth of it, at least 2)")
    ap.add_argument("--json", action="store_true", help="print the rows as JSON")
    a = ap.parse_args(argv)
    scene = solver.Scene(level=a.level, radius=1.0, kappa=0.01, gamma1=0.0, mesh_motion="ale")
    pops = {}
    for k in a.cells:
        pops[k] = solver.Population(scene, lattice(k, 2.04), cell_adhesion=0.3, cell_range=0.1)
        pops[k].step(2)                                     # compile and warm up
    times = {k: [] for k in pops}
    for _ in range(a.rounds):
        for k, pop in pops.items():
            n = a.steps if k < 64 else max(2, a.steps // 5)
            t = time.perf_counter()
            pop.step(n)
            times[k].append((time.perf_counter() - t) / n / k)
    base = float(np.median(times[min(pops)]))
    rows = []
    for k, pop in pops.items():
        med = float(np.median(times[k]))
        rows.append({"cells": k, "vertices_per_cell": int(pop.cells[0].vertices.shape[0]),
                     "ms_per_step_per_cell": 1e3 * med, "ratio": med / base,
                     "contact_pairs": int(len(pop.field.state().records[0])),
                     "verlet_rebuilds": int(pop.field.verlet_builds), "steps": int(pop.step_count),
                     "inside": int(pop.interpenetrations().sum())})
    if a.json:
        print(json.dumps(rows))
    else:
        for r in rows:
            print(f"{r['cells']:4d} cells x {r['vertices_per_cell']} vertices: {r['ms_per_step_per_cell']:.2f} ms/step/cell "
                  f"({r['ratio']:.2f}x), {r['contact_pairs']} contact pairs, {r['verlet_rebuilds']} Verlet rebuilds "
                  f"in {r['steps']} steps, {r['inside']} vertices inside another cell")


if __name__ == "__main__":
    main()
