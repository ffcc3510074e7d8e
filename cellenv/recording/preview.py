"""Which recorded frames get a 3D preview (mesh, colours, arrows, path, Foxglove scene).

The exact state and the scalar metrics are stored for every recorded frame; the 3D preview, which is
most of a writer's work (a 2562-vertex Foxglove scene is about 230 kB before compression), is drawn
for a frame when

* its topology changed (or it is the first frame), or
* its time is not after the last preview's (a state recorded again at the same time: the last valid
  state a failed run records after its error, which the viewer must show), or
* its index is a multiple of ``every`` **and** at least ``interval`` [τ] of simulated time passed
  since the last preview.

The default ``interval`` :data:`PREVIEW_INTERVAL` = 0.02 τ is far below what a viewer can show: a
cell migrating at 0.16 l/τ moves 0.003 l (3·10⁻⁴ R) in that time, and the viewer plays a 250 τ run
in 20 s (0.4 τ per displayed frame at 30 fps).  It previews every frame of an RL episode (0.2 τ per
action) and of a scripted run recorded every 10th step, and every 8th frame of a 2562-vertex
explicit run recorded every step (dt ≈ 0.0026 τ).  ``interval=0`` previews by ``every`` alone.
The recorder (which drops the velocities of non-preview frames when ``store_velocities=False``)
and the writer apply the same rule to the same times, so they agree frame by frame.
"""
from __future__ import annotations

import math
import numbers

#: simulated time [τ] between two previews at least (unless the topology changes)
PREVIEW_INTERVAL = 0.02


def checked_interval(value) -> float:
    """``value`` as a finite float >= 0, or a ValueError naming ``preview_interval``."""
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value) and value >= 0
    if not ok:
        raise ValueError(f"preview_interval {value!r} is invalid: allowed is a finite number of τ >= 0")
    return float(value)


class PreviewSchedule:
    """Decides frame by frame whether a recorded frame is previewed (see the module docstring)."""

    def __init__(self, every: int = 1, interval: float = PREVIEW_INTERVAL):
        self.every = max(int(every), 1)
        self.interval = float(interval)
        self.last_time: float | None = None

    def due(self, index: int, time: float, changed: bool) -> bool:
        """Whether frame ``index`` at ``time`` is previewed (no state changes)."""
        if changed or self.last_time is None or time <= self.last_time:
            return True
        return index % self.every == 0 and time - self.last_time >= self.interval

    def take(self, index: int, time: float, changed: bool) -> bool:
        """:meth:`due`, remembering ``time`` when it is."""
        due = self.due(index, time, changed)
        if due:
            self.last_time = float(time)
        return due
