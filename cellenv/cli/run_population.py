"""``cellenv run doublet`` / ``cellenv run cluster``: run a population preset and record it.

Files written to ``DIR`` (as :mod:`cellenv.cli.run` does for one cell, with a population's checkpoint):

* ``scene.json``  the preset, its contact law, every cell's Scene, the package version and the run's
  ``status`` (``running``, ``interrupted``, ``failed`` or ``finished``), rewritten atomically;
* ``run.rrd`` / ``run.mcap``  the recordings (:mod:`cellenv.recording.population`): each cell its own
  entity ``world/cells/<i>``; read back with :func:`cellenv.recording.load_population`;
* ``checkpoint/``  :meth:`solver.Population.save_checkpoint` (``population.json`` + one file per cell)
  every ``checkpoint_every`` recorded frames, on SIGINT/SIGTERM and at the end
  (``solver.Population.from_checkpoint`` resumes it bitwise; ``--resume`` of a population run is not
  offered by the command line);
* ``paraview/run.pvd``  with ``--paraview``: one block per cell (and the walls).

A failing cell ends the run ``failed`` with the cell's index in ``failure`` (never removed silently).
"""
from __future__ import annotations

import dataclasses
import json
import os
import time as _time

import numpy as np

import solver
from cellenv.files import RunLock, atomic_write_text, clean_stale_temps, os_error_text, remove_entry

#: the files a population run writes
POPULATION_FILES = ("scene.json", "run.rrd", "run.mcap", "checkpoint")


def is_population_preset(name) -> bool:
    from solver.population_presets import POPULATION_PRESETS
    return name in POPULATION_PRESETS


def preset_with_overrides(name: str, overrides):
    """The population preset ``name`` with ``--set NAME=VALUE`` items applied: the preset's own numbers
    (cell_adhesion, cell_range, cell_friction, duration) or a Scene field of every cell."""
    from solver.population_presets import population_preset
    p = population_preset(name)
    own = {"cell_adhesion", "cell_range", "cell_friction", "duration"}
    scene_items, changes = [], {}
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"--set {item!r} is invalid: allowed form is NAME=VALUE")
        key, raw = (s.strip() for s in item.split("=", 1))
        if key in own:
            try:
                changes[key] = float(raw)
            except ValueError:
                raise ValueError(f"--set {key}={raw!r} is invalid: allowed is a number") from None
        else:
            scene_items.append(item)
    if scene_items:
        changes["scenes"] = tuple(s.with_overrides(scene_items) for s in p.scenes)
    return dataclasses.replace(p, **changes) if changes else p


