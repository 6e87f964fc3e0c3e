"""The compiled path (core/compiled/__init__.py, core/compiled/kernels.py: numba) against the numpy path.

Every accelerated stage must give the numpy path's maps within 1e-5 in the encoded colour (the
kernels repeat the numpy operations in order and precision, so most cases agree bit for bit),
the same coverage and the same refusals. Cases cover both methods, both spaces, DirectX green,
per-vertex bitangents, blur, both margin types, all maps, sub-samples, ghost samples across seams
(the four-island sphere), a torus whose UV square wraps, odd map sizes (tiles one texel wide) and
UDIM tiles. Expressions compiled to scalar kernels are checked against the numpy closures on
random points, special values included.
"""

import os
import subprocess
import sys

import numpy as np
import pytest

from displaced_normals.core import compiled as accel
from displaced_normals.core.displacement import PointFunction
from displaced_normals.core.errors import DisplacementError
from displaced_normals.core.expression import PAPER_EXPRESSION, compile_expression
from displaced_normals.core.pipeline import BakeSettings, bake, drive
from displaced_normals.core.udim import UdimBake

from analytic import island_sphere, plane_mesh, sphere_mesh, torus_mesh
from helpers import PATHS_TOLERANCE as TOLERANCE
from helpers import ROOT, assert_same_maps

# the kernels loaded (small bakes then use them; skipped without numba) and no bake run unless a
# test says otherwise: those comparing the two paths take both (conftest.bake_path)
pytestmark = pytest.mark.bake_path("numba", baked=False)


ALL_KINDS = ("point", "grid", "derivatives")


def both_paths(soup, displacement, settings):
    # compiled whatever the map's size
    accel.prepare(displacement, accel.COMPILE_EXPRESSIONS_FROM, ALL_KINDS)
    compiled = bake(soup, displacement, settings)
    with accel.numpy_path():
        reference = bake(soup, displacement, settings)
    return compiled, reference


CASES = [
    ("torus", dict()),
    ("torus", dict(space="OBJECT")),
    ("torus", dict(green="DIRECTX", bitangent="VERTEX")),
    ("torus", dict(blur=2)),
    ("torus", dict(maps="ALL")),
    ("islands", dict()),
    ("islands", dict(margin_type="ADJACENT_FACES")),
    ("islands", dict(blur=1, space="OBJECT")),
    ("islands", dict(samples=4)),
    ("islands", dict(method="SMOOTH", margin_type="ADJACENT_FACES")),
    ("sphere", dict(method="SMOOTH")),
    ("torus", dict(method="SMOOTH", green="DIRECTX", bitangent="VERTEX")),
    ("islands", dict(method="SMOOTH", space="OBJECT", margin_type="ADJACENT_FACES")),
    ("torus", dict(method="SMOOTH", maps="ALL")),
    ("plane", dict(margin_type="ADJACENT_FACES", samples=4)),
    ("islands", dict(maps="height,displacement", margin_type="ADJACENT_FACES")),
    ("islands", dict(method="SMOOTH", maps="height,displacement", margin_type="ADJACENT_FACES", samples=4)),
    ("torus", dict(maps="curvature")),
    ("islands", dict(method="SMOOTH", maps="curvature", margin_type="ADJACENT_FACES")),
    ("torus", dict(method="SMOOTH", maps="curvature", samples=4)),
]
SOUPS = {
    "torus": lambda: torus_mesh(48, 24),
    "islands": lambda: island_sphere(32, 16)[0],
    "sphere": lambda: sphere_mesh(24, 12),
    "plane": lambda: plane_mesh(6),
}


@pytest.mark.bake_path("both")
@pytest.mark.parametrize("surface,overrides", CASES, ids=[f"{s}-{'-'.join(f'{k}={v}' for k, v in o.items()) or 'paper'}"
                                                          for s, o in CASES])
def test_the_compiled_path_gives_the_numpy_paths_maps(surface, overrides):
    settings = dict(width=193, height=131, method="PAPER", margin_type="EXTEND", margin=4, tile=64)
    settings.update(overrides)
    compiled, reference = both_paths(SOUPS[surface](), compile_expression(PAPER_EXPRESSION), BakeSettings(**settings))
    assert_same_maps(compiled, reference)


@pytest.mark.bake_path("both")
def test_other_sources_and_heights_agree_too():
    """A plain function (no compiled expression: the generic gather) and a height expression."""
    soup = island_sphere(32, 16)[0]
    settings = BakeSettings(width=160, height=160, method="PAPER", margin_type="EXTEND", tile=48)
    function = PointFunction(lambda P, N, u, v: 0.03 * np.sin(9 * P[:, 0]) * np.cos(7 * u))
    for source in (function, compile_expression("0.02 * sin(40 * u) * cos(30 * v) + 0.01 * Px * Nz")):
        assert_same_maps(*both_paths(soup, source, settings))


