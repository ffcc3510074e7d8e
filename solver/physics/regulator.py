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
* Multirate: the exchanges, turnover and source (:meth:`Regulator.advance`) run with a step that
  gathers several mechanical steps, up to dt_safety × the diffusion limit; after every mechanical
  step only the dilution c = n/A is refreshed (:meth:`Regulator.refresh`).  The regulator changes
  on the slow time scale 1/σ, the mechanics is limited by the bending stiffness (dt ∝ h⁴).

Every exchange between vertices is an antisymmetric pair of updates, so with k = s = 0 the total
amount changes only by round-off.

Well-posedness (docs/theory/regulator.md §2): with friction only (η_s = ζ_s = 0) the flow that the
tension gradients drive carries c up its own gradient with a strength Γ_a/ξ, an anti-diffusion that
beats D at every short wavelength once Γ_a > ξD.  Such a model has no continuum limit: mesh-scale
noise grows and the result depends on the mesh.  A scene in that regime warns with
:class:`solver.IllPosedWarning` when it is constructed (``Scene`` validation,
:func:`solver.scene.regulator_ill_posedness`).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def _cot(X, m, i, j):
    """cot of the angle at vertex m of the triangle (m, i, j)."""
    ux, uy, uz = X[i, 0] - X[m, 0], X[i, 1] - X[m, 1], X[i, 2] - X[m, 2]
    vx, vy, vz = X[j, 0] - X[m, 0], X[j, 1] - X[m, 1], X[j, 2] - X[m, 2]
    cx = uy * vz - uz * vy
    cy = uz * vx - ux * vz
    cz = ux * vy - uy * vx
    return (ux * vx + uy * vy + uz * vz) / math.sqrt(cx * cx + cy * cy + cz * cz)


@njit(cache=True, inline="always")
def _segment_flux(pa, pb, pk, ua, ub, uk, ca, cb, ck, g, n):
    """(c u)·ν through the dual segment of edge ab (edge midpoint m → face centroid g), ν = (g − m) × n
    (from a's cell to b's, n the unit face normal), c and u = v − w at the segment midpoint."""
    dx = g[0] - 0.5 * (pa[0] + pb[0])
    dy = g[1] - 0.5 * (pa[1] + pb[1])
    dz = g[2] - 0.5 * (pa[2] + pb[2])
    vx = dy * n[2] - dz * n[1]
    vy = dz * n[0] - dx * n[2]
    vz = dx * n[1] - dy * n[0]
    ux = 5.0 * (ua[0] + ub[0]) + 2.0 * uk[0]
    uy = 5.0 * (ua[1] + ub[1]) + 2.0 * uk[1]
    uz = 5.0 * (ua[2] + ub[2]) + 2.0 * uk[2]
    return (5.0 * (ca + cb) + 2.0 * ck) * (ux * vx + uy * vy + uz * vz) * (1.0 / 144.0)


@njit(cache=True, fastmath={"contract"})
def exchange(X, F, c, D, v, w, advect, dt, dn):
    """Add to ``dn`` (N,) the amounts moved in one step of length ``dt`` by diffusion and (``advect``)
    by the relative velocity u = v − w ((N, 3) each) through the barycentric dual-cell boundaries.

    Each face T = (i, j, k) owns three dual segments, from the midpoint of an edge to the face
    centroid.  Through the segment of edge ij: diffusion ½cot(∠k)·D (c_i − c_j) (cot ∠k =
    (x_i − x_k)·(x_j − x_k) / |N_T|), and the flux (c u)·ν with c and u at the segment midpoint
    (barycentric (5/12, 5/12, 1/6)) and ν the segment's in-plane normal of its length.
    """
    for t in range(F.shape[0]):
        i, j, k = F[t, 0], F[t, 1], F[t, 2]
        pi = (X[i, 0], X[i, 1], X[i, 2])
        pj = (X[j, 0], X[j, 1], X[j, 2])
        pk = (X[k, 0], X[k, 1], X[k, 2])
        ci, cj, ck = c[i], c[j], c[k]
        ax, ay, az = pj[0] - pi[0], pj[1] - pi[1], pj[2] - pi[2]          # i → j
        bx, by, bz = pk[0] - pj[0], pk[1] - pj[1], pk[2] - pj[2]          # j → k
        qx, qy, qz = pi[0] - pk[0], pi[1] - pk[1], pi[2] - pk[2]          # k → i
        nx = ay * qz - az * qy                                            # −N_T
        ny = az * qx - ax * qz
        nz = ax * qy - ay * qx
        inv = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz)                # 1/|N_T|
        h = 0.5 * D * inv
        # ½cot at k (edge ij) = −½ (j→k)·(k→i)/|N_T|, and cyclically
        fij = -h * (bx * qx + by * qy + bz * qz) * (ci - cj)
        fjk = -h * (qx * ax + qy * ay + qz * az) * (cj - ck)
        fki = -h * (ax * bx + ay * by + az * bz) * (ck - ci)
        if advect:
            n = (-nx * inv, -ny * inv, -nz * inv)
            g = ((pi[0] + pj[0] + pk[0]) / 3.0, (pi[1] + pj[1] + pk[1]) / 3.0, (pi[2] + pj[2] + pk[2]) / 3.0)
            ui = (v[i, 0] - w[i, 0], v[i, 1] - w[i, 1], v[i, 2] - w[i, 2])
            uj = (v[j, 0] - w[j, 0], v[j, 1] - w[j, 1], v[j, 2] - w[j, 2])
            uk = (v[k, 0] - w[k, 0], v[k, 1] - w[k, 1], v[k, 2] - w[k, 2])
            fij += _segment_flux(pi, pj, pk, ui, uj, uk, ci, cj, ck, g, n)
            fjk += _segment_flux(pj, pk, pi, uj, uk, ui, cj, ck, ci, g, n)
            fki += _segment_flux(pk, pi, pj, uk, ui, uj, ck, ci, cj, g, n)
        dn[i] -= dt * (fij - fki)
        dn[j] -= dt * (fjk - fij)
        dn[k] -= dt * (fki - fjk)


