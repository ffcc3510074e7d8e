"""Trajectory recording: rerun ``.rrd`` and MCAP files, loaders, crash recovery.

* :class:`Recorder` — frames in, files out, written by a background process;
* :class:`RecordingObserver` / :func:`record_simulation_run` — for scripted solver runs;
* :class:`RecordTrajectory` — Gymnasium wrapper, one file per episode;
* :func:`load_trajectory` — both formats back to per-frame numpy arrays and metadata;
* :class:`PopulationRecorder` / :func:`record_population_run` / :func:`load_population` — k cells in
  contact (a :class:`solver.Population`), each cell its own entity, per-cell trajectories back;
* :func:`recover_mcap` / :func:`recover_rrd` — salvage files of a killed writer.

A frame holding NaN or inf is refused (:class:`NonFiniteFrameError`, naming the field and the
frame): nothing non-finite is ever written, and the files written so far stay readable.
"""
from .errors import NonFiniteFrameError, RecordingError, RecordingFormatError
from .frame import Frame
from .loaders import Trajectory, load_trajectory
from .observer import RecordingObserver, record_simulation_run
from .population import PopulationRecorder, record_population_run
from .population_loader import PopulationTrajectory, load_population
from .recorder import Recorder
from .recovery import recover_mcap, recover_rrd

__all__ = ["Frame", "NonFiniteFrameError", "PopulationRecorder", "PopulationTrajectory", "RecordTrajectory", "Recorder",
           "RecordingError", "RecordingFormatError", "RecordingObserver", "Trajectory", "load_population",
           "load_trajectory", "record_population_run", "record_simulation_run", "recover_mcap", "recover_rrd"]


def __getattr__(name):
    if name == "RecordTrajectory":              # imports gymnasium only when asked for
        from .wrapper import RecordTrajectory
        return RecordTrajectory
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
