"""The maps by name: ``maps`` as a set name or a list of names, the height and displacement maps
against the expression at each texel's point (references computed here, from the analytic
surfaces: not from the bake), the tangent-space displacement against the frame of Blender's
Vector Displacement node built by hand, and the PNG encoding of maps of values.

Blender's own reading of the displacement map (its Vector Displacement node, through Cycles) is
tested in ``tests/blender/test_maps_blender.py``.
"""

import numpy as np
import pytest

from displaced_normals.core.errors import SettingsError
from displaced_normals.core.expression import compile_expression
from displaced_normals.core.io import files
from displaced_normals.core.pipeline import BakeSettings, bake
from displaced_normals.core.settings import ALL_MAPS, parse_maps
from displaced_normals.core.tangent import DisplacementFrame, from_vector_displacement

from analytic import plane_mesh, rotation_matrix, sphere_mesh, texel_centres

pytestmark = pytest.mark.bake_path("numpy", baked=False)
# the tests that bake
BAKES = pytest.mark.bake_path("numpy")

# maps are float32: a value of magnitude up to ~0.05 is stored within this
FLOAT32 = 1e-8


@pytest.mark.parametrize("value,expected", [
    ("displaced", "DISPLACED"), ("ALL", "ALL"), ("displaced_normal", "DISPLACED"),
    ("height, displacement", ("height", "displacement")),
    (["displacement", "normal", "height"], ("normal", "height", "displacement")),
    ("position,height", ("height", "position")),
])
def test_maps_by_name_are_put_in_file_order(value, expected):
    assert parse_maps(value) == expected
    assert BakeSettings(maps=value).validate().maps == expected


@pytest.mark.parametrize("value,words", [
    ("heights", "unknown map 'heights'"), ("", "no map named"), (" , ", "no map named"), ([], "no map named"),
    (3, "maps must be displaced, all or a list of map names"), (["height", 2], "list of map names"),
])
def test_bad_map_names_are_refused(value, words):
    with pytest.raises(SettingsError, match=words):
        BakeSettings(maps=value).validate()


def test_all_holds_every_map():
    assert BakeSettings(maps="ALL").map_names == ALL_MAPS
    assert {"height", "displacement", "curvature", "position", "coverage"} - set(ALL_MAPS) == {"coverage"}


def _sphere_bake(expression, method, space="OBJECT", maps=("height", "displacement", "position")):
    soup = sphere_mesh(48, 24)
    settings = BakeSettings(width=96, height=48, method=method, space=space, maps=maps, margin=0)
    return bake(soup, compile_expression(expression), settings)


@BAKES
@pytest.mark.parametrize("method", ["SMOOTH", "PAPER"])
def test_the_height_of_a_height_source_is_its_value_at_the_texel(method):
    """A height source: the map holds the expression at the texel's UV (times Scale)."""
    r = bake(sphere_mesh(48, 24), compile_expression("0.02 * sin(20 * u) * sin(13 * v) + 0.01"),
             BakeSettings(width=96, height=48, method=method, maps="height", margin=0, scale=1.5))
    u, v = texel_centres(96, 48)
    expected = 1.5 * (0.02 * np.sin(20 * u) * np.sin(13 * v) + 0.01)
    assert r.maps["height"].shape == (48, 96, 1)
    covered = r.coverage
    assert covered.mean() > 0.95
    assert np.abs(r.maps["height"][..., 0] - expected)[covered].max() < 3 * FLOAT32
    assert np.all(r.maps["height"][~covered] == 0)


