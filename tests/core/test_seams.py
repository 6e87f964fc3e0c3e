"""Neighbourhoods continued across UV seams, and margins baked from the surface across the seam
(core/seams/__init__.py: ghost triangles).

Shapes closed where the surface is (from analytic.py): a UV sphere whose seam and pole vertices have
identical positions, cut into four islands laid out rotated, mirrored and rescaled; a torus whose
UV square wraps around in both directions; a plane (true boundaries only). References are the
analytic surfaces, never the mesh or the baker: a margin texel of an island is compared with the
analytic surface at the island's chart continued (each island's UVs are a similarity of the
sphere's (u, v), so the continuation of its chart across a seam is the (u, v) of the sphere
beyond it), in object space and in the tangent frame of the island's own chart there.

Errors are angles in degrees; ``pytest -s`` prints the tables. The bounds: island-border texels
within BORDER_RATIO of the inside texels' mean error, margins within MARGIN_RATIO of it.
"""

import numpy as np
import pytest

from displaced_normals.core import baker, seams
from displaced_normals.core.displacement import PointFunction
from displaced_normals.core.errors import SettingsError
from displaced_normals.core.pipeline import BakeSettings, bake
from displaced_normals.core.raster import RasterSetup, rasterize
from displaced_normals.core.tangent import NEUTRAL_TANGENT

from analytic import (
    LAYOUTS,
    boundary_mask,
    central_difference_normal,
    chart_to_sphere,
    island_sphere,
    plane_mesh,
    sphere_point,
    texel_centres,
    torus,
    torus_point,
)
from helpers import angle_deg, decode_colours

# the numpy path, whatever ran before (conftest.bake_path; tests/core/test_accel.py compares the compiled
# one with it)
pytestmark = pytest.mark.bake_path("numpy")

BORDER_RATIO = 1.25
MARGIN_RATIO = 1.25
# Extend copies the border texel outward: against the surface that continues it is this many
# times worse than the baked margin at least (measured 190x on the sphere below)
EXTEND_WORSE = 20.0
# float32 colours: a neutral colour comes back within a few ulps
COLOUR_EPS = 2.5e-7
SIZE = 256
MARGIN = 6
SPHERE_BAND = (0.15, 0.85)  # the poles, where the (u, v) parametrization degenerates, are left out


# =========================================================================== displacement

def height(P):
    return 0.02 * np.sin(5 * P[..., 0] + 1) * np.sin(4 * P[..., 1] + 2) * np.sin(3 * P[..., 2] + 0.5)


HEIGHT = PointFunction(lambda P, N, u, v: height(P))


def displaced_sphere(u, v):
    s = sphere_point(u, v)
    return s * (1 + height(s))[..., None]


def displaced_torus(u, v):
    eps = 1e-6  # the normal by differences of the exact surface (the torus is not a radial shape)
    p = torus_point(u, v)
    n = np.cross(torus_point(u + eps, v) - torus_point(u - eps, v), torus_point(u, v + eps) - torus_point(u, v - eps))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return p + height(p)[..., None] * n


def report(title, rows):
    print(f"\n{title}")
    for row in rows:
        print("  " + row)


# =========================================================================== the sphere's references

