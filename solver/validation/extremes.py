"""The extremes matrix (docs/theory/model.md §6, issue #6): numerically extreme regimes, each run cheaply.

Every row either **runs** and meets its closed form or invariant, or **stops** with a named
:class:`~solver.errors.SolverError` (``truncated`` in the env) whose state is still finite and
untangled, or is **rejected** up front with a ``ValueError`` naming the parameter.  No NaN and no
tangled mesh may reach the state a caller reads next, a recording or an observation.

==========================  ===========  ========================================================
row                         expected     what is run
==========================  ===========  ========================================================
mu0                         closed form  μ = 0 (friction only), level 3, 20 τ: V = 2Γ₁/(ξR)
mu0-lagrangian              named error  μ = 0, Lagrangian vertices, no remeshing: tangential drift
xi0-viscous                 closed form  ξ = 0, η_s = ζ_s = 1, level 3, 1 τ: V = Γ₁R/(3ζ_s), gauge
xi0-poiseuille              closed form  ξ = 0, A1 periodic patch: v_max = f L_y²/(32 η_s)
xi0-inviscid-rejected       rejected     μ = ξ = 0 (ill-posed): ValueError naming xi
kappa0                      closed form  κ = 0 with Γ > 0, 20 τ
gamma1-0.9 / gamma1-1.2     closed form  Γ₁ = 0.9Γ₀ / 1.2Γ₀ (front tension −0.2), 50 τ, min angle
gamma1-1.2-kappa0           named error  negative front tension with nothing regularizing it
zeta-1000                   closed form  ζ_s = 1000: V saturates at Γ₁R/(3ζ_s), 20 τ
level5-10242                closed form  10242 vertices, 20 steps: speed, volume, net force
dt-0.5x                     closed form  explicit dt = 0.5 × the stability estimate, 50 τ
dt-2x                       named error  explicit dt = 2 × the estimate: warning, then a named stop
shear-Ca-0.3 / shear-Ca-1   named error  simple shear at q ξR²/Γ₀ = 15 / 50: the cell tangles
semi-implicit-2x / -10x     closed form  stepper = semi-implicit at 2× / 10× the explicit limit, 50 τ
==========================  ===========  ========================================================

The env and recording rows (``env-absurd-dt``, ``env-dt-1``, ``recording-dt-2x``,
``recording-nan-tension``) exercise ``cellenv``: they live in :mod:`cellenv.extremes_rows`,
which adds them to :data:`ROWS` through :func:`register_row` when imported (``solver`` never
imports gymnasium, rerun, mcap or cellenv).  Rows listed in :data:`KNOWN_GAPS` fail today for
the reason given there.

Run: ``cellenv validate extremes`` (every row, the cellenv ones included; table; ``--json``;
``--set rows=mu0,dt-2x`` selects rows), ``python -m cellenv.extremes_rows [--json] [ROW ...]``
(the same as a markdown table) or ``python -m solver.validation.extremes [--json] [ROW ...]`` (the solver
rows only).  The whole matrix takes about 10 s on one core.
"""
from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from solver.validation import analytic
from solver.validation.result import CaseResult
from solver.errors import MeshError, SolverError
from solver.mesh.checks import check_combinatorics, check_geometry

#: rows that fail today, with the reason (the tests mark them xfail(strict=True))
KNOWN_GAPS: dict[str, str] = {}

#: reasons a numerical failure may carry (the ``reason`` of every SolverError subclass)
SOLVER_REASONS = frozenset({"non_finite", "inverted_face", "energy_increase", "oscillation", "volume_jump",
                            "linear_solve"})
#: reasons of the failures an unstable explicit step or a tangling mesh produce
INSTABILITY_REASONS = frozenset({"oscillation", "inverted_face", "volume_jump", "energy_increase", "non_finite"})
#: how a cell stretched by strong shear stops (its positions stay finite)
SHEAR_REASONS = frozenset({"oscillation", "inverted_face", "volume_jump", "energy_increase"})