@BAKES
@pytest.mark.parametrize("method", ["SMOOTH", "PAPER"])
def test_the_height_of_an_offset_source_is_its_part_along_the_base_normal(method):
    """On a sphere with radial normals both methods' base normal is the sphere's normal at the
    texel's base point (the smooth patch is the sphere; the paper's interpolated normal is
    radial at the flat point): the height is the expression's offset along it."""
    expression = "0.01 * sin(9 * u), 0.02 * cos(7 * v), 0.015"
    r = _sphere_bake(expression, method)
    u, v = texel_centres(96, 48)
    offset = np.stack([0.01 * np.sin(9 * u), 0.02 * np.cos(7 * v), np.full_like(u, 0.015)], axis=-1)
    normal = r.maps["position"] / np.linalg.norm(r.maps["position"], axis=-1, keepdims=True)
    covered = r.coverage
    expected = (offset * normal).sum(axis=-1)
    assert np.abs(r.maps["height"][..., 0] - expected)[covered].max() < 1e-6
    assert np.abs(r.maps["displacement"] - offset)[covered].max() < 2 * FLOAT32


@BAKES
@pytest.mark.parametrize("method", ["SMOOTH", "PAPER"])
@pytest.mark.parametrize("mirrored", [False, True])
def test_tangent_space_displacement_is_read_in_the_vector_displacement_nodes_frame(method, mirrored):
    """A rotated plane (mirrored UVs: tangent -x, sign -1): the frame is known without the bake.
    Blender's Vector Displacement node reads R along the tangent, G along the normal and B along
    sign * cross(normal, tangent); the map decodes to the expression's object-space offset."""
    rotation = rotation_matrix([1.0, 2.0, 0.5], 0.7)
    soup = plane_mesh(6, mirrored=mirrored, rotation=rotation)
    expression = "0.02 * sin(9 * u), 0.01 * cos(5 * v), 0.015 * sin(7 * u * v)"
    r = bake(soup, compile_expression(expression),
             BakeSettings(width=64, height=64, method=method, space="TANGENT", maps="displacement,height",
                          margin=0, green="DIRECTX", bitangent="VERTEX"))  # neither applies to it
    u, v = texel_centres(64, 64)
    offset = np.stack([0.02 * np.sin(9 * u), 0.01 * np.cos(5 * v), 0.015 * np.sin(7 * u * v)], axis=-1)
    # (the expression's offset is in object space: the plane's rotation does not turn it)
    tangent = rotation @ np.array([-1.0 if mirrored else 1.0, 0.0, 0.0])
    normal = rotation @ np.array([0.0, 0.0, 1.0])
    sign = -1.0 if mirrored else 1.0
    bitangent = sign * np.cross(normal, tangent)
    d = r.maps["displacement"]
    covered = r.coverage
    assert covered.all()
    for channel, axis in zip(range(3), (tangent, normal, bitangent)):
        assert np.abs(d[..., channel] - offset @ axis).max() < 2 * FLOAT32, channel
    assert np.abs(r.maps["height"][..., 0] - offset @ normal).max() < 2 * FLOAT32


def test_the_displacement_frame_inverts_the_nodes_reading_on_skew_frames():
    """Interpolated tangents are neither unit nor orthogonal to the normal: the node's reading at
    a subdivided mesh's vertices (``from_vector_displacement``, the tangent made unit and
    perpendicular to the normal there) of the encoded vectors gives the offsets back."""
    rng = np.random.default_rng(5)
    k = 1000
    normals = rng.normal(size=(k, 3)) * rng.uniform(0.5, 1.5, (k, 1))
    tangents = rng.normal(size=(k, 3)) * 0.3 + np.cross(normals, rng.normal(size=(k, 3)))
    signs = np.where(rng.random(k) < 0.5, -1.0, 1.0)
    offsets = rng.normal(size=(k, 3)) * 0.01
    frame = DisplacementFrame(list(normals.T), list(tangents.T), signs)
    encoded = np.stack(frame.to_tangent(list(offsets.T)), axis=1)
    assert frame.ok.all()
    back = from_vector_displacement(encoded, normals, tangents, signs)
    assert np.abs(back - offsets).max() < 1e-12


def test_a_texel_without_tangent_keeps_its_offset_along_the_normal():
    frame = DisplacementFrame([np.array([0.0]), np.array([0.0]), np.array([2.0])],
                              [np.zeros(1)] * 3, np.ones(1))
    assert not frame.ok.any()
    d = frame.to_tangent([np.array([0.3]), np.array([0.0]), np.array([0.5])])
    assert [float(c[0]) for c in d] == [0.0, 0.5, 0.0]


