"""Blender's noise (core.noise): its two implementations against each other, its gradient
against differences, its smoothness across the lattice's cells, and noise() in the expression
language. Blender's own Noise Texture is the reference in tests/blender/test_node_twin.py."""

import numpy as np
import pytest

from displaced_normals.core import noise as N
from displaced_normals.core.expression import compile_expression

SETTINGS = [(5.0, 2.0, 0.5, 2.0, 0.0), (8.0, 0.0, 0.5, 2.0, 0.0), (3.3, 2.5, 0.7, 2.2, 0.0),
            (2.0, 4.2, 0.4, 1.7, 0.0), (5.0, 2.0, 0.5, 2.0, 1.3), (1.1, 6.5, 0.6, 2.5, 0.4),
            (4.0, 1.0, 1.3, 2.0, 0.0), (4.0, 17.0, 0.5, 2.0, 0.0), (4.0, -1.0, -0.5, 2.0, 0.0)]


def points(k=400, seed=0, spread=3.0):
    return np.random.default_rng(seed).uniform(-spread, spread, (k, 3))


@pytest.mark.parametrize("settings", SETTINGS)
def test_the_numpy_twin_gives_the_scalar_code(settings):
    P = points()
    value, gradient = N.noise_gradient(*P.T, *settings)
    scalar = np.array([N.scalar_noise(*p, *settings) for p in P])
    # the same operations in the same order: the same numbers
    np.testing.assert_array_equal(value, scalar[:, 0])
    np.testing.assert_array_equal(np.array(gradient).T, scalar[:, 1:])


@pytest.mark.parametrize("settings", SETTINGS)
def test_the_gradient_is_the_values_derivative(settings):
    """Central differences of the values, a ten-thousandth of the finest octave's cell, against the
    exact gradient."""
    P = points(200, seed=1)
    _, gradient = N.noise_gradient(*P.T, *settings)
    scale, detail, _, lacunarity, _ = settings
    h = 1e-4 / (scale * lacunarity ** np.ceil(min(max(detail, 0.0), N.MAX_DETAIL)))
    for axis in range(3):
        step = np.zeros(3)
        step[axis] = h
        diff = (N.noise(*(P + step).T, *settings) - N.noise(*(P - step).T, *settings)) / (2 * h)
        np.testing.assert_allclose(gradient[axis], diff, rtol=0, atol=1e-5 * max(1.0, np.abs(diff).max()))


def test_values_and_gradient_are_continuous_across_the_cells():
    """On either side of a lattice face (x * scale an integer) the value and gradient agree: the
    fade's derivatives vanish there, so the noise is smooth where its cells meet."""
    rng = np.random.default_rng(2)
    k, scale = 300, 4.0
    face = rng.integers(-12, 12, k) / scale
    P = np.column_stack([face, rng.uniform(-2, 2, k), rng.uniform(-2, 2, k)])
    eps = np.array([1e-9, 0.0, 0.0])
    for settings in ((scale, 0.0, 0.5, 2.0, 0.0), (scale, 3.0, 0.5, 2.0, 0.0)):
        below, g_below = N.noise_gradient(*(P - eps).T, *settings)
        above, g_above = N.noise_gradient(*(P + eps).T, *settings)
        np.testing.assert_allclose(below, above, atol=1e-7)
        np.testing.assert_allclose(np.array(g_below), np.array(g_above), atol=1e-5)


def test_the_values_range_and_vary():
    """The normalized fBM stays within [0, 1], near 0.5 on average, and is not constant."""
    value = N.noise(*points(20000, seed=3, spread=10.0).T, 5.0, 2.0, 0.5, 2.0, 0.0)
    assert 0.0 <= value.min() and value.max() <= 1.0
    assert abs(value.mean() - 0.5) < 0.02
    assert value.std() > 0.05


def test_the_distortion_offsets_are_blenders():
    """Blender's random_float3_offset(0, 1, 2): every offset within [100, 200]."""
    assert N.OFFSETS.shape == (3, 3)
    assert ((100.0 <= N.OFFSETS) & (N.OFFSETS <= 200.0)).all()
    assert len(np.unique(N.OFFSETS)) == 9


def test_noise_expressions_have_first_derivatives_and_no_second_ones():
    """noise() gives exact first derivatives (its gradient, chained), and an expression that
    calls it offers no second derivatives (a curvature map is then differenced)."""
    from displaced_normals.core.displacement import SurfaceDirection, SurfacePoints
    from displaced_normals.core.smooth_curvature import has_second_derivatives
    e = compile_expression("0.1 * noise(Px * 2, Py + u, Pz, 3, 2.5)")
    assert not has_second_derivatives(e) and e.second_source is None
    rng = np.random.default_rng(4)
    k = 500
    P, Nn, uv = rng.normal(size=(k, 3)), rng.normal(size=(k, 3)), rng.random((k, 2))
    pts = SurfacePoints(np.zeros(k, np.intp), np.zeros((k, 3)), P, Nn, uv)
    d = SurfaceDirection(rng.normal(size=(k, 3)), rng.normal(size=(k, 3)), rng.normal(size=(k, 2)), np.zeros((k, 3)))
    values, rates = e.derivatives(pts, [d])
    h = 1e-6
    moved = [SurfacePoints(pts.triangle, pts.barycentric, P + s * h * d.position, Nn + s * h * d.normal,
                           uv + s * h * d.uv) for s in (1, -1)]
    diff = (e(moved[0]) - e(moved[1])) / (2 * h)
    np.testing.assert_allclose(values, e(pts), atol=1e-15)
    np.testing.assert_allclose(rates[0], diff, atol=1e-6)


@pytest.mark.parametrize("settings", SETTINGS)
def test_the_kernels_noise_of_fixed_settings_is_the_scalar_code(settings):
    """fbm_source (the compiled kernels' noise, its settings written in and its octaves
    unrolled) run as plain Python gives the general scalar code's numbers, bit for bit."""
    import math
    namespace = {"np": np, "math": math}
    exec(N.SCALAR_SOURCE, namespace)  # noqa: S102 - core.noise's own source
    exec(N.fbm_source("fixed", *settings), namespace)  # noqa: S102
    for p in points(150, seed=5):
        assert namespace["fixed"](*p) == namespace["_noise_fbm"](*p, *map(float, settings))
