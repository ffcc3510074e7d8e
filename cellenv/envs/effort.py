"""The action effort of a tension field: the mean square of its deviation from the rest tension."""
from __future__ import annotations

from numba import njit


@njit(cache=True)
def mean_square_deviation(values, center, scale):
    """mean_i ((values_i − center) / scale)² of a (N,) float64 array (0.0 for N = 0), one pass."""
    n = values.shape[0]
    s = 0.0
    for i in range(n):
        r = (values[i] - center) / scale
        s += r * r
    return s / n if n > 0 else 0.0
