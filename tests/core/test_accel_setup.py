"""The compiled per-triangle set-up (core.compiled.setup) against the numpy set-up: the same arrays,
bit for bit (vertex ids, adjacency, seams, islands, bins, ghosts...), on meshes with seams,
coincident vertices, degenerate triangles and random soups, and the same maps from a whole bake.
"""

import re

import numpy as np
import pytest

from displaced_normals.core import compiled as accel
from displaced_normals.core import seams
from displaced_normals.core.errors import MeshError
from displaced_normals.core.expression import PAPER_EXPRESSION, compile_expression
from displaced_normals.core.normals import normalize_soa
from displaced_normals.core.pipeline import BakeSettings, bake
from displaced_normals.core.raster import RasterSetup, rasterize, rasterize_pairs, region_triangles
from displaced_normals.core.soup import TriangleSoup
from displaced_normals.core.tables import channel_tables, corner_views, interpolate

from analytic import island_sphere, plane_mesh, sphere_mesh, torus, torus_mesh
from helpers import ROOT

pytestmark = [
    # the kernels and the compiled set-up loaded (skipped without numba): most tests run the set-up
    # alone, and forced to numpy for the reference (conftest.bake_path)
    pytest.mark.bake_path("numba", setup=True, baked=False),
    # the awkward soup's zero-area face: its ghosts' density ratio divides by zero (both paths)
    pytest.mark.filterwarnings("ignore:divide by zero:RuntimeWarning"),
]


def split_plane():
    """A plane whose right half's UVs are moved away (a split seam down the middle) and whose
    top row is mirrored in UV (another seam, mirrored)."""
    soup = plane_mesh(8)
    uvs = soup.uvs.copy()
    centre = soup.positions[:, :, 0].mean(axis=1)
    uvs[centre > 0.5] += [0.2, 0.0]
    top = soup.positions[:, :, 1].mean(axis=1) > 0.8
    uvs[top, :, 0] = 1.2 - uvs[top, :, 0]
    return TriangleSoup(soup.positions, soup.normals, uvs * 0.8, soup.tangents)


def awkward_soup():
    """Coincident duplicated faces (an edge of three faces and more), a triangle with two equal
    corners, -0.0 against 0.0, zero-UV-area triangles (a point and a line in UV)."""
    soup = plane_mesh(6)
    pos, nor, uvs, tan = (a.copy() for a in (soup.positions, soup.normals, soup.uvs, soup.tangents))
    pos[pos == 0.0] = -0.0  # every zero negative here, positive in the copies below
    extra = np.arange(0, len(pos), 5)
    pos = np.concatenate([pos, np.abs(pos[extra])])
    nor, tan = np.concatenate([nor, nor[extra]]), np.concatenate([tan, tan[extra]])
    uvs = np.concatenate([uvs, uvs[extra][:, ::-1]])  # the copies' UVs in reverse order: clockwise
    pos[3, 2] = pos[3, 1]  # two equal corners
    uvs[7] = uvs[7, 0]  # a UV point
    uvs[9, 2] = uvs[9, 1]  # a UV segment
    return TriangleSoup(pos, nor, uvs, tan)


def random_soup(seed, count=400):
    """Triangles with corners drawn from few points (shared edges, often more than two faces on
    one, repeated corners) and UVs drawn from few points (shared UV edges, degenerate UVs)."""
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(60, 3))
    points[:5] = 0.0
    uv_points = rng.uniform(-0.2, 1.2, size=(40, 2))
    pos = points[rng.integers(0, len(points), size=(count, 3))]
    uvs = uv_points[rng.integers(0, len(uv_points), size=(count, 3))]
    nor = np.tile([0.0, 0.0, 1.0], (count, 3, 1))
    tan = np.tile([1.0, 0.0, 0.0, 1.0], (count, 3, 1))
    return TriangleSoup(pos, nor, uvs, tan)


def fan_soup(count=3000):
    """A cone: ``count`` triangles around one apex (a vertex and a UV point of very high valence),
    plus a copy of it with every UV at one point (a mesh without a UV map) and a copy stacked on
    the same UVs (every UV edge of more than two faces)."""
    angle = np.linspace(0.0, 2 * np.pi, count + 1)
    rim = np.stack([np.cos(angle), np.sin(angle), np.zeros_like(angle)], -1)
    pos = np.stack([np.broadcast_to([0.0, 0.0, 1.0], (count, 3)), rim[:-1], rim[1:]], axis=1)
    uvs = 0.5 + 0.4 * np.concatenate([np.zeros((count, 1, 2)), pos[:, 1:, :2]], axis=1)
    pos = np.concatenate([pos, pos + [3.0, 0.0, 0.0], pos + [0.0, 3.0, 0.0]])
    uvs = np.concatenate([uvs, np.zeros_like(uvs), uvs])
    nor = np.tile([0.0, 0.0, 1.0], (len(pos), 3, 1))
    return TriangleSoup(pos, nor, uvs, np.tile([1.0, 0.0, 0.0, 1.0], (len(pos), 3, 1)))


