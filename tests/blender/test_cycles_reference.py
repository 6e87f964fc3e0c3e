"""Our tangent-space displaced normal map against Blender's own answer: a Cycles CPU
"Selected to Active" normal bake of a finely tessellated, displaced high-poly copy of the same
low-poly sphere (see ``cycles_reference.py`` for how the high-poly is made and why its base
surface is the smooth sphere the shading normals describe, not the faceted low-poly).

Setting: a 32 x 16 smooth UV sphere with radial corner normals, 256 x 256 maps, the high-poly
cut 16 times per low-poly edge (262,144 triangles, sub-edges about half a texel), heights of
amplitude 0.03 (the smooth one tilts normals by up to 16.5 degrees, 7 on average). Run with
``-s`` to see the measured errors.

Where the tolerances come from (measured with bpy 5.3.0 on this setting, degrees):

- With no displacement the two agree to 0.018 max: the tangent frames (MikkTSpace tangent,
  unnormalized interpolated normal, bitangent sign) and the texel-centre convention match.
  On the flat base, Cycles' face normal and our geometric normal map agree to 0.004.
- Against the exact normal of the displaced sphere (by differentiation, a one-off check),
  Cycles is within 0.045 mean and 0.11 max (the high-poly's interpolated vertex normals; 0.008
  mean when cut 32 times), ours within 0.09 mean, 0.28 at the 99th percentile and 0.46 max.
  Ours is the larger part and is the method's own: the fan kernel's finite differences (0.055
  mean at 512 texels) and the flat low-poly base under the displacement (the paper's step 4
  adds the shading-minus-face normal difference, which is exact only as the slope goes to
  zero; with a 64 x 32 sphere the max falls to 0.27).
- Ours against Cycles: mean 0.074, 99th percentile 0.23, max 0.40 for the smooth height; 0.063,
  0.21, 0.31 for the UV height inside triangles. The bounds leave about 1.7x room for platform
  and Cycles-version differences and still catch any convention error (a swapped or flipped
  axis, a half-texel shift, a wrong frame), each of which costs degrees.
"""

import numpy as np
import pytest

import cycles_reference as ref
from helpers import colour_angle_deg, enable_cycles

SIZE = 256
AMPLITUDE = 0.03
# a height that is a smooth function on the sphere (of the unit normal only): no creases
SMOOTH_HEIGHT = f"{AMPLITUDE}*sin(10*Nx+1)*sin(9*Ny+2)*sin(8*Nz+3)"
# a height written in UV; the sin(pi*v) taper keeps the slope in u bounded toward the poles
UV_HEIGHT = f"{AMPLITUDE}*sin(16*pi*u)*sin(8*pi*v)*sin(pi*v)"

# degrees; see the module docstring. With no displacement Cycles' map is the sphere's own
# normals almost everywhere (99th percentile 0.014, max 0.018 usually), but in about one run
# in ten a few texels of Cycles' bake come out up to 0.3 degree off (ours is bit-identical
# between runs): the maximum gets room for that, the percentile keeps the test tight.
ZERO_P99 = 0.05
ZERO_MAX = 0.5
MEAN_MAX = 0.15
P99_MAX = 0.4
ABS_MAX = 0.75
# Cycles' faceted flat base against our own geometric normal map (the face normal)
FLAT_MAX = 0.02
# With no displacement the smooth method's map is its base normal in the interpolated normal's
# frame: on a sphere with radial corner normals the two are the same direction but for the
# precision of Blender's custom normals (16-bit components); measured 5.4e-5 in colour (0.006
# degree), bounded at four times that
SMOOTH_NEUTRAL = 2e-4
# the faceting of a 32-segment sphere: shading normal vs face normal is 0 to 6.7 degrees
FACETING_MEAN_MIN = 2.0


@pytest.fixture
def scene(bpy):
    enable_cycles(bpy)
    return bpy


def report(label, stats):
    print("\n" + ref.format_stats(label, stats))


