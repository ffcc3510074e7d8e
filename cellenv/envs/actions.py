"""Action codecs: an action vector in ``Box(-1, 1)`` -> a bounded surface-tension field.

Every codec turns an action ``a`` into a dimensionless pattern ``f(r̂)`` on the unit sphere of
directions ``r̂`` seen from the cell's current volume centroid (lab-fixed axes, origin at the
centroid: the pattern travels with the cell) and into the tension

    Γ_i = Γ₀ + ΔΓ · f(r̂_i) / max(1, max_j |f(r̂_j)|)

so that **Γ₀ − ΔΓ ≤ Γ_i ≤ Γ₀ + ΔΓ on every vertex of every shape**.  With the defaults
(Γ₀ = 1, ΔΓ = ``max_delta`` = 0.5 Γ₀) the tension stays in [0.5, 1.5] and is positive everywhere.

The field is *frame-attached*: it is re-evaluated from the current geometry at every solver
step, so it does not care how many vertices the mesh has (remeshing can change that).

Codecs
------
``polarity`` (3 numbers, the default)
    ``a`` is the polarity vector p: f = −p·r̂ (norm of p clipped to 1), i.e.
    Γ = Γ₀ − ΔΓ |p| p̂·r̂.  The front (low tension) faces p̂ and the cell migrates along +p̂ at
    2ΔΓ|p|R/(ξR² + 6ζ_s) (0.2 l/τ at |p| = 1 with the defaults).
``harmonics`` (L(L+2) numbers, degree L = 2 by default)
    Real spherical-harmonic coefficients a_lm, l = 1..L, m = −l..l (ordered l-major, m
    ascending): f = Σ a_lm Y_lm(r̂) with Schmidt semi-normalised real harmonics (|Y_lm| ≤ 1,
    Y_1,−1 = y, Y_1,0 = z, Y_1,1 = x).  l = 0 (a uniform offset) is excluded: Γ₀ belongs to the
    scene.  Note the sign: a positive a_11 raises the tension on the +x side, so the cell moves
    toward −x.
``patches`` (K numbers, K = 6 by default: ±x, ±y, ±z)
    Smooth bumps on K fixed unit directions d_k: f = Σ a_k exp(κ(d_k·r̂ − 1)) / n, with n the
    maximum over the sphere of Σ_k exp(κ(d_k·r̂ − 1)) (so f ∈ [−1, 1] whenever all |a_k| ≤ 1).
    ``width`` κ (default 4, a patch about 40° across at half height).

Out-of-range actions are clipped to [−1, 1] (as RL libraries expect); an action with the wrong
shape or a non-finite entry raises :class:`InvalidActionError` (a ``ValueError``).
"""
from __future__ import annotations

import math
import numbers

import numpy as np
from gymnasium import spaces
from numba import njit

from solver import PolarizedTension, UniformTension

CODECS = ("polarity", "harmonics", "patches")


class InvalidActionError(ValueError):
    """An action has the wrong shape, is not made of real numbers (strings, complex) or contains NaN/inf."""


def _short_repr(value, limit: int = 120) -> str:
    """``repr(value)``, cut to ``limit`` characters (a 400-digit int stays readable)."""
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 5] + " ...)"


def _real_option(name: str, value, allowed: str, ok) -> float:
    """A codec option that must be a real number (not a bool or string) with ``ok(value)``."""
    real = isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))
    if not (real and ok(float(value))):
        shown = repr(value.item()) if isinstance(value, np.generic) else repr(value)
        raise ValueError(f"{name} = {shown} is invalid: allowed is {allowed}")
    return float(value)


# ----------------------------------------------------------------------------------------------
# tension field produced by a codec
# ----------------------------------------------------------------------------------------------

