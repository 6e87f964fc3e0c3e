"""Tangent-space encoding and Blender's decoding: B = s N x T, decode = normalize(x T + y B + z N)."""

import numpy as np
import pytest

from displaced_normals.core.tangent import (
    NEUTRAL_OBJECT,
    NEUTRAL_TANGENT,
    bitangents,
    from_colour,
    from_tangent_space,
    to_colour,
    to_tangent_space,
)

# the round trips are a 3x3 solve and a normalization on well-conditioned frames
ROUND_TRIP_TOL = 1e-12


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def random_frames(rng, k):
    """Non-orthogonal, non-unit frames (as interpolated MikkTSpace data are), signs +-1.
    T is kept at least ~25 degrees away from N so that the frames are well conditioned."""
    n = rng.normal(size=(k, 3)) * rng.uniform(0.5, 2.0, (k, 1))
    t = rng.normal(size=(k, 3))
    t -= 0.6 * np.einsum("ij,ij->i", unit(t), unit(n))[:, None] * unit(n) * np.linalg.norm(t, axis=1, keepdims=True)
    cosang = np.abs(np.einsum("ij,ij->i", unit(t), unit(n)))
    keep = cosang < 0.9
    signs = np.where(rng.random(k) < 0.5, -1.0, 1.0)
    return n[keep], t[keep] * rng.uniform(0.5, 2.0, (keep.sum(), 1)), signs[keep]


def blender_decode(ts, n, t, s):
    """Written out independently: normalize(x T + y (s N x T) + z N)."""
    b = s[:, None] * np.cross(n, t)
    v = ts[:, :1] * t + ts[:, 1:2] * b + ts[:, 2:] * n
    return unit(v)


def test_bitangent_sign():
    n = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    t = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    np.testing.assert_array_equal(bitangents(n, t, np.array([1.0, -1.0])), [[0, 1, 0], [0, -1, 0]])


def test_round_trip_object_to_tangent_to_object():
    rng = np.random.default_rng(1)
    n, t, s = random_frames(rng, 2000)
    assert len(n) > 1000 and (s > 0).any() and (s < 0).any()
    v = unit(rng.normal(size=(len(n), 3)))
    ts = to_tangent_space(v, n, t, s)
    np.testing.assert_allclose(np.linalg.norm(ts, axis=1), 1.0, atol=ROUND_TRIP_TOL)
    np.testing.assert_allclose(from_tangent_space(ts, n, t, s), v, atol=ROUND_TRIP_TOL)
    np.testing.assert_allclose(blender_decode(ts, n, t, s), v, atol=ROUND_TRIP_TOL)


def test_round_trip_tangent_to_object_to_tangent():
    rng = np.random.default_rng(2)
    n, t, s = random_frames(rng, 2000)
    ts = unit(rng.normal(size=(len(n), 3)))
    v = from_tangent_space(ts, n, t, s)
    np.testing.assert_allclose(v, blender_decode(ts, n, t, s), atol=ROUND_TRIP_TOL)
    np.testing.assert_allclose(to_tangent_space(v, n, t, s), ts, atol=ROUND_TRIP_TOL)


def test_sign_matters():
    """Flipping the bitangent sign flips the encoded y (for a frame with T, N orthogonal)."""
    rng = np.random.default_rng(3)
    k = 200
    n = unit(rng.normal(size=(k, 3)))
    t = unit(np.cross(n, rng.normal(size=(k, 3))))
    v = unit(rng.normal(size=(k, 3)))
    a = to_tangent_space(v, n, t, np.ones(k))
    b = to_tangent_space(v, n, t, -np.ones(k))
    np.testing.assert_allclose(b, a * [1, -1, 1], atol=ROUND_TRIP_TOL)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_orthonormal_frame_is_dot_products(sign):
    rng = np.random.default_rng(4)
    k = 300
    n = unit(rng.normal(size=(k, 3)))
    t = unit(np.cross(n, rng.normal(size=(k, 3))))
    b = sign * np.cross(n, t)
    v = unit(rng.normal(size=(k, 3)))
    ts = to_tangent_space(v, n, t, np.full(k, sign))
    expected = np.stack([np.einsum("ij,ij->i", v, t), np.einsum("ij,ij->i", v, b),
                         np.einsum("ij,ij->i", v, n)], axis=1)
    np.testing.assert_allclose(ts, expected, atol=ROUND_TRIP_TOL)


def test_identity_frame():
    v = unit(np.array([[0.3, -0.2, 0.9], [0.0, 0.0, 1.0]]))
    n = np.array([[0.0, 0.0, 1.0]] * 2)
    t = np.array([[1.0, 0.0, 0.0]] * 2)
    np.testing.assert_allclose(to_tangent_space(v, n, t, np.ones(2)), v, atol=ROUND_TRIP_TOL)


def test_degenerate_frames_give_straight_up():
    v = unit(np.array([[0.3, 0.4, 0.5]] * 4))
    n = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [1.0, 2.0, 3.0]])
    t = np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 4.0, 6.0]])
    ts = to_tangent_space(v, n, t, np.ones(4))
    np.testing.assert_array_equal(ts, np.tile([0.0, 0.0, 1.0], (4, 1)))


def test_colours():
    v = np.array([[-1.0, 0.0, 1.0], [0.6, -0.8, 0.0]])
    c = to_colour(v)
    np.testing.assert_allclose(c, [[0.0, 0.5, 1.0], [0.8, 0.1, 0.5]], atol=1e-15)
    np.testing.assert_allclose(from_colour(c), v, atol=1e-15)
    np.testing.assert_array_equal(NEUTRAL_TANGENT, to_colour(np.array([0.0, 0.0, 1.0])))
    np.testing.assert_array_equal(NEUTRAL_OBJECT, to_colour(np.zeros(3)))
