"""Fixed-size observation of a closed surface: its volume centroid and a radial shape descriptor.

The shape descriptor is the distance from the volume centroid to the surface along K fixed
lab-frame unit directions d_k (default K = 162, the vertices of a level-2 icosphere),
divided by a reference radius (the env uses the scene's initial radius R).  A sphere of radius
R gives all ones.  The size is fixed whatever remeshing does to the vertex count.

Each radius is a ray cast from the centroid: the kernel walks the vertex graph to the vertex
whose direction is closest to d_k (warm-started from the previous call), intersects the ray with
that vertex's one-ring of faces (the face the previous call crossed first, then the others, up
to the first crossing) and falls back to the nearest crossing of every face when the one-ring
misses.  For a star-shaped surface (every cell shape the env produces) this is the unique
crossing; for a non-star-shaped one it is a crossing near the direction's closest vertex.
"""
from __future__ import annotations

import numbers

import numpy as np
from numba import njit


def fixed_directions(k: int) -> np.ndarray:
    """K unit vectors spread evenly over the sphere (K, 3), deterministic.

    K = 10·4^l + 2 (12, 42, 162, 642, 2562, ...) gives the vertices of a level-l icosphere;
    any other K gives a Fibonacci (golden-spiral) lattice.
    """
    if not (isinstance(k, numbers.Integral) and not isinstance(k, (bool, np.bool_)) and k >= 1):
        raise ValueError(f"number of directions = {k!r} is invalid: allowed is an integer >= 1")
    k = int(k)
    for level in range(0, 7):
        if 10 * 4 ** level + 2 == k:
            from solver import icosphere
            v = np.array(icosphere(level, 1.0).vertices, dtype=np.float64)
            return np.ascontiguousarray(v / np.linalg.norm(v, axis=1)[:, None])
    i = np.arange(k, dtype=np.float64) + 0.5
    z = 1.0 - 2.0 * i / k
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    rho = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    return np.ascontiguousarray(np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1))


@njit(cache=True)
def volume_centroid(X, F):
    """Centroid of the volume enclosed by the closed, outward-oriented mesh (X, F), (3,)."""
    n = X.shape[0]
    ox = 0.0
    oy = 0.0
    oz = 0.0
    for i in range(n):
        ox += X[i, 0]
        oy += X[i, 1]
        oz += X[i, 2]
    ox /= n
    oy /= n
    oz /= n
    vol = 0.0
    cx = 0.0
    cy = 0.0
    cz = 0.0
    for f in range(F.shape[0]):
        a = F[f, 0]
        b = F[f, 1]
        c = F[f, 2]
        ax = X[a, 0] - ox
        ay = X[a, 1] - oy
        az = X[a, 2] - oz
        bx = X[b, 0] - ox
        by = X[b, 1] - oy
        bz = X[b, 2] - oz
        qx = X[c, 0] - ox
        qy = X[c, 1] - oy
        qz = X[c, 2] - oz
        det = ax * (by * qz - bz * qy) - ay * (bx * qz - bz * qx) + az * (bx * qy - by * qx)
        vol += det
        cx += det * (ax + bx + qx)
        cy += det * (ay + by + qy)
        cz += det * (az + bz + qz)
    out = np.empty(3)
    if vol == 0.0:
        out[0] = ox
        out[1] = oy
        out[2] = oz
        return out
    out[0] = ox + cx / (4.0 * vol)
    out[1] = oy + cy / (4.0 * vol)
    out[2] = oz + cz / (4.0 * vol)
    return out


