"""Triangle meshes: the :class:`Mesh` container and its generators.

Conventions: vertices ``(N, 3) float64``; faces ``(F, 3) int64`` counter-clockwise seen from
outside, so face normals point outward and the signed volume is positive.

A doubly periodic flat patch (the planar-flow case, docs/theory/model.md §4a) is stored with per-face
corner shifts: the unwrapped position of corner ``c`` of face ``f`` is
``vertices[faces[f, c]] + face_shifts[f, c]``, where each shift is a combination of the lattice
vectors ``(Lx, 0, 0)`` and ``(0, Ly, 0)``.  Its Euler characteristic is 0 (a torus).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from solver.errors import MeshError
from solver.mesh.checks import check_arrays, check_combinatorics, check_geometry
from solver.mesh.topology import Topology, build_topology


@dataclass(frozen=True, eq=False)
class Mesh:
    """A validated closed triangle mesh (or a doubly periodic patch).

    Build one with :meth:`Mesh.from_arrays` (validates user input) or a generator
    (:func:`icosphere`, :func:`icosphere_by_edge_length`, :func:`periodic_patch`).

    Attributes
    ----------
    vertices : (N, 3) float64
    faces : (F, 3) int64
    period : (Lx, Ly) or None
        Periods in x and y for a periodic patch; None for a closed surface.
    face_shifts : (F, 3, 3) float64 or None
        Corner offsets that unwrap each periodic face; None for a closed surface.
    """

    vertices: np.ndarray
    faces: np.ndarray
    period: tuple[float, float] | None = None
    face_shifts: np.ndarray | None = field(default=None, repr=False)

    @classmethod
    def from_arrays(cls, vertices, faces) -> "Mesh":
        """Validate user arrays as a closed, outward-oriented sphere-like surface."""
        v, f = check_arrays(vertices, faces)
        check_combinatorics(f, v.shape[0], expected_euler=2)
        check_geometry(v, f, closed=True)
        return cls(v, f)

    @property
    def is_periodic(self) -> bool:
        return self.period is not None

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    @cached_property
    def topology(self) -> Topology:
        return build_topology(self.faces, self.n_vertices)

    def corner_positions(self, vertices: np.ndarray | None = None) -> np.ndarray:
        """Unwrapped face corner positions, shape (F, 3, 3)."""
        x = self.vertices if vertices is None else vertices
        p = x[self.faces]
        return p if self.face_shifts is None else p + self.face_shifts

    def edge_lengths(self, vertices: np.ndarray | None = None) -> np.ndarray:
        """Length of every edge of :attr:`topology`, shape (E,)."""
        p = self.corner_positions(vertices)
        t = self.topology
        c0 = t.edge_face_corner[:, 0]
        seg = p[t.edge_faces[:, 0], (c0 + 1) % 3] - p[t.edge_faces[:, 0], c0]
        return np.linalg.norm(seg, axis=1)

    def with_vertices(self, vertices: np.ndarray) -> "Mesh":
        """Same connectivity, new positions (not re-validated)."""
        return Mesh(np.ascontiguousarray(vertices, dtype=np.float64), self.faces, self.period, self.face_shifts)


# --------------------------------------------------------------------------------------------
# Icosphere
# --------------------------------------------------------------------------------------------

def _icosahedron() -> tuple[np.ndarray, np.ndarray]:
    t = (1.0 + np.sqrt(5.0)) / 2.0
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0],
                  [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
                  [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], dtype=np.float64)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
                  [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
                  [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
                  [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]], dtype=np.int64)
    return v / np.linalg.norm(v, axis=1, keepdims=True), f


def _subdivide(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split every triangle into four at the edge midpoints, projected to the unit sphere."""
    n = v.shape[0]
    a, b, c = f[:, 0], f[:, 1], f[:, 2]
    pairs = np.concatenate([np.stack([a, b], 1), np.stack([b, c], 1), np.stack([c, a], 1)])
    keys = np.minimum(pairs[:, 0], pairs[:, 1]) * n + np.maximum(pairs[:, 0], pairs[:, 1])
    uniq, inverse = np.unique(keys, return_inverse=True)
    mid = 0.5 * (v[uniq // n] + v[uniq % n])
    mid /= np.linalg.norm(mid, axis=1, keepdims=True)
    m = inverse.reshape(3, -1) + n                 # midpoint index of edges ab, bc, ca per face
    ab, bc, ca = m
    new_f = np.concatenate([np.stack([a, ab, ca], 1), np.stack([ab, b, bc], 1),
                            np.stack([ca, bc, c], 1), np.stack([ab, bc, ca], 1)])
    return np.vstack([v, mid]), new_f


def icosphere(level: int, radius: float = 1.0, center=(0.0, 0.0, 0.0)) -> Mesh:
    """Subdivided icosahedron projected to a sphere.

    ``level`` 0..7 gives N = 10·4^level + 2 vertices (level 2: 162, 3: 642, 4: 2562, 5: 10242).
    """
    if not isinstance(level, (int, np.integer)) or not 0 <= level <= 7:
        raise ValueError(f"level must be an integer in [0, 7], got {level!r}")
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"radius must be a finite positive number, got {radius!r}")
    v, f = _icosahedron()
    for _ in range(int(level)):
        v, f = _subdivide(v, f)
    # Make every face counter-clockwise seen from outside.
    p = v[f]
    outward = np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p.sum(axis=1)) > 0
    f = np.where(outward[:, None], f, f[:, ::-1])
    return Mesh(np.ascontiguousarray(v * radius + np.asarray(center, dtype=np.float64)),
                np.ascontiguousarray(f, dtype=np.int64))


