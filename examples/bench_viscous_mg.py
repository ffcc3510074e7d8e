"""Viscous solve: icosphere multigrid ("mg") against block SSOR ("ssor"), interleaved in one process.

python examples/bench_viscous_mg.py [--levels 4 5 6] [--steps 20] [--xi 0.5]

Per level: radius 10, eta_s = zeta_s = 1, b = A_i × (a quadratic polynomial of x/R), the positions
scaled radially by 1 + 1e-4·N(0,1) per vertex every step, each solve warm-started from
2 v^{n-1} − v^{n-2} of its own previous solves; the two solvers see the same geometry and rhs each
step, in alternating order.  Prints median thread CPU ms (assemble + solve) and CG iterations,
and the largest velocity difference relative to max |v|.

python examples/bench_viscous_mg.py --simulation [--levels 3 4 5 6] [--steps 100]

The viscous explicit step as users run it (``solver.preset("migration", eta_s=1, zeta_s=1)``,
default solver): two simulations, one warm-starting every velocity solve from the linear
extrapolation ``2 v^{n-1} − v^{n-2}`` and one from the default cubic one
(``dissipation.WARM_START_ORDER``), stepped alternately after 5 warm-up steps (1 at 40962 vertices,
where ``--steps`` is cut to a twelfth, at least 3).  Prints median thread CPU ms per step, the growth
from the previous level, mean CG iterations per step and the largest position difference.
"""
import argparse
import time

import numpy as np

from solver.mesh.mesh import icosphere
from solver.physics.dissipation import VelocitySolver, ViscousOperator


def _simulation(level: int, warm_start_order: int):
    import solver
    sc = solver.preset("migration", level=level, eta_s=1.0, zeta_s=1.0)
    if level >= 6:        # dt from the friction-only estimate (as cellenv bench step): no power iteration
        est = solver.Simulation(sc.replace(eta_s=0.0, zeta_s=0.0)).dt_stability
        sim = solver.Simulation(sc.replace(dt=sc.dt_safety * est), check_stability=False)
    else:
        sim = solver.Simulation(sc)
    sim._warm_start_order = warm_start_order
    return sim


def bench_simulation(levels, steps):
    """Interleaved viscous explicit steps, linear against the default warm start (module docstring)."""
    from solver.physics.dissipation import WARM_START_ORDER
    prev = {}
    for lev in levels:
        sims = {"linear": _simulation(lev, 2), f"order {WARM_START_ORDER}": _simulation(lev, WARM_START_ORDER)}
        for s in sims.values():
            s.step(1 if lev >= 6 else 5)
        cpu = {k: [] for k in sims}
        its = {k: [] for k in sims}
        names = list(sims)
        for r in range(steps if lev < 6 else max(3, steps // 12)):
            for k in (names if r % 2 == 0 else names[::-1]):
                c0 = time.thread_time()
                sims[k].step(1)
                cpu[k].append(1e3 * (time.thread_time() - c0))
                its[k].append(sims[k].last_solve_iterations)
        line = f"N={sims[names[0]].mesh.n_vertices:6d}"
        for k in names:
            ms = float(np.median(cpu[k]))
            grow = f" (x{ms / prev[k]:.2f})" if k in prev else ""
            prev[k] = ms
            line += f"  {k}: {ms:8.2f} ms{grow} {np.mean(its[k]):5.1f} it ({sims[k]._velocity_solver.last_preconditioner})"
        dx = np.abs(np.asarray(sims[names[0]].vertices) - np.asarray(sims[names[1]].vertices)).max()
        print(line + f"  linear/{names[1]} = {np.median(cpu[names[0]]) / np.median(cpu[names[1]]):.2f}"
              f"  max|dx| = {dx:.1e}", flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--levels", type=int, nargs="+", default=None)
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--xi", type=float, default=0.5)
    ap.add_argument("--simulation", action="store_true",
                    help="time the viscous migration step, linear vs default warm start (docstring)")
    a = ap.parse_args()
    if a.simulation:
        bench_simulation(a.levels or [3, 4, 5, 6], a.steps or 100)
        return
    a.levels = a.levels or [4, 5, 6]
    a.steps = a.steps or 20
    for lev in a.levels:
        mesh = icosphere(lev, 10.0)
        rng = np.random.default_rng(lev)
        op = ViscousOperator(mesh.topology, 1.0, 1.0)
        solvers = {k: VelocitySolver(op, preconditioner=k) for k in ("ssor", "mg")}
        hist = {k: [None, None] for k in solvers}
        times = {k: [] for k in solvers}
        iters = {k: [] for k in solvers}
        x0 = mesh.vertices.copy()
        coef = rng.normal(size=(3, 10))
        dv = 0.0
        gauge = None if a.xi > 0 else "rigid"
        for step in range(a.steps + 2):
            x = x0 * (1.0 + 1e-4 * rng.normal(size=(x0.shape[0], 1)))
            u = x / 10.0
            mono = np.stack([np.ones(len(u)), u[:, 0], u[:, 1], u[:, 2], u[:, 0] ** 2, u[:, 1] ** 2,
                             u[:, 2] ** 2, u[:, 0] * u[:, 1], u[:, 1] * u[:, 2], u[:, 0] * u[:, 2]], 1)
            order = list(solvers) if step % 2 == 0 else list(solvers)[::-1]
            res = {}
            for k in order:
                t0 = time.thread_time()
                op.assemble_from_vertices(x)
                A = op.vertex_areas()
                b = A[:, None] * (mono @ coef.T)
                h = hist[k]
                w = None if h[0] is None else (h[0] if h[1] is None else 2 * h[0] - h[1])
                r = solvers[k].solve(b, a.xi * A, w, areas=A, gauge=gauge, positions=x)
                t1 = time.thread_time()
                assert r.converged, (k, r.iterations, r.rel_residual)
                h[1], h[0] = h[0], r.v.copy()
                res[k] = r.v
                if step >= 2:
                    times[k].append(1e3 * (t1 - t0))
                    iters[k].append(r.iterations)
            dv = max(dv, np.abs(res["mg"] - res["ssor"]).max() / np.abs(res["ssor"]).max())
        ms = {k: np.median(v) for k, v in times.items()}
        print(f"N={mesh.n_vertices:6d} xi={a.xi:g}: ssor {ms['ssor']:8.2f} ms ({np.median(iters['ssor']):.0f} it)"
              f"  mg {ms['mg']:8.2f} ms ({np.median(iters['mg']):.0f} it)  ssor/mg = {ms['ssor'] / ms['mg']:.2f}"
              f"  max|dv|/max|v| = {dv:.1e}", flush=True)


if __name__ == "__main__":
    main()