# ----------------------------------------------------------------------------------------------
# records
# ----------------------------------------------------------------------------------------------

@dataclass
class Check:
    """One measured quantity of a row.

    ``kind``: ``relative`` / ``absolute`` (|measured − expected| ≤ tolerance), ``>=`` / ``<=``
    (a bound: ``expected`` is the bound), ``flag`` (a yes/no fact; measured 1 = yes, must equal
    ``expected``).
    """

    quantity: str
    measured: float
    expected: float
    kind: str
    tolerance: float | None = None
    note: str | None = None

    @property
    def error(self) -> float:
        if self.kind == "relative":
            return abs(self.measured - self.expected) / abs(self.expected)
        if self.kind == ">=":
            return max(self.expected - self.measured, 0.0)
        if self.kind == "<=":
            return max(self.measured - self.expected, 0.0)
        return abs(self.measured - self.expected)

    @property
    def passed(self) -> bool:
        if not math.isfinite(self.measured):
            return False
        if self.kind in (">=", "<=", "flag"):
            return self.error == 0.0
        return self.error <= self.tolerance

    def describe(self) -> str:
        m = self.measured
        if self.kind == "flag":
            return f"{self.quantity}: {'yes' if m == 1 else 'no'}"
        if self.kind in (">=", "<="):
            return f"{self.quantity} = {m:.4g} ({self.kind} {self.expected:.4g})"
        if self.kind == "relative" and self.tolerance < 1e-4:
            return f"{self.quantity} = {m:.6g} vs {self.expected:.6g} (rel. error {self.error:.1e}, tol {self.tolerance:.0e})"
        if self.kind == "relative":
            return (f"{self.quantity} = {m:.6g} vs {self.expected:.6g} ({100 * (m / self.expected - 1):+.2f} %, "
                    f"tol {100 * self.tolerance:g} %)")
        return f"{self.quantity} = {m:.3g} vs {self.expected:.3g} (tol {self.tolerance:.0e})"


@dataclass
class RowResult:
    """The outcome of one row: what was run, what was expected, what was measured."""

    row: str
    regime: str
    run: str
    expected_outcome: str          # "closed form" | "invariant" | "named error" | "rejected"
    outcome: str = ""              # what happened ("ran 582 steps to t = 20", "OscillationError at step 5 ...")
    checks: list = field(default_factory=list)
    level: int | str = "-"
    n_vertices: int = 0
    wall_s: float = 0.0
    gap: str | None = None

    @property
    def passed(self) -> bool:
        return bool(self.checks) and all(c.passed for c in self.checks)

    @property
    def failed_checks(self) -> list:
        return [c for c in self.checks if not c.passed]

    def add(self, quantity, measured, expected, kind="relative", tolerance=None, note=None) -> Check:
        c = Check(quantity, float(measured), float(expected), kind, tolerance, note)
        self.checks.append(c)
        return c

    def flag(self, quantity, value: bool, note=None) -> Check:
        return self.add(quantity, 1.0 if value else 0.0, 1.0, "flag", note=note)

    def measured_summary(self) -> str:
        """The first check, or the failing ones."""
        bad = self.failed_checks
        return "; ".join(c.describe() for c in (bad or self.checks[:1]))


@dataclass(frozen=True)
class Row:
    """An entry of the matrix: the regime, the expected outcome and the function that runs it."""

    name: str
    regime: str
    expected: str
    fn: Callable[["RowResult"], None]
    needs: str = "solver"          # "cellenv" for the env and recording rows (cellenv.extremes_rows)


ROWS: dict[str, Row] = {}


def register_row(name: str, regime: str, expected: str, needs: str = "solver"):
    """Decorator adding ``fn(result: RowResult) -> None`` to :data:`ROWS`; :mod:`cellenv.extremes_rows`
    registers the env and recording rows with it (``needs="cellenv"``)."""
    if expected not in ("closed form", "invariant", "named error", "rejected"):
        raise ValueError(f"expected = {expected!r} is invalid: allowed are 'closed form', 'invariant', "
                         f"'named error', 'rejected'")

    def deco(fn):
        ROWS[name] = Row(name, regime, expected, fn, needs)
        return fn
    return deco


