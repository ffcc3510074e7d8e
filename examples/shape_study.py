"""Which shapes can a constant harmonics tension pattern hold? (the study behind docs/shape-control.md)

    python examples/shape_study.py --patterns Y20+,Y20-,Y22+ --amplitudes 0.5,1 --t-end 80 --json out.json

Each case holds one constant action of the ``harmonics`` codec (degree 3) on the ``fast`` preset
of CellMigration-v0 (642 vertices, ΔΓ = 0.5 Γ₀, no viscosity) from an exact sphere
(``initial_perturbation=0``), with either the env's default ALE mesh motion without remeshing
(``--meshes ale``) or Lagrangian vertices with dynamic remeshing (``--meshes remesh``; ``remesh-follow``:
the same with the time step following the remeshed mesh, ShapeControl-v0's scene), and records
every ``--every`` τ the shape: r_max/r_min of the 162 descriptor radii, the gyration-tensor aspect
sqrt(λ₁/λ₃), the centroid drift, the vertex count and the area, until ``--t-end`` or a solver failure.
A case is *steady* when the aspect changed by less than ``--steady-tol`` (relative) over the last
10 τ.
"""
from __future__ import annotations

import argparse
import json
import os
import time

for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

from cellenv.envs.actions import real_harmonic_index  # noqa: E402

DEGREE = 3
MESHES = {
    "ale": {"mesh_motion": "ale"},
    "remesh": {"mesh_motion": "lagrangian", "remesh": True, "remesh_lambda": 0.1},
    # the same, with the time step following the remeshed mesh (ShapeControl-v0's scene)
    "remesh-follow": None,
}


def pattern_action(name: str, amplitude: float, degree: int = DEGREE) -> np.ndarray:
    """``"Y20+"`` / ``"Y22-"`` / ``"Y2-1+"`` → the harmonics action with a_lm = ±amplitude (others 0)."""
    sign = {"+": 1.0, "-": -1.0}[name[-1]]
    body = name[1:-1]
    l, m = int(body[0]), int(body[1:])
    index = real_harmonic_index(degree)
    a = np.zeros(len(index), dtype=np.float32)
    a[index.index((l, m))] = sign * amplitude
    return a


def gyration_aspect(X: np.ndarray) -> float:
    """sqrt(λ_max/λ_min) of the vertices' gyration tensor about their mean."""
    Y = X - X.mean(axis=0)
    w = np.linalg.eigvalsh(Y.T @ Y / len(Y))
    return float(np.sqrt(w[-1] / max(w[0], 1e-300)))


def run_case(pattern: str, amplitude: float, mesh: str, t_end: float, every: float, steady_tol: float,
             max_delta: float = 0.5) -> dict:
    import gymnasium as gym

    import cellenv  # noqa: F401

    if MESHES[mesh] is None:
        env = gym.make("cellenv/ShapeControl-v0", codec_options={"degree": DEGREE}, initial_perturbation=0.0,
                       max_delta=max_delta, dt_safety=0.8, max_episode_steps=10**9, info_arrays=True)
    else:
        env = gym.make("cellenv/CellMigration-v0", codec="harmonics", codec_options={"degree": DEGREE},
                       initial_perturbation=0.0, scene=dict(MESHES[mesh]), max_delta=max_delta,
                       max_episode_steps=10**9, info_arrays=True)
    obs, info = env.reset(seed=0)
    action = pattern_action(pattern, amplitude)
    rows, failure, t0 = [], None, time.perf_counter()
    next_t = 0.0
    while True:
        t = info["time"]
        if t >= next_t - 1e-9:
            X = info["vertices"]
            r = obs["shape"]
            rows.append({"t": round(t, 3), "rmax_rmin": float(r.max() / r.min()), "aspect": gyration_aspect(X),
                         "drift": float(np.linalg.norm(info["centroid"])), "n_vertices": int(len(X))})
            next_t += every
        if t >= t_end or failure is not None:
            break
        obs, _, _, truncated, info = env.step(action)
        if "failure" in info:
            failure = info["failure"]["reason"]
            rows.append({"t": round(info["time"], 3), "rmax_rmin": float(obs["shape"].max() / obs["shape"].min()),
                         "aspect": gyration_aspect(info["vertices"]),
                         "drift": float(np.linalg.norm(info["centroid"])), "n_vertices": len(info["vertices"])})
    env.close()
    last = [row for row in rows if row["t"] >= rows[-1]["t"] - 10.0]
    change = abs(last[-1]["aspect"] - last[0]["aspect"]) / last[-1]["aspect"]
    return {"pattern": pattern, "amplitude": amplitude, "max_delta": max_delta, "mesh": mesh, "failure": failure,
            "t_final": rows[-1]["t"], "aspect_final": rows[-1]["aspect"], "rmax_rmin_final": rows[-1]["rmax_rmin"],
            "n_vertices_final": rows[-1]["n_vertices"], "aspect_change_last_10tau": change,
            "steady": failure is None and change < steady_tol, "wall_s": time.perf_counter() - t0, "rows": rows}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--patterns", default="Y20+,Y20-,Y22+,Y21+,Y30+,Y32+,Y33+")
    p.add_argument("--amplitudes", default="0.25,0.5,1.0")
    p.add_argument("--meshes", default="ale,remesh")
    p.add_argument("--t-end", type=float, default=80.0)
    p.add_argument("--every", type=float, default=2.0)
    p.add_argument("--steady-tol", type=float, default=0.01)
    p.add_argument("--max-delta", type=float, default=0.5, help="ΔΓ of the codec [Γ₀], < 1")
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    results = []
    for mesh in a.meshes.split(","):
        for pattern in a.patterns.split(","):
            for amp in (float(x) for x in a.amplitudes.split(",")):
                res = run_case(pattern, amp, mesh, a.t_end, a.every, a.steady_tol, a.max_delta)
                results.append(res)
                print(f"{mesh:7s} {pattern:6s} a={amp:<5g} dG={a.max_delta:<4g} t={res['t_final']:6.1f} "
                      f"aspect={res['aspect_final']:.3f} "
                      f"rmax/rmin={res['rmax_rmin_final']:.3f} N={res['n_vertices_final']:5d} "
                      f"d(aspect)/10τ={res['aspect_change_last_10tau']:.3%} steady={res['steady']} "
                      f"failure={res['failure']} ({res['wall_s']:.0f} s)", flush=True)
                if a.json:
                    with open(a.json, "w") as fh:
                        json.dump(results, fh)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
