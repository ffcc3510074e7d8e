"""Tension → colour: a 256-level viridis-like colormap with a range fixed per recording.

The range is fixed (from the configuration or the first frame) so that colours compare
across frames; values outside it saturate.
"""
from __future__ import annotations

import numpy as np

# a few anchor colours of matplotlib's "viridis", interpolated linearly
_ANCHORS = np.array([[0.267, 0.005, 0.329], [0.283, 0.141, 0.458], [0.254, 0.265, 0.530],
                     [0.207, 0.372, 0.553], [0.164, 0.471, 0.558], [0.128, 0.567, 0.551],
                     [0.135, 0.659, 0.518], [0.267, 0.749, 0.441], [0.478, 0.821, 0.318],
                     [0.741, 0.873, 0.150], [0.993, 0.906, 0.144]])
LEVELS = 256


def _table() -> np.ndarray:
    s = np.linspace(0.0, 1.0, LEVELS)
    k = np.linspace(0.0, 1.0, len(_ANCHORS))
    return np.stack([np.interp(s, k, _ANCHORS[:, c]) for c in range(3)], axis=1)


RGB = _table()                                                  # (256, 3) float in [0, 1]
RGBA32 = (np.round(RGB * 255).astype(np.uint32) @ np.array([1 << 24, 1 << 16, 1 << 8], np.uint32)
          + np.uint32(255)).astype(np.uint32)                  # 0xRRGGBBAA for rerun


class TensionColors:
    """Maps tension values to colormap levels 0..255 over ``[lo, hi]``."""

    def __init__(self, value_range: tuple[float, float] | None = None):
        self.range = None if value_range is None else self._checked(*value_range)

    @staticmethod
    def _checked(lo, hi):
        lo, hi = float(lo), float(hi)
        if not (np.isfinite(lo) and np.isfinite(hi)):
            lo, hi = 0.0, 1.0
        if hi <= lo:
            pad = max(abs(lo), 1.0) * 0.05
            lo, hi = lo - pad, hi + pad
        return lo, hi

    def levels(self, tension: np.ndarray) -> np.ndarray:
        if self.range is None:
            finite = tension[np.isfinite(tension)]
            self.range = self._checked(finite.min(), finite.max()) if finite.size else (0.0, 1.0)
        lo, hi = self.range
        s = (tension - lo) * ((LEVELS - 1) / (hi - lo))
        np.clip(s, 0, LEVELS - 1, out=s)
        s[~np.isfinite(s)] = 0
        return s.astype(np.intp)
