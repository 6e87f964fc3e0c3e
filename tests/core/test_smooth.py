"""The smooth method (core/smooth.py, the default) against the reference it is built for, and
against the paper's method.

The reference (analytic.nearest_point_reference): each texel's point on its flat triangle goes
to the nearest point of the smooth surface the mesh stands for (a unit sphere, a torus, an
ellipsoid), the displacement is applied there with that surface's normal and the texel's own
UV, and the normal of the displaced surface is taken exactly. Meshes have their vertices on
the surface and exact vertex normals. Run with ``pytest -s`` to see the tables;
``tools/accuracy.py`` prints docs/accuracy.md's table of both methods at three tessellations and
1024 x 1024.

Where the tolerances come from: the goal is the paper method's error halved on coarse meshes
(768 triangles), for a height and for an offset that depends on the normal (mean and 99th
percentile), and no worse than the paper's (within 5 %) on fine ones (12,000 triangles). The
smooth base is exact on a sphere with radial normals, so there only the float32 colours and
the differencing remain. Elsewhere the error is the base patches' normal (off the torus's
nearest-point normal by 0.18 degree on average at 768 triangles, where the interpolated corner
normal is off by 0.65) and the normal's rate of change (vertex shape operators); measured
ratios to the paper's error are 0.23-0.36 (mean) and 0.27-0.53 (99th percentile) at 768
triangles, 0.09-0.16 at 12,000: the one miss is the ellipsoid's height p99 at 768 (0.52), an
xfail below.
"""

import numpy as np
import pytest

from displaced_normals.core import smooth
from displaced_normals.core.displacement import PointFunction, SurfacePoints
from displaced_normals.core.errors import SettingsError
from displaced_normals.core.expression import compile_expression
from displaced_normals.core.pipeline import BakeSettings, bake
from displaced_normals.core.raster import RasterSetup, rasterize
from displaced_normals.core.soup import TriangleSoup

from analytic import (
    COMPARISON_CASES,
    ELLIPSOID_AXES,
    ellipsoid_mesh,
    method_errors,
    plane_mesh,
    sphere_mesh,
    torus_mesh,
)
from helpers import angle_deg, decode_colours

# the compiled path, whatever ran before (conftest.bake_path): its bakes of 1024 x 1024 load the
# kernels anyway (the numpy path takes about twice as long at that size); tests/core/test_accel.py
# compares the two paths
pytestmark = pytest.mark.bake_path("numba")

# map size per tessellation: the goal's 1024 on coarse meshes; 512 on fine ones keeps the suite
# short (tools/accuracy.py prints both methods at 1024 on every tessellation)
SIZES = {"coarse": 1024, "fine": 512}
# the statistics are taken over every second texel in x and y (a quarter of the map)
REFERENCE_EVERY = 2
# the goal: the smooth method's error at most this fraction of the paper's on coarse meshes...
COARSE_GAIN = 0.5
# ... and at most this multiple of it on fine meshes
FINE_SLACK = 1.05
# colours are float32: a unit vector stored as n * 0.5 + 0.5 is off by up to 6e-8 per component
FLOAT32_DEG = 3e-4

# segments of each surface's mesh: 768 and 12,000 triangles
TESSELLATIONS = {"sphere": {"coarse": (32, 12), "fine": (100, 60)}, "torus": {"coarse": (24, 16), "fine": (100, 60)},
                 "ellipsoid": {"coarse": (32, 12), "fine": (100, 60)}}


def height_pn(P, N, u, v):
    return compile_expression(COMPARISON_CASES["height"]).evaluate(P, N, u, v)


def offset_n(P, N, u, v):
    return compile_expression(COMPARISON_CASES["offset(N)"]).evaluate(P, N, u, v)


def report(title, rows):
    print(f"\n{title}")
    for row in rows:
        print("  " + row)


_tables = {}