# ----------------------------------------------------------------------------------------------
# shared measurements
# ----------------------------------------------------------------------------------------------

def state_defects(vertices, faces, *, euler: int = 2, face_shifts=None) -> list[str]:
    """What is wrong with a state (non-finite coordinates, any :mod:`solver.mesh.checks` failure);
    an empty list for a finite, closed, oriented, untangled mesh."""
    X = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces)
    bad = np.flatnonzero(~np.isfinite(X).all(axis=1))
    if bad.size:
        return [f"{bad.size} vertices with non-finite coordinates (first: vertex {bad[0]})"]
    try:
        check_combinatorics(F, X.shape[0], expected_euler=euler)
        check_geometry(X, F, face_shifts, closed=face_shifts is None)
    except MeshError as e:
        return [str(e)]
    return []


def _nonfinite_count(*arrays) -> int:
    return int(sum(np.count_nonzero(~np.isfinite(np.asarray(a, dtype=np.float64))) for a in arrays
                   if a is not None))


def _speed_along(sim, c0, p) -> float:
    return float((sim.centroid - c0) @ p / sim.time)


def _polarity(scene) -> np.ndarray:
    p = np.asarray(scene.polarity, dtype=np.float64)
    return p / np.linalg.norm(p)


def _migrate(res: RowResult, scene, t_end=None, steps=None, tol=0.01, min_angle=50.0, expected=None):
    """Run a migrating cell and check the centroid speed along p̂ against the closed form."""
    from solver.simulation import Simulation
    sim = Simulation(scene)
    res.level, res.n_vertices = scene.level, sim.mesh.n_vertices
    c0 = sim.centroid.copy()
    if steps is not None:
        sim.step(steps)
    else:
        sim.run(t_end=t_end)
    res.outcome = f"ran {sim.step_count} steps of dt = {sim.dt:.4g} to t = {sim.time:.4g}"
    if expected is None:
        expected = analytic.migration_speed(scene.gamma1, scene.xi, scene.radius, scene.zeta_s)
    res.add("centroid speed along p̂", _speed_along(sim, c0, _polarity(scene)), expected, tolerance=tol)
    d = sim.diagnostics()
    if min_angle is not None:
        res.add("min angle [deg]", d["min_angle_deg"], min_angle, ">=")
    res.add("state defects", len(state_defects(sim.vertices, sim.faces)), 0, "<=")
    return sim, d


def _expect_stop(res: RowResult, sim, run: Callable[[], None], reasons=INSTABILITY_REASONS):
    """Run until the expected SolverError; check it is named and complete and the state is clean."""
    err = None
    try:
        run()
    except SolverError as e:
        err = e
    res.level, res.n_vertices = sim.scene.level, sim.mesh.n_vertices
    if err is None:
        res.outcome = f"ran to t = {sim.time:.4g} without stopping"
        res.flag("stopped with a named SolverError", False)
        return None
    res.outcome = f"{type(err).__name__} at step {err.step} (t = {err.time:.4g}): {err}"
    res.flag("stopped with a named SolverError", err.reason in reasons,
             note=None if err.reason in reasons else f"reason {err.reason!r} not in {sorted(reasons)}")
    diag = err.diagnostics
    complete = (err.step == sim.step_count and err.time == sim.time and
                {"volume", "area", "centroid"} <= set(diag) and
                all(np.isfinite(np.asarray(diag[k], dtype=float)).all() for k in ("area", "centroid")))
    res.flag("error has step, time, diagnostics of the kept state", complete)
    defects = state_defects(sim.vertices, sim.faces, euler=0 if sim.mesh.is_periodic else 2,
                            face_shifts=sim.mesh.face_shifts)
    res.add("defects of the state kept after the error", len(defects), 0, "<=",
            note="; ".join(defects) or None)
    try:
        with np.errstate(all="ignore"):
            v = sim.velocities
        nonfinite = _nonfinite_count(v)
    except SolverError as e:                      # a velocity that cannot be computed is reported, not NaN
        nonfinite = 0
        res.outcome += f"; reading velocities raises {type(e).__name__}"
    res.add("non-finite velocity entries of the kept state", nonfinite, 0, "<=")
    return err