@njit(cache=True)
def _ray_face(X, F, f, cx, cy, cz, dx, dy, dz):
    """Distance t > 0 along the ray c + t d to face f, or -1 when the ray misses it.

    Möller–Trumbore with a 1e-9 tolerance on the barycentric coordinates; a face seen edge-on
    (det² ≤ 1e-24 |e1|²|e2|²) is a miss.  Every quantity is computed and the tests are combined
    at the end (no early return), so that the branch predictor has one branch per face."""
    a = F[f, 0]
    b = F[f, 1]
    c = F[f, 2]
    ax = X[a, 0]
    ay = X[a, 1]
    az = X[a, 2]
    e1x = X[b, 0] - ax
    e1y = X[b, 1] - ay
    e1z = X[b, 2] - az
    e2x = X[c, 0] - ax
    e2y = X[c, 1] - ay
    e2z = X[c, 2] - az
    px = dy * e2z - dz * e2y
    py = dz * e2x - dx * e2z
    pz = dx * e2y - dy * e2x
    det = e1x * px + e1y * py + e1z * pz
    scale = (e1x * e1x + e1y * e1y + e1z * e1z) * (e2x * e2x + e2y * e2y + e2z * e2z)
    seen = det * det > 1e-24 * scale
    inv = 1.0 / (det if seen else 1.0)
    tx = cx - ax
    ty = cy - ay
    tz = cz - az
    u = (tx * px + ty * py + tz * pz) * inv
    qx = ty * e1z - tz * e1y
    qy = tz * e1x - tx * e1z
    qz = tx * e1y - ty * e1x
    v = (dx * qx + dy * qy + dz * qz) * inv
    t = (e2x * qx + e2y * qy + e2z * qz) * inv
    eps = 1e-9
    hit = seen & (not ((u < -eps) | (u > 1.0 + eps))) & (not ((v < -eps) | (u + v > 1.0 + eps))) & (t > 0.0)
    return t if hit else -1.0


@njit(cache=True)
def radial_distances(X, F, c, D, nbr_ptr, nbr_idx, vf_ptr, vf_idx, start, hit, out, U, scale):
    """Distances from ``c`` to the surface along the unit directions D (K, 3), divided by
    ``scale``, into ``out`` (K,).

    ``nbr_*`` / ``vf_*``: CSR vertex→neighbour and vertex→face tables; ``start`` (K,) holds the
    vertex each direction's walk starts from and is updated in place (warm start: on return, the
    vertex whose direction from ``c`` is closest to d_k, found by greedy ascent); ``hit`` (K,) the
    face each direction crossed last time (−1: none), updated in place; ``U`` (≥ N, 3) is scratch
    space (the unit directions of the vertices from ``c``).

    Each radius is the first crossing found among the faces around ``start[k]``, testing the
    previous call's face first when it is one of them; on a star-shaped surface that is the unique
    crossing (faces sharing an edge or a vertex that the ray meets give the same distance up to
    round-off).  When none of them is crossed, every face is tested and the nearest crossing is
    taken.  Returns the number of directions that needed that all-faces fallback.
    """
    n = X.shape[0]
    for i in range(n):
        rx = X[i, 0] - c[0]
        ry = X[i, 1] - c[1]
        rz = X[i, 2] - c[2]
        r = np.sqrt(rx * rx + ry * ry + rz * rz)
        inv = 1.0 / r if r > 0.0 else 1.0
        U[i, 0] = rx * inv
        U[i, 1] = ry * inv
        U[i, 2] = rz * inv
    nf = F.shape[0]
    fallbacks = 0
    for k in range(D.shape[0]):
        dx = D[k, 0]
        dy = D[k, 1]
        dz = D[k, 2]
        v = start[k]
        if v < 0 or v >= n:
            v = 0
        best = U[v, 0] * dx + U[v, 1] * dy + U[v, 2] * dz
        improved = True
        while improved:                      # greedy ascent of d·r̂ over the vertex graph
            improved = False
            for j in range(nbr_ptr[v], nbr_ptr[v + 1]):
                w = nbr_idx[j]
                s = U[w, 0] * dx + U[w, 1] * dy + U[w, 2] * dz
                if s > best:
                    best = s
                    v = w
                    improved = True
        start[k] = v
        tmin = -1.0
        f0 = hit[k]
        if f0 >= 0 and f0 < nf and (F[f0, 0] == v or F[f0, 1] == v or F[f0, 2] == v):
            tmin = _ray_face(X, F, f0, c[0], c[1], c[2], dx, dy, dz)
        if not tmin > 0.0:
            tmin = -1.0
            for j in range(vf_ptr[v], vf_ptr[v + 1]):
                f = vf_idx[j]
                if f == f0:
                    continue
                t = _ray_face(X, F, f, c[0], c[1], c[2], dx, dy, dz)
                if t > 0.0:
                    tmin = t
                    hit[k] = f
                    break
        if tmin < 0.0:
            fallbacks += 1
            hit[k] = -1
            for f in range(nf):
                t = _ray_face(X, F, f, c[0], c[1], c[2], dx, dy, dz)
                if t > 0.0 and (tmin < 0.0 or t < tmin):
                    tmin = t
                    hit[k] = f
        out[k] = tmin / scale if tmin > 0.0 else 0.0
    return fallbacks


