"""Fused checks over the per-vertex arrays the term sums return (one numba pass, no temporaries).

* :func:`first_invalid` — the index of the first entry that is not finite or (``nonnegative``) is < 0,
  −1 when every entry is allowed: what ``np.isfinite(a).all() and (a >= 0).all()`` decides, with
  the entry to name in the error;
* :func:`largest_ratio` — max_i k_i/ζ_i over the entries with k_i > 0 (0 when there is none): the
  same divisions as ``np.where(k > 0, k / zeta, 0).max()``, and the same value (a maximum does not
  round), a NaN ratio giving NaN.
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def first_invalid(a, nonnegative):
    """(N,) float64 → the first i with a_i not finite (or a_i < 0 when ``nonnegative``), else −1."""
    for i in range(a.shape[0]):
        x = a[i]
        if not np.isfinite(x) or (nonnegative and x < 0.0):
            return i
    return -1


@njit(cache=True)
def largest_ratio(k, zeta):
    """(N,), (N,) float64 → max over k_i > 0 of k_i/ζ_i (0.0 if no k_i > 0; NaN if a ratio is NaN)."""
    m = 0.0
    for i in range(k.shape[0]):
        if k[i] > 0.0:
            r = k[i] / zeta[i]
            if r != r:
                return r
            if r > m:
                m = r
    return m
