"""Per-vertex values → colours: matplotlib's colormap tables over a range fixed per recording.

The same tables colour the rerun mesh, the Foxglove mesh and the env's ``render()`` image:

* tension Γ: the diverging ``RdBu_r`` (blue low, white at Γ₀, red high) over a range centred on
  Γ₀ — the codec's bounds for an RL episode, Γ₀ ± Γ₁ of the scene for a scripted run (widened to
  the first frame's largest |Γ − Γ₀| when a custom tension field exceeds it);
* the regulator concentration (when a frame carries one): the sequential ``viridis`` over
  [0, the first frame's largest value].

The range never follows the data after the first frame, so colours compare across frames;
values outside it saturate at the end colours.
"""
from __future__ import annotations

import functools

import numpy as np

LEVELS = 256
TENSION_MAP = "RdBu_r"
REGULATOR_MAP = "viridis"
COLOR_BY = ("tension", "regulator")


@functools.lru_cache(maxsize=None)
def table(name: str) -> np.ndarray:
    """matplotlib colormap ``name`` sampled at 256 levels: (256, 3) float64 in [0, 1] (read-only)."""
    from matplotlib import colormaps
    rgb = np.ascontiguousarray(colormaps[name].resampled(LEVELS)(np.arange(LEVELS))[:, :3], dtype=np.float64)
    rgb.setflags(write=False)
    return rgb


@functools.lru_cache(maxsize=None)
def rgba32(name: str) -> np.ndarray:
    """The table of ``name`` packed as 0xRRGGBBAA uint32 (rerun's colour format), (256,)."""
    c = np.round(table(name) * 255).astype(np.uint32)
    out = (c[:, 0] << 24) | (c[:, 1] << 16) | (c[:, 2] << 8) | np.uint32(255)
    out.setflags(write=False)
    return out


def checked_range(name: str, value_range) -> tuple[float, float]:
    """``value_range`` as finite floats (lo, hi) with lo < hi, or a ValueError naming ``name``."""
    try:
        lo, hi = (float(v) for v in value_range)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {value_range!r} is invalid: allowed is (lo, hi), two finite numbers "
                         f"with lo < hi") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
        raise ValueError(f"{name} = {value_range!r} is invalid: allowed is (lo, hi), two finite numbers "
                         f"with lo < hi")
    return lo, hi


def scene_tension_range(scene: dict | None, first_tension: np.ndarray | None) -> tuple[float, float]:
    """A range centred on the scene's Γ₀: Γ₀ ± max(Γ₁ (or the regulator's gain Γ_a), the first
    frame's largest |Γ − Γ₀|, 0.05 |Γ₀|) (without a scene: centred on the first frame's mean)."""
    scene = scene or {}
    g = None if first_tension is None else np.asarray(first_tension, dtype=float)
    g = None if g is None or not g.size or not np.isfinite(g).all() else g
    g0 = scene.get("gamma0")
    g0 = float(g0) if isinstance(g0, (int, float)) and np.isfinite(g0) else (float(g.mean()) if g is not None else 1.0)
    half = abs(float(scene.get("gamma1") or 0.0))
    if scene.get("regulator"):                       # Γ = Γ₀ + Γ_a tanh(c − 1) reaches Γ₀ ± Γ_a
        half = max(half, abs(float(scene.get("regulator_gain") or 0.0)))
    if g is not None:
        half = max(half, float(np.abs(g - g0).max()))
    half = max(half, 0.05 * abs(g0), 1e-12)
    return g0 - half, g0 + half


#: colour range of the regulator c: c − 1 ∈ [−1, 2] is where Γ₀ + Γ_a tanh(c − 1) still changes
#: (a first frame, c = 1 plus 1 % noise, would give a range every later frame saturates)
REGULATOR_RANGE = (0.0, 3.0)


class ColorScale:
    """Maps values to colormap levels 0..255 over a fixed ``[lo, hi]`` of colormap ``cmap``."""

    def __init__(self, value_range: tuple[float, float], cmap: str = TENSION_MAP):
        self.range = checked_range("value_range", value_range)
        self.cmap = cmap
        self.rgb = table(cmap)
        self.rgba32 = rgba32(cmap)

    def levels(self, values: np.ndarray) -> np.ndarray:
        """(N,) intp levels; NaN maps to level 0, values outside the range to the end levels."""
        lo, hi = self.range
        s = (np.asarray(values, dtype=float) - lo) * ((LEVELS - 1) / (hi - lo)) + 0.5
        np.clip(s, 0, LEVELS - 1, out=s)
        s[~np.isfinite(s)] = 0
        return s.astype(np.intp)