class SphereMaps:
    """Per texel of the island sphere's map: its nearest island (by the chart rectangles), the
    distance to it in texels, and the analytic surface continued from that island's chart."""

    def __init__(self, size=SIZE):
        u, v = texel_centres(size, size)
        x = np.stack([u, v], -1)
        best = None
        for k, layout in enumerate(LAYOUTS):
            pu, pv = chart_to_sphere(x, k)
            du = np.maximum(np.maximum(k / 4 - pu, pu - (k + 1) / 4), 0)
            dv = np.maximum(np.maximum(-pv, pv - 1), 0)
            dist = np.hypot(du, dv) * np.sqrt(abs(np.linalg.det(layout[0]))) * size
            if best is None:
                best, island, self.u, self.v = dist, np.zeros(dist.shape, dtype=int), pu, pv
            else:
                nearer = dist < best
                best = np.where(nearer, dist, best)
                island = np.where(nearer, k, island)
                self.u, self.v = np.where(nearer, pu, self.u), np.where(nearer, pv, self.v)
        self.distance, self.island = best, island
        self.exact = central_difference_normal(displaced_sphere, self.u, self.v)
        self.band = (self.v > SPHERE_BAND[0]) & (self.v < SPHERE_BAND[1])

    def margin(self, coverage, margin=MARGIN):
        """Uncovered texels within the margin of an island (a texel off it at least), in the band."""
        return ~coverage & (self.distance > 0.5) & (self.distance <= margin) & self.band

    def inside(self, coverage, depth):
        """Covered texels at least ``depth`` texels in from every island border, in the band."""
        far = coverage.copy()
        for _ in range(depth):
            far &= ~boundary_mask(far)
        return far & self.band


@pytest.fixture(scope="module")
def sphere():
    soup, owner = island_sphere()
    return soup, owner, SphereMaps()


def bake_sphere(soup, **kw):
    """The four-island sphere baked by the paper's method (whose fans read the ghosts) unless
    ``method`` says otherwise."""
    settings = dict(width=SIZE, height=SIZE, space="OBJECT", margin=MARGIN, method="PAPER")
    settings.update(kw)
    return bake(soup, HEIGHT, BakeSettings(**settings))


# =========================================================================== unfolding

@pytest.mark.bake_path("numpy", baked=False)
def test_neighbours_are_unfolded_onto_the_seam_as_the_chart_continues(sphere):
    """Every ghost of the four-island sphere lies where its island's chart, continued, puts its
    face: the similarity onto the shared UV edge is the chart's own continuation here (each
    island's UVs are a similarity of the sphere's (u, v)), across rotated, rescaled and mirrored
    seams alike; and its tangent frame is the island's chart frame on that face."""
    soup, owner, _ = sphere
    setup = RasterSetup(soup.uvs, SIZE, SIZE)
    adjacency = seams.mesh_adjacency(soup.positions)
    # closed: the only boundaries are the edges of the pole triangles with two pole corners
    degenerate = (adjacency.vertex[:, [0, 1, 2]] == adjacency.vertex[:, [1, 2, 0]]).any(axis=1)
    np.testing.assert_array_equal((adjacency.neighbour < 0).any(axis=1), degenerate)
    ghosts = seams.build_ghosts(soup, setup, adjacency, reach=MARGIN + 2, beyond=2)
    assert len(ghosts) > 500 and ghosts.depth.max() >= 3
    island_of_label = {int(label): int(k) for label, k in zip(setup.islands, owner)}
    islands = np.array([island_of_label[int(label)] for label in ghosts.label])
    assert (islands != owner[ghosts.source]).sum() > 0.9 * len(ghosts)  # ghosts of other islands
    # the face's (u, v) on the sphere, from its own island's UVs
    real_u, real_v = np.zeros((len(ghosts), 3)), np.zeros((len(ghosts), 3))
    for k in range(4):
        mine = owner[ghosts.source] == k
        real_u[mine], real_v[mine] = chart_to_sphere(soup.uvs[ghosts.source[mine]], k)
    continued_u, continued_v = np.zeros_like(real_u), np.zeros_like(real_v)
    for k in range(4):
        mine = islands == k
        continued_u[mine], continued_v[mine] = chart_to_sphere(ghosts.chart[mine], k)
    # the same point of the sphere (u modulo 1: the chart continues around it), away from the
    # poles, where each face has a UV of its own for the pole vertex (unfolded across those edges
    # a face turns about its other end: it fills the gaps between the faces' UVs, but is no
    # continuation of the chart)
    root_v = np.zeros((len(ghosts), 2))
    for k in range(4):
        mine = islands == k
        root_v[mine] = chart_to_sphere(ghosts.root[mine], k)[1]
    away = ((root_v > SPHERE_BAND[0]).all(axis=1) & (root_v < SPHERE_BAND[1]).all(axis=1)
            & (real_v > SPHERE_BAND[0]).all(axis=1) & (real_v < SPHERE_BAND[1]).all(axis=1))
    assert away.sum() > 0.3 * len(ghosts)
    du = (continued_u - real_u + 0.5) % 1.0 - 0.5
    assert np.abs(du[away]).max() < 1e-9 and np.abs(continued_v - real_v)[away].max() < 1e-9
    # the frames: the border triangle's, extrapolated; on the border edge they are its own
    normals, tangents, _ = seams.border_frames(ghosts, soup)
    first = np.flatnonzero(ghosts.depth == 1)
    for end in (0, 1):
        end_point = ghosts.root[first, end][:, None]
        on_edge = np.abs(ghosts.chart[first] - end_point).max(axis=-1) < 1e-12
        corner = np.abs(soup.uvs[ghosts.border[first]] - end_point).max(axis=-1) < 1e-12
        assert (on_edge.sum(axis=1) == 1).all() and (corner.sum(axis=1) == 1).all()
        rows = np.arange(first.size)
        k, j = on_edge.argmax(axis=1), corner.argmax(axis=1)
        np.testing.assert_allclose(normals[first, k], soup.normals[ghosts.border[first], j], atol=1e-9)
        np.testing.assert_allclose(tangents[first, k, :3], soup.tangents[ghosts.border[first], j, :3], atol=1e-9)
        assert rows.size > 100
    for k in range(4):
        assert (tangents[..., 3][islands == k] == np.sign(np.linalg.det(LAYOUTS[k][0]))).all(), k


