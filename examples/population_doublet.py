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

import solver
from solver.validation.population import measure_doublet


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
        m = measure_doublet(pop)
        cphi, gap = m["cos_phi"], m["gap"]
        rho, L = 0.5 * (m["cells"][0]["rho"] + m["cells"][1]["rho"]), m["length"] + gap
        print(f"t={pop.time:.3f} cos_phi={cphi:.4f} (Young-Dupre {1 - a.adhesion / 2:.4f}) rho={rho:.4f} "
              f"gap={gap:.4f} length={L:.4f} (2rho(1+cos)+gap={2 * rho * (1 + cphi) + gap:.4f}) "
              f"contact_area={pop.contact_area(0, 1):.4f} inside={m['inside']} "
              f"wall={time.time() - t0:.0f}s", flush=True)


if __name__ == "__main__":
    main()
