"""Checkpoint and resume: a :class:`~solver.simulation.Simulation` to one ``.npz`` file and back.

This module takes a simulation's state and gives back the pieces to rebuild one; it never imports
:mod:`solver.simulation` (:meth:`Simulation.from_checkpoint` assembles them).

What is saved is everything the future of the run depends on, so a resumed run is bitwise
identical to an uninterrupted one: the scene, the current mesh (positions and faces), time, step
count, dt and its stability estimate and cap, the reference volume and Π₀, the velocity history
that warm-starts the solves (and the semi-implicit correction's), the adaptive-dt controller's
memory, the tension field (uniform, polarized or per-vertex), the blow-up monitor's memory, the
remeshing trigger and step-size tracker, the dt history, the regulator's amounts and its diffusion
limit (``Scene.regulator``; a source callable cannot be saved), and optionally a numpy ``Generator``'s
state (an RL or jitter RNG that drives the run).

Format: ``numpy.savez`` arrays plus one JSON metadata string (``format``: ``cellenv-checkpoint``,
``version``: 1); nothing is pickled and loading uses ``allow_pickle=False``.  The file is written
to a temporary name in the target folder and renamed, so an interrupted save never leaves a
half-written checkpoint.  Custom Python objects (a callable flow, a tension class of your own)
cannot be saved; :func:`save` says so instead of writing a checkpoint that would not resume.
"""
from __future__ import annotations

import json
import os
import tempfile

import numpy as np

from solver.physics.flows import CallableFlow
from solver.scene import Scene
from solver.physics.tension import PolarizedTension, UniformTension, VertexTension