@pytest.mark.bake_path("numpy", baked=False)
def test_edges_match_within_the_position_tolerance():
    """Edges are matched by positions equal within tolerances.POSITION (1e-6) of the mesh's
    bounding-box diagonal: the analytic sphere_mesh's last column differs from its first by a
    rounding of sin(2 pi) (1e-16) and its u seam continues, as island_sphere's (copied
    positions) does; every corner moved on its own by 1e-7 of the diagonal (a mesh split along
    every edge, its corners rounded) keeps every edge; corners moved by 1e-5 make every edge a
    boundary."""
    from displaced_normals.core import tolerances

    from analytic import sphere_mesh
    assert tolerances.POSITION == 1e-6
    exact = island_sphere(16, 8, [(np.eye(2), np.zeros(2))])[0]
    reference = seams.mesh_adjacency(exact.positions)
    rng = np.random.default_rng(3)
    diagonal = np.linalg.norm(np.ptp(exact.positions.reshape(-1, 3), axis=0))
    for soup, closed in ((sphere_mesh(16, 8), True), (exact, True)):
        adjacency = seams.mesh_adjacency(soup.positions)
        first = soup.uvs[:, :, 0].max(axis=1) <= 1 / 16 + 1e-12
        last = soup.uvs[:, :, 0].min(axis=1) >= 15 / 16 - 1e-12
        across = last[np.where(adjacency.neighbour >= 0, adjacency.neighbour, 0)] & (adjacency.neighbour >= 0)
        assert across[first].any(axis=1).sum() == (8 if closed else 0), closed  # one face per row
    for jitter, kept in ((1e-7, True), (1e-5, False)):
        moved = exact.positions + rng.uniform(-1, 1, exact.positions.shape) * jitter * diagonal
        adjacency = seams.mesh_adjacency(moved)
        if kept:
            np.testing.assert_array_equal(adjacency.neighbour, reference.neighbour)
            np.testing.assert_array_equal(adjacency.edge, reference.edge)
        else:
            assert (adjacency.neighbour == -1).all()
    assert (reference.neighbour >= 0).sum() > 0.8 * reference.neighbour.size  # (the poles' triangles have none)