def test_value_maps_in_png_give_their_values_back_through_the_displacement_node(tmp_path):
    """16-bit grey (height) and RGB (displacement): Blender's Displacement node reads
    ``(colour - midlevel) * scale``; with Midlevel 0.5 and Scale 2 * range (printed, and stored
    in the file) that is the value, to half a 16-bit step of the range."""
    rng = np.random.default_rng(1)
    height = rng.uniform(-0.03, 0.02, (20, 30, 1)).astype(np.float32)
    offset = rng.uniform(-0.01, 0.04, (20, 30, 3)).astype(np.float32)
    for name, values in (("height", height), ("displacement", offset)):
        path = tmp_path / f"{name}.png"
        scale = files.write_value_png(str(path), values, fingerprint="abc")
        assert scale == pytest.approx(float(np.abs(values).max()))
        assert files.read_value_range(str(path)) == scale
        assert files.read_fingerprint(str(path)) == "abc"
        colours = files.read_png(str(path))
        assert colours.shape == values.shape
        read = (colours - 0.5) * (2 * scale)
        assert np.abs(read - values).max() <= scale / 65535 * 1.01


def test_a_map_of_zeros_is_encoded_at_mid_grey(tmp_path):
    path = tmp_path / "flat.png"
    assert files.write_value_png(str(path), np.zeros((4, 4, 1), dtype=np.float32)) == 1.0
    assert np.all(files.read_png(str(path)) == 32768 / 65535)


@BAKES
def test_the_exr_holds_one_layer_per_map(tmp_path):
    r = _sphere_bake("0.02 * sin(20 * u)", "SMOOTH", space="TANGENT", maps="ALL")
    path = tmp_path / "all.exr"
    files.write_exr(str(path), r.maps, r.coverage_values)
    layers = files.read_exr(str(path))
    assert sorted(layers) == sorted(ALL_MAPS + ("coverage",))
    assert layers["height"].shape == (48, 96, 1)
    assert layers["displacement"].shape == (48, 96, 3)
    assert layers["curvature"].shape == (48, 96, 1)
    assert np.array_equal(layers["height"], r.maps["height"])


# the curvature map against closed forms: relative error, mean and 99th percentile, on meshes of
# 10,000 triangles (the displaced plane's relative to its largest |H|: its H crosses zero)
CURVATURE_MEAN, CURVATURE_P99 = 0.05, 0.20


def _first_derivatives_only(expression):
    return _FirstDerivativesOnly(expression)


# the smooth method from the expression's second derivatives, the smooth method differenced
# (sources without them: node groups, materials), the paper's method (always differenced)
CURVATURE_PATHS = [pytest.param("SMOOTH", lambda e: e, id="smooth-exact"),
                   pytest.param("SMOOTH", _first_derivatives_only, id="smooth-differenced"),
                   pytest.param("PAPER", lambda e: e, id="paper")]


def _relative(curvature, reference, mask, scale=None):
    error = np.abs(curvature - reference)[mask] / (np.abs(reference[mask]) if scale is None else scale)
    print(f"\ncurvature: mean {error.mean():.5f}, 99th pct {np.percentile(error, 99):.5f}, max {error.max():.4f}")
    return error


@BAKES
@pytest.mark.parametrize("method,source", CURVATURE_PATHS)
def test_the_curvature_of_a_unit_sphere_is_one(method, source):
    """The outside of a sphere of radius r holds 1 / r; here r = 1.5 (the mesh scaled). The two
    rows of triangles at the poles have a corner of no area (the poles' vertices are repeated
    per column): they hold 0, and are left out."""
    soup = sphere_mesh(100, 50)
    soup.positions *= 1.5
    r = bake(soup, source(compile_expression("0")),
             BakeSettings(width=512, height=256, method=method, maps="curvature", margin=0))
    u, v = texel_centres(512, 256)
    surface = r.coverage & (np.abs(v - 0.5) < 0.5 - 1 / 50)
    error = _relative(r.maps["curvature"][..., 0], np.full(u.shape, 1 / 1.5), surface)
    assert error.mean() < CURVATURE_MEAN and np.percentile(error, 99) < CURVATURE_P99


