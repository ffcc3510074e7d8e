"""The README's picture: a real episode of cellenv/CellMigration-v0 steered by the scripted controller.

    python examples/readme_figure.py                      # writes runs/figure/cell-migration.png
    python examples/readme_figure.py --out fig.png --seed 3

Three snapshots (start, halfway, arrival) rendered offscreen by cellenv.envs.render (membrane
coloured by surface tension Γ: blue low at the front, red high at the rear; grey disc: start,
green: target, dark line: the centroid's path) and the distance to the target against time.
"""
from __future__ import annotations

import argparse
import os

for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import cellenv  # noqa: E402,F401
from cellenv.envs.baseline import PolarityController  # noqa: E402


def run_episode(seed: int, size: int = 320):
    """Frames at the start, halfway and at the end, and the (time, distance) series."""
    env = gym.make("cellenv/CellMigration-v0", render_mode="rgb_array", render_size=(size, size))
    controller = PolarityController()
    obs, info = env.reset(seed=seed)
    frames, times, dist = [env.render()], [0.0], [info["distance"]]
    snapshots = []
    while True:
        obs, _, terminated, truncated, info = env.step(controller(obs))
        times.append(info["time"])
        dist.append(info["distance"])
        snapshots.append(env.render() if len(times) % 10 == 0 else None)
        if terminated or truncated:
            break
    frames.append(next(f for f in snapshots[len(snapshots) // 2:] if f is not None))
    frames.append(env.render())
    env.close()
    return frames, np.array(times), np.array(dist), bool(terminated)


def make_figure(out: str, seed: int = 0) -> str:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    frames, t, d, reached = run_episode(seed)
    fig, axes = plt.subplots(1, 4, figsize=(13, 3.4), gridspec_kw={"width_ratios": [1, 1, 1, 1.25]})
    for ax, img, title in zip(axes, frames, ("start", "halfway", "arrival" if reached else "end")):
        ax.imshow(img)
        ax.set_title(title)
        ax.axis("off")
    ax = axes[3]
    ax.plot(t, d, color="k")
    ax.axhline(1.0, color="g", ls="--", lw=1, label="success radius")
    ax.set_xlabel("time [τ]")
    ax.set_ylabel("distance to target [l]")
    ax.legend(frameon=False)
    ax.set_title("642 vertices, polarity controller")
    fig.suptitle("A cell (R = 10 l) steered to a target by polarized surface tension "
                 "(blue: low Γ at the front, red: high Γ at the rear)", fontsize=10)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=os.path.join("runs", "figure", "cell-migration.png"),
                   help="PNG to write (default runs/figure/cell-migration.png, under the current directory; "
                        "the README shows docs/cell-migration.png)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    print("wrote", make_figure(args.out, args.seed))


if __name__ == "__main__":
    main()