# =========================================================================== full neighbourhoods

@pytest.mark.parametrize("blur", [0, 2])
def test_island_border_texels_are_as_accurate_as_inside(sphere, blur):
    """Texels by an island border (a neighbour off the island) see the surface across the seam:
    their mean error is within BORDER_RATIO of the inside texels', with and without blur. The
    plane's map border, a true boundary of the mesh, stays one-sided and fails that bound: the
    check tells the two apart."""
    soup, _, ref = sphere
    r = bake_sphere(soup, blur=blur)
    err = angle_deg(decode_colours(r.maps["displaced_normal"]), ref.exact)
    border = boundary_mask(r.coverage) & ref.band
    inside = ref.inside(r.coverage, 2 + 2 * blur)
    rows = [f"border {err[border].mean():.4f} mean, {np.percentile(err[border], 99):.3f} p99 ({border.sum()} "
            f"texels); inside {err[inside].mean():.4f} mean, {np.percentile(err[inside], 99):.3f} p99"]
    report(f"four-island sphere, blur {blur}: island-border texels (degrees)", rows)
    assert err[border].mean() < BORDER_RATIO * err[inside].mean()
    assert border.sum() > 400
    # a true boundary: the plane's map border is one-sided
    plane = bake(plane_mesh(8), PointFunction(lambda P, N, u, v: height(P * 3)),
                 BakeSettings(width=128, height=128, space="OBJECT", margin=0, blur=blur, method="PAPER"))
    u, v = texel_centres(128, 128)
    exact = central_difference_normal(lambda a, b: np.stack([a, b, height(np.stack([a, b, 0 * a], -1) * 3)], -1),
                                      u, v)
    plane_err = angle_deg(decode_colours(plane.maps["displaced_normal"]), exact)
    edge = boundary_mask(plane.coverage)
    far = ~boundary_mask(plane.coverage) & np.pad(np.ones((128 - 4 - 4 * blur,) * 2, bool), 2 + 2 * blur)
    assert plane_err[edge].mean() > 3 * BORDER_RATIO * plane_err[far].mean()


@pytest.mark.parametrize("blur", [0, 2])
def test_a_torus_wraps_around_the_map(blur):
    """The torus' UV square is one island whose borders are all seams: the map's border texels
    read the surface beyond the map's border (the halo beyond it is rasterized for ghosts) and
    are as accurate as the inside."""
    size = (128, 64)
    r = bake(torus(), HEIGHT, BakeSettings(width=size[0], height=size[1], space="OBJECT", margin=0, blur=blur,
                                          method="PAPER"))
    assert r.coverage.all()
    err = angle_deg(decode_colours(r.maps["displaced_normal"]), central_difference_normal(displaced_torus,
                                                                                        *texel_centres(*size)))
    border = boundary_mask(r.coverage)
    inside = np.zeros_like(border)
    d = 2 + 2 * blur
    inside[d:-d, d:-d] = True
    report(f"torus, blur {blur} (degrees)", [f"map border {err[border].mean():.4f} mean, max {err[border].max():.3f}; "
                                             f"inside {err[inside].mean():.4f} mean, max {err[inside].max():.3f}"])
    assert err[border].mean() < BORDER_RATIO * err[inside].mean()
    assert err[border].max() < BORDER_RATIO * err[inside].max()


# =========================================================================== margins

