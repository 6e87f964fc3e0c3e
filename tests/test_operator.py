"""The operator end to end in the bpy module."""

import numpy as np
import pytest

from blender_util import add_grid, add_sphere, angles_deg, image_rgb, unit

# an 8-bit-free float image holds the colours exactly; tolerances cover float32 maths only
FLOAT_TOL = 1e-4


def settings(bpy, **values):
    props = bpy.context.scene.displaced_normals
    for k, v in values.items():
        setattr(props, k, v)
    return props


def test_operator_makes_float_non_color_image(blender):
    bpy = blender
    obj = add_sphere(bpy)
    settings(bpy, expression="0.02 * sin(40 * u)", width=64, height=32)
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    image = bpy.data.images[f"{obj.name}_displaced_normal"]
    assert tuple(image.size) == (64, 32)
    assert image.is_float
    assert image.colorspace_settings.name == 'Non-Color'
    rgb = image_rgb(image)
    v = rgb * 2 - 1
    assert np.allclose(np.linalg.norm(v, axis=-1), 1.0, atol=1e-4)


def test_zero_displacement_is_the_flat_tangent_normal(blender):
    bpy = blender
    obj = add_sphere(bpy)
    settings(bpy, expression="0", width=64, height=64, margin=0)
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    rgb = image_rgb(bpy.data.images[f"{obj.name}_displaced_normal"])
    # margin 0: texels off the islands hold the neutral colour too
    assert np.abs(rgb - np.array([0.5, 0.5, 1.0])).max() < FLOAT_TOL


def test_height_on_a_grid_matches_the_analytic_normal(blender):
    bpy = blender
    add_grid(bpy, size=2.0, cuts=16)
    a, k = 0.02, 3.0
    # grid: x, y in [-1, 1], UV = (x + 1) / 2; exact normal of z = a sin(k x) cos(k y)
    settings(bpy, expression=f"{a} * sin({k} * Px) * cos({k} * Py)", width=128, height=128, space='OBJECT')
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    rgb = image_rgb(bpy.data.images["Grid_displaced_normal"])
    xs = ((np.arange(128) + 0.5) / 128) * 2 - 1
    X, Y = np.meshgrid(xs, xs)
    exact = np.stack([-a * k * np.cos(k * X) * np.cos(k * Y), a * k * np.sin(k * X) * np.sin(k * Y),
                      np.ones_like(X)], -1)
    err = angles_deg(rgb, exact * 0.5 + 0.5)
    assert err[1:-1, 1:-1].max() < 0.05
    # the tangent-space bake of a flat grid (T = +x, B = +y) is the same vector
    settings(bpy, space='TANGENT')
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    ts = image_rgb(bpy.data.images["Grid_displaced_normal"])
    assert angles_deg(ts, rgb)[1:-1, 1:-1].max() < 0.05
    settings(bpy, green='DIRECTX')
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    dx = image_rgb(bpy.data.images["Grid_displaced_normal"])
    assert np.allclose(dx[..., 1], 1.0 - ts[..., 1], atol=FLOAT_TOL)


def test_rebake_reuses_and_resizes_the_same_image(blender):
    bpy = blender
    obj = add_sphere(bpy)
    settings(bpy, width=32, height=32)
    bpy.ops.object.bake_displaced_normals()
    first = bpy.data.images[f"{obj.name}_displaced_normal"]
    settings(bpy, width=48, height=24)
    bpy.ops.object.bake_displaced_normals()
    again = bpy.data.images[f"{obj.name}_displaced_normal"]
    assert again == first and tuple(again.size) == (48, 24)
    assert len([i for i in bpy.data.images if i.name.startswith(obj.name)]) == 1


def test_all_maps_and_exr_file(blender, tmp_path):
    bpy = blender
    from displaced_normals.core.files import read_exr
    obj = add_sphere(bpy)
    path = tmp_path / "maps.exr"
    settings(bpy, width=64, height=64, maps='ALL', filepath=str(path))
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    for name in ("displaced_normal", "normal", "geometric_normal", "geometric_displaced_normal"):
        assert f"{obj.name}_{name}" in bpy.data.images
    layers = read_exr(str(path))
    assert set(layers) == {"displaced_normal", "normal", "geometric_normal", "geometric_displaced_normal",
                           "position", "displaced_position", "coverage"}
    image = image_rgb(bpy.data.images[f"{obj.name}_displaced_normal"])
    assert np.abs(layers["displaced_normal"] - image).max() < FLOAT_TOL
    # undisplaced positions of a unit sphere lie within the sphere, on its facets
    cov = layers["coverage"][..., 0] > 0.5
    r = np.linalg.norm(layers["position"][cov], axis=-1)
    assert 0.98 < r.min() and r.max() < 1.0 + 1e-5


def test_flat_shading_gives_face_normals(blender):
    bpy = blender
    bpy.ops.mesh.primitive_cube_add()
    obj = bpy.context.active_object
    obj.data.shade_flat()
    settings(bpy, expression="0", width=64, height=64, space='OBJECT', margin=0)
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    v = unit(image_rgb(bpy.data.images[f"{obj.name}_displaced_normal"]))
    from displaced_normals.core.files import read_exr  # noqa: F401  (same package loads)
    # every covered texel is an axis direction (a cube face normal)
    covered = np.abs(v).max(-1) > 0.999
    assert covered.sum() > 0.3 * 64 * 64
    assert np.allclose(np.sort(np.abs(v[covered]), axis=-1)[:, :2], 0.0, atol=1e-4)


def test_ngons_are_baked(blender):
    bpy = blender
    bpy.ops.mesh.primitive_circle_add(vertices=12, fill_type='NGON')
    obj = bpy.context.active_object
    settings(bpy, expression="0", width=32, height=32, margin=0)
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    rgb = image_rgb(bpy.data.images[f"{obj.name}_displaced_normal"])
    assert np.abs(rgb - np.array([0.5, 0.5, 1.0])).max() < FLOAT_TOL


def test_modifiers_count(blender):
    bpy = blender
    obj = add_grid(bpy, size=2.0, cuts=2)
    mod = obj.modifiers.new("Subdivision", 'SUBSURF')
    mod.levels = 2
    settings(bpy, expression="0", width=32, height=32, space='OBJECT', maps='ALL', margin=0)
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}


@pytest.mark.parametrize("make, message", [
    ("camera", "not a mesh"),
    ("nouv", "no UV map"),
])
def test_operator_refuses_objects(blender, make, message):
    bpy = blender
    if make == "camera":
        bpy.ops.object.camera_add()
    else:
        bpy.ops.mesh.primitive_cube_add(calc_uvs=False)
        obj = bpy.context.active_object
        while obj.data.uv_layers:
            obj.data.uv_layers.remove(obj.data.uv_layers[0])
    assert not bpy.ops.object.bake_displaced_normals.poll()
    with pytest.raises(RuntimeError, match=message):
        bpy.ops.object.bake_displaced_normals()


def test_bad_expression_is_refused_and_changes_nothing(blender):
    bpy = blender
    obj = add_sphere(bpy)
    settings(bpy, expression="0", width=16, height=16)
    bpy.ops.object.bake_displaced_normals()
    image = bpy.data.images[f"{obj.name}_displaced_normal"]
    before = image_rgb(image).copy()
    settings(bpy, expression="sin(Px) + foo")
    with pytest.raises(RuntimeError, match="Unknown name 'foo' at column 11"):
        bpy.ops.object.bake_displaced_normals()
    assert np.array_equal(image_rgb(image), before)
