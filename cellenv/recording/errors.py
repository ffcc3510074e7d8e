"""Errors raised by the recorders and loaders."""
from __future__ import annotations


class RecordingError(RuntimeError):
    """The recorder could not write (the background writer failed, or it was used after close)."""


class RecordingFormatError(ValueError):
    """A file is not a readable cellenv recording: foreign, truncated or corrupt.

    The message always starts with the file's path.
    """

    def __init__(self, path, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class NonFiniteFrameError(ValueError):
    """A frame given to a recorder holds NaN or inf: it is refused, nothing of it is written.

    ``field`` names the offending input (``"tension"``, ``"diagnostics['energy']"``, ...),
    ``step`` and ``time`` the frame.  :meth:`as_failure` describes it like
    ``SolverError.as_dict()`` (reason ``"non_finite"``), so that a run can store it as its failure.
    """

    reason = "non_finite"

    def __init__(self, field: str, step, time, detail: str):
        self.field = field
        self.step = step
        self.time = time
        super().__init__(f"the frame at step {step} (t = {time:.6g}) has non-finite {field}: {detail}; "
                         f"it is not recorded (allowed are finite numbers only; None marks an undefined "
                         f"diagnostic)")

    def as_failure(self) -> dict:
        return {"reason": self.reason, "message": str(self), "step": self.step, "time": self.time,
                "field": self.field, "diagnostics": {}, "source": "recorder"}
