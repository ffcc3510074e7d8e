"""Dynamic remeshing of a closed membrane mesh with gap correction (docs/theory/numerics.md §1, docs/theory/model.md §2.6).

One *pass* (:meth:`Remesher.run`) does, in this order:

1. **split** sweep: edges longer than ``4/3 l_d`` at their chord midpoints (exact: no change of
   V, A_t, M_t); a long edge that violates Delaunay is flipped instead when allowed (splitting it
   would leave a very short edge to the obtuse corner);
2. **collapse** sweep: edges shorter than ``4/5 l_d`` (forced: the shortest edge of a face below
   the quality floor, or an edge below 0.6 l_d), into the Hermite midpoint, the enclosed volume
   restored exactly by a normal shift of the kept vertex (correction on);
3. **flip** sweeps: forced (bad faces; Delaunay violations on pairs with an angle below
   ``quality_deg``), intrinsic-Delaunay and valence-improving flips of near-planar quads;
4. **relaxation + correction**: a tangential relaxation step of fraction λ_r, projected so that
   the first-order changes it causes in V, A_t, M_t, U and the volume centroid vanish, plus the
   first-order Gauss–Newton step that removes the changes the operations left, and an exact
   volume step (:mod:`solver.remesh.correction`).

Walls (the model's contact term among ``terms``): no vertex ends a pass inside a wall or closer to
it than half the smallest gap before the pass; split and collapse targets and the relaxed vertices
are projected back along the wall's gradient (and faces off ball obstacles), and a pass that would
still leave a vertex inside a wall or a face pierced by a convex obstacle is refused (the mesh is
kept; ``report.refused`` says why) (:mod:`solver.remesh.walls`).  The contact energy is part of U.

Operations are local half-edge edits (:mod:`solver.mesh.halfedge`, :mod:`solver.remesh.ops`) on
independent sets (each operation locks its neighbourhood for the rest of its sweep) in a
deterministic order; after a pass that changed the connectivity the mesh is compacted (stable
renumbering) and the dense face list and :class:`~solver.mesh.topology.Topology` are rebuilt in
O(F) without sorting.  Nothing is random: the same input gives the same output.

Parameters (:class:`RemeshParams`): target length ``l_d``; λ in two roles, the relaxation
fraction ``lam_relax`` (λ_r) and the acceptance threshold ``lam_acc`` (λ_acc: a flip that is
not forced by mesh quality is accepted only if its local gaps satisfy ``|vol(abcd)| ≤ λ_acc ā l_e``
and ``|ΔA| ≤ λ_acc ā``, ā the mean area of its two faces and l_e the edge length; on a sphere of
radius R a quad has vol/(ā l_e) ≈ 0.3 l_e/R, so λ_acc = 0.01 at l_d = R/10 admits only forced
flips); splits and collapses keep the resolution and are always taken when valid (gating them
lets the vertex count drift).  The correction mode: ``"full"`` (exact collapse volume, projected
relaxation, removal of the operations' gaps), ``"project"`` (the first two only), ``"off"``
(none; the relaxation step is applied as is).  The quality floor ``min_angle_deg``: faces below
it, or below 1e-3 l_d² in area, are fixed by flips and collapses regardless of λ_acc.
Valences stay in [3, 9] (soft [4, 8]); no face normal turns by more than ``fold_deg``; no
vertex moves by more than ``max_step`` l_d in the relaxation.

Per-vertex data: intensive ``fields`` (N, k) are interpolated (split: mean of the ends;
collapse: area-weighted mean; relaxation: first-order re-sampling ``f += d·∇f`` limited to the
one-ring range, so no new extrema); integer ``labels`` follow docs/theory/numerics.md §1.3 (split: the
smaller label of the ends; a collapse never joins two labels).  Frame-attached tension needs no
transfer: it is re-evaluated from the geometry.

Each pass returns a :class:`RemeshReport`: operation counts, the relative gaps
(after − before)/|before| of V, A_t, M_t and U, the centroid shift, and the mesh quality
afterwards (min/max angle, edge-length range, valence histogram).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, asdict

import numpy as np
from numba import njit

from solver.mesh.geometry import cot_weight
from solver.mesh.halfedge import HalfEdgeMesh
from solver.remesh.correction import (N_CONSTRAINTS, ConstraintModel, correct_step, fold_and_angles, resample_fields,
                                solve_constraints)
from solver.remesh.ops import (N_STATS, STAT_NAMES, CollapseCriteria, FlipCriteria, collapse_sweep, count_long_edges,
                               flip_sweep, halfedge_arrays, split_sweep)
from solver.mesh.sym3 import sym3_cofactors

CORRECTIONS = ("full", "project", "off")
GAP_NAMES = ("volume", "area", "total_mean_curvature", "energy")
MOMENT_NAMES = ("moment_x", "moment_y", "moment_z")


@dataclass(frozen=True)
class RemeshParams:
    """Settings of one remesh pass (module docstring); lengths in the mesh's units."""

    l_d: float
    lam_relax: float = 0.01
    lam_acc: float = 0.01
    correction: str = "full"
    min_angle_deg: float = 20.0
    quality_deg: float = 35.0
    delaunay_tol: float = 0.05
    fold_deg: float = 30.0
    coplanar_deg: float = 30.0
    split_ratio: float = 4.0 / 3.0
    collapse_ratio: float = 0.8
    short_hard_ratio: float = 0.6
    forced_long_ratio: float = 1.75
    flip_sweeps: int = 2
    max_step: float = 0.05
    newton_iterations: int = 1
    check: bool = False

    def __post_init__(self):
        if not (math.isfinite(self.l_d) and self.l_d > 0):
            raise ValueError(f"RemeshParams.l_d = {self.l_d!r} is invalid: allowed is a finite length > 0")
        for name in ("lam_relax", "lam_acc"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 <= v <= 1):
                raise ValueError(f"RemeshParams.{name} = {v!r} is invalid: allowed is a number in [0, 1]")
        if self.correction not in CORRECTIONS:
            raise ValueError(f"RemeshParams.correction = {self.correction!r} is invalid: allowed is one of "
                             f"{CORRECTIONS}")
        if not 0 < self.collapse_ratio < 1 < self.split_ratio:
            raise ValueError(f"RemeshParams: need 0 < collapse_ratio ({self.collapse_ratio!r}) < 1 < "
                             f"split_ratio ({self.split_ratio!r})")
        if not 0 <= self.min_angle_deg < 45:
            raise ValueError(f"RemeshParams.min_angle_deg = {self.min_angle_deg!r} is invalid: allowed is [0, 45)")

    @classmethod
    def from_scene(cls, scene, l_d: float) -> "RemeshParams":
        lam = scene.remesh_lambda
        acc = scene.remesh_lambda_acc if scene.remesh_lambda_acc is not None else lam
        return cls(l_d=float(l_d), lam_relax=float(lam), lam_acc=float(acc),
                   correction="full" if scene.remesh_correction else "off",
                   min_angle_deg=float(scene.remesh_min_angle))


