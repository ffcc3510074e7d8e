"""Action codecs: bounds, closed forms, validation."""
import math

import numpy as np
import pytest

import solver
from cellenv.envs.actions import (HarmonicsCodec, InvalidActionError, PatchesCodec, PolarityCodec, make_codec,
                             real_harmonic_index, real_harmonics)
from cellenv.envs.observations import fixed_directions, volume_centroid

CODECS = [("polarity", {}), ("harmonics", {}), ("harmonics", {"degree": 4}), ("patches", {}),
          ("patches", {"n_patches": 12, "width": 8.0})]


def _deformed_sphere(seed, level=3, amplitude=0.15):
    """A bumpy, off-centre closed surface (a stand-in for any cell shape)."""
    m = solver.icosphere(level, 10.0)
    u = m.vertices / np.linalg.norm(m.vertices, axis=1)[:, None]
    g = real_harmonics(u, 3) @ np.random.default_rng(seed).standard_normal(15)
    X = m.vertices * (1.0 + amplitude * g / np.abs(g).max())[:, None] + np.array([3.0, -2.0, 5.0])
    return X, m.faces


def _tension(field, X, F):
    out = np.empty(X.shape[0])
    field.evaluate(X, volume_centroid(X, F), out)
    return out


@pytest.mark.parametrize("name,opts", CODECS)
def test_action_space_is_a_float32_unit_box(name, opts):
    codec = make_codec(name, **opts)
    sp = codec.action_space
    assert sp.dtype == np.float32 and sp.shape == (codec.dim,)
    assert np.all(sp.low == -1) and np.all(sp.high == 1)


@pytest.mark.parametrize("name,opts", CODECS)
def test_decoded_tension_stays_within_the_documented_bound(name, opts):
    codec = make_codec(name, gamma0=1.0, max_delta=0.5, **opts)
    lo, hi = codec.bounds
    assert (lo, hi) == (0.5, 1.5)
    rng = np.random.default_rng(1)
    for seed in range(4):
        X, F = _deformed_sphere(seed)
        actions = [rng.uniform(-1, 1, codec.dim), np.ones(codec.dim), -np.ones(codec.dim),
                   rng.uniform(-5, 5, codec.dim)]                       # out of range: clipped
        for a in actions:
            g = _tension(codec.decode(a), X, F)
            assert np.all(g >= lo - 1e-12) and np.all(g <= hi + 1e-12)
            assert np.all(g > 0)


@pytest.mark.parametrize("name,opts", CODECS)
def test_zero_action_gives_uniform_gamma0(name, opts):
    codec = make_codec(name, gamma0=1.3, max_delta=0.4, **opts)
    field = codec.decode(np.zeros(codec.dim))
    assert field.is_uniform
    X, F = _deformed_sphere(0)
    np.testing.assert_array_equal(_tension(field, X, F), 1.3)


@pytest.mark.parametrize("name,opts", CODECS)
def test_invalid_actions_raise_a_clear_error(name, opts):
    codec = make_codec(name, **opts)
    bad = np.zeros(codec.dim)
    bad[0] = np.nan
    with pytest.raises(InvalidActionError, match="non-finite"):
        codec.decode(bad)
    with pytest.raises(InvalidActionError, match=r"shape \(%d,\)" % codec.dim):
        codec.decode(np.zeros(codec.dim + 1))
    with pytest.raises(InvalidActionError, match="numeric"):
        codec.decode("left")
    assert issubclass(InvalidActionError, ValueError)


def test_polarity_closed_form_and_norm_clipping():
    codec = PolarityCodec(gamma0=1.0, max_delta=0.5)
    X, F = _deformed_sphere(3)
    c = volume_centroid(X, F)
    rhat = (X - c) / np.linalg.norm(X - c, axis=1)[:, None]
    p = np.array([0.3, -0.2, 0.1])
    np.testing.assert_allclose(_tension(codec.decode(p), X, F), 1.0 - 0.5 * rhat @ p, rtol=0, atol=1e-14)
    # |p| > 1 is scaled back to the unit sphere (then Γ spans exactly Γ0 ± ΔΓ along p̂)
    big = np.array([1.0, 1.0, 1.0])
    np.testing.assert_allclose(_tension(codec.decode(big), X, F), 1.0 - 0.5 * rhat @ (big / math.sqrt(3)),
                               atol=1e-14)
    # same as the solver's own polarized field Γ0 − Γ1 p̂·r̂
    ref = np.empty(X.shape[0])
    solver.PolarizedTension(1.0, 0.5 * np.linalg.norm(p), p).evaluate(X, c, ref)
    np.testing.assert_allclose(_tension(codec.decode(p), X, F), ref, atol=1e-14)


