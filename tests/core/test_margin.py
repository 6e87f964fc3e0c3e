"""Extend margins: every uncovered texel within the margin takes the value of a nearest covered
texel (Euclidean; checked against brute force), beyond it the background, covered texels
untouched; tiles give the same result as one tile. (Margins baked from the surface across the
seams, Adjacent Faces: tests/core/test_seams.py.)"""

import numpy as np
import pytest

from displaced_normals.core.displacement import PointFunction
from displaced_normals.core.margin import extend_tile, nearest_covered
from displaced_normals.core.pipeline import BakeSettings, bake
from displaced_normals.core.settings import NORMAL_MAPS
from displaced_normals.core.tangent import NEUTRAL_OBJECT, NEUTRAL_TANGENT

from analytic import plane_mesh

# the numpy path, whatever ran before (conftest.bake_path; tests/core/test_accel.py compares the compiled
# one with it); a test that bakes says so
pytestmark = pytest.mark.bake_path("numpy", baked=False)

BG = np.array([0.5, 0.5, 1.0])
BG2 = np.array([0.0, 0.0, 0.0])


def brute_nearest(covered):
    """Squared distance to the nearest covered texel and the set of all such texels."""
    cy, cx = np.nonzero(covered)
    yy, xx = np.mgrid[0:covered.shape[0], 0:covered.shape[1]]
    d2 = (yy[..., None] - cy) ** 2 + (xx[..., None] - cx) ** 2
    best = d2.min(axis=-1)
    return best, d2 == best[..., None], cy, cx


def random_case(rng):
    h, w = (int(a) for a in rng.integers(6, 40, 2))
    density = rng.choice([0.004, 0.02, 0.08, 0.3])
    covered = rng.random((h, w)) < density
    covered[rng.integers(0, h), rng.integers(0, w)] = True
    values = rng.random((h, w, 3)).astype(np.float32)  # distinct values: a wrong source shows
    return covered, values, int(rng.integers(1, 12))


def check_fill(out, covered, values, margin, bg):
    best, nearest, cy, cx = brute_nearest(covered)
    h, w = covered.shape
    for y in range(h):
        for x in range(w):
            if covered[y, x]:
                np.testing.assert_array_equal(out[y, x], values[y, x])
            elif best[y, x] <= margin * margin:
                candidates = values[cy[nearest[y, x]], cx[nearest[y, x]]]
                assert (candidates == out[y, x]).all(axis=1).any(), (y, x)
            else:
                np.testing.assert_array_equal(out[y, x], bg.astype(np.float32))


def test_nearest_covered_distances_match_brute_force():
    rng = np.random.default_rng(1)
    for _ in range(150):
        covered, _, reach = random_case(rng)
        sy, sx, d2 = nearest_covered(covered, reach)
        best, nearest, _, _ = brute_nearest(covered)
        within = best <= reach * reach
        np.testing.assert_array_equal(d2[within], best[within])
        # the reported source is covered and really at that distance
        yy, xx = np.mgrid[0:covered.shape[0], 0:covered.shape[1]]
        assert covered[sy[within], sx[within]].all()
        np.testing.assert_array_equal((sy - yy)[within] ** 2 + (sx - xx)[within] ** 2, best[within])


def test_one_tile_fill_against_brute_force():
    rng = np.random.default_rng(2)
    for _ in range(100):
        covered, values, margin = random_case(rng)
        h, w = covered.shape
        a, b = values.copy(), values.copy() * 0.5
        extend_tile([a, b], covered, margin, 0, 0, w, h, [BG, BG2])
        check_fill(a, covered, values, margin, BG)
        check_fill(b, covered, values * 0.5, margin, BG2)


def test_tiles_equal_one_tile():
    """Tiled processing: identical wherever the nearest covered texel is unique; where two
    covered texels are equally near, each run picks one of them (both checked above), and
    the tiled run may pick the other one."""
    rng = np.random.default_rng(3)
    ties_differing = 0
    for _ in range(120):
        covered, values, margin = random_case(rng)
        h, w = covered.shape
        whole = values.copy()
        extend_tile([whole], covered, margin, 0, 0, w, h, [BG])
        tiled = values.copy()
        size = int(rng.integers(3, 12))
        for y0 in range(0, h, size):
            for x0 in range(0, w, size):
                extend_tile([tiled], covered, margin, x0, y0, min(x0 + size, w), min(y0 + size, h), [BG])
        check_fill(tiled, covered, values, margin, BG)
        _, nearest, _, _ = brute_nearest(covered)
        unique = nearest.sum(axis=-1) == 1
        np.testing.assert_array_equal(tiled[unique], whole[unique])
        ties_differing += int((tiled != whole).any(axis=-1)[~unique].sum())
    print(f"\nmargin: {ties_differing} tie texels differ between tiled and one-tile runs")