@dataclass
class RemeshReport:
    """What one pass did.

    ``counts``: operations (:data:`solver.remesh.ops.STAT_NAMES`); ``gaps``: relative changes
    (after − before)/|before| of V, A_t, M_t, U; ``centroid_shift``: how far the pass moved the
    volume centroid [length]; ``quality``: the mesh after the pass (:func:`mesh_quality`);
    ``relax_scale``: the fraction of the relaxation step applied (1 unless capped or folding);
    ``correction_rank``: constraints the correction could act on (negative: gap removal refused).
    """

    counts: dict
    gaps: dict
    before: dict
    after: dict
    quality: dict
    origin: list
    centroid_shift: float
    n_vertices_before: int
    n_vertices: int
    topology_changed: bool
    relax_scale: float
    correction_rank: int
    seconds: float
    wall_projections: int = 0
    refused: str = ""

    @property
    def n_operations(self) -> int:
        return int(self.counts["split"] + self.counts["collapse"] + self.counts["flip"])

    def complete(self, after) -> None:
        """Fill ``after``, the relative ``gaps`` and ``centroid_shift`` from the values
        (V, A_t, M_t, U, S_x, S_y, S_z) after the pass (S about ``origin``)."""
        after = np.asarray(after, dtype=np.float64)
        names = GAP_NAMES + MOMENT_NAMES
        before = np.array([self.before[k] for k in names])
        with np.errstate(divide="ignore", invalid="ignore"):
            rel = (after[:4] - before[:4]) / np.abs(before[:4])
        self.after = {k: float(v) for k, v in zip(names, after)}
        self.gaps = {k: float(v) for k, v in zip(GAP_NAMES, rel)}
        self.centroid_shift = float(np.linalg.norm(after[4:] / after[0] - before[4:] / before[0]))

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class RemeshResult:
    """New state after a pass: positions, faces, topology, carried data and the report."""

    vertices: np.ndarray
    faces: np.ndarray
    topology: object
    fields: np.ndarray
    labels: np.ndarray
    vertex_map: np.ndarray = field(repr=False)      # (N_before,) old id -> new id (-1: removed)
    report: RemeshReport = None


