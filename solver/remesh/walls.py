"""Walls in a remesh pass: no vertex a pass creates or moves ends inside a wall or in the barrier's hard
core (docs/theory/confinement.md §5.3).

A split puts a vertex at a chord midpoint, a collapse at a Hermite midpoint shifted along the normal, the
relaxation and the gap correction move vertices tangentially and by small constraint steps.  None of
these knows about walls: a chord midpoint lies inside a ball obstacle whose surface the edge spans, and a
Hermite midpoint between two vertices of the contact band whose normals point into the wall lies below a
plane.  :class:`WallGuard` therefore

* fixes, before the pass, a *floor* per wall, f_k = FLOOR_FRACTION · min_i d_k(x_i) (½: the fraction
  of its gap that one guarded time step lets a vertex keep; the floor is > 0 and below every vertex's
  distance before the pass), and for a ball obstacle a face floor, ½ · the smallest face distance;
* after the topological operations and again after the relaxation and correction, projects every vertex
  with d_k(x) < f_k back to the floor along the wall's gradient, x ← x + (f_k − d)∇d/|∇d|² (exact in one
  iteration for planes, cylinders, balls and the faces of boxes; a few iterations for a ``Grid``);
* for a ball obstacle, also keeps every face's distance to the ball above the floor (a collapse or flip
  can make a face that cuts through the ball between its corners): the corners of such a face move
  outward along the ball's radius by the face's shortfall, iterated;
* refuses the pass (the caller keeps the mesh it had) if a vertex still has d_k ≤ 0 or a face is pierced
  by a convex obstacle (:func:`solver.walls.checks.faces_piercing`: boxes and posts are checked, not
  projected).

The contact energy enters the pass through the term list (the remesher's U includes the wall term), so
the gap correction also holds the contact energy.
"""
from __future__ import annotations

import numpy as np

from solver.walls.checks import faces_piercing, sphere_face_gaps
from solver.walls.distance import signed_distance
from solver.walls.shapes import SPHERE

#: fraction of the smallest gap a pass may take (the step guard's fraction)
FLOOR_FRACTION = 0.5
#: projection iterations (one suffices for the analytic walls)
ITERATIONS = 8


class WallGuard:
    """Keeps the vertices of a remesh pass off ``walls`` (module docstring).

    ``floors(X, faces)`` before the pass; ``project(X, floors, faces)`` after each stage (in place, returns
    the number of vertices moved); ``refusal(X, faces, floors)`` a reason string if the result is not
    valid, else ''.
    """

    def __init__(self, walls):
        self.walls = tuple(walls)

    def distances(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n_walls, N) signed distances and (n_walls, N, 3) gradients at X."""
        X = np.ascontiguousarray(X, dtype=np.float64)
        d = np.empty((len(self.walls), X.shape[0]))
        g = np.empty((len(self.walls), X.shape[0], 3))
        for k, w in enumerate(self.walls):
            signed_distance(w, X, d[k], g[k])
        return d, g

    def floors(self, X: np.ndarray, faces: np.ndarray | None = None) -> np.ndarray:
        """(n_walls, 2) floors of each wall [l]: FLOOR_FRACTION · the smallest vertex distance, and (with
        ``faces``, for a ball obstacle) FLOOR_FRACTION · the smallest face distance (else 0)."""
        d, _ = self.distances(X)
        out = np.zeros((len(self.walls), 2))
        out[:, 0] = FLOOR_FRACTION * d.min(axis=1)
        if faces is not None:
            for k, w in enumerate(self.walls):
                if w.kind == SPHERE and w.convex_obstacle:
                    gap = np.empty(faces.shape[0])
                    sphere_face_gaps(np.ascontiguousarray(X, dtype=np.float64), faces,
                                     np.array(w.center, dtype=np.float64), w.radius, gap)
                    out[k, 1] = FLOOR_FRACTION * max(gap.min(), 0.0)
        return out

    def project(self, X: np.ndarray, floors: np.ndarray, faces: np.ndarray | None = None) -> int:
        """Move every vertex of X (N, 3, in place) with d_k < f_k back to d_k = f_k along ∇d_k, and (with
        ``faces``) the corners of faces closer than f_k to a ball obstacle outward; returns the number of
        vertices moved."""
        moved = np.zeros(X.shape[0], dtype=bool)
        for _ in range(ITERATIONS):
            if faces is not None and not self._faces_off_balls(X, faces, floors, moved):
                break
        for _ in range(ITERATIONS):
            d, g = self.distances(X)
            low = d < floors[:, :1]
            if not low.any():
                break
            for k in range(len(self.walls)):
                idx = np.flatnonzero(low[k])
                if idx.size == 0:
                    continue
                gk = g[k, idx]
                g2 = np.einsum("ij,ij->i", gk, gk)
                ok = g2 > 1e-24
                idx, gk, g2 = idx[ok], gk[ok], g2[ok]
                # a little past the floor, so that round-off does not leave it just below
                X[idx] += ((floors[k, 0] - d[k, idx]) * (1.0 + 1e-9) / g2)[:, None] * gk
                moved[idx] = True
        return int(moved.sum())

    def _faces_off_balls(self, X, faces, floors, moved) -> bool:
        """One round of moving the corners of faces closer than the floor to a ball; True if any moved."""
        any_moved = False
        for k, w in enumerate(self.walls):
            if w.kind != SPHERE or not w.convex_obstacle:
                continue
            gap = np.empty(faces.shape[0])
            c = np.array(w.center, dtype=np.float64)
            sphere_face_gaps(X, faces, c, w.radius, gap)
            bad = gap < floors[k, 1]
            if not bad.any():
                continue
            short = np.zeros(X.shape[0])
            for corner in range(3):            # each corner takes the largest shortfall of its faces
                np.maximum.at(short, faces[bad, corner], floors[k, 1] - gap[bad])
            idx = np.flatnonzero(short > 0)
            r = X[idx] - c
            X[idx] += ((short[idx] * (1.0 + 1e-9)) / np.linalg.norm(r, axis=1))[:, None] * r
            moved[idx] = True
            any_moved = True
        return any_moved

    def refusal(self, X: np.ndarray, faces: np.ndarray, floors: np.ndarray) -> str:
        """'' if every vertex of (X, faces) is at or above its floors and no face is pierced by a convex
        obstacle; otherwise what is wrong."""
        d, _ = self.distances(X)
        for k, w in enumerate(self.walls):
            bad = np.flatnonzero(~(d[k] > 0.0))
            if bad.size:
                return f"vertex {int(bad[0])} inside walls[{k}] (d = {float(d[k, bad[0]]):.3g})"
            pierced = faces_piercing(w, X, faces)
            if pierced.size:
                return f"face {int(pierced[0])} pierced by walls[{k}]"
        return ""
