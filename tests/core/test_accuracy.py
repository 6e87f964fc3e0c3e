"""Accuracy of the whole bake (core.pipeline.bake) against exact normals of analytic surfaces.

References are obtained by differentiating the exact displaced surface (analytically on the
plane, by central differences of the exact parametric formula on the sphere), never from
the mesh or from the baker. Errors are angles in degrees; run with ``pytest -s`` to see the
tables.

Most tests here are about the paper's method (method='PAPER'): the fan kernel's stencil and
its second-order convergence, step 4 on faceted meshes, the blur of the undisplaced positions.
Tests of conventions both methods share (tangent space, mirrored UVs, threads and tiles) run
with both. The smooth method's accuracy against the reference it is built for (the nearest
point of the smooth surface a mesh stands for) is tested in ``test_smooth.py``; the sphere
tests below measure against the sphere's analytic (u, v) parameterization, which no method can
recover from a coarse mesh's piecewise-affine UVs.

Where the tolerances come from
------------------------------
On a height field z = h(x, y) sampled with texel spacing d the Figure 1 fan sum is linear in
h: its x component is the stencil [2 (h_E - h_W) + (h_NE - h_NW) + (h_SE - h_SW)] / (8 d)
(a central difference smoothed by (1, 2, 1) / 4 across), whose leading error is
d^2 / 6 h_xxx + d^2 / 4 h_xyy. For h = A sin(k x) sin(k y) that is a relative slope error
of (1/6 + 1/4) (k d)^2 = 5/12 (k d)^2, and the normal's angle is off by that times
|grad h| / (1 + |grad h|^2) <= A k. The fan is point-symmetric, so the odd terms cancel for
any smooth displacement and the same second-order bound holds with A k replaced by the
largest gradient of the displacement. One-sided fans at the border are first order:
about d |second derivative|.
"""

import numpy as np
import pytest

from displaced_normals.core.displacement import PointFunction
from displaced_normals.core.pipeline import BakeSettings, bake
from displaced_normals.core.raster import RasterSetup, rasterize
from displaced_normals.core.soup import TriangleSoup
from displaced_normals.core.tangent import from_colour

from analytic import (
    boundary_mask,
    central_difference_normal,
    normal_from_partials,
    plane_mesh,
    rotation_matrix,
    sphere_mesh,
    sphere_point,
    texel_centres,
)
from helpers import angle_deg, decode_colours

# the numpy path, whatever ran before (conftest.bake_path; tests/core/test_accel.py compares the compiled
# one with it)
pytestmark = pytest.mark.bake_path("numpy")

FAN_CONSTANT = 5.0 / 12.0
# The tiles compute in float32 (positions relative to a point of the tile): the fan's cross
# products of texel-sized differences carry ~20 float32 epsilons (1.2e-7) of relative error,
# about 1.5e-4 degree; the colours add 6e-8 per component.
FLOAT32_DEG = 3e-4
# the leading-order prediction is not an exact bound once several frequencies mix
PREDICTION_SLACK = 1.1

PLANE_SIZE = 256
A, K = 0.02, 12.0           # height A sin(K x) sin(K y) on the unit square
VEC = (0.01, 9.0, 0.015, 7.0, 0.02, 12.0)  # amplitudes and frequencies of the vector case


def report(title, rows):
    print(f"\n{title}")
    for row in rows:
        print("  " + row)


def errors(baked_colours, exact, mask):
    a = angle_deg(decode_colours(baked_colours), exact)[mask]
    return float(a.max()), float(a.mean())


# =========================================================================== plane

def height(x, y):
    return A * np.sin(K * x) * np.sin(K * y)


def height_normal(x, y):
    """normalize(X_x x X_y) for X = (x, y, h): (-h_x, -h_y, 1)."""
    hx = A * K * np.cos(K * x) * np.sin(K * y)
    hy = A * K * np.sin(K * x) * np.cos(K * y)
    return normal_from_partials(np.stack([np.ones_like(x), 0 * x, hx], -1), np.stack([0 * x, np.ones_like(x), hy], -1))


def vector(x, y):
    a1, k1, a2, k2, a3, k3 = VEC
    return np.stack([a1 * np.sin(k1 * y + 0.3), a2 * np.cos(k2 * x), a3 * np.sin(k3 * x) * np.cos(k3 * y)], -1)