FORMAT = "cellenv-checkpoint"
VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint cannot be written or read (names the file and the reason)."""


def _tension_state(tension, arrays):
    if isinstance(tension, UniformTension):
        return {"kind": "uniform", "gamma0": tension.gamma0}
    if isinstance(tension, PolarizedTension):
        arrays["tension_direction"] = np.asarray(tension.direction, dtype=np.float64)
        return {"kind": "polarized", "gamma0": tension.gamma0, "gamma1": tension.gamma1}
    if isinstance(tension, VertexTension):
        arrays["tension_values"] = np.asarray(tension.values, dtype=np.float64)
        return {"kind": "vertex"}
    raise CheckpointError(f"cannot checkpoint a tension of type {type(tension).__name__}: allowed are "
                          f"UniformTension, PolarizedTension and VertexTension")


def _make_tension(meta, arrays):
    kind = meta["kind"]
    if kind == "uniform":
        return UniformTension(meta["gamma0"])
    if kind == "polarized":
        t = PolarizedTension(meta["gamma0"], meta["gamma1"], arrays["tension_direction"])
        t.direction = np.array(arrays["tension_direction"])      # exactly the saved unit vector
        return t
    if kind == "vertex":
        return VertexTension(np.array(arrays["tension_values"]))
    raise CheckpointError(f"unknown tension kind {kind!r} in checkpoint")


def save(sim, path, *, rng: np.random.Generator | None = None) -> str:
    """Write ``sim`` (and optionally ``rng``'s state) to ``path`` (``.npz`` is appended if missing).

    Returns the path written.  Raises :class:`CheckpointError` for state that cannot be saved.
    """
    path = os.fspath(path)
    if not path.endswith(".npz"):
        path += ".npz"
    if isinstance(sim.flow, CallableFlow) or type(sim.flow) is not type(sim._make_flow(None)):
        raise CheckpointError(f"cannot checkpoint a simulation with a flow of its own ({type(sim.flow).__name__}): "
                              f"allowed is the scene's flow (Scene.flow = none, uniform, shear)")
    reg = sim._regulator
    if reg is not None and reg.source is not None:
        raise CheckpointError("cannot checkpoint a simulation with a regulator source (a Python callable): "
                              "allowed is set_regulator_source(None)")
    arrays = {"vertices": np.asarray(sim._x, dtype=np.float64),
              "faces": np.asarray(sim.mesh.faces, dtype=np.int64),
              "dt_history": sim.dt_history}
    stab = sim._stabilizer
    optional = {"v_prev": sim._v_prev, "v_prev2": sim._v_prev2, "w_prev": sim._w_prev,
                "stab_x": None if stab is None else stab._x,
                "stab_x_prev": None if stab is None else stab._x_prev}
    if reg is not None:
        optional["regulator_amount"] = reg.n
    for k, v in optional.items():
        if v is not None:
            arrays[k] = np.asarray(v, dtype=np.float64)
    mon = sim.monitor
    meta = {
        "format": FORMAT, "version": VERSION,
        "scene": sim.scene.to_dict(),
        "time": sim.time, "step_count": sim.step_count, "dt": sim.dt, "dt_stability": sim.dt_stability,
        "dt_max": sim._dt_max, "dt_prev": sim._dt_prev, "length_scale": sim._length_scale,
        "v_ref": sim.v_ref, "pi0": sim.pi0,
        "tension": None if reg is not None else _tension_state(sim.tension, arrays),
        "dt_regulator": sim.dt_regulator, "regulator_pending": sim._regulator_pending,
        "tension_on": bool(sim.force_model.tension_on),
        "monitor": None if mon is None else {"passive": mon.passive, "flicker_run": mon._flicker_run,
                                             "last_energy": mon._last_energy},
        "remesh_trigger": None if sim._remesh_trigger is None else
        {"steps": sim._remesh_trigger.steps, "displacement": sim._remesh_trigger.displacement},
        "dt_tracker": None if sim._dt_tracker is None else
        {k: getattr(sim._dt_tracker, k) for k in ("omega0", "c", "age", "full_estimates")},
        "l_d": getattr(sim, "l_d", None),
        "remesh_passes": len(sim.remesh_history),
        "rng": None if rng is None else rng.bit_generator.state,
        "rng_kind": None if rng is None else type(rng.bit_generator).__name__,
    }
    arrays["meta"] = np.array(json.dumps(meta))
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise CheckpointError(f"cannot write checkpoint {path!r}: folder {folder!r} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=".checkpoint-", suffix=".npz", dir=folder)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)            # mkstemp's 0600 → the permissions of any new file
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def read(path):
    """The ``(meta, arrays)`` of the checkpoint at ``path``: its JSON header and its numpy arrays.

    Raises :class:`CheckpointError` naming the file if it is missing, not an ``.npz``, or not a
    cellenv checkpoint of a supported version.
    """
    path = os.fspath(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint {path!r} does not exist")
    except (ValueError, OSError, EOFError) as e:
        raise CheckpointError(f"{path!r} is not a readable checkpoint (.npz): {e}")
    try:
        meta = json.loads(str(arrays.pop("meta")))
    except (KeyError, json.JSONDecodeError):
        raise CheckpointError(f"{path!r} is not a cellenv checkpoint (no metadata)")
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{path!r} is not a cellenv checkpoint (format {meta.get('format')!r})")
    if meta.get("version") != VERSION:
        raise CheckpointError(f"{path!r}: checkpoint version {meta.get('version')!r} is not supported "
                              f"(allowed: {VERSION})")
    return meta, arrays


def constructor_arguments(meta, arrays) -> dict:
    """Keyword arguments of ``Simulation(...)`` that rebuild the saved run's scene, mesh and tension."""
    scene = Scene(**{k: tuple(v) if isinstance(v, list) else v for k, v in meta["scene"].items()})
    tension = None if scene.regulator else _make_tension(meta["tension"], arrays)
    restore = {k: meta[k] for k in ("length_scale", "v_ref", "pi0", "dt_stability", "dt", "dt_max", "l_d")}
    override = meta["tension_on"] and not scene.has_tension and not scene.regulator      # a tension passed to Simulation(...)
    return dict(scene=scene, mesh=(np.array(arrays["vertices"]), np.array(arrays["faces"])),
                tension=tension if override else None, check_stability=False, _restore=restore)


def restore_state(sim, meta, arrays) -> None:
    """Put the saved time, step history, warm starts and controller memories into ``sim``, a
    simulation built from :func:`constructor_arguments`."""
    if sim._regulator is not None:
        sim._regulator.set_amounts(np.array(arrays["regulator_amount"]), sim._A)
        sim.dt_regulator = meta["dt_regulator"]
        sim._regulator_pending = meta["regulator_pending"]
    else:
        sim.tension = _make_tension(meta["tension"], arrays)
    sim.time, sim.step_count = meta["time"], meta["step_count"]
    sim._dt_prev = meta["dt_prev"]
    sim._v_prev = _optional(arrays, "v_prev")
    sim._v_prev2 = _optional(arrays, "v_prev2")
    sim._w_prev = _optional(arrays, "w_prev")
    if sim._stabilizer is not None:
        if "stab_x" in arrays:
            sim._stabilizer._x[:] = arrays["stab_x"]
        sim._stabilizer._x_prev = _optional(arrays, "stab_x_prev")
    sim._dt_history = [tuple(r) for r in np.asarray(arrays["dt_history"]).tolist()]
    mon = meta["monitor"]
    if sim.monitor is not None and mon is not None:
        sim.monitor.passive = mon["passive"]
        sim.monitor._flicker_run = mon["flicker_run"]
        sim.monitor._last_energy = mon["last_energy"]
    if meta["remesh_trigger"] is not None and sim._remesh_trigger is not None:
        sim._remesh_trigger.steps = meta["remesh_trigger"]["steps"]
        sim._remesh_trigger.displacement = meta["remesh_trigger"]["displacement"]
    if meta["dt_tracker"] is not None and sim._dt_tracker is not None:
        for k, v in meta["dt_tracker"].items():
            setattr(sim._dt_tracker, k, v)


def saved_rng(meta) -> np.random.Generator | None:
    """The numpy ``Generator`` saved with the checkpoint (None if none was saved)."""
    if meta["rng"] is None:
        return None
    bitgen = getattr(np.random, meta["rng_kind"])()
    bitgen.state = meta["rng"]
    return np.random.Generator(bitgen)


def _optional(arrays, key):
    return np.array(arrays[key]) if key in arrays else None