def error_table(surface, tessellation, case):
    """{method: (mean, p99)} error in degrees against the nearest-point reference."""
    key = surface, tessellation, case
    if key not in _tables:
        size = SIZES[tessellation]
        triangles, errors = method_errors(surface, TESSELLATIONS[surface][tessellation], case, size,
                                          every=REFERENCE_EVERY)
        out = {m: (float(e.mean()), float(np.percentile(e, 99))) for m, e in errors.items()}
        report(f"{surface} {triangles} triangles {size}^2, {case}: mean / p99 degrees",
               [f"{m:6s} {e[0]:.3f} / {e[1]:.3f}" for m, e in out.items()]
               + [f"ratio  {out['SMOOTH'][0] / out['PAPER'][0]:.2f} / {out['SMOOTH'][1] / out['PAPER'][1]:.2f}"])
        _tables[key] = out
    return _tables[key]


@pytest.mark.parametrize("surface", ["sphere", "torus", "ellipsoid"])
@pytest.mark.parametrize("case", ["height", "offset(N)"])
def test_coarse_mesh_halves_the_paper_error(surface, case):
    table = error_table(surface, "coarse", case)
    (mean, p99), (paper_mean, paper_p99) = table["SMOOTH"], table["PAPER"]
    assert mean <= COARSE_GAIN * paper_mean
    assert p99 <= COARSE_GAIN * paper_p99


@pytest.mark.parametrize("surface", ["sphere", "torus", "ellipsoid"])
@pytest.mark.parametrize("case", ["height", "offset(N)"])
def test_fine_mesh_is_no_worse_than_the_paper(surface, case):
    table = error_table(surface, "fine", case)
    for smooth_error, paper_error in zip(table["SMOOTH"], table["PAPER"]):
        assert smooth_error <= FINE_SLACK * paper_error


# ------------------------------------------------------------------ the base surface

def rasterized(soup, size=64):
    setup = RasterSetup(soup.uvs, size, size)
    tri, bary = rasterize(setup, 0, 0, size, size)
    covered = tri >= 0
    return smooth.SmoothSurface(soup, setup), tri[covered].astype(np.intp), bary[covered]


def frame_at(surface, tri, bary):
    return smooth.evaluate(surface.gather(tri), [np.ascontiguousarray(bary[:, i]) for i in range(3)])


@pytest.mark.bake_path("numba", baked=False)
def test_base_is_the_sphere_and_its_nearest_point_map():
    """Radial corner normals: every base point is the radial projection of its flat point, and
    its normal the sphere's."""
    soup = sphere_mesh(16, 8)
    surface, tri, bary = rasterized(soup)
    frame = frame_at(surface, tri, bary)
    flat = np.einsum("kc,kcd->kd", bary, soup.positions[tri])
    radial = flat / np.linalg.norm(flat, axis=1, keepdims=True)
    ok = np.linalg.norm(np.cross(soup.positions[tri, 1] - soup.positions[tri, 0],
                                 soup.positions[tri, 2] - soup.positions[tri, 0]), axis=1) > 0
    assert np.abs(frame.position.T - radial)[ok].max() < 1e-12
    assert np.abs(frame.normal.T - radial)[ok].max() < 1e-12
    # the flat points are well inside: the base really moved them (by up to 2.5 % of the radius)
    assert np.linalg.norm(flat, axis=1).min() < 0.98


@pytest.mark.bake_path("numba", baked=False)
def test_base_of_a_plane_is_the_plane():
    soup = plane_mesh(4)
    surface, tri, bary = rasterized(soup)
    frame = frame_at(surface, tri, bary)
    flat = np.einsum("kc,kcd->kd", bary, soup.positions[tri])
    assert np.abs(frame.position.T - flat).max() < 1e-15
    assert np.abs(frame.normal.T - [0, 0, 1]).max() < 1e-15