@njit(cache=True)
def _harmonic_pattern(X, c, degree, coef, norms, dfact, out):
    """out_i = Σ_lm coef[l² − 1 + l + m] · Y_lm(r̂_i) (Schmidt real harmonics, l = 1..degree)."""
    for i in range(X.shape[0]):
        rx = X[i, 0] - c[0]
        ry = X[i, 1] - c[1]
        rz = X[i, 2] - c[2]
        r = np.sqrt(rx * rx + ry * ry + rz * rz)
        x = rx / r
        y = ry / r
        z = rz / r
        f = 0.0
        cm = 1.0                       # Re, Im of (x + iy)^m
        sm = 0.0
        for m in range(degree + 1):
            q_prev = 0.0
            q = dfact[m]               # Q_m^m = (2m − 1)!!
            for l in range(m, degree + 1):
                if l > m:
                    q_new = ((2 * l - 1) * z * q - (l + m - 1) * q_prev) / (l - m)
                    q_prev = q
                    q = q_new
                if l == 0:
                    continue
                base = l * l - 1 + l
                if m == 0:
                    f += coef[base] * q
                else:
                    f += norms[l, m] * q * (coef[base + m] * cm + coef[base - m] * sm)
            cm, sm = cm * x - sm * y, cm * y + sm * x
        out[i] = f


@njit(cache=True)
def _patch_pattern(X, c, D, width, coef, out):
    """out_i = Σ_k coef_k exp(width (d_k·r̂_i − 1))."""
    for i in range(X.shape[0]):
        rx = X[i, 0] - c[0]
        ry = X[i, 1] - c[1]
        rz = X[i, 2] - c[2]
        inv = 1.0 / np.sqrt(rx * rx + ry * ry + rz * rz)
        f = 0.0
        for k in range(D.shape[0]):
            if coef[k] != 0.0:
                f += coef[k] * np.exp(width * ((D[k, 0] * rx + D[k, 1] * ry + D[k, 2] * rz) * inv - 1.0))
        out[i] = f


@njit(cache=True)
def _bounded_tension(gamma0, delta, out):
    """out (a pattern f) -> Γ₀ + ΔΓ f / max(1, max|f|), in place."""
    peak = 0.0
    for i in range(out.shape[0]):
        a = abs(out[i])
        if a > peak:
            peak = a
    scale = delta / peak if peak > 1.0 else delta
    for i in range(out.shape[0]):
        out[i] = gamma0 + scale * out[i]


class PatternTension:
    """Γ_i = Γ₀ + ΔΓ f(r̂_i)/max(1, max_j |f(r̂_j)|), r̂_i from the current volume centroid.

    Base of the harmonics and patches fields; a subclass fills the unbounded pattern f in
    :meth:`_pattern`.  Implements the solver's tension-field protocol (``evaluate(X, centroid,
    out)``, ``is_uniform``).
    """

    def __init__(self, gamma0: float, max_delta: float, coefficients: np.ndarray):
        self.gamma0 = float(gamma0)
        self.max_delta = float(max_delta)
        self.coefficients = np.ascontiguousarray(coefficients, dtype=np.float64)
        self.is_uniform = not bool(np.any(self.coefficients)) or self.max_delta == 0.0

    def _pattern(self, X, centroid, out):
        raise NotImplementedError

    def pattern(self, X: np.ndarray, centroid: np.ndarray) -> np.ndarray:
        """The bounded dimensionless pattern f/max(1, max|f|) at the vertices (N,)."""
        out = np.empty(X.shape[0])
        self._pattern(np.ascontiguousarray(X), np.ascontiguousarray(centroid, dtype=np.float64), out)
        _bounded_tension(0.0, 1.0, out)
        return out

    def evaluate(self, X: np.ndarray, centroid: np.ndarray, out: np.ndarray) -> None:
        if self.is_uniform:
            out[:] = self.gamma0
            return
        self._pattern(X, np.ascontiguousarray(centroid, dtype=np.float64), out)
        _bounded_tension(self.gamma0, self.max_delta, out)

    def max_tension(self) -> float:
        return self.gamma0 + self.max_delta


class HarmonicTension(PatternTension):
    """f = Σ a_lm Y_lm(r̂) over l = 1..degree (Schmidt semi-normalised real harmonics)."""

    def __init__(self, gamma0, max_delta, coefficients, degree):
        super().__init__(gamma0, max_delta, coefficients)
        self.degree = int(degree)
        self._norms, self._dfact = _schmidt_tables(self.degree)

    def _pattern(self, X, centroid, out):
        _harmonic_pattern(X, centroid, self.degree, self.coefficients, self._norms, self._dfact, out)


