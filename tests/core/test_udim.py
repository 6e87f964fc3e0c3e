"""UDIM tile sets in the core: which tiles the UVs touch (core.uv_tiles), and each tile against
references baked as ordinary maps (the same part alone, and one big map over the same UV range)."""

import numpy as np
import pytest

from displaced_normals.core import udim
from displaced_normals.core.displacement import PointFunction
from displaced_normals.core.errors import MeshError
from displaced_normals.core.pipeline import bake, drive
from displaced_normals.core.settings import BakeSettings
from displaced_normals.core.soup import TriangleSoup
from displaced_normals.core.uv_tiles import tile_cells, tile_hint, tile_number, tile_offset, tiles_of

# the numpy path, whatever ran before (conftest.bake_path; tests/core/test_accel.py compares the compiled
# one with it)
pytestmark = pytest.mark.bake_path("numpy")


def grid(nx, ny, uv_of, x0=0.0, y0=0.0, sx=1.0, sy=1.0):
    """A flat grid in the XY plane over [x0, x0 + sx] x [y0, y0 + sy], UVs uv_of(x, y)."""
    xs, ys = np.meshgrid(np.linspace(x0, x0 + sx, nx + 1), np.linspace(y0, y0 + sy, ny + 1))
    verts = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], axis=1)
    idx = np.arange(verts.shape[0]).reshape(ny + 1, nx + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    tris = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    uvs = uv_of(verts[:, 0], verts[:, 1])
    return verts, tris, uvs


def soup_of(parts):
    verts, tris, uvs, offset = [], [], [], 0
    for v, t, uv in parts:
        verts.append(v)
        tris.append(t + offset)
        uvs.append(uv)
        offset += v.shape[0]
    verts = np.concatenate(verts)
    tangents = np.tile([1.0, 0.0, 0.0, 1.0], (verts.shape[0], 1))
    normals = np.tile([0.0, 0.0, 1.0], (verts.shape[0], 1))
    return TriangleSoup.from_indexed(verts, np.concatenate(tris), np.concatenate(uvs), normals, tangents)


HEIGHT = PointFunction(lambda P, N, u, v: 0.02 * np.sin(12 * P[:, 0]) * np.cos(9 * P[:, 1]))
TOL = 2e-5


def bake_udim(soup, displacement, settings):
    run = udim.UdimBake(soup, displacement, settings)
    tiles = {}
    steps = run.steps(lambda n, r: tiles.__setitem__(n, (
        {k: np.array(v) for k, v in r.maps.items()}, np.array(r.coverage))))
    while True:
        try:
            next(steps)
        except StopIteration as stop:
            return stop.value, tiles


@pytest.mark.bake_path("numpy", baked=False)
def test_tile_numbers_and_touched_tiles():
    assert tile_number(0, 0) == 1001 and tile_number(9, 0) == 1010 and tile_number(2, 1) == 1013
    assert tile_offset(1013) == (2, 1)
    # one triangle from u 0.5 to 2.5 along v 0.2..0.4: tiles 1001, 1002, 1003, nothing above
    uvs = np.array([[[0.5, 0.2], [2.5, 0.2], [2.5, 0.4]]])
    assert tiles_of(uvs) == [1001, 1002, 1003]
    # a thin diagonal triangle's bounding box covers four tiles, the triangle only three
    diag = np.array([[[0.1, 0.1], [1.9, 1.8], [1.95, 1.9]]])
    assert tiles_of(diag) == [1001, 1012, 1002] or tiles_of(diag) == [1001, 1002, 1012]
    cells = tile_cells(diag)
    assert sorted(map(tuple, cells)) == [(0, 0), (1, 0), (1, 1)]
    # a triangle that ends exactly on the border does not touch the next tile
    assert tiles_of(np.array([[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]])) == [1001]


@pytest.mark.parametrize("uv, words", [((-0.5, 0.2), "u -0.5"), ((10.5, 0.2), "to 10.8"), ((0.5, -1.0), "v -1")])
@pytest.mark.bake_path("numpy", baked=False)
def test_uvs_outside_the_tile_range_are_refused(uv, words):
    uvs = np.array([[[0.2, 0.2], [0.6, 0.2], [0.6, 0.6]], [[uv[0], uv[1]], [uv[0] + 0.3, uv[1]], [uv[0], uv[1] + 0.3]]])
    with pytest.raises(MeshError, match="UDIM tiles hold UVs from u 0 to 10") as info:
        tiles_of(uvs)
    assert words in str(info.value)


def test_plain_bake_outside_the_square_names_the_tiles():
    v, t, uv = grid(2, 2, lambda x, y: np.stack([x * 0.5 + 1.2, y * 0.5 + 3.2], 1))
    soup = soup_of([(v, t, uv)])
    with pytest.raises(MeshError, match=r"the UV map covers no texel.*UDIM tile 1032: bake UDIM tiles"):
        bake(soup, HEIGHT, BakeSettings(width=16, height=16))


@pytest.mark.parametrize("blur", [0, 2])
def test_surface_across_three_tiles_is_one_big_map(blur):
    """A grid mapped continuously over u 0..3 (its triangles cross both tile borders): the
    three tiles equal the three thirds of one 3w x h map of the same UVs divided by 3 (the
    same texels): fans, blur and margins continue across the borders."""
    w, h = 48, 32
    v, t, uv = grid(7, 5, lambda x, y: np.stack([0.05 + 2.9 * x, 0.08 + 0.84 * y], 1))
    settings = BakeSettings(width=w, height=h, maps="ALL", margin=6, blur=blur, tile=32)
    result, tiles = bake_udim(soup_of([(v, t, uv)]), HEIGHT, settings)
    assert result.tiles == [1001, 1002, 1003] == sorted(tiles)
    big_uv = uv / np.array([3.0, 1.0])
    big = bake(soup_of([(v, t, big_uv)]), HEIGHT, BakeSettings(width=3 * w, height=h, maps="ALL", margin=6,
                                                               blur=blur, tile=32))
    for k, number in enumerate(result.tiles):
        maps, coverage = tiles[number]
        part = (slice(None), slice(k * w, (k + 1) * w))
        assert np.array_equal(coverage, big.coverage[part])
        for name, values in maps.items():
            assert np.abs(values - big.maps[name][part]).max() < TOL, (number, name)
    assert result.covered == big.covered
    # the borders are really inside the surface: texels on both sides are covered
    assert big.coverage[:, w - 1:w + 1].all(axis=1).sum() > h // 2


@pytest.mark.bake_path("numpy", baked=False)
def test_a_tiles_part_keeps_its_triangles_vertices():
    """A tile's soup carries the vertex index of the triangles it takes (the set-up's vertex
    ids hash it), so that its corners still name their mesh vertices."""
    v, t, uv = grid(7, 5, lambda x, y: np.stack([0.05 + 2.9 * x, 0.08 + 0.84 * y], 1))
    soup = soup_of([(v, t, uv)])
    bake_set = udim.UdimBake(soup, HEIGHT, BakeSettings(width=64, height=64, margin=2))
    part, _, _ = bake_set.tile_bake(1002)
    assert 0 < len(part) < len(soup)
    rows = [np.flatnonzero((soup.positions == p).all(axis=(1, 2)))[0] for p in part.positions]
    assert np.array_equal(part.vertex_index, soup.vertex_index[rows])
    assert np.array_equal(part.positions.reshape(-1, 3), v[part.vertex_index.ravel()])


def test_separate_islands_equal_each_part_baked_alone():
    """Three islands, one per tile (1001, 1002, 1013), none touching a border: each tile is the
    island baked alone with its UVs moved into 0..1, and the displacement sees the true UVs."""
    w, h = 40, 40
    places = ((0, 0), (1, 0), (2, 1))
    def uv_of(i, du, dv):
        return lambda x, y: np.stack([du + 0.1 + 0.8 * (x - 2 * i), dv + 0.15 + 0.7 * y], 1)
    parts = [grid(4, 3, uv_of(i, du, dv), x0=2 * i, sx=1.0) for i, (du, dv) in enumerate(places)]
    in_u = PointFunction(lambda P, N, u, v: 0.01 * np.sin(20 * u + 3 * v) + 0.02 * P[:, 0] ** 2)
    settings = BakeSettings(width=w, height=h, maps="ALL", margin=5)
    result, tiles = bake_udim(soup_of(parts), in_u, settings)
    assert result.tiles == [1001, 1002, 1013]
    for (du, dv), (vv, tt, uv), number in zip(places, parts, result.tiles):
        shifted = PointFunction(lambda P, N, u, v, du=du, dv=dv: in_u.fn(P, N, u + du, v + dv))
        alone = bake(soup_of([(vv, tt, uv - np.array([du, dv]))]), shifted, settings)
        maps, coverage = tiles[number]
        assert np.array_equal(coverage, alone.coverage)
        for name, values in maps.items():
            assert np.abs(values - alone.maps[name]).max() < TOL, (number, name)


def test_samples_give_a_tile_the_covered_fraction_of_an_ordinary_bake():
    """With samples above 1 a tile carries the covered fraction of its sub-samples (the
    coverage files store), bit for bit that of an ordinary bake of the tile: an island in tile
    1002 whose slanted borders cut texels, against the same island moved by -1 in u."""
    w, h = 32, 32
    v, t, uv = grid(5, 4, lambda x, y: np.stack([1.12 + 0.7 * x + 0.09 * y, 0.1 + 0.05 * x + 0.75 * y], 1))
    settings = BakeSettings(width=w, height=h, maps="ALL", margin=3, samples=4)
    tiles = {}
    run = udim.UdimBake(soup_of([(v, t, uv)]), HEIGHT, settings)
    result = drive(run.steps(lambda n, r: tiles.__setitem__(n, (
        {k: np.array(m) for k, m in r.maps.items()}, np.array(r.coverage), np.array(r.coverage_values),
        None if r.fraction is None else np.array(r.fraction)))))
    assert result.tiles == [1002] == sorted(tiles)
    alone = bake(soup_of([(v, t, uv - np.array([1.0, 0.0]))]), HEIGHT, settings)
    maps, coverage, values, fraction = tiles[1002]
    assert fraction is not None and fraction.dtype == np.float32
    border = (fraction > 0) & (fraction < 1)
    assert border.sum() >= w  # the island's outline cuts texels
    assert set(np.unique(fraction)) <= {0.0, 0.25, 0.5, 0.75, 1.0}
    assert np.array_equal(fraction, alone.fraction) and np.array_equal(values, alone.coverage_values)
    assert np.array_equal(coverage, alone.coverage)
    for name, m in maps.items():
        assert np.abs(m - alone.maps[name]).max() < TOL, name


def test_a_sets_warnings_are_an_ordinary_bakes():
    """The set warns as an ordinary bake of its UVs does: blur unused by the smooth method, and
    triangles of no UV area (three vertices moved onto one UV point flatten three)."""
    v, t, uv = grid(3, 3, lambda x, y: np.stack([1.1 + 0.4 * x, 0.1 + 0.4 * y], 1))
    uv[t[0]] = uv[t[0, 0]]
    settings = BakeSettings(width=16, height=16, method="SMOOTH", blur=1)
    result, _ = bake_udim(soup_of([(v, t, uv)]), HEIGHT, settings)
    alone = bake(soup_of([(v, t, uv - np.array([1.0, 0.0]))]), HEIGHT, settings)
    assert result.skipped == alone.skipped == 3
    assert result.warnings == alone.warnings and len(alone.warnings) == 2


class Clamping:
    """A source that clamps its heights to 0.01 and says so, once (its ``warnings``)."""

    thread_safe = True

    def __init__(self):
        self.warnings = []

    def __call__(self, points):
        h = HEIGHT(points)
        if (h > 0.01).any() and "heights clamped to 0.01" not in self.warnings:
            self.warnings.append("heights clamped to 0.01")
        return np.minimum(h, 0.01)


def test_a_sources_warnings_are_the_bakes_once():
    """A source's own warnings follow the bake's (core.displacement.source_warnings), once,
    in an ordinary bake and in a set of tiles; a source without any adds none."""
    v, t, uv = grid(3, 3, lambda x, y: np.stack([1.1 + 0.4 * x, 0.1 + 0.4 * y], 1))
    uv[t[0]] = uv[t[0, 0]]
    settings = BakeSettings(width=16, height=16)
    skipped = ["3 triangles with no UV area (zero or broken UVs) were not baked"]
    alone = bake(soup_of([(v, t, uv - np.array([1.0, 0.0]))]), Clamping(), settings)
    assert alone.warnings == skipped + ["heights clamped to 0.01"]
    assert bake(soup_of([(v, t, uv - np.array([1.0, 0.0]))]), HEIGHT, settings).warnings == skipped
    # the grid in tile 1002 and a copy beside it in tile 1003
    parts = [(v, t, uv), (v + np.array([2.0, 0.0, 0.0]), t, uv + np.array([1.0, 0.0]))]
    result, tiles = bake_udim(soup_of(parts), Clamping(), settings)
    assert sorted(tiles) == [1002, 1003]
    assert result.warnings == ["6 triangles with no UV area (zero or broken UVs) were not baked",
                               "heights clamped to 0.01"]


def test_a_grazed_tile_is_baked_as_background_and_a_set_without_texels_is_refused():
    # a sliver crossing into tile 1002 by less than half a texel: tile 1002 has no covered
    # texel of its own, but its margin reaches the island across the border
    w = 16
    v, t, uv = grid(2, 2, lambda x, y: np.stack([0.2 + (0.8 + 0.4 / w) * x, 0.2 + 0.6 * y], 1))
    result, tiles = bake_udim(soup_of([(v, t, uv)]), HEIGHT, BakeSettings(width=w, height=w, margin=3))
    assert result.tiles == [1001, 1002]
    cov = tiles[1002][1]
    assert not cov.any()
    colours = tiles[1002][0]["displaced_normal"]
    assert not np.allclose(colours[8, 0], (0.5, 0.5, 1.0))  # the margin from tile 1001
    assert np.allclose(colours[8, 5], (0.5, 0.5, 1.0))  # beyond the margin: neutral
    tiny = np.array([[[1.2, 1.2], [1.2001, 1.2], [1.2, 1.2001]]])
    soup = TriangleSoup(np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]]], float), np.tile([0, 0, 1.0], (1, 3, 1)),
                        tiny, np.tile([1, 0, 0, 1.0], (1, 3, 1)))
    with pytest.raises(MeshError, match="the UV map covers no texel"):
        bake_udim(soup, HEIGHT, BakeSettings(width=8, height=8))


