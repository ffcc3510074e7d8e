"""``cellenv run``: run a preset scene and record its trajectory into a directory.

Files written to ``DIR``:

* ``scene.json``  the scene parameters, dt, the package version and the run's ``status``:
                  ``running`` (or killed: the process could not say more), ``interrupted``
                  (SIGINT/SIGTERM; resumable), ``failed`` (a numerical failure) or ``finished``;
                  rewritten atomically at every checkpoint and at the end;
* ``run.rrd``     the rerun recording: open it with ``rerun DIR/run.rrd``;
* ``run.mcap``    the MCAP recording: a Foxglove 3D scene plus the exact float64 state; open it
                  in Foxglove, read it with :func:`cellenv.recording.load_trajectory`;
* ``paraview/run.pvd``  with ``--paraview``: the recorded frames as a ParaView series
                  (:mod:`cellenv.export.paraview`);
* ``checkpoint.npz``  the latest state (:mod:`solver.checkpoint`), written atomically every
                  ``checkpoint_every`` recorded frames, on SIGINT/SIGTERM and at the end:
                  ``cellenv run --resume DIR/checkpoint.npz --out DIR2`` continues the run bitwise;
* ``failure_state.npz``  after a numerical failure only: the last valid state (``checkpoint.npz``
                  stays the last periodic checkpoint before the failure).

An existing run in ``DIR`` is never replaced silently: ``overwrite=True`` (``--overwrite``) is
needed, and then the new run is written into ``DIR/.partial/`` and moves into ``DIR`` only when
it finished; a failed or interrupted one stays in ``DIR/failed-run/`` or ``DIR/interrupted-run/``
and the old run is left as it was.
The recordings are flushed every second while running, so even a killed run leaves readable
files and (from the last checkpoint) a resumable state.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import time as _time
import warnings
from pathlib import Path

import numpy as np

import solver

#: the files a run writes (``failure_state.npz`` only after a failure)
RUN_FILES = ("scene.json", "run.rrd", "run.mcap", "checkpoint.npz")
#: recorded frames between periodic checkpoints (``--checkpoint-every``)
CHECKPOINT_EVERY = 20


class RunInterrupted(BaseException):
    """SIGINT or SIGTERM arrived; raised between frames, after the state was checkpointed."""

    def __init__(self, signum: int):
        self.signum = signum
        super().__init__(signal.Signals(signum).name)


def _atomic_write(path: Path, text: str):
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def existing_run(out: Path) -> list[str]:
    """The files of a previous run in ``out`` (empty if none)."""
    if not out.is_dir():
        return []
    return [n for n in (*RUN_FILES, "failure_state.npz") if (out / n).exists()]


def check_out_dir(out_dir, *, overwrite: bool = False, inputs=()) -> Path:
    """The output directory, validated before anything is written: not empty text, not a file,
    not one of ``inputs``' folders' files, creatable and writable; raises ``ValueError``."""
    if out_dir is None or str(out_dir).strip() == "":
        raise ValueError(f"--out {str(out_dir)!r} is invalid: allowed is a directory path (e.g. runs/demo)")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is invalid: it is an existing file; allowed is a directory "
                         f"(new or holding a previous run)")
    found = existing_run(out)
    if found and not overwrite:
        raise ValueError(f"--out {out} already holds a run ({', '.join(found)}); allowed is a new directory, "
                         f"or --overwrite to replace it (a failed new run never replaces it)")
    for p in inputs:
        if p is not None and Path(p).exists() and Path(p).resolve().parent == out.resolve() and not overwrite:
            raise ValueError(f"--out {out} holds the input {p}; allowed is another directory")
    probe_dir = out
    while not probe_dir.exists():
        probe_dir = probe_dir.parent
    if not os.access(probe_dir, os.W_OK | os.X_OK):
        raise ValueError(f"--out {out} is invalid: {probe_dir} is not writable")
    return out


def _make_dir(out: Path):
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".cellenv-write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise ValueError(f"--out {out} is invalid: cannot create or write that directory "
                         f"({e.strerror or e})") from None


def run_scene(name: str, out_dir, *, steps=None, t_end=None, overrides=(), every=10, progress=True,
              resume=None, overwrite=False, checkpoint_every=CHECKPOINT_EVERY, handle_signals=True,
              paraview: bool = False,
              **recorder_options) -> dict:
    """Run preset ``name`` (or continue the checkpoint ``resume``), record it into ``out_dir``;
    return a summary dict (``status``: finished, failed or interrupted)."""
    from cellenv.recording import load_trajectory, record_simulation_run
    from solver import Simulation
    from solver.checkpoint import CheckpointError
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise ValueError(f"--every {every} is invalid: allowed is an integer >= 1")
    if isinstance(checkpoint_every, bool) or not isinstance(checkpoint_every, int) or checkpoint_every < 0:
        raise ValueError(f"--checkpoint-every {checkpoint_every} is invalid: allowed is an integer >= 0 "
                         f"(recorded frames between checkpoints; 0: only at the end)")
    if steps is not None and t_end is not None:
        raise ValueError(f"--steps {steps} and --t-end {t_end} cannot be combined: allowed is one of them")
    if steps is not None and steps < 0:
        raise ValueError(f"--steps {steps} is invalid: allowed is an integer >= 0")
    if t_end is not None and not (isinstance(t_end, (int, float)) and np.isfinite(t_end) and t_end > 0):
        raise ValueError(f"--t-end {t_end} is invalid: allowed is a finite simulated time > 0 [τ]")
    out = check_out_dir(out_dir, overwrite=overwrite, inputs=(resume,))
    if resume is not None:
        if overrides:
            raise ValueError("--set cannot be combined with --resume: the checkpoint fixes the scene")
        try:
            sim = Simulation.from_checkpoint(resume)
        except CheckpointError as e:
            raise ValueError(f"--resume: {e}") from None
        scene = sim.scene
    else:
        scene = solver.preset(name).with_overrides(list(overrides))
        sim = None
    if t_end is not None and sim is not None and t_end <= sim.time:
        raise ValueError(f"--t-end {t_end} is invalid: the checkpoint is already at t = {sim.time:g}; "
                         f"allowed is a later time")
    if sim is None:
        with warnings.catch_warnings(record=True) as caught:   # re-raised at the caller's line
            warnings.simplefilter("always")
            sim = solver.Simulation(scene)      # may still reject the scene: before anything is written
        for w in caught:
            warnings.warn(w.message, w.category, stacklevel=2)
    if steps is None:
        target = t_end if t_end is not None else max(scene.duration, sim.time)
        steps = int(np.ceil((target - sim.time) / sim.dt - 1e-9))
    replacing = bool(existing_run(out))
    _make_dir(out)
    work = out / ".partial" if replacing else out
    if replacing:
        if work.exists():
            shutil.rmtree(work)
        _make_dir(work)
    restore = None
    if resume is not None:
        restore = {"time": sim.time, "step": sim.step_count, "dt": sim.dt, "dt_max": sim._dt_max,
                   "dt_stability": sim.dt_stability, "length_scale": sim._length_scale,
                   "v_ref": None if not np.isfinite(sim.v_ref) else sim.v_ref, "pi0": sim.pi0, "l_d": getattr(sim, "l_d", None)}
    meta = {"scene": scene.to_dict(), "dt": sim.dt, "version": solver.__version__, "steps": steps,
            "every": every, "status": "running", "pid": os.getpid(), "failure": None,
            "files": ["run.rrd", "run.mcap"], "checkpoint": None, "updated": None,
            "resumed_from": None if resume is None else {"path": str(resume), **restore}}

    def write_meta():
        meta["updated"] = _time.strftime("%Y-%m-%dT%H:%M:%SZ", _time.gmtime())
        _atomic_write(work / "scene.json", json.dumps(meta, indent=2))

    def checkpoint():
        sim.save_checkpoint(work / "checkpoint.npz")
        meta["checkpoint"] = {"file": "checkpoint.npz", "time": sim.time, "step": sim.step_count}
        if "checkpoint.npz" not in meta["files"]:
            meta["files"].append("checkpoint.npz")
        write_meta()

    pending = []
    frames = [0]

    def on_frame(s):
        frames[0] += 1
        if pending:
            checkpoint()
            raise RunInterrupted(pending[0])
        if checkpoint_every and frames[0] % checkpoint_every == 0:
            checkpoint()

    old = {}
    if handle_signals:
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                old[sig] = signal.signal(sig, lambda signum, _frame: pending.append(signum))
            except ValueError:              # not the main thread: no handlers, periodic checkpoints only
                break
    write_meta()
    extra = {"resume": restore} if restore is not None else {}
    if scene.regulator:                      # the field that sets the tension is what shows the polarity
        recorder_options.setdefault("color_by", "regulator")
    status, interrupted = "finished", None
    try:
        res = record_simulation_run(sim, work / "run", steps=steps, every=every, progress=progress,
                                    diagnostics_every=1, on_frame=on_frame, metadata=extra, **recorder_options)
        failure = res["failure"]
    except RunInterrupted as e:
        failure, interrupted, status = None, e.signum, "interrupted"
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
    meta["failure"] = failure
    if failure is not None:
        status = "failed"
        sim.save_checkpoint(work / "failure_state.npz")      # the last valid state, for a post-mortem
        meta["files"].append("failure_state.npz")
    elif interrupted is None:
        checkpoint()
    meta["status"] = status
    write_meta()
    final = out
    if replacing:
        if status in ("failed", "interrupted"):        # only a finished run replaces the previous one
            final = out / f"{status}-run"
            if final.exists():
                shutil.rmtree(final)
            os.replace(work, final)
        else:
            for n in existing_run(out):
                if n not in meta["files"] and n != "scene.json":
                    (out / n).unlink()
            for n in os.listdir(work):
                os.replace(work / n, out / n)
            os.rmdir(work)
    traj = load_trajectory(final / "run.mcap", recover=interrupted is not None)
    files = ["scene.json", *meta["files"]]
    if paraview and status == "finished":
        from cellenv.export import export_paraview
        files.append(str(export_paraview(traj, final / "paraview").relative_to(final)))
    dist = traj.distance_travelled()
    elapsed = sim.time - (restore["time"] if restore else 0.0)
    return {"scene": scene.name, "out": str(final), "status": status, "frames": len(traj), "steps": sim.step_count,
            "time": sim.time, "dt": sim.dt, "n_vertices": sim.mesh.n_vertices,
            "distance_travelled": dist, "mean_speed": dist / elapsed if elapsed else 0.0,
            "files": files, "failure": failure,
            "checkpoint": meta["checkpoint"], "signal": None if interrupted is None else signal.Signals(interrupted).name}
