"""The step sizes a run took, in bounded memory: a running summary plus the latest steps.

A long adaptive run takes millions of steps; keeping every (time, dt) pair grew without bound
(16 bytes a step in the array, ~100 in a Python list).  :class:`DtHistory` keeps the count, min,
max and sum of every dt ever taken (exact: the sum is accumulated in the order of the steps) and
the last ``limit`` (time, dt) pairs; ``limit=None`` keeps them all.
"""
from __future__ import annotations

import math

import numpy as np

#: steps kept by default (160 KiB of float64 pairs)
DEFAULT_LIMIT = 10_000


class DtHistory:
    """Running summary of every step size plus the latest ``limit`` (time [τ], dt [τ]) pairs."""

    def __init__(self, limit: int | None = DEFAULT_LIMIT):
        if limit is not None and (isinstance(limit, bool) or not isinstance(limit, (int, np.integer))
                                  or limit < 0):
            raise ValueError(f"dt_history_limit = {limit!r} is invalid: allowed is an integer >= 0 "
                             f"(steps kept) or None (keep every step)")
        self.limit = None if limit is None else int(limit)
        self._rows: list = []
        self.count = 0
        self.min = math.inf
        self.max = -math.inf
        self.sum = 0.0

    def append(self, time: float, dt: float) -> None:
        self.count += 1
        self.sum += dt
        if dt < self.min:
            self.min = dt
        if dt > self.max:
            self.max = dt
        if self.limit is None or self.limit > 0:
            self._rows.append((time, dt))
            if self.limit is not None and len(self._rows) >= 2 * self.limit:
                del self._rows[: len(self._rows) - self.limit]      # amortized O(1) a step

    def array(self) -> np.ndarray:
        """(k, 2) float64: (time at the start of the step, dt) of the latest k ≤ limit steps."""
        rows = self._rows if self.limit is None else self._rows[len(self._rows) - min(len(self._rows), self.limit):]
        return np.array(rows, dtype=np.float64).reshape(-1, 2)

    def summary(self) -> dict:
        """``count``, ``min``, ``max``, ``mean`` of every dt taken (None for min/max/mean before a step),
        and ``kept``, the number of (time, dt) pairs :meth:`array` holds."""
        n = self.count
        return {"count": n, "min": self.min if n else None, "max": self.max if n else None,
                "mean": self.sum / n if n else None, "kept": len(self.array())}

    # -- checkpoints ---------------------------------------------------------------------------
    def state(self) -> dict:
        """The summary's exact state (JSON-able); the pairs are saved as :meth:`array`."""
        n = self.count
        return {"limit": self.limit, "count": n, "min": self.min if n else None,
                "max": self.max if n else None, "sum": self.sum}

    @classmethod
    def from_state(cls, state: dict, rows: np.ndarray) -> "DtHistory":
        h = cls(state["limit"])
        h.count, h.sum = int(state["count"]), float(state["sum"])
        if h.count:
            h.min, h.max = float(state["min"]), float(state["max"])
        h._rows = [tuple(r) for r in np.asarray(rows, dtype=np.float64).reshape(-1, 2).tolist()]
        return h