# ----------------------------------------------------------------------------------------------
# solver rows
# ----------------------------------------------------------------------------------------------

def _migration(**changes):
    from solver.scene import preset
    return preset("migration", polarity=(0.0, 0.0, 1.0), **changes)


@register_row("mu0", "μ = 0 (no membrane viscosity), friction ξ = 0.5", "closed form")
def row_mu0(res):
    res.run = "migration preset, level 3, ALE, 20 τ; V = 2Γ₁/(ξR)"
    _migrate(res, _migration(eta_s=0.0, zeta_s=0.0), t_end=20.0)


@register_row("mu0-lagrangian", "μ = 0 with Lagrangian vertices and no remeshing", "named error")
def row_mu0_lagrangian(res):
    """Tangential vertex drift is undamped at μ = 0 (docs/theory/model.md §6); without remeshing the mesh
    degrades until the fixed dt exceeds its stability limit."""
    from solver.simulation import Simulation
    res.run = "migration preset, level 3, mesh_motion = lagrangian, up to 50 τ"
    sim = Simulation(_migration(mesh_motion="lagrangian"))
    _expect_stop(res, sim, lambda: sim.run(t_end=50.0))


@register_row("xi0-viscous", "ξ = 0 with viscosity η_s = ζ_s = 1 (gauge: no net force, no rotation)",
              "closed form")
def row_xi0_viscous(res):
    res.run = "migration preset, level 3, ALE, 1 τ; V = Γ₁R/(3ζ_s)"
    scene = _migration(xi=0.0, eta_s=1.0, zeta_s=1.0)
    sim, _ = _migrate(res, scene, t_end=1.0, expected=scene.gamma1 * scene.radius / (3.0 * scene.zeta_s))
    A, v = sim.vertex_areas, sim.velocities
    momentum = np.abs((A[:, None] * v).sum(axis=0)).max() / np.abs(A[:, None] * v).sum()
    res.add("|Σ A_i v_i| / Σ|A_i v_i| (gauge)", momentum, 1e-10, "<=")


@register_row("xi0-poiseuille", "ξ = 0 with viscosity: the A1 planar periodic patch", "closed form")
def row_xi0_poiseuille(res):
    from solver.scene import preset
    from solver.simulation import Simulation
    scene = preset("poiseuille")
    res.run = "poiseuille preset (12 × 24 regular lattice, η_s = 1, f = 0.01), 20 steps"
    sim = Simulation(scene)
    sim.step(20)
    res.level, res.n_vertices = "A1", sim.mesh.n_vertices
    res.outcome = f"ran {sim.step_count} steps of dt = {sim.dt:.4g}"
    v = sim.velocities
    expected = analytic.poiseuille_vmax(scene.body_force, scene.box[1], scene.eta_s)
    res.add("v_max", 0.5 * (v[:, 0].max() - v[:, 0].min()), expected, tolerance=1e-9)
    res.add("state defects", len(state_defects(sim.vertices, sim.faces, euler=0,
                                               face_shifts=sim.mesh.face_shifts)), 0, "<=")


@register_row("xi0-inviscid-rejected", "μ = ξ = 0 (ill-posed: the velocity is undetermined)", "rejected")
def row_xi0_inviscid(res):
    res.run = "Scene(xi=0, eta_s=0, zeta_s=0), and ξ = 0 with η_s = 0 < ζ_s"
    from solver.scene import Scene
    msgs = []
    for kw, name in (({"xi": 0.0}, "xi"), ({"xi": 0.0, "zeta_s": 1.0}, "eta_s")):
        try:
            Scene(**kw)
            msgs.append(None)
        except ValueError as e:
            msgs.append(str(e))
            res.flag(f"ValueError names Scene.{name} and what is allowed",
                     f"Scene.{name}" in str(e) and "llowed" in str(e), note=str(e))
    res.outcome = " | ".join(m if m is not None else "accepted" for m in msgs)
    if None in msgs:
        res.flag("every ill-posed combination is rejected", False)


