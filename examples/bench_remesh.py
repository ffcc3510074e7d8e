"""Cost of one remesh pass at 642 / 2562 / 10242 vertices, in ms and in force evaluations.

For each icosphere level (R = 10, l_d = the mean edge length) this times, single-threaded:

* ``force``     one force evaluation with its (diagonal) velocity solve, ``Simulation._velocity``:
                the unit the target "one pass at 2562 vertices ≤ 2 force evaluations" refers to;
* ``idle``      a pass on a healthy mesh where no operation fires (scans, relaxation, projection);
* ``dynamic``   a pass after the mesh was sheared tangentially by 0.1 l_d (what the displacement
                trigger lets accumulate) with a wavelength of ~14 l_d (≈ 4 % strain), so that
                splits, collapses and flips happen (~0.5–1 % of the edges) and the mesh is
                compacted and its topology rebuilt;
* ``sim``       ``Simulation.remesh()`` on such a mesh: the pass plus the rebuild of the force model
                and buffers and the cheap time-step estimate (the full power-iteration estimate,
                ``stability_limit``, is timed separately: it runs only when the cheap one drifts).

Usage: ``python examples/bench_remesh.py [--levels 3 4 5] [--repeats 30] [--json]``.
"""
from __future__ import annotations

import argparse
import json
import os
import time

for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

import solver  # noqa: E402
from solver.remesh.remesher import RemeshParams, Remesher  # noqa: E402


def _shear(X, amount, phase, l_d):
    """Tangential displacement of amplitude ``amount`` and wavelength ≈ 14 l_d (strain ≈ 4 %)."""
    r = X / np.linalg.norm(X, axis=1, keepdims=True)
    u = amount * np.sin((0.45 / l_d) * X[:, [1, 2, 0]] + phase)
    u -= (u * r).sum(axis=1, keepdims=True) * r
    return X + u


def _best(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), float(np.min(times))


def bench_level(level: int, repeats: int) -> dict:
    scene = solver.preset("shear", level=level, remesh=True)
    sim = solver.Simulation(scene)
    l_d = sim.l_d

    def force():
        sim._v = None
        sim._velocity()

    force()
    t_force = _best(force, 5 * repeats)[0]

    gamma = sim._remesh_gamma(None)
    rm = Remesher(RemeshParams(l_d=l_d), kappa=scene.kappa, pi0=sim.pi0, v_ref=sim.v_ref)
    res = rm.run(sim._x, sim.faces, sim.topology, gamma, measure=False)
    X, F, T = res.vertices, res.faces, res.topology
    rm.run(X, F, T, gamma, measure=False)
    t_idle = _best(lambda: rm.run(X, F, T, gamma, measure=False), repeats)[0]

    # dynamic passes: shear by 0.1 l_d, remesh, repeat (the mesh keeps evolving)
    times, ops, changed = [], [], 0
    x, f, t = X, F, T
    for k in range(repeats + 3):
        x = _shear(x, 0.1 * l_d, 0.37 * k, l_d)
        t0 = time.perf_counter()
        r = rm.run(x, f, t, gamma, measure=False)
        dt = time.perf_counter() - t0
        x, f, t = r.vertices, r.faces, r.topology
        if k >= 3:
            times.append(dt)
            ops.append(r.report.n_operations)
            changed += r.report.topology_changed
    t_dyn = float(np.median(times))

    # inside a simulation
    sim2 = solver.Simulation(scene, mesh=(X, F))
    sim_times = []
    for k in range(repeats):
        sim2._x[:] = _shear(sim2._x, 0.1 * l_d, 0.61 * k, l_d)
        sim2._geom = sim2._geometry(sim2._x, sim2._A, sim2._normals, check_flips=False)
        t0 = time.perf_counter()
        sim2.remesh()
        sim_times.append(time.perf_counter() - t0)
        sim2.velocities                          # completes the report (the next step's evaluation)
    t_sim = float(np.median(sim_times))
    t_full = _best(lambda: sim2.stability_limit(), 3)[1]
    n = sim.mesh.n_vertices
    return {"n_vertices": n, "force_ms": 1e3 * t_force, "idle_pass_ms": 1e3 * t_idle,
            "dynamic_pass_ms": 1e3 * t_dyn, "simulation_remesh_ms": 1e3 * t_sim,
            "idle_in_force_evals": t_idle / t_force, "dynamic_in_force_evals": t_dyn / t_force,
            "simulation_in_force_evals": t_sim / t_force, "ops_per_dynamic_pass": float(np.mean(ops)),
            "edges": int(T.n_edges), "full_stability_estimate_ms": 1e3 * t_full}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--levels", type=int, nargs="+", default=[3, 4, 5])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    rows = [bench_level(L, args.repeats) for L in args.levels]
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"{'N':>6} {'force':>8} {'idle pass':>16} {'dynamic pass':>18} {'Simulation.remesh':>20} "
          f"{'ops/pass':>9} {'full dt est.':>13}")
    for r in rows:
        print(f"{r['n_vertices']:>6} {r['force_ms']:>6.3f}ms {r['idle_pass_ms']:>7.3f}ms ({r['idle_in_force_evals']:.1f} FE)"
              f" {r['dynamic_pass_ms']:>7.3f}ms ({r['dynamic_in_force_evals']:.1f} FE)"
              f" {r['simulation_remesh_ms']:>8.3f}ms ({r['simulation_in_force_evals']:.1f} FE)"
              f" {r['ops_per_dynamic_pass']:>9.1f} {r['full_stability_estimate_ms']:>10.1f}ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
