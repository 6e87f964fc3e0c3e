"""UDIM bakes and Bake Selected in Blender: the tiled image against the files, an object over
three tiles against each of its parts baked alone, and the refusals."""

import os

import numpy as np
import pytest

from helpers import add_grid, move_uvs_raw


def move_uvs(obj, du, dv=0.0):
    layer = obj.data.uv_layers[0].uv
    uv = np.empty(len(layer) * 2, dtype=np.float32)
    layer.foreach_get("vector", uv)
    uv = uv.reshape(-1, 2) * 0.8 + 0.1 + np.array([du, dv], dtype=np.float32)
    layer.foreach_set("vector", uv.ravel())


def tiles_of_image(image, folder):
    """Every tile of a tiled image, saved and read back: {number: (h, w, 3)}."""
    from displaced_normals.core.io.files import read_exr
    image.save(filepath=str(folder / "saved.<UDIM>.exr"))
    return {int(n.split(".")[1]): read_exr(str(folder / n))[""] for n in os.listdir(folder) if n.startswith("saved.")}


def test_object_over_three_tiles_against_each_part_alone(bpy, tmp_path):
    from mathutils import Matrix

    from displaced_normals.core.io.files import read_exr
    from displaced_normals.operators.bridge.job import Job, bake_object
    parts = []
    for i, (du, dv) in enumerate(((0, 0), (1, 0), (2, 1))):
        obj = add_grid(bpy, cuts=6, name=f"Part{i}")
        # the parts lie one above the other (apart: coincident edges would count as one
        # surface continued across a seam), their UVs in different tiles
        obj.data.transform(Matrix.Translation((0.0, 0.0, 0.5 * i)))
        move_uvs(obj, 0, 0)
        parts.append((obj, du, dv))
    job = dict(expression="0.02 * sin(9 * Px) * cos(7 * Py)", width=32, height=32, margin=4, maps='ALL')
    depsgraph = bpy.context.evaluated_depsgraph_get()
    alone = [bake_object(o, depsgraph, Job(**job, filepath=str(tmp_path / f"alone{i}.exr"))) for i, (o, _, _) in
             enumerate(parts)]
    for obj, du, dv in parts:
        move_uvs_raw(obj, du, dv)
        obj.select_set(True)
    bpy.context.view_layer.objects.active = parts[0][0]
    bpy.ops.object.join()
    whole = bpy.context.active_object
    outcome = bake_object(whole, bpy.context.evaluated_depsgraph_get(),
                          Job(**job, filepath=str(tmp_path / "set.<UDIM>.exr")))
    assert outcome.result.tiles == [1001, 1002, 1013]
    assert outcome.files == [str(tmp_path / f"set.{n}.exr") for n in (1001, 1002, 1013)]
    image = outcome.images[0]
    assert image.source == 'TILED' and sorted(t.number for t in image.tiles) == [1001, 1002, 1013]
    assert image.packed_files and image.colorspace_settings.name == 'Non-Color' and image.is_float
    saved = tmp_path / "saved"
    saved.mkdir()
    in_image = tiles_of_image(image, saved)
    for number, result in zip((1001, 1002, 1013), alone):
        tile = read_exr(str(tmp_path / f"set.{number}.exr"))
        ref = read_exr(str(tmp_path / f"alone{list((1001, 1002, 1013)).index(number)}.exr"))
        for name in ("displaced_normal", "geometric_normal", "position", "coverage"):
            assert np.abs(tile[name] - ref[name]).max() < 1e-5, (number, name)
        assert np.abs(in_image[number] - tile["displaced_normal"]).max() < 1e-6
        assert np.abs(in_image[number] - result.result.maps["displaced_normal"]).max() < 1e-5


def test_udim_refusals_and_tiled_targets(bpy, tmp_path):
    from displaced_normals.core.errors import BakeError
    from displaced_normals.operators.bridge.job import Job, bake_object
    obj = add_grid(bpy, cuts=4, name="Rock")
    move_uvs_raw(obj, 1.0, 0.0)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    with pytest.raises(BakeError, match=r"UDIM tile 1002: bake UDIM tiles"):
        bake_object(obj, depsgraph, Job(width=16, height=16))
    with pytest.raises(BakeError, match=r"put <UDIM> in the file name, as in rock\.<UDIM>\.exr"):
        bake_object(obj, depsgraph, Job(width=16, height=16, udim=True, filepath=str(tmp_path / "rock.exr")))
    assert os.listdir(tmp_path) == []
    first = bake_object(obj, depsgraph, Job(width=16, height=16, udim=True))
    assert first.images[0].source == 'TILED' and [t.number for t in first.images[0].tiles] == [1002]
    # baked again into the same tiled image; a plain bake refuses it
    again = bake_object(obj, depsgraph, Job(width=16, height=16, udim=True, expression="0.01 * u"))
    assert again.images[0] == first.images[0]
    move_uvs_raw(obj, -1.0, 0.0)
    with pytest.raises(BakeError, match=r"is a tiled \(UDIM\) image: bake UDIM tiles"):
        bake_object(obj, bpy.context.evaluated_depsgraph_get(), Job(width=16, height=16))


