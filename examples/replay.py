"""Plot a recorded run: the centroid path and the centroid speed against time, in one PNG.

    python examples/replay.py runs/demo/run.mcap               # writes runs/demo/run.mcap.png
    python examples/replay.py runs/demo/run.rrd --out path.png  # a rerun file works too (float32)

Loads the recording with :func:`cellenv.recording.load_trajectory`, prints a summary (frames,
duration [τ], distance travelled by the volume centroid [l], mean speed [l/τ]) and draws

* the centroid path in 3D and projected on its two principal planes (axes e₁, e₂, e₃ from the
  path's own principal components: e₁ is the main direction of travel);
* the centroid speed |Δc|/Δt between consecutive frames against time, with the net mean speed
  and, when the recorded scene is a polarized sphere (Γ₁ > 0, no external flow), the closed form
  2Γ₁R/(ξR² + 6ζ_s) (``solver.validation.analytic.migration_speed``).

A missing file, or one that is not a cellenv recording, exits with status 2 and a message
naming the file.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

from cellenv.recording import RecordingFormatError, load_trajectory  # noqa: E402
from cellenv.replay import summarize  # noqa: E402
from solver.validation.analytic import migration_speed  # noqa: E402


def closed_form_speed(metadata: dict) -> tuple[float | None, str]:
    """(2Γ₁R/(ξR² + 6ζ_s) [l/τ] or None, why) from a recording's scene metadata."""
    scene = metadata.get("scene") or {}
    missing = [k for k in ("gamma1", "xi", "radius") if scene.get(k) is None]
    if missing:
        return None, f"the recording's scene has no {', '.join(missing)}"
    if scene.get("geometry", "sphere") != "sphere":
        return None, f"geometry {scene.get('geometry')!r} is not a sphere"
    if float(scene["gamma1"]) <= 0:
        return None, "gamma1 = 0 in the recorded scene (no polarized tension, e.g. set by an env's actions)"
    if scene.get("flow", "none") not in (None, "none"):
        return None, f"an external flow ({scene['flow']}) moves the cell too"
    try:
        return migration_speed(float(scene["gamma1"]), float(scene["xi"]), float(scene["radius"]),
                               float(scene.get("zeta_s") or 0.0)), "2Γ₁R/(ξR² + 6ζ_s)"
    except ValueError as e:
        return None, str(e)