@njit(cache=True)
def refresh(n, A, gamma0, gain, c, gamma):
    """c = n / A and Γ after the vertices moved (the dilution); returns the first vertex whose c is
    negative or not finite (−1 if none)."""
    bad = -1
    for i in range(n.shape[0]):
        ci = n[i] / A[i]
        c[i] = ci
        gamma[i] = gamma0 + gain * math.tanh(ci - 1.0)
        if bad < 0 and not (0.0 <= ci < math.inf):
            bad = i
    return bad


@njit(cache=True)
def finish_step(n, dn, A, gamma0, gain, c, gamma):
    """n += dn, c = n / A and Γ = Γ₀ + Γ_a tanh(c − 1) in one pass; returns the first vertex whose c is
    negative or not finite (−1 if none)."""
    bad = -1
    for i in range(n.shape[0]):
        n[i] += dn[i]
        ci = n[i] / A[i]
        c[i] = ci
        gamma[i] = gamma0 + gain * math.tanh(ci - 1.0)
        if bad < 0 and not (0.0 <= ci < math.inf):      # also catches NaN
            bad = i
    return bad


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

    Also the tension field the force model reads (``evaluate``), Γ_i = Γ₀ + Γ_a tanh(c_i − 1), kept in
    ``gamma`` and refreshed with c, plus an optional added pattern δΓ_i (``added``: any field with
    ``evaluate(X, centroid, out)`` writing δΓ, e.g. a controller's nudge; set by
    :meth:`solver.Simulation.set_added_tension`), evaluated at the geometry the force model asks for.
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
        self.added = None
        self._added_buf = np.empty(0)
        self.set_amounts(c * A, A)

    # -- tension field interface ------------------------------------------------------------------
    def tension_of(self, c: np.ndarray) -> np.ndarray:
        return self.gamma0 + self.gain * np.tanh(c - 1.0)

    def evaluate(self, X, centroid, out) -> None:
        out[:] = self.gamma
        if self.added is not None:
            self.add_pattern(X, centroid, out)

    def add_pattern(self, X, centroid, out) -> None:
        """``out += δΓ`` of the added pattern at positions ``X`` (nothing without one)."""
        if self.added is None:
            return
        if self._added_buf.shape[0] != out.shape[0]:
            self._added_buf = np.empty(out.shape[0])
        self.added.evaluate(X, centroid, self._added_buf)
        out += self._added_buf

    def max_tension(self) -> float:
        extra = 0.0 if self.added is None else abs(float(getattr(self.added, "max_delta", 0.0)))
        return self.gamma0 + abs(self.gain) + extra

    # -- state ------------------------------------------------------------------------------------
    def set_amounts(self, n: np.ndarray, A: np.ndarray) -> None:
        """Install amounts ``n`` (N,) on a mesh with vertex areas ``A`` (after a remesh or a restore)."""
        self.n = np.array(n, dtype=np.float64)
        self.c = np.empty_like(self.n)
        self.gamma = np.empty_like(self.n)
        self._dn = np.zeros_like(self.n)
        finish_step(self.n, self._dn, A, self.gamma0, self.gain, self.c, self.gamma)

    def state(self):
        """Copies of (n, c, Γ), for :meth:`restore` after a failed step."""
        return self.n.copy(), self.c.copy(), self.gamma.copy()

    def restore(self, state) -> None:
        self.n, self.c, self.gamma = state

    def stability_limit(self, X, F, A) -> float:
        """Largest stable explicit-Euler dt of the diffusion, 1/(D max_i Σ_j|w_ij|/A_i) [τ] (Gershgorin)."""
        if self.diffusion == 0:
            return math.inf
        return 1.0 / (self.diffusion * diffusion_row_sums(X, F, A))

    def refresh(self, A_new) -> int:
        """Only the dilution: c = n / A_new, Γ(c); returns the first bad vertex (−1 if none)."""
        return int(refresh(self.n, A_new, self.gamma0, self.gain, self.c, self.gamma))

    def advance(self, X_old, F, v, w, dt, A_new, t) -> int:
        """One step: exchanges on the old geometry ``X_old`` (diffusion; with ``v``, ``w`` (N, 3) the
        advection by the relative velocity v − w, None for Lagrangian vertices), then exact turnover and
        the source at the new vertex areas ``A_new``.  Updates n, c and Γ in place; returns the first
        vertex whose c is negative or not finite (−1 if none)."""
        dn = self._dn
        dn[:] = 0.0
        if self.diffusion != 0 or v is not None:
            advect = v is not None
            exchange(X_old, F, self.c, self.diffusion, v if advect else _NO_VELOCITY,
                     w if advect else _NO_VELOCITY, advect, dt, dn)
        k, src = self.turnover, self.source
        if k != 0 or src is not None:
            c = (self.n + dn) / A_new
            s = 0.0 if src is None else np.asarray(src(X_old, t), dtype=np.float64)
            if k != 0:
                target = 1.0 + s / k
                c = target + (c - target) * math.exp(-k * dt)
            else:
                c = c + s * dt
            dn[:] = c * A_new - self.n
        return int(finish_step(self.n, dn, A_new, self.gamma0, self.gain, self.c, self.gamma))


_NO_VELOCITY = np.zeros((1, 3))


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
