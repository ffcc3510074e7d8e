"""Exception types raised by the solver.

Bad input raises ``ValueError`` subclasses (:class:`MeshError` for meshes, plain
``ValueError`` for scene parameters).  A numerical failure during a run raises a
:class:`SolverError` subclass that carries the step, the simulated time and a
snapshot of the diagnostics at the moment of failure, so that a caller (the
Gymnasium env, a recorder, a script) can report it instead of propagating NaN.
"""
from __future__ import annotations


class MeshError(ValueError):
    """A mesh passed in by a user is not a valid closed, oriented 2-manifold."""


class SolverError(RuntimeError):
    """A numerical failure detected during time stepping.

    Attributes
    ----------
    step : int
        Index of the step that failed (0-based count of completed steps).
    time : float
        Simulated time at the start of the failed step.
    reason : str
        Short machine-readable reason, e.g. ``"non_finite"``.
    diagnostics : dict
        Diagnostics of the last valid state (volume, area, max |v|, ...).
    """

    reason = "solver_failure"

    def __init__(self, message: str, *, step: int, time: float, diagnostics=None):
        self.step = int(step)
        self.time = float(time)
        if callable(diagnostics):              # built only when a failure is raised (hot loop)
            diagnostics = diagnostics()
        self.diagnostics = dict(diagnostics or {})
        super().__init__(f"{message} (step {self.step}, t = {self.time:.6g})")

    def as_dict(self) -> dict:
        """JSON-friendly description, used for ``info["failure"]`` in the env."""
        return {"reason": self.reason, "message": str(self), "step": self.step,
                "time": self.time, "diagnostics": self.diagnostics}


class NonFiniteError(SolverError):
    """Velocities or positions became NaN or infinite."""

    reason = "non_finite"


class InvertedFaceError(SolverError):
    """A face normal flipped during one step, or a face degenerated to zero area."""

    reason = "inverted_face"


class EnergyIncreaseError(SolverError):
    """The energy rose in a scene where it must decrease (uniform tension, no flow)."""

    reason = "energy_increase"


class OscillationError(SolverError):
    """Period-2 flicker: consecutive velocities point in opposite directions (dt too large)."""

    reason = "oscillation"


class VolumeCollapseError(SolverError):
    """The enclosed volume became non-positive or changed by more than 5 % in one step."""

    reason = "volume_jump"


class LinearSolveError(SolverError):
    """The sparse velocity solve did not converge."""

    reason = "linear_solve"


class RegulatorError(SolverError):
    """The regulator concentration became negative or non-finite (solver/physics/regulator.py)."""

    reason = "regulator"


class WallSqueezeError(SolverError):
    """Walls moving in time (Scene.wall_motion) press the membrane against a wall faster than it can get
    out of the way: a vertex came within :data:`solver.walls.motion.SQUEEZE_FRACTION` of the contact
    range of a wall while a wall moves (an impossible squeeze: a gap the cell cannot fit in, plates that
    meet, a wall driven through the cell).  The run stops at the last valid state, no vertex crossed.
    ``wall``, ``vertex``, ``gap`` (that vertex's distance [l]) and ``wall_gap`` (the smallest distance
    between two opposed parallel planes [l], None without such a pair) say where."""

    reason = "wall_squeeze"

    def __init__(self, message, *, step, time, diagnostics=None, wall=None, vertex=None, gap=None, wall_gap=None):
        self.wall, self.vertex, self.gap, self.wall_gap = wall, vertex, gap, wall_gap
        super().__init__(message, step=step, time=time, diagnostics=diagnostics)


class IllPosedWarning(UserWarning):
    """The scene's model has no continuum limit (short wavelengths grow without bound), so its result
    depends on the mesh: the regulator with friction only and Γ_a > ξD (docs/theory/regulator.md §2).
    Silence it with ``warnings.filterwarnings("ignore", category=solver.IllPosedWarning)``."""
