"""``cellenv run``: run a preset scene and write its trajectory to a directory.

Files written to ``DIR`` (each written to a temporary name and renamed, so a file is either
complete or absent):

* ``scene.json``        the scene parameters and the package version;
* ``trajectory.npz``    ``time`` (T,), ``step`` (T,), ``vertices`` (T, N, 3), ``velocities`` (T, N, 3),
                        ``tension`` (T, N), ``centroid`` (T, 3), ``faces`` (F, 3);
* ``diagnostics.jsonl`` one JSON object of :meth:`solver.Simulation.diagnostics` per frame.

A numerical failure stops the run; everything recorded until then is still written and the
summary carries the failure (step, time, reason).
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

import solver


def _atomic_write(path: Path, write):
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def run_scene(name: str, out_dir, *, steps=None, t_end=None, overrides=(), every=10, progress=True) -> dict:
    """Run preset ``name`` and write its trajectory into ``out_dir``; return a summary dict."""
    scene = solver.preset(name).with_overrides(list(overrides))
    if every < 1:
        raise ValueError(f"--every {every} is invalid: allowed is an integer >= 1")
    if steps is not None and steps < 0:
        raise ValueError(f"--steps {steps} is invalid: allowed is an integer >= 0")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sim = solver.Simulation(scene)
    if steps is None:
        steps = int(np.ceil((t_end if t_end is not None else scene.duration) / sim.dt - 1e-9))
    frames = {"time": [], "step": [], "vertices": [], "velocities": [], "tension": [], "centroid": []}
    diags = []

    def record(s):
        d = s.diagnostics()
        frames["time"].append(s.time)
        frames["step"].append(s.step_count)
        frames["vertices"].append(np.array(s.vertices))
        frames["velocities"].append(s.velocities)
        frames["tension"].append(s.tension_values)
        frames["centroid"].append(d["centroid"])
        diags.append(d)

    failure = None
    try:
        sim.run(steps=steps, observer=record, every=every, progress=progress)
    except solver.SolverError as e:
        failure = e.as_dict()
    meta = {"scene": scene.to_dict(), "dt": sim.dt, "version": solver.__version__, "failure": failure}
    _atomic_write(out / "scene.json", lambda p: p.write_text(json.dumps(meta, indent=2)))
    arrays = {k: np.asarray(v) for k, v in frames.items()}
    arrays["faces"] = sim.faces

    def write_npz(p):
        with open(p, "wb") as fh:
            np.savez_compressed(fh, **arrays)

    _atomic_write(out / "trajectory.npz", write_npz)
    _atomic_write(out / "diagnostics.jsonl",
                  lambda p: p.write_text("".join(json.dumps(d) + "\n" for d in diags)))
    c = arrays["centroid"]
    dist = float(np.linalg.norm(c[-1] - c[0])) if len(c) > 1 else 0.0
    return {"scene": scene.name, "out": str(out), "frames": len(diags), "steps": sim.step_count,
            "time": sim.time, "dt": sim.dt, "n_vertices": sim.mesh.n_vertices,
            "distance_travelled": dist, "mean_speed": dist / sim.time if sim.time else 0.0,
            "files": ["scene.json", "trajectory.npz", "diagnostics.jsonl"], "failure": failure}
