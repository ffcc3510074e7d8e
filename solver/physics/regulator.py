"""A membrane-bound regulator c ≥ 0 that sets the tension and is carried by the membrane flow.

Model (docs/theory/regulator.md §1)::

    ∂_t c + ∇_s·(c v_t) + 2H v_n c = D Δ_s c − k (c − 1) + s(x, t),     Γ = Γ₀ + Γ_a tanh(c − 1)

c is a concentration per unit membrane area (uniform state c = 1), D [l²/τ] the diffusivity, k [1/τ]
the turnover rate, s [1/τ] an optional source.  Discretisation (docs/theory/regulator.md §3): vertex i
carries the *amount* n_i = c_i A_i (A_i the barycentric vertex area) and c_i = n_i / A_i.

* Lagrangian vertices move with the membrane, so advection and the dilution 2H v_n c are exact:
  n_i does not change when the vertices move, only A_i does.
* ALE vertices move with w ≠ v: the amount crossing the barycentric dual-cell boundary with the
  relative velocity u = v − w is moved between the two cells it separates (second-order central
  flux at the midpoint of each dual segment, no upwinding: no numerical diffusivity at leading order).
* Diffusion: the cotangent Laplacian in flux form, dn_i = dt·D Σ_j w_ij (c_j − c_i), antisymmetric
  per edge, so Σ n_i is conserved to round-off.
* Turnover and source: exact for s frozen over the step, c ← 1 + s/k + (c − 1 − s/k) e^{−k dt}
  (k = 0: c ← c + s dt); skipped when k = s = 0, so the total is then untouched.

Every exchange between vertices is an antisymmetric pair of updates, so with k = s = 0 the total
amount changes only by round-off.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _cot(X, m, i, j):
    """cot of the angle at vertex m of the triangle (m, i, j)."""
    ux, uy, uz = X[i, 0] - X[m, 0], X[i, 1] - X[m, 1], X[i, 2] - X[m, 2]
    vx, vy, vz = X[j, 0] - X[m, 0], X[j, 1] - X[m, 1], X[j, 2] - X[m, 2]
    cx = uy * vz - uz * vy
    cy = uz * vx - ux * vz
    cz = ux * vy - uy * vx
    return (ux * vx + uy * vy + uz * vz) / math.sqrt(cx * cx + cy * cy + cz * cz)


@njit(cache=True)
def exchange(X, F, c, D, u, advect, dt, dn):
    """Add to ``dn`` (N,) the amounts moved in one step of length ``dt`` by diffusion and (``advect``)
    by the relative velocity ``u`` (N, 3) through the barycentric dual-cell boundaries.

    Each face T = (a, b, k) owns three dual segments, from the midpoint of an edge to the face
    centroid.  Through the segment of edge ab: diffusion ½cot(∠k)·D (c_a − c_b), and the flux
    (c u)·ν with c and u taken at the segment midpoint (barycentric (5/12, 5/12, 1/6)) and ν the
    segment's in-plane normal, pointing from a's cell to b's, of length |segment|.
    """
    for t in range(F.shape[0]):
        i0, i1, i2 = F[t, 0], F[t, 1], F[t, 2]
        nx = (X[i1, 1] - X[i0, 1]) * (X[i2, 2] - X[i0, 2]) - (X[i1, 2] - X[i0, 2]) * (X[i2, 1] - X[i0, 1])
        ny = (X[i1, 2] - X[i0, 2]) * (X[i2, 0] - X[i0, 0]) - (X[i1, 0] - X[i0, 0]) * (X[i2, 2] - X[i0, 2])
        nz = (X[i1, 0] - X[i0, 0]) * (X[i2, 1] - X[i0, 1]) - (X[i1, 1] - X[i0, 1]) * (X[i2, 0] - X[i0, 0])
        inv = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz)
        nx *= inv
        ny *= inv
        nz *= inv
        gx = (X[i0, 0] + X[i1, 0] + X[i2, 0]) / 3.0
        gy = (X[i0, 1] + X[i1, 1] + X[i2, 1]) / 3.0
        gz = (X[i0, 2] + X[i1, 2] + X[i2, 2]) / 3.0
        for e in range(3):
            if e == 0:
                a, b, k = i0, i1, i2
            elif e == 1:
                a, b, k = i1, i2, i0
            else:
                a, b, k = i2, i0, i1
            q = 0.5 * D * _cot(X, k, a, b) * (c[a] - c[b])
            if advect:
                # segment from the edge midpoint m to the centroid g; ν = (g − m) × n̂
                dx = gx - 0.5 * (X[a, 0] + X[b, 0])
                dy = gy - 0.5 * (X[a, 1] + X[b, 1])
                dz = gz - 0.5 * (X[a, 2] + X[b, 2])
                vx = dy * nz - dz * ny
                vy = dz * nx - dx * nz
                vz = dx * ny - dy * nx
                cm = (5.0 * (c[a] + c[b]) + 2.0 * c[k]) / 12.0
                ux = (5.0 * (u[a, 0] + u[b, 0]) + 2.0 * u[k, 0]) / 12.0
                uy = (5.0 * (u[a, 1] + u[b, 1]) + 2.0 * u[k, 1]) / 12.0
                uz = (5.0 * (u[a, 2] + u[b, 2]) + 2.0 * u[k, 2]) / 12.0
                q += cm * (ux * vx + uy * vy + uz * vz)
            q *= dt
            dn[a] -= q
            dn[b] += q


@njit(cache=True)
def upwind_exchange(X, F, c, u, dt, dn):
    """First-order upwind variant of the advective part of :func:`exchange` (c from the upstream
    cell); kept only to measure its numerical diffusivity ≈ |u|h/2 against the central flux."""
    for t in range(F.shape[0]):
        i0, i1, i2 = F[t, 0], F[t, 1], F[t, 2]
        nx = (X[i1, 1] - X[i0, 1]) * (X[i2, 2] - X[i0, 2]) - (X[i1, 2] - X[i0, 2]) * (X[i2, 1] - X[i0, 1])
        ny = (X[i1, 2] - X[i0, 2]) * (X[i2, 0] - X[i0, 0]) - (X[i1, 0] - X[i0, 0]) * (X[i2, 2] - X[i0, 2])
        nz = (X[i1, 0] - X[i0, 0]) * (X[i2, 1] - X[i0, 1]) - (X[i1, 1] - X[i0, 1]) * (X[i2, 0] - X[i0, 0])
        inv = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz)
        nx *= inv
        ny *= inv
        nz *= inv
        gx = (X[i0, 0] + X[i1, 0] + X[i2, 0]) / 3.0
        gy = (X[i0, 1] + X[i1, 1] + X[i2, 1]) / 3.0
        gz = (X[i0, 2] + X[i1, 2] + X[i2, 2]) / 3.0
        for e in range(3):
            if e == 0:
                a, b, k = i0, i1, i2
            elif e == 1:
                a, b, k = i1, i2, i0
            else:
                a, b, k = i2, i0, i1
            dx = gx - 0.5 * (X[a, 0] + X[b, 0])
            dy = gy - 0.5 * (X[a, 1] + X[b, 1])
            dz = gz - 0.5 * (X[a, 2] + X[b, 2])
            vx = dy * nz - dz * ny
            vy = dz * nx - dx * nz
            vz = dx * ny - dy * nx
            ux = (5.0 * (u[a, 0] + u[b, 0]) + 2.0 * u[k, 0]) / 12.0
            uy = (5.0 * (u[a, 1] + u[b, 1]) + 2.0 * u[k, 1]) / 12.0
            uz = (5.0 * (u[a, 2] + u[b, 2]) + 2.0 * u[k, 2]) / 12.0
            vol = ux * vx + uy * vy + uz * vz
            q = dt * vol * (c[a] if vol > 0.0 else c[b])
            dn[a] -= q
            dn[b] += q


@njit(cache=True)
def diffusion_row_sums(X, F, A):
    """max_i Σ_j |w_ij| / A_i [1/l²]: the Gershgorin bound of the cotangent Laplacian A⁻¹L is twice it."""
    s = np.zeros(A.shape[0])
    for t in range(F.shape[0]):
        i0, i1, i2 = F[t, 0], F[t, 1], F[t, 2]
        for e in range(3):
            if e == 0:
                a, b, k = i0, i1, i2
            elif e == 1:
                a, b, k = i1, i2, i0
            else:
                a, b, k = i2, i0, i1
            w = 0.5 * abs(_cot(X, k, a, b))
            s[a] += w
            s[b] += w
    out = 0.0
    for i in range(A.shape[0]):
        r = s[i] / A[i]
        if r > out:
            out = r
    return out


class Regulator:
    """The regulator state: amounts ``n`` (N,) on the vertices, concentration ``c = n / A`` (N,).

    Also the tension field the force model reads (``evaluate``), Γ_i = Γ₀ + Γ_a tanh(c_i − 1).
    """

    is_uniform = False

    def __init__(self, c, A, *, gamma0: float, gain: float, diffusion: float, turnover: float):
        c = np.asarray(c, dtype=np.float64)
        if c.shape != A.shape:
            raise ValueError(f"regulator must be an array of shape ({A.shape[0]},) (one c per vertex), "
                             f"got shape {c.shape}")
        if not np.isfinite(c).all() or (c < 0).any():
            bad = int(np.flatnonzero(~(np.isfinite(c) & (c >= 0)))[0])
            raise ValueError(f"regulator[{bad}] = {float(c[bad])!r} is invalid: allowed is a finite concentration >= 0")
        self.gamma0 = float(gamma0)
        self.gain = float(gain)
        self.diffusion = float(diffusion)
        self.turnover = float(turnover)
        self.source = None
        self.c = c.copy()
        self.n = c * A
        self._dn = np.zeros_like(self.n)

    # -- tension field interface ------------------------------------------------------------------
    def tension_of(self, c: np.ndarray) -> np.ndarray:
        return self.gamma0 + self.gain * np.tanh(c - 1.0)

    def evaluate(self, X, centroid, out) -> None:
        np.tanh(self.c - 1.0, out=out)
        out *= self.gain
        out += self.gamma0

    def max_tension(self) -> float:
        return self.gamma0 + abs(self.gain)

    # -- state ------------------------------------------------------------------------------------
    def set_amounts(self, n: np.ndarray, A: np.ndarray) -> None:
        self.n = np.ascontiguousarray(n, dtype=np.float64)
        self.c = self.n / A
        self._dn = np.zeros_like(self.n)

    def stability_limit(self, X, F, A) -> float:
        """Largest stable explicit-Euler dt of the diffusion, 1/(D max_i Σ_j|w_ij|/A_i) [τ] (Gershgorin)."""
        if self.diffusion == 0:
            return math.inf
        return 1.0 / (self.diffusion * diffusion_row_sums(X, F, A))

    def advance(self, X_old, F, u, dt, A_new, t) -> None:
        """One step: exchanges on the old geometry ``X_old`` (diffusion; advection by the relative
        velocity ``u`` (N, 3) or None for Lagrangian vertices), then exact turnover and the source at
        the new vertex areas ``A_new``.  Writes new ``n`` and ``c``; the old arrays are kept by the caller."""
        n = self.n.copy()
        if self.diffusion != 0 or u is not None:
            dn = self._dn
            dn[:] = 0.0
            exchange(X_old, F, self.c, self.diffusion, u if u is not None else np.zeros((1, 3)),
                     u is not None, dt, dn)
            n += dn
        k, src = self.turnover, self.source
        if k != 0 or src is not None:
            c = n / A_new
            s = 0.0 if src is None else np.asarray(src(X_old, t), dtype=np.float64)
            if k != 0:
                target = 1.0 + s / k
                c = target + (c - target) * math.exp(-k * dt)
            else:
                c = c + s * dt
            n = c * A_new
        self.n = n
        self.c = n / A_new


def smooth_noise(X: np.ndarray, centroid: np.ndarray, amplitude: float, seed: int) -> np.ndarray:
    """A seeded smooth random field (N,) of RMS ``amplitude`` over the vertices: a sum of the real
    l = 1 and l = 2 spherical harmonics of the direction from ``centroid`` with i.i.d. normal
    coefficients (equal norms), so its statistics do not depend on the orientation."""
    r = X - centroid
    x, y, z = (r / np.linalg.norm(r, axis=1)[:, None]).T
    s5 = math.sqrt(5.0)
    # l = 1 and l = 2 real harmonics, all with the same norm over the sphere (∫ x² dΩ = 4π/3)
    basis = np.stack([x, y, z, s5 * x * y, s5 * y * z, s5 * z * x, 0.5 * s5 * (x * x - y * y),
                      0.5 * s5 / math.sqrt(3.0) * (3.0 * z * z - 1.0)], axis=1)
    rng = np.random.default_rng(seed)
    f = basis @ rng.standard_normal(basis.shape[1])
    rms = math.sqrt(float(np.mean(f * f)))
    return amplitude * f / rms if rms > 0 else f