@pytest.mark.bake_path("numba", baked=False)
def test_base_meets_the_corners_and_agrees_along_shared_edges():
    """At a corner the base is the corner (position and normal); along an edge it depends on the
    edge's two corners only, so the two triangles on a shared edge meet without a crack."""
    soup = torus_mesh(12, 8)
    surface = smooth.SmoothSurface(soup, RasterSetup(soup.uvs, 64, 64))
    t = np.arange(len(soup))
    for corner in range(3):
        b = np.zeros((len(soup), 3))
        b[:, corner] = 1
        frame = frame_at(surface, t, b)
        assert np.abs(frame.position.T - soup.positions[:, corner]).max() < 1e-14
        assert np.abs(frame.normal.T - soup.normals[:, corner]).max() < 1e-12
    # grid_triangles: (a, b, c+1) and (a, c+1, c) share the diagonal a -> c+1
    first, second = t[0::2], t[1::2]
    s = np.linspace(0, 1, 7)[1:-1]
    for w in s:
        b1 = np.tile([1 - w, 0, w], (first.size, 1))   # a -> c+1 on (a, b, c+1)
        b2 = np.tile([1 - w, w, 0], (second.size, 1))  # a -> c+1 on (a, c+1, c)
        p1, p2 = frame_at(surface, first, b1).position, frame_at(surface, second, b2).position
        assert np.abs(p1 - p2).max() < 1e-14
        # and the base is not flat there: it bulges off the chord
        chord = np.einsum("kc,kcd->kd", b1, soup.positions[first]).T
        assert np.linalg.norm(p1 - chord, axis=0).max() > 1e-3


@pytest.mark.bake_path("numba", baked=False)
def test_base_derivatives_match_differences():
    """The base's analytic tangents (first derivatives of the cubic) and the interpolated
    normal's rates against central differences of the base itself."""
    soup = torus_mesh(12, 8)
    surface, tri, bary = rasterized(soup, 48)
    frame = frame_at(surface, tri, bary)
    h = 1e-6
    for a, e in enumerate(([-1.0, 1.0, 0.0], [-1.0, 0.0, 1.0])):
        plus, minus = frame_at(surface, tri, bary + h * np.array(e)), frame_at(surface, tri, bary - h * np.array(e))
        tangent = (plus.position - minus.position) / (2 * h)
        rate = (plus.interpolated - minus.interpolated) / (2 * h)
        assert np.abs(tangent - frame.tangents[a]).max() < 1e-7 * np.abs(frame.tangents[a]).max()
        assert np.abs(rate - frame.interpolated_rates[a]).max() < 1e-7 * np.abs(frame.interpolated_rates[a]).max()


@pytest.mark.bake_path("numba", baked=False)
def test_vertex_shape_operators_are_exact_on_a_sphere_and_weld_by_normal():
    """On a sphere of radius 2 with radial normals every vertex operator is the identity over 2:
    the normal turns at half the rate of a step, normal to itself. Splitting the normals at the
    equator (as a sharp edge does) keeps the two sides' vertices apart."""
    soup = sphere_mesh(16, 8)
    big = TriangleSoup(2 * soup.positions, soup.normals, soup.uvs, soup.tangents)
    from displaced_normals.core import curvature
    ops, u, w, f, ok = curvature.corner_operators(big.positions, big.normals)
    assert ok.sum() == len(big) - 2 * 16  # the pole rows' collapsed triangles have none
    np.testing.assert_allclose(ops[ok], np.broadcast_to([0.5, 0.0, 0.5], ops[ok].shape), atol=1e-12)
    surface, tri, bary = rasterized(big, 64)
    frame = frame_at(surface, tri, bary)
    coeffs = surface.gather(tri)
    step = np.cross(frame.normal.T, [0.3, -0.2, 0.9]).T
    rate, = curvature.normal_rates(coeffs, [bary[:, i] for i in range(3)], frame.normal, [step])
    good = coeffs["curved"]
    np.testing.assert_allclose(rate[:, good], 0.5 * step[:, good], atol=1e-12)
    ids, _ = curvature.weld(soup.positions, soup.normals)
    assert ids.max() + 1 == 16 * 7 + 2  # the sphere's vertices: the seam's two columns and each pole weld
    # tilt the normals of the lower half's triangles: the equator's 16 vertices are two each now
    split = soup.normals.copy()
    lower = soup.positions.mean(axis=1)[:, 2] < 0
    split[lower] += [0, 0, 1e-3]
    split /= np.linalg.norm(split, axis=-1, keepdims=True)
    assert curvature.weld(soup.positions, split)[0].max() + 1 == 16 * 7 + 2 + 16


