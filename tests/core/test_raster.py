"""UV rasterizer: texel-centre convention, watertight shared edges (each texel owned by
exactly one triangle), barycentrics, mirrored triangles, regions and clipping.

Every coverage expectation comes from an independent brute-force test of the texel centres
against the triangles in float64, not from the rasterizer itself."""

import numpy as np
import pytest

from displaced_normals.core import raster
from displaced_normals.core.raster import RasterSetup, rasterize

# the numpy path, whatever ran before (conftest.bake_path; tests/core/test_accel.py compares the compiled
# one with it); a test that bakes says so
pytestmark = pytest.mark.bake_path("numpy", baked=False)

# UVs are snapped to 1/2**SUBPIXEL_BITS texel; a texel centre closer than this to an edge of
# the unsnapped triangle may legitimately fall either way, so brute-force comparisons on
# arbitrary float UVs ignore those texels.
SNAP = 2.0 ** -raster.SUBPIXEL_BITS
AMBIGUOUS_BAND = 2 * SNAP  # texels
# barycentric interpolation of the snapped triangle reproduces the centre exactly (float64),
# so interpolating the unsnapped corners is off by at most half a snapping step per axis
BARY_CENTRE_TOL = 0.5 * SNAP + 1e-9  # texels
FLOAT_TOL = 1e-12


def full(uvs, w, h):
    setup = RasterSetup(np.asarray(uvs, dtype=np.float64), w, h)
    tri, bary = rasterize(setup, 0, 0, w, h)
    return setup, tri, bary


def counts_per_texel(uvs, w, h):
    """How many triangles cover each texel, each triangle rasterized alone."""
    uvs = np.asarray(uvs, dtype=np.float64)
    count = np.zeros((h, w), dtype=np.int64)
    for t in range(len(uvs)):
        _, tri, _ = full(uvs[t:t + 1], w, h)
        count += tri == 0
    return count


def centres_texel_units(w, h):
    x, y = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    return x, y


def brute_force(uv_tri, w, h, band=AMBIGUOUS_BAND):
    """(inside, ambiguous) masks of the texel centres for one triangle given in UV units."""
    p = np.asarray(uv_tri, dtype=np.float64) * [w, h]
    x, y = centres_texel_units(w, h)
    area = (p[1, 0] - p[0, 0]) * (p[2, 1] - p[0, 1]) - (p[1, 1] - p[0, 1]) * (p[2, 0] - p[0, 0])
    orient = np.sign(area)
    dist = []
    for a, b in ((p[0], p[1]), (p[1], p[2]), (p[2], p[0])):
        e = (b[0] - a[0]) * (y - a[1]) - (b[1] - a[1]) * (x - a[0])
        dist.append(orient * e / np.hypot(*(b - a)))
    dist = np.stack(dist)
    inside = (dist > band).all(axis=0)
    outside = (dist < -band).any(axis=0)
    return inside, ~inside & ~outside


def random_triangles(rng, count, lo=0.0, hi=1.0, size=0.4):
    base = rng.uniform(lo, hi, (count, 1, 2))
    return base + rng.uniform(-size, size, (count, 3, 2))


# --------------------------------------------------------------------------- convention

@pytest.mark.parametrize("w,h", [(8, 4), (5, 7)])
def test_texel_centre_convention(w, h):
    """A triangle of 0.2 texel around the point ((x + .5) / w, (y + .5) / h) covers texel
    (x, y) at tri[y, x] (row 0 = v = 0) and nothing else; the same triangle moved 0.3
    texel off the centre covers nothing."""
    r = 0.1
    for y in range(h):
        for x in range(w):
            cu, cv = (x + 0.5) / w, (y + 0.5) / h
            tri_uv = [[cu - r / w, cv - r / h], [cu + r / w, cv - r / h], [cu, cv + r / h]]
            _, tri, _ = full([tri_uv], w, h)
            expected = np.full((h, w), -1)
            expected[y, x] = 0
            np.testing.assert_array_equal(tri, expected)
            off = np.array(tri_uv) + [0.3 / w, 0.3 / h]
            _, tri, _ = full([off], w, h)
            assert (tri == -1).all()