def test_udim_tiles_write_the_covered_fraction_of_their_samples(bpy, tmp_path):
    """With 4 samples a tile's coverage layer holds the covered fraction (0.5 along the island's
    borders, which cut its texels in half, 0.25 at its corners), as the same island's ordinary
    bake writes it."""
    from displaced_normals.core.io.files import read_exr
    from displaced_normals.operators.bridge.job import Job, bake_object
    obj = add_grid(bpy, cuts=4, name="Tile")
    move_uvs(obj, 1.0)  # u 1.1 to 1.9: at 36 texels a border lies 0.6 texel into its texel
    job = dict(expression="0.02 * sin(9 * Px) * cos(7 * Py)", width=36, height=36, margin=2, samples=4,
               images=False)
    udim = bake_object(obj, bpy.context.evaluated_depsgraph_get(), Job(**job, filepath=str(tmp_path / "t.<UDIM>.exr")))
    assert udim.result.tiles == [1002]
    move_uvs_raw(obj, -1.0, 0.0)
    alone = bake_object(obj, bpy.context.evaluated_depsgraph_get(), Job(**job, filepath=str(tmp_path / "a.exr")))
    tile, ref = read_exr(str(tmp_path / "t.1002.exr")), read_exr(str(tmp_path / "a.exr"))
    coverage = tile["coverage"][..., 0]
    assert {0.25, 0.5} <= set(np.unique(coverage).tolist()) <= {0.0, 0.25, 0.5, 1.0}
    assert np.array_equal(coverage, ref["coverage"][..., 0]) and np.array_equal(coverage, alone.result.fraction)
    assert np.abs(tile["displaced_normal"] - ref["displaced_normal"]).max() < 1e-5


def test_bake_selected_with_one_failing_object(bpy, tmp_path):
    props = bpy.context.scene.displaced_normals
    a, b = add_grid(bpy, cuts=2, name="A"), add_grid(bpy, cuts=2, name="B")
    bad = add_grid(bpy, cuts=2, name="C")
    move_uvs_raw(bad, 5.0, 0.0)  # outside the square: refused, the others baked
    for obj in (a, b, bad):
        obj.select_set(True)
    props.width = props.height = 16
    props.filepath = str(tmp_path / "one.png")
    with pytest.raises(RuntimeError, match=r"put \{object\} in the file name"):
        bpy.ops.object.bake_displaced_normals_selected()
    props.filepath = str(tmp_path / "m_{object}.png")
    assert bpy.ops.object.bake_displaced_normals_selected() == {'FINISHED'}
    assert sorted(os.listdir(tmp_path)) == ["m_A.png", "m_B.png"]
    assert "A_displaced_normal" in bpy.data.images and "C_displaced_normal" not in bpy.data.images
    from displaced_normals.operators.bridge import status
    assert any(w.startswith("C: the UV map covers no texel") for w in status.warnings(bpy.context.scene))


def test_smart_projected_suzanne_in_tile_1002_bakes_as_that_tile(bpy, tmp_path):
    """Smart UV Project leaves Suzanne's islands a rounding error outside the 0..1 square (v
    down to -1e-7); moved into tile 1002 they bake as that tile alone, as the same UVs clamped
    into the tile do: the UVs within tolerances.UV of a tile's border belong to the tile."""
    from displaced_normals.core.io.files import read_exr
    from displaced_normals.operators.bridge.job import Job, bake_object
    bpy.ops.mesh.primitive_monkey_add()
    obj = bpy.context.active_object
    obj.name = "Suzanne"
    bpy.ops.object.mode_set(mode='EDIT')
    bpy.ops.mesh.select_all(action='SELECT')
    bpy.ops.uv.smart_project()
    bpy.ops.object.mode_set(mode='OBJECT')
    move_uvs_raw(obj, 1.0, 0.0)
    layer = obj.data.uv_layers[0].uv
    uv = np.empty(len(layer) * 2, dtype=np.float32)
    layer.foreach_get("vector", uv)
    uv = uv.reshape(-1, 2)
    outside = max(1.0 - uv[:, 0].min(), uv[:, 0].max() - 2.0, -uv[:, 1].min(), uv[:, 1].max() - 1.0)
    assert 0 < outside < 1e-5  # Smart UV Project's rounding (1e-7 below v = 0 on Blender 4.2 to 5.3)
    job = dict(expression="0.03 * sin(9 * Px) * cos(7 * Pz)", width=64, height=64, margin=4, images=False)
    outcome = bake_object(obj, bpy.context.evaluated_depsgraph_get(),
                          Job(**job, filepath=str(tmp_path / "suzanne.<UDIM>.exr")))
    assert outcome.result.tiles == [1002]
    assert outcome.files == [str(tmp_path / "suzanne.1002.exr")]
    got = read_exr(outcome.files[0])
    layer.foreach_set("vector", np.clip(uv, [1.0, 0.0], [2.0, 1.0]).astype(np.float32).ravel())
    clamped = bake_object(obj, bpy.context.evaluated_depsgraph_get(),
                          Job(**job, filepath=str(tmp_path / "clamped.<UDIM>.exr")))
    assert clamped.result.tiles == [1002]
    ref = read_exr(clamped.files[0])
    assert (ref["coverage"][..., 0] > 0).sum() > 1000
    for name in ("displaced_normal", "coverage"):
        assert np.abs(got[name] - ref[name]).max() < 1e-6, name