def test_no_displacement_is_the_neutral_normal(scene):
    """The default (smooth) method's map is neutral to the custom normals' precision and agrees
    with Cycles; the paper's method is neutral exactly (its step 4 cancels: Gd = G)."""
    from displaced_normals.operators.bridge import job as J
    low = ref.build_low_poly(scene, name="NeutralSphere")
    paper = J.bake_object(low, scene.context.evaluated_depsgraph_get(),
                          J.Job(expression="0", width=SIZE, height=SIZE, margin=0, method='PAPER')).result
    assert np.abs(paper.maps["displaced_normal"][paper.coverage] - (0.5, 0.5, 1.0)).max() < 1e-6
    scene.data.objects.remove(low)
    r = ref.compare(scene, "0", size=SIZE)
    covered = r["coverage"]
    assert np.abs(r["ours"][covered] - (0.5, 0.5, 1.0)).max() < SMOOTH_NEUTRAL
    s = r["stats"]
    report("no displacement, ours vs Cycles", s)
    assert s["count"] > 0.8 * covered.sum()
    assert s["p99"] < ZERO_P99
    assert s["max"] < ZERO_MAX


def test_smooth_height_matches_cycles(scene):
    r = ref.compare(scene, SMOOTH_HEIGHT, size=SIZE)
    s = r["stats"]
    report(f"height {SMOOTH_HEIGHT}, ours vs Cycles", s)
    # the map is not trivially neutral: the displacement tilts normals by up to ~20 degrees
    tilt = colour_angle_deg(r["cycles"][r["mask"]], np.broadcast_to((0.5, 0.5, 1.0), (s["count"], 3)))
    print(f"tilt of the Cycles normals from neutral: max {tilt.max():.1f} deg, mean {tilt.mean():.1f} deg")
    assert tilt.max() > 10.0
    assert s["mean"] < MEAN_MAX
    assert s["p99"] < P99_MAX
    assert s["max"] < ABS_MAX


def test_mirrored_uvs_match_cycles(scene):
    """The whole sphere's UVs mirrored (u -> 1 - u): clockwise UV triangles, negative
    bitangent signs. Our fans are oriented by the UV winding and our frames use Blender's
    sign, so the map still agrees with Cycles' as closely as unmirrored."""
    r = ref.compare(scene, SMOOTH_HEIGHT, size=SIZE, mirror_u=True)
    s = r["stats"]
    report(f"mirrored UVs, height {SMOOTH_HEIGHT}, ours vs Cycles", s)
    assert s["mean"] < MEAN_MAX
    assert s["p99"] < P99_MAX
    assert s["max"] < ABS_MAX


def test_uv_height_matches_cycles_inside_triangles(scene):
    """A UV-driven height is creased on the surface along the low-poly edges (see
    ``cycles_reference.affine_interior``); both bakers bake the crease, filtered differently,
    so only texels whose 3x3 block lies inside one low-poly triangle are held to the bounds."""
    r = ref.compare(scene, UV_HEIGHT, size=SIZE)
    inside = ref.affine_interior(r["maps"]["position"], r["coverage"]) & r["mask"]
    assert inside.sum() > 0.3 * r["mask"].sum()
    report(f"height {UV_HEIGHT}, every texel (creases included, not asserted)", r["stats"])
    s = ref.stats(r["errors"][inside])
    report("  inside triangles", s)
    assert s["mean"] < MEAN_MAX
    assert s["p99"] < P99_MAX
    assert s["max"] < ABS_MAX


def test_flat_base_is_the_faceted_low_poly(scene):
    """The reason for the smooth base: a high-poly on the flat triangles bakes the face normal,
    which the paper method's geometric normal map reproduces, and which differs from the
    shading normal (and so from our displaced normal map, where the paper's step 4 removes the
    faceting and the smooth method has none) by degrees."""
    r = ref.compare(scene, "0", size=SIZE, base="FLAT")
    inside = ref.affine_interior(r["maps"]["position"], r["coverage"]) & r["mask"]
    face = ref.stats(colour_angle_deg(r["maps"]["geometric_normal"][inside], r["cycles"][inside]))
    report("flat base, our geometric normal vs Cycles inside triangles", face)
    report("flat base, our displaced normal vs Cycles (the faceting)", r["stats"])
    assert face["max"] < FLAT_MAX
    assert r["stats"]["mean"] > FACETING_MEAN_MIN
