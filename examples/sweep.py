"""Sweep Γ₁ × ζ_s of the migration scene: centroid speed against the closed form, in parallel.

    python examples/sweep.py                                  # 3 × 3 grid, 2 local processes
    python examples/sweep.py --gamma1 0.1 0.2 0.4 0.8 --zeta-s 0 0.5 2 8 --t-end 10 --workers 2
    python examples/sweep.py --dask local --workers 2         # the same tasks on an in-process LocalCluster
    python examples/sweep.py --dask tcp://scheduler:8786      # ... on a running Dask cluster

Each grid point is one short run of the ``migration`` preset (R = 10, Γ₀ = 1, κ = 1, ξ = 0.5,
ALE mesh motion) with Γ = Γ₀ − Γ₁ p̂·r̂ and dilatational viscosity ζ_s, for ``--t-end`` τ.  The
task, :func:`run_point`, measures the volume-centroid speed along p̂ [l/τ] and its relative
error against 2Γ₁R/(ξR² + 6ζ_s) (``solver.validation.analytic.migration_speed``), and the angle [deg]
between the displacement and p̂ (p̂ is off every mirror plane of the icosphere, so that angle
can be non-zero).

The same task function runs locally (``concurrent.futures.ProcessPoolExecutor``, ``--workers``
processes) or on Dask (``distributed.Client``; ``pip install "dask[distributed]"`` or
``pip install -e ".[cluster]"``).  The solver is deterministic, so both give bitwise the same
numbers.  BLAS/OpenMP threads are limited to 1 per worker: locally and on ``--dask local`` this
script sets it; on an external cluster start the workers with ``OPENBLAS_NUM_THREADS=1
OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 dask worker ADDRESS --nthreads 1`` (the workers need this
package installed).

Writes ``OUT/sweep.json`` (settings and one row per point), ``OUT/sweep.png`` (heat map of the
relative error, speed against Γ₁ per ζ_s) and prints a table.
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

#: polarity direction, off the icosphere's mirror planes (as in ``cellenv validate migration``)
POLARITY = (0.48, 0.6, 0.64)
#: the numbers a task returns; all deterministic (no wall-clock times), so runs can be compared bitwise
RESULT_KEYS = ("gamma1", "zeta_s", "level", "t_end", "n_vertices", "dt", "steps", "time", "speed", "expected",
               "rel_error", "direction_error_deg", "volume_drift")


def _limit_threads() -> None:
    for var in THREAD_VARS:
        os.environ.setdefault(var, "1")


def make_scene(gamma1: float, zeta_s: float, level: int):
    """The sweep's scene at one grid point (raises ValueError naming a bad field)."""
    import solver
    return solver.preset("migration", level=int(level), gamma1=float(gamma1), zeta_s=float(zeta_s),
                         polarity=POLARITY)


def run_point(gamma1: float, zeta_s: float, t_end: float, level: int = 3) -> dict:
    """One grid point: run the migration scene for ``t_end`` τ; return the numbers of :data:`RESULT_KEYS`.

    speed [l/τ] = (c(t) − c(0))·p̂ / t of the volume centroid c; rel_error = speed/expected − 1;
    direction_error_deg: angle between c(t) − c(0) and p̂; volume_drift: |V(t)/V(0) − 1|.
    """
    _limit_threads()
    import solver
    from solver.validation.analytic import migration_speed
    scene = make_scene(gamma1, zeta_s, level)
    sim = solver.Simulation(scene)
    d0 = sim.diagnostics()
    c0, v0 = np.array(d0["centroid"]), float(d0["volume"])
    sim.run(t_end=float(t_end))
    d = sim.diagnostics()
    disp = np.array(d["centroid"]) - c0
    p = np.asarray(POLARITY, dtype=float) / np.linalg.norm(POLARITY)
    speed = float(disp @ p) / sim.time
    expected = migration_speed(scene.gamma1, scene.xi, scene.radius, scene.zeta_s)
    angle = float(np.degrees(np.arctan2(np.linalg.norm(np.cross(disp, p)), float(disp @ p))))
    return {"gamma1": float(gamma1), "zeta_s": float(zeta_s), "level": int(level), "t_end": float(t_end),
            "n_vertices": int(sim.mesh.n_vertices), "dt": float(sim.dt), "steps": int(sim.step_count),
            "time": float(sim.time), "speed": speed, "expected": float(expected),
            "rel_error": speed / expected - 1.0, "direction_error_deg": angle,
            "volume_drift": abs(float(d["volume"]) / v0 - 1.0)}


def _call(args):
    return run_point(*args)


def run_local(tasks, workers: int) -> list[dict]:
    """The tasks on ``workers`` local processes (stdlib); results in task order."""
    from concurrent.futures import ProcessPoolExecutor
    if workers == 1:
        return [run_point(*t) for t in tasks]
    with ProcessPoolExecutor(max_workers=workers, initializer=_limit_threads) as ex:
        return list(ex.map(_call, tasks))