def test_real_harmonics_closed_forms_and_bounds():
    u = fixed_directions(642)
    x, y, z = u.T
    Y = real_harmonics(u, 2)
    idx = {lm: i for i, lm in enumerate(real_harmonic_index(2))}
    s3 = math.sqrt(3.0)
    expected = {(1, -1): y, (1, 0): z, (1, 1): x, (2, -2): s3 * x * y, (2, -1): s3 * y * z,
                (2, 0): 0.5 * (3 * z * z - 1), (2, 1): s3 * x * z, (2, 2): 0.5 * s3 * (x * x - y * y)}
    for lm, ref in expected.items():
        np.testing.assert_allclose(Y[:, idx[lm]], ref, atol=1e-13, err_msg=str(lm))
    assert np.abs(real_harmonics(fixed_directions(2562), 6)).max() <= 1.0 + 1e-12


def test_real_harmonics_are_orthogonal_with_schmidt_norm():
    m = solver.icosphere(5, 1.0)
    X, F = m.vertices, m.faces
    # quadrature on the unit sphere: vertex areas of the (projected) icosphere
    areas = np.linalg.norm(np.cross(X[F[:, 1]] - X[F[:, 0]], X[F[:, 2]] - X[F[:, 0]]), axis=1) / 2
    w = np.zeros(X.shape[0])
    np.add.at(w, F.reshape(-1), np.repeat(areas / 3, 3))
    w *= 4 * np.pi / w.sum()
    u = X / np.linalg.norm(X, axis=1)[:, None]
    Y = real_harmonics(u, 4)
    gram = (Y * w[:, None]).T @ Y
    ls = np.array([l for l, _ in real_harmonic_index(4)])
    np.testing.assert_allclose(np.diag(gram), 4 * np.pi / (2 * ls + 1), rtol=2e-3)
    off = gram - np.diag(np.diag(gram))
    assert np.abs(off).max() < 2e-3


def test_harmonics_codec_dimension_and_validation():
    assert HarmonicsCodec(degree=1).dim == 3
    assert HarmonicsCodec(degree=3).dim == 15
    with pytest.raises(ValueError, match="degree"):
        HarmonicsCodec(degree=0)
    with pytest.raises(ValueError, match="degree"):
        make_codec("harmonics", degree=2.5)


def test_patches_codec_bump_is_largest_on_its_direction():
    codec = PatchesCodec()
    assert codec.dim == 6
    u = fixed_directions(2562)
    for k, d in enumerate(codec.directions):
        a = np.zeros(6)
        a[k] = 1.0
        g = _tension(codec.decode(a), u * 10.0, solver.icosphere(4, 10.0).faces)
        assert np.allclose(u[np.argmax(g)], d, atol=0.05)
    custom = PatchesCodec(directions=[[0, 0, 2.0], [1, 1, 0]])
    np.testing.assert_allclose(np.linalg.norm(custom.directions, axis=1), 1.0)
    with pytest.raises(ValueError, match="directions"):
        PatchesCodec(directions=[[0, 0, 0]])


def test_codec_options_are_validated():
    with pytest.raises(ValueError, match="max_delta"):
        make_codec("polarity", gamma0=1.0, max_delta=1.0)         # would allow zero tension
    with pytest.raises(ValueError, match="codec"):
        make_codec("vortex")
    with pytest.raises(ValueError, match="invalid options"):
        make_codec("polarity", degree=3)


@pytest.mark.parametrize("degree", [1, 2, 5])
def test_harmonic_field_kernel_matches_the_reference_harmonics(degree):
    codec = HarmonicsCodec(degree=degree, gamma0=1.0, max_delta=0.5)
    X, F = _deformed_sphere(degree)
    c = volume_centroid(X, F)
    u = (X - c) / np.linalg.norm(X - c, axis=1)[:, None]
    a = np.random.default_rng(degree).uniform(-1, 1, codec.dim) * 0.2
    f = real_harmonics(u, degree) @ a
    expected = 1.0 + 0.5 * f / max(1.0, np.abs(f).max())
    np.testing.assert_allclose(_tension(codec.decode(a), X, F), expected, rtol=0, atol=1e-13)


def test_patch_field_kernel_matches_the_formula():
    codec = PatchesCodec(n_patches=12, width=5.0)
    X, F = _deformed_sphere(7)
    c = volume_centroid(X, F)
    u = (X - c) / np.linalg.norm(X - c, axis=1)[:, None]
    a = np.random.default_rng(0).uniform(-1, 1, 12)
    f = np.exp(5.0 * (u @ codec.directions.T - 1.0)) @ a / codec._norm
    expected = 1.0 + 0.5 * f / max(1.0, np.abs(f).max())
    np.testing.assert_allclose(_tension(codec.decode(a), X, F), expected, rtol=0, atol=1e-13)