@pytest.mark.bake_path("numba")
def test_the_compiled_neighbour_differences_give_the_numpy_ones(monkeypatch):
    """core.compiled.surface.neighbour_differences against core.smooth._neighbour_differences on
    every tile of a compiled bake (a source without derivatives, baked margins: ghost samples
    and seams): the same rows kept, their differences within 1e-12 of the values' size."""
    import dataclasses
    import types

    from displaced_normals.core import smooth
    original = smooth._compiled_differences
    seen = {"tiles": 0, "kept": 0, "points": 0}

    def both(stencil, offsets, compiled):
        differences, good = original(stencil, offsets, compiled)
        fast = [(differences[a, 6:9], good[a], differences[a, :3], differences[a, 3:6]) for a in (0, 1)]
        numpy_surface = types.SimpleNamespace(kernels=types.SimpleNamespace(bake=None))
        slow = smooth._neighbour_differences(dataclasses.replace(stencil, surface=numpy_surface), offsets)
        for (d, g, s, t), (d2, g2, s2, t2) in zip(fast, slow):
            assert np.array_equal(g, g2)
            for a, b in ((d, d2), (s, s2), (t, t2)):
                finite = np.isfinite(b)
                assert np.array_equal(finite, np.isfinite(a))
                assert np.abs(a[finite] - b[finite]).max(initial=0) <= 1e-12 * (1 + np.abs(b[finite]).max(initial=0))
            seen["kept"] += int(g.sum())
            seen["points"] += g.size
        seen["tiles"] += 1
        return differences, good
    monkeypatch.setattr(smooth, "_compiled_differences", both)
    soup = island_sphere(32, 16)[0]
    function = PointFunction(lambda P, N, u, v: 0.03 * np.sin(9 * P[:, 0]) * np.cos(7 * u))
    accel.prepare(function, accel.COMPILE_EXPRESSIONS_FROM, ALL_KINDS)
    result = bake(soup, function, BakeSettings(width=160, height=160, margin_type="ADJACENT_FACES", tile=48))
    assert result.path.startswith("numba")
    assert seen["tiles"] > 4 and 0.5 * seen["points"] < seen["kept"] < seen["points"]


@pytest.mark.bake_path("numba")
@pytest.mark.parametrize("height", [False, True])
def test_the_compiled_neighbour_rates_give_the_numpy_ones(monkeypatch, height):
    """core.compiled.surface.neighbour_rates (the rows kept, turned, as rates) against
    core.smooth's numpy path on every tile of a compiled bake (a source without derivatives, an
    offset and a height, baked margins): the same texels kept, the rates and the base's
    differences within 1e-12 of their size."""
    import dataclasses
    import types

    from displaced_normals.core import smooth
    original = smooth._neighbour_rates
    seen = {"tiles": 0}

    def both(stencil, displacement, scale, want_offsets):
        numpy_surface = types.SimpleNamespace(kernels=types.SimpleNamespace(bake=None))
        copy = dataclasses.replace(stencil, surface=numpy_surface,
                                   base_differences=[d.copy() for d in stencil.base_differences])
        if copy.sensitivity is None:
            copy.sensitivity = smooth.sensitivities(stencil.surface, stencil.centre.soup, displacement, scale,
                                                    stencil.size)
        slow = original(copy, displacement, scale, want_offsets)
        fast = original(stencil, displacement, scale, want_offsets)
        for a, b in list(zip(fast[1], slow[1])) + list(zip(stencil.base_differences, copy.base_differences)):
            finite = np.isfinite(b)
            assert np.array_equal(finite, np.isfinite(a))
            assert np.abs(a[finite] - b[finite]).max(initial=0) <= 1e-12 * (1 + np.abs(b[finite]).max(initial=0))
        seen["tiles"] += 1
        return fast
    monkeypatch.setattr(smooth, "_neighbour_rates", both)
    soup = island_sphere(32, 16)[0]
    if height:
        function = PointFunction(lambda P, N, u, v: 0.03 * np.sin(9 * P[:, 0]) * np.cos(7 * u))
    else:
        function = PointFunction(lambda P, N, u, v: 0.02 * np.stack([np.sin(8 * P[:, 1]), np.cos(5 * v),
                                                                     P[:, 0] * P[:, 2]], 1))
    accel.prepare(function, accel.COMPILE_EXPRESSIONS_FROM, ALL_KINDS)
    result = bake(soup, function, BakeSettings(width=160, height=160, margin_type="ADJACENT_FACES", tile=48))
    assert result.path.startswith("numba") and seen["tiles"] > 4


