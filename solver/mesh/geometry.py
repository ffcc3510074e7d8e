"""Numba kernels for the discrete geometry of a closed triangle mesh and its exact gradients.

Formulas: docs/theory/model.md §2.1–2.2 and docs/theory/numerics.md §6.  Inputs are plain arrays:
``X`` (N, 3) float64 positions, ``F`` (F, 3) int64 faces (CCW from outside), ``E`` (E, 2) edges
``(i, j)`` and ``O`` (E, 2) their opposite vertices ``(k, l)`` from :class:`solver.mesh.topology.Topology`.

Kernels are scalar loops (numba heap-allocates small temporary arrays, which costs ~30x) and
write into caller-provided buffers so nothing is allocated per step.  The face, dihedral and
gradient kernels let LLVM fuse multiply-adds (``fastmath={"contract"}``: last-bit differences,
10–20 % faster); no kernel assumes finite inputs, so NaN still propagates to the checks.  Gradients are accumulated
with a sign chosen by the caller (forces are minus gradients).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, fastmath={"contract"})
def face_pass(X, F, A, normals, prev_normals, check_flips, dbl, vsum):
    """Vertex areas, total area, enclosed volume, volume centroid and face unit normals.

    Parameters
    ----------
    A : (N,) out          barycentric vertex areas (sum of incident face areas / 3)
    normals : (F, 3) out  unit face normals
    prev_normals : (F, 3) normals of the previous state (read only when ``check_flips``)
    dbl : (F,) out        twice the face areas |N_T| (reused by :func:`add_area_volume_gradient_cached`)
    vsum : (N, 3) out     Σ_{T∋i} N_T, the area-weighted vertex normal before normalisation (ALE)

    Returns
    -------
    (area, volume, cx, cy, cz, n_flipped, min_face_area)
        ``n_flipped`` counts faces whose normal turned by more than 90° since ``prev_normals``.
    """
    for i in range(A.shape[0]):
        A[i] = 0.0
        vsum[i, 0] = 0.0
        vsum[i, 1] = 0.0
        vsum[i, 2] = 0.0
    area = 0.0
    vol6 = 0.0
    cx = 0.0
    cy = 0.0
    cz = 0.0
    n_flipped = 0
    min_area = np.inf
    for t in range(F.shape[0]):
        i = F[t, 0]
        j = F[t, 1]
        k = F[t, 2]
        x0, y0, z0 = X[i, 0], X[i, 1], X[i, 2]
        x1, y1, z1 = X[j, 0], X[j, 1], X[j, 2]
        x2, y2, z2 = X[k, 0], X[k, 1], X[k, 2]
        ax, ay, az = x1 - x0, y1 - y0, z1 - z0
        bx, by, bz = x2 - x0, y2 - y0, z2 - z0
        nx = ay * bz - az * by
        ny = az * bx - ax * bz
        nz = ax * by - ay * bx
        nn = math.sqrt(nx * nx + ny * ny + nz * nz)
        a = 0.5 * nn
        if a < min_area:
            min_area = a
        inv = 1.0 / nn if nn > 0.0 else 0.0
        ux, uy, uz = nx * inv, ny * inv, nz * inv
        if check_flips:
            if ux * prev_normals[t, 0] + uy * prev_normals[t, 1] + uz * prev_normals[t, 2] <= 0.0:
                n_flipped += 1
        normals[t, 0] = ux
        normals[t, 1] = uy
        normals[t, 2] = uz
        dbl[t] = nn
        for v in (i, j, k):
            vsum[v, 0] += nx
            vsum[v, 1] += ny
            vsum[v, 2] += nz
        a3 = a / 3.0
        A[i] += a3
        A[j] += a3
        A[k] += a3
        area += a
        # six times the signed volume of the tetrahedron (origin, p0, p1, p2)
        v6 = x0 * (y1 * z2 - z1 * y2) + y0 * (z1 * x2 - x1 * z2) + z0 * (x1 * y2 - y1 * x2)
        vol6 += v6
        cx += v6 * (x0 + x1 + x2)
        cy += v6 * (y0 + y1 + y2)
        cz += v6 * (z0 + z1 + z2)
    vol = vol6 / 6.0
    s = 1.0 / (4.0 * vol6) if vol6 != 0.0 else 0.0
    return area, vol, cx * s, cy * s, cz * s, n_flipped, min_area


#: (−1)^n/(2n+1), n = 11 … 0: the Taylor coefficients of atan(t)/t in u = t² (see :func:`exterior_angle`)
_ATAN_SERIES = tuple((-1.0) ** n / (2 * n + 1) for n in range(11, -1, -1))
_A11, _A10, _A9, _A8, _A7, _A6, _A5, _A4, _A3, _A2, _A1, _A0 = _ATAN_SERIES


@njit(cache=True, inline="always")
def exterior_angle(s, c):
    """atan2(s, c), faster for the small angles of a smooth mesh.

    For c > 0 and |s| ≤ 0.2c, atan(t) (t = s/c) is summed as its Taylor series to t²³: the first
    dropped term is below t·0.2²⁴/25 ≈ 7e-19·t, under the rounding of a double.  math.atan2
    (≈ 12 ns, two thirds of the dihedral pass) is used otherwise.
    """
    if c > 0.0 and abs(s) <= 0.2 * c:
        t = s / c
        u = t * t
        # Estrin's scheme (a short dependency chain) for Σ_{n≤11} a_n uⁿ
        u2 = u * u
        u4 = u2 * u2
        r0 = (_A0 + _A1 * u) + (_A2 + _A3 * u) * u2
        r1 = (_A4 + _A5 * u) + (_A6 + _A7 * u) * u2
        r2 = (_A8 + _A9 * u) + (_A10 + _A11 * u) * u2
        return t * ((r0 + r1 * u4) + r2 * (u4 * u4))
    return math.atan2(s, c)


@njit(cache=True, fastmath={"contract"})
def dihedral_pass(X, E, O, theta, length, M):
    """Signed exterior dihedral angles, edge lengths and Jülicher mean curvature.

    ``theta`` (E,) out: positive on convex edges; ``length`` (E,) out;
    ``M`` (N,) out: M_i = Σ_{e∋i} l_e θ_e / 4 (≈ ∫_{A_i} H dA, H = 1/R on a sphere).
    Returns the total mean curvature M_t = Σ_i M_i.
    """
    for i in range(M.shape[0]):
        M[i] = 0.0
    total = 0.0
    for e in range(E.shape[0]):
        i = E[e, 0]
        j = E[e, 1]
        k = O[e, 0]
        l = O[e, 1]
        ex, ey, ez = X[j, 0] - X[i, 0], X[j, 1] - X[i, 1], X[j, 2] - X[i, 2]
        kx, ky, kz = X[k, 0] - X[i, 0], X[k, 1] - X[i, 1], X[k, 2] - X[i, 2]
        lx, ly, lz = X[l, 0] - X[i, 0], X[l, 1] - X[i, 1], X[l, 2] - X[i, 2]
        # N_A = e x (x_k - x_i), N_B = (x_l - x_i) x e  (both outward)
        pax = ey * kz - ez * ky
        pay = ez * kx - ex * kz
        paz = ex * ky - ey * kx
        pbx = ly * ez - lz * ey
        pby = lz * ex - lx * ez
        pbz = lx * ey - ly * ex
        le = math.sqrt(ex * ex + ey * ey + ez * ez)
        # θ = atan2((N_A × N_B)·ê, N_A·N_B), and (N_A × N_B)·e = −l²(N_A·(x_l − x_i)) (N_A ⊥ e)
        th = exterior_angle(-le * (pax * lx + pay * ly + paz * lz), pax * pbx + pay * pby + paz * pbz)
        theta[e] = th
        length[e] = le
        q = 0.25 * le * th
        M[i] += q
        M[j] += q
        total += 2.0 * q
    return total


@njit(cache=True, fastmath={"contract"})
def add_dihedral_gradient(X, E, O, theta, length, w, sign, out):
    """out += sign · Σ_e (w_i + w_j) ∂(l_e θ_e)/∂x  for per-vertex weights ``w`` (N,).

    With ``w_i = κ M_i / A_i`` this is the length/angle part of the Jülicher bending gradient
    ∂U_b/∂x = Σ_e κ(M_i/A_i + M_j/A_j) ∂(l θ) − Σ_i 2κ (M_i/A_i)² ∂A_i.
    ``theta`` and ``length`` come from :func:`dihedral_pass` on the same ``X``.
    """
    for e in range(E.shape[0]):
        i = E[e, 0]
        j = E[e, 1]
        k = O[e, 0]
        l = O[e, 1]
        c = sign * (w[i] + w[j])
        ex, ey, ez = X[j, 0] - X[i, 0], X[j, 1] - X[i, 1], X[j, 2] - X[i, 2]
        kx, ky, kz = X[k, 0] - X[i, 0], X[k, 1] - X[i, 1], X[k, 2] - X[i, 2]
        lx, ly, lz = X[l, 0] - X[i, 0], X[l, 1] - X[i, 1], X[l, 2] - X[i, 2]
        pax = ey * kz - ez * ky
        pay = ez * kx - ex * kz
        paz = ex * ky - ey * kx
        pbx = ly * ez - lz * ey
        pby = lz * ex - lx * ez
        pbz = lx * ey - ly * ex
        le = length[e]
        th = theta[e]
        inv_le = 1.0 / le
        na2 = pax * pax + pay * pay + paz * paz
        nb2 = pbx * pbx + pby * pby + pbz * pbz
        # foot parameters of k and l on the edge, as fractions of its length
        inv_le2 = inv_le * inv_le
        s1 = (kx * ex + ky * ey + kz * ez) * inv_le2
        s2 = (lx * ex + ly * ey + lz * ez) * inv_le2
        ga = le / na2      # |∂θ/∂x_k| scale: ∂θ/∂x_k = -(l_e/|N_A|²) N_A
        gb = le / nb2
        # l ∂θ + θ ∂l, per vertex
        cl = c * le
        ct = c * th * inv_le
        # vertex k
        out[k, 0] -= cl * ga * pax
        out[k, 1] -= cl * ga * pay
        out[k, 2] -= cl * ga * paz
        # vertex l
        out[l, 0] -= cl * gb * pbx
        out[l, 1] -= cl * gb * pby
        out[l, 2] -= cl * gb * pbz
        # vertex i: ∂θ/∂x_i = (1 - s1) l/|N_A|² N_A + (1 - s2) l/|N_B|² N_B, ∂l/∂x_i = -e/l
        fa = cl * ga * (1.0 - s1)
        fb = cl * gb * (1.0 - s2)
        out[i, 0] += fa * pax + fb * pbx - ct * ex
        out[i, 1] += fa * pay + fb * pby - ct * ey
        out[i, 2] += fa * paz + fb * pbz - ct * ez
        # vertex j: ∂θ/∂x_j = s1 l/|N_A|² N_A + s2 l/|N_B|² N_B, ∂l/∂x_j = +e/l
        fa = cl * ga * s1
        fb = cl * gb * s2
        out[j, 0] += fa * pax + fb * pbx + ct * ex
        out[j, 1] += fa * pay + fb * pby + ct * ey
        out[j, 2] += fa * paz + fb * pbz + ct * ez


@njit(cache=True, inline="always")
def _scatter_face_gradient(X, i, j, k, ux, uy, uz, vx, vy, vz, out):
    """out[a] += u × (x_c − x_b) + v for the corners (a, b, c) = (i, j, k) cyclically."""
    for a, b, c in ((i, j, k), (j, k, i), (k, i, j)):
        dx, dy, dz = X[c, 0] - X[b, 0], X[c, 1] - X[b, 1], X[c, 2] - X[b, 2]
        out[a, 0] += uy * dz - uz * dy + vx
        out[a, 1] += uz * dx - ux * dz + vy
        out[a, 2] += ux * dy - uy * dx + vz


@njit(cache=True, fastmath={"contract"})
def add_area_volume_gradient(X, F, w, w_scale, v_scale, out):
    """out += w_scale · Σ_T w̄_T ∂a_T/∂x + v_scale · ∂V/∂x.

    ``w`` (N,) per-vertex weights (tension Γ_i, or Γ_i − 2κH_i² when bending is on), with
    w̄_T their face mean, so Σ_T w̄_T a_T = Σ_i w_i A_i.  ``w`` is held fixed (docs/theory/model.md §3.2).
    ∂a_T/∂x_a = ½ n̂_T × (x_c − x_b) (cyclic); ∂V/∂x_i = Σ_{T∋i} N_T / 6 with N_T the
    unnormalised face normal (translation-invariant form).
    Returns Σ_T w̄_T a_T.
    """
    total = 0.0
    for t in range(F.shape[0]):
        i = F[t, 0]
        j = F[t, 1]
        k = F[t, 2]
        x0, y0, z0 = X[i, 0], X[i, 1], X[i, 2]
        x1, y1, z1 = X[j, 0], X[j, 1], X[j, 2]
        x2, y2, z2 = X[k, 0], X[k, 1], X[k, 2]
        ax, ay, az = x1 - x0, y1 - y0, z1 - z0
        bx, by, bz = x2 - x0, y2 - y0, z2 - z0
        nx = ay * bz - az * by
        ny = az * bx - ax * bz
        nz = ax * by - ay * bx
        nn = math.sqrt(nx * nx + ny * ny + nz * nz)
        wbar = (w[i] + w[j] + w[k]) / 3.0
        total += wbar * 0.5 * nn
        h = w_scale * wbar * 0.5 / nn
        ux, uy, uz = nx * h, ny * h, nz * h
        vs = v_scale / 6.0
        vx, vy, vz = nx * vs, ny * vs, nz * vs
        _scatter_face_gradient(X, i, j, k, ux, uy, uz, vx, vy, vz, out)
    return total


@njit(cache=True, fastmath={"contract"})
def add_area_volume_gradient_cached(X, F, normals, dbl, w, w_scale, v_scale, out):
    """:func:`add_area_volume_gradient` from the unit normals and |N_T| of :func:`face_pass` at the
    same ``X`` (no cross product, square root or division per face).  Returns Σ_T w̄_T a_T."""
    total = 0.0
    vs = v_scale / 6.0
    for t in range(F.shape[0]):
        i = F[t, 0]
        j = F[t, 1]
        k = F[t, 2]
        nn = dbl[t]
        wbar = (w[i] + w[j] + w[k]) / 3.0
        total += wbar * 0.5 * nn
        h = w_scale * wbar * 0.5
        ux, uy, uz = normals[t, 0] * h, normals[t, 1] * h, normals[t, 2] * h
        g = vs * nn
        vx, vy, vz = normals[t, 0] * g, normals[t, 1] * g, normals[t, 2] * g
        _scatter_face_gradient(X, i, j, k, ux, uy, uz, vx, vy, vz, out)
    return total


@njit(cache=True)
def face_angle_extrema(X, F):
    """(min, max) interior angle over all faces, in radians."""
    amin = np.inf
    amax = 0.0
    for t in range(F.shape[0]):
        for c in range(3):
            a = F[t, c]
            b = F[t, (c + 1) % 3]
            d = F[t, (c + 2) % 3]
            ux, uy, uz = X[b, 0] - X[a, 0], X[b, 1] - X[a, 1], X[b, 2] - X[a, 2]
            vx, vy, vz = X[d, 0] - X[a, 0], X[d, 1] - X[a, 1], X[d, 2] - X[a, 2]
            cx = uy * vz - uz * vy
            cy = uz * vx - ux * vz
            cz = ux * vy - uy * vx
            ang = math.atan2(math.sqrt(cx * cx + cy * cy + cz * cz), ux * vx + uy * vy + uz * vz)
            if ang < amin:
                amin = ang
            if ang > amax:
                amax = ang
    return amin, amax


# ------------------------------------------------------------------------------------------
# Convenience wrappers (allocate; for tests, diagnostics and users, not the hot loop)
# ------------------------------------------------------------------------------------------

def vertex_areas(X, F) -> np.ndarray:
    """Barycentric vertex areas A_i, shape (N,)."""
    A = np.empty(X.shape[0])
    nrm = np.empty((F.shape[0], 3))
    face_pass(X, F, A, nrm, nrm, False, np.empty(F.shape[0]), np.empty((X.shape[0], 3)))
    return A


def volume(X, F) -> float:
    """Enclosed volume (signed tetrahedra; positive for outward orientation)."""
    A = np.empty(X.shape[0])
    nrm = np.empty((F.shape[0], 3))
    return float(face_pass(X, F, A, nrm, nrm, False, np.empty(F.shape[0]), np.empty((X.shape[0], 3)))[1])


def volume_centroid(X, F) -> np.ndarray:
    """Centroid of the enclosed solid, shape (3,)."""
    A = np.empty(X.shape[0])
    nrm = np.empty((F.shape[0], 3))
    r = face_pass(X, F, A, nrm, nrm, False, np.empty(F.shape[0]), np.empty((X.shape[0], 3)))
    return np.array([r[2], r[3], r[4]])


def total_area(X, F) -> float:
    A = np.empty(X.shape[0])
    nrm = np.empty((F.shape[0], 3))
    return float(face_pass(X, F, A, nrm, nrm, False, np.empty(F.shape[0]), np.empty((X.shape[0], 3)))[0])


def julicher_curvature(X, E, O) -> np.ndarray:
    """Jülicher integrated mean curvature per vertex M_i, shape (N,)."""
    theta = np.empty(E.shape[0])
    length = np.empty(E.shape[0])
    M = np.empty(X.shape[0])
    dihedral_pass(X, E, O, theta, length, M)
    return M


def volume_gradient(X, F) -> np.ndarray:
    """∂V/∂x, shape (N, 3)."""
    out = np.zeros_like(X)
    add_area_volume_gradient(X, F, np.zeros(X.shape[0]), 0.0, 1.0, out)
    return out


def area_gradient(X, F, weights=None) -> np.ndarray:
    """∂(Σ_i w_i A_i)/∂x with w held fixed (default w = 1: the total-area gradient), (N, 3)."""
    w = np.ones(X.shape[0]) if weights is None else np.ascontiguousarray(weights, dtype=np.float64)
    out = np.zeros_like(X)
    add_area_volume_gradient(X, F, w, 1.0, 0.0, out)
    return out


@njit(cache=True)
def most_folded_edge(normals, edge_faces):
    """(smallest cos of the angle between the unit normals of two faces sharing an edge, that edge).

    normals : (F, 3) unit face normals; edge_faces : (E, 2).  A value below −0.5 (folds sharper
    than 120°) is the tangled-patch signature that :func:`solver.mesh.checks.check_geometry` rejects.
    """
    best = 2.0
    where = -1
    for e in range(edge_faces.shape[0]):
        a, b = edge_faces[e, 0], edge_faces[e, 1]
        c = normals[a, 0] * normals[b, 0] + normals[a, 1] * normals[b, 1] + normals[a, 2] * normals[b, 2]
        if c < best:
            best = c
            where = e
    return best, where


@njit(cache=True)
def bending_weights(M, A, kappa, w, wb):
    """Per-vertex bending weights and the bending energy, in one pass.

    H_i = M_i/A_i; ``wb`` (N,) out: κH_i (weights of the dihedral gradient); ``w`` (N,) in/out:
    the area-gradient weights (Γ_i, or 0), from which ∂U_b/∂A_i = −2κH_i² is subtracted.
    Returns U_b = 2κ Σ_i M_i H_i.
    """
    ub = 0.0
    for i in range(M.shape[0]):
        h = M[i] / A[i]
        ub += M[i] * h
        wb[i] = kappa * h
        w[i] -= 2.0 * kappa * h * h
    return 2.0 * kappa * ub


@njit(cache=True)
def friction_velocity(F, zeta, out):
    """out = F_i / ζ_i, (N, 3): the velocity without membrane viscosity or external flow.

    F : (N, 3) forces [force]; zeta : (N,) the per-vertex friction diagonal ζ_i = ξ_i A_i
    [force·time/length] (the scene's ``xi * A`` plus what terms add), every ζ_i > 0.
    """
    for i in range(F.shape[0]):
        c = 1.0 / zeta[i]
        out[i, 0] = F[i, 0] * c
        out[i, 1] = F[i, 1] * c
        out[i, 2] = F[i, 2] * c


@njit(cache=True, inline="always")
def cot_weight(X, i, j, k, l):
    """½(cot α + cot β) of edge ij, α and β the angles at the opposite vertices k and l."""
    w = 0.0
    for m in (k, l):
        ux, uy, uz = X[i, 0] - X[m, 0], X[i, 1] - X[m, 1], X[i, 2] - X[m, 2]
        vx, vy, vz = X[j, 0] - X[m, 0], X[j, 1] - X[m, 1], X[j, 2] - X[m, 2]
        cx = uy * vz - uz * vy
        cy = uz * vx - ux * vz
        cz = ux * vy - uy * vx
        w += 0.5 * (ux * vx + uy * vy + uz * vz) / math.sqrt(cx * cx + cy * cy + cz * cz)
    return w


@njit(cache=True)
def start_forces(gamma, A, tension_on, w, out):
    """Zero ``out`` (N, 3), set the area weights ``w`` = Γ (or 0); return Σ_i Γ_i A_i (or 0)."""
    total = 0.0
    for i in range(out.shape[0]):
        out[i, 0] = 0.0
        out[i, 1] = 0.0
        out[i, 2] = 0.0
        if tension_on:
            w[i] = gamma[i]
            total += gamma[i] * A[i]
        else:
            w[i] = 0.0
    return total