@register_row("kappa0", "κ = 0 (no bending) with Γ > 0 everywhere", "closed form")
def row_kappa0(res):
    res.run = "migration preset, κ = 0, level 3, 20 τ"
    _migrate(res, _migration(kappa=0.0), t_end=20.0)


@register_row("gamma1-0.9", "Γ₁ = 0.9Γ₀ (front tension 0.1)", "closed form")
def row_gamma1_09(res):
    res.run = "migration preset, Γ₁ = 0.9, level 3, 50 τ"
    _migrate(res, _migration(gamma1=0.9), t_end=50.0)


@register_row("gamma1-1.2", "Γ₁ = 1.2Γ₀ (negative front tension −0.2, bending κ = 1)", "closed form")
def row_gamma1_12(res):
    res.run = "migration preset, Γ₁ = 1.2, level 3, 50 τ"
    _migrate(res, _migration(gamma1=1.2), t_end=50.0)


@register_row("gamma1-1.2-kappa0", "Γ₁ = 1.2Γ₀ with κ = 0: negative tension, nothing regularizes it",
              "named error")
def row_gamma1_12_kappa0(res):
    from solver.simulation import Simulation
    res.run = "migration preset, Γ₁ = 1.2, κ = 0, level 3, up to 50 τ"
    sim = Simulation(_migration(gamma1=1.2, kappa=0.0))
    _expect_stop(res, sim, lambda: sim.run(t_end=50.0))


@register_row("zeta-1000", "ζ_s = 1000 ≫ ξR²/6 (speed saturates)", "closed form")
def row_zeta_1000(res):
    res.run = "migration preset, η_s = 1, ζ_s = 1000, level 3, 20 τ; V → Γ₁R/(3ζ_s)"
    scene = _migration(eta_s=1.0, zeta_s=1000.0)
    _migrate(res, scene, t_end=20.0)
    closed = analytic.migration_speed(scene.gamma1, scene.xi, scene.radius, scene.zeta_s)
    res.add("closed form / saturation value Γ₁R/(3ζ_s)", closed, scene.gamma1 * scene.radius / (3 * scene.zeta_s),
            tolerance=0.01)


@register_row("level5-10242", "a 10242-vertex mesh (level 5)", "closed form")
def row_level5(res):
    from solver.simulation import Simulation
    res.run = "migration preset, level 5, 20 steps"
    scene = _migration(level=5)
    sim = Simulation(scene)
    res.level, res.n_vertices = 5, sim.mesh.n_vertices
    v0, c0 = sim.volume, sim.centroid.copy()
    sim.step(20)
    res.outcome = f"ran {sim.step_count} steps of dt = {sim.dt:.4g}"
    expected = analytic.migration_speed(scene.gamma1, scene.xi, scene.radius, scene.zeta_s)
    res.add("centroid speed along p̂", _speed_along(sim, c0, _polarity(scene)), expected, tolerance=1e-3)
    d = sim.diagnostics()
    res.add("|ΔV|/V over 20 steps", abs(sim.volume / v0 - 1), 1e-6, "<=")
    res.add("|net friction force| / area", np.abs(d["net_friction_force"]).max() / d["area"], 1e-12, "<=")
    res.add("state defects", len(state_defects(sim.vertices, sim.faces)), 0, "<=")


def _explicit_limit(scene) -> float:
    from solver.simulation import Simulation
    return Simulation(scene).dt_stability


@register_row("dt-0.5x", "explicit dt = 0.5 × the stability estimate", "closed form")
def row_dt_half(res):
    scene = _migration()
    limit = _explicit_limit(scene)
    res.run = f"migration preset, level 3, dt = 0.5 × {limit:.4g}, 50 τ"
    _migrate(res, scene.replace(dt=0.5 * limit), t_end=50.0)