def test_uvs_a_rounding_error_outside_a_tile_belong_to_it():
    """UVs within tolerances.UV (1e-5) of a tile's border, outside it, count as inside: in the
    tile checks (no neighbouring tile touched, none refused, no hint for the 0..1 square) and in
    the bake (the rasterizer covers no texel of the tile beyond, at any map size: the
    tolerance is less than half a texel of the largest map). A grid in tile 1002 whose border
    UVs lie 1e-7 outside it (a float32 rounding) bakes as the same grid exactly inside."""
    from displaced_normals.core import tolerances
    from displaced_normals.core.settings import MAX_SIZE
    assert tolerances.UV == 1e-5 and tolerances.UV * MAX_SIZE < 0.5
    below = np.array([[[1.2, -8.8e-8], [1.8, -8.8e-8], [1.5, 0.7]]])  # Smart UV Project's Suzanne
    assert tiles_of(below) == [1002]
    assert tiles_of(np.array([[[9.2, 0.2], [10.0 + 9.5e-7, 0.2], [9.5, 0.6]]])) == [1010]  # u near 10
    assert tiles_of(np.array([[[0.2, 0.2], [1.0 + 9e-6, 0.2], [0.5, 1.0 + 9e-6]]])) == [1001]
    assert tile_hint(np.array([[[0.2, 0.2], [1.0 + 1e-7, 0.2], [0.5, 1.0 + 1e-7]]])) == ""
    # beyond the tolerance the next tile is touched (and below v = 0 refused)
    assert tiles_of(np.array([[[0.2, 0.2], [1.0 + 2e-5, 0.2], [0.5, 0.6]]])) == [1001, 1002]
    with pytest.raises(MeshError, match="v -2e-05 to"):
        tiles_of(below - [0.0, 2e-5 - 8.8e-8])

    v, t, uv = grid(6, 6, lambda x, y: np.stack([1.0 + x, y], 1))
    rounded = uv.copy()
    for axis, border, outward in ((0, 1.0, -1), (0, 2.0, 1), (1, 0.0, -1), (1, 1.0, 1)):
        rounded[rounded[:, axis] == border, axis] += outward * 1e-7
    assert (rounded[:, 0] < 1.0).any() and (rounded[:, 0] > 2.0).any() and (rounded[:, 1] < 0.0).any()
    assert (rounded[:, 1] > 1.0).any()
    settings = BakeSettings(width=32, height=32, maps="ALL", margin=4)
    ref, ref_tiles = bake_udim(soup_of([(v, t, uv)]), HEIGHT, settings)
    got, got_tiles = bake_udim(soup_of([(v, t, rounded)]), HEIGHT, settings)
    assert ref.tiles == got.tiles == [1002] == sorted(got_tiles)
    maps, coverage = got_tiles[1002]
    assert np.array_equal(coverage, ref_tiles[1002][1]) and coverage.all()
    for name, values in maps.items():
        assert np.abs(values - ref_tiles[1002][0][name]).max() < 1e-6, name