@pytest.mark.parametrize("method", ["PAPER", "SMOOTH"])
def test_margins_hold_the_surface_across_the_seam(sphere, method):
    """Adjacent Faces: margin texels hold the analytic surface continued across the seam, baked as
    covered texels are (within MARGIN_RATIO of the inside's mean error); Extend's copies are far
    off it. The coverage stays the real coverage (rasterized independently here). Both methods:
    the smooth one bakes its margin texels at the points of the faces across the seam."""
    soup, _, ref = sphere
    rows, errors = [], {}
    for kind in ("ADJACENT_FACES", "EXTEND"):
        r = bake_sphere(soup, margin_type=kind, maps="ALL", method=method)
        err = angle_deg(decode_colours(r.maps["displaced_normal"]), ref.exact)
        margin, inside = ref.margin(r.coverage), ref.inside(r.coverage, 2)
        errors[kind] = err[margin].mean(), np.percentile(err[margin], 99), err[inside].mean()
        rows.append(f"{kind:14s} margin {errors[kind][0]:.4f} mean, {errors[kind][1]:.3f} p99 ({margin.sum()} "
                    f"texels); inside {errors[kind][2]:.4f} mean")
        tri, _ = rasterize(RasterSetup(soup.uvs, SIZE, SIZE), 0, 0, SIZE, SIZE)
        np.testing.assert_array_equal(r.coverage, tri >= 0)
        assert margin.sum() > 2000
    report(f"four-island sphere, margins in object space, {method.lower()} method (degrees)", rows)
    mean, p99, inside_mean = errors["ADJACENT_FACES"]
    assert mean < MARGIN_RATIO * inside_mean
    assert errors["EXTEND"][0] > EXTEND_WORSE * mean
    # the baked positions are the mesh's continued: as near the analytic sphere at the continued
    # (u, v) as the covered texels' are at theirs
    r = bake_sphere(soup, maps="ALL", method=method)
    margin, inside = ref.margin(r.coverage), r.coverage & ref.band
    gap = np.linalg.norm(r.maps["position"] - sphere_point(ref.u, ref.v), axis=-1)
    assert gap[margin].max() < 1.01 * gap[inside].max()


def bilinear(image, u, v):
    """Bilinear lookups of an (h, w, 3) image at UVs (k,), clamped at the border, as GPUs read."""
    h, w = image.shape[:2]
    x, y = u * w - 0.5, v * h - 0.5
    x0 = np.clip(np.floor(x).astype(int), 0, w - 2)
    y0 = np.clip(np.floor(y).astype(int), 0, h - 2)
    fx, fy = np.clip(x - x0, 0, 1)[:, None], np.clip(y - y0, 0, 1)[:, None]
    return ((image[y0, x0] * (1 - fx) + image[y0, x0 + 1] * fx) * (1 - fy)
            + (image[y0 + 1, x0] * (1 - fx) + image[y0 + 1, x0 + 1] * fx) * fy)


def mip_level(colours, level):
    """A mip level as GPUs build it: colours averaged over 2**level squares."""
    f = 2 ** level
    h, w = colours.shape[0] // f, colours.shape[1] // f
    return colours[:h * f, :w * f].reshape(h, f, w, f, -1).mean(axis=(1, 3))


class Lookups:
    """What a renderer reads at the covered texels of the sphere's map: a bilinear lookup of a
    mip level, decoded as Blender decodes (the texel's interpolated corner normal and tangent,
    rasterized here on their own), against the same lookup of the mip level of the analytic
    normals, continued across the seams."""

    def __init__(self, soup, ref):
        tri, bary = rasterize(RasterSetup(soup.uvs, SIZE, SIZE), 0, 0, SIZE, SIZE)
        self.covered = tri >= 0
        t, w = tri[self.covered], bary[self.covered]
        self.normal = np.einsum("kc,kcd->kd", w, soup.normals[t])
        self.tangent = np.einsum("kc,kcd->kd", w, soup.tangents[t])
        u, v = texel_centres(SIZE, SIZE)
        self.u, self.v = u[self.covered], v[self.covered]
        self.exact = ref.exact * 0.5 + 0.5
        far = ref.inside(self.covered, 8)
        self.band = (self.covered & ~far & ref.band)[self.covered]  # within 8 texels of a border
        self.inside = far[self.covered]
        self.island = ref.island[self.covered]

    def errors(self, colours, level):
        ts = bilinear(mip_level(colours, level), self.u, self.v) * 2 - 1
        b = np.where(self.tangent[:, 3:] < 0, -1.0, 1.0) * np.cross(self.normal, self.tangent[:, :3])
        decoded = ts[:, :1] * self.tangent[:, :3] + ts[:, 1:2] * b + ts[:, 2:] * self.normal
        return angle_deg(decoded, decode_colours(bilinear(mip_level(self.exact, level), self.u, self.v)))


