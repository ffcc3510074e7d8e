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

A run owns ``DIR`` while it runs (an exclusive lock on ``DIR/.cellenv.lock``; a second run is
refused), removes what a killed writer left there (stale temporary files), ends ``interrupted``
on SIGINT/SIGTERM sent to it or to its whole process group (the recording writer is in a group of
its own), and ends ``failed`` with ``failure.reason = "io_error"`` when it cannot write (a full
disk, a file size limit).  docs/guide/data-safety.md lists the guarantees as tested.
"""
from __future__ import annotations

import json
import os
import signal
import time as _time
import warnings
from pathlib import Path

import numpy as np

import solver
from cellenv.files import (RunLock, atomic_write_text, clean_stale_temps, os_error_text, remove_entry,
                           rewrite_in_place)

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
    atomic_write_text(path, text)


def existing_run(out: Path) -> list[str]:
    """The files of a previous run in ``out`` (empty if none; ``paraview`` counts: it belongs to a run)."""
    if not out.is_dir():
        return []
    return [n for n in (*RUN_FILES, "failure_state.npz", "paraview", "checkpoint") if os.path.lexists(out / n)]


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
        if probe_dir.is_symlink() or probe_dir == probe_dir.parent:
            raise ValueError(f"--out {out} is invalid: {probe_dir} is a dangling symlink")
        probe_dir = probe_dir.parent
    if not probe_dir.is_dir():
        raise ValueError(f"--out {out} is invalid: {probe_dir} is a file, not a folder")
    if not os.access(probe_dir, os.W_OK | os.X_OK):
        raise ValueError(f"--out {out} is invalid: {probe_dir} is not writable")
    return out


def _make_dir(out: Path):
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(f"--out {out} is invalid: cannot create that directory ({os_error_text(e, out)})") from None


def _io_failure(e: BaseException, where) -> dict:
    """The ``failure`` of a run that could not write its files (disk full, file size limit, ...)."""
    if isinstance(e, OSError):
        text = os_error_text(e, where)
    else:
        text = f"{where}: {str(e).splitlines()[0] if str(e) else type(e).__name__}"
    return {"reason": "io_error", "error": type(e).__name__, "message": text}


def run_scene(name: str, out_dir, *, steps=None, t_end=None, overrides=(), every=10, progress=True,
              resume=None, overwrite=False, checkpoint_every=CHECKPOINT_EVERY, handle_signals=True,
              paraview: bool = False,
              **recorder_options) -> dict:
    """Run preset ``name`` (or continue the checkpoint ``resume``), record it into ``out_dir``;
    return a summary dict (``status``: finished, failed or interrupted).

    With ``handle_signals`` SIGINT and SIGTERM are caught from the first line on: a signal at any
    moment ends the run ``interrupted`` at the next recorded frame, with a checkpoint of that
    frame and complete recordings (the writer child is in a process group of its own and ignores
    both: only this process decides when it stops).  ``out_dir`` is locked for the whole run
    (:class:`cellenv.files.RunLock`): a second run on it is refused."""
    pending = []
    old = {}
    if handle_signals:
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                old[sig] = signal.signal(sig, lambda signum, _frame: pending.append(signum))
            except ValueError:              # not the main thread: no handlers, periodic checkpoints only
                break
    try:
        from cellenv.cli.run_population import is_population_preset, run_population
        if is_population_preset(name):       # doublet, cluster: k cells (cellenv/cli/run_population.py)
            return run_population(name, out_dir, steps=steps, t_end=t_end, overrides=overrides, every=every,
                                  progress=progress, resume=resume, overwrite=overwrite,
                                  checkpoint_every=checkpoint_every, paraview=paraview, pending=pending)
        return _run_scene(name, out_dir, steps=steps, t_end=t_end, overrides=overrides, every=every,
                          progress=progress, resume=resume, overwrite=overwrite,
                          checkpoint_every=checkpoint_every, paraview=paraview, pending=pending,
                          **recorder_options)
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


def _run_scene(name, out_dir, *, steps, t_end, overrides, every, progress, resume, overwrite, checkpoint_every,
               paraview, pending, **recorder_options) -> dict:
    from cellenv.recording import load_trajectory, record_simulation_run
    from cellenv.recording.errors import RecordingError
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
            warnings.warn(w.message, w.category, stacklevel=3)
    if steps is None:
        target = t_end if t_end is not None else max(scene.duration, sim.time)
        steps = int(np.ceil((target - sim.time) / sim.dt - 1e-9))
    _make_dir(out)
    lock = RunLock(out)                       # this run owns out/ (and out/.partial) from here on
    try:
        check_out_dir(out, overwrite=overwrite, inputs=(resume,))     # again, now that nobody else writes
        clean_stale_temps(out)
        if resume is not None:
            src = Path(resume).resolve().parent
            if src == out.resolve() or not RunLock.held(src):         # never under a live run's feet
                clean_stale_temps(src)
        return _record(sim, scene, out, steps=steps, every=every, progress=progress, resume=resume,
                       checkpoint_every=checkpoint_every, paraview=paraview, pending=pending,
                       load_trajectory=load_trajectory, record_simulation_run=record_simulation_run,
                       RecordingError=RecordingError, **recorder_options)
    finally:
        lock.release()


def _record(sim, scene, out, *, steps, every, progress, resume, checkpoint_every, paraview, pending,
            load_trajectory, record_simulation_run, RecordingError, **recorder_options) -> dict:
    replacing = bool(existing_run(out))
    work = out / ".partial" if replacing else out
    if replacing:
        try:
            remove_entry(work)                # a stale or planted .partial (a symlink is unlinked, not followed)
        except OSError as e:
            raise ValueError(f"--out {out}: cannot remove the stale {work} ({os_error_text(e, work)})") from None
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

    def write_meta(last_resort=False):
        meta["updated"] = _time.strftime("%Y-%m-%dT%H:%M:%SZ", _time.gmtime())
        text = json.dumps(meta, indent=2)
        try:
            _atomic_write(work / "scene.json", text)
        except OSError:
            if not last_resort or not (work / "scene.json").is_file():
                raise
            rewrite_in_place(work / "scene.json", text)   # no room for a temporary file: overwrite

    def checkpoint():
        sim.save_checkpoint(work / "checkpoint.npz")
        meta["checkpoint"] = {"file": "checkpoint.npz", "time": sim.time, "step": sim.step_count}
        if "checkpoint.npz" not in meta["files"]:
            meta["files"].append("checkpoint.npz")
        write_meta()

    frames = [0]

    def on_frame(s):
        frames[0] += 1
        if pending:
            checkpoint()
            raise RunInterrupted(pending[0])
        if checkpoint_every and frames[0] % checkpoint_every == 0:
            checkpoint()

    try:
        write_meta()
    except OSError as e:
        raise ValueError(f"--out {out}: cannot write {work / 'scene.json'} ({os_error_text(e)})") from None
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
    except (OSError, RecordingError) as e:    # disk full, file size limit, a writer that failed
        failure = _io_failure(e, work)
    meta["failure"] = failure
    try:
        if failure is not None:
            status = "failed"
            if failure.get("reason") != "io_error":
                sim.save_checkpoint(work / "failure_state.npz")      # the last valid state, for a post-mortem
                meta["files"].append("failure_state.npz")
        elif interrupted is None:
            checkpoint()
    except OSError as e:
        status, failure = "failed", _io_failure(e, work)
        meta["failure"] = failure
    meta["status"] = status
    try:
        write_meta(last_resort=True)
    except OSError as e:
        if failure is None:
            status, failure = "failed", _io_failure(e, work)
        failure = {**failure, "scene_json": f"not updated: {os_error_text(e, work / 'scene.json')}"}
    final = out
    if work != out:
        if status in ("failed", "interrupted"):        # only a finished run replaces the previous one
            final = out / f"{status}-run"
            remove_entry(final)
            os.replace(work, final)
        else:
            for n in existing_run(out):
                if n not in meta["files"] and n != "scene.json":
                    remove_entry(out / n)              # failure_state.npz, paraview/ of the old run
            for n in os.listdir(work):
                os.replace(work / n, out / n)
            os.rmdir(work)
    files = ["scene.json", *meta["files"]]
    try:
        traj = load_trajectory(final / "run.mcap", recover=status != "finished")
    except Exception as e:                 # noqa: BLE001 - a run that could not write its recording
        if status == "finished":
            raise
        traj = None
        failure = {**(failure or {}), "recording": f"not readable: {str(e).splitlines()[0] if str(e) else e}"}
    if paraview and status == "finished":
        from cellenv.export import export_paraview
        files.append(str(export_paraview(traj, final / "paraview").relative_to(final)))
    dist = traj.distance_travelled() if traj is not None else 0.0
    elapsed = sim.time - (restore["time"] if restore else 0.0)
    return {"scene": scene.name, "out": str(final), "status": status, "frames": len(traj) if traj is not None else 0,
            "steps": sim.step_count,
            "time": sim.time, "dt": sim.dt, "n_vertices": sim.mesh.n_vertices,
            "distance_travelled": dist, "mean_speed": dist / elapsed if elapsed else 0.0,
            "files": files, "failure": failure,
            "checkpoint": meta["checkpoint"], "signal": None if interrupted is None else signal.Signals(interrupted).name}