@njit(cache=True)
def _edge_length_stats(X, E):
    """(min, max, sum) of the edge lengths."""
    lmin = np.inf
    lmax = 0.0
    lsum = 0.0
    for e in range(E.shape[0]):
        i = E[e, 0]
        j = E[e, 1]
        l = math.sqrt((X[j, 0] - X[i, 0]) ** 2 + (X[j, 1] - X[i, 1]) ** 2 + (X[j, 2] - X[i, 2]) ** 2)
        lsum += l
        if l < lmin:
            lmin = l
        if l > lmax:
            lmax = l
    return lmin, lmax, lsum


def mesh_quality(X, faces, topology, valence=None, angle_cosines=None) -> dict:
    """Min / max interior angle [deg], edge-length range and mean, valence range and histogram.

    ``angle_cosines``: (largest, smallest) cosine of an interior angle if already known.
    """
    X = np.ascontiguousarray(X, dtype=np.float64)
    if angle_cosines is None:
        zero = np.zeros_like(X)
        _, cmax, cmin, _ = fold_and_angles(X, faces, zero, 0.0, zero, -1.0)
    else:
        cmax, cmin = angle_cosines
    lmin, lmax, lsum = _edge_length_stats(X, topology.edges)
    if valence is None:
        valence = topology.valence()
    hist = np.bincount(valence, minlength=10)
    return {"min_angle_deg": float(np.degrees(np.arccos(min(cmax, 1.0)))),
            "max_angle_deg": float(np.degrees(np.arccos(max(cmin, -1.0)))),
            "edge_length_min": float(lmin), "edge_length_max": float(lmax),
            "edge_length_mean": float(lsum / topology.edges.shape[0]), "valence_min": int(valence.min()),
            "valence_max": int(valence.max()),
            "valence_histogram": {int(k): int(v) for k, v in enumerate(hist) if v}}