def test_margin_zero_and_empty_region():
    covered = np.zeros((10, 10), dtype=bool)
    covered[2, 2] = True
    values = np.random.default_rng(4).random((10, 10, 3)).astype(np.float32)
    out = values.copy()
    extend_tile([out], covered, 0, 0, 0, 10, 10, [BG])
    np.testing.assert_array_equal(out[2, 2], values[2, 2])
    np.testing.assert_array_equal(out[~covered], np.broadcast_to(BG, ((~covered).sum(), 3)).astype(np.float32))
    # a tile whose halo holds no covered texel: all background
    out = values.copy()
    extend_tile([out], covered, 3, 6, 6, 10, 10, [BG])
    np.testing.assert_array_equal(out[6:, 6:], np.broadcast_to(BG, (4, 4, 3)).astype(np.float32))
    np.testing.assert_array_equal(out[:6], values[:6])  # outside the tile: untouched


def test_tile_writes_only_inside_itself():
    rng = np.random.default_rng(5)
    covered, values, margin = random_case(rng)
    h, w = covered.shape
    out = values.copy()
    x0, y0, x1, y1 = w // 3, h // 3, 2 * w // 3, 2 * h // 3
    extend_tile([out], covered, margin, x0, y0, x1, y1, [BG])
    mask = np.ones((h, w), dtype=bool)
    mask[y0:y1, x0:x1] = False
    np.testing.assert_array_equal(out[mask], values[mask])



@pytest.mark.parametrize("sources,chosen", [
    (((5, 3), (5, 7)), (5, 3)),  # two columns equally near: the left one
    (((3, 5), (7, 5)), (3, 5)),  # one column, above and below equally near: the one above
    (((5, 2), (2, 5)), (2, 5)),  # equally near, in its own column and in another: its own
    (((3, 4), (7, 6), (3, 6)), (3, 4)),  # nearer columns first, then the left, then above
])
def test_ties_are_broken_by_column_side_and_row(sources, chosen):
    """Where covered texels are equally near, the nearest column wins, then the left column,
    then the texel above: the maps depend on it, so it is pinned."""
    covered = np.zeros((11, 11), dtype=bool)
    for y, x in sources:
        covered[y, x] = True
    sy, sx, _ = nearest_covered(covered, 6)
    assert (int(sy[5, 5]), int(sx[5, 5])) == chosen


def test_maps_without_whole_rows_fill_as_contiguous_ones():
    """A map whose rows are not contiguous in memory (a slice of a wider array) fills exactly as
    a contiguous copy of it does."""
    rng = np.random.default_rng(6)
    covered, values, margin = random_case(rng)
    h, w = covered.shape
    wide = np.zeros((h, w + 3, 3), dtype=np.float32)
    wide[:, :w] = values
    sliced, whole = wide[:, :w], values.copy()
    for out in (sliced, whole):
        extend_tile([out], covered, margin, 0, 0, w, h, [BG])
    np.testing.assert_array_equal(sliced, whole)
    check_fill(whole, covered, values, margin, BG)


@pytest.mark.parametrize("space,neutral", [("TANGENT", NEUTRAL_TANGENT), ("OBJECT", NEUTRAL_OBJECT)])
@pytest.mark.bake_path("numpy")
def test_bake_margins(space, neutral):
    """A square island in the middle of the map: within the margin the nearest texel of the
    island, beyond it the neutral colour (zero for the other maps), the same with small tiles.
    About Extend, so margin_type='EXTEND' (a plane has no seams, so Adjacent Faces would give the
    same map: tests/core/test_seams.py checks that)."""
    soup = plane_mesh(2)
    soup.uvs = soup.uvs * 0.5 + 0.25  # island [0.25, 0.75]^2
    w = h = 64
    margin = 5
    disp = lambda P, N, u, v: 0.02 * np.sin(20 * P[:, 0]) * np.cos(15 * P[:, 1])  # noqa: E731
    results = [bake(soup, PointFunction(disp),
                    BakeSettings(width=w, height=h, space=space, margin=margin, margin_type="EXTEND", tile=t,
                                 maps="ALL", threads=1))
               for t in (256, 16)]
    r = results[0]
    cov = r.coverage
    assert cov.sum() == 32 * 32
    best, nearest, cy, cx = brute_nearest(cov)
    for name, m in r.maps.items():
        # zero for the maps of values (positions, height, displacement, curvature)
        bg = neutral if name in NORMAL_MAPS else np.zeros(m.shape[-1])
        far = ~cov & (best > margin * margin)
        np.testing.assert_array_equal(m[far], np.broadcast_to(bg, (far.sum(), m.shape[-1])).astype(np.float32))
        near = ~cov & ~far
        unique = nearest.sum(axis=-1) == 1
        src = nearest.argmax(axis=-1)
        sel = near & unique
        np.testing.assert_array_equal(m[sel], m[cy[src[sel]], cx[src[sel]]])
        np.testing.assert_array_equal(results[1].maps[name], m)