def vector_normal(x, y):
    """X = (x + d_x, y + d_y, d_z): partial derivatives written out."""
    a1, k1, a2, k2, a3, k3 = VEC
    xx = np.stack([np.ones_like(x), -a2 * k2 * np.sin(k2 * x), a3 * k3 * np.cos(k3 * x) * np.cos(k3 * y)], -1)
    xy = np.stack([a1 * k1 * np.cos(k1 * y + 0.3), np.ones_like(x), -a3 * k3 * np.sin(k3 * x) * np.sin(k3 * y)], -1)
    return normal_from_partials(xx, xy)


def height_bound_deg(size):
    d = 1.0 / size
    return np.degrees(PREDICTION_SLACK * FAN_CONSTANT * (K * d) ** 2 * A * K) + FLOAT32_DEG


def vector_bound_deg(size):
    a1, k1, a2, k2, a3, k3 = VEC
    d = 1.0 / size
    jacobian = np.sqrt((a1 * k1) ** 2 + (a2 * k2) ** 2 + 2 * (a3 * k3) ** 2)  # max Frobenius norm
    return np.degrees(PREDICTION_SLACK * FAN_CONSTANT * (max(k1, k2, k3) * d) ** 2 * jacobian) + FLOAT32_DEG


def border_bound_deg(size):
    return np.degrees(A * K * K / size)  # d |h''|, the same for both cases (a3 = A, k3 = K)


def plane_height(P, N, u, v):
    return height(P[:, 0], P[:, 1])


def plane_vector(P, N, u, v):
    return vector(P[:, 0], P[:, 1])


def bake_plane(disp, size=PLANE_SIZE, space="OBJECT", **kw):
    kw.setdefault("mirrored", False)
    kw.setdefault("method", "PAPER")
    soup = plane_mesh(8, mirrored=kw.pop("mirrored"), rotation=kw.pop("rotation", None))
    s = BakeSettings(width=size, height=size, space=space, margin=0, **kw)
    return bake(soup, PointFunction(disp), s)


def plane_masks(size):
    covered = np.ones((size, size), dtype=bool)
    border = boundary_mask(covered)
    return ~border, border


@pytest.mark.parametrize("case", ["height", "vector"])
def test_plane_object_space(case):
    """The paper's fan kernel: second order inside the map, first order at its border."""
    disp, exact_fn, bound = {"height": (plane_height, height_normal, height_bound_deg),
                             "vector": (plane_vector, vector_normal, vector_bound_deg)}[case]
    rows, maxima = [], {}
    for size in (128, PLANE_SIZE):
        r = bake_plane(disp, size)
        assert r.coverage.all()
        u, v = texel_centres(size, size)
        exact = exact_fn(u, v)
        interior, border = plane_masks(size)
        imax, imean = errors(r.maps["displaced_normal"], exact, interior)
        bmax, bmean = errors(r.maps["displaced_normal"], exact, border)
        maxima[size] = imax
        rows.append(f"{size:4d}^2  interior max {imax:.4f} mean {imean:.4f}   border max {bmax:.4f} mean {bmean:.4f}"
                    f"   (interior bound {bound(size):.4f}, border bound {border_bound_deg(size):.4f})")
        assert imax < bound(size)
        assert bmax < border_bound_deg(size)
    report(f"plane, {case} displacement, object space (degrees)", rows)
    # second order: halving the texel size divides the error by ~4
    assert 3.5 < maxima[128] / maxima[PLANE_SIZE] < 4.5


def test_plane_height_error_matches_the_stencil_prediction():
    """The measured error is the predicted leading term 5/12 (k d)^2 max(g / (1 + g^2)): the
    kernel really is the Figure 1 fan (a different stencil would have another constant)."""
    r = bake_plane(plane_height)
    u, v = texel_centres(PLANE_SIZE, PLANE_SIZE)
    interior, _ = plane_masks(PLANE_SIZE)
    imax, _ = errors(r.maps["displaced_normal"], height_normal(u, v), interior)
    g = A * K  # the largest slope; g / (1 + g^2) is increasing up to g = 1
    predicted = np.degrees(FAN_CONSTANT * (K / PLANE_SIZE) ** 2 * g / (1 + g * g))
    report("plane, height: measured vs predicted interior max",
           [f"measured {imax:.5f}  predicted {predicted:.5f}"])
    assert abs(imax - predicted) < 0.05 * predicted


