"""Cell–cell contact as a :class:`~solver.physics.term.Term` of each cell of a population
(docs/theory/many_cells.md §4).

:class:`ContactField` evaluates the contact of all k cells at once (one hashed grid over every
triangle, :mod:`solver.contact.grid`; the pair pass of :mod:`solver.contact.pairs`) and keeps the
result while no cell has moved; :class:`CellContactTerm` is cell a's view of it:

* forces: the pair forces on a's vertices, as the point of a pair and as a vertex of the triangle;
* energy: Σ over the pairs a takes part in, E_a = Σ_{b≠a} (U_ab + U_ba), U_ab = Σ_{i∈a} A_i φ_½(d_i^b),
  so that the forces on a are −∂E_a/∂X_a with the other cells frozen (the population's total
  contact energy is Σ_{a<b} (U_ab + U_ba), :meth:`ContactField.total_energy`);
* area weights φ_i = Σ_b φ_½(d_i^b) of a's vertices; stiffness bounds; the contact-friction switch;
* :meth:`CellContactTerm.max_step_fraction`: every vertex moves by at most GAP_FRACTION/2 of its cap
  (the pair-aware gap of :mod:`solver.contact.pairs`), so no vertex comes nearer another membrane than
  1 − GAP_FRACTION of its distance in one step.

A pass at positions other than the cells' current ones (the solver's stability estimate, the
remesher, ``energy_at``) evaluates cell a against the others frozen at their current positions.
"""
from __future__ import annotations

import numpy as np

from solver.contact.edges import edge_candidates, edge_table, listed_edge_caps
from solver.contact.grid import TriangleGrid
from solver.contact.pairs import accumulate, candidate_pairs, contact_records, lagged_friction, listed_records
from solver.physics.term import Term
from solver.walls.law import BARRIER_ENERGY, WELL_POSITION, contact_law

#: the largest fraction of its gap to another membrane that a vertex pair may close in one step
GAP_FRACTION = 0.5


class _Result:
    """One contact pass over a set of cells: per-vertex arrays (concatenated) and per-pair sums."""

    __slots__ = ("force", "weights", "stiffness", "switch", "cap", "pair_force", "pair_energy", "records",
                 "offsets", "area_in_range", "friction_drive", "sw", "rw", "T", "A")