def rounded_island_sphere():
    """island_sphere with every corner moved on its own by up to 1e-7 of the mesh's size (a mesh
    split along every edge, its corners rounded): one within tolerances.POSITION."""
    soup = island_sphere(32, 16)[0]
    rng = np.random.default_rng(5)
    moved = soup.positions + rng.uniform(-1e-7, 1e-7, soup.positions.shape)
    return TriangleSoup(moved, soup.normals, soup.uvs, soup.tangents)


SOUPS = {
    "fan": fan_soup,
    "plane": lambda: plane_mesh(6),
    "sphere": lambda: sphere_mesh(24, 12),
    "torus": lambda: torus_mesh(32, 16),
    "wrapping torus": lambda: torus(32, 16),
    "island sphere": lambda: island_sphere(32, 16)[0],
    "rounded island sphere": rounded_island_sphere,
    "split plane": split_plane,
    "awkward": awkward_soup,
    **{f"random {seed}": (lambda seed=seed: random_soup(seed)) for seed in range(4)},
}


def setup_arrays(soup, width, height, kernels):
    """Every array the set-up makes for a soup with ``kernels`` (core.compiled.Kernels: the
    real triangles' raster set-up, clipped and not, islands, bins, adjacency, seams, border
    neighbours, coverage cells, ghosts)."""
    out = {}
    fast = kernels.setup
    for clip in (True, False):
        s = RasterSetup(soup.uvs, width, height, clip=clip, kernels=kernels)
        for name in ("fixed", "area2", "winding", "box", "coef", "unbias", "oriented_area2", "active", "islands"):
            out[f"{name} {clip}"] = getattr(s, name)
        for name in ("start", "triangles", "_column"):
            out[f"bins.{name} {clip}"] = getattr(s.bins, name)
        out[f"region {clip}"] = region_triangles(s, -3, 2, width // 2, height + 5)
    s = RasterSetup(soup.uvs, width, height, kernels=kernels)
    out["surface areas"] = seams.surface_areas(soup.positions, fast)
    adjacency = seams.mesh_adjacency(soup.positions, None, fast)
    out.update(vertex=adjacency.vertex, neighbour=adjacency.neighbour, edge=adjacency.edge)
    tri, edge = seams.seam_edges(adjacency, s.fixed, s.area2, s.islands, fast)
    out.update(seam_tri=tri, seam_edge=edge, half=seams.half_seams(adjacency, s.fixed, fast))
    out["before"], out["after"] = seams.ghosts._border_neighbours(s, soup.uvs, tri, edge)
    locator = seams.CoverageLocator(s)
    out.update(cells=locator.cells, cell_triangles=locator.triangles, cell=np.array(locator.cell),
               columns=np.array(locator.columns))
    ghosts = seams.build_ghosts(soup, s, adjacency, 6.0, 3.0, 5000)
    for name in ghosts.__dataclass_fields__:
        out[f"ghosts.{name}"] = getattr(ghosts, name)
    ghost_setup = RasterSetup(ghosts.chart, width, height, clip=False, kernels=kernels)
    out.update(ghost_box=ghost_setup.box, ghost_coef=ghost_setup.coef, ghost_bins=ghost_setup.bins.triangles)
    return out


@pytest.mark.parametrize("name", list(SOUPS))
def test_the_compiled_set_up_gives_the_numpy_set_ups_arrays(name):
    soup = SOUPS[name]()
    assert accel.loaded().setup is not None
    compiled = setup_arrays(soup, 97, 64, accel.loaded())
    reference = setup_arrays(soup, 97, 64, accel.NUMPY)
    assert compiled.keys() == reference.keys()
    for key, expected in reference.items():
        got = compiled[key]
        assert got.dtype == expected.dtype and got.shape == expected.shape, (key, got.dtype, expected.dtype)
        assert np.array_equal(got, expected, equal_nan=got.dtype.kind == "f"), key
    if name in ("island sphere", "rounded island sphere", "split plane", "wrapping torus"):
        assert reference["seam_tri"].size > 0 and reference["ghosts.source"].size > 0  # the cases test seams
    assert np.array_equal(seams.vertex_ids(soup.positions), compiled["vertex"])
    if name == "awkward":
        assert (reference["area2 True"] == 0).sum() >= 2 and (reference["neighbour"] < 0).any()


def test_broken_uvs_are_skipped_alike():
    """Non-finite and far-out UVs (the raster set-up's sanity test), and a map not square."""
    rng = np.random.default_rng(7)
    uvs = rng.uniform(-0.5, 1.5, size=(300, 3, 2))
    uvs[::7, 1, 0] = np.inf
    uvs[3::11, 2, 1] = np.nan
    uvs[5::13, 0, 0] = 1e6
    uvs[6::13] = np.round(uvs[6::13] * 4) / 4  # texel-centre and corner coincidences
    for clip in (True, False):
        compiled = RasterSetup(uvs, 33, 250, clip=clip, kernels=accel.loaded())
        reference = RasterSetup(uvs, 33, 250, clip=clip)
        assert reference.skipped > 40
        for name in ("fixed", "area2", "winding", "box", "coef", "unbias", "oriented_area2", "active"):
            assert np.array_equal(getattr(compiled, name), getattr(reference, name)), name
        assert np.array_equal(compiled.islands, reference.islands)
        assert np.array_equal(compiled.bins.start, reference.bins.start)
        assert np.array_equal(compiled.bins.triangles, reference.bins.triangles)


def test_regions_find_the_same_triangles_over_many_bins():
    """Regions over several bins of a map of 1100 x 700 texels (bins of 128), inside it and
    past its border, against set-ups that clip and that do not."""
    rng = np.random.default_rng(3)
    corner = rng.uniform(-0.1, 1.05, size=(3000, 1, 2))
    uvs = corner + rng.uniform(-0.02, 0.02, size=(3000, 3, 2)) * rng.choice([1, 10], size=(3000, 1, 1))
    regions = [(0, 0, 1100, 700), (100, 120, 400, 140), (-20, -20, 10, 10), (1000, 600, 1200, 800),
               (127, 127, 129, 129), (256, 0, 384, 700), (5, 5, 6, 6)]
    for _ in range(30):
        (x0, x1), (y0, y1) = np.sort(rng.integers(-50, 1200, size=2)), np.sort(rng.integers(-50, 800, size=2))
        regions.append((int(x0), int(y0), int(x1), int(y1)))
    for clip in (True, False):
        compiled = RasterSetup(uvs, 1100, 700, clip=clip, kernels=accel.loaded())
        reference = RasterSetup(uvs, 1100, 700, clip=clip)
        assert compiled.kernels.setup is not None and reference.kernels.setup is None
        assert compiled.bins.columns * compiled.bins.rows > 20
        found = 0
        for x0, y0, x1, y1 in regions:
            got = region_triangles(compiled, x0, y0, x1, y1)
            expected = region_triangles(reference, x0, y0, x1, y1)
            assert got.dtype == expected.dtype and np.array_equal(got, expected), (x0, y0, x1, y1)
            unordered = region_triangles(compiled, x0, y0, x1, y1, ordered=False)
            assert np.array_equal(np.sort(unordered), expected), (x0, y0, x1, y1)
            found += expected.size
        assert found > 3000


def test_the_compiled_rasterizer_takes_candidates_in_any_order():
    """Overlapping triangles: the compiled rasterizer fed the regions' candidates in bin order or
    shuffled gives the numpy rasterizer's triangles and weights (its last, ascending, is the
    highest index), and the numpy interpolation's values of the winning triangle at each texel
    (triangle 0 with zero weights where uncovered), bit for bit."""
    rng = np.random.default_rng(5)
    t = 4000
    corner = rng.uniform(0.0, 1.0, size=(t, 1, 2))
    uvs = corner + rng.uniform(-0.03, 0.03, size=(t, 3, 2))
    setup = RasterSetup(uvs, 700, 500)
    tables = {"normal_raw": rng.normal(size=(t, 3, 3)).astype(np.float32), "position": rng.normal(size=(t, 3, 3)),
              "tangent": rng.normal(size=(t, 3, 4)).astype(np.float32),
              "bitangent": rng.normal(size=(t, 3, 3)).astype(np.float32)}
    islands, winding = rng.integers(0, 9, t).astype(np.int32), rng.choice([-1.0, 1.0], t).astype(np.float32)
    kernels = accel.loaded().bake
    overlapped = 0
    # a region inside the map, one past its corner (the arrays reach beyond the region)
    for x0, y0, x1, y1, pad in ((0, 0, 700, 500, 0), (100, 90, 390, 330, 0), (600, 400, 700, 500, 3)):
        expected_tri, expected_bary = rasterize(setup, x0, y0, x1, y1)  # the numpy set-up's
        expected_tri = np.pad(expected_tri, ((0, pad), (0, pad)), constant_values=-1)
        expected_bary = np.moveaxis(np.pad(expected_bary, ((0, pad), (0, pad), (0, 0))), 2, 0)
        triangle = np.where(expected_tri >= 0, expected_tri, 0)
        bary32 = [b.astype(np.float32) for b in expected_bary]
        expected = {name: interpolate(corner_views(channel_tables(table, table.dtype)), triangle,
                                  expected_bary if name == "position" else bary32)
                    for name, table in tables.items()}
        shape = expected_tri.shape
        for ids in (region_triangles(setup, x0, y0, x1, y1, ordered=False),
                    rng.permutation(region_triangles(setup, x0, y0, x1, y1))):
            tri, bary = np.full(shape, -1, dtype=np.int32), np.zeros((3,) + shape)
            out = {"bary32": np.empty((3,) + shape, np.float32), "normal_raw": np.empty((3,) + shape, np.float32),
                   "normal": np.empty((3,) + shape, np.float32), "position": np.empty((3,) + shape),
                   "label": np.empty(shape, np.int32), "wind": np.empty(shape, np.float32),
                   "tangent": np.empty((4,) + shape, np.float32), "bitangent": np.empty((3,) + shape, np.float32)}
            kernels.raster_tile(setup.coef, setup.unbias, setup.oriented_area2, setup.box,
                                np.ascontiguousarray(ids, dtype=np.int64), x0, y0, x1, y1, x0, y0,
                                tables["normal_raw"], tables["position"], tables["tangent"], tables["bitangent"],
                                islands, winding, tri, bary, *out.values())
            assert np.array_equal(tri, expected_tri), (x0, y0, x1, y1)
            assert np.array_equal(bary, expected_bary)
            assert np.array_equal(out["bary32"], np.array(bary32))
            for name, values in expected.items():
                assert np.array_equal(out[name], np.array(values)), name
            assert np.array_equal(out["normal"], np.array(normalize_soa(expected["normal_raw"])))
            assert np.array_equal(out["label"], islands[triangle]) and np.array_equal(out["wind"], winding[triangle])
        overlapped += int((rasterize_count(setup, x0, y0, x1, y1) > 1).sum())
    assert overlapped > 1000


def rasterize_count(setup, x0, y0, x1, y1):
    """How many triangles cover each texel of a region."""
    row, col, _, _ = rasterize_pairs(setup, x0, y0, x1, y1)
    count = np.zeros((y1 - y0, x1 - x0), dtype=np.int64)
    np.add.at(count, (row, col), 1)
    return count


def test_vertex_ids_number_the_distinct_positions():
    """Both paths number the distinct positions in order of first occurrence; -0.0 equals 0.0."""
    positions = np.array([[[1.0, 0.0, 0.0], [0.0, -0.0, 2.0], [0.0, 0.0, 2.0]],
                          [[-1.0, 5.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -3.0]]])
    assert accel.loaded().setup is not None
    assert seams.vertex_ids(positions, fast=accel.loaded().setup).tolist() == [[0, 1, 1], [2, 0, 3]]
    assert seams.vertex_ids(positions).tolist() == [[0, 1, 1], [2, 0, 3]]


def test_points_within_the_tolerance_are_one_on_both_paths():
    """The compiled near_roots against the numpy twin and against every pair compared: clouds of
    points on a lattice of about the tolerance (near pairs across cell borders, chains, groups)."""
    from displaced_normals.core import weld
    from displaced_normals.core.compiled import setup as fast_setup
    rng = np.random.default_rng(11)
    tol = 1e-6
    joined = 0
    for _ in range(60):
        n = int(rng.integers(2, 300))
        points = rng.integers(0, 6, (n, 3)) * tol * rng.choice([0.5, 1.0, 3.0]) + rng.normal(0, 0.2 * tol, (n, 3))
        group = rng.integers(0, 3, n)
        lo, cell = points.min(axis=0), weld.CELL_WIDTH * tol
        got = fast_setup.near_roots(points, group, lo, cell, tol)
        np.testing.assert_array_equal(got, weld.near_roots_numpy(points, group, lo, cell, tol))
        near = (np.abs(points[:, None] - points[None]) <= tol).all(axis=-1) & (group[:, None] == group[None])
        label = np.arange(n)
        while True:  # each point's smallest index reachable through near pairs
            new = np.minimum(label, np.where(near, label[None, :], n).min(axis=1))
            if np.array_equal(new, label):
                break
            label = new
        np.testing.assert_array_equal(got, label)
        joined += int((got != np.arange(n)).sum())
    assert joined > 1000
    # a soup whose corners are rounded apart: the exact soup's ids, on both paths
    exact = seams.vertex_ids(island_sphere(32, 16)[0].positions)
    rounded = rounded_island_sphere().positions
    assert np.unique(rounded.reshape(-1, 3), axis=0).shape[0] == rounded.size // 3  # no two corners equal
    np.testing.assert_array_equal(seams.vertex_ids(rounded, fast=fast_setup), exact)
    np.testing.assert_array_equal(seams.vertex_ids(rounded), exact)


@pytest.mark.bake_path("numba", setup=True)  # both bakes: the reference has the numpy set-up only
@pytest.mark.parametrize("surface,overrides", [
    ("island sphere", dict()),
    ("island sphere", dict(margin_type="ADJACENT_FACES", bitangent="VERTEX")),
    ("wrapping torus", dict(samples=4)),
    ("split plane", dict(method="SMOOTH", margin_type="ADJACENT_FACES")),
    ("rounded island sphere", dict(method="SMOOTH", margin_type="ADJACENT_FACES")),
    ("awkward", dict(space="OBJECT", maps="ALL")),
])
def test_a_bake_with_the_compiled_set_up_gives_the_same_maps(monkeypatch, surface, overrides):
    settings = BakeSettings(**{**dict(width=160, height=96, method="PAPER", margin_type="EXTEND", margin=4,
                                      tile=64), **overrides})
    soup, displacement = SOUPS[surface](), compile_expression(PAPER_EXPRESSION)
    accel.prepare(displacement, accel.COMPILE_EXPRESSIONS_FROM)
    compiled = bake(soup, displacement, settings)
    calls = []

    def numpy_set_up(texels, triangles, early=None, decide=accel.decide):
        """The bake's own decision, but the numpy set-up (``early`` not called: the seams' matching
        too by numpy's set-up)."""
        kernels = decide(texels, triangles)
        calls.append(kernels.setup)
        return accel.Kernels(kernels.bake, None, kernels.path, kernels.seconds)
    with monkeypatch.context() as m:
        m.setattr(accel, "decide", numpy_set_up)
        reference = bake(soup, displacement, settings)
    assert calls and calls[0] is not None and compiled.path == reference.path and compiled.path.startswith("numba")
    assert np.array_equal(compiled.coverage, reference.coverage) and compiled.coverage.any()
    assert compiled.maps.keys() == reference.maps.keys()
    for name in reference.maps:
        assert np.array_equal(compiled.maps[name], reference.maps[name], equal_nan=True), name


_SETUP_LOADING = """
import sys
sys.path.insert(0, {root!r})
sys.path.insert(0, {tests!r})
import bake
bake.load_package()
from displaced_normals.core import compiled as accel
from displaced_normals.core.expression import compile_expression
from displaced_normals.core.pipeline import BakeSettings, bake as run
from analytic import torus_mesh
soup = torus_mesh(24, 12)
settings = BakeSettings(width=1024, height=512, method="PAPER", margin_type="EXTEND")
run(soup, compile_expression("0.01 * sin(20 * u)"), settings)
print("setup" in accel._state)
accel.SETUP_FROM = len(soup)
result = run(soup, compile_expression("0.01 * sin(20 * u)"), settings)
print("setup" in accel._state, result.timings.get("compile", 0) > 0)
"""


def test_the_set_up_is_compiled_for_large_meshes_only():
    """A bake of a mesh under SETUP_FROM triangles leaves the set-up kernels unloaded (their
    first compile takes seconds); one of a mesh that large loads them, in its compile stage."""
    import subprocess
    import sys
    code = _SETUP_LOADING.format(root=str(ROOT), tests=str(ROOT / "tests"))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "True", "True"]