def test_row_zero_is_v_zero():
    """A thin strip along v in [0, 1/h) lands in row 0; along v in (1 - 1/h, 1] in the last row."""
    w, h = 6, 5
    bottom = [[0.0, 0.0], [1.0, 0.0], [1.0, 0.99 / h]], [[0.0, 0.0], [1.0, 0.99 / h], [0.0, 0.99 / h]]
    _, tri, _ = full(bottom, w, h)
    assert (tri[0] >= 0).all() and (tri[1:] == -1).all()
    top = np.array(bottom)
    top[..., 1] = 1.0 - top[..., 1]
    top = top[:, ::-1]  # keep them counter-clockwise after the flip
    _, tri, _ = full(top, w, h)
    assert (tri[-1] >= 0).all() and (tri[:-1] == -1).all()


def test_random_triangles_match_brute_force():
    """Coverage of arbitrary triangles equals the set of texel centres strictly inside."""
    rng = np.random.default_rng(7)
    w, h = 40, 32
    ambiguous_total = inside_total = 0
    for uv_tri in random_triangles(rng, 60, 0.1, 0.9, 0.3):
        _, tri, _ = full([uv_tri], w, h)
        inside, ambiguous = brute_force(uv_tri, w, h)
        got = tri == 0
        np.testing.assert_array_equal(got[~ambiguous], inside[~ambiguous])
        ambiguous_total += ambiguous.sum()
        inside_total += inside.sum()
    assert ambiguous_total < 0.05 * inside_total  # the exclusion band removes few texels


# --------------------------------------------------------------------------- shared edges

@pytest.mark.parametrize("size,lo,hi", [(8, 0.8, 6.2), (32, 1.3, 29.7), (17, 0.26, 15.74)])
@pytest.mark.parametrize("diagonal", ["main", "anti"])
def test_shared_diagonal_through_texel_centres(size, lo, hi, diagonal):
    """A square split along a diagonal that passes exactly through texel centres (x = y for
    the main one; x + y = lo + hi, an integer, for the other): every texel of the square
    is covered exactly once, none outside."""
    p = np.array([[lo, lo], [hi, lo], [hi, hi], [lo, hi]]) / size
    if diagonal == "main":
        tris = [p[[0, 1, 2]], p[[0, 2, 3]]]
    else:
        tris = [p[[1, 2, 3]], p[[1, 3, 0]]]
    x, y = centres_texel_units(size, size)
    on_diagonal = (x == y) if diagonal == "main" else (x + y == lo + hi)
    assert on_diagonal.sum() > 3  # the set-up really puts centres on the shared edge
    in_square = (x > lo) & (x < hi) & (y > lo) & (y < hi)  # the sides avoid centres
    count = counts_per_texel(tris, size, size)
    assert count.max() == 1
    assert count.sum() == in_square.sum()
    np.testing.assert_array_equal(count == 1, in_square)