@BAKES
@pytest.mark.parametrize("method,source", CURVATURE_PATHS)
def test_the_curvature_of_a_torus_is_its_closed_form(method, source):
    """H = (R + 2 r cos t) / (2 r (R + r cos t)) at the tube angle t (outer equator 0)."""
    from analytic import TORUS_R, TORUS_r, torus_mesh
    r = bake(torus_mesh(100, 50), source(compile_expression("0")),
             BakeSettings(width=512, height=256, method=method, maps="curvature,position", margin=0))
    p = r.maps["position"].astype(np.float64)
    cos_t = (np.hypot(p[..., 0], p[..., 1]) - TORUS_R) / TORUS_r
    reference = (TORUS_R + 2 * TORUS_r * cos_t) / (2 * TORUS_r * (TORUS_R + TORUS_r * cos_t))
    error = _relative(r.maps["curvature"][..., 0], reference, r.coverage)
    assert error.mean() < CURVATURE_MEAN and np.percentile(error, 99) < CURVATURE_P99


@BAKES
@pytest.mark.parametrize("method,source", CURVATURE_PATHS)
def test_the_curvature_of_a_displaced_plane_is_its_closed_form(method, source):
    """z = f(x, y) = a sin(k x) sin(k y) over the unit square (UV = xy): with the normal up,
    H = -((1 + f_y^2) f_xx - 2 f_x f_y f_xy + (1 + f_x^2) f_yy) / (2 (1 + f_x^2 + f_y^2)^1.5)."""
    a, k = 0.02, 12.0
    r = bake(plane_mesh(71), source(compile_expression(f"{a} * sin({k} * u) * sin({k} * v)")),
             BakeSettings(width=512, height=512, method=method, maps="curvature", margin=0))
    x, y = texel_centres(512, 512)
    fx, fy = a * k * np.cos(k * x) * np.sin(k * y), a * k * np.sin(k * x) * np.cos(k * y)
    fxx = fyy = -a * k * k * np.sin(k * x) * np.sin(k * y)
    fxy = a * k * k * np.cos(k * x) * np.cos(k * y)
    reference = -((1 + fy ** 2) * fxx - 2 * fx * fy * fxy + (1 + fx ** 2) * fyy) / (2 * (1 + fx ** 2 + fy ** 2) ** 1.5)
    error = _relative(r.maps["curvature"][..., 0], reference, r.coverage, scale=np.abs(reference).max())
    assert error.mean() < CURVATURE_MEAN and np.percentile(error, 99) < CURVATURE_P99
    assert np.abs(reference).max() > 2  # the displacement's own curvature, not the plane's 0


@BAKES
def test_curvature_with_samples_and_margins_is_the_texels_average():
    """Four samples per texel: the curvature of the texels' averaged positions and normals; baked
    margins hold the surface's curvature across the seams (a torus continues across both)."""
    from analytic import torus_mesh
    soup = torus_mesh(100, 50)
    one = bake(soup, compile_expression("0"), BakeSettings(width=256, height=128, maps="curvature", margin=4))
    four = bake(soup, compile_expression("0"), BakeSettings(width=256, height=128, maps="curvature", margin=4,
                                                            samples=4))
    c1, c4 = one.maps["curvature"][..., 0], four.maps["curvature"][..., 0]
    assert np.abs(c1 - c4).max() < 0.05 * np.abs(c1).max()
    assert np.all(c1[one.coverage] > 0.4)


class _FirstDerivativesOnly:
    """An expression without its second derivatives: the curvature map is then differenced (as
    for node groups and materials), the normals the same."""

    thread_safe = True
    precision = "float64"

    def __init__(self, expression):
        self.expression = expression

    def __call__(self, points):
        return self.expression(points)

    def derivatives(self, points, directions):
        return self.expression.derivatives(points, directions)


