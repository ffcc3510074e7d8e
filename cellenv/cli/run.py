"""``cellenv run``: run a preset scene and record its trajectory into a directory.

Files written to ``DIR``:

* ``scene.json``  the scene parameters, dt and the package version (written first, then
                  rewritten with the outcome);
* ``run.rrd``     the rerun recording: open it with ``rerun DIR/run.rrd``;
* ``run.mcap``    the MCAP recording: a Foxglove 3D scene plus the exact float64 state; open it
                  in Foxglove, read it with :func:`cellenv.recording.load_trajectory`;
* ``paraview/run.pvd``  with ``--paraview``: the recorded frames as a ParaView series
                  (:mod:`cellenv.export.paraview`);
* ``checkpoint.npz``  the final state (:mod:`solver.checkpoint`): ``cellenv run --resume
                  DIR/checkpoint.npz --out DIR2 --t-end T`` continues the run bitwise.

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
              resume=None, paraview: bool = False, **recorder_options) -> dict:
    """Run preset ``name`` (or continue the checkpoint ``resume``), record it into ``out_dir``;
    return a summary dict."""
    from cellenv.recording import load_trajectory, record_simulation_run
    from solver import Simulation
    if every < 1:
        raise ValueError(f"--every {every} is invalid: allowed is an integer >= 1")
    if steps is not None and steps < 0:
        raise ValueError(f"--steps {steps} is invalid: allowed is an integer >= 0")
    if t_end is not None and not (isinstance(t_end, (int, float)) and np.isfinite(t_end) and t_end > 0):
        raise ValueError(f"--t-end {t_end} is invalid: allowed is a finite simulated time > 0 [τ]")
    if resume is not None:
        if overrides:
            raise ValueError("--set cannot be combined with --resume: the checkpoint fixes the scene")
        sim = Simulation.from_checkpoint(resume)
        scene = sim.scene
    else:
        scene = solver.preset(name).with_overrides(list(overrides))
        sim = None
    if t_end is not None and sim is not None and t_end <= sim.time:
        raise ValueError(f"--t-end {t_end} is invalid: the checkpoint is already at t = {sim.time:g}; "
                         f"allowed is a later time")
    if sim is None:
        sim = solver.Simulation(scene)      # may still reject the scene: before anything is written
    if steps is None:
        target = t_end if t_end is not None else max(scene.duration, sim.time)
        steps = int(np.ceil((target - sim.time) / sim.dt - 1e-9))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    meta = {"scene": scene.to_dict(), "dt": sim.dt, "version": solver.__version__, "steps": steps,
            "every": every, "failure": None, "files": ["run.rrd", "run.mcap", "checkpoint.npz"],
            "resumed_from": None if resume is None else {"path": str(resume), "time": sim.time,
                                                         "step": sim.step_count}}
    _atomic_write(out / "scene.json", json.dumps(meta, indent=2))
    res = record_simulation_run(sim, out / "run", steps=steps, every=every, progress=progress,
                                diagnostics_every=1, **recorder_options)
    meta["failure"] = res["failure"]
    sim.save_checkpoint(out / "checkpoint.npz")          # the last valid state, also after a failure
    _atomic_write(out / "scene.json", json.dumps(meta, indent=2))
    traj = load_trajectory(out / "run.mcap")
    files = ["scene.json", "run.rrd", "run.mcap", "checkpoint.npz"]
    if paraview:
        from cellenv.export import export_paraview
        files.append(str(export_paraview(traj, out / "paraview").relative_to(out)))
    dist = traj.distance_travelled()
    return {"scene": scene.name, "out": str(out), "frames": len(traj), "steps": sim.step_count,
            "time": sim.time, "dt": sim.dt, "n_vertices": sim.mesh.n_vertices,
            "distance_travelled": dist, "mean_speed": dist / sim.time if sim.time else 0.0,
            "files": files, "failure": res["failure"]}
