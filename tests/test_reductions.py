"""solver/physics/reductions.py: each fused pass gives exactly the value of the numpy expression it
replaces (the per-step checks and step sizes keep their bits), including the non-finite cases."""
import numpy as np
import pytest

from solver.physics.reductions import first_invalid, largest_norm2, largest_ratio


@pytest.mark.parametrize("seed", range(5))
def test_each_pass_equals_its_numpy_expression(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 3000))
    u = rng.standard_normal((n, 3)) * 10.0 ** rng.uniform(-6, 3)
    assert largest_norm2(u) == float(np.einsum("ij,ij->i", u, u).max())
    k = np.where(rng.random(n) < 0.3, rng.random(n) * 50, 0.0)
    zeta = rng.random(n) + 0.1
    assert largest_ratio(k, zeta) == float(np.where(k > 0, k / zeta, 0.0).max())
    assert largest_ratio(np.zeros(n), zeta) == 0.0
    a = rng.random(n)
    assert first_invalid(a, True) == -1
    for bad in (-1e-300, np.nan, np.inf, -np.inf):
        b = a.copy()
        i = int(rng.integers(n))
        b[i] = bad
        j = first_invalid(b, True)
        assert j == i and not (np.isfinite(b).all() and (b >= 0).all())
    b = a - 0.5                                  # negatives are allowed without ``nonnegative``
    assert first_invalid(b, False) == -1


def test_nan_propagates():
    u = np.ones((4, 3))
    u[2, 1] = np.nan
    assert np.isnan(largest_norm2(u))
    assert np.isnan(largest_ratio(np.array([1.0, 2.0]), np.array([1.0, np.nan])))