def _edge_pairs(X, E, owner_e, TE, owner_t, reach, grid, only):
    """(edge, edge) pairs of different cells closer than ``reach`` (``grid`` built with it)."""
    size = max(64, E.shape[0] // 4)
    while True:
        ce, cf = np.empty(size, np.int64), np.empty(size, np.int64)
        m = edge_candidates(X, E, owner_e, TE, owner_t, reach, grid.origin, grid.h, grid.mask, grid.dims,
                            grid.start, grid.entries, only, ce, cf)
        if m <= size:
            return ce[:m], cf[:m]
        size = m


class ContactField:
    """Contact of k membranes: range δ = ``range_`` [l] > 0, adhesion W = ``adhesion`` [Γ₀] ≥ 0 per
    contact area, contact friction ξ_c = ``friction`` [Γ₀ τ/l²] ≥ 0 per area (added per vertex within
    δ through the law's switch s(d)), barrier strength ``barrier`` [Γ₀] per contact area."""

    def __init__(self, range_: float, adhesion: float = 0.0, friction: float = 0.0,
                 barrier: float = BARRIER_ENERGY):
        self.range = float(range_)
        self.adhesion = float(adhesion)
        self.contact_friction = float(friction)
        self.barrier = float(barrier)
        self.cells = []                   # Simulation objects (duck-typed: _x, _A, mesh.faces, step_count)
        self._stamp = None
        self._state = None
        self._faces_ids = None
        self._cap_buffers = 0
        #: True while a population step runs: the pass of the step's start serves every cell (cells
        #: that already moved do not change the others' forces or caps within the step)
        self.frozen = False
        #: the state's pass uses a Verlet list (skin δ) instead of a grid query every step
        self.verlet = True
        self.verlet_builds = 0
        self._verlet = None
        self._edges = None
        self._edge_verlet = None
        #: the edge–edge pass lowers the caps too (solver.contact.edges), so that no edge passes
        #: through another membrane's edge within a step; off by default (it doubles the cost of a
        #: step in contact, many_cells.md §4.4): ``Population(edge_filter=True)`` turns it on
        self.edge_caps = False

    # -- the pass ---------------------------------------------------------------------------------
    def _owners(self, faces_list, sizes):
        offsets = np.zeros(len(sizes) + 1, dtype=np.int64)
        offsets[1:] = np.cumsum(sizes)
        T = np.concatenate([f.astype(np.int64) + offsets[a] for a, f in enumerate(faces_list)])
        owner_v = np.repeat(np.arange(len(sizes), dtype=np.int64), sizes)
        owner_t = np.repeat(np.arange(len(sizes), dtype=np.int64), [f.shape[0] for f in faces_list])
        return offsets, T, owner_v, owner_t

    def evaluate(self, X_list, faces_list, A_list, only: int = -1, topology=None, listed=False) -> _Result:
        """One pass over cells with positions ``X_list``, faces and vertex areas (``only`` ≥ 0: only the
        pairs cell ``only`` takes part in); ``topology``: (offsets, T, owner_v, owner_t) if known;
        ``listed``: use (and refresh when needed) the Verlet list of the population's state."""
        sizes = [x.shape[0] for x in X_list]
        k = len(sizes)
        offsets, T, owner_v, owner_t = topology if topology is not None else self._owners(faces_list, sizes)
        X = np.ascontiguousarray(np.concatenate(X_list), dtype=np.float64)
        A = np.ascontiguousarray(np.concatenate(A_list), dtype=np.float64)
        n = X.shape[0]
        delta = self.range
        cap = np.full(n, delta)
        E, TE, owner_e = self._edge_topology(T, owner_v) if self.edge_caps else (None, None, None)
        if listed:
            cand_p, cand_t, cand_e, cand_f = self._verlet_list(X, T, owner_v, owner_t, E, TE, owner_e)
        else:
            grid = TriangleGrid(X, T, delta)
            entry_owner = owner_t[grid.entries]
            if self.edge_caps:
                cand_e, cand_f = _edge_pairs(X, E, owner_e, TE, owner_t, delta, grid, int(only))
        size = max(64, self._cap_buffers, n // 4)
        while True:
            rp, rb, rt = (np.empty(size, np.int64) for _ in range(3))
            rd = np.empty(size)
            rw, rn = np.empty((size, 3)), np.empty((size, 3))
            cap[:] = delta
            if listed:
                m = listed_records(X, T, owner_t, delta, cand_p, cand_t, rp, rb, rt, rd, rw, rn, cap)
            else:
                m = contact_records(X, T, owner_v, owner_t, delta, grid.origin, grid.h, grid.mask, grid.dims,
                                    grid.start, grid.entries, entry_owner, rp, rb, rt, rd, rw, rn, cap, int(only))
            if m < 0:
                raise ValueError("a vertex is within the contact range of more than 16 other cells")
            if m <= size:
                break
            size = m
        self._cap_buffers = max(self._cap_buffers, m)
        # edge–edge pairs closer than δ lower their four vertices' caps too (solver.contact.edges)
        if self.edge_caps:
            listed_edge_caps(X, E, cand_e, cand_f, delta, cap)
        rp, rb, rt, rd, rw, rn = rp[:m], rb[:m], rt[:m], rd[:m], rw[:m], rn[:m]
        phi, dphi, ddphi, sw = (np.empty(m) for _ in range(4))
        # one side of a facing pair: half the adhesion and half the barrier (both sides count)
        contact_law(rd, delta, 0.5 * self.adhesion, 0.5 * self.barrier, WELL_POSITION, phi, dphi, ddphi, sw)
        r = _Result()
        r.force = np.zeros((n, 3))
        r.weights = np.zeros(n)
        r.stiffness = np.zeros(n)
        r.switch = np.zeros(n)
        r.pair_force = np.zeros((k, k, 3))
        r.pair_energy = np.zeros((k, k))
        accumulate(rp, rb, rt, rd, rw, rn, T, owner_v, A, phi, dphi, ddphi, sw, r.force, r.weights,
                   r.stiffness, r.switch, r.pair_force, r.pair_energy)
        r.cap = cap
        r.offsets = offsets
        r.records = (rp, rb, rt, rd)
        r.sw, r.rw, r.T, r.A = sw, rw, T, A
        r.friction_drive = None
        area = np.zeros((k, k))
        np.add.at(area, (owner_v[rp], rb), A[rp])
        r.area_in_range = area
        return r

    def _edge_topology(self, T, owner_v):
        """(E, TE, owner_e) of the concatenated triangles ``T`` (cached while T is the same array)."""
        c = self._edges
        if c is None or c[0] is not T:
            E, TE = edge_table(T)
            c = self._edges = (T, E, TE, np.ascontiguousarray(owner_v[E[:, 0]]))
        return c[1], c[2], c[3]

    def _verlet_list(self, X, T, owner_v, owner_t, E, TE, owner_e):
        """The (vertex, triangle) pairs and the (edge, edge) pairs closer than δ + skin at the last
        build (skin = δ), rebuilt when the connectivity changed or a vertex moved more than skin/2
        since: then every pair closer than δ now is in it (a pair's distance changes by at most the
        two displacements)."""
        skin = self.range
        v = self._verlet
        if (v is not None and v["T"] is T and v["X"].shape == X.shape
                and float(np.einsum("ij,ij->i", X - v["X"], X - v["X"]).max()) <= (0.5 * skin) ** 2):
            return (v["p"], v["t"]) + self._edge_list(X, T, owner_t, E, TE, owner_e)
        reach = self.range + skin
        grid = TriangleGrid(X, T, reach)
        entry_owner = owner_t[grid.entries]
        size = max(64, X.shape[0] // 2)
        while True:
            cp, ct = np.empty(size, np.int64), np.empty(size, np.int64)
            m = candidate_pairs(X, T, owner_v, owner_t, reach, grid.origin, grid.h, grid.mask, grid.dims,
                                grid.start, grid.entries, entry_owner, cp, ct)
            if m <= size:
                break
            size = m
        self._verlet = {"X": X.copy(), "T": T, "p": cp[:m], "t": ct[:m]}
        self.verlet_builds += 1
        ce, cf = self._edge_list(X, T, owner_t, E, TE, owner_e)
        return self._verlet["p"], self._verlet["t"], ce, cf

    def _edge_list(self, X, T, owner_t, E, TE, owner_e):
        """The (edge, edge) pairs closer than δ + skin at its last build (skin = δ), rebuilt like the
        vertex list when a vertex moved more than skin/2 since."""
        if E is None:
            return None, None
        skin = self.range
        v = self._edge_verlet
        if (v is not None and v["T"] is T and v["X"].shape == X.shape
                and float(np.einsum("ij,ij->i", X - v["X"], X - v["X"]).max()) <= (0.5 * skin) ** 2):
            return v["e"], v["f"]
        reach = self.range + skin
        grid = TriangleGrid(X, T, reach)
        ce, cf = _edge_pairs(X, E, owner_e, TE, owner_t, reach, grid, -1)
        self._edge_verlet = {"X": X.copy(), "T": T, "e": ce, "f": cf}
        return ce, cf

    # -- the population's current state -------------------------------------------------------------
    def _current_stamp(self):
        return tuple((id(c._x), id(c.mesh.faces), c.step_count, c.time) for c in self.cells)

    def state(self) -> _Result:
        """The pass at the cells' current positions (recomputed only after a cell moved)."""
        if self.frozen and self._state is not None:
            return self._state
        stamp = self._current_stamp()
        if self._state is None or stamp != self._stamp:
            faces = [c.mesh.faces for c in self.cells]
            fid = tuple(id(f) for f in faces)
            if fid != self._faces_ids:
                self._topology = self._owners(faces, [c._x.shape[0] for c in self.cells])
                self._faces_ids = fid
            self._state = st = self.evaluate([c._x for c in self.cells], faces, [c._A for c in self.cells],
                                             topology=self._topology, listed=self.verlet)
            self._stamp = stamp
            if self.contact_friction > 0 and st.records[0].size:
                # relative-velocity friction: the other membrane's velocity of the previous step drives it
                V = np.concatenate([c._v_prev if c._v_prev is not None and c._v_prev.shape == c._x.shape
                                    else np.zeros_like(c._x) for c in self.cells])
                st.friction_drive = np.zeros_like(V)
                lagged_friction(st.records[0], st.records[2], st.rw, st.sw, st.T, st.A, V, self.contact_friction,
                                st.friction_drive)
        return self._state

    def invalidate(self) -> None:
        self._state = None

    def total_energy(self) -> float:
        """Σ_a Σ_{i∈a} A_i Σ_b φ_½(d_i^b) [Γ₀ l²]: the population's contact energy."""
        return float(self.state().pair_energy.sum())

    def cell_view(self, a: int, X, faces, A) -> dict:
        """Cell a's share of a pass at positions ``X`` (n_a, 3) (faces, areas ``A``) with the other cells
        frozen at their current positions; only the cells whose boxes come within δ take part."""
        lo, hi = X.min(axis=0) - self.range, X.max(axis=0) + self.range
        idx = [a]
        for b, c in enumerate(self.cells):
            if b != a and not (np.any(c._x.max(axis=0) < lo) or np.any(c._x.min(axis=0) > hi)):
                idx.append(b)
        Xs = [X] + [self.cells[b]._x for b in idx[1:]]
        Fs = [faces] + [self.cells[b].mesh.faces for b in idx[1:]]
        As = [A] + [self.cells[b]._A for b in idx[1:]]
        r = self.evaluate(Xs, Fs, As, only=0)
        n = X.shape[0]
        return self._view(r, 0, n)

    def _view(self, r: _Result, a: int, n: int) -> dict:
        o = int(r.offsets[a])
        s = slice(o, o + n)
        energy = float(r.pair_energy[a].sum() + r.pair_energy[:, a].sum())
        return {"force": r.force[s], "weights": r.weights[s], "stiffness": r.stiffness[s], "switch": r.switch[s],
                "cap": r.cap[s], "energy": energy}

    def state_view(self, a: int) -> dict:
        c = self.cells[a]
        st = self.state()
        v = self._view(st, a, c._x.shape[0])
        if st.friction_drive is not None:
            o = int(st.offsets[a])
            v["drive"] = st.friction_drive[o:o + c._x.shape[0]]
        return v


class CellContactTerm(Term):
    """Cell ``index``'s contact with the other cells of ``field`` (see the module).  Inactive (no force)
    until the field lists the cell (a population builds its cells first, then the field)."""

    name = "cell_contact"

    def __init__(self, field: ContactField, index: int):
        self.field = field
        self.index = int(index)
        self._key = None
        self._geometry = None
        self._view = None

    def _get(self, geometry):
        f = self.field
        if len(f.cells) <= self.index:
            return None
        cell = f.cells[self.index]
        if geometry.X.base is cell._x or geometry.X is cell._x:
            if not (f.frozen and f._state is not None
                    and f._stamp[self.index][:2] != (id(cell._x), id(cell.mesh.faces))):
                return f.state_view(self.index)
            # (remeshed within a frozen step: this cell against the others' current positions)
        key = f._current_stamp()             # the pass is cached for this geometry object (held, so that
        if self._geometry is not geometry or self._key != key or self._view is None:   # no id is reused)
            self._view = f.cell_view(self.index, np.asarray(geometry.X), geometry.faces, np.asarray(geometry.A))
            self._key = key
            self._geometry = geometry
        return self._view

    def add_forces(self, geometry, out) -> float:
        """out (N, 3) += the contact forces on this cell's vertices (the area part is
        :meth:`area_weights`); returns E_a [Γ₀ l²]."""
        v = self._get(geometry)
        if v is None:
            return 0.0
        out += v["force"]
        if "drive" in v:                       # the state's relative-velocity friction (not conservative)
            out += v["drive"]
        return v["energy"]

    def area_weights(self, geometry):
        v = self._get(geometry)
        return None if v is None else v["weights"]

    def normal_stiffness(self, geometry):
        """(N,) Gershgorin bound of the contact Hessian's rows [force/length]."""
        v = self._get(geometry)
        return None if v is None else v["stiffness"]

    def friction(self, geometry):
        """(N,) ξ_c Σ_b s(d_i^b): the contact friction of membrane within δ of another cell, on the
        velocity relative to the other membrane's (of the previous step) at the closest point: the
        diagonal here, the other's velocity as a force in :meth:`add_forces` (at the current state)."""
        if self.field.contact_friction == 0.0:
            return None
        v = self._get(geometry)
        return None if v is None else self.field.contact_friction * v["switch"]

    def config(self) -> dict:
        """``{"type": "cell_contact", "index": i}``: a population's checkpoint rebuilds the term itself
        (:meth:`solver.Population.from_checkpoint`); a single cell's checkpoint cannot resume it."""
        return {"type": "cell_contact", "index": self.index}

    def max_step_fraction(self, geometry, displacement) -> float:
        """Largest α ≤ 1 with α |u_i| ≤ (GAP_FRACTION/2) cap_i for every vertex."""
        v = self._get(geometry)
        if v is None:
            return 1.0
        u = np.sqrt(np.einsum("ij,ij->i", displacement, displacement))
        lim = 0.5 * GAP_FRACTION * v["cap"]
        with np.errstate(divide="ignore", invalid="ignore"):
            q = np.where(u > lim, lim / u, 1.0)
        return float(min(1.0, q.min())) if q.size else 1.0
