"""Sub-samples per texel and per-vertex bitangents.

Sub-samples: ``samples = n*n`` is a square grid of n x n points in each texel, and their fans
use neighbours at the sub-sample spacing, exactly as a bake n times as large box-filtered n x n
would (checked to float precision); the map holds the normalized average of the covered
sub-samples and the coverage its covered fraction. Against the texel-footprint average (a bake
12 times as large, box-filtered) 9 samples come at least 5x closer than one.

Per-vertex bitangents: the map decodes, with the corner bitangents sign * cross(N, T)
interpolated like N and T (Unity's built-in pipeline, xNormal), to the object-space bake.
"""

import numpy as np
import pytest

from displaced_normals.core.displacement import PointFunction
from displaced_normals.core.errors import SettingsError
from displaced_normals.core.pipeline import BakeSettings, bake
from displaced_normals.core.settings import SAMPLE_COUNTS

from analytic import plane_mesh, sphere_mesh, texel_centres
from helpers import angle_deg, decode_colours

# the numpy path, whatever ran before (conftest.bake_path; tests/core/test_accel.py compares the compiled
# one with it)
pytestmark = pytest.mark.bake_path("numpy")

SIZE = 48
# detail of about four texels per wave: one sample per texel aliases (about 3.6 degrees mean
# from the footprint average); the error of n x n samples falls about as 1 / n**2 (near the
# map's Nyquist frequency, 2.5 texels per wave, 9 samples gain 5x, not 8x)
WAVES = PointFunction(lambda P, N, u, v: 0.003 * np.sin(2 * np.pi * 12.3 * u) * np.sin(2 * np.pi * 9.7 * v))
# named tolerances
SAME_AS_LARGER_BAKE_DEG = 1e-3
DECODE_DEG = 0.01
MIN_GAIN = 5.0


def footprint_average(colours, n):
    """Box-filter a map n x n: the normalized average of each block's unit vectors, as colours."""
    v = decode_colours(colours)
    h, w = v.shape[0] // n, v.shape[1] // n
    s = v.reshape(h, n, w, n, 3).sum(axis=(1, 3))
    return s / np.linalg.norm(s, axis=-1, keepdims=True) * 0.5 + 0.5


def plane_bake(size, **kw):
    settings = dict(width=size, height=size, space="OBJECT", margin=0)
    settings.update(kw)
    return bake(plane_mesh(6), WAVES, BakeSettings(**settings))


def test_samples_are_a_larger_bake_box_filtered():
    for n in (2, 3):
        sampled = plane_bake(SIZE, samples=n * n)
        larger = plane_bake(SIZE * n)
        expected = footprint_average(larger.maps["displaced_normal"], n)
        err = angle_deg(decode_colours(sampled.maps["displaced_normal"]), decode_colours(expected))
        assert err.max() < SAME_AS_LARGER_BAKE_DEG, (n, err.max())


@pytest.mark.bake_path("numba")  # the reference: a bake of 576 x 576 texels, which loads the kernels
def test_samples_come_closer_to_the_footprint_average():
    reference = footprint_average(plane_bake(SIZE * 12).maps["displaced_normal"], 12)
    errors = {}
    for samples in (1, 4, 9, 16):
        got = plane_bake(SIZE, samples=samples).maps["displaced_normal"]
        err = angle_deg(decode_colours(got), decode_colours(reference))[2:-2, 2:-2]
        errors[samples] = (err.mean(), np.percentile(err, 99))
        print(f"samples {samples:2d}: {errors[samples][0]:.3f} mean, {errors[samples][1]:.3f} p99 degrees "
              "from the footprint average")
    (mean1, p99_1), (mean9, p99_9) = errors[1], errors[9]
    assert mean1 > 1.0  # the one-sample map really aliases
    assert mean1 / mean9 >= MIN_GAIN and p99_1 / p99_9 >= MIN_GAIN, errors


def triangle_soup():
    """One triangle over the lower-left half of the UV square (its hypotenuse cuts texels)."""
    from displaced_normals.core.soup import TriangleSoup
    pos = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]]], dtype=float)
    return TriangleSoup(pos, np.broadcast_to([0.0, 0.0, 1.0], pos.shape), pos[..., :2].copy())