@pytest.mark.bake_path("both")
@pytest.mark.parametrize("margin_type", ["EXTEND", "ADJACENT_FACES"])
def test_a_source_without_derivatives_agrees_with_the_smooth_method(margin_type):
    """The smooth method's neighbour differences (a halo of values around each tile) on the
    compiled encoder: the tiles' own texels only, as the numpy path bakes them."""
    soup = island_sphere(32, 16)[0]
    settings = BakeSettings(width=160, height=160, margin_type=margin_type, tile=48)
    function = PointFunction(lambda P, N, u, v: 0.03 * np.sin(9 * P[:, 0]) * np.cos(7 * u))
    assert_same_maps(*both_paths(soup, function, settings))


@pytest.mark.bake_path("both")
def test_udim_tiles_agree():
    soup = torus_mesh(32, 16)
    soup.uvs[:, :, 0] = soup.uvs[:, :, 0] * 2.0  # two tiles side by side: 1001 and 1002
    settings = BakeSettings(width=96, height=96, method="PAPER", margin_type="EXTEND")
    results = {}
    for path in ("numba", "numpy"):
        maps = {}

        def consume(number, result, maps=maps):
            maps[number] = result.maps["displaced_normal"].copy()
        run = UdimBake(soup, compile_expression(PAPER_EXPRESSION), settings)
        if path == "numpy":
            with accel.numpy_path():
                out = drive(run.steps(consume))
        else:
            out = drive(run.steps(consume))
        results[path] = (out, maps)
    (fast, fast_maps), (slow, slow_maps) = results["numba"], results["numpy"]
    assert fast.path.startswith("numba") and slow.path.startswith("numpy")
    assert sorted(fast_maps) == sorted(slow_maps) == [1001, 1002]
    for number in fast_maps:
        assert np.abs(fast_maps[number] - slow_maps[number]).max() <= TOLERANCE


@pytest.mark.bake_path("both")
def test_non_finite_displacement_is_counted_alike():
    soup = torus_mesh(24, 12)
    settings = BakeSettings(width=64, height=64, method="PAPER", margin_type="EXTEND", tile=32)
    expression = compile_expression("0.01 * sqrt(u - 0.5)")  # NaN on the left half
    messages = []
    for context in (accel.numpy_path, None):
        with pytest.raises(DisplacementError) as error:
            if context is None:
                bake(soup, expression, settings)
            else:
                with context():
                    bake(soup, expression, settings)
        messages.append(str(error.value))
    assert messages[0] == messages[1]
    assert "2048 texels" in messages[0]  # 32 of the 64 columns, every row


SPECIAL = [
    "1 / (u - u)", "(u - u) / (u - u)", "sqrt(-u)", "log(0 * u)", "log(-u)", "pow(-u, 0.5)", "pow(-u, 2)",
    "(-u) ** 3", "u ** -1", "floor(u * 10) % 3", "(u - 0.5) % -0.3", "u % 0", "min(u, (u - u) / (u - u))",
    "max(v, u, 0.5)", "clamp(u * 3 - 1, 0, 1)", "mix(u, v, Px)", "atan2(Py, Px) + asin(u) - acos(v)",
    "exp(800 * u)", "tan(Nx * 1.5707963)", "1 if u < v <= 0.5 else -2 ** 3", "(u > 0.3) + (v >= 0.7) - (u <= v)",
    "abs(Px - Nz) * -pi", "1 if (u - u) / (u - u) else 2",
]


# Blender's noise (core.noise): its scalar code in the kernels against its numpy twin
NOISE = ["(noise(Px, Py, Pz, 8) - 0.5) * 0.05", "noise(2 * Px + u, Py * Py, sin(Pz), 3.3, 2.5, 0.7, 2.2, 0.8) * Nx",
         "0.01 * noise(Px, Py, Pz), 0.02 * noise(Px + 5, Py, Pz, 4, 1), noise(u * 1e5, v, 0, 10, 0)"]


@pytest.mark.parametrize("text", SPECIAL + NOISE + [PAPER_EXPRESSION])
def test_compiled_expressions_give_the_closures_values(text):
    expression = compile_expression(text)
    rng = np.random.default_rng(7)
    k = 4001
    P, N = rng.normal(size=(k, 3)), rng.normal(size=(k, 3))
    u, v = rng.random(k), rng.random(k)
    u[:5] = [0.0, 0.5, 1.0, 0.3, 0.7]
    accel.prepare(expression, accel.COMPILE_EXPRESSIONS_FROM)
    assert accel.expression_kernel(expression) is not None
    fast = expression.evaluate(P, N, u, v)
    with accel.numpy_path():
        slow = expression.evaluate(P, N, u, v)
    assert fast.shape == slow.shape
    assert np.array_equal(np.isnan(fast), np.isnan(slow))
    assert np.array_equal(np.isinf(fast) & (fast > 0), np.isinf(slow) & (slow > 0))
    finite = np.isfinite(slow)
    np.testing.assert_allclose(fast[finite], slow[finite], rtol=1e-12, atol=1e-300)


@pytest.mark.parametrize("text", SPECIAL + NOISE + [PAPER_EXPRESSION,
                                                   "Px * sin(u * 40) + Nz, cos(v * 30) * Ny, sqrt(abs(Pz))"])