class Remesher:
    """Runs remesh passes and keeps the half-edge structure between them.

    Parameters
    ----------
    params : RemeshParams
    kappa, pi0, v_ref : energy parameters of the scene (for the U gap and ∇U).
    terms : the model's conservative :class:`solver.Term` objects (their energies are part of U);
        settable, with :attr:`time` (handed to them), between passes.
    """

    def __init__(self, params: RemeshParams, *, kappa: float = 0.0, pi0: float = 0.0, v_ref: float = 1.0,
                 terms=()):
        self.params = params
        self.kappa, self.pi0, self.v_ref = float(kappa), float(pi0), float(v_ref)
        self.terms = tuple(terms)
        self.time = 0.0
        self._he = None
        self._faces = None
        self._model = None
        self._model_faces = None
        self._model_terms = None
        self._stamp = 0
        self.passes = 0

    # -- internals ---------------------------------------------------------------------------
    def _constraints(self, faces, topology, n):
        if self._model is None or self._model_faces is not faces or self._model_terms is not self.terms:
            self._model = ConstraintModel(faces, topology.edges, topology.edge_opposite, n,
                                          self.kappa, self.pi0, self.v_ref,
                                          terms=[t.for_topology(topology) for t in self.terms], topology=topology)
            self._model_faces = faces
            self._model_terms = self.terms
        self._model.time = self.time
        return self._model

    def _halfedge(self, X, faces, fields, labels):
        n = X.shape[0]
        k = fields.shape[1]
        he = self._he
        if he is None or self._faces is not faces or he.n_vertices != n or he.fields.shape[1] != k:
            he = HalfEdgeMesh(X, faces, fields, labels)
            self._he = he
        else:
            he.X[:n] = X
            he.fields[:n] = fields
            he.labels[:n] = labels
        return he

    def _next_stamp(self, lock):
        self._stamp += 1
        if self._stamp > 2 ** 60:
            lock[:] = -1
            self._stamp = 1
        return self._stamp

    # -- one pass ----------------------------------------------------------------------------
    def run(self, X: np.ndarray, faces: np.ndarray, topology, gamma_fn=None, fields=None,
            labels=None, measure: bool = True) -> RemeshResult:
        """One remesh pass of the closed mesh (X, faces) with its ``topology``.

        ``gamma_fn(X, faces, fields, centroid) -> (gamma (N,) or None, dgamma (N, 3) or None)``
        gives the tension field at a state (None: no tension term); ``centroid`` is the volume
        centroid of (X, faces).  ``fields`` (N, k) and ``labels`` (N,) are
        carried along.  ``X`` and ``faces`` are not modified.  With ``measure=False`` the values
        after the pass are not evaluated (``report.after`` and ``report.gaps`` are left for the
        caller to complete with :meth:`RemeshReport.complete`, e.g. from the next force
        evaluation, which computes them anyway).
        """
        t0 = time.perf_counter()
        p = self.params
        X = np.ascontiguousarray(X, dtype=np.float64)
        n0 = X.shape[0]
        fields = np.zeros((n0, 0)) if fields is None else np.ascontiguousarray(fields, dtype=np.float64).reshape(n0, -1)
        labels = np.zeros(n0, dtype=np.int64) if labels is None else np.ascontiguousarray(labels, dtype=np.int64)
        use_labels = bool(labels.any())
        gamma_fn = gamma_fn or _no_tension
        guard = self.wall_guard()
        floors = guard.floors(X, faces) if guard is not None else None
        projected = 0

        he = self._halfedge(X, faces, fields, labels)
        origin = X.mean(axis=0)                  # reference point of the first moment S
        l_d = p.l_d
        hi, lo = p.split_ratio * l_d, p.collapse_ratio * l_d
        floor = math.radians(p.min_angle_deg)
        area_floor = 1e-3 * l_d * l_d
        cos_fold = math.cos(math.radians(p.fold_deg))
        cos_cop = math.cos(math.radians(p.coplanar_deg))
        quality = math.radians(p.quality_deg)
        stats = np.zeros(N_STATS, dtype=np.int64)

        # capacity first: one new vertex, two faces, three edges per split candidate
        n_long = count_long_edges(he.hv, he.X, he.cnt, hi)
        if n_long:
            he.ensure_capacity(n_long, 2 * n_long, 3 * n_long)
        cap_v, cap_f, cap_e = he.capacity
        lock = np.full(cap_v, -1, dtype=np.int64)
        elock = np.full(cap_e, -1, dtype=np.int64)
        bad = np.empty(cap_f, dtype=np.bool_)
        fnorm = np.empty(cap_f)

        mesh = halfedge_arrays(he)
        fc = FlipCriteria(quality, p.delaunay_tol, cos_fold, cos_cop, p.lam_acc)

        def flips(fresh):
            """Flip sweeps until one finds nothing (at most flip_sweeps); True if the last was idle."""
            for _ in range(p.flip_sweeps):
                if not flip_sweep(mesh, lock, self._next_stamp(lock), floor, area_floor, fc, bad, fnorm, fresh, stats):
                    return True
                fresh = False
            return False

        # 1. splits (or flips of long non-Delaunay edges); split halves stay edge-locked through
        # the collapse sweep
        split_stamp = self._next_stamp(lock)
        if n_long:
            split_sweep(mesh, lock, elock, split_stamp, hi, fc, stats)
        # 2. collapses
        cc = CollapseCriteria(lo, hi, p.short_hard_ratio * l_d, p.forced_long_ratio * l_d, floor, area_floor,
                              cos_fold, p.correction != "off", use_labels)
        n_col = collapse_sweep(mesh, lock, elock, split_stamp, self._next_stamp(lock), cc, bad, fnorm, stats)
        # 3. flips (the collapse sweep's face flags are still valid if it changed nothing)
        flips(n_col == 0)
        changed = bool(stats[0] or stats[1] or stats[2])
        if changed:
            # values before the pass, on the old mesh (its arrays are untouched)
            before = self._constraints(faces, topology, n0).values(X, gamma_fn, fields, origin)
            he.dirty = True
            vmap = he.compact()[:n0]                 # ids past n0 were created by this pass
            faces1, topo1 = he.dense_arrays()
            n1 = he.n_vertices
            X1 = he.X[:n1].copy()
            fields1 = he.fields[:n1].copy()
            labels1 = he.labels[:n1].copy()
            valence = he.val[:n1].copy()
        else:
            before = None
            vmap = np.arange(n0, dtype=np.int64)
            faces1, topo1 = faces, topology
            n1 = n0
            X1 = X.copy()
            fields1 = fields.copy()
            labels1 = labels
            valence = he.val[:n1]
        if p.check:
            he.check()
        if guard is not None and changed:
            projected += guard.project(X1, floors, faces1)   # split / collapse targets off the walls
        model = self._constraints(faces1, topo1, n1)

        # 4. relaxation and correction (two edge passes and one face pass give the relaxation
        # step, the values after the operations and the seven constraint gradients)
        d = np.empty((n1, 3))
        vn = np.empty((n1, 3))
        G = self._grad_buffer(n1) if p.correction != "off" else None
        vals = model.relax_and_gradients(X1, gamma_fn, fields1, origin, p.lam_relax, d, vn, G)
        if before is None:
            before = vals                            # nothing moved before the relaxation
        cap = p.max_step * l_d
        big = float(np.sqrt(np.einsum("ij,ij->i", d, d).max()))
        if big > cap:
            d *= cap / big
        d_gap = None
        rank = 0
        if G is not None:
            # d -> d − J⁺(J d) − J⁺ g : project the relaxation, remove the operations' gaps
            gap = vals - before if (p.correction == "full" and changed) else None
            d_gap, rank = correct_step(G, d, gap)
            if d_gap is not None and float(np.abs(d_gap).max()) > cap:
                d_gap = None
                rank = -rank                         # gap removal refused: too large a step
        scale = 1.0
        zero = self._zeros(n1)
        for _ in range(6):
            folds, cmax, cmin, vol1 = fold_and_angles(X1, faces1, d, scale, zero if d_gap is None else d_gap,
                                                      cos_fold)
            if folds == 0:
                break
            scale *= 0.5
        else:
            scale = 0.0
            d_gap = None
        step = d
        if scale != 1.0:
            step *= scale
        if d_gap is not None:
            step += d_gap
        if p.correction == "full" and scale > 0.0:
            # the projection removes the first-order volume change of the step; its second-order
            # part has one sign on a convex surface (tangential moves cut inside) and would add
            # up over many passes: one Newton step along ∇V removes it (V is cubic in the step, so
            # the residual is third order; the other quantities move by O(ΔV/|∇V|), negligible)
            g0 = G[:, 0]
            step += ((before[0] - vol1) / float(np.einsum("ij,ij->", g0, g0))) * g0
        if fields1.shape[1]:
            resample_fields(X1, faces1, fields1, step)
        X1 += step
        if d_gap is not None:
            # chord (fixed-Jacobian) Newton iterations on the constraints: the first-order removal
            # of the operations' gaps leaves a residual of the order of their square
            for _ in range(p.newton_iterations - 1):
                resid = model.values(X1, gamma_fn, fields1, origin) - before
                d2, _ = solve_constraints(G, -resid)
                if float(np.abs(d2).max()) > cap:
                    break
                X1 += d2
        refused = ""
        if guard is not None:
            projected += guard.project(X1, floors, faces1)   # the relaxation and correction off the walls
            refused = guard.refusal(X1, faces1, floors)
            if refused:
                return self._refuse(X, faces, topology, fields, labels, stats, before, origin, refused, t0)
        if scale == 0.0:
            _, cmax, cmin, _ = fold_and_angles(X1, faces1, zero, 0.0, zero, -1.0)
        report = RemeshReport(
            counts={name: int(v) for name, v in zip(STAT_NAMES, stats)},
            gaps={}, before={name: float(v) for name, v in zip(GAP_NAMES + MOMENT_NAMES, before)}, after={},
            origin=[float(v) for v in origin], centroid_shift=float("nan"),
            quality=mesh_quality(X1, faces1, topo1, valence, (cmax, cmin)),
            n_vertices_before=n0, n_vertices=n1, topology_changed=changed, relax_scale=float(scale),
            correction_rank=rank, seconds=0.0, wall_projections=projected)
        if measure:
            report.complete(model.values(X1, gamma_fn, fields1, origin))
        self._faces = faces1
        if not changed:
            he.X[:n1] = X1                           # keep the half-edge copy in sync
        self.passes += 1
        report.seconds = time.perf_counter() - t0
        return RemeshResult(X1, faces1, topo1, fields1, labels1, vmap, report)

    def wall_guard(self):
        """A :class:`~solver.remesh.walls.WallGuard` for the walls among :attr:`terms` (None without walls)."""
        walls = [w for t in self.terms if getattr(t, "name", None) == "contact" for w in getattr(t, "walls", ())]
        if not walls:
            return None
        from solver.remesh.walls import WallGuard
        return WallGuard(walls)

    def _refuse(self, X, faces, topology, fields, labels, stats, before, origin, reason, t0):
        """The pass's result would leave the walls' floors (:mod:`solver.remesh.walls`): keep the mesh
        as it was, report what was refused."""
        self._he = None                              # the half-edge copy holds the refused edit
        self._faces = None
        n0 = X.shape[0]
        _, cmax, cmin, _ = fold_and_angles(X, faces, self._zeros(n0), 0.0, self._zeros(n0), -1.0)
        zeros = {name: 0 for name in STAT_NAMES}
        report = RemeshReport(
            counts=zeros, gaps={}, before={name: float(v) for name, v in zip(GAP_NAMES + MOMENT_NAMES, before)},
            after={}, origin=[float(v) for v in origin], centroid_shift=float("nan"),
            quality=mesh_quality(X, faces, topology, None, (cmax, cmin)), n_vertices_before=n0, n_vertices=n0,
            topology_changed=False, relax_scale=0.0, correction_rank=0, seconds=time.perf_counter() - t0,
            refused=reason)
        self.passes += 1
        return RemeshResult(X.copy(), faces, topology, fields.copy(), labels, np.arange(n0, dtype=np.int64), report)

    def _zeros(self, n):
        if getattr(self, "_Z", None) is None or self._Z.shape[0] != n:
            self._Z = np.zeros((n, 3))
        return self._Z

    def _grad_buffer(self, n):
        if getattr(self, "_G", None) is None or self._G.shape[0] != n:
            self._G = np.empty((n, N_CONSTRAINTS, 3))
        return self._G


