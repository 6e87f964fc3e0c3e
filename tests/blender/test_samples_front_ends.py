"""Samples and bitangents reach the bake from bake.py and from the panel's settings."""

import numpy as np
import pytest

from helpers import assert_one_line_error, bake_py

pytest.importorskip("bpy")


def test_bake_script_samples_and_bitangent(tmp_path):
    from displaced_normals.core.io.files import read_exr
    maps = {}
    for name, extra in (("one", []), ("four", ["--samples", "4"]), ("vertex", ["--samples", "4", "--bitangent",
                                                                              "vertex"])):
        out = tmp_path / f"{name}.exr"
        code, _, stderr = bake_py("--demo", "--size", "64", "--margin", "0", "--output", str(out), "--quiet", *extra)
        assert code == 0, stderr
        maps[name] = read_exr(str(out))
    one, four, vertex = (maps[n]["displaced_normal"] for n in ("one", "four", "vertex"))
    cov = maps["one"]["coverage"][..., 0] > 0
    # different maps, the same coverage; 4 samples: the coverage holds fractions in [0, 1]
    # (on this fine sphere per-vertex and per-pixel bitangents differ little, but they differ)
    assert np.abs(four - one)[cov].max() > 0.01 and np.abs(vertex - four)[cov].max() > 1e-5
    fraction = maps["four"]["coverage"][..., 0]
    assert fraction.min() >= 0 and fraction.max() == 1.0
    np.testing.assert_array_equal(fraction > 0, cov)


@pytest.mark.parametrize("value", ["3", "8", "100", "x"])
def test_bake_script_refuses_other_sample_counts(tmp_path, value):
    code, _, stderr = bake_py("--demo", "--size", "32", "--samples", value, "--output", str(tmp_path / "x.exr"))
    assert_one_line_error(code, stderr, "samples")
    assert not (tmp_path / "x.exr").exists()


def test_panel_samples_reach_the_bake(bpy):
    from displaced_normals.operators.bridge.job import Job, bake_object

    from helpers import add_sphere, image_rgb
    obj = add_sphere(bpy)
    props = bpy.context.scene.displaced_normals
    props.width, props.height, props.samples, props.bitangent = 32, 16, '9', 'VERTEX'
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    got = image_rgb(bpy.data.images[f"{obj.name}_displaced_normal"])
    job = Job(width=32, height=16, samples=9, bitangent='VERTEX', image_name="check")
    expected = bake_object(obj, bpy.context.evaluated_depsgraph_get(), job).result.maps["displaced_normal"]
    np.testing.assert_array_equal(got, expected)
    job.samples = 1
    other = bake_object(obj, bpy.context.evaluated_depsgraph_get(), job).result.maps["displaced_normal"]
    assert np.abs(other - expected).max() > 1e-3
