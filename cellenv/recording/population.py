"""Recording k cells in contact (a :class:`solver.Population`) to ``.rrd`` and MCAP files.

>>> rec = PopulationRecorder(rrd="run.rrd", mcap="run.mcap", population=pop)     # doctest: +SKIP
>>> pop.run(steps=100, observer=rec.record_population, every=10)
>>> rec.close()

or in one call: ``record_population_run(pop, "out/run", steps=100, every=10)``.

A population frame is one ``cellenv.RawState`` holding the k cells' arrays concatenated in cell
order (vertices, tension, velocities; faces as indices into the concatenation) with
``cell_offsets`` (k + 1,): cell i owns vertices ``cell_offsets[i]:cell_offsets[i + 1]``.  So the MCAP
raw state stores every cell bitwise, and :func:`.population_loader.load_population` splits it back
into k per-cell trajectories.  The frame's diagnostics hold ``energy`` (the sum), ``cells`` (per cell:
``energy``, ``volume``, ``area``, ``centroid``), ``contact_forces`` (k, k, 3) [Γ₀ l] ([a, b]: the force
cell b exerts on cell a), ``contact_area`` (k, k) [l²] (:meth:`solver.Population.contact_area`) and,
with walls, ``wall_forces`` (n_walls, 3) and ``contact_area_walls`` (n_walls,) summed over the cells.

Drawn: each cell its own entity ``world/cells/<i>`` in rerun (tension colours on the recording's one
range, as for a single cell), the population's centroid and path; per-cell series
``cells/<quantity>/<i>`` (speed, volume change, contact area, contact force) with their plots; walls as
for a single cell (:mod:`.walls`).  Foxglove (the MCAP's ``/cell/mesh``) draws each cell as its own
entity ``cells/<i>`` the same way.  Every cell's ``.rrd`` frame and triangle list carries its CRC-32
(:mod:`.integrity`), checked by :func:`.population_loader.load_population`.  The metadata's
``population`` holds k, the contact law, every cell's Scene and the preset's name.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import NonFiniteFrameError
from .recorder import Recorder


def _population_metadata(pop, preset: str | None) -> dict:
    return {"k": int(pop.k), "cell_adhesion": float(pop.cell_adhesion), "cell_range": float(pop.cell_range),
            "cell_friction": float(pop.cell_friction), "preset": preset,
            "scenes": [c.scene.to_dict() for c in pop.cells]}


def _is_population(pop) -> bool:
    from solver.population import Population
    return isinstance(pop, Population)


class PopulationRecorder:
    """Record a population's frames; the options are :class:`.recorder.Recorder`'s.

    ``population`` (a :class:`solver.Population`) fixes k, the metadata and the colour range (the first
    cell's Scene, as a single cell's recording uses its Scene).  Frames come from
    :meth:`record_population` (a population's state) or :meth:`record` (k cells' arrays)."""

    def __init__(self, rrd=None, mcap=None, *, population, preset: str | None = None, metadata: dict | None = None,
                 **recorder_options):
        if not _is_population(population):
            raise TypeError(f"PopulationRecorder(population=...) is a {type(population).__name__}: allowed is a "
                            f"solver.Population")
        self.k = int(population.k)
        meta = {"population": _population_metadata(population, preset), **(metadata or {})}
        recorder_options.setdefault("store_velocities", False)
        self.recorder = Recorder(rrd=rrd, mcap=mcap, scene=population.cells[0].scene, metadata=meta,
                                 **recorder_options)
        self.paths = self.recorder.paths
        self._faces = None                  # (per-cell faces as given, concatenated faces)

    @property
    def frames(self) -> int:
        return self.recorder.frames

    def record(self, *, time: float, step: int, cells, contact_forces=None, contact_area=None,
               diagnostics: dict | None = None, walls=None, force: bool = False) -> bool:
        """Record k cells: ``cells`` a sequence of k mappings with ``vertices`` (N_i, 3), ``faces`` (F_i, 3)
        (indices into that cell's vertices) and optionally ``tension`` (N_i,), ``velocities`` (N_i, 3);
        ``contact_forces`` (k, k, 3) and ``contact_area`` (k, k) go into the diagnostics.  Bad input raises
        a ValueError naming ``cells[i].<field>``; nothing of such a frame is written."""
        cells = list(cells) if not isinstance(cells, (str, bytes, dict)) and hasattr(cells, "__iter__") else None
        if cells is None or len(cells) != self.k:
            raise ValueError(f"cells has {'no sequence' if cells is None else len(cells)} entries: allowed is a "
                             f"sequence of k = {self.k} cells (this recording's population)")
        Xs, Fs, Ts, Vs = [], [], [], []
        for i, c in enumerate(cells):
            if not hasattr(c, "get"):
                raise ValueError(f"cells[{i}] is a {type(c).__name__}: allowed is a mapping with vertices, faces, "
                                 f"tension, velocities")
            X = np.asarray(c.get("vertices"), dtype=np.float64) if c.get("vertices") is not None else None
            if X is None or X.ndim != 2 or X.shape[1:] != (3,) or not len(X):
                raise ValueError(f"cells[{i}].vertices has shape {None if X is None else X.shape}: allowed is "
                                 f"(N, 3) with N >= 1")
            F = np.asarray(c.get("faces")) if c.get("faces") is not None else None
            if F is None or F.ndim != 2 or F.shape[1:] != (3,) or F.dtype.kind not in "iu" or not len(F) \
                    or F.min() < 0 or F.max() >= len(X):
                raise ValueError(f"cells[{i}].faces are invalid: allowed is an (F, 3) integer array indexing that "
                                 f"cell's {len(X)} vertices")
            for name, width, out in (("tension", None, Ts), ("velocities", 3, Vs)):
                v = c.get(name)
                if v is None:
                    out.append(None)
                    continue
                a = np.asarray(v, dtype=np.float64)
                want = (len(X),) if width is None else (len(X), 3)
                if a.shape != want:
                    raise ValueError(f"cells[{i}].{name} has shape {a.shape}: allowed is {want}")
                out.append(a)
            Xs.append(X)
            Fs.append(F)
        for name, arrs in (("tension", Ts), ("velocities", Vs)):
            given = [a is not None for a in arrs]
            if any(given) and not all(given):
                raise ValueError(f"cells[{given.index(False)}].{name} is missing: allowed is {name} for every cell "
                                 f"or for none")
        offsets = np.concatenate([[0], np.cumsum([len(X) for X in Xs])]).astype(np.int64)
        faces = self._concat_faces(Fs, offsets)
        diag = dict(diagnostics or {})
        for name, value, shape in (("contact_forces", contact_forces, (self.k, self.k, 3)),
                                   ("contact_area", contact_area, (self.k, self.k))):
            if value is None:
                continue
            a = np.asarray(value, dtype=np.float64)
            if a.shape != shape:
                raise ValueError(f"{name} has shape {a.shape}: allowed is {shape} (k = {self.k})")
            diag[name] = a.tolist()
        return self.recorder.record(time=time, step=step, vertices=np.concatenate(Xs), faces=faces,
                                    tension=None if Ts[0] is None else np.concatenate(Ts),
                                    velocities=None if Vs[0] is None else np.concatenate(Vs),
                                    diagnostics=diag, walls=walls, force=force, cell_offsets=offsets)

    def _concat_faces(self, Fs, offsets):
        last = self._faces
        if last is not None and len(last[0]) == len(Fs) and all(
                a is b or (a.shape == b.shape and np.array_equal(a, b)) for a, b in zip(last[0], Fs)):
            return last[1]                               # the same object: the recorder sees no new topology
        faces = np.concatenate([F.astype(np.int64) + o for F, o in zip(Fs, offsets[:-1])])
        self._faces = ([np.array(F, copy=True) for F in Fs], faces)
        return faces

    def record_population(self, pop, *, force: bool = False) -> bool:
        """Record a :class:`solver.Population`'s current state (an observer for ``pop.run``)."""
        if not _is_population(pop):
            raise TypeError(f"record_population(pop) got a {type(pop).__name__}: allowed is a solver.Population")
        if pop.k != self.k:
            raise ValueError(f"record_population: the population has k = {pop.k} cells: allowed is this "
                             f"recording's k = {self.k}")
        if not force and self.recorder.calls % self.recorder.stride:
            self.recorder.calls += 1
            return False
        cells, per_cell, total = [], [], 0.0
        walls = pop.cells[0].scene.walls
        wf = np.zeros((len(walls), 3))
        wa = np.zeros(len(walls))
        for c in pop.cells:
            en = c.energies
            total += en.total
            per_cell.append({"energy": en.total, "volume": c.volume, "area": c.area, "centroid": c.centroid.tolist()})
            cells.append({"vertices": c.vertices, "faces": c.faces, "tension": c.tension_values})
            if walls:
                wf += c.wall_forces()
                wa += c.contact_area()
        k = pop.k
        area = np.array([[pop.contact_area(i, j) for j in range(k)] for i in range(k)])
        diag = {"energy": total, "cells": per_cell}
        if walls:
            diag["wall_forces"] = wf.tolist()
            diag["contact_area_walls"] = wa.tolist()
        return self.record(time=pop.time, step=pop.step_count, cells=cells, contact_forces=pop.contact_forces(),
                           contact_area=area, diagnostics=diag, walls=walls if walls else None, force=True)

    def flush(self, wait: bool = True) -> int:
        return self.recorder.flush(wait)

    def close(self, **summary) -> dict:
        return self.recorder.close(**summary)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        return self.recorder.__exit__(exc_type, exc, tb)


def record_population_run(pop, out, *, steps: int | None = None, t_end: float | None = None, every: int = 1,
                          formats=("rrd", "mcap"), progress: bool = False, preset: str | None = None,
                          metadata: dict | None = None, on_frame=None, **recorder_options) -> dict:
    """Run ``pop`` and record it to ``out.rrd`` / ``out.mcap`` (``out`` without suffix); the population
    counterpart of :func:`.observer.record_simulation_run`: a :class:`solver.SolverError` (e.g. a
    :class:`solver.population.CellError` naming the cell) ends the run, the frames so far, the last
    state and the failure are written and returned in ``failure``."""
    import solver
    out = Path(out)
    paths = {fmt: out.with_name(out.name + "." + fmt) for fmt in formats}
    unknown = set(paths) - {"rrd", "mcap"}
    if unknown:
        raise ValueError(f"formats {sorted(unknown)} are invalid: allowed are 'rrd', 'mcap'")
    meta = {"source": {"kind": "population", "every": every}, **(metadata or {})}
    rec = PopulationRecorder(rrd=paths.get("rrd"), mcap=paths.get("mcap"), population=pop, preset=preset,
                             metadata=meta, **recorder_options)

    def obs(p):
        rec.record_population(p)
        if on_frame is not None:
            on_frame(p)
    failure = None
    try:
        pop.run(t_end=t_end, steps=steps, observer=obs, every=every, progress=progress)
        if pop.step_count % every:
            rec.record_population(pop, force=True)           # the last state, whatever ``every``
    except (solver.SolverError, NonFiniteFrameError) as e:
        failure = e.as_dict() if isinstance(e, solver.SolverError) else e.as_failure()
        if not isinstance(e, NonFiniteFrameError):
            try:
                rec.record_population(pop, force=True)
            except (solver.SolverError, NonFiniteFrameError) as last:
                failure["last_state"] = f"not recorded: {last}"
    except BaseException as e:
        rec.recorder.close(ended=f"{type(e).__name__}: {e}")
        raise
    result = rec.close(failure=failure, steps=pop.step_count, time=pop.time)
    return {**result, "failure": failure, "steps": pop.step_count, "time": pop.time,
            "paths": {k: str(v) for k, v in paths.items()}}