def _ellipsoid_trace(points):
    """Trace of the exact shape operator of the test ellipsoid at points on it: (k,)."""
    a2 = np.asarray(ELLIPSOID_AXES) ** 2
    g = 2 * points / a2
    length = np.linalg.norm(g, axis=-1)
    n = g / length[..., None]
    return ((2 / a2).sum() - (n * n * 2 / a2).sum(axis=-1)) / length


@pytest.mark.bake_path("numba", baked=False)
def test_sharpening_brings_the_vertex_operators_nearer_a_peak_of_curvature(monkeypatch):
    """The coarse ellipsoid's equator is a ridge of curvature (1 / 0.3 across it): the means of
    the faces around an equator vertex fall below it, and the sharpened operators come nearer
    (their trace, which no turn between planes changes, against the exact one)."""
    from displaced_normals.core import curvature
    soup = ellipsoid_mesh(32, 12)
    exact = _ellipsoid_trace(soup.positions)
    equator = np.abs(soup.positions[..., 2]) < 1e-9

    def trace_error(share):
        monkeypatch.setattr(curvature, "SHARPEN", share)
        ops = curvature.corner_operators(soup.positions, soup.normals)[0]
        return float((np.abs(ops[..., 0] + ops[..., 2] - exact) / exact)[equator].mean())
    share = curvature.SHARPEN
    plain, sharpened = trace_error(0.0), trace_error(share)
    report("equator vertices' shape operators, relative error of the trace",
           [f"means {plain:.4f}, sharpened {sharpened:.4f}"])
    assert plain > 0.03 and sharpened < 0.5 * plain


@pytest.mark.bake_path("numba", baked=False)
def test_vertices_on_a_mesh_boundary_keep_their_means():
    """A vertex whose neighbours lie on one side only (a mesh boundary) is not sharpened: on an
    open strip every vertex is on the boundary, and the operators are the plain means."""
    from displaced_normals.core import curvature
    rng = np.random.default_rng(3)
    means = rng.normal(size=(4, 3))
    normals = np.tile([0.0, 0.0, 1.0], (4, 1))
    ids = np.array([[0, 1, 2], [0, 2, 3]])
    assert np.array_equal(curvature.sharpen(means, ids, normals, np.ones(4, dtype=bool)), means)
    # a closed fan of four triangles around vertex 4: the centre is sharpened, the rim is not
    ids = np.array([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]])
    means = np.vstack([means, [[1.0, 0.0, 1.0]]])
    out = curvature.sharpen(means, ids, np.tile([0.0, 0.0, 1.0], (5, 1)), np.ones(5, dtype=bool))
    assert np.array_equal(out[:4], means[:4])
    np.testing.assert_allclose(out[4], means[4] + curvature.SHARPEN * (means[4] - means[:4].mean(axis=0)))


def test_corner_normals_the_base_cannot_follow_bake_flat():
    """A corner normal that points away from its triangle: that triangle is baked on its flat
    face with the interpolated normal (finite, and the other triangles stay smooth)."""
    soup = sphere_mesh(8, 4)
    normals = soup.normals.copy()
    normals[20, 0] = -normals[20, 0]
    bent = TriangleSoup(soup.positions, normals, soup.uvs, soup.tangents)
    surface = smooth.SmoothSurface(bent, RasterSetup(bent.uvs, 64, 32))
    assert not surface.smooth[20] and surface.smooth.sum() == len(bent) - 1
    r = bake(bent, compile_expression("0.02 * sin(9 * Px)"), BakeSettings(width=64, height=32, margin=0))
    assert np.isfinite(r.maps["displaced_normal"]).all()


# ------------------------------------------------------------------ derivatives