@pytest.mark.parametrize("method", ["SMOOTH", "PAPER"])
@pytest.mark.parametrize("green", ["OPENGL", "DIRECTX"])
def test_plane_tangent_space(green, method):
    """A tilted, rotated plane so that tangent and object space differ: the tangent colours
    decode to the exact normal expressed in the frame (T, B, N) = R (x, y, z), and the
    object colours to R times it."""
    R = rotation_matrix([0.3, -0.5, 0.8], 0.9)
    x_axis, y_axis, z_axis = R[:, 0], R[:, 1], R[:, 2]

    def disp(P, N, u, v):
        local = P @ R  # back to plane coordinates
        return height(local[:, 0], local[:, 1])

    ts = bake_plane(disp, space="TANGENT", rotation=R, green=green, method=method)
    obj = bake_plane(disp, space="OBJECT", rotation=R, method=method)
    u, v = texel_centres(PLANE_SIZE, PLANE_SIZE)
    exact_local = height_normal(u, v)
    if green == "DIRECTX":
        exact_local = exact_local * [1, -1, 1]
    interior, border = plane_masks(PLANE_SIZE)
    tmax, tmean = errors(ts.maps["displaced_normal"], exact_local, interior)
    omax, omean = errors(obj.maps["displaced_normal"], height_normal(u, v) @ R.T, interior)
    report(f"rotated plane, height, {green}, {method} (degrees)",
           [f"tangent interior max {tmax:.4f} mean {tmean:.4f}", f"object  interior max {omax:.4f} mean {omean:.4f}"])
    assert tmax < height_bound_deg(PLANE_SIZE)
    assert omax < height_bound_deg(PLANE_SIZE)
    # the two maps really differ (the frame is not the identity)
    assert np.abs(ts.maps["displaced_normal"] - obj.maps["displaced_normal"]).max() > 0.1
    assert np.linalg.norm(x_axis - [1, 0, 0]) > 0.1 and np.linalg.norm(z_axis - [0, 0, 1]) > 0.1 and y_axis.any()


@pytest.mark.parametrize("method", ["SMOOTH", "PAPER"])
def test_plane_vector_tangent_space(method):
    r = bake_plane(plane_vector, space="TANGENT", method=method)
    u, v = texel_centres(PLANE_SIZE, PLANE_SIZE)
    interior, _ = plane_masks(PLANE_SIZE)
    imax, imean = errors(r.maps["displaced_normal"], vector_normal(u, v), interior)
    report(f"plane, vector, tangent space, {method} (degrees)", [f"interior max {imax:.4f} mean {imean:.4f}"])
    assert imax < vector_bound_deg(PLANE_SIZE)


@pytest.mark.parametrize("method", ["SMOOTH", "PAPER"])
@pytest.mark.parametrize("case", ["height", "vector"])
def test_mirrored_uvs(case, method):
    """u -> 1 - u: every UV triangle is clockwise, the tangent is -x with sign -1. Object
    space still gives the exact normal, and tangent space its components in (-x, +y, z)."""
    disp, exact_fn, bound = {"height": (plane_height, height_normal, height_bound_deg),
                             "vector": (plane_vector, vector_normal, vector_bound_deg)}[case]
    size = PLANE_SIZE
    obj = bake_plane(disp, space="OBJECT", mirrored=True, method=method)
    ts = bake_plane(disp, space="TANGENT", mirrored=True, method=method)
    u, v = texel_centres(size, size)
    x = 1.0 - u  # texel (column) i holds the point x = 1 - u_i
    exact = exact_fn(x, v)
    interior, border = plane_masks(size)
    omax, omean = errors(obj.maps["displaced_normal"], exact, interior)
    tmax, tmean = errors(ts.maps["displaced_normal"], exact * [-1, 1, 1], interior)
    bmax, _ = errors(obj.maps["displaced_normal"], exact, border)
    report(f"mirrored plane, {case}, {method} (degrees)",
           [f"object interior max {omax:.4f} mean {omean:.4f}, border max {bmax:.4f}",
            f"tangent interior max {tmax:.4f} mean {tmean:.4f}"])
    assert omax < bound(size)
    assert tmax < bound(size)
    assert bmax < border_bound_deg(size)