# displaced surfaces whose curvature the smooth method takes from the expression's second
# derivatives (core/smooth_curvature.py), against the analytic surface displaced by the same
# expression (tests/analytic.py): relative to the 99th percentile of |H|, the pole rows left out
EXACT_CASES = [
    ("torus", "0.03 * sin(12 * u) * sin(6 * v)"),
    ("torus", "0.02 * Nz + 0.02 * sin(5 * Px)"),
    ("sphere", "(0.03 * sin(7 * Py), 0.02 * cos(5 * Pz), 0.01 * Px * Py)"),
]


def _against_the_surface(surface, text, source, **settings):
    from analytic import displaced_mean_curvature, torus_mesh
    expression = compile_expression(text)
    soup = torus_mesh(100, 50) if surface == "torus" else sphere_mesh(100, 50)
    r = bake(soup, source(expression), BakeSettings(width=512, height=256, method="SMOOTH", maps="curvature",
                                                     **settings))
    u, v = texel_centres(512, 256)
    reference = displaced_mean_curvature(surface, expression, u.ravel(), v.ravel()).reshape(u.shape)
    mask = r.coverage & (np.abs(v - 0.5) < 0.5 - 2 / 50)
    error = np.abs(r.maps["curvature"][..., 0] - reference)[mask] / np.percentile(np.abs(reference[mask]), 99)
    print(f"\n{surface} {text}: mean {error.mean():.5f}, 99th pct {np.percentile(error, 99):.5f}")
    return error


@BAKES
@pytest.mark.parametrize("surface,text", EXACT_CASES)
def test_an_expression_s_curvature_comes_from_its_second_derivatives(surface, text):
    """Within 1 % mean and 3 % at the 99th percentile (measured: torus 0.56 % / 1.95 %, the torus
    reading the normal 0.08 % / 0.32 %, the sphere's offsets 0.01 % / 0.09 %); the differenced
    curvature of the same bake misses that on the tori (2.2 % / 10 % and 0.6 % / 1.9 %: the
    second case's bound is its own)."""
    exact = _against_the_surface(surface, text, lambda e: e, margin=0)
    assert exact.mean() < 0.01 and np.percentile(exact, 99) < 0.03
    differenced = _against_the_surface(surface, text, _FirstDerivativesOnly, margin=0)
    assert differenced.mean() > exact.mean()
    if text == EXACT_CASES[0][1]:
        assert not (differenced.mean() < 0.01 and np.percentile(differenced, 99) < 0.03)


@BAKES
def test_exact_curvature_with_samples_and_baked_margins():
    """Four samples per texel and Adjacent Faces margins (baked across the torus' seams, from the
    ghost samples' own faces): the same accuracy, and the margins hold values."""
    error = _against_the_surface("torus", EXACT_CASES[0][1], lambda e: e, samples=4, margin=4,
                                 margin_type="ADJACENT_FACES")
    assert error.mean() < 0.01 and np.percentile(error, 99) < 0.03


def test_the_memory_estimate_holds_the_curvature_s_copy_only_when_differenced():
    """A differenced curvature map keeps every texel's displaced position and normal until the
    tiles are done (CURVATURE_BYTES a texel); one from an expression's second derivatives does
    not, and the estimate before the bake says so."""
    from displaced_normals.core.pipeline import estimate_memory
    from displaced_normals.core.settings import CURVATURE_BYTES
    settings = BakeSettings(width=1024, height=1024, maps="curvature").validate()
    expression = compile_expression("0.01 * sin(9 * u)")
    differenced = estimate_memory(settings, _FirstDerivativesOnly(expression))
    assert differenced - estimate_memory(settings, expression) == 1024 * 1024 * CURVATURE_BYTES
    assert estimate_memory(settings) == differenced
    paper = BakeSettings(width=1024, height=1024, maps="curvature", method="PAPER").validate()
    assert estimate_memory(paper, expression) == estimate_memory(paper)