@pytest.mark.parametrize("spokes", ["axis_and_diagonal", "random"])
def test_fan_around_vertex_at_texel_centre(spokes):
    """Triangles fanned around a vertex placed exactly on a texel centre: that texel is
    covered exactly once, no texel twice, and the covered set is the fan's polygon."""
    size, c = 17, np.array([8.5, 8.5])
    rng = np.random.default_rng(3)
    if spokes == "axis_and_diagonal":
        # outer ring on the square of half-side 6: every edge passes through centres
        ang = np.arange(8) * np.pi / 4
        ring = c + 6 * np.stack([np.cos(ang), np.sin(ang)], 1) / np.maximum(
            np.abs(np.cos(ang)), np.abs(np.sin(ang)))[:, None]
        ring = np.rint(ring * 2) / 2  # exactly on half-integers (texel centres)
    else:
        ang = np.sort(rng.uniform(0, 2 * np.pi, 9))
        ring = c + rng.uniform(3, 7, (9, 1)) * np.stack([np.cos(ang), np.sin(ang)], 1)
    tris = np.array([[c, ring[i], ring[(i + 1) % len(ring)]] for i in range(len(ring))]) / size
    count = counts_per_texel(tris, size, size)
    assert count[8, 8] == 1
    assert count.max() == 1
    if spokes == "axis_and_diagonal":
        # the polygon is the square [2.5, 14.5]^2 whose sides run through centres: one side
        # of each opposite pair is owned, so 12 x 12 texels whatever the tie rule
        assert count.sum() == 12 * 12
        assert (count[3:14, 3:14] == 1).all()  # strictly inside
        assert count[:2].sum() == count[15:].sum() == count[:, :2].sum() == count[:, 15:].sum() == 0
    else:
        inside = np.zeros((size, size), dtype=bool)
        ambiguous = np.zeros((size, size), dtype=bool)
        for t in tris:
            i, a = brute_force(t, size, size)
            inside |= i
            ambiguous |= a
        # a centre on an interior spoke is inside the polygon: only the outer ring is ambiguous
        x, y = centres_texel_units(size, size)
        outer = np.zeros_like(ambiguous)
        for i in range(len(ring)):
            a, b = ring[i], ring[(i + 1) % len(ring)]
            t = np.clip(((x - a[0]) * (b[0] - a[0]) + (y - a[1]) * (b[1] - a[1])) / np.sum((b - a) ** 2), 0, 1)
            outer |= np.hypot(x - a[0] - t * (b[0] - a[0]), y - a[1] - t * (b[1] - a[1])) < AMBIGUOUS_BAND
        np.testing.assert_array_equal((count == 1)[~outer], (inside | ambiguous)[~outer])


def grid_uv_triangles(verts, n):
    """Triangles of an (n+1) x (n+1) vertex grid with alternating diagonals."""
    tris = []
    for j in range(n):
        for i in range(n):
            a = j * (n + 1) + i
            b, c, d = a + 1, a + n + 1, a + n + 2
            if (i + j) % 2:
                tris += [(a, b, d), (a, d, c)]
            else:
                tris += [(a, b, c), (b, d, c)]
    return verts[np.array(tris)]


def test_grid_with_edges_through_centres_covered_once():
    """7 x 7 quads whose vertices all sit on texel centres, so horizontal, vertical and
    diagonal edges all pass through centres: each texel of the half-open square counted once."""
    size, n, step = 32, 7, 4
    g = 0.5 + step * np.arange(n + 1)
    X, Y = np.meshgrid(g, g)
    verts = np.stack([X.ravel(), Y.ravel()], 1) / size
    count = counts_per_texel(grid_uv_triangles(verts, n), size, size)
    assert count.max() == 1
    side = n * step
    assert count.sum() == side * side  # brute force: centres in [0.5, 28.5) per axis
    np.testing.assert_array_equal(count[:side, :side], 1)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_jittered_grids_never_cover_twice(seed):
    """Grids with many shared edges: interior vertices jittered by whole texels (edges
    between centres cross other centres) or by random fractions; the boundary avoids centres.
    Every texel inside the outer square is covered exactly once."""
    rng = np.random.default_rng(seed)
    size, n = 48, 8
    lo, hi = 2.2, 45.8
    g = np.linspace(lo, hi, n + 1)
    X, Y = np.meshgrid(g, g)
    verts = np.stack([X.ravel(), Y.ravel()], 1)
    interior = ((X > lo) & (X < hi) & (Y > lo) & (Y < hi)).ravel()
    if seed == 0:  # snap interior vertices to centres, then move by whole texels
        verts[interior] = np.floor(verts[interior]) + 0.5 + rng.integers(-1, 2, (interior.sum(), 2))
    else:
        verts[interior] += rng.uniform(-2, 2, (interior.sum(), 2))
    count = counts_per_texel(grid_uv_triangles(verts / size, n), size, size)
    x, y = centres_texel_units(size, size)
    in_square = (x > lo) & (x < hi) & (y > lo) & (y < hi)
    assert count.max() == 1
    np.testing.assert_array_equal(count == 1, in_square)