def test_exact_and_differenced_derivatives_agree(monkeypatch):
    """The same displacement through the expression's forward-mode derivatives, differenced in
    64-bit steps (a numpy function), and differenced over 32-bit steps (a source that does not
    say it computes in 64-bit floats, such as a node group): on the stencil (+- h), and between
    neighbouring texels where that holds (the default: within NEIGHBOUR_ANGLE, 0.057 degree,
    of the step)."""
    soup = torus_mesh(24, 16)
    text = "0.02 * sin(7 * Px + 1) * sin(8 * Py + 2) * sin(9 * Pz + 3) + 0.01 * sin(6 * Nz + 1)"
    expression = compile_expression(text)
    s = BakeSettings(width=256, height=256, space="OBJECT", margin=0)
    exact = decode_colours(bake(soup, expression, s).maps["displaced_normal"])
    rows = []
    for label, precision, bound, neighbours in (("64-bit differences", "float64", 1e-3, 0),
                                                ("32-bit steps", "float32", 2e-3, 0),
                                                ("32-bit, neighbours", "float32", 0.03, smooth.NEIGHBOURS)):
        monkeypatch.setattr(smooth, "NEIGHBOURS", neighbours)
        source = PointFunction(lambda P, N, u, v: height_pn(P, N, u, v), precision=precision)
        err = angle_deg(decode_colours(bake(soup, source, s).maps["displaced_normal"]), exact)
        rows.append(f"{label}: max {err.max():.5f}")
        assert err.max() < bound
    report("torus 768, height: differenced against exact derivatives (degrees)", rows)


class Counted(PointFunction):
    """A source without derivatives (as a node group or a material is) that counts the points
    it is called on."""

    def __init__(self, fn):
        super().__init__(fn, precision="float32")
        self.points = 0

    def __call__(self, points):
        self.points += len(points)
        return super().__call__(points)


def _differenced_bake(soup, text, settings, monkeypatch, stencil_only=False):
    """A bake of the expression ``text`` as a source without derivatives: (result, points it was
    called on per covered texel); ``stencil_only``: differenced at +- h only (no neighbours)."""
    expression = compile_expression(text)
    source = Counted(lambda P, N, u, v: expression.evaluate(P, N, u, v))
    with monkeypatch.context() as m:
        if stencil_only:
            m.setattr(smooth, "NEIGHBOURS", 0)
        result = bake(soup, source, settings)
    return result, source.points / int(result.coverage.sum())


POSITION_HEIGHT = "0.02 * sin(7 * Px + 1) * sin(8 * Py + 2) * sin(9 * Pz + 3)"


def test_neighbours_meet_the_stencils_bound(monkeypatch):
    """A source without derivatives evaluated once per texel and differenced between the
    texels of its rows (core.smooth.NEIGHBOURS) on a 12,000-triangle torus: against the exact
    normals of the displaced surface (the nearest-point reference) the map errs as the stencil's
    (four evaluations per texel) within 5 % (mean) and 10 % (99th percentile), and it is
    within 0.02 degree (mean 0.002; measured 0.011 and 0.0011) of the bake with the
    expression's exact derivatives."""
    from analytic import COMPARISON_SURFACES
    mesh, nearest = COMPARISON_SURFACES["torus"]
    soup = mesh(100, 60)
    size = 512
    settings = BakeSettings(width=size, height=size, space="OBJECT", margin=0)
    covered, ref = analytic_reference(soup, nearest, POSITION_HEIGHT, size)
    exact = decode_colours(bake(soup, compile_expression(POSITION_HEIGHT), settings).maps["displaced_normal"])
    rows, errors = [], {}
    for label, only in (("stencil", True), ("neighbours", False)):
        result, per_texel = _differenced_bake(soup, POSITION_HEIGHT, settings, monkeypatch, only)
        normals = decode_colours(result.maps["displaced_normal"])
        e = angle_deg(normals, ref)[covered]
        errors[label] = (e.mean(), np.percentile(e, 99), angle_deg(normals, exact)[result.coverage])
        rows.append(f"{label}: {per_texel:.2f} evaluations per texel, mean {e.mean():.4f} p99 "
                    f"{np.percentile(e, 99):.4f}; against exact derivatives max {errors[label][2].max():.4f}")
    report("torus 12,000, position height, 512^2: differenced sources against the reference (degrees)", rows)
    (sm, sp, _), (nm, np99, against) = errors["stencil"], errors["neighbours"]
    assert nm <= 1.05 * sm and np99 <= 1.10 * sp, (sm, sp, nm, np99)
    assert against.mean() < 2e-3 and against.max() < 0.02, (against.mean(), against.max())