def frame_speeds(time: np.ndarray, centroid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Midpoint times (T−1,) and speeds |c_{k+1} − c_k|/(t_{k+1} − t_k) (T−1,) [l/τ]."""
    dt = np.diff(time)
    keep = dt > 0
    d = np.linalg.norm(np.diff(centroid, axis=0), axis=1)
    return (0.5 * (time[1:] + time[:-1]))[keep], d[keep] / dt[keep]


def principal_axes(points: np.ndarray) -> np.ndarray:
    """(3, 3) rows e₁, e₂, e₃: principal directions of ``points`` (T, 3), e₁ along the net travel."""
    if len(points) < 2:
        return np.eye(3)
    _, _, vt = np.linalg.svd(points - points.mean(axis=0), full_matrices=True)
    if np.dot(vt[0], points[-1] - points[0]) < 0:
        vt[0] = -vt[0]
    if np.linalg.det(vt) < 0:
        vt[2] = -vt[2]
    return vt


def plot(traj, summary: dict, expected: float | None, out: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = traj.centroid
    axes3 = principal_axes(c)
    q = (c - c[0]) @ axes3.T                        # coordinates along e₁, e₂, e₃, from the start
    fig = plt.figure(figsize=(10, 7.5))
    ax = fig.add_subplot(2, 2, 1, projection="3d")
    ax.plot(c[:, 0], c[:, 1], c[:, 2], "-", lw=1.2)
    ax.scatter(*c[0], color="g", s=20, label="start")
    ax.scatter(*c[-1], color="r", s=20, label="end")
    half = max(0.5 * float(np.ptp(c, axis=0).max()), 1e-3 * max(1.0, float(np.abs(c).max())))
    for setlim, mid in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), 0.5 * (c.min(axis=0) + c.max(axis=0))):
        setlim(mid - half, mid + half)                  # equal scales: a straight path looks straight
    ax.set_xlabel("x [l]")
    ax.set_ylabel("y [l]")
    ax.set_zlabel("z [l]")
    ax.set_title("volume-centroid path", fontsize=9)
    ax.legend(fontsize=7)
    for k, (j, name) in enumerate(((1, "e₂"), (2, "e₃"))):
        ax = fig.add_subplot(2, 2, 3 + k)
        ax.plot(q[:, 0], q[:, j], "-", lw=1.2)
        ax.plot(q[0, 0], q[0, j], "go", ms=4)
        ax.plot(q[-1, 0], q[-1, j], "ro", ms=4)
        ax.set_xlabel("along e₁ [l]")
        ax.set_ylabel(f"along {name} [l]")
        lateral = float(np.abs(q[:, j]).max())
        span = max(lateral, 0.05 * max(float(np.ptp(q[:, 0])), 1e-12))   # round-off noise stays flat
        ax.set_ylim(-1.1 * span, 1.1 * span)
        ax.set_title(f"(e₁, {name}) plane, e₁ = ({', '.join(f'{v:.3f}' for v in axes3[0])}); "
                     f"max |{name}| = {lateral:.2g} l", fontsize=8)
    ax = fig.add_subplot(2, 2, 2)
    tm, v = frame_speeds(traj.time, c)
    ax.plot(tm, v, ".-", ms=3, lw=0.8, label="|Δc|/Δt between frames")
    ax.axhline(summary["mean_speed"], color="C1", lw=1, label=f"net mean {summary['mean_speed']:.5g}")
    if expected is not None:
        ax.axhline(expected, color="k", ls="--", lw=1, label=f"closed form {expected:.5g}")
    ax.set_xlabel("time [τ]")
    ax.set_ylabel("centroid speed [l/τ]")
    ax.set_title("centroid speed", fontsize=9)
    ax.legend(fontsize=7)
    fig.suptitle(f"{traj.path.name} ({traj.format}): {len(traj)} frames, {summary['duration']:.4g} τ", fontsize=10)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def replay(path, out=None) -> dict:
    """Load ``path``, write the PNG (default ``<path>.png``), return the summary dict."""
    path = Path(path)
    traj = load_trajectory(path)
    if len(traj) == 0:
        raise RecordingFormatError(path, "holds no frames")
    s = summarize(traj)
    expected, why = closed_form_speed(traj.metadata)
    out = Path(out) if out is not None else path.with_name(path.name + ".png")
    plot(traj, s, expected, out)
    _, v = frame_speeds(traj.time, traj.centroid)
    return {"file": str(path), "format": traj.format, "frames": len(traj), "duration": s["duration"],
            "distance_travelled": s["distance_travelled"], "mean_speed": s["mean_speed"],
            "frame_speed_min": float(v.min()) if v.size else math.nan,
            "frame_speed_max": float(v.max()) if v.size else math.nan,
            "closed_form_speed": expected, "closed_form_note": why,
            "mean_speed_rel_error": (s["mean_speed"] / expected - 1.0) if expected else None,
            "n_vertices": s["n_vertices"], "failure": s["failure"], "png": str(out)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("file", help="a cellenv recording (.mcap or .rrd)")
    p.add_argument("--out", metavar="FILE", help="PNG to write (default: FILE.png next to the recording)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    a = p.parse_args(argv)
    try:
        r = replay(a.file, a.out)
    except (FileNotFoundError, RecordingFormatError) as e:
        print(f"replay.py: {e}", file=sys.stderr)
        return 2
    if a.json:
        print(json.dumps(r, indent=2))
        return 0
    print(f"{r['file']} ({r['format']}): {r['frames']} frames, duration {r['duration']:.6g} τ, "
          f"vertices {r['n_vertices']}")
    print(f"  distance travelled {r['distance_travelled']:.6g} l, mean speed {r['mean_speed']:.6g} l/τ "
          f"(between frames {r['frame_speed_min']:.4g} .. {r['frame_speed_max']:.4g})")
    if r["closed_form_speed"] is not None:
        print(f"  closed form {r['closed_form_note']} = {r['closed_form_speed']:.6g} l/τ: "
              f"relative error {r['mean_speed_rel_error']:+.2e}")
    else:
        print(f"  no closed form: {r['closed_form_note']}")
    if r["failure"]:
        print(f"  solver failure: {r['failure']}")
    print(f"  wrote {r['png']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