# --------------------------------------------------------------------------- degenerate

def test_zero_area_triangles_skipped():
    w = h = 64
    good = [[0.1, 0.1], [0.5, 0.1], [0.1, 0.5]]
    bad = [
        [[0.2, 0.2], [0.4, 0.4], [0.6, 0.6]],               # collinear
        [[0.3, 0.3], [0.3, 0.3], [0.7, 0.2]],               # repeated corner
        [[0.3, 0.3], [0.6, 0.3 + 1e-7], [0.9, 0.3]],        # zero area once snapped
        [[np.nan, 0.3], [0.6, 0.3], [0.9, 0.8]],            # broken
        [[0.1, 0.1], [np.inf, 0.3], [0.9, 0.8]],
        [[0.1, 0.1], [1e9, 0.3], [0.9, 0.8]],               # beyond MAX_TEXEL_COORD
    ]
    uvs = np.array([good] + bad, dtype=np.float64)
    setup, tri, _ = full(uvs, w, h)
    assert setup.skipped == len(bad)
    assert list(np.nonzero(setup.area2 == 0)[0]) == list(range(1, len(uvs)))
    assert set(np.unique(tri)) == {-1, 0}
    inside, ambiguous = brute_force(good, w, h)
    np.testing.assert_array_equal((tri == 0)[~ambiguous], inside[~ambiguous])


# --------------------------------------------------------------------------- barycentrics

def test_barycentrics_reproduce_texel_centre():
    rng = np.random.default_rng(11)
    w, h = 50, 30
    uvs = random_triangles(rng, 40, 0.1, 0.9, 0.25)
    for uv_tri in uvs:
        _, tri, bary = full([uv_tri], w, h)
        cov = tri == 0
        assert cov.any()
        b = bary[cov]
        np.testing.assert_allclose(b.sum(axis=1), 1.0, atol=FLOAT_TOL)
        assert (b > -FLOAT_TOL).all() and (b < 1 + FLOAT_TOL).all()
        point = b @ (uv_tri * [w, h])
        x, y = centres_texel_units(w, h)
        centre = np.stack([x[cov], y[cov]], 1)
        assert np.abs(point - centre).max() <= BARY_CENTRE_TOL


def test_barycentrics_exact_for_fixed_point_uvs():
    """UVs already on the fixed-point grid are not moved by snapping: exact reproduction."""
    rng = np.random.default_rng(12)
    w, h = 32, 32
    steps = rng.integers(0, w * 2 ** raster.SUBPIXEL_BITS, (20, 3, 2))
    uvs = steps / (w * 2.0 ** raster.SUBPIXEL_BITS)
    x, y = centres_texel_units(w, h)
    for uv_tri in uvs:
        _, tri, bary = full([uv_tri], w, h)
        cov = tri == 0
        if not cov.any():
            continue
        point = bary[cov] @ (uv_tri * [w, h])
        np.testing.assert_allclose(point, np.stack([x[cov], y[cov]], 1), atol=1e-9)


# --------------------------------------------------------------------------- winding

def test_clockwise_twin_covers_the_same_texels():
    """Reversing the corner order (same triangle, clockwise) covers exactly the same texels,
    also where edges pass through centres, with the barycentrics following the corners."""
    rng = np.random.default_rng(5)
    w = h = 24
    halfint = (rng.integers(0, w, (30, 3, 2)) + 0.5) / w  # corners on centres: many ties
    floats = random_triangles(rng, 30, 0.1, 0.9, 0.3)
    for uv_tri in np.concatenate([halfint, floats]):
        setup, tri, bary = full([uv_tri], w, h)
        rsetup, rtri, rbary = full([uv_tri[::-1]], w, h)
        if setup.skipped:
            assert rsetup.skipped
            continue
        assert setup.winding[0] == -rsetup.winding[0]
        np.testing.assert_array_equal(tri, rtri)
        np.testing.assert_allclose(bary, rbary[..., ::-1], atol=FLOAT_TOL)


