"""The margin type reaches the bake from bake.py and from the panel's settings; a mesh split along
its seams bakes as the welded one."""

import contextlib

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
    from displaced_normals.core.io.files import read_exr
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


def split_along_seams(bpy, obj, jitter, seed=1):
    """A copy of ``obj``'s mesh as many exporters write it: a vertex per (vertex, UV) pair, so
    that the vertices of its UV seams are split, each copy moved by up to ``jitter`` of the
    mesh's bounding-box diagonal (float rounding) and stored in float32; the corner normals
    are the original's (custom normals), the loops in the original's order. Returns the object
    and the (split vertices,) bool of the vertices that have another copy."""
    mesh = obj.data
    loops = len(mesh.loops)
    co = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3)
    vertex = np.empty(loops, dtype=np.int32)
    mesh.loops.foreach_get("vertex_index", vertex)
    uv = np.empty(loops * 2, dtype=np.float32)
    mesh.uv_layers[0].uv.foreach_get("vector", uv)
    normals = np.empty(loops * 3, dtype=np.float32)
    mesh.corner_normals.foreach_get("vector", normals)
    start = np.empty(len(mesh.polygons), dtype=np.int32)
    mesh.polygons.foreach_get("loop_start", start)
    total = np.empty(len(mesh.polygons), dtype=np.int32)
    mesh.polygons.foreach_get("loop_total", total)
    keys = np.concatenate([vertex[:, None], uv.reshape(-1, 2).view(np.int32)], axis=1)
    _, first, new = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    new = new.ravel()
    original = vertex[first]
    split = np.bincount(original, minlength=co.shape[0])[original] > 1
    verts = co[original].astype(np.float64)
    size = float(np.linalg.norm(co.max(axis=0) - co.min(axis=0)))
    rng = np.random.default_rng(seed)
    verts[split] += rng.uniform(-1.0, 1.0, (int(split.sum()), 3)) * jitter * size / np.sqrt(3.0)
    out = bpy.data.meshes.new(obj.name + "Split")
    out.from_pydata(verts.astype(np.float32).tolist(), [], [new[s:s + n].tolist() for s, n in zip(start, total)])
    out.uv_layers.new(name=mesh.uv_layers[0].name)
    out.uv_layers[0].uv.foreach_set("vector", uv)
    out.shade_smooth()
    out.normals_split_custom_set(normals.reshape(-1, 3).tolist())
    copy = bpy.data.objects.new(out.name, out)
    bpy.context.collection.objects.link(copy)
    check = np.empty(loops, dtype=np.int32)
    out.loops.foreach_get("vertex_index", check)
    assert np.array_equal(check, new)
    return copy, split


@pytest.mark.parametrize("path", ["numpy", "numba"])
@pytest.mark.parametrize("method", ["PAPER", "SMOOTH"])
def test_a_mesh_split_along_its_seams_bakes_as_the_welded_one(bpy, method, path):
    """Split seam vertices that differ by float rounding (1e-7 of the mesh's size) are one:
    the margins continue across the seams and the fans (the smooth method's vertex operators)
    read both sides, as on the welded mesh: every texel within 0.03 degree of the welded
    mesh's (the custom normals' 16-bit storage costs up to 5e-5 of the corner normals: 0.01
    degree where the seam is split exactly, unperturbed)."""
    from displaced_normals.core import compiled
    from displaced_normals.operators.bridge.job import Job, bake_object

    from helpers import colour_angle_deg
    if path == "numba":
        if not compiled.available():
            pytest.skip("numba is not installed")
        compiled.load_kernels()
        compiled.load_setup()  # the compiled set-up (its hash of the positions) for this small mesh too
    welded = smart_projected_sphere(bpy)
    split, moved = split_along_seams(bpy, welded, 1e-7)
    assert moved.sum() > 100
    job = Job(width=64, height=64, margin=6, method=method, image_name="check", images=False,
              expression="0.05*sin(9*Px)*sin(7*Py)")
    depsgraph = bpy.context.evaluated_depsgraph_get()
    with compiled.numpy_path() if path == "numpy" else contextlib.nullcontext():
        assert (compiled.loaded().setup is None) == (path == "numpy")
        ref, got = (bake_object(o, depsgraph, job).result for o in (welded, split))
    np.testing.assert_array_equal(got.coverage, ref.coverage)
    a, b = ref.maps["displaced_normal"], got.maps["displaced_normal"]
    baked = ref.coverage | (np.abs(a - [0.5, 0.5, 1.0]).max(axis=-1) > 0)
    assert (~ref.coverage & baked).sum() > 500  # the margins
    # matched by exact positions, the margins were Extend's (10 degrees off at the median) and
    # the paper method's fans one-sided (13 degrees on covered texels)
    assert colour_angle_deg(a[baked], b[baked]).max() < 0.03
