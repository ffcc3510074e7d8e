"""Walls that move in time: a rigid translation of one wall on a piecewise-linear schedule
(docs/theory/confinement.md §7).

:class:`WallMotion` ``(wall, times, offsets)`` moves ``Scene.walls[wall]`` by the offset [l]

    o(t) = offsets[0]                                                  t ≤ times[0]
    o(t) = offsets[j] + (t − times[j]) / (times[j+1] − times[j]) · (offsets[j+1] − offsets[j])
                                                                       times[j] ≤ t < times[j+1]
    o(t) = offsets[-1]                                                 t ≥ times[-1]

so the wall's placement at time t is ``Scene.walls[wall]`` translated by o(t): a pure function of
the simulated time, evaluated the same way in a run and in a resumed one (bitwise).  The velocity
ȯ(t) is piecewise constant (the right-hand slope at a breakpoint, 0 outside [times[0], times[-1])).
``config()`` / :func:`motion_from_config` round-trip it through scene.json and checkpoints.  Bad
input raises ``ValueError`` naming the field, the value and what is allowed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: a vertex closer than this fraction of the contact range δ to a wall while a wall moves stops the run
#: (solver.errors.WallSqueezeError): the barrier's pressure there, ≈ ε/d, is ~100 ε/δ, far beyond any
#: squeeze a cell can follow; a vertex the moving wall presses on that cannot move away would otherwise
#: see its gap halve at every (guarded, ever shorter) step
SQUEEZE_FRACTION = 0.01
#: a moving wall travels at most this fraction of the cell's extent along its velocity in one step
WALL_TRAVEL_FRACTION = 0.01
#: (and so does a gap between two opposed moving-or-not plates below 2 x₀ δ, the two barriers' range, while a
#: wall moves: every point between them is then inside both barriers, and the cell's two layers cannot
#: both rest off both plates at any pressure the contact law resolves)


def _number(name, value):
    ok = isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, (bool, np.bool_))
    if not ok or not math.isfinite(float(value)):
        raise ValueError(f"WallMotion.{name} = {value!r} is invalid: allowed is a finite number")
    return float(value)


@dataclass(frozen=True)
class WallMotion:
    """Rigid translation of ``Scene.walls[wall]`` by the piecewise-linear offset o(t) through the
    points (``times[j]`` [τ], ``offsets[j]`` [l], a 3-vector each); held constant before the first
    and after the last time.  ``times``: at least one, finite, ≥ 0, strictly increasing."""

    wall: int
    times: tuple
    offsets: tuple

    def __post_init__(self):
        if not isinstance(self.wall, (int, np.integer)) or isinstance(self.wall, (bool, np.bool_)) or self.wall < 0:
            raise ValueError(f"WallMotion.wall = {self.wall!r} is invalid: allowed is an integer >= 0 (an index "
                             f"into Scene.walls)")
        try:
            times = tuple(self.times)
        except TypeError:
            times = None
        if not times:
            raise ValueError(f"WallMotion.times = {self.times!r} is invalid: allowed is a non-empty sequence of "
                             f"finite times >= 0, strictly increasing")
        times = tuple(_number(f"times[{j}]", t) for j, t in enumerate(times))
        for j, t in enumerate(times):
            if t < 0 or (j and not t > times[j - 1]):
                raise ValueError(f"WallMotion.times[{j}] = {t!r} is invalid: allowed are times >= 0, strictly "
                                 f"increasing (times = {list(times)})")
        try:
            offsets = tuple(tuple(o) for o in self.offsets)
        except TypeError:
            offsets = ()
        if len(offsets) != len(times):
            raise ValueError(f"WallMotion.offsets = {self.offsets!r} is invalid: allowed is one 3-vector per time "
                             f"({len(times)} of them)")
        vecs = []
        for j, o in enumerate(offsets):
            if len(o) != 3:
                raise ValueError(f"WallMotion.offsets[{j}] = {o!r} is invalid: allowed is a sequence of 3 finite "
                                 f"numbers [l]")
            vecs.append(tuple(_number(f"offsets[{j}]", v) for v in o))
        object.__setattr__(self, "wall", int(self.wall))
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "offsets", tuple(vecs))

    @classmethod
    def linear(cls, wall: int, velocity, start: float, stop: float) -> "WallMotion":
        """Wall ``wall`` moving at ``velocity`` [l/τ] from ``start`` to ``stop`` [τ], at rest otherwise."""
        v = tuple(float(c) for c in velocity)
        span = float(stop) - float(start)
        return cls(wall, (start, stop), ((0.0, 0.0, 0.0), tuple(c * span for c in v)))

    # -- evaluation --------------------------------------------------------------------------
    def _segment(self, t: float) -> int:
        """j with times[j] ≤ t < times[j+1]; −1 before the first time, len−1 after the last."""
        ts = self.times
        if t < ts[0]:
            return -1
        j = 0
        while j + 1 < len(ts) and ts[j + 1] <= t:
            j += 1
        return j

    def offset(self, t: float) -> tuple:
        """o(t) [l] (a 3-tuple)."""
        j = self._segment(float(t))
        if j < 0:
            return self.offsets[0]
        if j == len(self.times) - 1:
            return self.offsets[-1]
        t0, t1 = self.times[j], self.times[j + 1]
        s = (float(t) - t0) / (t1 - t0)
        a, b = self.offsets[j], self.offsets[j + 1]
        return tuple(a[c] + s * (b[c] - a[c]) for c in range(3))

    def velocity(self, t: float) -> tuple:
        """ȯ(t) [l/τ]: the slope of the segment holding t (right-hand at a breakpoint)."""
        j = self._segment(float(t))
        if j < 0 or j == len(self.times) - 1:
            return (0.0, 0.0, 0.0)
        dt = self.times[j + 1] - self.times[j]
        a, b = self.offsets[j], self.offsets[j + 1]
        return tuple((b[c] - a[c]) / dt for c in range(3))

    def step(self, t0: float, t1: float) -> tuple[np.ndarray, bool, float]:
        """Over [t0, t1]: (o(t1) − o(t0) (3,), whether o is linear there (no breakpoint strictly
        inside), the largest speed |ȯ| on it [l/τ])."""
        disp = np.subtract(self.offset(t1), self.offset(t0))
        inside = [t for t in self.times if t0 < t < t1]
        speeds = [float(np.linalg.norm(self.velocity(t0)))]
        speeds += [float(np.linalg.norm(self.velocity(t))) for t in inside]
        return disp, not inside, max(speeds)

    @property
    def end(self) -> float:
        """The time after which the wall is at rest [τ]."""
        return self.times[-1]

    def config(self) -> dict:
        return {"wall": self.wall, "times": list(self.times), "offsets": [list(o) for o in self.offsets]}


def motion_from_config(cfg, where="wall_motion") -> WallMotion:
    """The motion a ``config()`` dict describes (a WallMotion is returned as it is)."""
    if isinstance(cfg, WallMotion):
        return cfg
    if not isinstance(cfg, dict) or set(cfg) != {"wall", "times", "offsets"}:
        got = sorted(cfg) if isinstance(cfg, dict) else type(cfg).__name__
        raise ValueError(f"{where} = {got!r} is invalid: allowed is a solver.WallMotion or its config dict with "
                         f"keys wall, times, offsets")
    try:
        return WallMotion(cfg["wall"], cfg["times"], cfg["offsets"])
    except ValueError as e:
        raise ValueError(f"{where}: {e}") from None


def translated(wall, offset):
    """``wall`` rigidly translated by ``offset`` (3,) [l]: the same shape with its anchor moved
    (Plane.point, Cylinder.point, Sphere.center, Box.lower/upper, Grid.origin; a shape of another
    kind names its anchors in a class attribute ``anchor_fields``); every other
    attribute — a Grid's derived bounds included — is the original's (a translation leaves them)."""
    from solver.walls.shapes import BOX, CYLINDER, GRID, PLANE, SPHERE
    o = tuple(float(c) for c in offset)
    if not any(o):
        return wall

    def moved(p):
        return tuple(p[c] + o[c] for c in range(3))

    out = object.__new__(type(wall))
    out.__dict__.update(wall.__dict__)
    anchors = {PLANE: ("point",), CYLINDER: ("point",), SPHERE: ("center",), BOX: ("lower", "upper"),
               GRID: ("origin",)}.get(wall.kind, getattr(type(wall), "anchor_fields", None))
    if anchors is None:
        raise ValueError(f"{type(wall).__name__} cannot be translated: no anchor known for kind {wall.kind}")
    for name in anchors:
        object.__setattr__(out, name, moved(getattr(wall, name)))
    return out


def opposed_plane_gap(walls) -> float | None:
    """The smallest distance [l] between two parallel planes facing each other (their free sides
    overlapping in a slab; negative when the slab is empty), None without such a pair."""
    from solver.walls.shapes import PLANE
    planes = [w for w in walls if w.kind == PLANE]
    best = None
    for a in range(len(planes)):
        for b in range(a + 1, len(planes)):
            p, q = planes[a], planes[b]
            if float(np.dot(p.normal, q.normal)) > -1.0 + 1e-12:
                continue                        # not antiparallel
            gap = float(np.dot(np.subtract(q.point, p.point), p.normal))
            best = gap if best is None else min(best, gap)
    return best