@pytest.mark.parametrize("name", list(SOUPS))
def test_vertex_ids_through_the_mesh_vertices_are_the_corners_own(name, monkeypatch):
    """The compiled set-up's ids hashed per vertex (the soup's vertex_index) equal those hashed
    per corner, bit for bit: for the vertices of the positions, for vertices split into several
    at one position (equal positions must still meet), and for an index that does not describe
    the positions (two corners of one vertex apart: the set-up hashes the corners instead)."""
    soup = SOUPS[name]()
    fast = accel.loaded().setup
    assert fast is not None
    corners = soup.positions.reshape(-1, 3) + 0.0
    expected = seams.vertex_ids(soup.positions)
    _, of_position = np.unique(corners, axis=0, return_inverse=True)
    of_position = of_position.reshape(-1, 3)
    split = of_position * 2 + np.arange(of_position.size).reshape(-1, 3) % 2  # two vertices per position
    wrong = np.zeros_like(of_position)
    describing = [of_position, split] + ([soup.vertex_index] if soup.vertex_index is not None else [])
    indices = describing + [wrong]
    bits = np.ascontiguousarray(corners).view(np.int64)
    for index in describing:  # the kernel itself, whatever vertex_ids chooses
        got = fast.vertex_rows(bits, index.ravel().astype(np.int64), int(index.max()) + 1)
        assert np.array_equal(got, fast.distinct_rows(bits)[0])
    assert fast.vertex_rows(bits, wrong.ravel(), 1).size == 0
    hashed = []
    monkeypatch.setattr(fast, "vertex_rows", lambda *a, _f=fast.vertex_rows: hashed.append(1) or _f(*a))
    for index in indices:
        hashed.clear()
        assert np.array_equal(seams.vertex_ids(soup.positions, index, fast), expected)
        assert hashed == [1]  # vertex_ids tried the vertices first
    adjacency = seams.mesh_adjacency(soup.positions, None, fast)
    for index in indices:
        with_index = seams.mesh_adjacency(soup.positions, index, fast)
        assert np.array_equal(with_index.neighbour, adjacency.neighbour)
        assert np.array_equal(with_index.edge, adjacency.edge)
    # the numpy path sorts the positions; the index changes nothing
    assert np.array_equal(seams.vertex_ids(soup.positions, wrong), seams.vertex_ids(soup.positions))