def test_tangent_space_margins_are_what_lookups_by_the_border_need(sphere):
    """Tangent space: a margin is read through filtering, at points by the island's border, and
    decoded there with the border's own frames; so margin texels are encoded in the frame of the
    border triangle they continue, extrapolated. Bilinear lookups of mip levels 1 to 3 within 8
    texels of a border then err as the inside's do (within MARGIN_RATIO), on every island at
    mip 2 (as is, rotated, mirrored: across its seams the neighbours have the other handedness,
    rescaled); with Extend's copies, or without a margin, they do not."""
    soup, _, ref = sphere
    look = Lookups(soup, ref)
    rows = []
    for label, kw in (("Adjacent Faces", {}), ("Extend", {"margin_type": "EXTEND"}), ("no margin", {"margin": 0})):
        colours = bake(soup, HEIGHT, BakeSettings(width=SIZE, height=SIZE, **{"margin": MARGIN, "method": "PAPER",
                                                                               **kw})).maps[
            "displaced_normal"]
        ratios = {}
        for level in (1, 2, 3):
            err = look.errors(colours, level)
            ratios[level] = err[look.band].mean() / err[look.inside].mean()
            rows.append(f"{label:14s} mip {level}: by the border {err[look.band].mean():.3f} mean, "
                        f"{np.percentile(err[look.band], 99):.2f} p99; inside {err[look.inside].mean():.3f} mean")
            if label == "Adjacent Faces":
                assert ratios[level] < MARGIN_RATIO, (level, ratios[level])
            if label == "Adjacent Faces" and level == 2:
                for k in range(4):
                    mine = look.island == k
                    assert err[look.band & mine].mean() < MARGIN_RATIO * err[look.inside & mine].mean(), k
        if label != "Adjacent Faces":
            assert ratios[2] > MARGIN_RATIO, (label, ratios)
    report("four-island sphere, tangent space: lookups of mip levels by the borders (degrees)", rows)


def test_margins_end_at_the_margin(sphere):
    """Beyond the margin the neutral colour, whatever the ghosts reach; within it nothing left
    unbaked or unfilled."""
    soup, _, ref = sphere
    r = bake_sphere(soup, margin=3, space="TANGENT")
    from displaced_normals.core.margin import nearest_covered
    _, _, d2 = nearest_covered(r.coverage, 3)
    far = ~r.coverage & (d2 > 9)
    assert far.sum() > 10000
    np.testing.assert_array_equal(r.maps["displaced_normal"][far], np.broadcast_to(NEUTRAL_TANGENT, (far.sum(), 3)))
    near = ~r.coverage & (d2 <= 9)
    assert (np.abs(r.maps["displaced_normal"][near] - NEUTRAL_TANGENT).max(axis=-1) > 1e-3).mean() > 0.99


def test_ghost_points_carry_the_uvs_of_their_faces(sphere):
    """The displacement is called on points of the surface continued across the seams, with the
    texture coordinates of the face each lies on (interpolated from its corners), not the texel
    centre's."""
    soup, _, _ = sphere
    seen = []

    def record(points):
        seen.append((points.triangle, points.barycentric, points.uv))
        return np.zeros(len(points))
    record.thread_safe = True
    bake(soup, record, BakeSettings(width=SIZE, height=SIZE, margin=MARGIN, method="PAPER"))
    tri, bary, uv = (np.concatenate(a) for a in zip(*seen))
    # covered texels come with their centre's UV; the others are the ghost points
    centre = np.abs((uv * SIZE - 0.5) - np.rint(uv * SIZE - 0.5)).max(axis=1) < 1e-9
    assert (~centre).sum() > 5000
    np.testing.assert_allclose(uv[~centre], np.einsum("kc,kcd->kd", bary[~centre], soup.uvs[tri[~centre]]), atol=1e-12)


