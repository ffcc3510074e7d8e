"""Local remeshing operations on :mod:`solver.mesh.halfedge` arrays: split, collapse, flip sweeps.

Each sweep is one numba call that (1) scans the live edges for candidates, (2) orders them
deterministically (splits longest first, collapses shortest first, flips by priority; ties by
edge id), and (3) applies every candidate that passes its checks and whose neighbourhood is
not *locked* by an earlier operation of the same sweep (an independent set: each operation
sees the state the sweep started from, so the outcome does not depend on a race between
neighbouring candidates and a run is reproducible).  docs/theory/numerics.md §1.3 lists the rules; here is
what each sweep checks.

Split (edge longer than ``hi = 4/3 l_d``): always valid topologically; the new vertex is the
chord midpoint (zero change of V, A and M_t); fields are averaged, labels taken from the
endpoint with the smaller label.  Locks a, b, c, d and the new vertex.

Collapse (edge shorter than ``lo = 4/5 l_d``; *forced* if it is the shortest edge of a *bad*
face, one with an angle below the quality floor or an area below 1e-3 l_d², or shorter than
``short_hard`` = 0.6 l_d):

* same label on both ends, more than 4 live vertices;
* link condition: the common neighbours of a and b are exactly the two opposite vertices c, d;
* valences: val(c), val(d) ≥ 4 (≥ 5 unless forced), val(a) + val(b) − 4 ≤ 8 (9 if forced);
* the kept vertex is the endpoint of higher valence (the other order is tried if that fails);
  it moves to the Hermite midpoint ``(a+b)/2 + ((n_b − n_a)·(b − a)/8) n̂`` and, with the
  correction on, along n̂ by the exact amount that restores the enclosed volume (V is affine
  in one vertex position);
* every surviving face of the two fans keeps ``n_new·n_old > cos(fold)``, a positive area, and a
  minimum angle not below min(floor, the patch's old minimum) (forced: strictly better than
  the old minimum);
* no new edge longer than ``hi`` (forced: ``hi_forced`` = 1.75 l_d, split again by the next pass).
Collapses (like splits) keep the resolution and are not subject to the gap threshold λ_acc:
refusing them lets the vertex count drift (at λ_acc = 0.01 on a sphere with l_d/R = 0.1 most
collapses change the local area by more than λ_acc ā).  Fields become the area-weighted mean of the two ends.  Locks the kept vertex and its ring.

Flip (edge a–b with opposite c, d → c–d), wanted when (i) forced: the edge is the longest edge
of a bad face, or it violates Delaunay while the pair's smallest angle is below ``quality``,
(ii) intrinsic Delaunay is violated (α + β > π + ``delaunay_tol``), or (iii) the
valence excess Σ(val − 6)² of a, b, c, d drops and the flipped edge is itself Delaunay within
``delaunay_tol`` (otherwise rules ii and iii would flip the same edge back and forth).  Checks: c ≠ d, edge c–d absent, val(a), val(b) ≥ 5
(≥ 4 forced), val(c), val(d) ≤ 7 (≤ 8 forced), the two faces nearly coplanar (normals within
30°... ``cos_coplanar``), new faces with positive area and normals within the fold limit of the
old mean normal, the minimum angle of the pair not decreasing (valence flips may lower it
down to ``quality`` degrees), and unless forced ``|vol(abcd)| ≤ λ_acc ā l_e`` and
``|ΔA| ≤ λ_acc ā`` (near-planar quad: the flip changes V by exactly the tetrahedron volume).
Locks a, b, c, d.

``stats`` (int64, length :data:`N_STATS`) accumulates the counts listed in :data:`STAT_NAMES`.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

_FM = {"nsz", "arcp", "contract", "reassoc"}

STAT_NAMES = ("split", "collapse", "flip", "forced_collapse", "forced_flip", "flip_rejected_gap",
              "collapse_rejected", "flip_rejected", "locked_skips")
N_STATS = len(STAT_NAMES)
S_SPLIT, S_COLLAPSE, S_FLIP, S_FCOLLAPSE, S_FFLIP, S_FGAP, S_CCHECK, S_FCHECK, S_LOCK = range(N_STATS)


class HalfEdgeArrays(NamedTuple):
    """The arrays of a :class:`solver.mesh.halfedge.HalfEdgeMesh` the sweeps read and write (the same
    objects, not copies; rebuild the bundle after ``ensure_capacity`` grows them): ``hv``, ``hn``, ``hf``
    (per half-edge: vertex, next, face), ``vh`` (per vertex: a half-edge), ``val`` (valences), ``fh`` (per
    face: a half-edge), ``X`` (cap_v, 3) positions, ``fields`` (cap_v, k), ``labels`` (cap_v,), ``cnt``
    (the live / high-water counters) and ``mark`` (cap_v,) scratch."""
    hv: np.ndarray
    hn: np.ndarray
    hf: np.ndarray
    vh: np.ndarray
    val: np.ndarray
    fh: np.ndarray
    X: np.ndarray
    fields: np.ndarray
    labels: np.ndarray
    cnt: np.ndarray
    mark: np.ndarray


def halfedge_arrays(he) -> HalfEdgeArrays:
    """The :class:`HalfEdgeArrays` of the half-edge mesh ``he`` (its current arrays)."""
    return HalfEdgeArrays(he.hv, he.hn, he.hf, he.vh, he.val, he.fh, he.X, he.fields, he.labels, he.cnt, he.mark)


class FlipCriteria(NamedTuple):
    """When a flip is wanted and allowed (module docstring): ``quality`` (the minimum-angle floor
    [rad] below which a Delaunay-violating pair is forced), ``delaunay_tol`` [rad], ``cos_fold``,
    ``cos_coplanar`` (normal cosines), ``lam_acc`` (the gap threshold as a fraction of the mean area)."""
    quality: float
    delaunay_tol: float
    cos_fold: float
    cos_coplanar: float
    lam_acc: float


class CollapseCriteria(NamedTuple):
    """When a collapse is wanted and allowed (module docstring): edge lengths ``lo``, ``hi``,
    ``short_hard``, ``hi_forced`` [L]; the bad-face ``floor`` [rad] and ``area_floor`` [L²]; ``cos_fold``;
    ``correct_volume`` (move the kept vertex to restore V) and ``use_labels`` (same label required)."""
    lo: float
    hi: float
    short_hard: float
    hi_forced: float
    floor: float
    area_floor: float
    cos_fold: float
    correct_volume: bool
    use_labels: bool


# ------------------------------------------------------------------------------------------
# small geometric helpers (scalars only: no temporary arrays)
# ------------------------------------------------------------------------------------------

@njit(cache=True)
def _cross(ax, ay, az, bx, by, bz):
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


@njit(cache=True)
def _angle(ux, uy, uz, vx, vy, vz):
    cx, cy, cz = _cross(ux, uy, uz, vx, vy, vz)
    return math.atan2(math.sqrt(cx * cx + cy * cy + cz * cz), ux * vx + uy * vy + uz * vz)


@njit(cache=True)
def _g(theta):
    """cos θ·|cos θ|: decreasing in θ on [0, π], so angles compare through it without trigonometry."""
    c = math.cos(theta)
    return c * abs(c)


@njit(cache=True)
def _tri_gmax(ax, ay, az, bx, by, bz, cx, cy, cz):
    """max over the corners of cos·|cos| (law of cosines, no square root): the smallest angle
    of the triangle is the one with the largest value."""
    la = (bx - cx) ** 2 + (by - cy) ** 2 + (bz - cz) ** 2
    lb = (cx - ax) ** 2 + (cy - ay) ** 2 + (cz - az) ** 2
    lc = (ax - bx) ** 2 + (ay - by) ** 2 + (az - bz) ** 2
    if la * lb * lc == 0.0:
        return 1.0
    n = lb + lc - la
    g = n * abs(n) / (4.0 * lb * lc)
    n = lc + la - lb
    q = n * abs(n) / (4.0 * lc * la)
    if q > g:
        g = q
    n = la + lb - lc
    q = n * abs(n) / (4.0 * la * lb)
    if q > g:
        g = q
    return g


@njit(cache=True)
def _tri_normal(ax, ay, az, bx, by, bz, cx, cy, cz):
    """Unnormalised normal (twice the area vector) of triangle abc."""
    return _cross(bx - ax, by - ay, bz - az, cx - ax, cy - ay, cz - az)


@njit(cache=True)
def _vol6(ax, ay, az, bx, by, bz, cx, cy, cz):
    """Six times the signed volume of the tetrahedron (origin, a, b, c)."""
    x, y, z = _cross(bx, by, bz, cx, cy, cz)
    return ax * x + ay * y + az * z


@njit(cache=True)
def _dist2(X, i, j):
    dx = X[j, 0] - X[i, 0]
    dy = X[j, 1] - X[i, 1]
    dz = X[j, 2] - X[i, 2]
    return dx * dx + dy * dy + dz * dz


@njit(cache=True)
def count_long_edges(hv, X, cnt, hi):
    """Number of live edges longer than ``hi`` (capacity planning for a split sweep)."""
    hi2 = hi * hi
    n = 0
    for e in range(cnt[2]):
        a = hv[2 * e]
        if a >= 0 and _dist2(X, a, hv[2 * e + 1]) > hi2:
            n += 1
    return n


@njit(cache=True, fastmath=_FM)
def face_flags(hv, hn, fh, X, cnt, floor, area_floor, bad, fnorm):
    """``bad[f]``: live face f has an angle below ``floor`` or an area below ``area_floor``;
    ``fnorm[f]``: twice its area.  Cosines only (angle < floor ⟺ cos > cos floor)."""
    c2 = math.cos(floor) ** 2
    af2 = 4.0 * area_floor * area_floor
    for f in range(cnt[1]):
        h = fh[f]
        if h < 0:
            bad[f] = False
            continue
        a = hv[h]
        b = hv[hn[h]]
        c = hv[hn[hn[h]]]
        ux, uy, uz = X[b, 0] - X[a, 0], X[b, 1] - X[a, 1], X[b, 2] - X[a, 2]
        vx, vy, vz = X[c, 0] - X[b, 0], X[c, 1] - X[b, 1], X[c, 2] - X[b, 2]
        wx, wy, wz = X[a, 0] - X[c, 0], X[a, 1] - X[c, 1], X[a, 2] - X[c, 2]
        lu = ux * ux + uy * uy + uz * uz
        lv = vx * vx + vy * vy + vz * vz
        lw = wx * wx + wy * wy + wz * wz
        nx, ny, nz = _cross(ux, uy, uz, -wx, -wy, -wz)
        n2 = nx * nx + ny * ny + nz * nz
        fnorm[f] = math.sqrt(n2)
        flag = n2 < af2
        # corner a between u and -w, b between v and -u, c between w and -v
        d = -(ux * wx + uy * wy + uz * wz)
        if d > 0.0 and d * d > c2 * lu * lw:
            flag = True
        d = -(vx * ux + vy * uy + vz * uz)
        if d > 0.0 and d * d > c2 * lv * lu:
            flag = True
        d = -(wx * vx + wy * vy + wz * vz)
        if d > 0.0 and d * d > c2 * lw * lv:
            flag = True
        bad[f] = flag


@njit(cache=True)
def _dot_at(X, a, b, c):
    """(x_a − x_c)·(x_b − x_c): the cosine numerator of the angle at c in triangle (a, b, c)."""
    return ((X[a, 0] - X[c, 0]) * (X[b, 0] - X[c, 0]) + (X[a, 1] - X[c, 1]) * (X[b, 1] - X[c, 1])
            + (X[a, 2] - X[c, 2]) * (X[b, 2] - X[c, 2]))


@njit(cache=True)
def vertex_normal_area(hv, hn, vh, X, v):
    """(unit area-weighted normal, barycentric area) of vertex v from its fan."""
    nx = ny = nz = 0.0
    area = 0.0
    h0 = vh[v]
    h = h0
    while True:
        b = hv[hn[h]]
        c = hv[hn[hn[h]]]
        x, y, z = _tri_normal(X[v, 0], X[v, 1], X[v, 2], X[b, 0], X[b, 1], X[b, 2], X[c, 0], X[c, 1], X[c, 2])
        nx += x
        ny += y
        nz += z
        area += math.sqrt(x * x + y * y + z * z) / 6.0
        h = hn[hn[h]] ^ 1
        if h == h0:
            break
    nn = math.sqrt(nx * nx + ny * ny + nz * nz)
    return nx / nn, ny / nn, nz / nn, area


# ------------------------------------------------------------------------------------------
# split
# ------------------------------------------------------------------------------------------

@njit(cache=True)
def _split(hv, hn, hf, vh, val, fh, X, fields, labels, cnt, e):
    """Split edge ``e`` at its chord midpoint; returns the new vertex."""
    h0 = 2 * e
    h1 = h0 + 1
    a = hv[h0]
    b = hv[h1]
    h0n = hn[h0]
    h0p = hn[h0n]
    h1n = hn[h1]
    h1p = hn[h1n]
    c = hv[h0p]
    d = hv[h1p]
    f0 = hf[h0]
    f1 = hf[h1]
    m = cnt[0]
    f2 = cnt[1]
    f3 = f2 + 1
    e1 = cnt[2]
    h2 = 2 * e1          # m -> b
    h3 = h2 + 1          # b -> m
    h4 = h2 + 2          # m -> c
    h5 = h2 + 3          # c -> m
    h6 = h2 + 4          # m -> d
    h7 = h2 + 5          # d -> m
    cnt[0] += 1
    cnt[1] += 2
    cnt[2] += 3
    cnt[3] += 1
    cnt[4] += 2
    cnt[5] += 3
    for j in range(3):
        X[m, j] = 0.5 * (X[a, j] + X[b, j])
    for j in range(fields.shape[1]):
        fields[m, j] = 0.5 * (fields[a, j] + fields[b, j])
    labels[m] = labels[a] if labels[a] <= labels[b] else labels[b]
    # tails
    hv[h1] = m
    hv[h2] = m
    hv[h3] = b
    hv[h4] = m
    hv[h5] = c
    hv[h6] = m
    hv[h7] = d
    # face f0 = (a, m, c): h0, h4, h0p
    hn[h0] = h4
    hn[h4] = h0p
    hn[h0p] = h0
    hf[h4] = f0
    fh[f0] = h0
    # face f2 = (m, b, c): h2, h0n, h5
    hn[h2] = h0n
    hn[h0n] = h5
    hn[h5] = h2
    hf[h2] = f2
    hf[h0n] = f2
    hf[h5] = f2
    fh[f2] = h2
    # face f1 = (m, a, d): h1, h1n, h7
    hn[h1] = h1n
    hn[h1n] = h7
    hn[h7] = h1
    hf[h7] = f1
    fh[f1] = h1
    # face f3 = (b, m, d): h3, h6, h1p
    hn[h3] = h6
    hn[h6] = h1p
    hn[h1p] = h3
    hf[h3] = f3
    hf[h6] = f3
    hf[h1p] = f3
    fh[f3] = h3
    vh[m] = h2
    vh[b] = h3
    vh[a] = h0
    val[m] = 4
    val[c] += 1
    val[d] += 1
    return m


@njit(cache=True)
def split_sweep(mesh, lock, elock, stamp, hi, fc, stats):
    """Split every unlocked edge longer than ``hi``, longest first, on the :class:`HalfEdgeArrays` ``mesh``
    (flips judged by the :class:`FlipCriteria` ``fc``).  Returns the count.

    The two halves of every split edge get ``elock = stamp`` (the collapse sweep of the same
    pass leaves them alone, so a split is not undone at once; the new edges to the opposite
    vertices, short when an opposite angle is obtuse, stay collapsible).  The caller
    guarantees capacity for one split per candidate (:func:`count_long_edges`).

    A long edge that violates Delaunay (an obtuse opposite angle) is flipped instead when the
    flip is allowed (:func:`_flip_ok`): splitting it would leave a very short edge from the new
    vertex to the obtuse corner.
    """
    hv, hn, hf, vh, val, fh, X, fields, labels, cnt = mesh[:10]
    quality, delaunay_tol, cos_fold, cos_coplanar, lam_acc = fc
    ne_hw = cnt[2]
    hi2 = hi * hi
    n = 0
    for e in range(ne_hw):
        a = hv[2 * e]
        if a >= 0 and _dist2(X, a, hv[2 * e + 1]) > hi2:
            n += 1
    if n == 0:
        return 0
    cand = np.empty(n, dtype=np.int64)
    key = np.empty(n)
    n = 0
    for e in range(ne_hw):
        a = hv[2 * e]
        if a >= 0:
            l2 = _dist2(X, a, hv[2 * e + 1])
            if l2 > hi2:
                cand[n] = e
                key[n] = -l2
                n += 1
    order = np.argsort(key, kind="mergesort")
    done = 0
    for q in range(n):
        e = cand[order[q]]
        h0 = 2 * e
        h1 = h0 + 1
        a = hv[h0]
        b = hv[h1]
        c = hv[hn[hn[h0]]]
        d = hv[hn[hn[h1]]]
        if lock[a] == stamp or lock[b] == stamp or lock[c] == stamp or lock[d] == stamp:
            stats[S_LOCK] += 1
            continue
        lock[a] = stamp
        lock[b] = stamp
        lock[c] = stamp
        lock[d] = stamp
        if c != d:
            ok, old_g, new_g, excess, excess_new, vol6, dA, abar, le, c01, cnew = _flip_eval(hv, hn, X, e)
            if ok and excess > delaunay_tol:
                k = 3 if old_g > _g(quality) else 1
                if _flip_ok(hv, hn, vh, val, X, e, k, quality, delaunay_tol, cos_fold, cos_coplanar, lam_acc,
                            stats):
                    _flip(hv, hn, hf, vh, val, fh, e)
                    stats[S_FLIP] += 1
                    continue
        e1 = cnt[2]
        m = _split(hv, hn, hf, vh, val, fh, X, fields, labels, cnt, e)
        elock[e] = stamp
        elock[e1] = stamp
        lock[m] = stamp
        done += 1
    stats[S_SPLIT] += done
    return done


# ------------------------------------------------------------------------------------------
# collapse
# ------------------------------------------------------------------------------------------

@njit(cache=True)
def _link_ok(hv, hn, vh, a, b, c, d, mark):
    """Link condition: the common neighbours of a and b are exactly {c, d}.

    ``mark`` is a scratch array holding -1 everywhere; it is restored before returning.
    """
    h0 = vh[a]
    h = h0
    while True:
        mark[hv[h ^ 1]] = a
        h = hn[hn[h]] ^ 1
        if h == h0:
            break
    common = 0
    other = 0
    h0 = vh[b]
    h = h0
    while True:
        w = hv[h ^ 1]
        if mark[w] == a:
            if w == c or w == d:
                common += 1
            else:
                other += 1
        h = hn[hn[h]] ^ 1
        if h == h0:
            break
    h0 = vh[a]
    h = h0
    while True:
        mark[hv[h ^ 1]] = -1
        h = hn[hn[h]] ^ 1
        if h == h0:
            break
    return common == 2 and other == 0


@njit(cache=True)
def _collapse_geometry(hv, hn, hf, vh, X, a, b, f0, f1, px, py, pz, cos_fold, hi2):
    """Checks of b (and a) moved to p.

    Returns (ok, dA, gmax_new, g·(p - x_b) - V_old (6x), g (6x) as gx, gy, gz) where gmax_new
    ranks the smallest new angle (:func:`_tri_gmax`) and the
    volume change of the collapse is (g·(p - x_b) - V_old) / 6 with all volumes relative to x_b.
    ``ok`` is False if a face folds, degenerates, or a new edge exceeds sqrt(hi2).
    """
    ox, oy, oz = X[b, 0], X[b, 1], X[b, 2]
    rx, ry, rz = px - ox, py - oy, pz - oz
    gx = 0.0
    gy = 0.0
    gz = 0.0
    v_old = 0.0
    a_old = 0.0
    a_new = 0.0
    gmax_new = -1.0
    ok = True
    for v in (a, b):
        h0 = vh[v]
        h = h0
        while True:
            f = hf[h]
            w1 = hv[hn[h]]
            w2 = hv[hn[hn[h]]]
            if f != f0 and f != f1:
                vx, vy, vz = X[v, 0] - ox, X[v, 1] - oy, X[v, 2] - oz
                w1x, w1y, w1z = X[w1, 0] - ox, X[w1, 1] - oy, X[w1, 2] - oz
                w2x, w2y, w2z = X[w2, 0] - ox, X[w2, 1] - oy, X[w2, 2] - oz
                cx, cy, cz = _cross(w1x, w1y, w1z, w2x, w2y, w2z)
                gx += cx
                gy += cy
                gz += cz
                v_old += vx * cx + vy * cy + vz * cz
                nox, noy, noz = _tri_normal(vx, vy, vz, w1x, w1y, w1z, w2x, w2y, w2z)
                nnx, nny, nnz = _tri_normal(rx, ry, rz, w1x, w1y, w1z, w2x, w2y, w2z)
                lo = math.sqrt(nox * nox + noy * noy + noz * noz)
                ln = math.sqrt(nnx * nnx + nny * nny + nnz * nnz)
                a_old += 0.5 * lo
                a_new += 0.5 * ln
                if ln <= 1e-14 * (lo + 1e-300) or nox * nnx + noy * nny + noz * nnz <= cos_fold * lo * ln:
                    ok = False
                gq = _tri_gmax(rx, ry, rz, w1x, w1y, w1z, w2x, w2y, w2z)
                if gq > gmax_new:
                    gmax_new = gq
                dx, dy, dz = w1x - rx, w1y - ry, w1z - rz
                if dx * dx + dy * dy + dz * dz > hi2:
                    ok = False
            h = hn[hn[h]] ^ 1
            if h == h0:
                break
    # the two removed faces
    for f in (f0, f1):
        h = vh[a]
        # find a half-edge of f via the edge a-b: f0 holds a->b, f1 holds b->a
        hh = h
        while hf[hh] != f:
            hh = hn[hn[hh]] ^ 1
        u = hv[hh]
        w1 = hv[hn[hh]]
        w2 = hv[hn[hn[hh]]]
        ux, uy, uz = X[u, 0] - ox, X[u, 1] - oy, X[u, 2] - oz
        w1x, w1y, w1z = X[w1, 0] - ox, X[w1, 1] - oy, X[w1, 2] - oz
        w2x, w2y, w2z = X[w2, 0] - ox, X[w2, 1] - oy, X[w2, 2] - oz
        v_old += _vol6(ux, uy, uz, w1x, w1y, w1z, w2x, w2y, w2z)
        nx, ny, nz = _tri_normal(ux, uy, uz, w1x, w1y, w1z, w2x, w2y, w2z)
        a_old += 0.5 * math.sqrt(nx * nx + ny * ny + nz * nz)
    dv6 = gx * rx + gy * ry + gz * rz - v_old
    return ok, a_new - a_old, gmax_new, dv6, gx, gy, gz


@njit(cache=True)
def _patch_gmax(hv, hn, vh, X, a, b):
    """:func:`_tri_gmax` of the smallest interior angle over the faces of the fans of a and b."""
    gmax = -1.0
    for v in (a, b):
        h0 = vh[v]
        h = h0
        while True:
            w1 = hv[hn[h]]
            w2 = hv[hn[hn[h]]]
            if v == b or (w1 != b and w2 != b):        # count f0, f1 once
                ax, ay, az = X[v, 0], X[v, 1], X[v, 2]
                bx, by, bz = X[w1, 0], X[w1, 1], X[w1, 2]
                cx, cy, cz = X[w2, 0], X[w2, 1], X[w2, 2]
                gq = _tri_gmax(ax, ay, az, bx, by, bz, cx, cy, cz)
                if gq > gmax:
                    gmax = gq
            h = hn[hn[h]] ^ 1
            if h == h0:
                break
    return gmax


@njit(cache=True)
def _collapse(hv, hn, hf, vh, val, fh, cnt, h0):
    """Collapse half-edge ``h0`` = a -> b: vertex a is removed, b kept (positions untouched)."""
    h1 = h0 ^ 1
    a = hv[h0]
    b = hv[h1]
    h0n = hn[h0]
    h0p = hn[h0n]
    h1n = hn[h1]
    h1p = hn[h1n]
    c = hv[h0p]
    d = hv[h1p]
    f0 = hf[h0]
    f1 = hf[h1]
    t = h0p ^ 1          # a -> c, in the face across a-c
    s = h1n ^ 1          # d -> a, in the face across a-d
    va = val[a]
    # every half-edge leaving a now leaves b
    hh = h0
    while True:
        hv[hh] = b
        hh = hn[hn[hh]] ^ 1
        if hh == h0:
            break
    # the face across a-c takes h0n (b -> c) in place of t
    pt = hn[hn[t]]
    g2 = hf[t]
    hn[pt] = h0n
    hn[h0n] = hn[t]
    hf[h0n] = g2
    if fh[g2] == t:
        fh[g2] = h0n
    # the face across a-d takes h1p (d -> b) in place of s
    ps = hn[hn[s]]
    g4 = hf[s]
    hn[ps] = h1p
    hn[h1p] = hn[s]
    hf[h1p] = g4
    if fh[g4] == s:
        fh[g4] = h1p
    for x in (h0, h1, h0p, t, h1n, s):
        hv[x] = -1
        hn[x] = -1
        hf[x] = -1
    fh[f0] = -1
    fh[f1] = -1
    vh[a] = -1
    vh[b] = h0n
    vh[c] = h0n ^ 1
    vh[d] = h1p
    val[b] = va + val[b] - 4
    val[a] = 0
    val[c] -= 1
    val[d] -= 1
    cnt[3] -= 1
    cnt[4] -= 2
    cnt[5] -= 3
    return b


@njit(cache=True)
def collapse_sweep(mesh, lock, elock, split_stamp, stamp, cc, bad, fnorm, stats):
    """Collapse unlocked short edges (and shortest edges of bad faces), shortest first, on the
    :class:`HalfEdgeArrays` ``mesh`` by the :class:`CollapseCriteria` ``cc``.

    Forced collapses (shortest edge of a bad face, or an edge shorter than ``short_hard``) may
    create edges up to ``hi_forced`` (a later pass splits them) and relax the valence limits.
    ``bad`` (cap_f,) bool and ``fnorm`` (cap_f,) float scratch, filled by :func:`face_flags`.
    """
    hv, hn, hf, vh, val, fh, X, fields, labels, cnt = mesh[:10]
    mark = mesh.mark
    lo, hi, short_hard, hi_forced, floor, area_floor, cos_fold, correct_volume, use_labels = cc
    face_flags(hv, hn, fh, X, cnt, floor, area_floor, bad, fnorm)
    g_floor = _g(floor)
    ne_hw = cnt[2]
    lo2 = lo * lo
    hi2 = hi * hi
    sh2 = short_hard * short_hard
    hf2 = hi_forced * hi_forced
    n = 0
    cand = np.empty(ne_hw, dtype=np.int64)
    key = np.empty(ne_hw)
    forced_flag = np.zeros(ne_hw, dtype=np.int64)       # 0 no, 1 bad face, 2 very short
    for e in range(ne_hw):
        a = hv[2 * e]
        if a < 0:
            continue
        b = hv[2 * e + 1]
        l2 = _dist2(X, a, b)
        forced = 2 if l2 < sh2 else 0
        for s in range(2):
            h = 2 * e + s
            if bad[hf[h]]:
                w = hv[hn[h]]
                z = hv[hn[hn[h]]]
                if l2 <= _dist2(X, w, z) and l2 <= _dist2(X, z, hv[h]):
                    forced = 1
        if l2 < lo2 or forced > 0:
            cand[n] = e
            key[n] = l2
            forced_flag[n] = forced
            n += 1
    if n == 0:
        return 0
    order = np.argsort(key[:n], kind="mergesort")
    done = 0
    for q in range(n):
        e = cand[order[q]]
        forced = forced_flag[order[q]]
        if hv[2 * e] < 0 or elock[e] == split_stamp:
            continue
        a0 = hv[2 * e]
        b0 = hv[2 * e + 1]
        if lock[a0] == stamp or lock[b0] == stamp:
            stats[S_LOCK] += 1
            continue
        if cnt[3] <= 4:
            break
        if use_labels and labels[a0] != labels[b0]:
            continue
        c0 = hv[hn[hn[2 * e]]]
        d0 = hv[hn[hn[2 * e + 1]]]
        vmin = 4 if forced > 0 else 5
        vmax = 9 if forced > 0 else 8
        if val[c0] < vmin or val[d0] < vmin or val[a0] + val[b0] - 4 > vmax:
            stats[S_CCHECK] += 1
            continue
        if not _link_ok(hv, hn, vh, a0, b0, c0, d0, mark):
            stats[S_CCHECK] += 1
            continue
        # Hermite midpoint from the vertex normals
        ex = X[b0, 0] - X[a0, 0]
        ey = X[b0, 1] - X[a0, 1]
        ez = X[b0, 2] - X[a0, 2]
        nax, nay, naz, area_a = vertex_normal_area(hv, hn, vh, X, a0)
        nbx, nby, nbz, area_b = vertex_normal_area(hv, hn, vh, X, b0)
        nx = nax + nbx
        ny = nay + nby
        nz = naz + nbz
        nn = math.sqrt(nx * nx + ny * ny + nz * nz)
        nx /= nn
        ny /= nn
        nz /= nn
        sag = ((nbx - nax) * ex + (nby - nay) * ey + (nbz - naz) * ez) / 8.0
        mx = 0.5 * (X[a0, 0] + X[b0, 0]) + sag * nx
        my = 0.5 * (X[a0, 1] + X[b0, 1]) + sag * ny
        mz = 0.5 * (X[a0, 2] + X[b0, 2]) + sag * nz
        old_g = _patch_gmax(hv, hn, vh, X, a0, b0)
        # new faces must not have an angle below min(floor, old smallest angle); a collapse forced
        # by a bad face must improve the smallest angle (comparisons through g = cos·|cos|)
        need_g = old_g if forced == 1 else max(g_floor, old_g)
        long2 = hf2 if forced > 0 else hi2
        # both orders give the same triangles; keep the endpoint of higher valence (ties:
        # the smaller id) so that the surviving id and label are deterministic
        if (val[b0] > val[a0]) or (val[b0] == val[a0] and b0 < a0):
            a, b = a0, b0
        else:
            a, b = b0, a0
        h = 2 * e if hv[2 * e] == a else 2 * e + 1        # a -> b
        f0 = hf[h]
        f1 = hf[h ^ 1]
        px, py, pz = mx, my, mz
        ok, dA, gnew, dv6, gx, gy, gz = _collapse_geometry(hv, hn, hf, vh, X, a, b, f0, f1,
                                                          px, py, pz, cos_fold, long2)
        if correct_volume:
            gn = gx * nx + gy * ny + gz * nz
            if abs(gn) > 1e-300:
                sft = -dv6 / gn
                px += sft * nx
                py += sft * ny
                pz += sft * nz
                ok, dA, gnew, dv6, gx, gy, gz = _collapse_geometry(hv, hn, hf, vh, X, a, b, f0, f1,
                                                                  px, py, pz, cos_fold, long2)
        if not ok or gnew > need_g or (forced == 1 and gnew >= old_g):
            stats[S_CCHECK] += 1
            continue
        wa = area_a if a == a0 else area_b
        wb = area_b if a == a0 else area_a
        ws = wa + wb
        for j in range(fields.shape[1]):
            fields[b, j] = (wa * fields[a, j] + wb * fields[b, j]) / ws
        _collapse(hv, hn, hf, vh, val, fh, cnt, h)
        X[b, 0] = px
        X[b, 1] = py
        X[b, 2] = pz
        lock[b] = stamp
        h0 = vh[b]
        hh = h0
        while True:
            lock[hv[hh ^ 1]] = stamp
            hh = hn[hn[hh]] ^ 1
            if hh == h0:
                break
        done += 1
        if forced > 0:
            stats[S_FCOLLAPSE] += 1
    stats[S_COLLAPSE] += done
    return done


# ------------------------------------------------------------------------------------------
# flip
# ------------------------------------------------------------------------------------------

@njit(cache=True)
def _has_edge(hv, hn, vh, c, d):
    h0 = vh[c]
    h = h0
    while True:
        if hv[h ^ 1] == d:
            return True
        h = hn[hn[h]] ^ 1
        if h == h0:
            return False


@njit(cache=True)
def _flip(hv, hn, hf, vh, val, fh, e):
    """Flip edge ``e``: faces (a, b, c), (b, a, d) become (d, b, c), (a, d, c)."""
    h0 = 2 * e
    h1 = h0 + 1
    a = hv[h0]
    b = hv[h1]
    h0n = hn[h0]
    h0p = hn[h0n]
    h1n = hn[h1]
    h1p = hn[h1n]
    c = hv[h0p]
    d = hv[h1p]
    f0 = hf[h0]
    f1 = hf[h1]
    hv[h0] = c
    hv[h1] = d
    # f0 = (d, b, c): h1p (d->b), h0n (b->c), h0 (c->d)
    hn[h1p] = h0n
    hn[h0n] = h0
    hn[h0] = h1p
    hf[h1p] = f0
    hf[h0n] = f0
    hf[h0] = f0
    fh[f0] = h0
    # f1 = (a, d, c): h1n (a->d), h1 (d->c), h0p (c->a)
    hn[h1n] = h1
    hn[h1] = h0p
    hn[h0p] = h1n
    hf[h1n] = f1
    hf[h1] = f1
    hf[h0p] = f1
    fh[f1] = h1
    vh[a] = h1n
    vh[b] = h0n
    vh[c] = h0p
    vh[d] = h1p
    val[a] -= 1
    val[b] -= 1
    val[c] += 1
    val[d] += 1


@njit(cache=True)
def _flip_eval(hv, hn, X, e):
    """Geometry of the quad of edge e: (ok, g of the old and of the new smallest angle
    (:func:`_tri_gmax`; larger g = smaller angle), Delaunay excess
    α + β − π of the edge, the same for the flipped edge, |vol6(abcd)|, new area - old area, mean old face area, edge length, cos between old normals,
    min cos between each new normal and the mean old normal)."""
    h0 = 2 * e
    h1 = h0 + 1
    a = hv[h0]
    b = hv[h1]
    c = hv[hn[hn[h0]]]
    d = hv[hn[hn[h1]]]
    ax, ay, az = X[a, 0], X[a, 1], X[a, 2]
    bx, by, bz = X[b, 0] - ax, X[b, 1] - ay, X[b, 2] - az
    cx, cy, cz = X[c, 0] - ax, X[c, 1] - ay, X[c, 2] - az
    dx, dy, dz = X[d, 0] - ax, X[d, 1] - ay, X[d, 2] - az
    # old faces (a, b, c), (b, a, d) with a at the origin
    g0 = _tri_gmax(0.0, 0.0, 0.0, bx, by, bz, cx, cy, cz)
    g1 = _tri_gmax(bx, by, bz, 0.0, 0.0, 0.0, dx, dy, dz)
    ang_c = _angle(-cx, -cy, -cz, bx - cx, by - cy, bz - cz)
    ang_d = _angle(bx - dx, by - dy, bz - dz, -dx, -dy, -dz)
    n0x, n0y, n0z = _tri_normal(0.0, 0.0, 0.0, bx, by, bz, cx, cy, cz)
    n1x, n1y, n1z = _tri_normal(bx, by, bz, 0.0, 0.0, 0.0, dx, dy, dz)
    l0 = math.sqrt(n0x * n0x + n0y * n0y + n0z * n0z)
    l1 = math.sqrt(n1x * n1x + n1y * n1y + n1z * n1z)
    # new faces (d, b, c), (a, d, c)
    g2 = _tri_gmax(dx, dy, dz, bx, by, bz, cx, cy, cz)
    g3 = _tri_gmax(0.0, 0.0, 0.0, dx, dy, dz, cx, cy, cz)
    ang_b = _angle(dx - bx, dy - by, dz - bz, cx - bx, cy - by, cz - bz)
    ang_a = _angle(dx, dy, dz, cx, cy, cz)
    n2x, n2y, n2z = _tri_normal(dx, dy, dz, bx, by, bz, cx, cy, cz)
    n3x, n3y, n3z = _tri_normal(0.0, 0.0, 0.0, dx, dy, dz, cx, cy, cz)
    l2 = math.sqrt(n2x * n2x + n2y * n2y + n2z * n2z)
    l3 = math.sqrt(n3x * n3x + n3y * n3y + n3z * n3z)
    ok = l0 > 0.0 and l1 > 0.0 and l2 > 0.0 and l3 > 0.0
    old_g = g0 if g0 > g1 else g1
    new_g = g2 if g2 > g3 else g3
    cos01 = 0.0
    cos_new = -1.0
    if ok:
        cos01 = (n0x * n1x + n0y * n1y + n0z * n1z) / (l0 * l1)
        mx = n0x / l0 + n1x / l1
        my = n0y / l0 + n1y / l1
        mz = n0z / l0 + n1z / l1
        lm = math.sqrt(mx * mx + my * my + mz * mz)
        if lm > 0.0:
            c2 = (n2x * mx + n2y * my + n2z * mz) / (l2 * lm)
            c3 = (n3x * mx + n3y * my + n3z * mz) / (l3 * lm)
            cos_new = c2 if c2 < c3 else c3
    vol6 = abs(_vol6(bx, by, bz, cx, cy, cz, dx, dy, dz))
    d_area = 0.5 * (l2 + l3 - l0 - l1)
    abar = 0.25 * (l0 + l1)
    le = math.sqrt(bx * bx + by * by + bz * bz)
    return (ok, old_g, new_g, ang_c + ang_d - math.pi, ang_a + ang_b - math.pi, vol6, d_area, abar, le,
            cos01, cos_new)


@njit(cache=True)
def _flip_ok(hv, hn, vh, val, X, e, k, quality, delaunay_tol, cos_fold, cos_coplanar, lam_acc, stats):
    """Whether edge e may be flipped as a candidate of kind k (2 forced, 3 Delaunay on a
    mediocre pair, 1 Delaunay, 0 valence); counts the rejection in ``stats``."""
    h0 = 2 * e
    h1 = h0 + 1
    a = hv[h0]
    b = hv[h1]
    c = hv[hn[hn[h0]]]
    d = hv[hn[hn[h1]]]
    vmin = 4 if k == 2 else 5
    vmax = 8 if k == 2 else 7
    if val[a] < vmin or val[b] < vmin or val[c] > vmax or val[d] > vmax:
        stats[S_FCHECK] += 1
        return False
    if k == 0:
        dval = ((val[a] - 7) ** 2 + (val[b] - 7) ** 2 + (val[c] - 5) ** 2 + (val[d] - 5) ** 2
                - (val[a] - 6) ** 2 - (val[b] - 6) ** 2 - (val[c] - 6) ** 2 - (val[d] - 6) ** 2)
        if dval >= 0:
            return False
    if c == d or _has_edge(hv, hn, vh, c, d):
        stats[S_FCHECK] += 1
        return False
    ok, old_g, new_g, excess, excess_new, vol6, dA, abar, le, c01, cnew = _flip_eval(hv, hn, X, e)
    if not ok or c01 <= cos_coplanar or cnew <= cos_fold:
        stats[S_FCHECK] += 1
        return False
    if k == 0:
        # a valence flip must not create an edge the Delaunay rule would flip back
        if new_g > max(old_g, _g(quality)) or excess_new > delaunay_tol:
            stats[S_FCHECK] += 1
            return False
    elif new_g >= old_g:
        stats[S_FCHECK] += 1
        return False
    if k < 2 and (vol6 / 6.0 > lam_acc * abar * le or abs(dA) > lam_acc * abar):
        stats[S_FGAP] += 1
        return False
    return True


@njit(cache=True)
def flip_sweep(mesh, lock, stamp, floor, area_floor, fc, bad, fnorm, flags_fresh, stats):
    """Flip unlocked edges that are forced, non-Delaunay or valence-improving (by priority), on the
    :class:`HalfEdgeArrays` ``mesh`` by the :class:`FlipCriteria` ``fc``; ``floor``, ``area_floor``
    define bad faces (:func:`face_flags`).

    ``flags_fresh``: ``bad``/``fnorm`` already describe the current mesh (else recomputed).
    """
    hv, hn, hf, vh, val, fh, X = mesh[:7]
    cnt = mesh.cnt
    quality, delaunay_tol, cos_fold, cos_coplanar, lam_acc = fc
    if not flags_fresh:
        face_flags(hv, hn, fh, X, cnt, floor, area_floor, bad, fnorm)
    g_quality = _g(quality)
    ne_hw = cnt[2]
    cand = np.empty(ne_hw, dtype=np.int64)
    key = np.empty(ne_hw)
    kind = np.empty(ne_hw, dtype=np.int64)   # 2 forced, 3 Delaunay on a mediocre pair, 1 Delaunay, 0 valence
    n = 0
    for e in range(ne_hw):
        h0 = 2 * e
        a = hv[h0]
        if a < 0:
            continue
        h1 = h0 + 1
        b = hv[h1]
        c = hv[hn[hn[h0]]]
        d = hv[hn[hn[h1]]]
        if c == d:
            continue
        forced = False
        if bad[hf[h0]] or bad[hf[h1]]:
            l2 = _dist2(X, a, b)
            if bad[hf[h0]] and l2 >= _dist2(X, b, c) and l2 >= _dist2(X, c, a):
                forced = True
            if bad[hf[h1]] and l2 >= _dist2(X, a, d) and l2 >= _dist2(X, d, b):
                forced = True
        dval = ((val[a] - 7) ** 2 + (val[b] - 7) ** 2 + (val[c] - 5) ** 2 + (val[d] - 5) ** 2
                - (val[a] - 6) ** 2 - (val[b] - 6) ** 2 - (val[c] - 6) ** 2 - (val[d] - 6) ** 2)
        if forced:
            cand[n] = e
            key[n] = -4.0
            kind[n] = 2
            n += 1
            continue
        # α + β > π  ⟺  cot α + cot β < 0; the excess angle only where that holds
        if _dot_at(X, a, b, c) * fnorm[hf[h1]] + _dot_at(X, b, a, d) * fnorm[hf[h0]] < 0.0:
            ok, old_g, new_g, excess, excess_new, vol6, dA, abar, le, c01, cnew = _flip_eval(hv, hn, X, e)
            if ok and excess > delaunay_tol:
                cand[n] = e
                if old_g > g_quality:
                    key[n] = -2.0 - excess
                    kind[n] = 3
                else:
                    key[n] = -1.0 - excess
                    kind[n] = 1
                n += 1
                continue
        if dval < 0:
            cand[n] = e
            key[n] = 0.01 * dval
            kind[n] = 0
            n += 1
    if n == 0:
        return 0
    order = np.argsort(key[:n], kind="mergesort")
    done = 0
    for q in range(n):
        e = cand[order[q]]
        k = kind[order[q]]
        h0 = 2 * e
        h1 = h0 + 1
        a = hv[h0]
        b = hv[h1]
        c = hv[hn[hn[h0]]]
        d = hv[hn[hn[h1]]]
        if lock[a] == stamp or lock[b] == stamp or lock[c] == stamp or lock[d] == stamp:
            stats[S_LOCK] += 1
            continue
        if not _flip_ok(hv, hn, vh, val, X, e, k, quality, delaunay_tol, cos_fold, cos_coplanar, lam_acc,
                        stats):
            continue
        _flip(hv, hn, hf, vh, val, fh, e)
        lock[a] = stamp
        lock[b] = stamp
        lock[c] = stamp
        lock[d] = stamp
        done += 1
        if k == 2:
            stats[S_FFLIP] += 1
    stats[S_FLIP] += done
    return done


# ------------------------------------------------------------------------------------------
# single operations with their topological checks (tests, tools; the sweeps do more checks)
# ------------------------------------------------------------------------------------------

@njit(cache=True)
def _try_flip(hv, hn, hf, vh, val, fh, e):
    if hv[2 * e] < 0:
        return False
    a = hv[2 * e]
    b = hv[2 * e + 1]
    c = hv[hn[hn[2 * e]]]
    d = hv[hn[hn[2 * e + 1]]]
    if c == d or val[a] < 4 or val[b] < 4 or _has_edge(hv, hn, vh, c, d):
        return False
    _flip(hv, hn, hf, vh, val, fh, e)
    return True


@njit(cache=True)
def _try_collapse(hv, hn, hf, vh, val, fh, X, fields, cnt, mark, e):
    if hv[2 * e] < 0 or cnt[3] <= 4:
        return -1
    a = hv[2 * e]
    b = hv[2 * e + 1]
    c = hv[hn[hn[2 * e]]]
    d = hv[hn[hn[2 * e + 1]]]
    if val[c] < 4 or val[d] < 4 or not _link_ok(hv, hn, vh, a, b, c, d, mark):
        return -1
    for j in range(3):
        X[b, j] = 0.5 * (X[a, j] + X[b, j])
    for j in range(fields.shape[1]):
        fields[b, j] = 0.5 * (fields[a, j] + fields[b, j])
    _collapse(hv, hn, hf, vh, val, fh, cnt, 2 * e)
    return b


def split_edge(he, e: int) -> int:
    """Split live edge ``e`` of a :class:`~solver.mesh.halfedge.HalfEdgeMesh` at its midpoint; returns
    the new vertex (-1 if the edge is dead)."""
    if e < 0 or e >= he.cnt[2] or he.hv[2 * e] < 0:
        return -1
    he.ensure_capacity(1, 2, 3)
    he.dirty = True
    return int(_split(he.hv, he.hn, he.hf, he.vh, he.val, he.fh, he.X, he.fields, he.labels, he.cnt, e))


def flip_edge(he, e: int) -> bool:
    """Flip live edge ``e`` if that keeps the mesh a valid manifold (c ≠ d, edge c–d absent,
    valences of a and b at least 4).  Geometry is not checked."""
    if e < 0 or e >= he.cnt[2]:
        return False
    ok = bool(_try_flip(he.hv, he.hn, he.hf, he.vh, he.val, he.fh, e))
    he.dirty |= ok
    return ok


def collapse_edge(he, e: int) -> int:
    """Collapse live edge ``e`` into its second endpoint at the midpoint if the link condition
    and the valence limits allow; returns the kept vertex or -1."""
    if e < 0 or e >= he.cnt[2]:
        return -1
    b = int(_try_collapse(he.hv, he.hn, he.hf, he.vh, he.val, he.fh, he.X, he.fields, he.cnt, he.mark, e))
    he.dirty |= b >= 0
    return b