def analytic_reference(soup, nearest, text, size):
    """(covered (size, size) bool, (size, size, 3) exact normals) of the nearest-point reference."""
    from analytic import nearest_point_reference
    covered, ref = nearest_point_reference(soup, nearest, compile_expression(text).evaluate, size, size)
    return covered & np.isfinite(ref).all(axis=-1), ref


def test_neighbours_evaluate_a_source_about_once_per_texel(monkeypatch):
    """The source's evaluations per covered texel: 4 on the stencil (x and y, +- h), about 1 when
    differenced between neighbours (plus PROBES points per tile and the stencil at the texels
    whose rows leave the tile or the island); where the neighbours cannot stand for the
    texel's own steps (a source of the normal on a coarse torus, whose base normal turns
    otherwise than the vertex shape operators), the stencil after all, and the same map."""
    settings = BakeSettings(width=512, height=512, space="OBJECT", margin=0)
    fine = torus_mesh(100, 60)
    _, stencil = _differenced_bake(fine, POSITION_HEIGHT, settings, monkeypatch, stencil_only=True)
    _, neighbours = _differenced_bake(fine, POSITION_HEIGHT, settings, monkeypatch)
    assert stencil == pytest.approx(4.0)
    assert neighbours < 1.5, neighbours
    coarse = torus_mesh(24, 16)
    normal_source = "0.01 * sin(6 * Nz + 1)"
    a, fallback = _differenced_bake(coarse, normal_source, settings, monkeypatch)
    b, _ = _differenced_bake(coarse, normal_source, settings, monkeypatch, stencil_only=True)
    assert fallback > 4.5, fallback
    err = angle_deg(decode_colours(a.maps["displaced_normal"]), decode_colours(b.maps["displaced_normal"]))
    assert err[a.coverage].mean() < 1e-3 and err[a.coverage].max() < 0.05, (err.mean(), err.max())
    report("evaluations per texel, 512^2", [f"torus 12,000, position height: stencil {stencil:.2f}, "
                                            f"neighbours {neighbours:.2f}",
                                            f"torus 768, 0.01 sin(6 Nz + 1): {fallback:.2f}"])


def test_a_jump_is_not_differenced_between_neighbours(monkeypatch):
    """A source with steps (floor: the texels either side of a step lie on two levels): the rows
    that straddle a step do not converge, so those texels are differenced on the stencil and
    lean no more than the stencil's (which sees no step within +- h)."""
    soup = plane_mesh(8)
    settings = BakeSettings(width=256, height=256, space="OBJECT", margin=0)
    text = "0.002 * floor(6 * Px) + 0.01 * sin(5 * Py)"
    a, _ = _differenced_bake(soup, text, settings, monkeypatch)
    b, _ = _differenced_bake(soup, text, settings, monkeypatch, stencil_only=True)
    err = angle_deg(decode_colours(a.maps["displaced_normal"]), decode_colours(b.maps["displaced_normal"]))
    assert err[a.coverage].max() < 0.05, err[a.coverage].max()