def test_nothing_continues_across_true_boundaries():
    """A plane has boundaries only: Adjacent Faces is Extend there, bit for bit."""
    soup = plane_mesh(4)
    soup.uvs = soup.uvs * 0.5 + 0.25
    maps = [bake(soup, HEIGHT, BakeSettings(width=64, height=64, margin=5, margin_type=kind, maps="ALL")).maps
            for kind in ("ADJACENT_FACES", "EXTEND")]
    for name in maps[0]:
        np.testing.assert_array_equal(maps[0][name], maps[1][name], err_msg=name)


def test_a_source_that_fails_beyond_the_texels_leaves_those_margins_to_extend(sphere):
    """A displacement that is finite at the texel centres but not at the points across the seams
    still bakes: those margin texels take Extend's copy, and nothing is refused."""
    soup, _, ref = sphere

    def picky(points):
        centre = np.abs((points.uv * SIZE - 0.5) - np.rint(points.uv * SIZE - 0.5)).max(axis=1) < 1e-9
        return np.where(centre, height(points.position), np.nan)
    picky.thread_safe = True
    r = bake(soup, picky, BakeSettings(width=SIZE, height=SIZE, space="OBJECT", margin=MARGIN, method="PAPER"))
    extend = bake(soup, picky, BakeSettings(width=SIZE, height=SIZE, space="OBJECT", margin=MARGIN,
                                            margin_type="EXTEND", method="PAPER"))
    np.testing.assert_array_equal(r.maps["displaced_normal"], extend.maps["displaced_normal"])
    margin = ref.margin(r.coverage)
    np.testing.assert_array_equal(r.maps["displaced_normal"][margin], extend.maps["displaced_normal"][margin])


@pytest.mark.bake_path("numpy", baked=False)
def test_margin_type_is_checked():
    for bad in ("ADJACENT", "extend", "", None):
        with pytest.raises(SettingsError, match="margin_type must be one of adjacent_faces, extend"):
            BakeSettings(margin_type=bad).validate()
    assert BakeSettings().margin_type == "ADJACENT_FACES"


@pytest.mark.parametrize("samples", [1, 4])
def test_margins_are_the_same_whatever_the_tiles_and_threads(sphere, samples):
    """Ghost samples are chosen per (texel, island) by their distance to their border edge, and
    the margin's extent by the whole map's coverage: tiles and threads do not change the maps
    (float32 sums relative to a point of each tile: a few ulps)."""
    soup, _, _ = sphere
    ref = None
    for tile, threads in ((512, 1), (32, 2), (48, 3)):
        r = bake(soup, HEIGHT, BakeSettings(width=128, height=128, margin=4, blur=1, samples=samples, tile=tile,
                                            threads=threads, maps="ALL"))
        if ref is None:
            ref = r
            continue
        np.testing.assert_array_equal(r.coverage, ref.coverage)
        for name in ref.maps:
            np.testing.assert_allclose(r.maps[name], ref.maps[name], atol=2e-6, rtol=0, err_msg=f"{name} tile {tile}")


@pytest.mark.bake_path("numpy", baked=False)
def test_best_of_groups_of_no_samples_is_empty():
    """A tile whose candidate samples are all left out (under their own island, outside their
    strip) has no groups: no sample, and no error."""
    none = np.zeros(0, dtype=np.int64)
    assert seams.best_of_groups(none, np.zeros(0), none).size == 0
    best = seams.best_of_groups(np.array([5, 3, 5, 3]), np.array([1.0, 2.0, 0.5, 2.0]), np.array([0, 1, 2, 0]))
    assert sorted(best.tolist()) == [2, 3]


