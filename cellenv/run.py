"""``cellenv run``: run a preset scene and record its trajectory into a directory.

Files written to ``DIR``:

* ``scene.json``  the scene parameters, dt and the package version (written first, then
                  rewritten with the outcome);
* ``run.rrd``     the rerun recording: open it with ``rerun DIR/run.rrd``;
* ``run.mcap``    the MCAP recording: a Foxglove 3D scene plus the exact float64 state; open it
                  in Foxglove, read it with :func:`cellenv.recording.load_trajectory`.

Every ``every``-th step is recorded (and the last one), with the full solver diagnostics.
A numerical failure stops the run; everything recorded until then is kept and the summary
(and the recordings' metadata) carry the failure (step, time, reason).  The recordings are
flushed every second while running, so even a killed run leaves readable files.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

import solver


def _atomic_write(path: Path, text: str):
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def run_scene(name: str, out_dir, *, steps=None, t_end=None, overrides=(), every=10, progress=True,
              **recorder_options) -> dict:
    """Run preset ``name``, record it into ``out_dir``; return a summary dict."""
    from .recording import load_trajectory, record_simulation_run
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
    meta = {"scene": scene.to_dict(), "dt": sim.dt, "version": solver.__version__, "steps": steps,
            "every": every, "failure": None, "files": ["run.rrd", "run.mcap"]}
    _atomic_write(out / "scene.json", json.dumps(meta, indent=2))
    res = record_simulation_run(sim, out / "run", steps=steps, every=every, progress=progress,
                                diagnostics_every=1, **recorder_options)
    meta["failure"] = res["failure"]
    _atomic_write(out / "scene.json", json.dumps(meta, indent=2))
    traj = load_trajectory(out / "run.mcap")
    dist = traj.distance_travelled()
    return {"scene": scene.name, "out": str(out), "frames": len(traj), "steps": sim.step_count,
            "time": sim.time, "dt": sim.dt, "n_vertices": sim.mesh.n_vertices,
            "distance_travelled": dist, "mean_speed": dist / sim.time if sim.time else 0.0,
            "files": ["scene.json", "run.rrd", "run.mcap"], "failure": res["failure"]}
