"""Scale row of solver.Population: time per shared step per cell for k cells in contact
(the same as ``cellenv bench population``; cellenv/bench/population.py).

k cells of one icosphere level (default 3: 642 vertices) on a cubic lattice at spacing 2.04 R
(every neighbour within the contact range δ = 0.1 R, adhesion W = 0.3 Γ₀), stepped in the same
process in interleaved rounds; prints the median per-cell time of each k and its ratio to the
smallest k.  Run under load, the absolute numbers move; the ratios are the figure.  ``--t-end T``
runs each population for T τ once instead (the long-run figure, e.g. 64 cells of R = 10 for 100 τ).

    python examples/bench_population.py                     # k = 1, 8, 64 at level 3
    python examples/bench_population.py --cells 1 8 --level 2 --rounds 2 --steps 5 --json
    python examples/bench_population.py --cells 64 --radius 10 --t-end 100
"""
from __future__ import annotations

import argparse
import json
import sys

from cellenv.bench.population import bench_population, population_table


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cells", type=int, nargs="+", default=[1, 8, 64], help="population sizes k")
    ap.add_argument("--level", type=int, default=3, help="icosphere level of every cell (3: 642 vertices)")
    ap.add_argument("--rounds", type=int, default=4, help="interleaved timing rounds")
    ap.add_argument("--steps", type=int, default=40, help="steps per round (k >= 64: a fifth of it, at least 2)")
    ap.add_argument("--radius", type=float, default=1.0, help="cell radius R [l]")
    ap.add_argument("--t-end", type=float, help="run each population for this simulated time once [τ]")
    ap.add_argument("--json", action="store_true", help="print the rows as JSON")
    a = ap.parse_args(argv)
    try:
        result = bench_population(a.cells, a.level, a.rounds, a.steps, a.radius, a.t_end, stream=sys.stderr)
    except ValueError as e:
        ap.error(str(e))
    print(json.dumps(result["rows"]) if a.json else population_table(result))


if __name__ == "__main__":
    main()