@pytest.mark.parametrize("text", [
    "0.02*sin(60*u)*sin(60*v)", "(2*sin(17*Nx) + sin(Px) - Nx*sin(600*u*v))/80, 0.01*cos(3*Py), Nz*Nz/50",
    "0.01*tan(Nx) + 0.01*atan2(Py, Pz + 2) + 0.02*exp(-Px*Px) + 0.01*log(u + 1) + 0.01*sqrt(v + 1)",
    "0.01*asin(u*0.9) + 0.01*acos(v*0.9) + 0.01*pow(abs(Nx) + 1, v) + 0.003*Px**3 + 0.01*atan(Py)",
    "0.01*clamp(Nx, -0.2, 0.3) + 0.01*mix(Px, Py, u) + 0.01*max(Px, Py, Nz) + 0.01*min(Pz, u)",
    "0.01*(Px if Py > 0 else Nz) + 0.01*(Px % 0.3) + 0.01*floor(3*u) + 0.01*abs(Py) + 0.01*(u if v else 1)",
])
@pytest.mark.bake_path("numba", baked=False)
def test_expression_derivatives_match_differences(text):
    """Every function and operator of the language: values identical to the plain evaluation,
    derivatives equal to central differences of it (away from the kinks and jumps of abs,
    floor, %, min, max, clamp and conditionals, where a difference straddles)."""
    from displaced_normals.core.displacement import SurfaceDirection
    rng = np.random.default_rng(7)
    k = 4000
    points = SurfacePoints(np.zeros(k, np.intp), np.full((k, 3), 1 / 3), rng.normal(size=(k, 3)) * 0.8,
                           rng.normal(size=(k, 3)), rng.random((k, 2)) * 0.9 + 0.05)
    directions = [SurfaceDirection(rng.normal(size=(k, 3)), rng.normal(size=(k, 3)), rng.normal(size=(k, 2)),
                                   np.zeros((k, 3))) for _ in range(2)]
    e = compile_expression(text)
    values, rates = e.derivatives(points, directions)
    np.testing.assert_array_equal(values, e(points))
    h = 1e-7
    for d, rate in zip(directions, rates):
        moved = [SurfacePoints(points.triangle, points.barycentric, points.position + s * d.position,
                               points.normal + s * d.normal, points.uv + s * d.uv) for s in (h, -h)]
        difference = (e(moved[0]) - e(moved[1])) / (2 * h)
        err = np.abs(difference - rate) / (1 + np.abs(rate))
        if err.ndim == 2:
            err = err.max(axis=1)
        smooth_there = err < 1e-3
        # jumps are where the two sides of a difference land on different branches: rare
        assert smooth_there.mean() > 0.99
        # the difference's own error: rounding 1e-16 / h, truncation h^2 |f'''| / 6
        assert err[smooth_there].max() < 1e-6


@pytest.mark.bake_path("numba", baked=False)
def test_a_kink_is_differenced():
    """sqrt(max(Px - c, 0)) at a texel where Px == c: the exact derivative is infinite there, the
    bake differences it instead (one side rises like a square root) and stays finite."""
    soup = plane_mesh(4)
    surface, tri, bary = rasterized(soup, 32)
    uv = np.stack([np.zeros(tri.size), np.zeros(tri.size)], axis=1)
    stencil = smooth.make_stencil(surface, soup, tri, bary, uv, (32, 32), None)
    c = float(stencil.centre.position[100, 0])
    offsets, rates = smooth.rates(stencil, compile_expression(f"0.01*sqrt(max(Px - {c!r}, 0))"), 1.0, False)
    normals, _, bad = smooth.displaced_normals(stencil, offsets, rates)
    assert np.isfinite(rates[0]).all() and not bad.any()
    # the kink's one-sided slope is steep: the normal there leans over (by 13 degrees)
    assert normals[2, 100] < np.cos(np.radians(8))


# ------------------------------------------------------------------ settings and maps

@pytest.mark.bake_path("numba", baked=False)
def test_method_is_checked():
    with pytest.raises(SettingsError, match=r"method must be one of smooth, paper, got 'BEST'"):
        BakeSettings(method="BEST").validate()
    assert BakeSettings().method == "SMOOTH"


def test_blur_is_the_paper_methods_only():
    soup = sphere_mesh(16, 8)
    e = compile_expression("0.02 * sin(9 * Px) * sin(7 * Pz)")
    plain = bake(soup, e, BakeSettings(width=128, height=64, margin=0))
    blurred = bake(soup, e, BakeSettings(width=128, height=64, margin=0, blur=3))
    np.testing.assert_array_equal(plain.maps["displaced_normal"], blurred.maps["displaced_normal"])
    assert not plain.warnings
    assert blurred.warnings == ["blur applies to the paper method only (the smooth method's base has no facets): "
                                "it was not used"]