def run_population(name, out_dir, *, steps=None, t_end=None, overrides=(), every=10, progress=True, resume=None,
                   overwrite=False, checkpoint_every=20, paraview=False, pending=()) -> dict:
    """Run population preset ``name`` into ``out_dir``; a summary dict as :func:`cellenv.cli.run.run_scene`'s."""
    from cellenv.cli.run import RunInterrupted, check_out_dir, existing_run, _make_dir
    from cellenv.recording.population import record_population_run
    from cellenv.recording.population_loader import load_population
    if resume is not None:
        raise ValueError(f"--resume is not offered for the population preset {name!r}: allowed is a single-cell "
                         f"run's checkpoint.npz (a population resumes from DIR/checkpoint with "
                         f"solver.Population.from_checkpoint)")
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise ValueError(f"--every {every} is invalid: allowed is an integer >= 1")
    if steps is not None and t_end is not None:
        raise ValueError(f"--steps {steps} and --t-end {t_end} cannot be combined: allowed is one of them")
    if steps is not None and steps < 1:
        raise ValueError(f"--steps {steps} is invalid: allowed is an integer >= 1")
    if t_end is not None and not (isinstance(t_end, (int, float)) and np.isfinite(t_end) and t_end > 0):
        raise ValueError(f"--t-end {t_end} is invalid: allowed is a finite simulated time > 0 [τ]")
    preset = preset_with_overrides(name, list(overrides))
    out = check_out_dir(out_dir, overwrite=overwrite)
    pop = preset.build()                      # may refuse the preset (overlap, ...): before anything is written
    if steps is None and t_end is None:
        t_end = preset.duration
    _make_dir(out)
    lock = RunLock(out)
    try:
        check_out_dir(out, overwrite=overwrite)
        clean_stale_temps(out)
        replacing = bool(existing_run(out)) or os.path.lexists(out / "checkpoint")
        work = out / ".partial" if replacing else out
        if replacing:
            remove_entry(work)
            _make_dir(work)
        meta = {"population": {"preset": name, "k": pop.k, "cell_adhesion": pop.cell_adhesion,
                               "cell_range": pop.cell_range, "cell_friction": pop.cell_friction,
                               "description": preset.description,
                               "scenes": [c.scene.to_dict() for c in pop.cells]},
                "version": solver.__version__, "steps": steps, "t_end": t_end, "every": every, "status": "running",
                "pid": os.getpid(), "failure": None, "files": ["run.rrd", "run.mcap"], "checkpoint": None,
                "updated": None}

        def write_meta():
            meta["updated"] = _time.strftime("%Y-%m-%dT%H:%M:%SZ", _time.gmtime())
            atomic_write_text(work / "scene.json", json.dumps(meta, indent=2))

        def checkpoint(p):
            p.save_checkpoint(work / "checkpoint")
            meta["checkpoint"] = {"folder": "checkpoint", "time": p.time, "step": p.step_count}
            if "checkpoint" not in meta["files"]:
                meta["files"].append("checkpoint")
            write_meta()

        frames = [0]

        def on_frame(p):
            frames[0] += 1
            if pending:
                checkpoint(p)
                raise RunInterrupted(pending[0])
            if checkpoint_every and frames[0] % checkpoint_every == 0:
                checkpoint(p)

        write_meta()
        status, signal_name, failure = "finished", None, None
        try:
            res = record_population_run(pop, work / "run", steps=steps, t_end=t_end, every=every, progress=progress,
                                        preset=name, on_frame=on_frame)
            failure = res["failure"]
        except RunInterrupted as e:
            import signal
            status, signal_name = "interrupted", signal.Signals(e.signum).name
        if failure is not None:
            status = "failed"
        elif status == "finished":
            checkpoint(pop)
        meta["status"], meta["failure"] = status, failure
        write_meta()
        final = out
        if work != out:
            if status != "finished":
                final = out / f"{status}-run"
                remove_entry(final)
                os.replace(work, final)
            else:
                for n in (*existing_run(out), "checkpoint"):
                    if os.path.lexists(out / n) and n != "scene.json":
                        remove_entry(out / n)
                for n in os.listdir(work):
                    os.replace(work / n, out / n)
                os.rmdir(work)
        traj = load_population(final / "run.mcap", recover=status != "finished")
        files = ["scene.json", *meta["files"]]
        if paraview and status == "finished":
            from cellenv.export.paraview import export_population_paraview
            files.append(str(export_population_paraview(traj, final / "paraview").relative_to(final)))
    except OSError as e:
        raise ValueError(f"--out {out}: {os_error_text(e, out)}") from None
    finally:
        lock.release()
    c = traj.centroids
    dist = float(np.linalg.norm(c[-1].mean(axis=0) - c[0].mean(axis=0))) if len(traj) > 1 else 0.0
    elapsed = float(traj.time[-1] - traj.time[0]) if len(traj) > 1 else 0.0
    return {"scene": name, "out": str(final), "status": status, "frames": len(traj), "steps": pop.step_count,
            "time": pop.time, "k": pop.k, "n_vertices": int(sum(c_.mesh.n_vertices for c_ in pop.cells)),
            "distance_travelled": dist, "mean_speed": dist / elapsed if elapsed else 0.0, "files": files,
            "failure": failure, "checkpoint": meta["checkpoint"], "signal": signal_name}