def _csr(rows: np.ndarray, cols: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """CSR (ptr (n + 1,), idx) of the pairs (rows, cols), int32 (half the cache footprint of int64:
    the tables are read after every solver step, which has just filled the cache with its own data)."""
    order = np.lexsort((cols, rows))
    rows, cols = rows[order], cols[order]
    ptr = np.zeros(n + 1, dtype=np.int64)
    np.add.at(ptr, rows + 1, 1)
    return np.cumsum(ptr).astype(np.int32), np.ascontiguousarray(cols, dtype=np.int32)


class ShapeDescriptor:
    """Radii of a closed surface along ``n_directions`` fixed directions, over ``reference_radius``.

    ``descriptor(X, F, centroid)`` returns a float64 (K,) array (a new one each call).  The
    adjacency tables are rebuilt automatically when the face array changes (remeshing).
    """

    def __init__(self, n_directions: int = 162, reference_radius: float = 1.0):
        self.directions = fixed_directions(n_directions)
        self.n_directions = self.directions.shape[0]
        r = float(reference_radius)
        if not (np.isfinite(r) and r > 0):
            raise ValueError(f"reference_radius = {reference_radius!r} is invalid: allowed is a number > 0")
        self.reference_radius = r
        self._faces = None
        self._start = np.full(self.n_directions, -1, dtype=np.int64)
        self._hit = np.full(self.n_directions, -1, dtype=np.int64)
        self.fallbacks = 0

    def reset(self):
        """Forget the warm start (call at episode start so results do not depend on history)."""
        self._start[:] = -1
        self._hit[:] = -1

    def _tables(self, F: np.ndarray, n: int):
        if self._faces is not None and (self._faces is F or (self._faces.shape == F.shape
                                                                 and np.array_equal(self._faces, F))):
            if self._n == n:
                return
        F = np.ascontiguousarray(F, dtype=np.int64)
        i, j = np.concatenate([F[:, 0], F[:, 1], F[:, 2]]), np.concatenate([F[:, 1], F[:, 2], F[:, 0]])
        rows = np.concatenate([i, j])
        cols = np.concatenate([j, i])
        key = np.unique(rows * n + cols)
        self._nbr = _csr(key // n, key % n, n)
        nf = F.shape[0]
        self._vf = _csr(F.reshape(-1), np.repeat(np.arange(nf, dtype=np.int64), 3), n)
        self._faces = F
        self._n = n
        self._U = np.empty((n, 3))                 # the kernel's scratch (unit vertex directions)
        self._start[:] = -1
        self._hit[:] = -1

    def radii(self, X: np.ndarray, F: np.ndarray, centroid: np.ndarray) -> np.ndarray:
        """Unnormalised distances from ``centroid`` to the surface along each direction (K,)."""
        return self._cast(X, F, centroid, 1.0)

    def descriptor(self, X: np.ndarray, F: np.ndarray, centroid: np.ndarray) -> np.ndarray:
        """Radii divided by the reference radius (K,)."""
        return self._cast(X, F, centroid, self.reference_radius)

    def _cast(self, X, F, centroid, scale: float) -> np.ndarray:
        X = np.ascontiguousarray(X, dtype=np.float64)
        self._tables(F, X.shape[0])
        c = np.ascontiguousarray(centroid, dtype=np.float64)
        if self._start[0] < 0:
            r = X - c
            u = r / np.linalg.norm(r, axis=1)[:, None]
            self._start[:] = np.argmax(u @ self.directions.T, axis=0)
        out = np.empty(self.n_directions)
        self.fallbacks += radial_distances(X, self._faces, c, self.directions, self._nbr[0], self._nbr[1],
                                           self._vf[0], self._vf[1], self._start, self._hit, out, self._U, scale)
        return out
