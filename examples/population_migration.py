"""Collective migration: the speed of an adhering cluster of k polarized cells against k and W.

    python examples/population_migration.py                           # k = 1, 2, 4, 7; W = 0.1, 0.3, 0.6
    python examples/population_migration.py --out docs --workers 1    # regenerates docs/many-cells-migration.png
    python examples/population_migration.py --cells 1 2 --adhesion 0.3 --level 1 --t-end 0.2 --t-settle 0.1
    python examples/population_migration.py --dask local --workers 2  # the same tasks on a Dask LocalCluster

Each task is one cluster of the ``cluster`` population preset (cells of radius R = 1, Γ₀ = 1, ξ = 0.5,
κ = 0.005, ALE; each with the polarized tension Γ = Γ₀ − Γ₁ p̂·r̂, p̂ = x̂) with k cells packed
hexagonally in a plane (solver.population_presets.hexagonal_cluster: a pair, a rhombus, a hexagon
around a centre) a barrier's rest distance apart, adhering with W.  :func:`run_cluster` returns the
speed of the cluster's mean centroid along x̂ between ``--t-settle`` and ``--t-end`` [l/τ], its ratio
to the lone cell's closed form 2Γ₁R/(ξR² + 6ζ_s), the spread of the cells' own speeds, the contact
area per cell and the counts of vertices inside another cell and of crossing edges (0).

The tasks run in this process (``--workers 1``), on local processes (``concurrent.futures``), or on
Dask (``--dask local`` or a scheduler address; ``pip install -e ".[cluster]"``), one BLAS thread per
worker; the solver is deterministic, so every backend gives the same numbers.  Writes
``OUT/population-migration.json`` and ``OUT/many-cells-migration.png`` (default OUT: runs/migration).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

THREAD_VARS = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS")
for _var in THREAD_VARS:
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402


def _limit_threads() -> None:
    for var in THREAD_VARS:
        os.environ.setdefault(var, "1")


def cluster_preset(k: int, adhesion: float, level: int = 3, gamma1: float | None = None):
    """The ``cluster`` preset with k cells (hexagonal packing), adhesion W and icosphere ``level``."""
    import solver
    from solver.population_presets import hexagonal_cluster
    base = solver.population_preset("cluster")
    scene = base.scenes[0].replace(level=int(level), **({} if gamma1 is None else {"gamma1": float(gamma1)}))
    spacing = 2.0 + 0.6 * base.cell_range
    return base.replace(scenes=(scene,), centers=hexagonal_cluster(int(k), spacing), cell_adhesion=float(adhesion))


def run_cluster(k: int, adhesion: float, t_end: float, t_settle: float, level: int = 3) -> dict:
    """One cluster: run to ``t_end`` τ; the speed of the mean centroid along x̂ over [t_settle, t_end]."""
    _limit_threads()
    from solver.validation.analytic import migration_speed
    p = cluster_preset(k, adhesion, level)
    pop = p.build()
    s = p.scenes[0]
    pop.run(t_end=float(t_settle))
    c0, t0 = pop.centroids.copy(), pop.time
    pop.run(t_end=float(t_end))
    v = (pop.centroids - c0)[:, 0] / (pop.time - t0)
    area = sum(pop.contact_area(i, j) for i in range(k) for j in range(i + 1, k))
    lone = migration_speed(s.gamma1, s.xi, s.radius, s.zeta_s)
    return {"k": int(k), "adhesion": float(adhesion), "level": int(level), "n_vertices": int(pop.cells[0].mesh.n_vertices),
            "t_settle": float(t_settle), "t_end": float(pop.time), "steps": int(pop.step_count),
            "speed": float(v.mean()), "speed_spread": float(v.max() - v.min()), "lone_speed": float(lone),
            "ratio": float(v.mean() / lone), "contact_area_per_cell": float(2 * area / k),
            "inside": int(pop.interpenetrations().sum()), "crossings": int(pop.edge_crossings().sum())}


def _call(args):
    return run_cluster(*args)


def run_tasks(tasks, workers: int, dask: str | None = None) -> tuple[list[dict], str]:
    """The tasks in order: in this process (workers = 1), on local processes, or on Dask."""
    if dask:
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise SystemExit('population_migration.py: --dask needs dask.distributed: pip install "dask[distributed]"') \
                from None
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                               env={v: "1" for v in THREAD_VARS}) if dask == "local" else None
        client = Client(cluster) if cluster is not None else Client(dask, timeout=30)
        try:
            return client.gather(client.map(run_cluster, *zip(*tasks), pure=False)), f"dask {dask}"
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    if workers == 1:
        return [run_cluster(*t) for t in tasks], "this process"
    from concurrent.futures import ProcessPoolExecutor
    with ProcessPoolExecutor(max_workers=workers, initializer=_limit_threads) as ex:
        return list(ex.map(_call, tasks)), f"local, {workers} processes"


def plot(rows, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    ks = sorted({r["k"] for r in rows})
    ws = sorted({r["adhesion"] for r in rows})
    fig, (a0, a1) = plt.subplots(1, 2, figsize=(10, 4))
    for j, w in enumerate(ws):
        pts = sorted((r["k"], r["ratio"]) for r in rows if r["adhesion"] == w)
        a0.plot(*zip(*pts), "o-", color=f"C{j}", label=f"W = {w:g} Γ₀")
    a0.axhline(1.0, color="k", lw=0.8, ls="--", label="lone cell, closed form")
    a0.set_xlabel("cells in the cluster k")
    a0.set_ylabel("cluster speed / lone-cell speed 2Γ₁R/(ξR²)")
    a0.set_xticks(ks)
    a0.legend(fontsize=8)
    for j, k in enumerate(ks):
        pts = sorted((r["adhesion"], r["ratio"]) for r in rows if r["k"] == k)
        a1.plot(*zip(*pts), "s-", color=f"C{j + 3}", label=f"k = {k}")
    a1.axhline(1.0, color="k", lw=0.8, ls="--")
    a1.set_xlabel("cell–cell adhesion W [Γ₀]")
    a1.set_ylabel("cluster speed / lone-cell speed")
    a1.legend(fontsize=8)
    r0 = rows[0]
    fig.suptitle(f"Polarized clusters (Γ₁ = {cluster_preset(1, 0.0).scenes[0].gamma1:g}, {r0['n_vertices']} vertices "
                 f"per cell): speed over t = {r0['t_settle']:g}–{r0['t_end']:.3g} τ", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, nargs="+", default=[1, 2, 4, 7], help="cluster sizes k (1..19)")
    ap.add_argument("--adhesion", type=float, nargs="+", default=[0.1, 0.3, 0.6], help="adhesion energies W [Γ₀]")
    ap.add_argument("--level", type=int, default=3, help="icosphere level of every cell (3: 642 vertices)")
    ap.add_argument("--t-end", type=float, default=1.5, help="simulated time per cluster [τ]")
    ap.add_argument("--t-settle", type=float, default=0.5, help="time before the speed is measured [τ]")
    ap.add_argument("--workers", type=int, default=1, help="worker processes (1: this process)")
    ap.add_argument("--dask", metavar="ADDRESS", help="run on Dask: a scheduler address, or 'local'")
    ap.add_argument("--out", default="runs/migration", metavar="DIR", help="output folder")
    a = ap.parse_args(argv)
    if not (math.isfinite(a.t_end) and math.isfinite(a.t_settle) and 0 <= a.t_settle < a.t_end):
        ap.error(f"--t-settle {a.t_settle} / --t-end {a.t_end}: allowed are finite times 0 <= t_settle < t_end")
    if a.workers < 1:
        ap.error(f"--workers {a.workers} is invalid: allowed is an integer >= 1")
    try:                                    # bad values fail here, not inside a worker
        for k in a.cells:
            for w in a.adhesion:
                cluster_preset(k, w, a.level)
    except (ValueError, TypeError) as e:
        ap.error(str(e))
    ks = list(dict.fromkeys(a.cells))
    # a lone cell has no contact: one run serves every W
    tasks = [(k, w, a.t_end, a.t_settle, a.level) for w in dict.fromkeys(a.adhesion) for k in ks
             if k > 1 or w == a.adhesion[0]]
    t0 = time.perf_counter()
    rows, where = run_tasks(tasks, a.workers, a.dask)
    wall = time.perf_counter() - t0
    lone = [r for r in rows if r["k"] == 1]
    rows += [dict(r, adhesion=w) for r in lone for w in dict.fromkeys(a.adhesion) if w != r["adhesion"]]
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "population-migration.json").write_text(json.dumps({"executor": where, "wall_seconds": wall,
                                                                "rows": rows}, indent=2))
    plot(rows, out / "many-cells-migration.png")
    print(f"{len(tasks)} clusters; {where}; {wall:.1f} s")
    print(f"{'k':>3} {'W':>5} {'speed':>9} {'/lone':>7} {'spread':>9} {'A_c/cell':>9} {'inside':>6} {'cross':>5}")
    for r in sorted(rows, key=lambda r: (r["adhesion"], r["k"])):
        print(f"{r['k']:3d} {r['adhesion']:5g} {r['speed']:9.5f} {r['ratio']:7.4f} {r['speed_spread']:9.2e} "
              f"{r['contact_area_per_cell']:9.4f} {r['inside']:6d} {r['crossings']:5d}")
    print(f"wrote {out / 'population-migration.json'}, {out / 'many-cells-migration.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
