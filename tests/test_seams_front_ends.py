"""The margin type reaches the bake from bake.py and from the panel's settings."""

import numpy as np
import pytest

from helpers import assert_one_line_error, bake_py

pytest.importorskip("bpy")


def smart_projected_sphere(bpy, name="Islands"):
    """A smooth UV sphere unwrapped by Smart UV Project: islands with gaps and seams between them."""
    from helpers import add_sphere
    obj = add_sphere(bpy, segments=24, rings=12, name=name)
    bpy.ops.object.mode_set(mode='EDIT')
    bpy.ops.mesh.select_all(action='SELECT')
    bpy.ops.uv.smart_project(island_margin=0.05)
    bpy.ops.object.mode_set(mode='OBJECT')
    return obj


def test_bake_script_margin_types(bpy, tmp_path):
    blend = tmp_path / "islands.blend"
    smart_projected_sphere(bpy)
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    from displaced_normals.core.files import read_exr
    maps = {}
    for name, extra in (("default", []), ("adjacent", ["--margin-type", "adjacent"]),
                        ("extend", ["--margin-type", "extend"])):
        out = tmp_path / f"{name}.exr"
        code, _, stderr = bake_py("--blend", str(blend), "--object", "Islands", "--size", "64", "--margin", "4",
                              "--expr", "0.05*sin(9*Px)*sin(7*Py)", "--output", str(out), "--quiet", *extra)
        assert code == 0, stderr
        maps[name] = read_exr(str(out))
    cov = maps["default"]["coverage"][..., 0] > 0
    np.testing.assert_array_equal(maps["extend"]["coverage"][..., 0] > 0, cov)
    default, adjacent, extend = (maps[n]["displaced_normal"] for n in ("default", "adjacent", "extend"))
    np.testing.assert_array_equal(default, adjacent)
    # the covered texels are the same (their fans read across the seams either way); the margins differ
    np.testing.assert_array_equal(adjacent[cov], extend[cov])
    margin = ~cov & (np.abs(extend - [0.5, 0.5, 1.0]).max(axis=-1) > 0)
    assert margin.sum() > 100
    assert (np.abs(adjacent[margin] - extend[margin]).max(axis=-1) > 1e-3).mean() > 0.5


def test_bake_script_refuses_another_margin_type(tmp_path):
    code, _, stderr = bake_py("--demo", "--size", "32", "--margin-type", "copy", "--output", str(tmp_path / "x.exr"))
    assert_one_line_error(code, stderr, "margin-type")
    assert not (tmp_path / "x.exr").exists()


def test_panel_margin_type_reaches_the_bake(bpy):
    from displaced_normals.operators.bridge.job import Job, bake_object

    from helpers import image_rgb
    obj = smart_projected_sphere(bpy)
    props = bpy.context.scene.displaced_normals
    assert props.margin_type == 'ADJACENT_FACES'
    props.width, props.height, props.margin, props.margin_type = 32, 32, 3, 'EXTEND'
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    got = image_rgb(bpy.data.images[f"{obj.name}_displaced_normal"])
    job = Job(width=32, height=32, margin=3, margin_type='EXTEND', image_name="check")
    expected = bake_object(obj, bpy.context.evaluated_depsgraph_get(), job).result.maps["displaced_normal"]
    np.testing.assert_array_equal(got, expected)
    job.margin_type = 'ADJACENT_FACES'
    other = bake_object(obj, bpy.context.evaluated_depsgraph_get(), job).result.maps["displaced_normal"]
    assert np.abs(other - expected).max() > 1e-3