def test_compiled_derivatives_give_the_dual_numbers(text):
    """The derivative kernel (core.compiled.emit.derivative_source, the smooth method's) against
    the Dual numbers of core.expression.dual on random points and directions, special values
    included: the same values and rates, non-finite where they are (a kink's rate is what the
    smooth method differences instead), within 1e-12 elsewhere (its sines and cosines are the
    grid kernel's, within a last bit of numpy's)."""
    from displaced_normals.core.displacement import SurfaceDirection, SurfacePoints
    expression = compile_expression(text)
    rng = np.random.default_rng(11)
    k = 3001
    P, N, uv = rng.normal(size=(k, 3)), rng.normal(size=(k, 3)), rng.random((k, 2))
    uv[:5, 0] = [0.0, 0.5, 1.0, 0.3, 0.7]
    points = SurfacePoints(triangle=np.zeros(k, np.intp), barycentric=np.full((k, 3), 1 / 3), position=P,
                           normal=N, uv=uv, soup=None)
    directions = [SurfaceDirection(position=rng.normal(size=(k, 3)), normal=rng.normal(size=(k, 3)),
                                   uv=rng.normal(size=(k, 2)), barycentric=np.zeros((k, 3))) for _ in range(2)]
    accel.prepare(expression, accel.COMPILE_EXPRESSIONS_FROM, ("derivatives",))
    assert accel.expression_kernel(expression, derivatives=True) is not None
    fast = expression.derivatives(points, directions)
    with accel.numpy_path():
        slow = expression.derivatives(points, directions)
    for a, b in zip([fast[0], *fast[1]], [slow[0], *slow[1]]):
        assert a.shape == b.shape
        assert np.array_equal(np.isnan(a), np.isnan(b))
        assert np.array_equal(np.isinf(a) & (a > 0), np.isinf(b) & (b > 0))
        finite = np.isfinite(b)
        np.testing.assert_allclose(a[finite], b[finite], rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("text", SPECIAL + [PAPER_EXPRESSION, "Px * sin(u * 40) + Nz, cos(v * 30) * Ny, sqrt(abs(Pz))",
                                  "atan2(Py, Px) * pow(abs(Pz) + 1, Nx) % 0.3 + (1 if Px < Py else 0.5 * Px)"])
def test_compiled_second_derivatives_give_the_jets(text):
    """The second-order kernel (core.compiled.emit.second_derivative_source, the curvature
    map's) against the Jets of core.expression.jet on random points and first and second rates,
    special values included: non-finite where they are, within 1e-12 elsewhere."""
    from displaced_normals.core.expression.jet import Jet
    expression = compile_expression(text)
    rng = np.random.default_rng(12)
    k = 3001

    def variable(width):
        return Jet(rng.normal(size=(width, k)), rng.normal(size=(width, k, 2)), rng.normal(size=(width, k, 3)))
    P, N, uv = variable(3), variable(3), variable(2)
    uv.value[0, :5] = [0.0, 0.5, 1.0, 0.3, 0.7]
    accel.prepare(expression, accel.COMPILE_EXPRESSIONS_FROM, ("second",))
    assert accel.expression_kernel(expression, second=True) is not None
    fast = expression.second_derivatives(P, N, uv)
    with accel.numpy_path():
        slow = expression.second_derivatives(P, N, uv)
    assert len(fast) == len(slow) == expression.components
    for f, s in zip(fast, slow):
        for a, b in ((f.value, s.value), (f.first, s.first), (f.second, s.second)):
            a, b = np.broadcast_to(a, np.shape(b) if b is not None else np.shape(a)), b
            b = np.zeros(np.shape(a)) if b is None else np.broadcast_to(b, np.shape(a))
            assert np.array_equal(np.isnan(a), np.isnan(b))
            assert np.array_equal(np.isinf(a) & (a > 0), np.isinf(b) & (b > 0))
            finite = np.isfinite(b)
            np.testing.assert_allclose(a[finite], b[finite], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("surface", ["torus", "sphere", "jittered", "ellipsoid"])
def test_the_smooth_kernels_give_the_numpy_base(surface):
    """core.compiled.surface against core.smooth and core.curvature: the per-triangle tables (the
    height's polynomials, the frames, the vertex shape operators), the fold check, the base at
    the texels and the stencil's moves, within 1e-9 (the same operations, per triangle or texel
    instead of per array), on meshes with and without exact normals. The compiled table's
    columns are the numpy layout's."""
    from displaced_normals.core import smooth
    from displaced_normals.core.compiled import surface as compiled_surface
    from displaced_normals.core.raster import RasterSetup, rasterize
    from displaced_normals.core.soup import TriangleSoup

    from analytic import ellipsoid_mesh
    if surface == "jittered":
        base = torus_mesh(40, 20)
        rng = np.random.default_rng(5)
        normals = base.normals + rng.normal(scale=0.05, size=base.normals.shape)
        soup = TriangleSoup(base.positions + rng.normal(scale=0.003, size=base.positions.shape),
                            normals / np.linalg.norm(normals, axis=2, keepdims=True), base.uvs, base.tangents)
    else:
        soup = {"torus": lambda: torus_mesh(48, 24), "sphere": lambda: sphere_mesh(40, 20),
                "ellipsoid": lambda: ellipsoid_mesh(40, 20)}[surface]()
    size = 96
    kernels = accel.loaded()
    assert kernels.compiled
    numpy_setup, compiled_setup = RasterSetup(soup.uvs, size, size), RasterSetup(soup.uvs, size, size, kernels=kernels)
    reference, fast = smooth.SmoothSurface(soup, numpy_setup), smooth.SmoothSurface(soup, compiled_setup)
    assert {name: rows.start for name, (rows, _) in fast.layout.items()} == compiled_surface.COLUMNS
    for name, table in reference.tables.items():
        np.testing.assert_allclose(fast.tables[name], table, rtol=0, atol=1e-9, err_msg=name)
    np.testing.assert_array_equal(fast.curved, reference.curved)
    # the fold check and the base agree but on triangles without area (two corners at one point,
    # the poles of these meshes), whose tangents' cross product is rounding on one edge
    np.testing.assert_array_equal(fast.smooth[fast.curved], reference.smooth[fast.curved])
    fast.smooth = reference.smooth
    tri, bary = rasterize(numpy_setup, 0, 0, size, size)
    covered = tri >= 0
    tri, bary = tri[covered].astype(np.intp), bary[covered]
    tri, bary = tri[reference.curved[tri]], bary[reference.curved[tri]]
    uv = np.random.default_rng(2).random((tri.size, 2))
    for step in (None, smooth.STEPS["float32"]):
        a = smooth.make_stencil(reference, soup, tri, bary, uv, (size, size), step)
        b = smooth.make_stencil(fast, soup, tri, bary, uv, (size, size), step)
        pairs = [(a.base, b.base), (a.base_normal, b.base_normal), (a.step, b.step),
                 (a.base_differences, b.base_differences)]
        pairs += [(getattr(d, n), getattr(e, n)) for d, e in zip(a.directions, b.directions)
                  for n in ("position", "normal", "uv", "barycentric")]
        for x, y in pairs:
            np.testing.assert_allclose(np.asarray(y), np.asarray(x), rtol=0, atol=1e-9)


def test_the_compiled_table_is_its_numpy_twins():
    """core.compiled.surface.triangle_table writes the columns of the (t, ROWS) table that the
    numpy path's set-up (SmoothSurface._numpy_tables) computes from the same mesh (a jittered
    one, mirrored UVs among them), within the rounding of the face normal's length; and the
    compiled table's other columns are what the compiled kernels give in arrays of their own."""
    from displaced_normals.core import curvature, smooth
    from displaced_normals.core.raster import RasterSetup
    from displaced_normals.core.soup import TriangleSoup
    base = torus_mesh(30, 16)
    rng = np.random.default_rng(8)
    uvs = base.uvs.copy()
    uvs[::3, :, 0] = 1.0 - uvs[::3, :, 0]  # every third triangle mirrored
    soup = TriangleSoup(base.positions + rng.normal(scale=0.01, size=base.positions.shape), base.normals, uvs)
    kernels = accel.loaded()
    setup = RasterSetup(soup.uvs, 64, 64, kernels=kernels)
    assert (setup.winding < 0).any() and (setup.winding > 0).any()
    surface = smooth.SmoothSurface(soup, setup)
    twin = smooth.SmoothSurface(soup, RasterSetup(soup.uvs, 64, 64)).packed.T
    P, n = soup.positions, soup.normals / np.linalg.norm(soup.normals, axis=2, keepdims=True)
    mine = ("P0", "dP1", "dP2", "n0", "dn1", "dn2", "face", "jacobian")
    for name in mine:
        where = surface.layout[name][0]
        np.testing.assert_allclose(surface.by_triangle[:, where], twin[:, where], rtol=1e-14, atol=1e-15,
                                   err_msg=name)
    assert np.abs(twin[:, surface.layout["jacobian"][0]]).max() > 0.1  # not all zero
    cubic, quadratic = np.empty((10, len(soup))), np.empty((6, len(soup)))
    kernels.bake.height_coefficients(np.ascontiguousarray(P), np.ascontiguousarray(n), *smooth._VANDERMONDE, cubic,
                                     quadratic)
    shape, u, w, f, _ = curvature.corner_operators(P, n, kernels)
    own = {"cubic": cubic.T, "quadratic": quadratic.T, "shape": shape.reshape(-1, 9), "u": u, "w": w, "f": f}
    assert set(own) | set(mine) == set(surface.layout)
    for name, value in own.items():
        np.testing.assert_array_equal(surface.by_triangle[:, surface.layout[name][0]], value, err_msg=name)
    # the set-up on two threads (the per-triangle columns beside the weld) writes the same table
    two = smooth.SmoothSurface(soup, setup, threads=2)
    np.testing.assert_array_equal(two.by_triangle, surface.by_triangle)
    np.testing.assert_array_equal(two.smooth, surface.smooth)
    np.testing.assert_array_equal(two.curved, surface.curved)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_compiled_mesh_edges_are_numpys(seed):
    """core.compiled.surface.mesh_edges against core.curvature.mesh_edges' numpy twin: the same
    edges in the same order and the same boundary, on random triangles over few vertices (edges
    of one, two and more triangles, triangles with two equal corners, vertices without a mean)."""
    from displaced_normals.core import curvature
    rng = np.random.default_rng(seed)
    vertices = 40
    ids = rng.integers(0, vertices, size=(150, 3))
    ids[::7, 1] = ids[::7, 0]  # two corners at one vertex
    known = rng.random(vertices) > 0.1
    kernels = accel.loaded()
    a = curvature.mesh_edges(ids, known, vertices)
    b = curvature.mesh_edges(ids, known, vertices, kernels.bake)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(y, x)
    assert a[2].any() and not a[2].all() and a[0].size > 100


def test_the_kernel_source_holds_no_user_text():
    """Numbers are re-written by repr(float) and names come from the fixed tables: a number
    written oddly or a long expression leaves nothing of its text in the source."""
    expression = compile_expression("0x10 * u + 1_000.5e-3 * v + 00.250")
    assert "0x10" not in expression.scalar_source and "1_000" not in expression.scalar_source
    assert "16.0" in expression.scalar_source and "1.0005" in expression.scalar_source


@pytest.mark.bake_path("numba")
def test_compile_time_is_a_stage_of_its_own():
    """A new expression compiles in the first bake that needs it, as a 'compile' stage; the next
    bake of it has none. Smaller bakes do not compile it (numpy evaluates it faster than it
    compiles) but use it once compiled."""
    soup = plane_mesh(4)
    small = BakeSettings(width=32, height=32, method="PAPER", margin_type="EXTEND")
    large = BakeSettings(width=1024, height=1024, method="PAPER", margin_type="EXTEND")
    expression = compile_expression(f"0.01 * sin({np.random.default_rng().integers(10**9)} * u)")
    bake(soup, expression, small)
    assert accel.expression_kernel(expression) is None
    first = bake(soup, expression, large)
    assert first.timings.get("compile", 0) > 0
    assert accel.expression_kernel(compile_expression(expression.text)) is not None
    again = bake(soup, compile_expression(expression.text), large)
    assert "compile" not in again.timings


def test_numba_is_imported_by_a_large_bake_not_at_registration():
    """Importing the core, a small bake and evaluating an expression leave numba unloaded; a
    bake of 512 x 512 texels loads it and takes the compiled path."""
    code = "\n".join([
        "import sys; sys.path.insert(0, sys.argv[1]); sys.path.insert(0, sys.argv[2]); import bake",
        "bake.load_package()",
        "from displaced_normals.core.pipeline import BakeSettings, bake",
        "from displaced_normals.core.expression import compile_expression",
        "from analytic import torus_mesh",
        "import numpy as np",
        "seen = ['numba' in sys.modules]",
        "e = compile_expression('0.01 * sin(30 * u)')",
        "small = bake(torus_mesh(24, 12), e, BakeSettings(width=64, height=64, method='PAPER'))",
        "e.evaluate(np.zeros((5, 3)), np.ones((5, 3)), np.zeros(5), np.zeros(5))",
        "seen.append('numba' in sys.modules)",
        "large = bake(torus_mesh(24, 12), e, BakeSettings(width=512, height=512, method='PAPER'))",
        "seen.append('numba' in sys.modules)",
        "print(seen, small.path.split(' (')[0], large.path.split(' ')[0])",
    ])
    result = subprocess.run([sys.executable, "-c", code, str(ROOT), str(ROOT / "tests")], capture_output=True,
                            text=True, timeout=300)
    assert result.stdout.strip() == "[False, False, True] numpy numba", result.stdout + result.stderr


_RESET = """
import sys
sys.path.insert(0, {root!r})
sys.path.insert(0, {tests!r})
import bake
bake.load_package()
from displaced_normals.core import compiled as accel
from displaced_normals.core.expression import compile_expression
from displaced_normals.core.pipeline import BakeSettings, bake as run, drive
from displaced_normals.core.udim import UdimBake
from analytic import torus_mesh
e, small = compile_expression("0.01 * sin(20 * u)"), BakeSettings(width=32, height=32, method="PAPER")
run(torus_mesh(12, 6), e, small)
accel.load_kernels()
run(torus_mesh(12, 6), e, small)
with accel.numpy_path():
    run(torus_mesh(12, 6), e, small)
print(accel.paths_taken())
accel.reset()
print(accel.paths_taken(), accel.loaded().bake is None)
soup = torus_mesh(12, 6)
soup.uvs[:, :, 0] *= 2.0
drive(UdimBake(soup, e, small).steps(lambda number, result: None))
print(accel.paths_taken())
with accel.numpy_path():
    accel.reset()
accel.load_kernels()
run(torus_mesh(12, 6), e, small)
print(accel.paths_taken())
"""


@pytest.mark.bake_path("both", baked=False)  # decisions on both paths, no bake
def test_a_large_mesh_gets_the_set_up_kernels_before_the_bake_kernels(monkeypatch):
    """decide() hands the compiled set-up to ``early`` before it loads the bake's kernels (the
    seams' matching then runs beside their loading), for a mesh of SETUP_FROM triangles, and
    not for a smaller one; the bake's Kernels hold that same set-up."""
    if not accel.available():
        pytest.skip(accel.describe())
    monkeypatch.setenv("DNB_ACCEL", "numba")  # whatever numba's cache holds
    seen = []

    def early(setup):
        seen.append((setup, "kernels" in accel._state))
    small = accel.decide(accel.LOAD_FROM, accel.SETUP_FROM - 1, early)
    assert seen == [] and small.compiled and small.setup is None
    accel.reset()
    large = accel.decide(accel.LOAD_FROM, accel.SETUP_FROM, early)
    assert large.compiled and large.setup is not None
    assert seen == [(large.setup, False)]
    seen.clear()
    assert accel.decide(accel.LOAD_FROM, accel.SETUP_FROM, early).setup is large.setup and seen == [(large.setup, True)]
    with accel.numpy_path():
        assert not accel.decide(accel.LOAD_FROM, accel.SETUP_FROM, early).compiled
    assert len(seen) == 1


def test_reset_forgets_the_kernels_and_the_record():
    """A small bake takes numba once the kernels are loaded and numpy again after reset(), as in a
    fresh process (a reset inside numpy_path leaves nothing forced after it); every bake, each
    UDIM tile's too, is recorded once."""
    code = _RESET.format(root=str(ROOT), tests=str(ROOT / "tests"))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines() == ["['numpy', 'numba', 'numpy']", "[] True", "['numpy', 'numpy']",
                                     "['numba']"]


@pytest.mark.parametrize("seed", range(6))
def test_the_compiled_margin_finds_the_same_nearest_texels(seed):
    """Random coverage (sparse dots, blobs, lines: many ties), with and without ``wanted``."""
    from displaced_normals.core.margin import nearest_sources
    kernels, _ = accel.load_kernels()
    rng = np.random.default_rng(seed)
    h, w = rng.integers(20, 90, size=2)
    covered = rng.random((h, w)) < (0.02, 0.3, 0.7)[seed % 3]
    covered[rng.integers(h), :] |= seed % 2 == 0
    wanted = None if seed < 3 else rng.random((h, w)) < 0.5
    for reach in (0, 1, 3, 8, 17):
        slow = nearest_sources(covered, reach, wanted)
        fast = nearest_sources(covered, reach, wanted, kernels)
        for a, b in zip(fast, slow):
            assert np.array_equal(a, b), reach


_CACHED_EXPRESSION = """
import sys
sys.path.insert(0, {root!r})
import bake
bake.load_package()
from displaced_normals.core import compiled as accel
from displaced_normals.core.expression import compile_expression
accel.load_kernels()
e = compile_expression("0.01 * sin(41 * u) * cos(29 * v) + 0.003 * Pz")
accel.prepare(e, accel.COMPILE_EXPRESSIONS_FROM)
print(len(accel.expression_kernel(e).stats.cache_hits), len(accel.expression_kernel(e, grid=True).stats.cache_hits))
"""


def test_expression_kernels_are_cached_between_sessions(tmp_path):
    """The second session reads both kernels of an expression from the cache folder (numba's
    cache of the emitted module); a folder that cannot be written only costs the cache."""
    code = _CACHED_EXPRESSION.format(root=str(ROOT))

    def session(folder):
        env = {**os.environ, "DNB_CACHE_DIR": str(folder)}
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
        assert out.returncode == 0, out.stderr
        return out.stdout.split()
    assert session(tmp_path) == ["0", "0"]
    assert session(tmp_path) == ["1", "1"]
    modules = list((tmp_path / "expressions").glob("dnb_expression_*.py"))
    assert len(modules) == 2
    assert sorted("def grid_kernel(" in m.read_text() for m in modules) == [False, True]
    blocked = tmp_path / "a file"
    blocked.write_text("not a folder")
    assert session(blocked) == ["0", "0"]


VECTOR = ["sin(1e6 * u) + cos(70000 * v)", "sin(u / (u - u)) + cos(-v / (u - u))", "sin((u - u) / (u - u))",
          "sin(sin(3 * u) * 40) + cos(cos(Px) * sin(Nz * 9)) - sin(3 * u)", "cos(Px) if u < 0.5 else sin(Py)",
          "sin(1e300 * u) * 0 + 1", "cos(pi / 2 * floor(u * 8)) + sin(pi * floor(v * 8))", "0.05 * sin(Px), cos(Py), u"]


def _grid_against_closures(text, rtol, atol, seed=11):
    """The grid kernel of ``text`` on a random tile against the numpy closures."""
    expression = compile_expression(text)
    accel.prepare(expression, accel.COMPILE_EXPRESSIONS_FROM)
    kernel = accel.expression_kernel(expression, grid=True)
    assert kernel is not None
    rng = np.random.default_rng(seed)
    H, W, x0, y0, width, height, halo, scale = 37, 53, 40, 9, 300, 200, 2, 0.7
    covered = rng.random((H, W)) < 0.8
    pos = rng.normal(size=(3, H, W))
    nor = rng.normal(size=(3, H, W)).astype(np.float32)
    out = np.zeros((3, H, W))
    bad = kernel(covered, pos, nor, x0, y0, width, height, halo, scale, out)
    Y, X = np.nonzero(covered)
    u, v = (x0 + X + 0.5) / width, (y0 + Y + 0.5) / height
    N = nor[:, Y, X].T.astype(np.float64)
    with accel.numpy_path():
        values = expression.evaluate(pos[:, Y, X].T, N, u, v)
    offsets = (values[:, None] * N if values.ndim == 1 else values) * scale
    finite = np.isfinite(offsets).all(axis=1)
    got = out[:, Y, X].T
    np.testing.assert_allclose(got[finite], offsets[finite], rtol=rtol, atol=atol, err_msg=text)
    assert not got[~finite].any()
    inside = (Y >= halo) & (Y < H - halo) & (X >= halo) & (X < W - halo)
    assert bad == int((~finite & inside).sum())
    assert not out[:, ~covered].any()


@pytest.mark.parametrize("text", SPECIAL + VECTOR + NOISE + [PAPER_EXPRESSION])
def test_the_grid_kernel_gives_the_closures_offsets(text):
    """The grid kernel (sines and cosines a row at a time, vectorized; numpy's for arguments of
    2**16 or more, infinite or NaN) against the numpy closures on a tile's texels: the same
    offsets within 1e-12 relative or 1e-13 absolute (a sine's last bit, 1e-16, grows with what
    the expression multiplies it by: 40 in one case here), zero and counted inside the halo
    where not finite."""
    _grid_against_closures(text, 1e-12, 1e-13)


def test_the_grid_kernel_of_generated_expressions():
    """Valid expressions of the fuzz corpus (nested calls, conditionals, every function) by the
    grid kernel against the closures (within 1e-9, the corpus's own check: a generated
    expression can multiply a last-bit difference by a lot)."""
    import random

    from helpers import SEED, valid_expression
    rng = random.Random(SEED + 2)
    tried = 0
    while tried < 12:
        text = valid_expression(rng)
        try:
            compile_expression(text)
        except Exception:  # noqa: BLE001 - refused (not finite, overflow): the corpus's other half
            continue
        _grid_against_closures(text, 1e-9, 1e-9, seed=tried)
        tried += 1


@pytest.mark.bake_path("numba", setup=True)
def test_no_kernel_compiles_during_a_bake():
    """The warm-up (core.compiled._warm) compiles every kernel for the types and layouts the bakes
    pass, so compiling stays in the compile stage: after bakes of every configuration no kernel
    has a signature more than it had (a strided view passed where the warm-up passed a
    contiguous array would add one)."""
    from displaced_normals.core.compiled import kernels as fast_kernels
    from displaced_normals.core.compiled import setup as fast_setup

    def signatures():
        return {(m.__name__, n): len(getattr(m, n).signatures) for m in (fast_kernels, fast_setup)
                for n in dir(m) if hasattr(getattr(m, n), "signatures")}
    before = signatures()
    expression = compile_expression(PAPER_EXPRESSION)
    accel.prepare(expression, accel.COMPILE_EXPRESSIONS_FROM)
    for surface in ("islands", "torus"):
        for overrides in (dict(), dict(margin_type="ADJACENT_FACES"), dict(space="OBJECT"), dict(blur=2),
                          dict(maps="ALL"), dict(samples=4), dict(method="SMOOTH"),
                          dict(green="DIRECTX", bitangent="VERTEX"), dict(tile=32)):
            settings = dict(width=300, height=200, method="PAPER", margin_type="EXTEND", margin=6, tile=64)
            settings.update(overrides)
            bake(SOUPS[surface](), expression, BakeSettings(**settings))
    after = signatures()
    assert {k: (before[k], v) for k, v in after.items() if v != before.get(k)} == {}
