"""``cellenv bench population``: time per shared step per cell of k cells in contact.

k cells of one icosphere level (default 3: 642 vertices; radius R) on a cubic lattice at spacing
2.04 R (every neighbour within the contact range δ = 0.1 R, adhesion W = 0.3 Γ₀), stepped in the
same process in interleaved rounds; each row gives the median per-cell time of its k and its ratio
to the smallest k's.  With ``t_end`` each population instead runs for that simulated time once,
timed whole (the long-run figure: steps, wall time and this process's CPU time, which a busy
machine inflates less, vertices inside another cell at the end).
"""
from __future__ import annotations

import itertools
import sys
import time

import numpy as np


def lattice(k: int, spacing: float) -> np.ndarray:
    """(k, 3) centres: the first k points of the smallest cubic lattice holding k, at ``spacing``."""
    m = int(np.ceil(k ** (1 / 3) - 1e-9))
    return np.array(list(itertools.product(range(m), repeat=3)), float)[:k] * spacing


def _check(cells, level, rounds, steps, radius, t_end):
    bad = [k for k in cells if not (isinstance(k, int) and k >= 1)]
    if not cells or bad:
        raise ValueError(f"cells = {cells!r} is invalid: allowed are integers >= 1")
    if not (isinstance(level, int) and 0 <= level <= 6):
        raise ValueError(f"level = {level!r} is invalid: allowed is an integer in 0..6")
    if rounds < 1 or steps < 1:
        raise ValueError(f"rounds = {rounds!r}, steps = {steps!r}: allowed are integers >= 1")
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"radius = {radius!r} is invalid: allowed is a finite number > 0")
    if t_end is not None and not (np.isfinite(t_end) and t_end > 0):
        raise ValueError(f"t_end = {t_end!r} is invalid: allowed is a finite time > 0")


def bench_population(cells=(1, 8, 64), level=3, rounds=4, steps=40, radius=1.0, t_end=None, stream=None) -> dict:
    """The rows (module docstring): per k, ``ms_per_step_per_cell``, ``ratio``, ``contact_pairs``,
    ``verlet_rebuilds``, ``steps``, ``inside`` (vertices inside another cell: 0); with ``t_end`` also
    ``wall_s``, ``cpu_s`` (process time) and ``simulated``.  ``stream`` gets progress lines."""
    import solver
    cells = [int(k) if isinstance(k, (int, np.integer)) else k for k in cells]
    _check(cells, level, rounds, steps, radius, t_end)
    R = float(radius)
    kappa = 0.01 * R * R                 # the same √(κ/Γ₀)/R at every radius
    scene = solver.Scene(level=level, radius=R, kappa=kappa, gamma1=0.0, mesh_motion="ale")
    pops = {}
    for k in dict.fromkeys(cells):
        pops[k] = solver.Population(scene, lattice(k, 2.04 * R), cell_adhesion=0.3, cell_range=0.1 * R)
        pops[k].step(2)                                   # compile and warm up
    times, wall, cpu = {k: [] for k in pops}, {}, {}
    if t_end is not None:
        for k, pop in pops.items():
            t, c = time.perf_counter(), time.process_time()
            pop.run(t_end=pop.time + float(t_end))
            wall[k], cpu[k] = time.perf_counter() - t, time.process_time() - c
            times[k].append(wall[k] / (pop.step_count - 2) / k)
            if stream is not None:
                print(f"k = {k}: {t_end:g} τ in {wall[k]:.1f} s ({pop.step_count - 2} steps)", file=stream, flush=True)
    else:
        for _ in range(rounds):
            for k, pop in pops.items():
                n = steps if k < 64 else max(2, steps // 5)
                t = time.perf_counter()
                pop.step(n)
                times[k].append((time.perf_counter() - t) / n / k)
    base = float(np.median(times[min(pops)]))
    rows = []
    for k, pop in pops.items():
        med = float(np.median(times[k]))
        row = {"cells": k, "vertices_per_cell": int(pop.cells[0].vertices.shape[0]), "ms_per_step_per_cell": 1e3 * med,
               "ratio": med / base, "contact_pairs": int(len(pop.field.state().records[0])),
               "verlet_rebuilds": int(pop.field.verlet_builds), "steps": int(pop.step_count),
               "inside": int(pop.interpenetrations().sum())}
        if t_end is not None:
            row.update(wall_s=wall[k], cpu_s=cpu[k], simulated=float(t_end), radius=R)
        rows.append(row)
    return {"rows": rows, "level": level, "radius": R, "t_end": t_end}


def population_table(result) -> str:
    out = []
    for r in result["rows"]:
        line = (f"{r['cells']:4d} cells x {r['vertices_per_cell']} vertices: {r['ms_per_step_per_cell']:.2f} ms/step/cell "
                f"({r['ratio']:.2f}x), {r['contact_pairs']} contact pairs, {r['verlet_rebuilds']} Verlet rebuilds "
                f"in {r['steps']} steps, {r['inside']} vertices inside another cell")
        if "wall_s" in r:
            line += (f"; {r['simulated']:g} τ (R = {r['radius']:g}) in {r['wall_s']:.1f} s wall, "
                     f"{r['cpu_s']:.1f} s CPU of this process")
        out.append(line)
    return "\n".join(out)


if __name__ == "__main__":                     # pragma: no cover
    print(population_table(bench_population(stream=sys.stderr)))