def _no_tension(x, faces, fields, centroid):
    return None, None


def remesh_to_target(X, faces, l_d: float, *, max_passes: int = 60, lam_relax: float = 0.5,
                     min_angle_deg: float = 20.0, kappa: float = 0.0, pi0: float = 0.0, v_ref: float = 1.0,
                     correction: str = "full", quiet_passes: int = 3):
    """Prepare a mesh at edge length ``l_d`` by passes without dynamics (every op accepted).

    Runs until ``quiet_passes`` consecutive passes change no connectivity (or ``max_passes``).
    Returns ``(X, faces, topology, reports)``.
    """
    from solver.mesh.topology import build_topology
    params = RemeshParams(l_d=l_d, lam_relax=lam_relax, lam_acc=1.0, correction=correction,
                          min_angle_deg=min_angle_deg)
    rm = Remesher(params, kappa=kappa, pi0=pi0, v_ref=v_ref)
    topo = build_topology(faces, X.shape[0])
    reports = []
    quiet = 0
    for _ in range(max_passes):
        res = rm.run(X, faces, topo)
        X, faces, topo = res.vertices, res.faces, res.topology
        reports.append(res.report)
        quiet = 0 if res.report.topology_changed else quiet + 1
        if quiet >= quiet_passes:
            break
    return X, faces, topo, reports