class PatchTension(PatternTension):
    """f = Σ a_k exp(κ(d_k·r̂ − 1)) / n over fixed unit directions d_k."""

    def __init__(self, gamma0, max_delta, coefficients, directions, width, norm):
        super().__init__(gamma0, max_delta, np.asarray(coefficients, dtype=np.float64) / norm)
        self.directions = directions
        self.width = float(width)

    def _pattern(self, X, centroid, out):
        _patch_pattern(X, centroid, self.directions, self.width, self.coefficients, out)


def _schmidt_tables(degree: int):
    norms = np.zeros((degree + 1, degree + 1))
    for l in range(degree + 1):
        for m in range(1, l + 1):
            norms[l, m] = math.sqrt(2.0 * math.factorial(l - m) / math.factorial(l + m))
    dfact = np.array([float(np.prod(np.arange(1, 2 * m, 2))) if m else 1.0 for m in range(degree + 1)])
    return norms, dfact


# ----------------------------------------------------------------------------------------------
# codecs
# ----------------------------------------------------------------------------------------------

class ActionCodec:
    """Base class: validates and clips an action, then builds the tension field.

    Attributes: ``name``, ``dim`` (action length), ``gamma0``, ``max_delta`` (ΔΓ),
    ``action_space`` (``Box(-1, 1, (dim,), float32)``), ``bounds`` ((Γ₀ − ΔΓ, Γ₀ + ΔΓ)).
    """

    name = "codec"

    def __init__(self, dim: int, gamma0: float = 1.0, max_delta: float = 0.5):
        gamma0 = _real_option("gamma0", gamma0, "a finite number > 0", lambda x: math.isfinite(x) and x > 0)
        max_delta = _real_option("max_delta", max_delta, f"0 <= max_delta < gamma0 ({gamma0:g}) so that the "
                                 f"tension stays positive", lambda x: math.isfinite(x) and 0 <= x < gamma0)
        self.dim = int(dim)
        self.gamma0 = gamma0
        self.max_delta = max_delta
        self.action_space = spaces.Box(-1.0, 1.0, shape=(self.dim,), dtype=np.float32)

    @property
    def bounds(self) -> tuple[float, float]:
        return self.gamma0 - self.max_delta, self.gamma0 + self.max_delta

    def validate(self, action) -> np.ndarray:
        """The action as a float64 (dim,) array clipped to [−1, 1]; raises InvalidActionError."""
        kind = action.dtype.kind if isinstance(action, np.ndarray) else None
        if kind is None:
            try:
                kind = np.asarray(action).dtype.kind
            except (TypeError, ValueError):          # e.g. a ragged list
                kind = "O"
        if kind == "c":
            raise InvalidActionError(f"{self.name} action must be real numbers, got complex entries: {action!r} "
                                     f"(allowed is a real array of shape ({self.dim},))")
        try:
            if kind not in "biufO":                   # strings, bytes, dates: not numbers
                raise TypeError(f"dtype kind {kind!r}")
            a = np.asarray(action, dtype=np.float64)
        except OverflowError:                        # a Python int beyond float64 (e.g. 10**400)
            raise InvalidActionError(f"{self.name} action has an entry too large for float64 "
                                     f"(|x| > 1.8e308): {_short_repr(action)} (allowed is a real array of shape "
                                     f"({self.dim},); entries are clipped to [-1, 1])") from None
        except (TypeError, ValueError) as exc:
            raise InvalidActionError(f"{self.name} action must be a numeric array of shape ({self.dim},), "
                                     f"got {action!r}") from exc
        if a.shape != (self.dim,):
            if a.size == self.dim and a.ndim <= 2 and max(a.shape, default=1) == self.dim:
                a = a.reshape(self.dim)          # accept (1, dim) / (dim, 1)
            else:
                raise InvalidActionError(f"{self.name} action must have shape ({self.dim},), got shape {a.shape}")
        if not np.isfinite(a).all():
            bad = np.flatnonzero(~np.isfinite(a)).tolist()
            raise InvalidActionError(f"{self.name} action has non-finite entries at indices {bad}: {a.tolist()}")
        return np.clip(a, -1.0, 1.0)

    def decode(self, action):
        """Validate the action and return the tension field (solver tension-field protocol)."""
        return self._field(self.validate(action))

    def _field(self, a: np.ndarray):
        raise NotImplementedError

    def describe(self) -> dict:
        lo, hi = self.bounds
        return {"codec": self.name, "dim": self.dim, "gamma0": self.gamma0, "max_delta": self.max_delta,
                "tension_bounds": [lo, hi]}


