"""Many cells in contact: k simulations stepped with one shared dt and coupled by a contact term
each (docs/theory/many_cells.md).

One step of :class:`Population`:

1. the contact pass of all cells at once (:class:`solver.physics.cell_contact.ContactField`);
2. every cell's velocity (its own forces plus the contact term's, its own friction plus ξ_c);
3. dt = the smallest of the cells' own steps, each shortened for the contact stiffness
   (1/dt_a = 1/dt_a⁰ + max_i k_i/(2 dt_safety ζ_i)), then scaled down (if needed) so that no vertex
   moves more than GAP_FRACTION/2 of its contact cap: no vertex reaches another membrane;
4. every cell steps by that dt (its own stepper, monitor and remeshing).

Cells must use the explicit stepper and a fixed dt (Scene.stepper = "explicit",
Scene.dt_control = "fixed"): the shared step is chosen from the velocities before any cell moves.
A cell whose step fails raises :class:`CellError` naming its index; the cells before it in the list
have then already taken the step (the population stops; it is never continued with a cell
removed).
"""
from __future__ import annotations

import json
import os
from typing import Callable

import numpy as np

from solver import checkpoint

from solver.contact.winding import edge_crossings, interpenetrations
from solver.errors import SolverError
from solver.mesh.mesh import Mesh
from solver.physics.cell_contact import GAP_FRACTION, CellContactTerm, ContactField
from solver.scene import Scene
from solver.simulation import Simulation, build_mesh

#: the population header's format name and version (population.json beside one checkpoint per cell)
FORMAT = "cellenv-population"
VERSION = 1
from solver.stepping.mesh_motion import ale_mesh_velocity


class CellError(SolverError):
    """A cell of a population failed: ``cell`` its index, ``cause`` the cell's own SolverError."""

    reason = "cell_failure"

    def __init__(self, cell: int, cause: SolverError):
        self.cell = int(cell)
        self.cause = cause
        self.reason = f"cell_{getattr(cause, 'reason', 'failure')}"
        super().__init__(f"cell {cell} failed: {cause}", step=cause.step, time=cause.time,
                         diagnostics=dict(cause.diagnostics, cell=int(cell)))


def _check_positive(name, value, allow_zero):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"Population({name}={value!r}) is invalid: allowed is a finite number "
                         f"{'>= 0' if allow_zero else '> 0'}") from None
    if not np.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise ValueError(f"Population({name}={value!r}) is invalid: allowed is a finite number "
                         f"{'>= 0' if allow_zero else '> 0'}")
    return v


