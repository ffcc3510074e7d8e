"""Closed-form algebra of symmetric 3×3 matrices, for use inside numba kernels."""
from __future__ import annotations

from numba import njit


@njit(cache=True, inline="always")
def sym3_cofactors(a00, a01, a02, a11, a12, a22):
    """Cofactors and determinant of the symmetric matrix [[a00,a01,a02],[a01,a11,a12],[a02,a12,a22]].

    Returns ``(c00, c01, c02, c11, c12, c22, det)``; the inverse is ``c / det`` (symmetric).
    """
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * c01 + a02 * c02
    return c00, c01, c02, c11, c12, c22, det