def test_zero_displacement_returns_the_shading_normal():
    """The paper's method with no displacement: Gd = G, so the result is the interpolated
    shading normal, here a field that varies across the plane (normalize(L(x, y)) with L
    affine, which barycentric interpolation reproduces exactly; the grid's vertices sit on the
    rasterizer's fixed-point grid, 8 texels apart, so snapping moves nothing). (The smooth
    method gives its base's normal instead: test_smooth.py.)"""
    def shading(x, y):
        return np.stack([0.4 * x - 0.2, 0.3 * y - 0.5 * x, 1.0 + 0.2 * y], -1)

    soup = plane_mesh(8, normals=shading)
    s = BakeSettings(width=64, height=64, space="OBJECT", margin=0, maps="ALL", method="PAPER")
    r = bake(soup, PointFunction(lambda P, N, u, v: np.zeros(len(P))), s)
    u, v = texel_centres(64, 64)
    exact = shading(u, v)
    exact /= np.linalg.norm(exact, axis=-1, keepdims=True)
    got = r.maps["displaced_normal"].astype(np.float64) * 2 - 1
    assert np.abs(got - exact).max() < 2.5e-7  # float32 colour storage
    np.testing.assert_allclose(r.maps["displaced_normal"], r.maps["normal"], atol=1.2e-7)
    # a curved, faceted mesh too: the sphere
    soup = sphere_mesh(12, 6)
    r = bake(soup, PointFunction(lambda P, N, u, v: np.zeros(len(P))),
             BakeSettings(width=64, height=32, space="OBJECT", margin=0, maps="ALL", method="PAPER"))
    assert np.abs(r.maps["geometric_normal"] - r.maps["normal"]).max() > 0.01  # G really differs from Ns
    np.testing.assert_allclose(r.maps["displaced_normal"], r.maps["normal"], atol=1.2e-7)


@pytest.mark.parametrize("method", ["SMOOTH", "PAPER"])
def test_constant_height_on_a_plane_gives_the_plane_normal(method):
    r = bake_plane(lambda P, N, u, v: np.full(len(P), 0.05), size=64, method=method)
    np.testing.assert_array_equal(r.maps["displaced_normal"], np.broadcast_to([0.5, 0.5, 1.0], (64, 64, 3)))
    R = rotation_matrix([1.0, 2.0, 0.5], 1.1)
    r = bake_plane(lambda P, N, u, v: np.full(len(P), -0.03), size=64, rotation=R, method=method)
    got = decode_colours(r.maps["displaced_normal"])
    assert angle_deg(got, R[:, 2]).max() < FLOAT32_DEG


# =========================================================================== sphere

SPHERE_W, SPHERE_H = 256, 128
SA, SM, SN = 0.02, 6, 6  # height SA sin(2 pi SM u) sin(pi SN v)
TESSELLATIONS = (8, 16, 32, 64)  # latitude bands; twice as many longitude segments
MIN_REFINEMENT_GAIN = 2.0  # faceting error is second order in the edge length: ~4 expected
# step 4 against step 2 alone on faceted meshes (measured ~10x on the mean, 2-5x on the max)
STEP4_MEAN_GAIN = 3.0
STEP4_MAX_GAIN = 1.5


def sphere_h(u, v):
    return SA * np.sin(2 * np.pi * SM * u) * np.sin(np.pi * SN * v)


def sphere_vec(P, N):
    """An offset that depends on both the position and the normal, as the paper's does."""
    return 0.02 * np.stack([np.sin(3 * N[..., 1] + 1) + np.sin(2 * P[..., 0]), np.sin(4 * N[..., 2]),
                            np.sin(5 * N[..., 0]) + np.sin(3 * P[..., 2])], -1)


