"""A symmetric doublet relaxing towards Young–Dupré, cos φ = 1 − W/(2Γ) (docs/theory/many_cells.md §7).

Two cells of radius 1 (Γ₀ = 1, κ = 0.005, ALE) start a gap 0.6 δ apart; every 500 steps the script
prints the contact angle measured as in §7 (a sphere fitted to each cell's free vertices, the
distance of its centre to the mid-plane less half the gap), the cap radius, the doublet length
against 2ρ(1 + cos φ) + gap, the contact area and the count of vertices inside the other cell.

    python examples/population_doublet.py --adhesion 0.2 --level 4 --range 0.125 --t-end 4
"""
from __future__ import annotations

import argparse
import time

import numpy as np

import solver


def measure(pop, delta):
    c = pop.centroids
    e = (c[1] - c[0]) / np.linalg.norm(c[1] - c[0])
    m = c.mean(axis=0)
    st = pop.field.state()
    rp, rd = st.records[0], st.records[3]
    out = []
    for a in range(2):
        X = pop.cells[a].vertices
        o = st.offsets[a]
        mine = (rp >= o) & (rp < o + len(X))
        contact = np.zeros(len(X), bool)
        contact[rp[mine] - o] = True
        free = (~contact) & (np.abs((X - m) @ e) > 3 * delta)
        P = X[free]
        sol = np.linalg.lstsq(np.c_[2 * P, np.ones(len(P))], (P ** 2).sum(1), rcond=None)[0]
        centre, rho = sol[:3], float(np.sqrt(sol[3] + sol[:3] @ sol[:3]))
        gap = float(np.median(rd[mine])) if mine.any() else 0.0
        out.append(((abs((m - centre) @ e) - 0.5 * gap) / rho, rho, gap))
    z = np.concatenate([(pop.cells[a].vertices - m) @ e for a in range(2)])
    return out, float(z.max() - z.min())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--adhesion", type=float, default=0.2, help="W [Γ₀]")
    ap.add_argument("--level", type=int, default=3, help="icosphere level of both cells")
    ap.add_argument("--range", type=float, default=0.25, help="δ [R]")
    ap.add_argument("--t-end", type=float, default=4.0, help="simulated time [τ]")
    ap.add_argument("--every", type=int, default=500, help="steps between reports")
    a = ap.parse_args(argv)
    s = solver.Scene(level=a.level, radius=1.0, kappa=0.005, gamma1=0.0, mesh_motion="ale")
    pop = solver.Population(s, [[0, 0, 0], [2.0 + 0.6 * a.range, 0, 0]], cell_adhesion=a.adhesion,
                            cell_range=a.range)
    t0 = time.time()
    while pop.time < a.t_end:
        pop.step(a.every)
        (c0, c1), L = measure(pop, a.range)
        cphi, rho, gap = 0.5 * (c0[0] + c1[0]), 0.5 * (c0[1] + c1[1]), c0[2]
        print(f"t={pop.time:.3f} cos_phi={cphi:.4f} (Young-Dupre {1 - a.adhesion / 2:.4f}) rho={rho:.4f} "
              f"gap={gap:.4f} length={L:.4f} (2rho(1+cos)+gap={2 * rho * (1 + cphi) + gap:.4f}) "
              f"contact_area={pop.contact_area(0, 1):.4f} inside={int(pop.interpenetrations().sum())} "
              f"wall={time.time() - t0:.0f}s", flush=True)


if __name__ == "__main__":
    main()
