"""Walls as frozen, validated scene data (docs/theory/confinement.md §1).

Every wall is a signed distance d(x) [l] to a rigid surface: d > 0 on the free side (where the
membrane lives), d = 0 on the wall, d < 0 inside it.  The free side is

* :class:`Plane`     the half space the unit ``normal`` points into;
* :class:`Cylinder`  the inside of an infinite circular channel (``inside=False``: outside a post);
* :class:`Sphere`    the outside of a ball (an obstacle); ``inside=True``: its inside (a container);
* :class:`Box`       the outside of an axis-aligned box with edges rounded by ``rounding``
                     (``inside=True``: the inside of that rounded box);
* :class:`Pore`      the inside of an axisymmetric channel of radius R_c that narrows, by a smooth
                     taper of two tangent circular arcs, to a pore of radius r_p and length L_p
                     (an exact distance: the meridian-plane distance to the profile);
* :class:`Grid`      a sampled signed distance on a regular grid (values at
                     ``origin + spacing·(i, j, k)``), interpolated by tricubic Catmull–Rom
                     splines: a C¹ field with a continuous gradient.  Outside the sampled box the
                     grid is not a wall (d = +∞).

Each wall has ``config()`` → a JSON-able dict ``{"type": ..., ...}`` and :func:`wall_from_config`
rebuilds it, so walls round-trip through scene.json and checkpoints.  Bad input raises
``ValueError`` naming the field, the value and what is allowed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def _vec(owner, name, value, nonzero=False):
    try:
        vals = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        vals = ()
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{owner}.{name} = {value!r} is invalid: allowed is a sequence of 3 finite numbers")
    if nonzero and math.sqrt(sum(v * v for v in vals)) == 0.0:
        raise ValueError(f"{owner}.{name} = {value!r} is invalid: allowed is a non-zero 3-vector")
    return vals


def _unit(v):
    n = math.sqrt(sum(x * x for x in v))
    return tuple(x / n for x in v)


def _length(owner, name, value, allow_zero=False):
    ok = isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool)
    ok = ok and math.isfinite(float(value)) and (float(value) >= 0 if allow_zero else float(value) > 0)
    if not ok:
        raise ValueError(f"{owner}.{name} = {value!r} is invalid: allowed is a finite number "
                         f"{'>= 0' if allow_zero else '> 0'}")
    return float(value)


def _flag(owner, name, value):
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{owner}.{name} = {value!r} is invalid: allowed is True or False")
    return bool(value)


#: integer codes of the distance kernels (solver.walls.distance)
PLANE, CYLINDER, SPHERE, BOX, GRID = 0, 1, 2, 3, 4
PORE = 5


@dataclass(frozen=True)
class Plane:
    """Half space {x : (x − point)·n̂ > 0}; ``normal`` (any non-zero length) points to the free side."""

    point: tuple = (0.0, 0.0, 0.0)
    normal: tuple = (0.0, 0.0, 1.0)

    def __post_init__(self):
        object.__setattr__(self, "point", _vec("Plane", "point", self.point))
        object.__setattr__(self, "normal", _unit(_vec("Plane", "normal", self.normal, nonzero=True)))

    kind = PLANE
    convex_obstacle = False          # the free side is convex: a face with free corners is free

    def params(self) -> np.ndarray:
        return np.array([*self.point, *self.normal], dtype=np.float64)

    def config(self) -> dict:
        return {"type": "plane", "point": list(self.point), "normal": list(self.normal)}

    def translated(self, offset) -> "Plane":
        o = _vec("Plane", "offset", offset)
        return Plane(tuple(p + q for p, q in zip(self.point, o)), self.normal)


@dataclass(frozen=True)
class Cylinder:
    """Infinite circular cylinder of ``radius`` about the line through ``point`` along ``axis``.

    ``inside=True`` (default): the membrane lives inside (a channel), d = radius − ρ; ``inside=False``:
    outside (a post), d = ρ − radius, with ρ the distance to the axis."""

    radius: float = 5.0
    axis: tuple = (1.0, 0.0, 0.0)
    point: tuple = (0.0, 0.0, 0.0)
    inside: bool = True

    def __post_init__(self):
        object.__setattr__(self, "radius", _length("Cylinder", "radius", self.radius))
        object.__setattr__(self, "axis", _unit(_vec("Cylinder", "axis", self.axis, nonzero=True)))
        object.__setattr__(self, "point", _vec("Cylinder", "point", self.point))
        object.__setattr__(self, "inside", _flag("Cylinder", "inside", self.inside))

    kind = CYLINDER

    @property
    def convex_obstacle(self):
        return not self.inside

    def params(self) -> np.ndarray:
        return np.array([*self.point, *self.axis, self.radius, 1.0 if self.inside else -1.0])

    def config(self) -> dict:
        return {"type": "cylinder", "radius": self.radius, "axis": list(self.axis), "point": list(self.point),
                "inside": self.inside}


@dataclass(frozen=True)
class Sphere:
    """Ball of ``radius`` about ``center``: an obstacle (free outside), or with ``inside=True`` a container."""

    center: tuple = (0.0, 0.0, 0.0)
    radius: float = 1.0
    inside: bool = False

    def __post_init__(self):
        object.__setattr__(self, "center", _vec("Sphere", "center", self.center))
        object.__setattr__(self, "radius", _length("Sphere", "radius", self.radius))
        object.__setattr__(self, "inside", _flag("Sphere", "inside", self.inside))

    kind = SPHERE

    @property
    def convex_obstacle(self):
        return not self.inside

    def params(self) -> np.ndarray:
        return np.array([*self.center, self.radius, 1.0 if self.inside else -1.0])

    def config(self) -> dict:
        return {"type": "sphere", "center": list(self.center), "radius": self.radius, "inside": self.inside}


@dataclass(frozen=True)
class Box:
    """Axis-aligned box [lower, upper] with edges and corners rounded by ``rounding`` [l]
    (0 ≤ rounding ≤ half the smallest side): an obstacle, or with ``inside=True`` a container."""

    lower: tuple = (-1.0, -1.0, -1.0)
    upper: tuple = (1.0, 1.0, 1.0)
    inside: bool = False
    rounding: float = 0.0

    def __post_init__(self):
        lo = _vec("Box", "lower", self.lower)
        hi = _vec("Box", "upper", self.upper)
        if not all(h > l for l, h in zip(lo, hi)):
            raise ValueError(f"Box.upper = {self.upper!r} is invalid: allowed is upper > lower "
                             f"({self.lower!r}) in every coordinate")
        r = _length("Box", "rounding", self.rounding, allow_zero=True)
        half = min(h - l for l, h in zip(lo, hi)) / 2
        if r > half:
            raise ValueError(f"Box.rounding = {self.rounding!r} is invalid: allowed is 0 <= rounding <= half "
                             f"the smallest side ({half:g})")
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)
        object.__setattr__(self, "rounding", r)
        object.__setattr__(self, "inside", _flag("Box", "inside", self.inside))

    kind = BOX

    @property
    def convex_obstacle(self):
        return not self.inside

    def params(self) -> np.ndarray:
        c = [(l + h) / 2 for l, h in zip(self.lower, self.upper)]
        e = [(h - l) / 2 for l, h in zip(self.lower, self.upper)]
        return np.array([*c, *e, self.rounding, 1.0 if self.inside else -1.0])

    def config(self) -> dict:
        return {"type": "box", "lower": list(self.lower), "upper": list(self.upper), "inside": self.inside,
                "rounding": self.rounding}


#: max over t ∈ [0, 1] of Σ_j |c_j(t)|, the 1-D Catmull–Rom derivative written on the three sample
#: differences (p′(t) = Σ_j c_j(t) Δ_j, Σ_j c_j = 1), reached at t = ½
CR_SLOPE_SUM = 1.5
#: max over t ∈ [0, 1] of Σ_m |w_m(t)|, the 1-D Catmull–Rom weights (Σ_m w_m = 1), reached at t = ½
CR_WEIGHT_SUM = 1.25


def _grid_gradient_bound(pad: np.ndarray, spacing) -> float:
    """A bound on |∇f| of the tricubic Catmull–Rom interpolant f of the samples ``pad`` (the values
    padded by one edge sample per side, as the interpolation clamps its indices) [1].

    In a cell, h_a ∂_a f = Σ_j c_j Σ_bc w_b w_c Δ_j,bc over the 3 × 4 × 4 differences Δ along axis a of
    the samples the cell reads.  With Σ_j c_j = Σ_b w_b = Σ_c w_c = 1, any constant m gives h_a ∂_a f =
    m + Σ_jbc c_j w_b w_c (Δ_j,bc − m), so |h_a ∂_a f| ≤ |m| + s·max|Δ − m| (s = CR_SLOPE_SUM ×
    CR_WEIGHT_SUM²); the bound takes the better of m = 0 and m = the midrange of the cell's Δ (exact
    for linear data, away from the box's faces where the indices are clamped).  |∇f| ≤ (Σ_a B_a²)^½ in each cell; the bound is the largest over the cells (f is
    C¹, so |f(x) − f(y)| ≤ bound × |x − y| along any segment inside the sampled box).  Returns the
    per-cell bounds, shape (n₀ − 1, n₁ − 1, n₂ − 1)."""
    s = CR_SLOPE_SUM * CR_WEIGHT_SUM * CR_WEIGHT_SUM
    cells = tuple(k - 3 for k in pad.shape)              # the original sample count − 1, per axis
    total = np.zeros(cells)
    for ax in range(3):
        D = np.diff(pad, axis=ax)
        lo = np.full(cells, np.inf)
        hi = np.full(cells, -np.inf)
        win = [4, 4, 4]
        win[ax] = 3
        for a in range(win[0]):
            for b in range(win[1]):
                for c in range(win[2]):
                    blk = D[a:a + cells[0], b:b + cells[1], c:c + cells[2]]
                    lo = np.minimum(lo, blk)
                    hi = np.maximum(hi, blk)
        plain = s * np.maximum(np.abs(lo), np.abs(hi))
        mid = 0.5 * (lo + hi)
        centred = np.abs(mid) + s * 0.5 * (hi - lo)
        total += (np.minimum(plain, centred) / spacing[ax]) ** 2
    return np.sqrt(total)


def _neighbourhood_max(cells: np.ndarray) -> np.ndarray:
    """max over each cell and its (up to) 26 neighbours: the bound that holds along any segment that
    starts in the cell and is no longer than the smallest spacing (it cannot leave those cells)."""
    pad = np.pad(cells, 1, mode="constant", constant_values=-np.inf)
    n = cells.shape
    out = np.full(n, -np.inf)
    for a in range(3):
        for b in range(3):
            for c in range(3):
                out = np.maximum(out, pad[a:a + n[0], b:b + n[1], c:c + n[2]])
    return out


@dataclass(frozen=True, eq=False)
class Grid:
    """Sampled signed distance: ``values[i, j, k]`` [l] at ``origin + spacing·(i, j, k)``
    (positive on the free side), at least 4 samples per axis, all finite; ``spacing`` > 0 (a
    number or three).  Interpolated by tricubic Catmull–Rom splines (C¹: value and gradient
    continuous); d = +∞ outside the sampled box."""

    values: np.ndarray = field(default_factory=lambda: np.ones((4, 4, 4)))
    origin: tuple = (0.0, 0.0, 0.0)
    spacing: tuple = (1.0, 1.0, 1.0)

    def __post_init__(self):
        try:
            v = np.array(self.values, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"Grid.values is invalid: allowed is a 3-D array of finite numbers") from None
        if v.ndim != 3 or min(v.shape) < 4:
            raise ValueError(f"Grid.values has shape {v.shape}: allowed is a 3-D array with at least 4 samples "
                             f"per axis")
        if not np.isfinite(v).all():
            bad = tuple(int(i) for i in np.argwhere(~np.isfinite(v))[0])
            raise ValueError(f"Grid.values{list(bad)} = {v[bad]!r} is invalid: allowed are finite numbers")
        sp = self.spacing
        if isinstance(sp, (int, float, np.floating, np.integer)) and not isinstance(sp, bool):
            sp = (sp, sp, sp)
        try:
            sp = tuple(float(s) for s in sp)
        except (TypeError, ValueError):
            sp = ()
        if len(sp) != 3 or not all(math.isfinite(s) and s > 0 for s in sp):
            raise ValueError(f"Grid.spacing = {self.spacing!r} is invalid: allowed is a finite number > 0, or "
                             f"three of them")
        v.flags.writeable = False
        object.__setattr__(self, "values", v)
        object.__setattr__(self, "origin", _vec("Grid", "origin", self.origin))
        object.__setattr__(self, "spacing", sp)
        # per cell (the 4×4×4 samples its interpolant reads): a lower bound of the interpolant there.
        # The Catmull–Rom weights sum to 1 and their absolute values to at most 1.25 per axis (1.953 in
        # 3-D), so the interpolant ≥ min − (1.953 − 1)/2 · (max − min) of the cell's samples.
        n = v.shape
        pad = np.pad(v, 1, mode="edge")
        lo = np.full((n[0] - 1, n[1] - 1, n[2] - 1), np.inf)
        hi = np.full_like(lo, -np.inf)
        for a in range(4):
            for b in range(4):
                for c in range(4):
                    blk = pad[a:a + n[0] - 1, b:b + n[1] - 1, c:c + n[2] - 1]
                    lo = np.minimum(lo, blk)
                    hi = np.maximum(hi, blk)
        low = lo - 0.4765625 * (hi - lo)
        low.flags.writeable = False
        object.__setattr__(self, "cell_lower_bound", np.ascontiguousarray(low))
        # a rigorous bound on |∇d| of the interpolant (docs/theory/confinement.md §3), which the step
        # guard relies on (:attr:`lipschitz`, never below 1, the slope of an exact distance)
        cells = _grid_gradient_bound(pad, sp)
        object.__setattr__(self, "gradient_bound", float(cells.max()))
        object.__setattr__(self, "lipschitz", max(1.0, self.gradient_bound))
        # per cell: the bound over the cell and its neighbours (for steps no longer than min(spacing))
        local = np.ascontiguousarray(_neighbourhood_max(cells))
        local.flags.writeable = False
        object.__setattr__(self, "local_gradient_bound", local)

    kind = GRID
    convex_obstacle = False           # arbitrary geometry: vertex checks only

    def __eq__(self, other):
        return (isinstance(other, Grid) and self.origin == other.origin and self.spacing == other.spacing
                and self.values.shape == other.values.shape and bool(np.array_equal(self.values, other.values)))

    def __hash__(self):
        return hash((self.origin, self.spacing, self.values.shape, self.values.tobytes()))

    def params(self) -> np.ndarray:
        return np.array([*self.origin, *self.spacing])

    def config(self) -> dict:
        return {"type": "grid", "values": self.values.tolist(), "origin": list(self.origin),
                "spacing": list(self.spacing)}


@dataclass(frozen=True)
class Pore:
    """The inside of a channel of radius ``channel_radius`` (R_c) about the line through ``point``
    along ``axis`` that narrows to a pore of radius ``pore_radius`` (r_p < R_c) and length
    ``pore_length`` (L_p ≥ 0) centred on ``point``; on each side the radius changes from r_p to R_c over
    ``taper_length`` (L_t ≥ R_c − r_p, so that the profile is a graph over the axis) along the axis,
    by two circular arcs of equal radius a that meet tangentially (an S-curve, tangent to the pore
    and to the channel).  Lengths in [l].

    The meridian profile ρ = f(|z|) (z the axial coordinate from ``point``) is C¹, so the signed
    distance d = ±(distance in the (z, ρ) half plane to the profile), + inside, is exact with a
    continuous unit gradient on the free side within a of the arcs (a = L_t / (2 sin θ),
    tan(θ/2) = (R_c − r_p)/L_t: :attr:`arc_radius`)."""

    axis: tuple = (1.0, 0.0, 0.0)
    point: tuple = (0.0, 0.0, 0.0)
    channel_radius: float = 12.0
    pore_radius: float = 6.0
    pore_length: float = 10.0
    taper_length: float = 8.0

    def __post_init__(self):
        object.__setattr__(self, "axis", _unit(_vec("Pore", "axis", self.axis, nonzero=True)))
        object.__setattr__(self, "point", _vec("Pore", "point", self.point))
        rc = _length("Pore", "channel_radius", self.channel_radius)
        rp = _length("Pore", "pore_radius", self.pore_radius)
        if not rp < rc:
            raise ValueError(f"Pore.pore_radius = {self.pore_radius!r} is invalid: allowed is 0 < pore_radius < "
                             f"channel_radius ({rc:g})")
        object.__setattr__(self, "channel_radius", rc)
        object.__setattr__(self, "pore_radius", rp)
        object.__setattr__(self, "pore_length", _length("Pore", "pore_length", self.pore_length, allow_zero=True))
        lt = _length("Pore", "taper_length", self.taper_length)
        if lt < (rc - rp) * (1.0 - 1e-12):          # (round-off of a product such as 1.1 × 10 allowed)
            raise ValueError(f"Pore.taper_length = {self.taper_length!r} is invalid: allowed is taper_length >= "
                             f"channel_radius − pore_radius ({rc - rp:g}; a steeper taper would overhang)")
        object.__setattr__(self, "taper_length", lt)

    kind = PORE
    convex_obstacle = False          # vertex checks only (the lumen is not convex; see solver.walls.checks)

    @property
    def taper_angle(self) -> float:
        """θ [rad]: the angle each arc turns through, tan(θ/2) = (R_c − r_p)/L_t."""
        return 2.0 * math.atan((self.channel_radius - self.pore_radius) / self.taper_length)

    @property
    def arc_radius(self) -> float:
        """a [l]: the radius of both taper arcs, L_t = 2a sin θ."""
        return self.taper_length / (2.0 * math.sin(self.taper_angle))

    @property
    def half_length(self) -> float:
        """Axial distance [l] from ``point`` to where the channel reaches R_c: L_p/2 + L_t."""
        return 0.5 * self.pore_length + self.taper_length

    def radius_at(self, z) -> np.ndarray:
        """The wall's radius f(z) [l] at axial coordinates z [l] from ``point`` (array-like)."""
        u = np.abs(np.asarray(z, dtype=np.float64))
        h, lt, a = 0.5 * self.pore_length, self.taper_length, self.arc_radius
        rp, rc = self.pore_radius, self.channel_radius
        s = np.clip(u - h, 0.0, lt)
        first = rp + a - np.sqrt(np.maximum(a * a - s * s, 0.0))
        second = rc - a + np.sqrt(np.maximum(a * a - (lt - s) ** 2, 0.0))
        return np.where(s <= 0.5 * lt, first, second)

    def params(self) -> np.ndarray:
        return np.array([*self.point, *self.axis, self.pore_radius, self.channel_radius, 0.5 * self.pore_length,
                         self.taper_length, self.arc_radius, self.taper_angle])

    def config(self) -> dict:
        return {"type": "pore", "axis": list(self.axis), "point": list(self.point),
                "channel_radius": self.channel_radius, "pore_radius": self.pore_radius,
                "pore_length": self.pore_length, "taper_length": self.taper_length}


WALL_TYPES = {"plane": Plane, "cylinder": Cylinder, "sphere": Sphere, "box": Box, "grid": Grid, "pore": Pore}
WALL_CLASSES = tuple(WALL_TYPES.values())


def wall_from_config(cfg, where="wall") -> object:
    """The wall a ``config()`` dict describes (a wall object is returned as it is)."""
    if isinstance(cfg, WALL_CLASSES):
        return cfg
    if not isinstance(cfg, dict) or cfg.get("type") not in WALL_TYPES:
        got = cfg.get("type") if isinstance(cfg, dict) else type(cfg).__name__
        raise ValueError(f"{where} = {got!r} is invalid: allowed is a solver.Plane, Cylinder, Sphere, Box, "
                         f"Pore or Grid (or its config dict with type one of {', '.join(WALL_TYPES)})")
    cls = WALL_TYPES[cfg["type"]]
    kw = {k: v for k, v in cfg.items() if k != "type"}
    try:
        return cls(**kw)
    except TypeError as e:
        raise ValueError(f"{where}: {e}") from None