class PolarityCodec(ActionCodec):
    """3 numbers: the polarity vector p (|p| clipped to 1); Γ = Γ₀ − ΔΓ p·r̂."""

    name = "polarity"

    def __init__(self, gamma0: float = 1.0, max_delta: float = 0.5):
        super().__init__(3, gamma0, max_delta)

    def _field(self, a):
        n = float(np.linalg.norm(a))
        if n == 0.0 or self.max_delta == 0.0:
            return UniformTension(self.gamma0)
        # the solver's own field Γ₀ − Γ₁ p̂·r̂ (a numba kernel) with Γ₁ = ΔΓ min(|p|, 1)
        return PolarizedTension(self.gamma0, self.max_delta * min(n, 1.0), a / n)


def real_harmonic_index(degree: int) -> list[tuple[int, int]]:
    """(l, m) of each coefficient of the harmonics codec, l = 1..degree, m = −l..l."""
    return [(l, m) for l in range(1, degree + 1) for m in range(-l, l + 1)]


def real_harmonics(u: np.ndarray, degree: int, out: np.ndarray | None = None) -> np.ndarray:
    """Schmidt semi-normalised real spherical harmonics Y_lm at unit vectors ``u`` (N, 3).

    Columns follow :func:`real_harmonic_index` (l = 1..degree, m = −l..l).  Y_l0 = P_l(z);
    Y_lm = sqrt(2 (l−m)!/(l+m)!) P_l^m(z) cos(mφ) for m > 0 and sin(|m|φ) for m < 0 (no
    Condon–Shortley phase); |Y_lm| ≤ 1 and ∫ Y_lm² dΩ = 4π/(2l+1).
    """
    u = np.asarray(u, dtype=np.float64)
    x, y, z = u[:, 0], u[:, 1], u[:, 2]
    n = u.shape[0]
    if out is None:
        out = np.empty((n, degree * (degree + 2)))
    # (x + iy)^m = ρ^m e^{imφ}: its real/imaginary parts carry the azimuthal factor times sin^m θ
    cm = [np.ones(n)]
    sm = [np.zeros(n)]
    for m in range(1, degree + 1):
        cm.append(cm[-1] * x - sm[-1] * y)
        sm.append(cm[-2] * y + sm[-1] * x)
    # Q_l^m = P_l^m / sin^m θ, a polynomial in z:  Q_m^m = (2m−1)!!,  Q_{m+1}^m = (2m+1) z Q_m^m,
    # Q_l^m = ((2l−1) z Q_{l−1}^m − (l+m−1) Q_{l−2}^m) / (l−m)
    col = {lm: i for i, lm in enumerate(real_harmonic_index(degree))}
    for m in range(0, degree + 1):
        q_prev = None
        q = np.full(n, float(np.prod(np.arange(1, 2 * m, 2))) if m else 1.0)
        for l in range(m, degree + 1):
            if l > m:
                q_new = ((2 * l - 1) * z * q - (l + m - 1) * (q_prev if q_prev is not None else 0.0)) / (l - m)
                q_prev, q = q, q_new
            if l == 0:
                continue
            if m == 0:
                out[:, col[(l, 0)]] = q
            else:
                norm = math.sqrt(2.0 * math.factorial(l - m) / math.factorial(l + m))
                out[:, col[(l, m)]] = norm * q * cm[m]
                out[:, col[(l, -m)]] = norm * q * sm[m]
    return out


