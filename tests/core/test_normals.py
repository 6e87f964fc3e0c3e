"""Figure 1 fan kernel, position blur and step 4 of the paper, against exact references."""

import numpy as np
import pytest

from displaced_normals.core.normals import blur_positions, displaced_normals, fan_normals, normalize

# A plane is reproduced by any fan: every fan triangle of an affine position map has the
# normal of the plane (see test_plane_is_exact_for_any_fan), so only rounding remains.
PLANE_TOL = 1e-12
UNIT_TOL = 1e-15


def affine_map(h, w, linear, origin=(0.0, 0.0, 0.0)):
    """positions[y, x] = origin + linear @ (x, y): a plane, possibly sheared, in 3D."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    return np.asarray(origin) + np.stack([x, y], -1) @ np.asarray(linear, dtype=np.float64).T


def plane_normal(linear):
    n = np.cross(linear[:, 0], linear[:, 1])
    return n / np.linalg.norm(n)


def blob_mask(h, w, rng, holes=True):
    """A ragged island: a disc with random bites, so edge texels have all kinds of fans."""
    y, x = np.mgrid[0:h, 0:w]
    r = np.hypot(x - w / 2 + 0.3, y - h / 2 - 0.2)
    mask = r < min(h, w) * 0.42
    if holes:
        mask &= rng.random((h, w)) > 0.12
    return mask


def fallback_for(h, w):
    fb = np.zeros((h, w, 3))
    fb[..., 0] = 1.0  # +x: easy to tell from any plane normal used below
    return fb


# --------------------------------------------------------------------------- fan kernel

@pytest.mark.parametrize("a,b", [(0.0, 0.0), (0.7, -0.3), (-2.5, 4.0)])
def test_height_plane_interior_and_edges(a, b):
    """z = a x + b y on a grid with texel spacing d: the exact normal normalize(-a, -b, 1)
    at every covered texel, interior, map edge and island edge alike."""
    h, w, d = 24, 30, 0.05
    rng = np.random.default_rng(1)
    y, x = np.mgrid[0:h, 0:w] * d
    positions = np.stack([x, y, a * x + b * y + 0.3], -1)
    exact = np.array([-a, -b, 1.0]) / np.sqrt(a * a + b * b + 1)
    for covered in (np.ones((h, w), dtype=bool), blob_mask(h, w, rng)):
        normals, valid = fan_normals(positions, covered, np.ones((h, w)), fallback_for(h, w))
        edge = covered & ~valid
        # every covered texel with two adjacent covered neighbours has a valid fan
        assert valid[covered].mean() > 0.9
        np.testing.assert_allclose(normals[valid], np.broadcast_to(exact, normals[valid].shape), atol=PLANE_TOL)
        assert (normals[~covered] == 0).all()
        np.testing.assert_array_equal(normals[edge], fallback_for(h, w)[edge])
        if covered.all():  # the map's own border rows/columns are among the exact ones
            assert valid[0].all() and valid[-1].all() and valid[:, 0].all() and valid[:, -1].all()


def test_plane_is_exact_for_any_fan():
    """Random sheared, rotated planes and random coverage: every valid fan is exact."""
    rng = np.random.default_rng(2)
    h, w = 20, 20
    for _ in range(10):
        linear = rng.normal(size=(3, 2))
        positions = affine_map(h, w, linear, rng.normal(size=3))
        covered = rng.random((h, w)) < rng.uniform(0.3, 0.95)
        normals, valid = fan_normals(positions, covered, np.ones((h, w)), fallback_for(h, w))
        assert valid.sum() > 20
        np.testing.assert_allclose(normals[valid], np.broadcast_to(plane_normal(linear), (valid.sum(), 3)),
                                   atol=PLANE_TOL)


def fan_reference(positions, covered, winding):
    """The Figure 1 formula written out texel by texel, for comparison (unnormalized sum)."""
    h, w = covered.shape
    ring = [(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)]
    out = np.zeros((h, w, 3))
    for yy in range(h):
        for xx in range(w):
            if not covered[yy, xx]:
                continue
            c = positions[yy, xx]
            total = np.zeros(3)
            for i in range(8):
                (dx0, dy0), (dx1, dy1) = ring[i], ring[(i + 1) % 8]
                y0, x0, y1, x1 = yy + dy0, xx + dx0, yy + dy1, xx + dx1
                if not (0 <= y0 < h and 0 <= x0 < w and 0 <= y1 < h and 0 <= x1 < w):
                    continue
                if covered[y0, x0] and covered[y1, x1]:
                    total += np.cross(positions[y0, x0] - c, positions[y1, x1] - c)
            out[yy, xx] = total * winding[yy, xx]
    return out


def test_curved_surface_matches_figure_1_formula():
    """On a curved surface the kernel is the area-weighted fan sum of Figure 1, one-sided
    fans at the edges included (the geometry of the neighbour ring is checked, not only planes)."""
    rng = np.random.default_rng(3)
    h, w = 14, 17
    y, x = np.mgrid[0:h, 0:w] * 0.1
    positions = np.stack([x + 0.05 * np.sin(3 * y), y, np.sin(2 * x) * np.cos(3 * y)], -1)
    covered = blob_mask(h, w, rng)
    winding = np.where(rng.random((h, w)) < 0.5, 1.0, -1.0)
    normals, valid = fan_normals(positions, covered, winding, fallback_for(h, w))
    ref = fan_reference(positions, covered, winding)
    length = np.linalg.norm(ref, axis=-1)
    np.testing.assert_array_equal(valid, covered & (length > 0))
    np.testing.assert_allclose(normals[valid], ref[valid] / length[valid][:, None], atol=1e-12)


def test_winding_minus_one_flips_orientation():
    rng = np.random.default_rng(4)
    h, w = 16, 16
    linear = rng.normal(size=(3, 2))
    positions = affine_map(h, w, linear)
    covered = blob_mask(h, w, rng)
    winding = np.where(rng.random((h, w)) < 0.5, 1.0, -1.0)
    normals, valid = fan_normals(positions, covered, winding, fallback_for(h, w))
    n = plane_normal(linear)
    np.testing.assert_allclose(normals[valid], winding[valid][:, None] * n, atol=PLANE_TOL)
    # and a mirrored map (x -> -x, as from u -> 1 - u) with winding -1 gives the same normal
    mirrored = positions[:, ::-1]
    m_normals, m_valid = fan_normals(mirrored, covered[:, ::-1], -np.ones((h, w)), fallback_for(h, w))
    np.testing.assert_allclose(m_normals[m_valid], np.broadcast_to(n, (m_valid.sum(), 3)), atol=PLANE_TOL)


def test_texels_without_a_covered_pair_fall_back():
    """An isolated texel, one with only opposite neighbours (E and W: no fan triangle), one
    with a single neighbour, and a fan of coincident points all get the fallback."""
    h, w = 9, 12
    positions = affine_map(h, w, np.array([[1.0, 0.0], [0.0, 1.0], [0.3, 0.2]]))
    covered = np.zeros((h, w), dtype=bool)
    covered[1, 1] = True                      # isolated
    covered[4, 3:6] = True                    # (4, 4) has only E and W; (4, 3), (4, 5) one each
    covered[6:8, 8:10] = True                 # a 2 x 2 block: three neighbours in a row each
    fb = np.zeros((h, w, 3))
    fb[..., 1] = 1.0
    normals, valid = fan_normals(positions, covered, np.ones((h, w)), fb)
    for yx in [(1, 1), (4, 3), (4, 4), (4, 5)]:
        assert not valid[yx]
        np.testing.assert_array_equal(normals[yx], [0.0, 1.0, 0.0])
    assert valid[6:8, 8:10].all() and valid.sum() == 4
    # all neighbours at the centre's position: zero area, fallback
    flat = np.zeros((h, w, 3))
    normals, valid = fan_normals(flat, np.ones((h, w), dtype=bool), np.ones((h, w)), fb)
    assert not valid.any()
    np.testing.assert_array_equal(normals, fb)


def test_uncovered_positions_are_never_read():
    """Arbitrary (finite) values at uncovered texels change nothing."""
    rng = np.random.default_rng(5)
    h, w = 18, 18
    y, x = np.mgrid[0:h, 0:w] * 0.1
    positions = np.stack([x, y, np.sin(3 * x + 2 * y)], -1)
    covered = blob_mask(h, w, rng)
    a, va = fan_normals(positions, covered, np.ones((h, w)), fallback_for(h, w))
    garbage = positions.copy()
    garbage[~covered] = rng.uniform(-1e6, 1e6, ((~covered).sum(), 3))
    b, vb = fan_normals(garbage, covered, np.ones((h, w)), fallback_for(h, w))
    np.testing.assert_array_equal(va, vb)
    np.testing.assert_array_equal(a, b)


# --------------------------------------------------------------------------- blur

def test_blur_keeps_a_plane_at_interior_texels():
    """The blur is a normalized symmetric weighted mean, so it preserves an affine map
    wherever its whole support (2 * radius texels) is covered; elsewhere the texel stays on
    the plane (a weighted mean of points of a plane) though it may slide along it."""
    rng = np.random.default_rng(6)
    h, w, r = 56, 60, 3
    linear = rng.normal(size=(3, 2))
    origin = rng.normal(size=3)
    positions = affine_map(h, w, linear, origin)
    covered = blob_mask(h, w, rng, holes=False)
    covered[20, 22] = False  # a hole inside the island
    out = blur_positions(positions, covered, r)
    support = np.zeros((h, w), dtype=bool)
    pad = np.pad(covered, 2 * r)
    support[:] = True
    for dy in range(-2 * r, 2 * r + 1):
        for dx in range(-2 * r, 2 * r + 1):
            support &= pad[2 * r + dy:2 * r + dy + h, 2 * r + dx:2 * r + dx + w]
    interior = covered & support
    assert interior.sum() > 100
    np.testing.assert_allclose(out[interior], positions[interior], atol=PLANE_TOL)
    n = plane_normal(linear)
    np.testing.assert_allclose((out[covered] - origin) @ n, 0.0, atol=PLANE_TOL)
    # near the island's edge and the hole the texels do move (the test can tell)
    assert np.abs(out[covered & ~support] - positions[covered & ~support]).max() > 0.1
    np.testing.assert_array_equal(out[~covered], positions[~covered])


@pytest.mark.parametrize("r", [1, 2, 4])
def test_blur_kernel_variance(r):
    """Interior texels of (x^2, y^2, x y) become (x^2 + s, y^2 + s, x y): the kernel is a
    box of 2r + 1 applied twice per axis, variance s = 2 r (r + 1) / 3 per axis."""
    h, w = 12 + 4 * r, 13 + 4 * r
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    positions = np.stack([x * x, y * y, x * y], -1)
    out = blur_positions(positions, np.ones((h, w), dtype=bool), r)
    s = 2 * r * (r + 1) / 3
    inner = (slice(2 * r, h - 2 * r), slice(2 * r, w - 2 * r))
    expected = np.stack([x * x + s, y * y + s, x * y], -1)[inner]
    np.testing.assert_allclose(out[inner], expected, atol=1e-9)


def test_blur_reach_is_twice_the_radius():
    h, w, r = 21, 21, 2
    base = np.zeros((h, w, 3))
    covered = np.ones((h, w), dtype=bool)
    for dist, changes in ((2 * r, True), (2 * r + 1, False)):
        poked = base.copy()
        poked[10, 10 + dist] = 1.0
        out = blur_positions(poked, covered, r)
        assert (np.abs(out[10, 10]).max() > 0) == changes


def test_blur_never_mixes_in_uncovered_texels():
    rng = np.random.default_rng(7)
    h, w = 30, 30
    y, x = np.mgrid[0:h, 0:w] * 0.1
    positions = np.stack([x, y, np.sin(2 * x) * np.cos(3 * y)], -1)
    covered = blob_mask(h, w, rng)
    a = blur_positions(positions, covered, 3)
    garbage = positions.copy()
    garbage[~covered] = rng.uniform(-1e3, 1e3, ((~covered).sum(), 3))
    b = blur_positions(garbage, covered, 3)
    np.testing.assert_array_equal(a[covered], b[covered])
    np.testing.assert_array_equal(b[~covered], garbage[~covered])
    # every blurred texel is a convex combination of covered texels: inside their bounding box
    lo, hi = positions[covered].min(axis=0), positions[covered].max(axis=0)
    assert (a[covered] >= lo - 1e-12).all() and (a[covered] <= hi + 1e-12).all()


def test_blur_radius_zero_is_identity():
    positions = np.random.default_rng(8).normal(size=(5, 6, 3))
    out = blur_positions(positions, np.ones((5, 6), dtype=bool), 0)
    np.testing.assert_array_equal(out, positions)


# --------------------------------------------------------------------------- step 4

def test_displaced_normals_without_displacement_is_the_shading_normal():
    rng = np.random.default_rng(9)
    ns = normalize(rng.normal(size=(500, 3)))
    g = normalize(rng.normal(size=(500, 3)))
    np.testing.assert_allclose(displaced_normals(ns, g, g), ns, atol=4 * UNIT_TOL)


def test_displaced_normals_is_normalized_sum():
    """normalize(Ns + Gd - G), computed independently, and unit length."""
    rng = np.random.default_rng(10)
    ns, g, gd = (normalize(rng.normal(size=(300, 3))) for _ in range(3))
    s = ns + gd - g
    out = displaced_normals(ns, g, gd)
    ok = np.linalg.norm(s, axis=1) > 1e-6
    np.testing.assert_allclose(out[ok], s[ok] / np.linalg.norm(s[ok], axis=1, keepdims=True), atol=1e-14)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-14)
    # a planar surface (Ns = G) gets exactly its geometric displaced normal
    np.testing.assert_allclose(displaced_normals(g, g, gd), gd, atol=4 * UNIT_TOL)


def test_displaced_normals_fold_falls_back_to_geometric_displaced():
    """Where Ns + Gd - G vanishes (the displacement turns the surface around) the geometric
    displaced normal is used as it is."""
    ns = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
    g = np.array([[0.6, 0.8, 0.0], [0.0, 0.0, 1.0]])
    gd = g - ns
    np.testing.assert_array_equal(ns + gd - g, 0.0)  # exactly zero in floating point
    np.testing.assert_array_equal(displaced_normals(ns, g, gd), gd)