def test_a_tile_whose_ghost_samples_are_all_left_out_bakes(sphere):
    """At 200 texels in tiles of 32 some tile's region meets ghosts only on texels its own island
    covers (all left out); the maps are those of one tile (as the 30000 texel demo's tiles were,
    where the bake failed)."""
    soup, _, _ = sphere
    ref = bake_sphere(soup, width=200, height=200, tile=512, threads=1)
    r = bake_sphere(soup, width=200, height=200, tile=32, threads=1)
    np.testing.assert_array_equal(r.coverage, ref.coverage)
    for name in ref.maps:
        np.testing.assert_allclose(r.maps[name], ref.maps[name], atol=2e-6, rtol=0, err_msg=name)


@pytest.mark.parametrize("margin_type", ["EXTEND", "ADJACENT_FACES"])
def test_ghosts_built_beside_the_tiles_give_the_same_maps(margin_type, monkeypatch):
    """With two threads the ghosts are built on a helper thread while the tiles covered wholly
    by one island bake (those first, then the rest, which wait for the ghosts): the maps are the
    one-thread bake's, bit for bit. The ghosts are held back a moment, so that tiles do bake
    before them; the torus's one island covers its middle tiles wholly."""
    import threading
    import time
    soup = torus(48, 24)
    settings = dict(width=256, height=256, margin=4, margin_type=margin_type, method="PAPER", tile=32)
    ref = bake(soup, HEIGHT, BakeSettings(threads=1, **settings))
    built, early = [], []

    class Late(seams.Continuation):
        def __init__(self, *args, **kw):
            time.sleep(0.5)
            super().__init__(*args, **kw)
            built.append(threading.current_thread())

    def tile(self, box, _tile=baker.Baker.tile):
        _tile(self, box)
        early.append(not built)  # done before the ghosts were
    monkeypatch.setattr(seams, "Continuation", Late)
    monkeypatch.setattr(baker.Baker, "tile", tile)
    r = bake(soup, HEIGHT, BakeSettings(threads=2, **settings))
    np.testing.assert_array_equal(r.coverage, ref.coverage)
    for name in ref.maps:
        np.testing.assert_array_equal(r.maps[name], ref.maps[name], err_msg=name)
    assert built[0] is not threading.main_thread() and len(early) == 64 and sum(early) >= 8


def test_the_helper_thread_and_the_tiles_share_the_cores(monkeypatch):
    """With two threads, the helper building the ghosts and the tiles never work three at a
    time: while the helper works, one tile at a time (a tile waiting for the ghosts lets
    another run); the maps are the one-thread bake's."""
    import threading
    import time
    soup = torus(48, 24)
    settings = dict(width=256, height=256, margin=4, method="PAPER", tile=32)
    ref = bake(soup, HEIGHT, BakeSettings(threads=1, **settings))
    lock, busy, most = threading.Lock(), [0], [0]

    def working(seconds):
        with lock:
            busy[0] += 1
            most[0] = max(most[0], busy[0])
        time.sleep(seconds)
        with lock:
            busy[0] -= 1

    class Late(seams.Continuation):
        def __init__(self, *args, **kw):
            working(0.4)
            super().__init__(*args, **kw)

    def displace(self, tile, _displace=baker.Baker.displace):
        working(0.01)
        _displace(self, tile)
    monkeypatch.setattr(seams, "Continuation", Late)
    monkeypatch.setattr(baker.Baker, "displace", displace)
    r = bake(soup, HEIGHT, BakeSettings(threads=2, **settings))
    assert most[0] == 2
    for name in ref.maps:
        np.testing.assert_array_equal(r.maps[name], ref.maps[name], err_msg=name)
