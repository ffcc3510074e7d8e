"""Recording scripted solver runs: an observer for :meth:`solver.Simulation.run`.

>>> rec = Recorder(rrd="out/run.rrd", mcap="out/run.mcap", scene=sim.scene)   # doctest: +SKIP
>>> sim.run(steps=1000, observer=RecordingObserver(rec), every=10)
>>> rec.close()

or in one call, failure handling included: ``record_simulation_run(sim, "out/run", steps=1000)``.
"""
from __future__ import annotations

import numbers
from pathlib import Path

from .errors import NonFiniteFrameError
from .recorder import Recorder


class RecordingObserver:
    """``observer(sim)`` records the simulation's state.

    Each frame carries the energies (free: the solver computed them for the velocity); the
    full :meth:`solver.Simulation.diagnostics` (about two steps' worth of work at 2562
    vertices) every ``diagnostics_every`` frames (0: never).  The writer derives volume, area,
    centroid and speeds from the arrays in the background either way.
    """

    def __init__(self, recorder: Recorder, *, diagnostics_every: int = 0):
        if not (isinstance(diagnostics_every, numbers.Integral) and not isinstance(diagnostics_every, bool)
                and diagnostics_every >= 0):
            raise ValueError(f"diagnostics_every {diagnostics_every!r} is invalid: allowed is an integer >= 0")
        self.recorder = recorder
        self.diagnostics_every = int(diagnostics_every)
        self.calls = 0

    def __call__(self, sim) -> None:
        diag = None
        if self.diagnostics_every and self.calls % self.diagnostics_every == 0:
            diag = sim.diagnostics()
        self.calls += 1
        self.recorder.record_simulation(sim, diagnostics=diag)


def record_simulation_run(sim, out, *, steps: int | None = None, t_end: float | None = None, every: int = 1,
                          formats=("rrd", "mcap"), progress: bool = False, diagnostics_every: int = 0,
                          metadata: dict | None = None, on_frame=None, **recorder_options) -> dict:
    """Run ``sim`` and record it to ``out.rrd`` / ``out.mcap`` (``out`` without suffix).

    A :class:`solver.SolverError` ends the run: the frames so far and the failure are written
    and the summary's ``failure`` tells; other exceptions propagate after the files are closed.
    A frame the recorder refuses because it holds NaN/inf (:class:`~.errors.NonFiniteFrameError`,
    e.g. a user tension field turning NaN) ends the run the same way, with a ``"non_finite"``
    failure naming the field: the files hold only the finite frames before it.  The last state
    is recorded whatever ``every`` (unless it cannot be: then the failure is the last word).
    ``on_frame(sim)``, if given, is called after each recorded frame (e.g. to checkpoint)."""
    import solver
    out = Path(out)
    paths = {fmt: out.with_name(out.name + "." + fmt) for fmt in formats}
    unknown = set(paths) - {"rrd", "mcap"}
    if unknown:
        raise ValueError(f"formats {sorted(unknown)} are invalid: allowed are 'rrd', 'mcap'")
    meta = {"source": {"kind": "solver", "dt": sim.dt, "every": every}, "dt": sim.dt, **(metadata or {})}
    rec = Recorder(rrd=paths.get("rrd"), mcap=paths.get("mcap"), scene=sim.scene, metadata=meta,
                   **recorder_options)
    obs = RecordingObserver(rec, diagnostics_every=diagnostics_every)
    if on_frame is not None:
        record = obs

        def obs(sim):
            record(sim)
            on_frame(sim)
    failure = None
    try:
        sim.run(t_end=t_end, steps=steps, observer=obs, every=every, progress=progress)
    except (solver.SolverError, NonFiniteFrameError) as e:
        failure = e.as_dict() if isinstance(e, solver.SolverError) else e.as_failure()
        if not isinstance(e, NonFiniteFrameError):   # a refused frame is the last state: not again
            try:
                rec.record_simulation(sim, force=True)   # the last valid state
            except (solver.SolverError, NonFiniteFrameError) as last:
                failure["last_state"] = f"not recorded: {last}"
    except BaseException as e:
        rec.close(ended=f"{type(e).__name__}: {e}")
        raise
    result = rec.close(failure=failure, steps=sim.step_count, time=sim.time)
    return {**result, "failure": failure, "steps": sim.step_count, "time": sim.time,
            "paths": {k: str(v) for k, v in paths.items()}}