def test_mirrored_triangles_wind_minus_one_and_mirror_coverage():
    rng = np.random.default_rng(6)
    w, h = 32, 20
    uvs = random_triangles(rng, 30, 0.15, 0.85, 0.3)
    e1, e2 = uvs[:, 1] - uvs[:, 0], uvs[:, 2] - uvs[:, 0]
    area = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    ccw = np.where(area[:, None, None] > 0, uvs, uvs[:, ::-1])
    mirrored = ccw.copy()
    mirrored[..., 0] = 1.0 - mirrored[..., 0]
    s1 = RasterSetup(ccw, w, h)
    s2 = RasterSetup(mirrored, w, h)
    assert (s1.winding == 1).all()
    assert (s2.winding == -1).all()
    for t in range(len(uvs)):
        _, a, _ = full(ccw[t:t + 1], w, h)
        _, b, _ = full(mirrored[t:t + 1], w, h)
        _, amb = brute_force(ccw[t], w, h)
        ok = ~amb
        np.testing.assert_array_equal(a[ok], b[:, ::-1][ok])


# --------------------------------------------------------------------------- regions

@pytest.fixture
def soup_uvs():
    rng = np.random.default_rng(9)
    return random_triangles(rng, 300, -0.1, 1.1, 0.08)


def test_region_equals_crop_of_full_map(soup_uvs):
    w, h = 64, 48
    setup = RasterSetup(soup_uvs, w, h)
    tri, bary = rasterize(setup, 0, 0, w, h)
    assert (tri >= 0).mean() > 0.3
    rng = np.random.default_rng(1)
    boxes = [(0, 0, 16, 16), (48, 32, 64, 48), (10, 5, 11, 6), (0, 0, w, 1), (63, 0, 64, h)]
    for _ in range(20):
        x0, x1 = sorted(int(a) for a in rng.integers(0, w + 1, 2))
        y0, y1 = sorted(int(a) for a in rng.integers(0, h + 1, 2))
        boxes.append((x0, y0, x1, y1))
    for x0, y0, x1, y1 in boxes:
        t, b = rasterize(setup, x0, y0, x1, y1)
        assert t.shape == (y1 - y0, x1 - x0)
        np.testing.assert_array_equal(t, tri[y0:y1, x0:x1])
        np.testing.assert_array_equal(b, bary[y0:y1, x0:x1])


def test_small_candidate_budget_gives_same_map(soup_uvs, monkeypatch):
    """Chunking the (triangle, texel) candidates does not change the result."""
    w, h = 64, 48
    setup = RasterSetup(soup_uvs, w, h)
    tri, bary = rasterize(setup, 0, 0, w, h)
    monkeypatch.setattr(raster, "CANDIDATE_BUDGET", 37)
    t2, b2 = rasterize(setup, 0, 0, w, h)
    np.testing.assert_array_equal(tri, t2)
    np.testing.assert_array_equal(bary, b2)


def test_union_of_soup_matches_brute_force(soup_uvs):
    """Every texel whose centre is inside some triangle is covered, by one of those triangles."""
    w, h = 64, 48
    _, tri, _ = full(soup_uvs, w, h)
    any_inside = np.zeros((h, w), dtype=bool)
    any_amb = np.zeros((h, w), dtype=bool)
    owner_ok = np.zeros((h, w), dtype=bool)
    for t, uv_tri in enumerate(soup_uvs):
        inside, amb = brute_force(uv_tri, w, h)
        any_inside |= inside
        any_amb |= amb
        owner_ok |= (tri == t) & (inside | amb)
    sure = ~any_amb
    np.testing.assert_array_equal((tri >= 0)[sure], any_inside[sure])
    assert owner_ok[tri >= 0].all()