def sphere_uv_vec(u, v):
    """An offset given in UV only (no dependence on the mesh's position or normal)."""
    return 0.02 * np.stack([np.sin(2 * np.pi * 3 * u), np.cos(np.pi * 4 * v),
                            np.sin(2 * np.pi * 2 * u + np.pi * 3 * v)], -1)


SPHERE_CASES = {
    # name: (displacement for the baker, exact displaced surface X(u, v))
    "height": (lambda P, N, u, v: sphere_h(u, v),
               lambda u, v: sphere_point(u, v) * (1 + sphere_h(u, v))[..., None]),
    "vector(P,N)": (lambda P, N, u, v: sphere_vec(P, N),
                    lambda u, v: sphere_point(u, v) + sphere_vec(sphere_point(u, v), sphere_point(u, v))),
    "vector(u,v)": (lambda P, N, u, v: sphere_uv_vec(u, v),
                    lambda u, v: sphere_point(u, v) + sphere_uv_vec(u, v)),
}

_exact_cache = {}


def sphere_exact(case):
    if case not in _exact_cache:
        u, v = texel_centres(SPHERE_W, SPHERE_H)
        _exact_cache[case] = central_difference_normal(SPHERE_CASES[case][1], u, v)
    return _exact_cache[case]


def sphere_mask():
    """Away from the poles (where the parametrization degenerates) and from the seam
    (where the UV island ends: one-sided fans, blur halo): 10 texels from the seam."""
    u, v = texel_centres(SPHERE_W, SPHERE_H)
    return (v > 0.15) & (v < 0.85) & (u > 0.04) & (u < 0.96)


def sphere_errors(case, n, blur=0, space="OBJECT", geometric=False):
    """(max, mean) error of the paper method's displaced normal map; with ``geometric`` also
    that of the geometric displaced normal map (step 2 alone, before the correction of step 4)."""
    soup = sphere_mesh(2 * n, n)
    r = bake(soup, PointFunction(SPHERE_CASES[case][0]),
             BakeSettings(width=SPHERE_W, height=SPHERE_H, space=space, margin=0, blur=blur,
                          maps="ALL" if geometric else "DISPLACED", method="PAPER"))
    mask = sphere_mask() & r.coverage
    out = errors(r.maps["displaced_normal"], sphere_exact(case), mask)
    if geometric:
        return out, errors(r.maps["geometric_displaced_normal"], sphere_exact(case), mask)
    return out


def sphere_height_bound_deg():
    """Map-resolution part of the error at the finest mesh (the faceting part is gone):
    texel spacing 2 pi / W along u and pi / H along v, the same angular frequency 6 along
    both, and a slope A k / sin(theta) largest at the mask's edge."""
    kd = SM * 2 * np.pi / SPHERE_W
    slope = SA * SN / np.sin(np.pi * 0.15)
    return np.degrees(PREDICTION_SLACK * FAN_CONSTANT * kd ** 2 * slope) + FLOAT32_DEG


@pytest.mark.parametrize("case", ["height", "vector(P,N)"])
def test_sphere_error_decreases_with_tessellation(case):
    """Faceting error falls with refinement (second order: ~4x per halving of the edges)
    until the map resolution dominates; on coarse meshes step 4 (Ns + Gd - G) removes most
    of the faceting that the geometric displaced normal Gd alone shows."""
    rows, results = [], []
    for n in TESSELLATIONS:
        (emax, emean), (gmax, gmean) = sphere_errors(case, n, geometric=True)
        results.append((emax, emean, gmax, gmean))
        rows.append(f"{2 * n:4d} x {n:3d} segments   displaced max {emax:.4f} mean {emean:.4f}"
                    f"   (geometric displaced alone: max {gmax:.4f} mean {gmean:.4f})")
    report(f"sphere {SPHERE_W}x{SPHERE_H}, {case} displacement, object space (degrees)", rows)
    for (max0, mean0, _, _), (max1, mean1, _, _) in zip(results, results[1:]):
        assert max0 > MIN_REFINEMENT_GAIN * max1
        assert mean0 > mean1
    for emax, emean, gmax, gmean in results[:3]:  # faceted meshes
        assert emean < gmean / STEP4_MEAN_GAIN
        assert emax < gmax / STEP4_MAX_GAIN
    if case == "height":
        assert results[-1][0] < sphere_height_bound_deg()


