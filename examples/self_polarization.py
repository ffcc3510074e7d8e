"""The README's picture of a self-polarized cell: the ``self-polarization`` preset from noise.

    python examples/self_polarization.py                       # 400 τ, writes runs/self-polarization/self-polarization.png
    python examples/self_polarization.py --t-end 50 --out fig.png --seed 3

Three snapshots (start, polarizing, steady migration) rendered offscreen by cellenv.envs.render, the
membrane coloured by the regulator concentration c (blue: low, at the front; red: high, at the rear
where the flow gathers it; range 0.4–2.6), the dark line the centroid's path; and the centroid speed
and the range of c against time.  Prints the final speed, direction and the total amount drift.
"""
from __future__ import annotations

import argparse
import os

for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

import solver  # noqa: E402
from cellenv.envs.render import render_cell  # noqa: E402

C_RANGE = (0.4, 2.6)


def run(t_end: float, seed: int = 0, size: int = 300, sample: float = 5.0):
    """Simulate; return three (image, time) snapshots and the (t, speed, c_min, c_max) series."""
    sim = solver.Simulation(solver.preset("self-polarization", regulator_seed=seed))
    start = sim.centroid
    path, series, snaps = [start], [], []
    marks = [0.0, 0.35 * t_end, t_end]

    def snap():
        snaps.append((render_cell(sim.vertices, sim.faces, sim.regulator, tension_range=C_RANGE,
                                  start=start, path=np.array(path), centroid=sim.centroid, size=(size, size)),
                      sim.time))
    snap()
    while sim.time < t_end - 1e-9:
        c0, t0 = sim.centroid, sim.time
        sim.run(t_end=min(t_end, t0 + sample))
        path.append(sim.centroid)
        c = sim.regulator
        series.append((sim.time, np.linalg.norm(sim.centroid - c0) / (sim.time - t0), c.min(), c.max()))
        if len(snaps) == 1 and sim.time >= marks[1]:
            snap()
    snap()
    return snaps, np.array(series), sim, start


def make_figure(out: str, t_end: float = 400.0, seed: int = 0, size: int = 300) -> str:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    snaps, s, sim, start = run(t_end, seed, size)
    fig, axes = plt.subplots(1, 4, figsize=(13, 3.4), gridspec_kw={"width_ratios": [1, 1, 1, 1.3]})
    for ax, (img, t), title in zip(axes, snaps, ("start (5 % noise)", "polarizing", "steady migration")):
        ax.imshow(img)
        ax.set_title(f"{title}, t = {t:.0f} τ", fontsize=9)
        ax.axis("off")
    ax = axes[3]
    ax.plot(s[:, 0], s[:, 1], "k-", label="centroid speed [l/τ]")
    ax.set_xlabel("time [τ]")
    ax.set_ylabel("speed [l/τ]")
    ax2 = ax.twinx()
    ax2.plot(s[:, 0], s[:, 2], "b--", lw=0.8, label="min c")
    ax2.plot(s[:, 0], s[:, 3], "r--", lw=0.8, label="max c")
    ax2.set_ylabel("c")
    ax.legend(loc="upper left", fontsize=7, frameon=False)
    ax2.legend(loc="lower right", fontsize=7, frameon=False)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    d = sim.centroid - start
    print(f"t = {sim.time:.1f} τ, {sim.mesh.n_vertices} vertices: speed {s[-1, 1]:.4f} l/τ, distance "
          f"{np.linalg.norm(d):.2f} l, direction {np.round(d / np.linalg.norm(d), 3).tolist()}, "
          f"c in [{s[-1, 2]:.3f}, {s[-1, 3]:.3f}]")
    print(f"wrote {out}")
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--t-end", type=float, default=400.0, help="simulated time [τ] (default 400)")
    p.add_argument("--seed", type=int, default=0, help="regulator_seed of the initial noise")
    p.add_argument("--size", type=int, default=300, help="snapshot size in pixels")
    p.add_argument("--out", default=os.path.join("runs", "self-polarization", "self-polarization.png"),
                   help="PNG to write (default runs/self-polarization/self-polarization.png, under the current "
                        "directory; the picture in the docs is docs/self-polarization.png)")
    a = p.parse_args(argv)
    if not a.t_end > 0:
        p.error(f"--t-end {a.t_end} is invalid: allowed is a simulated time > 0")
    make_figure(a.out, a.t_end, a.seed, a.size)


if __name__ == "__main__":
    main()