# ------------------------------------------------------------------------------------------
# time step after remeshing
# ------------------------------------------------------------------------------------------

@njit(cache=True)
def stiffness_bound(X, E, O, A):
    """Gershgorin bound ω_G = max_i (|Σ_j w_ij| + Σ_j |w_ij|) / A_i of D⁻¹L_cot (docs/theory/numerics.md §3.1).

    w_ij = ½(cot α + cot β) over the two angles opposite edge ij; A_i the vertex areas.  It
    overestimates λ_max(D⁻¹L_cot) by a roughly constant factor (1.4–1.5 on icospheres), is never
    unsafe, costs one edge pass, and tracks the stiffest (smallest) triangles of the mesh.
    """
    n = X.shape[0]
    S = np.zeros(n)
    T = np.zeros(n)
    for e in range(E.shape[0]):
        i = E[e, 0]
        j = E[e, 1]
        w = cot_weight(X, i, j, O[e, 0], O[e, 1])
        S[i] += w
        S[j] += w
        T[i] += abs(w)
        T[j] += abs(w)
    best = 0.0
    for i in range(n):
        r = (abs(S[i]) + T[i]) / A[i]
        if r > best:
            best = r
    return best


class StepSizeTracker:
    """Cheap explicit-stability estimate after remeshing, calibrated on a full estimate.

    The full estimate (power iteration, ~80 force evaluations) gives dt_full on a mesh whose
    Gershgorin bound is ω₀.  Modelling dt_crit = 2ξ/(Γ c ω + κ c² ω²) (docs/theory/numerics.md §3.1, ω the
    stiffest D⁻¹L_cot mode ≈ c ω_G) fixes c at the calibration; later meshes get
    dt(ω_G) from the same formula.  A new full estimate is taken when ω_G has moved by more than
    ``refresh`` (factor) from the calibration or after ``max_age`` cheap estimates.
    """

    def __init__(self, xi: float, gamma: float, kappa: float, refresh: float = 1.25, max_age: int = 50):
        self.xi, self.gamma, self.kappa = float(xi), float(gamma), float(kappa)
        self.refresh, self.max_age = float(refresh), int(max_age)
        self.omega0 = None
        self.c = None
        self.age = 0
        self.full_estimates = 0

    @property
    def usable(self) -> bool:
        return self.xi > 0 and (self.gamma > 0 or self.kappa > 0)

    def calibrate(self, dt_full: float, omega: float) -> None:
        self.omega0, self.age = float(omega), 0
        self.full_estimates += 1
        if not (np.isfinite(dt_full) and dt_full > 0 and omega > 0 and self.usable):
            self.c = None
            return
        q = 2.0 * self.xi / dt_full                  # = κ c² ω² + Γ c ω
        if self.kappa > 0:
            a, b = self.kappa * omega * omega, self.gamma * omega
            self.c = (-b + math.sqrt(b * b + 4.0 * a * q)) / (2.0 * a)
        else:
            self.c = q / (self.gamma * omega)

    def needs_full(self, omega: float) -> bool:
        if self.c is None or self.omega0 is None:
            return True
        r = omega / self.omega0
        return self.age >= self.max_age or not (1.0 / self.refresh <= r <= self.refresh)

    def estimate(self, omega: float) -> float:
        self.age += 1
        w = self.c * omega
        return 2.0 * self.xi / (self.gamma * w + self.kappa * w * w)