@pytest.mark.parametrize("method", ["SMOOTH", "PAPER"])
def test_sphere_tangent_space_decodes_to_the_object_space_bake(method):
    """Decode the tangent map as Blender does, with the mesh's interpolated (unnormalized)
    normal and tangent at each texel: the object-space bake comes back."""
    soup = sphere_mesh(128, 64)
    disp = SPHERE_CASES["height"][0]
    s = dict(width=SPHERE_W, height=SPHERE_H, margin=0, method=method)
    ts = bake(soup, PointFunction(disp), BakeSettings(space="TANGENT", **s))
    obj = bake(soup, PointFunction(disp), BakeSettings(space="OBJECT", **s))
    tri, bary = rasterize(RasterSetup(soup.uvs, SPHERE_W, SPHERE_H), 0, 0, SPHERE_W, SPHERE_H)
    cov = tri >= 0
    np.testing.assert_array_equal(cov, ts.coverage)
    t, w = tri[cov], bary[cov]
    n = np.einsum("kc,kcd->kd", w, soup.normals[t])
    tan = np.einsum("kc,kcd->kd", w, soup.tangents[t])
    b = np.sign(tan[:, 3:]) * np.cross(n, tan[:, :3])
    c = ts.maps["displaced_normal"][cov].astype(np.float64) * 2 - 1
    decoded = c[:, :1] * tan[:, :3] + c[:, 1:2] * b + c[:, 2:] * n
    err = angle_deg(decoded, decode_colours(obj.maps["displaced_normal"][cov]))
    report(f"sphere 128x64, {method}: tangent map decoded vs object map (degrees)", [f"max {err.max():.6f}"])
    assert err.max() < FLOAT32_DEG
    if method == "PAPER":
        # and it is accurate against the exact parametric surface as well
        emax, _ = errors(obj.maps["displaced_normal"], sphere_exact("height"), sphere_mask() & cov)
        assert emax < sphere_height_bound_deg()


@pytest.mark.parametrize("case", ["height", "vector(u,v)"])
def test_blur_reduces_faceting_on_a_coarse_sphere(case):
    rows, table = [], {}
    for n in (8, 16):
        for blur in (0, 2, 4):
            table[n, blur] = sphere_errors(case, n, blur)
            rows.append(f"{2 * n:3d} x {n:2d}  blur {blur}   max {table[n, blur][0]:.4f}"
                        f"   mean {table[n, blur][1]:.4f}")
    report(f"sphere, {case}: blur vs faceting (degrees)", rows)
    for n in (8, 16):
        for blur in (2, 4):
            assert table[n, blur][0] < table[n, 0][0]
            assert table[n, blur][1] < table[n, 0][1]


@pytest.mark.xfail(strict=True, reason="measured: with an offset that depends on the mesh's interpolated "
                   "normal and position, blur lowers the mean error but RAISES the max error on a coarse "
                   "sphere (16x8: 2.55 -> 2.88 -> 3.02 degrees for blur 0, 2, 4); only the base is blurred, "
                   "the offset keeps the facets of the interpolated normal (the paper's method; the smooth "
                   "method has no facets to blur, see test_smooth.py)")
def test_blur_reduces_max_error_for_normal_dependent_offsets():
    table = {blur: sphere_errors("vector(P,N)", 8, blur) for blur in (0, 2, 4)}
    report("sphere 16x8, vector(P,N): blur vs faceting (degrees)",
           [f"blur {b}  max {e[0]:.4f}  mean {e[1]:.4f}" for b, e in table.items()])
    assert table[2][1] < table[0][1] and table[4][1] < table[0][1]  # the mean does improve
    assert table[2][0] < table[0][0] and table[4][0] < table[0][0]


# =========================================================================== UV islands