def icosphere_mean_edge(level: int, radius: float = 1.0) -> float:
    """Mean edge length of :func:`icosphere` at ``level`` (computed, not tabulated)."""
    return float(icosphere(level, radius).edge_lengths().mean())


def icosphere_by_edge_length(radius: float, edge_length: float) -> Mesh:
    """The icosphere whose mean edge length is closest (in log scale) to ``edge_length``."""
    if not (np.isfinite(edge_length) and edge_length > 0):
        raise ValueError(f"edge_length must be a finite positive number, got {edge_length!r}")
    # Mean edge on the unit sphere halves (almost exactly) per level beyond level 2.
    best, best_err = 0, np.inf
    for level in range(0, 8):
        err = abs(np.log(icosphere_mean_edge(level, radius) / edge_length)) if level <= 5 else \
            abs(np.log(icosphere_mean_edge(5, radius) / 2 ** (level - 5) / edge_length))
        if err < best_err:
            best, best_err = level, err
    return icosphere(best, radius)


# --------------------------------------------------------------------------------------------
# Doubly periodic flat patch
# --------------------------------------------------------------------------------------------

def periodic_patch(lx: float, ly: float, nx: int, ny: int, jitter: float = 0.0,
                   rng: np.random.Generator | None = None) -> Mesh:
    """Flat triangular lattice in the xy-plane, periodic in x (period ``lx``) and y (``ly``).

    ``nx`` vertices per row, ``ny`` rows (even, so odd rows are offset by half a spacing
    consistently across the y wrap).  Nearly equilateral when ``ly/lx ≈ ny·√3/(2·nx)``; the
    paper's A1 box 12.2 × 21.1 is equilateral to 0.1 % with ``ny = 2·nx``.  ``jitter`` moves each
    vertex in-plane by up to that fraction of the spacing (uniform, from ``rng``).
    Normals point along +z.
    """
    for name, val, lo in (("nx", nx, 3), ("ny", ny, 4)):
        if not isinstance(val, (int, np.integer)) or val < lo:
            raise ValueError(f"{name} must be an integer >= {lo}, got {val!r}")
    if ny % 2:
        raise ValueError(f"ny must be even so the staggered rows wrap consistently, got {ny}")
    for name, val in (("lx", lx), ("ly", ly)):
        if not (np.isfinite(val) and val > 0):
            raise ValueError(f"{name} must be a finite positive length, got {val!r}")
    if not (0.0 <= jitter < 0.3):
        raise ValueError(f"jitter must be in [0, 0.3) (fraction of the spacing), got {jitter!r}")
    a, h = lx / nx, ly / ny
    jj, ii = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    x = (ii + 0.5 * (jj % 2)) * a
    y = jj * h
    verts = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    if jitter > 0:
        rng = np.random.default_rng() if rng is None else rng
        verts[:, :2] += rng.uniform(-jitter, jitter, size=(verts.shape[0], 2)) * np.array([a, h])

    def vid(i, j):
        return (j % ny) * nx + (i % nx)

    faces, shifts = [], []
    for j in range(ny):
        for i in range(nx):
            if j % 2 == 0:
                tris = [((i, j), (i + 1, j), (i, j + 1)), ((i + 1, j), (i + 1, j + 1), (i, j + 1))]
            else:
                tris = [((i, j), (i + 1, j + 1), (i, j + 1)), ((i, j), (i + 1, j), (i + 1, j + 1))]
            for tri in tris:
                faces.append([vid(ci, cj) for ci, cj in tri])
                shifts.append([[lx * (ci // nx), ly * (cj // ny), 0.0] for ci, cj in tri])
    faces = np.asarray(faces, dtype=np.int64)
    shifts = np.asarray(shifts, dtype=np.float64)
    check_combinatorics(faces, verts.shape[0], expected_euler=0)
    check_geometry(verts, faces, shifts, closed=False)
    return Mesh(verts, faces, period=(float(lx), float(ly)), face_shifts=shifts)


__all__ = ["Mesh", "MeshError", "icosphere", "icosphere_by_edge_length", "icosphere_mean_edge",
           "periodic_patch"]