class HarmonicsCodec(ActionCodec):
    """L(L+2) numbers: real spherical-harmonic coefficients for l = 1..L (see the module doc)."""

    name = "harmonics"

    def __init__(self, degree: int = 2, gamma0: float = 1.0, max_delta: float = 0.5):
        if not isinstance(degree, (int, np.integer)) or isinstance(degree, bool) or not 1 <= degree <= 8:
            raise ValueError(f"degree = {degree!r} is invalid: allowed is an integer in [1, 8]")
        self.degree = int(degree)
        self.index = real_harmonic_index(self.degree)
        super().__init__(len(self.index), gamma0, max_delta)

    def _field(self, a):
        return HarmonicTension(self.gamma0, self.max_delta, a, self.degree)

    def describe(self) -> dict:
        return {**super().describe(), "degree": self.degree, "index": [list(lm) for lm in self.index]}


def _axis_directions() -> np.ndarray:
    return np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64)


class PatchesCodec(ActionCodec):
    """K numbers: amplitudes of smooth bumps exp(κ(d_k·r̂ − 1)) on fixed directions d_k."""

    name = "patches"

    def __init__(self, directions=None, n_patches: int | None = None, width: float = 4.0,
                 gamma0: float = 1.0, max_delta: float = 0.5):
        from cellenv.envs.observations import fixed_directions
        if directions is None:
            integer = isinstance(n_patches, numbers.Integral) and not isinstance(n_patches, (bool, np.bool_))
            if n_patches is not None and not (integer and n_patches >= 1):
                raise ValueError(f"n_patches = {n_patches!r} is invalid: allowed is an integer >= 1")
            k = 6 if n_patches is None else int(n_patches)
            d = _axis_directions() if k == 6 else fixed_directions(k)
        else:
            try:
                raw = np.asarray(directions)
                if raw.dtype.kind not in "iuf":
                    raise TypeError(f"dtype {raw.dtype}")
                d = raw.astype(np.float64)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"directions = {directions!r} is invalid: allowed is a finite real (K, 3) array "
                                 f"of unit vectors ({exc})") from exc
            if d.ndim != 2 or d.shape[1] != 3 or d.shape[0] < 1 or not np.isfinite(d).all():
                raise ValueError(f"directions must be a finite (K, 3) array, got shape {d.shape}")
            nrm = np.linalg.norm(d, axis=1)
            if np.any(nrm == 0):
                raise ValueError("directions must be non-zero vectors")
            d = d / nrm[:, None]
        width = _real_option("width", width, "a finite number > 0", lambda x: math.isfinite(x) and x > 0)
        self.directions = np.ascontiguousarray(d)
        self.width = width
        # peak of the sum of all bumps over the sphere (sampled finely), so |f| <= 1 for |a_k| <= 1
        probe = np.vstack([fixed_directions(10242), self.directions])
        self._norm = float(self._bumps(probe).sum(axis=1).max())
        super().__init__(self.directions.shape[0], gamma0, max_delta)

    def _bumps(self, u):
        return np.exp(self.width * (u @ self.directions.T - 1.0))

    def _field(self, a):
        return PatchTension(self.gamma0, self.max_delta, a, self.directions, self.width, self._norm)

    def describe(self) -> dict:
        return {**super().describe(), "directions": self.directions.tolist(), "width": self.width}


def make_codec(codec="polarity", **kwargs) -> ActionCodec:
    """An action codec by name (``polarity``, ``harmonics``, ``patches``) or an ActionCodec instance.

    ``kwargs``: ``gamma0``, ``max_delta`` for all; ``degree`` (harmonics); ``directions``,
    ``n_patches``, ``width`` (patches).
    """
    if isinstance(codec, ActionCodec):
        if kwargs:
            raise ValueError(f"codec options {sorted(kwargs)} cannot be applied to a codec instance")
        return codec
    table = {"polarity": PolarityCodec, "harmonics": HarmonicsCodec, "patches": PatchesCodec}
    if codec not in table:
        raise ValueError(f"codec = {codec!r} is invalid: allowed are {', '.join(CODECS)} or an ActionCodec")
    import inspect
    allowed = list(inspect.signature(table[codec]).parameters)
    unknown = [k for k in kwargs if k not in allowed]
    if unknown:
        raise ValueError(f"invalid options for the {codec} codec: {', '.join(map(repr, unknown))}; "
                         f"allowed are {', '.join(allowed)}")
    try:
        return table[codec](**kwargs)
    except TypeError as exc:
        raise ValueError(f"invalid options for the {codec} codec: {exc}; allowed are {', '.join(allowed)}") from exc
