"""Fused reductions over per-vertex arrays (one numba pass each, no temporaries), for the per-step
checks of a run with terms.

* :func:`first_invalid` — the index of the first entry that is not finite or (``nonnegative``) is < 0,
  −1 when every entry is allowed: what ``np.isfinite(a).all() and (a >= 0).all()`` decides, with
  the entry to name in the error;
* :func:`largest_ratio` — max_i k_i/ζ_i over the entries with k_i > 0 (0 when there is none): the
  same divisions as ``np.where(k > 0, k / zeta, 0).max()``, and the same value (a maximum does not
  round), a NaN ratio giving NaN;
* :func:`largest_norm2` — max_i |u_i|² of an (N, 3) array, each |u_i|² summed as (x² + z²) + y²: the
  order in which ``np.einsum("ij,ij->i", u, u)`` sums (NumPy 2.4 pairs the products; checked bitwise
  on random arrays of every size and alignment), so the value is ``np.einsum(...).max()``'s; NaN if
  one is NaN.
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


@njit(cache=True)
def largest_norm2(u):
    """(N, 3) float64 → max_i (u_i0² + u_i2²) + u_i1² (0.0 for N = 0; NaN if one is NaN)."""
    m = 0.0
    for i in range(u.shape[0]):
        s = (u[i, 0] * u[i, 0] + u[i, 2] * u[i, 2]) + u[i, 1] * u[i, 1]
        if s != s:
            return s
        if s > m:
            m = s
    return m
