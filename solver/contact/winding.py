"""Inside tests for closed meshes: the winding number of a triangle mesh at a point, the sum of the
signed solid angles of its faces over 4π (van Oosterom & Strackee, IEEE Trans. Biomed. Eng. 30,
125, 1983): 1 inside a closed outward-oriented mesh, 0 outside (docs/theory/many_cells.md §5)."""
from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def winding_numbers(P, V, F, out):
    """Winding number of the mesh (V (N, 3), F (M, 3)) at each point of P (n, 3) into ``out`` (n,)."""
    lo = np.empty(3)
    hi = np.empty(3)
    for ax in range(3):
        lo[ax] = V[:, ax].min()
        hi[ax] = V[:, ax].max()
    for i in range(P.shape[0]):
        px, py, pz = P[i, 0], P[i, 1], P[i, 2]
        if px < lo[0] or px > hi[0] or py < lo[1] or py > hi[1] or pz < lo[2] or pz > hi[2]:
            out[i] = 0.0
            continue
        s = 0.0
        for f in range(F.shape[0]):
            ax_, ay_, az_ = V[F[f, 0], 0] - px, V[F[f, 0], 1] - py, V[F[f, 0], 2] - pz
            bx, by, bz = V[F[f, 1], 0] - px, V[F[f, 1], 1] - py, V[F[f, 1], 2] - pz
            cx, cy, cz = V[F[f, 2], 0] - px, V[F[f, 2], 1] - py, V[F[f, 2], 2] - pz
            la = math.sqrt(ax_ * ax_ + ay_ * ay_ + az_ * az_)
            lb = math.sqrt(bx * bx + by * by + bz * bz)
            lc = math.sqrt(cx * cx + cy * cy + cz * cz)
            det = ax_ * (by * cz - bz * cy) - ay_ * (bx * cz - bz * cx) + az_ * (bx * cy - by * cx)
            den = (la * lb * lc + (ax_ * bx + ay_ * by + az_ * bz) * lc + (ax_ * cx + ay_ * cy + az_ * cz) * lb
                   + (bx * cx + by * cy + bz * cz) * la)
            s += 2.0 * math.atan2(det, den)
        out[i] = s / (4.0 * math.pi)


def inside(P, V, F) -> np.ndarray:
    """(n,) bool: which points of P lie inside the closed mesh (V, F) (winding number > 1/2)."""
    P = np.ascontiguousarray(np.atleast_2d(P), dtype=np.float64)
    out = np.empty(P.shape[0])
    winding_numbers(P, np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(F, dtype=np.int64), out)
    return out > 0.5


def interpenetrations(meshes) -> np.ndarray:
    """(k, k) int: entry [a, b] counts the vertices of mesh a inside mesh b (diagonal 0); ``meshes``
    a sequence of (vertices, faces).  Only pairs whose bounding boxes overlap are tested."""
    k = len(meshes)
    out = np.zeros((k, k), dtype=np.int64)
    boxes = [(np.min(v, axis=0), np.max(v, axis=0)) for v, _ in meshes]
    for a in range(k):
        for b in range(k):
            if a == b or np.any(boxes[a][1] < boxes[b][0]) or np.any(boxes[b][1] < boxes[a][0]):
                continue
            out[a, b] = int(inside(meshes[a][0], *meshes[b]).sum())
    return out


@njit(cache=True)
def _segment_hits(V, E, W, F):
    """Number of segments (V[E[e,0]], V[E[e,1]]) that cross a triangle of (W, F) (Möller–Trumbore,
    both ends strictly on opposite sides within the triangle)."""
    hits = 0
    for e in range(E.shape[0]):
        ox, oy, oz = V[E[e, 0], 0], V[E[e, 0], 1], V[E[e, 0], 2]
        dx, dy, dz = V[E[e, 1], 0] - ox, V[E[e, 1], 1] - oy, V[E[e, 1], 2] - oz
        lo0, hi0 = min(ox, ox + dx), max(ox, ox + dx)
        lo1, hi1 = min(oy, oy + dy), max(oy, oy + dy)
        lo2, hi2 = min(oz, oz + dz), max(oz, oz + dz)
        for f in range(F.shape[0]):
            a, b, c = F[f, 0], F[f, 1], F[f, 2]
            if (max(W[a, 0], W[b, 0], W[c, 0]) < lo0 or min(W[a, 0], W[b, 0], W[c, 0]) > hi0
                    or max(W[a, 1], W[b, 1], W[c, 1]) < lo1 or min(W[a, 1], W[b, 1], W[c, 1]) > hi1
                    or max(W[a, 2], W[b, 2], W[c, 2]) < lo2 or min(W[a, 2], W[b, 2], W[c, 2]) > hi2):
                continue
            e1x, e1y, e1z = W[b, 0] - W[a, 0], W[b, 1] - W[a, 1], W[b, 2] - W[a, 2]
            e2x, e2y, e2z = W[c, 0] - W[a, 0], W[c, 1] - W[a, 1], W[c, 2] - W[a, 2]
            px, py, pz = dy * e2z - dz * e2y, dz * e2x - dx * e2z, dx * e2y - dy * e2x
            det = e1x * px + e1y * py + e1z * pz
            if det == 0.0:
                continue
            inv = 1.0 / det
            tx, ty, tz = ox - W[a, 0], oy - W[a, 1], oz - W[a, 2]
            u = (tx * px + ty * py + tz * pz) * inv
            if u < 0.0 or u > 1.0:
                continue
            qx, qy, qz = ty * e1z - tz * e1y, tz * e1x - tx * e1z, tx * e1y - ty * e1x
            v = (dx * qx + dy * qy + dz * qz) * inv
            if v < 0.0 or u + v > 1.0:
                continue
            s = (e2x * qx + e2y * qy + e2z * qz) * inv
            if 0.0 < s < 1.0:
                hits += 1
    return hits


def edge_crossings(meshes) -> np.ndarray:
    """(k, k) int: [a, b] counts the (edge of mesh a, triangle of mesh b) pairs that intersect — the
    check that membranes do not pass through each other between vertices (§5); ``meshes`` a sequence
    of (vertices, faces).  Only pairs whose bounding boxes overlap are tested (all edge–triangle
    pairs of those: for tests, not for the step)."""
    k = len(meshes)
    out = np.zeros((k, k), dtype=np.int64)
    boxes = [(np.min(v, axis=0), np.max(v, axis=0)) for v, _ in meshes]
    edges = []
    for v, f in meshes:
        e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        edges.append(np.ascontiguousarray(np.unique(e, axis=0), dtype=np.int64))
    for a in range(k):
        for b in range(k):
            if a == b or np.any(boxes[a][1] < boxes[b][0]) or np.any(boxes[b][1] < boxes[a][0]):
                continue
            out[a, b] = _segment_hits(np.ascontiguousarray(meshes[a][0], dtype=np.float64), edges[a],
                                      np.ascontiguousarray(meshes[b][0], dtype=np.float64),
                                      np.ascontiguousarray(meshes[b][1], dtype=np.int64))
    return out