@register_row("dt-2x", "explicit dt = 2 × the stability estimate", "named error")
def row_dt_double(res):
    from solver.stepping.integrate import StabilityWarning
    from solver.simulation import Simulation
    scene = _migration()
    limit = _explicit_limit(scene)
    res.run = f"migration preset, level 3, dt = 2 × {limit:.4g}, up to 50 τ"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sim = Simulation(scene.replace(dt=2.0 * limit))
    res.flag("StabilityWarning at construction", any(issubclass(w.category, StabilityWarning) for w in caught))
    _expect_stop(res, sim, lambda: sim.run(t_end=50.0))


def _shear_row(res, rate):
    from solver.scene import preset
    from solver.simulation import Simulation
    scene = preset("shear", shear_rate=rate)
    ca = rate * scene.xi * scene.radius ** 2 / scene.gamma0
    res.run = f"shear preset, q = {rate:g} (q ξR²/Γ₀ = {ca:g}, u_max/R ≈ {analytic.shear_deformation(rate, scene.xi, scene.radius, scene.gamma0, scene.kappa):.2g}), up to 100 τ"
    sim = Simulation(scene)
    _expect_stop(res, sim, lambda: sim.run(t_end=100.0), reasons=SHEAR_REASONS)


@register_row("shear-Ca-0.3", "simple shear q = 0.3/τ: large capillary number (strong stretching)",
              "named error")
def row_shear_03(res):
    _shear_row(res, 0.3)


@register_row("shear-Ca-1", "simple shear q = 1/τ (the paper's A2 rate)", "named error")
def row_shear_1(res):
    _shear_row(res, 1.0)


def _semi_implicit_row(res, factor):
    scene = _migration()
    limit = _explicit_limit(scene)
    res.run = f"migration preset, level 3, stepper = semi-implicit, dt = {factor:g} × {limit:.4g}, 50 τ"
    s = scene.replace(stepper="semi-implicit", dt=factor * limit)
    sim, d = _migrate(res, s, t_end=50.0)
    v = analytic.migration_speed(s.gamma1, s.xi, s.radius, s.zeta_s)
    # a translating sphere has max |v| = V (at the poles); a growing mode would raise it
    res.add("max |v| / V at the end", d["max_speed"] / v, 1.01, "<=")


@register_row("semi-implicit-2x", "semi-implicit stepper at 2 × the explicit limit", "closed form")
def row_semi_2x(res):
    _semi_implicit_row(res, 2.0)


@register_row("semi-implicit-10x", "semi-implicit stepper at 10 × the explicit limit", "closed form")
def row_semi_10x(res):
    _semi_implicit_row(res, 10.0)


# ----------------------------------------------------------------------------------------------
# runner and report
# ----------------------------------------------------------------------------------------------

def _allowed_rows() -> str:
    names = ", ".join(ROWS)
    if not any(r.needs == "cellenv" for r in ROWS.values()):
        names += " (the env and recording rows join once cellenv.extremes_rows is imported, as cellenv validate does)"
    return names


def run_row(name: str) -> RowResult:
    """Run one row; an unexpected exception is reported as a failing check, not raised."""
    if name not in ROWS:
        raise ValueError(f"unknown extremes row {name!r}: allowed are {_allowed_rows()}")
    row = ROWS[name]
    res = RowResult(row=name, regime=row.regime, run="", expected_outcome=row.expected, gap=KNOWN_GAPS.get(name))
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            row.fn(res)
    except Exception as e:                      # the row itself broke: report it as a failure
        res.outcome = f"row raised {type(e).__name__}: {e}"
        res.flag("row ran to its verdict", False, note=res.outcome)
    res.wall_s = time.perf_counter() - t0
    return res


def run_extremes(names=None) -> list[RowResult]:
    """Run the named rows (default: all of :data:`ROWS`, in order)."""
    names = list(ROWS) if not names else list(names)
    unknown = [n for n in names if n not in ROWS]
    if unknown:
        raise ValueError(f"unknown extremes row(s) {unknown}: allowed are {_allowed_rows()}")
    return [run_row(n) for n in names]


