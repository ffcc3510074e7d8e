"""A mutable half-edge mesh in flat numpy arrays, for remeshing (docs/theory/numerics.md §2.3).

Layout (all ``int64``; ``cap_*`` are capacities, dead entries hold ``-1``):

* half-edges ``h``: ``hv[h]`` tail vertex, ``hn[h]`` next half-edge of the same face (CCW seen
  from outside), ``hf[h]`` face.  Twins are implicit: ``twin(h) = h ^ 1`` and ``edge(h) = h >> 1``,
  so edge ``e`` owns half-edges ``2e`` and ``2e + 1`` and no twin or edge array exists.
* vertices: ``vh[v]`` one outgoing half-edge, ``val[v]`` valence (kept up to date by the
  operations), positions ``X[v]``, intensive per-vertex fields ``fields[v, :]`` and integer
  ``labels[v]``.
* faces: ``fh[f]`` one half-edge.
* ``cnt``: ``[nv_hw, nf_hw, ne_hw, nv, nf, ne]``, the high-water marks (next free index) and the
  live counts of vertices, faces and edges.

Operations append new elements at the high-water marks and leave holes where they delete;
:meth:`HalfEdgeMesh.compact` renumbers everything densely (stable: surviving elements keep
their relative order, new ones follow) so that a run is reproducible, and :meth:`dense_arrays`
produces the face list and the :class:`~solver.mesh.topology.Topology` tables the force kernels
stream over, without any sort (O(F)).

The fan of vertex ``v`` is walked with ``h = vh[v]; ...; h = hn[hn[h]] ^ 1`` until ``h`` is
``vh[v]`` again.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from solver.errors import MeshError
from solver.mesh.topology import Topology

# invariant-check error codes (see :func:`check_invariants`)
_MESSAGES = {
    1: "half-edge {i} has a dead tail vertex",
    2: "face of half-edge {i} is not a 3-cycle",
    3: "half-edge {i}: tail(twin) is not tip (inconsistent twins)",
    4: "half-edge {i} and its twin lie in the same face",
    5: "half-edge {i}: next half-edge lies in another face",
    6: "vertex {i}: vh does not leave the vertex",
    7: "vertex {i}: its fan does not close within valence + 1 steps",
    8: "vertex {i}: stored valence differs from its fan",
    9: "vertex {i}: a neighbour repeats in its fan (duplicate edge / non-manifold)",
    10: "face {i}: fh does not belong to it",
    11: "counts disagree with the live elements (vertex/face/edge {i})",
    12: "Euler characteristic V - E + F = {i}, expected 2",
    13: "E = {i} is not 3F/2",
    14: "half-edge {i} belongs to a dead face",
}


@njit(cache=True)
def _from_faces(faces, n_vertices, cap_v, cap_f, cap_e):
    """Half-edge arrays of a closed oriented manifold face list (edge ids in face order)."""
    nf = faces.shape[0]
    nh = 3 * nf
    hv = np.full(2 * cap_e, -1, dtype=np.int64)
    hn = np.full(2 * cap_e, -1, dtype=np.int64)
    hf = np.full(2 * cap_e, -1, dtype=np.int64)
    vh = np.full(cap_v, -1, dtype=np.int64)
    val = np.zeros(cap_v, dtype=np.int64)
    fh = np.full(cap_f, -1, dtype=np.int64)
    # outgoing corners of every vertex, CSR by tail vertex
    ptr = np.zeros(n_vertices + 1, dtype=np.int64)
    for f in range(nf):
        for c in range(3):
            ptr[faces[f, c] + 1] += 1
    for v in range(n_vertices):
        ptr[v + 1] += ptr[v]
    fill = ptr[:-1].copy()
    corner_of = np.empty(nh, dtype=np.int64)        # slot -> corner id 3f + c
    for f in range(nf):
        for c in range(3):
            v = faces[f, c]
            corner_of[fill[v]] = 3 * f + c
            fill[v] += 1
    hid = np.full(nh, -1, dtype=np.int64)           # corner id -> half-edge id
    ne = 0
    for q in range(nh):
        if hid[q] >= 0:
            continue
        f = q // 3
        c = q % 3
        s = faces[f, c]
        t = faces[f, (c + 1) % 3]
        twin = -1
        for k in range(ptr[t], ptr[t + 1]):          # corners leaving t: find t -> s
            q2 = corner_of[k]
            if faces[q2 // 3, (q2 % 3 + 1) % 3] == s:
                if twin >= 0:
                    return hv, hn, hf, vh, val, fh, -1       # duplicate half-edge
                twin = q2
        if twin < 0 or hid[twin] >= 0:
            return hv, hn, hf, vh, val, fh, -1               # open or inconsistent
        hid[q] = 2 * ne
        hid[twin] = 2 * ne + 1
        ne += 1
    for f in range(nf):
        for c in range(3):
            h = hid[3 * f + c]
            hv[h] = faces[f, c]
            hn[h] = hid[3 * f + (c + 1) % 3]
            hf[h] = f
            vh[faces[f, c]] = h
            val[faces[f, c]] += 1
        fh[f] = hid[3 * f]
    return hv, hn, hf, vh, val, fh, ne


@njit(cache=True)
def _compact(hv, hn, hf, vh, val, fh, X, fields, labels, cnt,
             hv2, hn2, hf2, vh2, val2, fh2, X2, fields2, labels2, vmap):
    """Dense renumbering into the ``*2`` arrays; ``vmap`` (nv_hw,) gets old -> new vertex ids."""
    nv_hw, nf_hw, ne_hw = cnt[0], cnt[1], cnt[2]
    nv = 0
    for v in range(nv_hw):
        if vh[v] >= 0:
            vmap[v] = nv
            nv += 1
        else:
            vmap[v] = -1
    fmap = np.full(nf_hw, -1, dtype=np.int64)
    nf = 0
    for f in range(nf_hw):
        if fh[f] >= 0:
            fmap[f] = nf
            nf += 1
    emap = np.full(ne_hw, -1, dtype=np.int64)
    ne = 0
    for e in range(ne_hw):
        if hv[2 * e] >= 0:
            emap[e] = ne
            ne += 1
    k = fields.shape[1]
    for v in range(nv_hw):
        w = vmap[v]
        if w < 0:
            continue
        h = vh[v]
        vh2[w] = 2 * emap[h >> 1] + (h & 1)
        val2[w] = val[v]
        X2[w, 0] = X[v, 0]
        X2[w, 1] = X[v, 1]
        X2[w, 2] = X[v, 2]
        for j in range(k):
            fields2[w, j] = fields[v, j]
        labels2[w] = labels[v]
    for f in range(nf_hw):
        g = fmap[f]
        if g < 0:
            continue
        h = fh[f]
        fh2[g] = 2 * emap[h >> 1] + (h & 1)
    for e in range(ne_hw):
        m = emap[e]
        if m < 0:
            continue
        for s in range(2):
            h = 2 * e + s
            h2 = 2 * m + s
            hv2[h2] = vmap[hv[h]]
            n = hn[h]
            hn2[h2] = 2 * emap[n >> 1] + (n & 1)
            hf2[h2] = fmap[hf[h]]
    for v in range(nv, vh2.shape[0]):
        vh2[v] = -1
        val2[v] = 0
    for f in range(nf, fh2.shape[0]):
        fh2[f] = -1
    for h in range(2 * ne, hv2.shape[0]):
        hv2[h] = -1
        hn2[h] = -1
        hf2[h] = -1
    cnt[0] = nv
    cnt[1] = nf
    cnt[2] = ne
    cnt[3] = nv
    cnt[4] = nf
    cnt[5] = ne


@njit(cache=True)
def _dense(hv, hn, hf, vh, fh, cnt, faces, edges, opp, efaces, ecorner, nptr, nidx):
    """Face list and Topology tables of a compacted mesh (no holes)."""
    nv, nf, ne = cnt[0], cnt[1], cnt[2]
    corner = np.empty(2 * ne, dtype=np.int64)
    for f in range(nf):
        h = fh[f]
        for c in range(3):
            faces[f, c] = hv[h]
            corner[h] = c
            h = hn[h]
    for e in range(ne):
        h = 2 * e
        if hv[h] > hv[h + 1]:
            h = h + 1
        t = h ^ 1
        edges[e, 0] = hv[h]
        edges[e, 1] = hv[t]
        opp[e, 0] = hv[hn[hn[h]]]
        opp[e, 1] = hv[hn[hn[t]]]
        efaces[e, 0] = hf[h]
        efaces[e, 1] = hf[t]
        ecorner[e, 0] = corner[h]
        ecorner[e, 1] = corner[t]
    # one-ring CSR, self included, sorted
    nptr[0] = 0
    for v in range(nv):
        d = 0
        h0 = vh[v]
        h = h0
        while True:
            d += 1
            h = hn[hn[h]] ^ 1
            if h == h0:
                break
        nptr[v + 1] = nptr[v] + d + 1
    for v in range(nv):
        base = nptr[v]
        nidx[base] = v
        n = 1
        h0 = vh[v]
        h = h0
        while True:
            w = hv[h ^ 1]
            # insertion into the sorted run nidx[base : base + n]
            p = base + n
            while p > base and nidx[p - 1] > w:
                nidx[p] = nidx[p - 1]
                p -= 1
            nidx[p] = w
            n += 1
            h = hn[hn[h]] ^ 1
            if h == h0:
                break


@njit(cache=True)
def check_invariants(hv, hn, hf, vh, val, fh, cnt, mark):
    """First violated invariant as ``(code, index)`` (codes in ``_MESSAGES``), ``(0, 0)`` if valid."""
    code, idx = _check(hv, hn, hf, vh, val, fh, cnt, mark)
    for i in range(mark.shape[0]):
        mark[i] = -1
    return code, idx


@njit(cache=True)
def _check(hv, hn, hf, vh, val, fh, cnt, mark):
    """First violated invariant as ``(code, index)``; ``(0, 0)`` when the mesh is valid.

    Checks every live half-edge (3-cycle faces, consistent twins, live tail and face), every
    live vertex (``vh`` leaves it, its fan closes within valence + 1 steps, stored valence,
    no repeated neighbour), every live face, the live counts, ``V - E + F = 2`` and
    ``E = 3F/2``.  ``mark`` is an int64 scratch array of length ``cap_v``.
    """
    nv_hw, nf_hw, ne_hw = cnt[0], cnt[1], cnt[2]
    nv = 0
    nf = 0
    ne = 0
    for e in range(ne_hw):
        if hv[2 * e] < 0:
            continue
        ne += 1
        for s in range(2):
            h = 2 * e + s
            if hv[h] < 0 or hv[h] >= nv_hw or vh[hv[h]] < 0:
                return 1, h
            if hf[h] < 0 or hf[h] >= nf_hw or fh[hf[h]] < 0:
                return 14, h
            n1 = hn[h]
            if n1 < 0 or hn[n1] < 0 or hn[hn[n1]] != h:
                return 2, h
            if hf[n1] != hf[h]:
                return 5, h
            if hv[h ^ 1] != hv[n1]:
                return 3, h
            if hf[h ^ 1] == hf[h]:
                return 4, h
    for f in range(nf_hw):
        if fh[f] < 0:
            continue
        nf += 1
        if hf[fh[f]] != f:
            return 10, f
    for i in range(mark.shape[0]):
        mark[i] = -1
    for v in range(nv_hw):
        if vh[v] < 0:
            continue
        nv += 1
        h0 = vh[v]
        if hv[h0] != v:
            return 6, v
        d = 0
        h = h0
        while True:
            w = hv[h ^ 1]
            if mark[w] == v:
                return 9, v
            mark[w] = v
            d += 1
            if d > val[v] + 1:
                return 7, v
            h = hn[hn[h]] ^ 1
            if hv[h] != v:
                return 7, v
            if h == h0:
                break
        if d != val[v]:
            return 8, v
    if nv != cnt[3] or nf != cnt[4] or ne != cnt[5]:
        return 11, nv
    if nv - ne + nf != 2:
        return 12, nv - ne + nf
    if 2 * ne != 3 * nf:
        return 13, ne
    return 0, 0


class HalfEdgeMesh:
    """Half-edge connectivity plus per-vertex data, with capacity to grow (module docstring).

    Parameters
    ----------
    vertices : (N, 3) float64
    faces : (F, 3) int64, closed, oriented, manifold (as validated by :class:`solver.Mesh`)
    fields : (N, k) float64 or None
        Intensive per-vertex quantities carried through every operation.
    labels : (N,) int64 or None
        Integer material labels (deterministic transfer, never mixed by a collapse).
    slack : float
        Initial capacity as a multiple of the current size.
    """

    def __init__(self, vertices, faces, fields=None, labels=None, slack: float = 1.5):
        x = np.ascontiguousarray(vertices, dtype=np.float64)
        f = np.ascontiguousarray(faces, dtype=np.int64)
        n, nf = x.shape[0], f.shape[0]
        k = 0 if fields is None else np.asarray(fields).reshape(n, -1).shape[1]
        cap_v = max(int(slack * n), n + 8)
        cap_f = max(int(slack * nf), nf + 16)
        cap_e = max(int(slack * 3 * nf // 2), 3 * nf // 2 + 24)
        hv, hn, hf, vh, val, fh, ne = _from_faces(f, n, cap_v, cap_f, cap_e)
        if ne < 0 or 2 * ne != 3 * nf:
            raise MeshError("faces do not form a closed oriented manifold (half-edge build failed)")
        self.hv, self.hn, self.hf, self.vh, self.val, self.fh = hv, hn, hf, vh, val, fh
        self.X = np.zeros((cap_v, 3))
        self.X[:n] = x
        self.fields = np.zeros((cap_v, k))
        if k:
            self.fields[:n] = np.asarray(fields, dtype=np.float64).reshape(n, k)
        self.labels = np.zeros(cap_v, dtype=np.int64)
        if labels is not None:
            self.labels[:n] = np.asarray(labels, dtype=np.int64).reshape(n)
        self.cnt = np.array([n, nf, ne, n, nf, ne], dtype=np.int64)
        self.mark = np.full(cap_v, -1, dtype=np.int64)
        self.dirty = False              # connectivity changed since the last compaction

    # -- sizes ---------------------------------------------------------------------------
    @property
    def n_vertices(self) -> int:
        return int(self.cnt[3])

    @property
    def n_faces(self) -> int:
        return int(self.cnt[4])

    @property
    def n_edges(self) -> int:
        return int(self.cnt[5])

    @property
    def capacity(self) -> tuple[int, int, int]:
        return self.vh.shape[0], self.fh.shape[0], self.hv.shape[0] // 2

    def ensure_capacity(self, extra_vertices: int, extra_faces: int, extra_edges: int) -> None:
        """Grow the arrays (×2 or more) so that this many new elements fit past the high water."""
        cap_v, cap_f, cap_e = self.capacity
        need_v = int(self.cnt[0]) + extra_vertices
        need_f = int(self.cnt[1]) + extra_faces
        need_e = int(self.cnt[2]) + extra_edges
        if need_v > cap_v:
            new = max(2 * cap_v, need_v)
            self.vh = _grow(self.vh, new, -1)
            self.val = _grow(self.val, new, 0)
            self.labels = _grow(self.labels, new, 0)
            self.mark = _grow(self.mark, new, -1)
            X = np.zeros((new, 3))
            X[:cap_v] = self.X
            self.X = X
            fl = np.zeros((new, self.fields.shape[1]))
            fl[:cap_v] = self.fields
            self.fields = fl
        if need_f > cap_f:
            self.fh = _grow(self.fh, max(2 * cap_f, need_f), -1)
        if need_e > cap_e:
            new = 2 * max(2 * cap_e, need_e)
            self.hv = _grow(self.hv, new, -1)
            self.hn = _grow(self.hn, new, -1)
            self.hf = _grow(self.hf, new, -1)

    # -- renumbering and dense views ---------------------------------------------------
    def compact(self) -> np.ndarray:
        """Renumber densely (stable); returns the old -> new vertex map (-1 for removed)."""
        vmap = np.empty(int(self.cnt[0]), dtype=np.int64)
        if not self.dirty and self.cnt[0] == self.cnt[3] and self.cnt[1] == self.cnt[4] \
                and self.cnt[2] == self.cnt[5]:
            vmap[:] = np.arange(vmap.shape[0])
            return vmap
        new = (np.empty_like(self.hv), np.empty_like(self.hn), np.empty_like(self.hf),
               np.empty_like(self.vh), np.empty_like(self.val), np.empty_like(self.fh),
               np.zeros_like(self.X), np.zeros_like(self.fields), np.zeros_like(self.labels))
        _compact(self.hv, self.hn, self.hf, self.vh, self.val, self.fh, self.X, self.fields,
                 self.labels, self.cnt, *new, vmap)
        (self.hv, self.hn, self.hf, self.vh, self.val, self.fh, self.X, self.fields,
         self.labels) = new
        self.dirty = False
        return vmap

    def dense_arrays(self) -> tuple[np.ndarray, Topology]:
        """``(faces (F, 3), Topology)`` of a compacted mesh."""
        if self.cnt[0] != self.cnt[3] or self.cnt[1] != self.cnt[4] or self.cnt[2] != self.cnt[5]:
            raise RuntimeError("dense_arrays needs a compacted mesh (call compact() first)")
        nv, nf, ne = int(self.cnt[3]), int(self.cnt[4]), int(self.cnt[5])
        faces = np.empty((nf, 3), dtype=np.int64)
        edges = np.empty((ne, 2), dtype=np.int64)
        opp = np.empty((ne, 2), dtype=np.int64)
        efaces = np.empty((ne, 2), dtype=np.int64)
        ecorner = np.empty((ne, 2), dtype=np.int64)
        nptr = np.empty(nv + 1, dtype=np.int64)
        nidx = np.empty(nv + 2 * ne, dtype=np.int64)
        _dense(self.hv, self.hn, self.hf, self.vh, self.fh, self.cnt, faces, edges, opp, efaces,
               ecorner, nptr, nidx)
        topo = Topology(n_vertices=nv, faces=faces, edges=edges, edge_opposite=opp, edge_faces=efaces,
                        edge_face_corner=ecorner, neighbor_ptr=nptr, neighbor_idx=nidx)
        return faces, topo

    def vertices(self) -> np.ndarray:
        """Positions of the live vertices (a copy; dense after :meth:`compact`)."""
        return self.X[: int(self.cnt[0])][self.vh[: int(self.cnt[0])] >= 0].copy()

    # -- checks ----------------------------------------------------------------------------
    def invariant_violation(self) -> str | None:
        """None when every invariant holds, else a message naming the first violation."""
        code, idx = check_invariants(self.hv, self.hn, self.hf, self.vh, self.val, self.fh, self.cnt,
                                     self.mark)
        if code == 0:
            return None
        return _MESSAGES[int(code)].format(i=int(idx))

    def check(self) -> None:
        """Raise :class:`MeshError` if an invariant is violated."""
        msg = self.invariant_violation()
        if msg is not None:
            raise MeshError(f"half-edge invariant violated: {msg}")


def _grow(a: np.ndarray, n: int, fill) -> np.ndarray:
    out = np.full(n, fill, dtype=a.dtype)
    out[: a.shape[0]] = a
    return out