# --------------------------------------------------------------------------- clipping

def test_uvs_outside_unit_square_are_clipped():
    w, h = 20, 16
    big = np.array([[-1.0, -1.0], [4.0, -1.0], [-1.0, 4.0]])      # covers the whole map
    part = np.array([[0.6, -0.5], [1.5, 0.5], [0.7, 0.6]])       # crosses two sides
    away = np.array([[1.2, 1.2], [1.8, 1.2], [1.2, 1.8]])        # wholly outside
    neg = np.array([[-0.9, -0.9], [-0.1, -0.9], [-0.9, -0.1]])   # wholly outside, negative
    for uv_tri in (big, part):
        setup, tri, _ = full([uv_tri], w, h)
        assert tri.shape == (h, w)
        assert (setup.box[0, [0, 2]] >= 0).all() and setup.box[0, 1] < w and setup.box[0, 3] < h
        inside, amb = brute_force(uv_tri, w, h)
        np.testing.assert_array_equal((tri == 0)[~amb], inside[~amb])
    _, tri, _ = full([big], w, h)
    assert (tri == 0).all()
    for uv_tri in (away, neg):
        setup, tri, _ = full([uv_tri], w, h)
        assert setup.active.size == 0
        assert setup.skipped == 0  # not degenerate, only off the map
        assert (tri == -1).all()


def test_uv_islands_match_a_brute_force_flood_fill():
    from displaced_normals.core.raster import uv_islands
    rng = np.random.default_rng(3)
    for trial in range(30):
        n = int(rng.integers(2, 60))
        pts = rng.integers(0, 12, (n, 3, 2)).astype(np.int64)
        labels = uv_islands(pts)
        edges = [{frozenset((tuple(p[a]), tuple(p[b]))) for a, b in ((0, 1), (1, 2), (2, 0))} for p in pts]
        comp = list(range(n))
        changed = True
        while changed:
            changed = False
            for i in range(n):
                for j in range(n):
                    if comp[i] != comp[j] and edges[i] & edges[j]:
                        old, new = max(comp[i], comp[j]), min(comp[i], comp[j])
                        comp = [new if c == old else c for c in comp]
                        changed = True
        for i in range(n):
            assert labels[i] == min(k for k in range(n) if comp[k] == comp[i]), trial


def test_bins_give_every_triangle_whose_box_meets_a_region_once_in_order():
    """The binned candidates of a region against a pass over every triangle: the same set, in
    ascending order, without repeats, for small and map-sized triangles and regions anywhere
    (also reaching past the map)."""
    from displaced_normals.core.raster import TriangleBins
    rng = np.random.default_rng(7)
    for width, height in ((300, 200), (1024, 64), (5000, 5000)):
        t = 400
        centre = rng.random((t, 1, 2)) * 1.2 - 0.1
        spread = np.where(rng.random((t, 1, 1)) < 0.1, 1.5, 0.02)  # a tenth span most of the map
        uvs = centre + (rng.random((t, 3, 2)) - 0.5) * spread
        setup = RasterSetup(uvs, width, height)
        bins = TriangleBins(setup.box, setup.active, width, height)
        for _ in range(60):
            x0, y0 = (int(v) for v in rng.integers(-50, [width, height]))
            x1, y1 = x0 + int(rng.integers(1, width)), y0 + int(rng.integers(1, height))
            box = setup.box[setup.active]
            touch = (box[:, 0] < x1) & (box[:, 1] >= x0) & (box[:, 2] < y1) & (box[:, 3] >= y0)
            found = bins.candidates(x0, y0, x1, y1)
            assert np.all(np.diff(found) > 0)
            near = found[(setup.box[found, 0] < x1) & (setup.box[found, 1] >= x0)
                         & (setup.box[found, 2] < y1) & (setup.box[found, 3] >= y0)]
            np.testing.assert_array_equal(near, setup.active[touch])