# ------------------------------------------------------------------------------------------
# trigger policy
# ------------------------------------------------------------------------------------------

@njit(cache=True)
def nonrigid_max_speed(X, W, A):
    """max_i |w_i − (U + Ω × (x_i − c))| for the area-weighted rigid fit (U, Ω) of velocities W."""
    n = X.shape[0]
    sa = 0.0
    cx = cy = cz = 0.0
    ux = uy = uz = 0.0
    for i in range(n):
        a = A[i]
        sa += a
        cx += a * X[i, 0]
        cy += a * X[i, 1]
        cz += a * X[i, 2]
        ux += a * W[i, 0]
        uy += a * W[i, 1]
        uz += a * W[i, 2]
    cx /= sa
    cy /= sa
    cz /= sa
    ux /= sa
    uy /= sa
    uz /= sa
    lx = ly = lz = 0.0
    ixx = iyy = izz = ixy = ixz = iyz = 0.0
    for i in range(n):
        a = A[i]
        rx, ry, rz = X[i, 0] - cx, X[i, 1] - cy, X[i, 2] - cz
        wx, wy, wz = W[i, 0] - ux, W[i, 1] - uy, W[i, 2] - uz
        lx += a * (ry * wz - rz * wy)
        ly += a * (rz * wx - rx * wz)
        lz += a * (rx * wy - ry * wx)
        r2 = rx * rx + ry * ry + rz * rz
        ixx += a * (r2 - rx * rx)
        iyy += a * (r2 - ry * ry)
        izz += a * (r2 - rz * rz)
        ixy -= a * rx * ry
        ixz -= a * rx * rz
        iyz -= a * ry * rz
    # Ω = I⁻¹ L (symmetric 3x3, cofactor inverse)
    c00, c01, c02, c11, c12, c22, det = sym3_cofactors(ixx, ixy, ixz, iyy, iyz, izz)
    ox = oy = oz = 0.0
    if det != 0.0:
        ox = (c00 * lx + c01 * ly + c02 * lz) / det
        oy = (c01 * lx + c11 * ly + c12 * lz) / det
        oz = (c02 * lx + c12 * ly + c22 * lz) / det
    best = 0.0
    for i in range(n):
        rx, ry, rz = X[i, 0] - cx, X[i, 1] - cy, X[i, 2] - cz
        ex = W[i, 0] - ux - (oy * rz - oz * ry)
        ey = W[i, 1] - uy - (oz * rx - ox * rz)
        ez = W[i, 2] - uz - (ox * ry - oy * rx)
        s = ex * ex + ey * ey + ez * ez
        if s > best:
            best = s
    return math.sqrt(best)


class RemeshTrigger:
    """When to remesh: every ``every`` steps, or (``every = 0``) once the accumulated
    non-rigid vertex displacement Σ dt · max_i |w_i − rigid fit| reaches ``fraction · l_d``.

    Rigid motion of the whole mesh (translation, rotation) does not degrade it, so it does not
    count: a translating ALE cell or a cell rotating in shear is not remeshed for nothing.
    """

    def __init__(self, every: int, fraction: float, l_d: float):
        self.every = int(every)
        self.threshold = float(fraction) * float(l_d)
        self.steps = 0
        self.displacement = 0.0

    def advance(self, X, W, A, dt) -> bool:
        self.steps += 1
        if self.every > 0:
            return self.steps >= self.every
        self.displacement += dt * nonrigid_max_speed(X, W, A)
        return self.displacement >= self.threshold

    def reset(self) -> None:
        self.steps = 0
        self.displacement = 0.0