def test_the_vertex_index_check_finds_one_stray_corner():
    """One corner moved off its vertex's position: the per-vertex hashing is refused (empty),
    and vertex_ids tells that corner apart (moved beyond tolerances.POSITION), or keeps it
    with its vertex (moved by a rounding)."""
    soup = plane_mesh(6)
    fast = accel.loaded().setup
    assert soup.vertex_index is not None and fast is not None
    positions = soup.positions.copy()
    positions[7, 1] += 1e-9
    rounded = seams.vertex_ids(positions, soup.vertex_index, fast)
    assert np.array_equal(rounded, seams.vertex_ids(soup.positions))
    positions[7, 1] += 1e-4
    bits = np.ascontiguousarray(positions.reshape(-1, 3) + 0.0).view(np.int64)
    count = int(soup.vertex_index.max()) + 1
    assert fast.vertex_rows(bits, soup.vertex_index.ravel(), count).size == 0
    assert fast.vertex_rows(np.ascontiguousarray(soup.positions.reshape(-1, 3) + 0.0).view(np.int64),
                            soup.vertex_index.ravel(), count).size == bits.shape[0]
    ids = seams.vertex_ids(positions, soup.vertex_index, fast)
    assert np.array_equal(ids, seams.vertex_ids(positions))
    assert (ids == ids[7, 1]).sum() == 1  # the stray corner is alone at its position
    far = soup.vertex_index.copy()
    far[far == far[0, 0]] = 10 ** 12  # a vertex index far beyond the corners: hashed by corner
    assert np.array_equal(seams.vertex_ids(soup.positions, far, fast), seams.vertex_ids(soup.positions))


@pytest.mark.parametrize("index, words", [
    (np.zeros((2, 2), dtype=np.int64), "vertex_index must be (t, 3) integers"),
    (np.zeros((2, 3)), "vertex_index must be (t, 3) integers"),
    (-np.ones((2, 3), dtype=np.int64), "vertex_index must not be negative"),
])
def test_a_soups_vertex_index_is_checked(index, words):
    pos = np.zeros((2, 3, 3))
    nor = np.tile([0.0, 0.0, 1.0], (2, 3, 1))
    with pytest.raises(MeshError, match=re.escape(words)):
        TriangleSoup(pos, nor, pos[..., :2], vertex_index=index)