def test_coverage_is_the_covered_fraction_of_the_sub_samples():
    s = dict(space="OBJECT", margin=0)
    sampled = bake(triangle_soup(), WAVES, BakeSettings(width=16, height=16, samples=16, **s))
    larger = bake(triangle_soup(), WAVES, BakeSettings(width=64, height=64, **s))
    expected = larger.coverage.reshape(16, 4, 16, 4).mean(axis=(1, 3))
    np.testing.assert_array_equal(sampled.fraction, expected.astype(np.float32))
    assert ((sampled.fraction > 0) & (sampled.fraction < 1)).sum() >= 16  # the diagonal
    np.testing.assert_array_equal(sampled.coverage, expected > 0)
    np.testing.assert_array_equal(sampled.coverage_values, sampled.fraction)
    single = bake(triangle_soup(), WAVES, BakeSettings(width=16, height=16, **s))
    assert single.fraction is None and single.coverage_values.dtype == np.float32


@pytest.mark.parametrize("samples", [4, 9])
def test_samples_give_identical_maps_across_threads_and_tiles(samples):
    soup = sphere_mesh(24, 12)
    maps = []
    for threads, tile in ((1, 4096), (2, 16), (3, 40)):
        r = bake(soup, WAVES, BakeSettings(width=64, height=32, space="TANGENT", margin=3, maps="ALL", blur=1,
                                           samples=samples, threads=threads, tile=tile))
        maps.append((r.maps, r.fraction))
    for other, fraction in maps[1:]:
        np.testing.assert_array_equal(fraction, maps[0][1])
        for name in other:
            np.testing.assert_array_equal(other[name], maps[0][0][name], err_msg=name)


@pytest.mark.bake_path("numpy", baked=False)
def test_sample_counts_other_than_squares_are_refused():
    for bad in (2, 3, 8, 81, 0):
        with pytest.raises(SettingsError, match="samples must be one of 1, 4, 9"):
            BakeSettings(samples=bad).validate()
    for good in SAMPLE_COUNTS:
        BakeSettings(samples=good).validate()


# --------------------------------------------------------------------------- bitangents

def corner_frame_at_texels(soup, width, height):
    """Independent of the rasterizer: for every texel centre inside a triangle (brute force over
    all triangles), the interpolated corner normal, tangent, per-corner bitangent and sign."""
    u, v = texel_centres(width, height)
    p = np.stack([u.ravel(), v.ravel()], axis=1)
    a, b, c = soup.uvs[:, 0], soup.uvs[:, 1], soup.uvs[:, 2]
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    d = p[:, None, :] - a[None]
    w1 = (d[..., 0] * (c[:, 1] - a[:, 1]) - d[..., 1] * (c[:, 0] - a[:, 0])) / det
    w2 = ((b[:, 0] - a[:, 0]) * d[..., 1] - (b[:, 1] - a[:, 1]) * d[..., 0]) / det
    w0 = 1 - w1 - w2
    inside = (w0 > 1e-9) & (w1 > 1e-9) & (w2 > 1e-9)  # strictly inside: no edge ties
    texel, tri = np.nonzero(inside)
    weights = np.stack([w0[texel, tri], w1[texel, tri], w2[texel, tri]], axis=1)
    corner_b = np.sign(soup.tangents[..., 3:]) * np.cross(soup.normals, soup.tangents[..., :3])

    def interp(corners):
        return np.einsum("kj,kjc->kc", weights, corners[tri])
    return texel, interp(soup.normals), interp(soup.tangents[..., :3]), interp(corner_b), \
        np.sign(soup.tangents[tri, 0, 3])


def decode(ts, n, t, b):
    v = ts[:, 0:1] * t + ts[:, 1:2] * b + ts[:, 2:3] * n
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_per_vertex_bitangents_decode_to_the_object_space_bake():
    soup = sphere_mesh(8, 4)  # coarse: interpolated cross products differ from crosses of interpolations
    w, h = 64, 32
    s = dict(width=w, height=h, margin=0)
    obj = decode_colours(bake(soup, WAVES, BakeSettings(space="OBJECT", **s)).maps["displaced_normal"])
    texel, n, t, b_vertex, sign = corner_frame_at_texels(soup, w, h)
    b_pixel = sign[:, None] * np.cross(n, t)
    expected = obj.reshape(-1, 3)[texel]
    decoded = {}
    for mode in ("VERTEX", "PIXEL"):
        ts = decode_colours(bake(soup, WAVES, BakeSettings(space="TANGENT", bitangent=mode, **s))
                            .maps["displaced_normal"]).reshape(-1, 3)[texel]
        decoded[mode] = {"VERTEX": decode(ts, n, t, b_vertex), "PIXEL": decode(ts, n, t, b_pixel)}
    assert angle_deg(decoded["VERTEX"]["VERTEX"], expected).max() < DECODE_DEG
    assert angle_deg(decoded["PIXEL"]["PIXEL"], expected).max() < DECODE_DEG
    # and the choice matters: decoded the other way, the map is off
    assert angle_deg(decoded["VERTEX"]["PIXEL"], expected).max() > 20 * DECODE_DEG