def test_islands_touching_in_uv_space_do_not_mix():
    """Two UV islands side by side in UV space, far apart on the surface: the texels along
    their common border must get their own island's normal, not a mix of both, also when the
    undisplaced positions are blurred."""
    # island A: u in [0, 0.5], the plane z = 0; island B: u in [0.5, 1], a plane at x = 5
    def quad(p00, p10, p11, p01, uvs):
        pos = np.array([[p00, p10, p11], [p00, p11, p01]], dtype=float)
        uv = np.array([[uvs[0], uvs[1], uvs[2]], [uvs[0], uvs[2], uvs[3]]], dtype=float)
        return pos, uv
    pa, ua = quad((0, 0, 0), (1, 0, 0), (1, 2, 0), (0, 2, 0), [(0, 0), (0.5, 0), (0.5, 1), (0, 1)])
    pb, ub = quad((5, 0, 0), (5, 0, 1), (5, 2, 1), (5, 2, 0), [(0.5, 0), (1, 0), (1, 1), (0.5, 1)])
    nb = np.cross(pb[0, 1] - pb[0, 0], pb[0, 2] - pb[0, 0])
    nb /= np.linalg.norm(nb)
    pos = np.concatenate([pa, pb])
    uvs = np.concatenate([ua, ub])
    normals = np.concatenate([np.broadcast_to((0, 0, 1.0), (2, 3, 3)), np.broadcast_to(nb, (2, 3, 3))])
    soup = TriangleSoup(pos, normals, uvs)
    # as given, both islands have the UV edge (0.5, 0)-(0.5, 1) and would count as one: move
    # B a hair to the right, as two islands packed edge to edge are
    soup.uvs[2:, :, 0] += 1e-3
    assert len(set(RasterSetup(soup.uvs, 32, 16).islands)) == 2
    for blur in (0, 2):
        r = bake(soup, PointFunction(lambda P, N, u, v: np.zeros(len(P))),
                 BakeSettings(width=32, height=16, space="OBJECT", maps="ALL", margin=0, blur=blur))
        g = from_colour(r.maps["geometric_normal"])
        g /= np.linalg.norm(g, axis=-1, keepdims=True)
        cov = r.coverage
        left = np.zeros_like(cov)
        left[:, :16] = True
        assert np.abs(g[cov & left] - (0, 0, 1)).max() < 1e-5, blur
        assert np.abs(g[cov & ~left] - nb).max() < 1e-5, blur


# =========================================================================== determinism

def determinism_soup():
    return sphere_mesh(16, 8)


def determinism_disp(P, N, u, v):
    return 0.02 * np.sin(2 * np.pi * 6 * u) * np.sin(np.pi * 6 * v) + 0.01 * np.sin(7 * P[:, 0])


@pytest.mark.parametrize("method, blur", [("PAPER", 0), ("PAPER", 3), ("SMOOTH", 0)])
def test_threads_and_tiles_give_identical_maps(method, blur):
    """threads 1 or 2, tiles 16 to 256 (with blur the paper method's halo must be 1 + 2 blur
    texels: with a 16-texel tile most texels are near a tile edge). The paper method's tiles
    compute in float32 relative to a point of their own, so maps agree to a few float32 ulps,
    not bit for bit (a missing halo shows as errors of order 0.1); the smooth method's texels
    depend on nothing but themselves."""
    soup = determinism_soup()
    ref = None
    for tile, threads in ((256, 1), (256, 2), (16, 1), (16, 2), (40, 2), (100, 1)):
        r = bake(soup, PointFunction(determinism_disp),
                 BakeSettings(width=SPHERE_W, height=SPHERE_H, space="TANGENT", margin=6, threads=threads, blur=blur,
                              tile=tile, maps="ALL", method=method))
        if ref is None:
            ref = r
            continue
        np.testing.assert_array_equal(r.coverage, ref.coverage)
        for name in ref.maps:
            np.testing.assert_allclose(r.maps[name], ref.maps[name], atol=2e-6, rtol=0,
                                       err_msg=f"{name} tile {tile}")


def test_blur_changes_the_map():
    """The blur tests above are meaningful only if blur changes the paper method's result."""
    soup = determinism_soup()
    s = dict(width=SPHERE_W, height=SPHERE_H, space="TANGENT", margin=0, method="PAPER")
    a = bake(soup, PointFunction(determinism_disp), BakeSettings(blur=0, **s)).maps["displaced_normal"]
    b = bake(soup, PointFunction(determinism_disp), BakeSettings(blur=3, **s)).maps["displaced_normal"]
    assert np.abs(a - b).max() > 0.01