def run_dask(tasks, address: str, workers: int) -> tuple[list[dict], str]:
    """The same tasks on Dask: ``address`` = ``local`` (a LocalCluster of ``workers`` one-thread
    processes started here) or a scheduler address; results in task order, and a description."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise SystemExit('sweep.py: --dask needs dask.distributed: pip install "dask[distributed]"') from None
    cluster = None
    if address == "local":
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                               env={v: "1" for v in THREAD_VARS})
        client = Client(cluster)
        where = f"dask LocalCluster, {workers} worker processes"
    else:
        client = Client(address, timeout=30)
        where = f"dask cluster {address} ({len(client.scheduler_info()['workers'])} workers)"
    try:
        futures = client.map(run_point, *zip(*tasks), pure=False)
        return client.gather(futures), where
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def plot(rows, gammas, zetas, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    err = np.array([[next(r["rel_error"] for r in rows if r["gamma1"] == g and r["zeta_s"] == z) for g in gammas]
                    for z in zetas])
    fig, (a0, a1) = plt.subplots(1, 2, figsize=(10, 4))
    im = a0.imshow(100 * err, origin="lower", aspect="auto", cmap="coolwarm",
                   vmin=-100 * np.abs(err).max(), vmax=100 * np.abs(err).max())
    a0.set_xticks(range(len(gammas)), [f"{g:g}" for g in gammas])
    a0.set_yticks(range(len(zetas)), [f"{z:g}" for z in zetas])
    for i in range(len(zetas)):
        for j in range(len(gammas)):
            a0.text(j, i, f"{100 * err[i, j]:.2f}", ha="center", va="center", fontsize=8)
    a0.set_xlabel("Γ₁")
    a0.set_ylabel("ζ_s")
    a0.set_title("relative speed error [%] vs 2Γ₁R/(ξR² + 6ζ_s)", fontsize=9)
    fig.colorbar(im, ax=a0)
    gg = np.linspace(0, max(gammas) * 1.05, 50)
    r0 = rows[0]
    from solver.validation.analytic import migration_speed
    for k, z in enumerate(zetas):
        sp = [next(r["speed"] for r in rows if r["gamma1"] == g and r["zeta_s"] == z) for g in gammas]
        a1.plot(gammas, sp, "o", color=f"C{k}", label=f"ζ_s = {z:g}")
        sc = make_scene(1.0, z, r0["level"])
        a1.plot(gg, [migration_speed(g, sc.xi, sc.radius, z) for g in gg], "-", color=f"C{k}", lw=0.8)
    a1.set_xlabel("Γ₁")
    a1.set_ylabel("centroid speed [l/τ]")
    a1.set_title(f"simulated (dots), closed form (lines); {r0['n_vertices']} vertices, {r0['t_end']:g} τ",
                 fontsize=9)
    a1.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _positive_int(name):
    def parse(v):
        try:
            n = int(v)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} {v!r} is invalid: allowed is an integer >= 1") from None
        if n < 1:
            raise argparse.ArgumentTypeError(f"{name} {v!r} is invalid: allowed is an integer >= 1")
        return n
    return parse


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--gamma1", type=float, nargs="+", default=[0.2, 0.4, 0.8], help="Γ₁ values (default 0.2 0.4 0.8)")
    p.add_argument("--zeta-s", type=float, nargs="+", default=[0.0, 1.0, 4.0], help="ζ_s values (default 0 1 4)")
    p.add_argument("--t-end", type=float, default=5.0, help="simulated time per point [τ] (default 5)")
    p.add_argument("--level", type=int, default=3, help="icosphere level (default 3: 642 vertices)")
    p.add_argument("--workers", type=_positive_int("--workers"), default=2, help="worker processes (default 2)")
    p.add_argument("--dask", metavar="ADDRESS", help="run on Dask: a scheduler address, or 'local' for a LocalCluster")
    p.add_argument("--out", default="runs/sweep", metavar="DIR", help="output folder (default runs/sweep)")
    p.add_argument("--json", action="store_true", help="print the rows as JSON instead of the table")
    a = p.parse_args(argv)
    if not (math.isfinite(a.t_end) and a.t_end > 0):
        p.error(f"--t-end {a.t_end} is invalid: allowed is a finite time > 0")
    gammas, zetas = list(dict.fromkeys(a.gamma1)), list(dict.fromkeys(a.zeta_s))
    try:                                          # bad values fail here, not inside a worker
        for g in gammas:
            for z in zetas:
                make_scene(g, z, a.level)
                if g <= 0:
                    raise ValueError(f"gamma1 = {g} is invalid: allowed is a value > 0 (the cell must migrate)")
    except ValueError as e:
        p.error(str(e))
    tasks = [(g, z, a.t_end, a.level) for z in zetas for g in gammas]
    t0 = time.perf_counter()
    if a.dask:
        rows, where = run_dask(tasks, a.dask, a.workers)
    else:
        rows, where = run_local(tasks, a.workers), f"local, {a.workers} processes"
    wall = time.perf_counter() - t0
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    doc = {"settings": {"gamma1": gammas, "zeta_s": zetas, "t_end": a.t_end, "level": a.level,
                        "polarity": POLARITY, "executor": where}, "wall_seconds": wall, "rows": rows}
    (out / "sweep.json").write_text(json.dumps(doc, indent=2))
    plot(rows, gammas, zetas, out / "sweep.png")
    if a.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"{len(rows)} points, {rows[0]['n_vertices']} vertices, {a.t_end:g} τ each; {where}; {wall:.1f} s")
    print(f"{'Γ₁':>6} {'ζ_s':>6} {'speed':>10} {'closed form':>11} {'rel. error':>11} {'direction':>10} {'ΔV/V':>9}")
    for r in rows:
        print(f"{r['gamma1']:6g} {r['zeta_s']:6g} {r['speed']:10.6f} {r['expected']:11.6f} {r['rel_error']:+11.2e} "
              f"{r['direction_error_deg']:9.1e}° {r['volume_drift']:9.1e}")
    worst = max(abs(r["rel_error"]) for r in rows)
    print(f"largest |relative error| {worst:.2e}; wrote {out / 'sweep.json'}, {out / 'sweep.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