class Population:
    """k cells in contact.

    Parameters
    ----------
    scenes : Scene, or a sequence of k Scenes
        Each cell's parameters (one Scene is used for every cell); closed meshes (icospheres) with
        ``stepper="explicit"`` and ``dt_control="fixed"``.
    centers : (k, 3) array
        Where each cell's mesh (built around the origin) is placed [l].
    cell_adhesion : W ≥ 0 [Γ₀], adhesion energy per contact area.
    cell_range : δ > 0 [l], range of the contact law (the barrier acts within δ/2).
    cell_friction : ξ_c ≥ 0 [Γ₀ τ/l²], friction per area added to membrane within δ of another cell.
    walls : optional sequence of walls (solver.Plane, Cylinder, Sphere, Box, Grid) shared by every cell;
        each cell's Scene gets them (with its own wall_range, wall_adhesion, wall_friction).
    meshes : optional sequence of k :class:`Mesh` (or (vertices, faces)), used instead of the scenes'
        icospheres and *not* moved by ``centers`` when given.
    terms : optional sequence of k sequences of extra :class:`solver.Term` per cell.
    edge_filter : bool, default False.  Also cap every vertex's step by its edges' distances to the
        other cells' edges (:mod:`solver.contact.edges`): then no edge passes through another
        membrane's edge between vertices within a step either.  It about doubles the cost of a step
        in contact (docs/theory/many_cells.md §4.4).

    The initial cells must not overlap (a vertex inside another cell, or touching it, is refused).
    """

    def __init__(self, scenes, centers, *, cell_adhesion: float = 0.0, cell_range: float = 0.1,
                 cell_friction: float = 0.0, walls=(), meshes=None, terms=None, edge_filter: bool = False):
        centers = np.asarray(centers, dtype=np.float64) if centers is not None else None
        if centers is None or centers.ndim != 2 or centers.shape[1] != 3:
            raise ValueError(f"Population(centers=...) has shape {None if centers is None else centers.shape}: "
                             f"allowed is (k, 3) with k >= 1")
        k = centers.shape[0]
        if k == 0:
            raise ValueError("Population(centers=...) has k = 0 cells: allowed is k >= 1")
        if not np.isfinite(centers).all():
            raise ValueError("Population(centers=...) has non-finite entries: allowed are finite positions")
        if isinstance(scenes, Scene):
            scenes = [scenes] * k
        scenes = list(scenes)
        if len(scenes) != k:
            raise ValueError(f"Population: {len(scenes)} scenes but {k} centers: allowed is one scene (for all) "
                             f"or one per center")
        for i, s in enumerate(scenes):
            if not isinstance(s, Scene):
                raise TypeError(f"Population scenes[{i}] is a {type(s).__name__}: allowed is a solver.Scene")
            if s.geometry == "periodic_patch":
                raise ValueError(f"Population scenes[{i}].geometry = {s.geometry!r}: allowed are closed meshes "
                                 f"(an icosphere); a periodic patch cannot be a cell")
            if s.stepper != "explicit":
                raise ValueError(f"Population scenes[{i}].stepper = {s.stepper!r}: allowed is 'explicit' (the shared "
                                 f"step is chosen from the velocities before any cell moves)")
            if s.dt_control != "fixed":
                raise ValueError(f"Population scenes[{i}].dt_control = {s.dt_control!r}: allowed is 'fixed' (the "
                                 f"population chooses one dt for all cells)")
            if s.wall_motion:
                raise ValueError(f"Population scenes[{i}].wall_motion is set: allowed is () (the shared step "
                                 f"guards walls at rest only)")
        if walls:
            import dataclasses
            for i, s in enumerate(scenes):
                if s.walls:
                    raise ValueError(f"Population(walls=...) and scenes[{i}].walls are both set: allowed is one "
                                     f"of them (Population's walls are shared by every cell)")
            # every cell's scene carries the shared walls (its wall_range, wall_adhesion, wall_friction)
            scenes = [dataclasses.replace(s, walls=tuple(walls) if not isinstance(walls, tuple) else walls)
                      for s in scenes]
        self.cell_adhesion = _check_positive("cell_adhesion", cell_adhesion, True)
        self.cell_range = _check_positive("cell_range", cell_range, False)
        self.cell_friction = _check_positive("cell_friction", cell_friction, True)
        if not isinstance(edge_filter, (bool, np.bool_)):
            raise ValueError(f"Population(edge_filter={edge_filter!r}) is invalid: allowed is True or False")
        self.edge_filter = bool(edge_filter)
        if meshes is not None and len(meshes) != k:
            raise ValueError(f"Population: {len(meshes)} meshes but {k} centers: allowed is one mesh per cell")
        if terms is not None and len(terms) != k:
            raise ValueError(f"Population: {len(terms)} term lists but {k} centers: allowed is one list per cell")

        placed = []
        for i, s in enumerate(scenes):
            if meshes is None:
                m = build_mesh(s)
                placed.append((m.vertices + centers[i], m.faces))
            else:
                try:
                    m = meshes[i] if isinstance(meshes[i], Mesh) else Mesh.from_arrays(*meshes[i])
                except (TypeError, ValueError) as e:
                    raise type(e)(f"Population meshes[{i}] is invalid ({e}): allowed is a solver.Mesh or a "
                                  f"(vertices (N, 3), faces (F, 3)) pair of a closed, outward-oriented surface") from None
                if m.is_periodic:
                    raise ValueError(f"Population meshes[{i}] is periodic: allowed are closed meshes")
                placed.append((m.vertices.copy(), m.faces))
        self._check_overlap(placed)

        self.field = ContactField(self.cell_range, self.cell_adhesion, self.cell_friction)
        self.field.edge_caps = self.edge_filter
        cells = []
        for i, s in enumerate(scenes):
            extra = list(terms[i]) if terms is not None else []
            try:
                sim = Simulation(s, placed[i], terms=[CellContactTerm(self.field, i), *extra])
            except (ValueError, TypeError) as e:
                raise type(e)(f"Population cell {i}: {e}") from None
            if sim.monitor is not None:
                sim.monitor.passive = False        # a cell's own energy may rise: its neighbours push it
            cells.append(sim)
        self.field.cells = cells
        self.cells = tuple(cells)
        self.time = 0.0
        self.step_count = 0
        self.dt_history = []
        self._base_dt = [c.dt for c in cells]
        self.k = k

    # -- checks ---------------------------------------------------------------------------------
    def _check_overlap(self, placed):
        inside = interpenetrations(placed)
        if inside.any():
            a, b = (int(x) for x in np.argwhere(inside)[0])
            raise ValueError(f"Population: the initial cells {a} and {b} overlap ({int(inside[a, b])} vertices of "
                             f"cell {a} lie inside cell {b}): allowed are cells that do not intersect (move the "
                             f"centers apart)")
        f = ContactField(1e-12)
        r = f.evaluate([v for v, _ in placed], [t for _, t in placed], [np.ones(len(v)) for v, _ in placed])
        if r.records[0].size:
            p, b = int(r.records[0][0]), int(r.records[1][0])
            a = int(np.searchsorted(r.offsets, p, side="right") - 1)
            raise ValueError(f"Population: the initial cells {a} and {b} touch (a vertex of cell {a} lies on cell "
                             f"{b}): allowed are cells a positive distance apart")

    def interpenetrations(self) -> np.ndarray:
        """(k, k) int: [a, b] the number of vertices of cell a inside cell b (winding number)."""
        return interpenetrations([(c._x, c.mesh.faces) for c in self.cells])

    def edge_crossings(self) -> np.ndarray:
        """(k, k) int: [a, b] the number of edges of cell a that pierce a triangle of cell b."""
        return edge_crossings([(c._x, c.mesh.faces) for c in self.cells])

    # -- stepping -------------------------------------------------------------------------------
    def _choose_dt(self):
        dt = np.inf
        for a, c in enumerate(self.cells):
            base = self._base_dt[a]
            rate = c._stiffness_rate()
            dt = min(dt, 1.0 / (1.0 / base + rate / (2.0 * c.scene.dt_safety)) if rate > 0 else base)
        alpha = 1.0
        for a, c in enumerate(self.cells):
            v = c._velocity()
            if c.scene.mesh_motion == "ale":
                w = ale_mesh_velocity(c._x, c.mesh.faces, v, c._A, c._vertex_normals, np.empty_like(v),
                                      normal_sums=c._vsum)
            else:
                w = v
            # every guard of the cell (the contact's caps, the walls' gaps) on the displacement it would take
            alpha = min(alpha, c.terms.step_fraction(c._state_term_geometry(), dt * w))
        if alpha < 1.0:
            dt *= alpha * (1.0 - 1e-9)        # every cell's own guard then passes the step whole
        return dt

    def step(self, n: int = 1) -> None:
        """Advance ``n`` shared steps."""
        for _ in range(int(n)):
            self.field.frozen = False
            self.field.state()                  # the pass at the step's start serves the whole step
            self.field.frozen = True
            try:
                current = None
                for a, c in enumerate(self.cells):
                    current = a
                    c._velocity()
                dt = self._choose_dt()
                for a, c in enumerate(self.cells):
                    current = a
                    c.dt = dt
                    c.step(1)
                    if c.dt == dt:        # (a remesh with automatic dt sets the cell's new own step)
                        c.dt = self._base_dt[a]
                    else:
                        self._base_dt[a] = c.dt
            except SolverError as e:
                if isinstance(e, CellError):
                    raise
                raise CellError(current, e) from e
            except (ValueError, FloatingPointError) as e:     # a term's contract broken inside a cell's step
                raise type(e)(f"Population cell {current}: {e}") from e
            finally:
                self.field.frozen = False
            self.dt_history.append((self.time, dt))
            self.time += dt
            self.step_count += 1

    def run(self, t_end: float | None = None, *, steps: int | None = None,
            observer: Callable[["Population"], None] | None = None, every: int = 1,
            progress: bool = False) -> None:
        """Step until ``time >= t_end`` (or for ``steps`` steps), calling ``observer(pop)`` at the start
        and every ``every`` steps; ``progress`` shows a tqdm bar."""
        if (t_end is None) == (steps is None):
            raise ValueError("give exactly one of t_end or steps")
        bar = None
        if progress:
            from tqdm import tqdm
            bar = tqdm(total=steps, unit="step", desc="population")
        if observer is not None:
            observer(self)
        done = 0
        while (steps is not None and done < steps) or (t_end is not None and self.time < t_end * (1 - 1e-12)):
            self.step(1)
            done += 1
            if observer is not None and done % every == 0:
                observer(self)
            if bar is not None:
                bar.update(1)
        if bar is not None:
            bar.close()

    # -- checkpoints ----------------------------------------------------------------------------
    def save_checkpoint(self, folder) -> str:
        """Write the population to ``folder`` (created if missing): ``population.json`` and one
        :mod:`solver.checkpoint` file per cell (``cell_000.npz``, ...).  :meth:`from_checkpoint` resumes
        it bitwise.  Returns the folder."""
        folder = os.fspath(folder)
        os.makedirs(folder, exist_ok=True)
        for a, c in enumerate(self.cells):
            checkpoint.save(c, os.path.join(folder, f"cell_{a:03d}.npz"))
        head = {"format": FORMAT, "version": VERSION, "k": self.k, "cell_adhesion": self.cell_adhesion,
                "cell_range": self.cell_range, "cell_friction": self.cell_friction, "edge_filter": self.edge_filter,
                "time": self.time,
                "step_count": self.step_count, "base_dt": list(self._base_dt),
                "dt_history": [list(x) for x in self.dt_history]}
        tmp = os.path.join(folder, ".population.json.tmp")
        with open(tmp, "w") as f:
            json.dump(head, f)
        os.replace(tmp, os.path.join(folder, "population.json"))
        return folder

    @classmethod
    def from_checkpoint(cls, folder) -> "Population":
        """The population saved in ``folder`` by :meth:`save_checkpoint`, ready to continue."""
        folder = os.fspath(folder)
        path = os.path.join(folder, "population.json")
        try:
            with open(path) as f:
                head = json.load(f)
        except FileNotFoundError:
            raise checkpoint.CheckpointError(f"{path!r} does not exist: allowed is a folder written by "
                                             f"Population.save_checkpoint") from None
        except (OSError, ValueError) as e:
            raise checkpoint.CheckpointError(f"{path!r} is not a readable population header: {e}") from None
        if not isinstance(head, dict) or head.get("format") != FORMAT or head.get("version") != VERSION:
            raise checkpoint.CheckpointError(f"{path!r}: header.format/version are not {FORMAT!r}/{VERSION}")
        k = head["k"]
        if not (isinstance(k, int) and k >= 1 and len(head["base_dt"]) == k):
            raise checkpoint.CheckpointError(f"{path!r}: header.k = {k!r} is invalid: allowed is an int >= 1 "
                                             f"matching base_dt")
        self = cls.__new__(cls)
        self.cell_adhesion = _check_positive("cell_adhesion", head["cell_adhesion"], True)
        self.cell_range = _check_positive("cell_range", head["cell_range"], False)
        self.cell_friction = _check_positive("cell_friction", head["cell_friction"], True)
        self.edge_filter = bool(head.get("edge_filter", False))
        self.field = ContactField(self.cell_range, self.cell_adhesion, self.cell_friction)
        self.field.edge_caps = self.edge_filter
        cells = []
        for a in range(k):
            p = os.path.join(folder, f"cell_{a:03d}.npz")
            meta, arrays = checkpoint.read(p)
            meta = dict(meta, terms=[t for t in meta.get("terms", []) if t.get("type") != "cell_contact"])
            kw = checkpoint.constructor_arguments(meta, arrays, p)
            kw["terms"] = [CellContactTerm(self.field, a), *kw["terms"]]
            sim = Simulation(**kw)
            checkpoint.restore_state(sim, meta, arrays, p)
            cells.append(sim)
        self.field.cells = cells
        self.cells = tuple(cells)
        self.k = k
        self.time = float(head["time"])
        self.step_count = int(head["step_count"])
        self.dt_history = [tuple(x) for x in head["dt_history"]]
        self._base_dt = [float(x) for x in head["base_dt"]]
        return self

    # -- measurements ---------------------------------------------------------------------------
    def contact_forces(self) -> np.ndarray:
        """(k, k, 3): [a, b] the contact force cell b exerts on cell a [Γ₀ l] (antisymmetric: Newton's
        third law).  The area part of the gradient sums to zero over each cell's vertices, so
        Σ_b [a, b] is cell a's whole net force Σ_i F_i (its own forces sum to zero too), which with
        friction only (no flow, ξ_c = 0) equals its summed friction force Σ_i ζ_i v_i.  A resting cell
        under ALE keeps a net contact force carried by the tangential slip of its contact rim (the
        mesh-pinned contact line; docs/theory/many_cells.md §4.5)."""
        return self.field.state().pair_force.copy()

    def contact_area(self, i: int, j: int) -> float:
        """Membrane area within δ of the other cell, the mean of cell i's (near j) and cell j's (near
        i) [l²]; 0 for i = j."""
        if i == j:
            return 0.0
        a = self.field.state().area_in_range
        return 0.5 * float(a[i, j] + a[j, i])

    @property
    def contact_energy(self) -> float:
        """The population's total contact energy [Γ₀ l²]."""
        return self.field.total_energy()

    @property
    def centroids(self) -> np.ndarray:
        """(k, 3) volume centroids."""
        return np.array([c.centroid for c in self.cells])
