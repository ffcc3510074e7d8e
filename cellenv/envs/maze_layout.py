"""A seeded perfect maze on a rectangular lattice and its walls (pure numpy).

Geometry (lengths in l, the maze lies in the plane z = 0):

* the maze has ``rows`` × ``cols`` square cells of side ``pitch``; cell (i, j) (row i along y,
  column j along x) has its centre at ``((j + ½)·pitch, (i + ½)·pitch)``, the maze spans
  [0, cols·pitch] × [0, rows·pitch];
* walls are the segments on the cell boundaries that are not passages (the outer boundary is
  closed), thickened by ``half_thickness`` w: a wall is the set of points within w of its segment
  (a capsule: straight sides, rounded ends), so the free width of a corridor is pitch − 2w;
* the maze is *perfect*: its passages form a spanning tree of the cell lattice (every cell
  reachable from every other by exactly one path), drawn by a randomized depth-first search
  from a ``numpy.random.Generator``.

:func:`segment_distance` is the exact 2D distance from points to the union of the segments;
the signed distance to the walls is that minus w (> 0 in the corridors, < 0 inside a wall).
:meth:`MazeLayout.ray_distances` casts horizontal rays exactly against the capsules (the range
finder of ``cellenv/Maze-v0``), and :meth:`MazeLayout.grid_values` samples the signed distance,
extruded along z, on a regular grid for a ``solver.Grid`` wall.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np


def _positive_int(name: str, value, low: int = 1) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name} = {value!r} is invalid: allowed is an integer >= {low}")
    return int(value)


def _positive_length(name: str, value) -> float:
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
    if not (ok and np.isfinite(value) and value > 0):
        raise ValueError(f"{name} = {value!r} is invalid: allowed is a finite number > 0 [l]")
    return float(value)


def random_spanning_tree(rows: int, cols: int, rng: np.random.Generator) -> list[tuple[int, int]]:
    """Passages of a perfect maze: the edges (a, b), a < b, of a spanning tree of the rows × cols
    lattice (cell index = i·cols + j), by a randomized depth-first search (recursive backtracker)
    started at a random cell; ``rng`` draws every choice."""
    rows, cols = _positive_int("rows", rows), _positive_int("cols", cols)
    n = rows * cols
    seen = np.zeros(n, dtype=bool)
    start = int(rng.integers(n))
    seen[start] = True
    stack, edges = [start], []
    while stack:
        c = stack[-1]
        i, j = divmod(c, cols)
        options = [(i + di) * cols + (j + dj) for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1))
                   if 0 <= i + di < rows and 0 <= j + dj < cols and not seen[(i + di) * cols + (j + dj)]]
        if not options:
            stack.pop()
            continue
        nxt = options[int(rng.integers(len(options)))]
        seen[nxt] = True
        edges.append((min(c, nxt), max(c, nxt)))
        stack.append(nxt)
    return sorted(edges)


def segment_distance(points: np.ndarray, segments: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """Exact Euclidean distance from each of ``points`` (M, 2) to the union of ``segments``
    (S, 2, 2) (each a pair of end points), (M,) float64."""
    P = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    S = np.asarray(segments, dtype=np.float64).reshape(-1, 2, 2)
    a, ab = S[:, 0], S[:, 1] - S[:, 0]                       # (S, 2)
    ll = np.maximum((ab * ab).sum(axis=1), 1e-300)
    out = np.empty(P.shape[0])
    for k in range(0, P.shape[0], chunk):
        ap = P[k:k + chunk, None, :] - a[None]                # (m, S, 2)
        t = np.clip((ap * ab[None]).sum(axis=2) / ll[None], 0.0, 1.0)
        r = ap - t[..., None] * ab[None]
        out[k:k + chunk] = np.sqrt((r * r).sum(axis=2).min(axis=1))
    return out


@dataclass(frozen=True, eq=False)
class MazeLayout:
    """A perfect maze: ``rows`` × ``cols`` cells of side ``pitch`` [l], walls of half thickness
    ``half_thickness`` [l] (< pitch/2), open ``passages`` (a spanning tree, edges (a, b), a < b, of
    cell indices i·cols + j).  Build one with :func:`generate_maze`."""

    rows: int
    cols: int
    pitch: float
    half_thickness: float
    passages: tuple

    def __post_init__(self):
        rows = _positive_int("MazeLayout.rows", self.rows)
        cols = _positive_int("MazeLayout.cols", self.cols)
        pitch = _positive_length("MazeLayout.pitch", self.pitch)
        w = _positive_length("MazeLayout.half_thickness", self.half_thickness)
        if w >= pitch / 2:
            raise ValueError(f"MazeLayout.half_thickness = {self.half_thickness!r} is invalid: allowed is "
                             f"0 < half_thickness < pitch/2 = {pitch / 2:g} [l] (the corridors must stay open)")
        n = rows * cols
        edges = []
        for e in self.passages:
            a, b = (int(e[0]), int(e[1]))
            a, b = min(a, b), max(a, b)
            ia, ja = divmod(a, cols)
            ib, jb = divmod(b, cols)
            if not (0 <= a < n and 0 <= b < n and abs(ia - ib) + abs(ja - jb) == 1):
                raise ValueError(f"MazeLayout.passages contains {tuple(e)!r}: allowed are pairs of neighbouring "
                                 f"cell indices in 0..{n - 1}")
            edges.append((a, b))
        object.__setattr__(self, "rows", rows)
        object.__setattr__(self, "cols", cols)
        object.__setattr__(self, "pitch", pitch)
        object.__setattr__(self, "half_thickness", w)
        object.__setattr__(self, "passages", tuple(sorted(set(edges))))
        object.__setattr__(self, "segments", self._segments())

    # -- topology ---------------------------------------------------------------------------
    @property
    def n_cells(self) -> int:
        return self.rows * self.cols

    def neighbours(self) -> list[list[int]]:
        """Adjacency lists of the passage graph."""
        adj = [[] for _ in range(self.n_cells)]
        for a, b in self.passages:
            adj[a].append(b)
            adj[b].append(a)
        return adj

    def path_lengths(self, source: int) -> np.ndarray:
        """Number of passages on the path from cell ``source`` to every cell (−1: unreachable)."""
        adj = self.neighbours()
        dist = np.full(self.n_cells, -1, dtype=np.int64)
        dist[source] = 0
        queue = deque([source])
        while queue:
            c = queue.popleft()
            for nb in adj[c]:
                if dist[nb] < 0:
                    dist[nb] = dist[c] + 1
                    queue.append(nb)
        return dist

    def is_perfect(self) -> bool:
        """Every cell reachable from cell 0 and exactly n_cells − 1 passages (a spanning tree)."""
        return len(self.passages) == self.n_cells - 1 and bool((self.path_lengths(0) >= 0).all())

    def cell_center(self, cell: int) -> np.ndarray:
        """Centre (x, y) [l] of cell index ``cell`` (= i·cols + j)."""
        i, j = divmod(int(cell), self.cols)
        return np.array([(j + 0.5) * self.pitch, (i + 0.5) * self.pitch])

    def cell_of(self, xy) -> int:
        """Index of the maze cell holding the point ``xy`` (clamped to the maze)."""
        j = min(max(math.floor(float(xy[0]) / self.pitch), 0), self.cols - 1)
        i = min(max(math.floor(float(xy[1]) / self.pitch), 0), self.rows - 1)
        return i * self.cols + j

    @property
    def extent(self) -> tuple[float, float]:
        """(width along x, height along y) of the maze [l] (wall centre lines)."""
        return self.cols * self.pitch, self.rows * self.pitch

    # -- geometry ---------------------------------------------------------------------------
    def _segments(self) -> np.ndarray:
        """Wall centre-line segments (S, 2, 2): the closed outer boundary, and every interior
        cell side that is not a passage; collinear neighbours are merged into one segment."""
        P, rows, cols = self.pitch, self.rows, self.cols
        open_ = set(self.passages)
        segs = []
        # horizontal lines y = i·P, pieces between columns j and j+1: a wall unless a passage crosses it
        for i in range(rows + 1):
            run = None
            for j in range(cols + 1):
                wall = j < cols and (i in (0, rows) or ((i - 1) * cols + j, i * cols + j) not in open_)
                if wall and run is None:
                    run = j
                if not wall and run is not None:
                    segs.append(((run * P, i * P), (j * P, i * P)))
                    run = None
        for j in range(cols + 1):
            run = None
            for i in range(rows + 1):
                wall = i < rows and (j in (0, cols) or (i * cols + j - 1, i * cols + j) not in open_)
                if wall and run is None:
                    run = i
                if not wall and run is not None:
                    segs.append(((j * P, run * P), (j * P, i * P)))
                    run = None
        return np.array(segs, dtype=np.float64).reshape(-1, 2, 2)

    def signed_distance(self, xy: np.ndarray) -> np.ndarray:
        """Exact signed distance [l] from points ``xy`` (M, 2) to the walls: > 0 in the corridors."""
        return segment_distance(xy, self.segments) - self.half_thickness

    def ray_distances(self, origin, directions: np.ndarray) -> np.ndarray:
        """Exact distance [l] along each horizontal unit direction (K, 2) from ``origin`` (2,) to the
        first wall surface (∞ if none; 0 if ``origin`` is inside a wall), (K,).  Each wall is a
        capsule: its two straight sides (slabs) and its two round ends are intersected analytically."""
        o = np.asarray(origin, dtype=np.float64)[:2]
        D = np.asarray(directions, dtype=np.float64).reshape(-1, 2)
        w = self.half_thickness
        a, b = self.segments[:, 0], self.segments[:, 1]
        best = np.full(D.shape[0], np.inf)
        # round ends: |o + t d − c|² = w²  →  t² + 2 t (d·q) + |q|² − w² = 0, q = o − c
        for c in (a, b):
            q = o[None] - c                                           # (S, 2)
            bq = D @ q.T                                              # (K, S)
            cq = (q * q).sum(axis=1) - w * w                          # (S,)
            disc = bq * bq - cq[None]
            root = np.sqrt(np.where(disc >= 0, disc, np.nan))
            t = np.where(cq[None] <= 0, 0.0, -bq - root)              # inside a disc: distance 0
            t = np.where((disc >= 0) & (t >= 0), t, np.inf)
            best = np.minimum(best, np.nanmin(t, axis=1, initial=np.inf))
        # straight part: the rectangle {s ∈ [0, L] along the segment, |n| ≤ w across it}
        u = b - a
        L = np.linalg.norm(u, axis=1)
        u = u / L[:, None]
        nrm = np.stack([-u[:, 1], u[:, 0]], axis=1)
        q = o[None] - a
        s0, n0 = (q * u).sum(axis=1), (q * nrm).sum(axis=1)           # origin in segment coordinates (S,)
        ds, dn = D @ u.T, D @ nrm.T                                   # (K, S)
        with np.errstate(divide="ignore", invalid="ignore"):
            t_lo = np.full_like(ds, -np.inf)
            t_hi = np.full_like(ds, np.inf)
            for coord, rate, lo, hi in ((s0, ds, 0.0, L), (n0, dn, -w, w)):
                t1 = (lo - coord[None]) / rate
                t2 = (hi - coord[None]) / rate
                tmin, tmax = np.minimum(t1, t2), np.maximum(t1, t2)
                still = rate == 0
                inside = (coord[None] >= lo) & (coord[None] <= hi)
                tmin = np.where(still, np.where(inside, -np.inf, np.inf), tmin)
                tmax = np.where(still, np.where(inside, np.inf, -np.inf), tmax)
                t_lo, t_hi = np.maximum(t_lo, tmin), np.minimum(t_hi, tmax)
        hit = (t_lo <= t_hi) & (t_hi >= 0)
        t = np.where(hit, np.maximum(t_lo, 0.0), np.inf)
        return np.minimum(best, t.min(axis=1, initial=np.inf))

    def grid_samples(self, spacing: float, z_range: tuple[float, float], margin: float | None = None):
        """(values (nx, ny, 4), origin (3,), spacing (3,)) of the signed distance extruded along z,
        sampled every ``spacing`` [l] in x and y over the maze plus ``margin`` (default w + 3·spacing,
        so that every wall and its interpolation stencil lie inside the grid), and at 4 levels
        spanning ``z_range`` (the field does not depend on z; the tricubic interpolant is exact there)."""
        h = _positive_length("spacing", spacing)
        m = self.half_thickness + 3 * h if margin is None else float(margin)
        width, height = self.extent
        nx = int(np.ceil((width + 2 * m) / h)) + 1
        ny = int(np.ceil((height + 2 * m) / h)) + 1
        x = -m + h * np.arange(nx)
        y = -m + h * np.arange(ny)
        xx, yy = np.meshgrid(x, y, indexing="ij")
        d2 = self.signed_distance(np.stack([xx.ravel(), yy.ravel()], axis=1)).reshape(nx, ny)
        z0, z1 = float(z_range[0]), float(z_range[1])
        if not (np.isfinite(z0) and np.isfinite(z1) and z1 > z0):
            raise ValueError(f"z_range = {z_range!r} is invalid: allowed is (low, high) with low < high [l]")
        dz = (z1 - z0) / 3
        values = np.repeat(d2[:, :, None], 4, axis=2)
        return values, (-m, -m, z0), (h, h, dz)


def generate_maze(rows: int, cols: int, pitch: float, half_thickness: float,
                  rng: np.random.Generator) -> MazeLayout:
    """A perfect ``rows`` × ``cols`` maze (:func:`random_spanning_tree` drawn from ``rng``)."""
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng = {rng!r} is invalid: allowed is a numpy.random.Generator")
    return MazeLayout(rows, cols, pitch, half_thickness, tuple(random_spanning_tree(rows, cols, rng)))