def test_all_maps_mean_what_the_smooth_method_does():
    """normal: the interpolated corner normal; geometric normal: the smooth base's; geometric
    displaced normal: the displaced surface's, which is the displaced normal map (no step 4);
    position: the base (the sphere itself here); displaced position: base plus offset."""
    soup = sphere_mesh(16, 8)
    offset = "0.01 * sin(9 * Pz), 0.005, 0.02 * cos(5 * Px)"
    r = bake(soup, compile_expression(offset), BakeSettings(width=128, height=64, margin=0, maps="ALL",
                                                            space="OBJECT"))
    cov = r.coverage
    m = {name: r.maps[name][cov] for name in r.maps}
    np.testing.assert_array_equal(m["geometric_displaced_normal"], m["displaced_normal"])
    base = m["position"].astype(np.float64)
    v = np.broadcast_to(((np.arange(64) + 0.5) / 64)[:, None], cov.shape)[cov]
    inside = (v > 1 / 8) & (v < 7 / 8)  # not the pole rows' collapsed triangles
    assert np.abs(np.linalg.norm(base[inside], axis=1) - 1).max() < 1e-6
    assert angle_deg(decode_colours(m["geometric_normal"][inside]), base[inside]).max() < FLOAT32_DEG
    assert angle_deg(decode_colours(m["normal"][inside]), base[inside]).max() < FLOAT32_DEG
    P = base
    expected = np.stack([0.01 * np.sin(9 * P[:, 2]), np.full(len(P), 0.005), 0.02 * np.cos(5 * P[:, 0])], 1)
    assert np.abs(m["displaced_position"] - (P + expected)).max() < 1e-6


@pytest.mark.parametrize("method, margin", [("SMOOTH", 0), ("SMOOTH", 8), ("PAPER", 8)])
def test_a_source_that_must_stay_on_one_thread_bakes_the_same(method, margin):
    """Its calls all on the thread that started the bake (the workers' calls made there:
    core.schedule.Served), the same maps as a shared source's."""
    import threading
    soup = sphere_mesh(16, 8)
    s = BakeSettings(width=128, height=64, margin=margin, threads=2, tile=32, method=method)
    threads = []

    def fn(P, N, u, v):
        threads.append(threading.get_ident())
        return offset_n(P, N, u, v)
    a = bake(soup, PointFunction(offset_n), s)
    b = bake(soup, PointFunction(fn, thread_safe=False), s)
    np.testing.assert_array_equal(a.maps["displaced_normal"], b.maps["displaced_normal"])
    assert len(threads) >= 8 and set(threads) == {threading.get_ident()}


@pytest.mark.parametrize("method, margin", [("SMOOTH", 0), ("SMOOTH", 8), ("PAPER", 0), ("PAPER", 8)])
def test_an_exclusive_source_runs_with_no_other_thread_alive(method, margin):
    """A source that must run alone (``exclusive``: Cycles' bake, for the material source) is
    called while no other thread of the bake exists: neither a worker nor the helper thread that
    builds the ghosts across the seams (the paper method, and baked Adjacent Faces margins,
    started it beside the first tiles: Blender 4.5's bake then crashed; and the helper of the
    bake before, let go without waiting, could still be running), and bakes the same maps."""
    import threading
    soup = sphere_mesh(16, 8)
    s = BakeSettings(width=128, height=64, margin=margin, threads=2, tile=32, method=method)
    before = set(threading.enumerate())
    others_seen = []

    class Alone(PointFunction):
        exclusive = True

        def __call__(self, points):
            others_seen.append([t.name for t in threading.enumerate()
                                if t not in before and t is not threading.current_thread()])
            return super().__call__(points)
    a = bake(soup, PointFunction(offset_n), s)
    # the bake before (with its helper thread for a shared source) leaves none running either
    assert set(threading.enumerate()) <= before, set(threading.enumerate()) - before
    b = bake(soup, Alone(offset_n, thread_safe=False), s)
    np.testing.assert_array_equal(a.maps["displaced_normal"], b.maps["displaced_normal"])
    assert len(others_seen) > 4 and not any(others_seen), others_seen