def _table_rows(res: RowResult) -> list[dict]:
    """``cellenv validate`` rows (the CaseResult row format) of one row result."""
    out = []
    for k, c in enumerate(res.checks):
        bound = c.kind in (">=", "<=")
        note = c.note
        if k == 0:
            note = "outcome: " + res.outcome + (f" | {note}" if note else "")
            if res.gap:
                note += f" | known gap: {res.gap}"
        out.append(dict(case=f"extremes:{res.row}", level=res.level, n_vertices=int(res.n_vertices),
                        quantity=c.quantity, simulated=c.measured, expected=c.expected, rel_error=c.error,
                        error_kind="bound" if bound else ("relative" if c.kind == "relative" else "absolute"),
                        bound=c.kind if bound else None, order=None,
                        tolerance=0.0 if c.kind in (">=", "<=", "flag") else c.tolerance, passed=c.passed,
                        note=note, regime=res.regime, run=res.run, expected_outcome=res.expected_outcome,
                        outcome=res.outcome, wall_s=round(res.wall_s, 3), known_gap=res.gap))
    return out


def case_extremes(levels=None, overrides=()):
    """The ``extremes`` validation case: every row of the matrix as CaseResult rows.

    ``overrides``: only ``rows=NAME[,NAME...]`` (select rows); mesh levels are fixed per row.
    """
    if levels:
        raise ValueError("the extremes case fixes the mesh level of each row: --level/--levels are not "
                         "allowed (select rows with --set rows=NAME,NAME)")
    names = []
    for o in overrides:
        key, _, val = o.partition("=")
        if key.strip() != "rows" or not val.strip():
            raise ValueError(f"--set {o!r} is invalid for the extremes case: allowed is rows=NAME[,NAME...] "
                             f"with NAME in {', '.join(ROWS)}")
        names.extend(v.strip() for v in val.split(",") if v.strip())
    results = run_extremes(names or None)
    case = CaseResult("extremes")
    for r in results:
        case.rows.extend(_table_rows(r))
    case.series["results"] = results
    return case


def markdown_table(results) -> str:
    """The report as a markdown table: row, regime, expected, measured, outcome, wall time."""
    lines = ["| row | regime | expected | measured | outcome | pass | wall [s] |",
             "|---|---|---|---|---|---|---|"]
    for r in results:
        verdict = "✓" if r.passed else ("✗ (known gap)" if r.gap else "✗")
        outcome = r.outcome.replace("|", "/")
        lines.append(f"| {r.row} | {r.regime} | {r.expected_outcome} | {r.measured_summary().replace('|', '/')} "
                     f"| {outcome} | {verdict} | {r.wall_s:.2f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    """``python -m solver.validation.extremes [--json] [ROW ...]``: the markdown table; exit 1 if a row fails."""
    import argparse
    import json
    p = argparse.ArgumentParser(prog="python -m solver.validation.extremes", description="run the extremes matrix")
    p.add_argument("rows", nargs="*", help=f"rows to run (default: all): {', '.join(ROWS)}")
    p.add_argument("--json", action="store_true", help="one JSON object per row")
    args = p.parse_args(argv)
    results = run_extremes(args.rows or None)
    if args.json:
        for r in results:
            print(json.dumps({"row": r.row, "regime": r.regime, "run": r.run, "expected": r.expected_outcome,
                              "outcome": r.outcome, "passed": r.passed, "wall_s": r.wall_s, "known_gap": r.gap,
                              "checks": [dict(quantity=c.quantity, measured=c.measured, expected=c.expected,
                                              kind=c.kind, tolerance=c.tolerance, passed=c.passed, note=c.note)
                                         for c in r.checks]}))
    else:
        print(markdown_table(results))
    return 0 if all(r.passed for r in results) else 1


if __name__ == "__main__":
    import sys
    sys.exit(main())
