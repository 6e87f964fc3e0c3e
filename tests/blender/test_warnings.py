"""The warnings channel: what a bake that succeeded wants the user to know (for now: triangles
skipped for having no UV area) reaches the result, the operator's report, the panel under the
bake button (until the next bake) and bake.py's stderr (also with --quiet)."""

import os
import subprocess
import sys
import types

import numpy as np

from displaced_normals.core.displacement import PointFunction
from displaced_normals.core.pipeline import BakeSettings, bake
from displaced_normals.core.soup import TriangleSoup

from helpers import ROOT


def flat_soup(degenerate):
    """Two triangles covering the unit UV square, plus ``degenerate`` triangles whose UVs are
    one point."""
    pos = np.array([[[0, 0, 0], [1, 0, 0], [1, 1, 0]], [[0, 0, 0], [1, 1, 0], [0, 1, 0]]], dtype=float)
    uvs = pos[..., :2].copy()
    pos = np.concatenate([pos, np.repeat(pos[:1], degenerate, axis=0)])
    uvs = np.concatenate([uvs, np.full((degenerate, 3, 2), 0.25)])
    return TriangleSoup(pos, np.broadcast_to([0.0, 0.0, 1.0], pos.shape), uvs)


def flat_bake(degenerate):
    settings = BakeSettings(width=16, height=16, space="OBJECT", margin=0)
    return bake(flat_soup(degenerate), PointFunction(lambda P, N, u, v: 0.01 * np.sin(6 * u)), settings)


def test_the_result_counts_triangles_without_uv_area():
    assert flat_bake(0).warnings == []
    assert flat_bake(1).warnings == ["1 triangle with no UV area (zero or broken UVs) was not baked"]
    three = flat_bake(3)
    assert three.warnings == ["3 triangles with no UV area (zero or broken UVs) were not baked"]
    assert three.skipped == 3
    # and the map is the one of the good triangles alone
    np.testing.assert_array_equal(three.maps["displaced_normal"], flat_bake(0).maps["displaced_normal"])


def collapse_uvs_of_first_face(bpy, obj):
    """Every corner of the object's first face at one UV point: its triangles have no UV area."""
    mesh = obj.data
    uv = np.empty(len(mesh.loops) * 2, dtype=np.float32)
    layer = mesh.uv_layers.active.uv
    layer.foreach_get("vector", uv)
    uv = uv.reshape(-1, 2)
    face = mesh.polygons[0]
    uv[face.loop_start:face.loop_start + face.loop_total] = (0.3, 0.3)
    layer.foreach_set("vector", uv.ravel())
    return face.loop_total - 2


def add_grid(bpy):
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=8, y_subdivisions=8, size=2.0, calc_uvs=True)
    obj = bpy.context.active_object
    obj.name = "Floor"
    return obj


def panel_lines(bpy):
    from displaced_normals.ui import status_lines
    context = types.SimpleNamespace(active_object=bpy.context.active_object, scene=bpy.context.scene)
    return status_lines(context)


def test_operator_reports_warnings_and_the_panel_keeps_them_until_the_next_bake(bpy, capfd):
    obj = add_grid(bpy)
    props = bpy.context.scene.displaced_normals
    props.width = props.height = 32
    assert panel_lines(bpy) == [("Bakes 'Floor' into 'Floor_displaced_normal'", 'IMAGE_DATA')]
    skipped = collapse_uvs_of_first_face(bpy, obj)
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    message = f"{skipped} triangles with no UV area (zero or broken UVs) were not baked"
    # in background, Blender prints an operator's reports
    printed = capfd.readouterr()
    assert f"Warning: {message[:1].upper()}{message[1:]}" in printed.out + printed.err
    lines = panel_lines(bpy)
    assert lines[1:] == [(message[:1].upper() + message[1:], 'ERROR')]
    # a new bake of a mesh without the flaw clears them
    bpy.ops.object.select_all(action='DESELECT')
    other = add_grid(bpy)
    bpy.context.view_layer.objects.active = other
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    assert len(panel_lines(bpy)) == 1


def test_panel_names_the_image_the_bake_makes_for_long_object_names(bpy):
    """The label under the button names the image the bake will make, also where Blender cuts
    long names (63 bytes before 5.0)."""
    bpy.ops.mesh.primitive_uv_sphere_add(segments=16, ring_count=8)
    obj = bpy.context.active_object
    obj.name = "R" * 60
    props = bpy.context.scene.displaced_normals
    props.width = props.height = 16
    (text, icon), = panel_lines(bpy)
    assert icon == 'IMAGE_DATA'
    named = text.split(" into ")[1].strip("'")
    before = set(bpy.data.images.keys())
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    made = set(bpy.data.images.keys()) - before
    assert made == {named}


def test_bake_script_prints_warnings_also_when_quiet(bpy, tmp_path):
    obj = add_grid(bpy)
    skipped = collapse_uvs_of_first_face(bpy, obj)
    blend = tmp_path / "flawed.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    for quiet in ([], ["--quiet"]):
        run = subprocess.run([sys.executable, str(ROOT / "bake.py"), "--", "--blend", str(blend), "--object", "Floor",
                              "--size", "32", "--output", str(tmp_path / "floor.png"), *quiet],
                             capture_output=True, text=True, timeout=300, env=dict(os.environ))
        assert run.returncode == 0, run.stderr
        warnings = [line for line in run.stderr.splitlines() if line.startswith("warning:")]
        assert warnings == [f"warning: {skipped} triangles with no UV area (zero or broken UVs) were not baked"]
        assert ("baked 'Floor'" in run.stdout) != bool(quiet)
