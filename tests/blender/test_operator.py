"""The operator end to end in the bpy module."""

import functools

import numpy as np
import pytest

from helpers import add_grid, add_sphere, colour_angle_deg, decode_colours, image_rgb

# an 8-bit-free float image holds the colours exactly; tolerances cover float32 maths only
FLOAT_TOL = 1e-4
# With no displacement the smooth method bakes its base's normal in the frame of the
# interpolated normal: on Blender's 32 x 16 UV sphere (angle-weighted vertex normals, a little
# off radial) the two differ by 0.22 degree on average and 0.85 at most (measured); a frame
# or encoding error would cost tens of degrees
SMOOTH_ZERO_DEG = 1.0
# ... and its base lies on the sphere to 1.7e-4 (measured): the vertex normals' deviation
SMOOTH_RADIUS_TOL = 5e-4


def settings(bpy, **values):
    props = bpy.context.scene.displaced_normals
    for k, v in values.items():
        setattr(props, k, v)
    return props


def test_operator_makes_float_non_color_image(bpy):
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


@pytest.mark.parametrize("method", ['SMOOTH', 'PAPER'])
def test_zero_displacement_is_the_flat_tangent_normal(bpy, method):
    """Exactly neutral with the paper's method (its step 4 cancels); within SMOOTH_ZERO_DEG of
    it with the smooth method."""
    obj = add_sphere(bpy)
    settings(bpy, expression="0", width=64, height=64, margin=0, method=method)
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    rgb = image_rgb(bpy.data.images[f"{obj.name}_displaced_normal"])
    # margin 0: texels off the islands hold the neutral colour too
    if method == 'PAPER':
        assert np.abs(rgb - np.array([0.5, 0.5, 1.0])).max() < FLOAT_TOL
    else:
        assert colour_angle_deg(rgb, np.broadcast_to([0.5, 0.5, 1.0], rgb.shape)).max() < SMOOTH_ZERO_DEG


def test_height_on_a_grid_matches_the_analytic_normal(bpy):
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
    err = colour_angle_deg(rgb, exact * 0.5 + 0.5)
    assert err[1:-1, 1:-1].max() < 0.05
    # the tangent-space bake of a flat grid (T = +x, B = +y) is the same vector
    settings(bpy, space='TANGENT')
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    ts = image_rgb(bpy.data.images["Grid_displaced_normal"])
    assert colour_angle_deg(ts, rgb)[1:-1, 1:-1].max() < 0.05
    settings(bpy, green='DIRECTX')
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    dx = image_rgb(bpy.data.images["Grid_displaced_normal"])
    assert np.allclose(dx[..., 1], 1.0 - ts[..., 1], atol=FLOAT_TOL)


def test_rebake_reuses_and_resizes_the_same_image(bpy):
    obj = add_sphere(bpy)
    settings(bpy, width=32, height=32)
    bpy.ops.object.bake_displaced_normals()
    first = bpy.data.images[f"{obj.name}_displaced_normal"]
    settings(bpy, width=48, height=24)
    bpy.ops.object.bake_displaced_normals()
    again = bpy.data.images[f"{obj.name}_displaced_normal"]
    assert again == first and tuple(again.size) == (48, 24)
    assert len([i for i in bpy.data.images if i.name.startswith(obj.name)]) == 1


@pytest.mark.parametrize("method", ['SMOOTH', 'PAPER'])
def test_all_maps_and_exr_file(bpy, tmp_path, method):
    from displaced_normals.core.io.files import read_exr
    obj = add_sphere(bpy)
    path = tmp_path / "maps.exr"
    settings(bpy, width=64, height=64, maps='ALL', filepath=str(path), method=method)
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    for name in ("displaced_normal", "normal", "geometric_normal", "geometric_displaced_normal", "height",
                 "displacement", "curvature"):
        assert f"{obj.name}_{name}" in bpy.data.images
    assert f"{obj.name}_position" not in bpy.data.images  # the positions are in files only
    layers = read_exr(str(path))
    assert set(layers) == {"displaced_normal", "normal", "geometric_normal", "geometric_displaced_normal",
                           "height", "displacement", "curvature", "position", "displaced_position", "coverage"}
    for name in ("height", "displacement", "curvature"):
        image = image_rgb(bpy.data.images[f"{obj.name}_{name}"])
        assert np.array_equal(np.broadcast_to(layers[name], image.shape), image), name
    image = image_rgb(bpy.data.images[f"{obj.name}_displaced_normal"])
    assert np.abs(layers["displaced_normal"] - image).max() < FLOAT_TOL
    # undisplaced positions of a unit sphere: the paper's on its facets, within the sphere;
    # the smooth method's on the smooth base, the sphere itself
    cov = layers["coverage"][..., 0] > 0.5
    r = np.linalg.norm(layers["position"][cov], axis=-1)
    if method == 'PAPER':
        assert 0.98 < r.min() and r.max() < 1.0 + 1e-5 and r.min() < 0.995
    else:
        assert np.abs(r - 1).max() < SMOOTH_RADIUS_TOL


def tree(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def test_file_output_makes_its_missing_folders(bpy, tmp_path):
    """The panel's File makes its folders as Blender's render output does, {object} and
    <UDIM> in a folder's name included (a folder per object, per tile)."""
    from displaced_normals.core.io.files import read_png
    obj = add_sphere(bpy, name="Rock")
    settings(bpy, width=16, height=16, filepath=str(tmp_path / "new" / "deeper" / "{object}" / "n.png"))
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    assert tree(tmp_path) == ["new", "new/deeper", "new/deeper/Rock", "new/deeper/Rock/n.png"]
    image = image_rgb(bpy.data.images[f"{obj.name}_displaced_normal"])
    assert np.abs(read_png(str(tmp_path / "new/deeper/Rock/n.png")) - image).max() < 1 / 65535 + 1e-6
    # Bake Selected: a folder per object and per tile
    grids = [add_grid(bpy, cuts=2, name=name) for name in ("A", "B")]
    obj.select_set(False)
    for grid in grids:
        grid.select_set(True)
    settings(bpy, filepath=str(tmp_path / "sel" / "{object}" / "<UDIM>" / "n.png"))
    assert bpy.ops.object.bake_displaced_normals_selected() == {'FINISHED'}
    assert [p for p in tree(tmp_path) if p.startswith("sel")] == [
        "sel", "sel/A", "sel/A/1001", "sel/A/1001/n.png", "sel/B", "sel/B/1001", "sel/B/1001/n.png"]


def test_file_output_under_a_plain_file_is_refused_and_makes_nothing(bpy, tmp_path):
    add_sphere(bpy, name="Rock")
    (tmp_path / "plain").write_bytes(b"a file")
    for path in ("plain/new/n.exr", "plain/{object}/n.png", "plain/<UDIM>/n.png"):
        settings(bpy, width=16, height=16, filepath=str(tmp_path / path))
        with pytest.raises(RuntimeError) as info:
            bpy.ops.object.bake_displaced_normals()
        report = str(info.value).strip()
        assert len(report.splitlines()) == 1 and "Cannot make the output folder " in report, report
        assert report.endswith(f"{tmp_path / 'plain'} is a file"), report
        assert "Rock_displaced_normal" not in bpy.data.images
        assert tree(tmp_path) == ["plain"]
    # Bake Selected checks every object's folder before it bakes any
    grids = [add_grid(bpy, cuts=2, name=name) for name in ("A", "plain")]
    for grid in grids:
        grid.select_set(True)
    settings(bpy, filepath=str(tmp_path / "{object}" / "n.png"))
    with pytest.raises(RuntimeError, match=r"Cannot make the output folder .*plain: .*plain is a file"):
        bpy.ops.object.bake_displaced_normals_selected()
    assert "A_displaced_normal" not in bpy.data.images
    assert tree(tmp_path) == ["plain"]


def test_flat_shading_gives_face_normals(bpy):
    bpy.ops.mesh.primitive_cube_add()
    obj = bpy.context.active_object
    obj.data.shade_flat()
    settings(bpy, expression="0", width=64, height=64, space='OBJECT', margin=0)
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    v = decode_colours(image_rgb(bpy.data.images[f"{obj.name}_displaced_normal"]))
    # every covered texel is an axis direction (a cube face normal)
    covered = np.abs(v).max(-1) > 0.999
    assert covered.sum() > 0.3 * 64 * 64
    assert np.allclose(np.sort(np.abs(v[covered]), axis=-1)[:, :2], 0.0, atol=1e-4)


def test_ngons_are_baked(bpy):
    bpy.ops.mesh.primitive_circle_add(vertices=12, fill_type='NGON')
    obj = bpy.context.active_object
    settings(bpy, expression="0", width=32, height=32, margin=0)
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    rgb = image_rgb(bpy.data.images[f"{obj.name}_displaced_normal"])
    assert np.abs(rgb - np.array([0.5, 0.5, 1.0])).max() < FLOAT_TOL


def test_the_soup_names_each_corners_vertex(bpy):
    """The evaluated mesh's soup carries each corner's vertex (its position that vertex's, so
    that the seams' set-up hashes vertices, not corners), modifiers applied."""
    from displaced_normals.operators.bridge.mesh_data import extract_soup
    obj = add_sphere(bpy, 24, 12)
    obj.modifiers.new("Subdivision", 'SUBSURF').levels = 1
    depsgraph = bpy.context.evaluated_depsgraph_get()
    soup, _ = extract_soup(obj, depsgraph)
    mesh = obj.evaluated_get(depsgraph).data
    verts = np.array([v.co[:] for v in mesh.vertices])
    assert soup.vertex_index.shape == (len(soup), 3) and soup.vertex_index.max() == len(verts) - 1
    assert np.array_equal(soup.positions, verts[soup.vertex_index])


def test_modifiers_count(bpy):
    obj = add_grid(bpy, size=2.0, cuts=2)
    mod = obj.modifiers.new("Subdivision", 'SUBSURF')
    mod.levels = 2
    settings(bpy, expression="0", width=32, height=32, space='OBJECT', maps='ALL', margin=0)
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}


@pytest.mark.parametrize("make, message", [
    ("camera", "not a mesh"),
    ("nouv", "no UV map"),
])
def test_operator_refuses_objects(bpy, make, message):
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


def test_bad_expression_is_refused_and_changes_nothing(bpy):
    obj = add_sphere(bpy)
    settings(bpy, expression="0", width=16, height=16)
    bpy.ops.object.bake_displaced_normals()
    image = bpy.data.images[f"{obj.name}_displaced_normal"]
    before = image_rgb(image).copy()
    settings(bpy, expression="sin(Px) + foo")
    with pytest.raises(RuntimeError, match="Unknown name 'foo' at column 11"):
        bpy.ops.object.bake_displaced_normals()
    assert np.array_equal(image_rgb(image), before)


def test_apply_to_material_wires_the_map(bpy):
    from displaced_normals.operators.bridge.material import NORMAL_MAP_NODE, TEXTURE_NODE
    obj = add_sphere(bpy)
    # a user's material with a tree of its own: an emission mixed in, a value feeding roughness
    from displaced_normals.operators.bridge.compat import material_node_tree
    mat = bpy.data.materials.new("Stone")
    tree = material_node_tree(mat)
    bsdf = tree.nodes["Principled BSDF"]
    value = tree.nodes.new('ShaderNodeValue')
    tree.links.new(value.outputs[0], bsdf.inputs["Roughness"])
    obj.data.materials.append(mat)
    links_before = {(link.from_node.name, link.to_node.name, link.to_socket.name) for link in tree.links}
    settings(bpy, width=32, height=32, apply_material=True, space='TANGENT')
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    tex, nmap = tree.nodes[TEXTURE_NODE], tree.nodes[NORMAL_MAP_NODE]
    assert tex.image == bpy.data.images[f"{obj.name}_displaced_normal"]
    assert tex.image.colorspace_settings.name == 'Non-Color'
    assert nmap.space == 'TANGENT' and nmap.uv_map == "UVMap"
    assert bsdf.inputs["Normal"].links[0].from_node == nmap
    assert nmap.inputs["Color"].links[0].from_node == tex
    links_after = {(link.from_node.name, link.to_node.name, link.to_socket.name) for link in tree.links}
    assert links_before <= links_after  # nothing of the user's was unlinked
    # baking again (object space now) reuses the same nodes
    settings(bpy, space='OBJECT')
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    assert len([n for n in tree.nodes if n.bl_idname == 'ShaderNodeNormalMap']) == 1
    assert nmap.space == 'OBJECT'


def test_apply_to_material_makes_a_material_when_there_is_none(bpy):
    obj = add_sphere(bpy)
    settings(bpy, width=16, height=16, apply_material=True)
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    assert len(obj.material_slots) == 1
    tree = obj.material_slots[0].material.node_tree
    out = next(n for n in tree.nodes if n.bl_idname == 'ShaderNodeOutputMaterial')
    shader = out.inputs["Surface"].links[0].from_node
    assert shader.inputs["Normal"].links[0].from_node.bl_idname == 'ShaderNodeNormalMap'


def _user_material(bpy, obj):
    """A user's material with a tree of its own: a value feeding the roughness."""
    from displaced_normals.operators.bridge.compat import material_node_tree
    mat = bpy.data.materials.new("Stone")
    tree = material_node_tree(mat)
    value = tree.nodes.new('ShaderNodeValue')
    tree.links.new(value.outputs[0], tree.nodes["Principled BSDF"].inputs["Roughness"])
    obj.data.materials.append(mat)
    return mat, tree


def _links(tree):
    return {(link.from_node.name, link.from_socket.name, link.to_node.name, link.to_socket.name)
            for link in tree.links}


def _apply(bpy, maps, **values):
    from displaced_normals.operators.bridge import status
    settings(bpy, width=32, height=16, apply_material=True, maps='CHOSEN', chosen_maps=set(maps), **values)
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    return status.warnings(bpy.context.scene)


@pytest.mark.parametrize("space", ['TANGENT', 'OBJECT'])
def test_apply_to_material_wires_the_displacement_map_not_the_normal_map(bpy, space):
    """With the displacement map among the maps, Apply to Material wires it as true displacement:
    Image Texture (of the baked image, on the baked UV map) -> Vector Displacement (the bake's
    space, Midlevel 0, Scale 1) -> the output's Displacement; the normal map is not wired."""
    from displaced_normals.operators.bridge import material as M
    obj = add_sphere(bpy)
    mat, tree = _user_material(bpy, obj)
    before = _links(tree)
    assert mat.displacement_method == 'BUMP'
    warnings = _apply(bpy, {"displaced_normal", "displacement", "height"}, space=space,
                      expression="0.02 * sin(6 * u), 0.01 * Nz, 0")
    assert warnings == [M.SUBDIVISION_WARNING]  # once, and nothing else
    output = tree.nodes["Material Output"]
    vector = output.inputs["Displacement"].links[0].from_node
    assert vector.name == M.DISPLACEMENT_NODE and vector.bl_idname == 'ShaderNodeVectorDisplacement'
    assert vector.space == space
    assert vector.inputs["Midlevel"].default_value == 0.0 and vector.inputs["Scale"].default_value == 1.0
    tex = vector.inputs["Vector"].links[0].from_node
    assert tex.bl_idname == 'ShaderNodeTexImage' and vector.inputs["Vector"].links[0].from_socket.name == "Color"
    image = bpy.data.images[f"{obj.name}_displacement"]
    assert tex.image == image and image.colorspace_settings.name == 'Non-Color' and image.is_float
    # the image holds the baked offsets as they are: what the node's Midlevel 0 and Scale 1 read
    offsets = image_rgb(image)
    assert np.abs(offsets).max() > 0.005 and (offsets < 0).any()
    uv = tex.inputs["Vector"].links[0].from_node
    assert uv.bl_idname == 'ShaderNodeUVMap' and uv.uv_map == "UVMap"
    assert mat.displacement_method == 'DISPLACEMENT'
    bsdf = tree.nodes["Principled BSDF"]
    assert not bsdf.inputs["Normal"].is_linked
    assert M.TEXTURE_NODE not in tree.nodes and M.NORMAL_MAP_NODE not in tree.nodes
    assert before <= _links(tree)  # nothing of the user's was unlinked
    # baking again finds the same nodes
    count = len(tree.nodes)
    _apply(bpy, {"displacement"}, space=space)
    assert len(tree.nodes) == count and output.inputs["Displacement"].links[0].from_node == vector


def test_apply_to_material_wires_the_height_map_and_switches_between_maps(bpy):
    from displaced_normals.operators.bridge import material as M
    obj = add_sphere(bpy)
    mat, tree = _user_material(bpy, obj)
    warnings = _apply(bpy, {"displaced_normal", "height", "curvature"}, expression="0.02 * sin(6 * u)")
    assert warnings == [M.SUBDIVISION_WARNING]
    output = tree.nodes["Material Output"]
    node = output.inputs["Displacement"].links[0].from_node
    assert node.name == M.DISPLACEMENT_NODE and node.bl_idname == 'ShaderNodeDisplacement'
    assert node.space == 'OBJECT'
    assert node.inputs["Midlevel"].default_value == 0.0 and node.inputs["Scale"].default_value == 1.0
    tex = node.inputs["Height"].links[0].from_node
    assert tex.image == bpy.data.images[f"{obj.name}_height"]
    assert mat.displacement_method == 'DISPLACEMENT'
    assert not tree.nodes["Principled BSDF"].inputs["Normal"].is_linked
    kinds = sorted(n.bl_idname for n in tree.nodes)
    # the displacement map after the height: the node becomes a Vector Displacement, none added
    _apply(bpy, {"displacement"})
    node = output.inputs["Displacement"].links[0].from_node
    assert node.bl_idname == 'ShaderNodeVectorDisplacement' and node.name == M.DISPLACEMENT_NODE
    assert tree.nodes[M.DISPLACEMENT_TEXTURE_NODE].image == bpy.data.images[f"{obj.name}_displacement"]
    assert len(tree.nodes) == len(kinds)
    # the normal map alone: this feature's displacement goes, the normal map is wired
    assert _apply(bpy, {"displaced_normal"}) == []
    assert not output.inputs["Displacement"].is_linked
    assert all(name not in tree.nodes for name in (M.DISPLACEMENT_NODE, M.DISPLACEMENT_TEXTURE_NODE))
    nmap = tree.nodes["Principled BSDF"].inputs["Normal"].links[0].from_node
    assert nmap.name == M.NORMAL_MAP_NODE
    assert [n.bl_idname for n in tree.nodes].count('ShaderNodeUVMap') == 1
    # the user's choice Both (true displacement and bump) stays Both
    mat.displacement_method = 'BOTH'
    _apply(bpy, {"height"})
    assert mat.displacement_method == 'BOTH'
    assert M.NORMAL_MAP_NODE not in tree.nodes and not tree.nodes["Principled BSDF"].inputs["Normal"].is_linked


@pytest.mark.parametrize("maps", [{"height"}, {"displaced_normal"}])
def test_apply_to_material_reads_the_baked_uv_map(bpy, maps):
    """Baked into a UV map that is not the render one, the wired Image Texture reads that UV map
    (an unlinked Vector would read the render UV map)."""
    from displaced_normals.operators.bridge import material as M
    obj = add_sphere(bpy)
    obj.data.uv_layers.new(name="Second")
    assert obj.data.uv_layers["UVMap"].active_render
    _apply(bpy, maps, uv_map="Second")
    tree = obj.material_slots[0].material.node_tree
    name = M.DISPLACEMENT_TEXTURE_NODE if "height" in maps else M.TEXTURE_NODE
    uv = tree.nodes[name].inputs["Vector"].links[0].from_node
    assert uv.name == M.UV_NODE and uv.uv_map == "Second"


def test_a_subdivision_surface_modifier_needs_no_warning(bpy):
    obj = add_sphere(bpy, segments=16, rings=8)
    modifier = obj.modifiers.new("Subdivision", 'SUBSURF')
    modifier.levels = 0
    assert _apply(bpy, {"height"}) == []


def test_directx_green_is_no_matter_for_the_displacement_map(bpy):
    """The displacement map does not depend on the green channel's convention: DirectX is
    refused only when the normal map is the one wired."""
    obj = add_sphere(bpy)
    _apply(bpy, {"displaced_normal", "displacement"}, green='DIRECTX')
    assert obj.material_slots[0].material.node_tree.nodes["Material Output"].inputs["Displacement"].is_linked


def test_apply_to_material_with_no_map_it_can_wire_is_refused(bpy):
    obj = add_sphere(bpy)
    materials = len(bpy.data.materials)
    settings(bpy, width=16, height=16, apply_material=True, maps='CHOSEN', chosen_maps={"curvature", "normal"})
    with pytest.raises(RuntimeError, match=r"^Error: Apply to Material needs the displaced normal map, the "
                                           r"displacement map or the height map: add displaced_normal, "
                                           r"displacement or height to the maps\n$"):
        bpy.ops.object.bake_displaced_normals()
    assert len(bpy.data.materials) == materials and len(obj.material_slots) == 0
    assert not [i for i in bpy.data.images if i.name.startswith(obj.name)]


def test_user_images_are_never_touched(bpy):
    obj = add_sphere(bpy)
    mine = bpy.data.images.new("Mine", 8, 8)
    before = image_rgb(mine).copy()
    settings(bpy, width=16, height=16, image_name="Baked")
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    assert "Baked" in bpy.data.images and f"{obj.name}_displaced_normal" not in bpy.data.images
    assert np.array_equal(image_rgb(mine), before) and tuple(mine.size) == (8, 8)


def test_panels_are_registered_and_poll_explains(bpy):
    for name in ("VIEW3D_PT_displaced_normals", "VIEW3D_PT_displaced_normals_output",
                 "VIEW3D_PT_displaced_normals_quality"):
        assert hasattr(bpy.types, name)
    from displaced_normals.operators.bridge.mesh_data import cannot_bake
    bpy.ops.object.empty_add()
    assert cannot_bake(bpy.context.active_object) == "'Empty' is an empty, not a mesh"


def test_background_bake_is_synchronous_and_prints_progress(bpy, monkeypatch, capfd):
    from displaced_normals.operators import bake_displaced_normals as op
    monkeypatch.setattr(op, "_PRINT_AFTER", 0.0)  # every bake counts as long
    obj = add_sphere(bpy)
    settings(bpy, width=64, height=64)
    # 'INVOKE_DEFAULT' would start the modal bake in the interface; without one it runs at once
    assert bpy.ops.object.bake_displaced_normals('INVOKE_DEFAULT') == {'FINISHED'}
    assert f"{obj.name}_displaced_normal" in bpy.data.images
    out = capfd.readouterr().out
    assert "Bake Displaced Normals: 100%" in out


def test_images_that_cannot_take_the_map_are_refused_before_baking(bpy, tmp_path):
    obj = add_sphere(bpy)
    # an 8-bit image saved to a file and loaded back under the target's name
    png = tmp_path / "old.png"
    old = bpy.data.images.new("Old", 16, 16)
    old.filepath_raw = str(png)
    old.file_format = 'PNG'
    old.save()
    bpy.data.images.remove(old)
    loaded = bpy.data.images.load(str(png))
    loaded.name = f"{obj.name}_displaced_normal"
    out = tmp_path / "maps.exr"
    settings(bpy, width=32, height=32, filepath=str(out))
    with pytest.raises(RuntimeError, match="holds 8-bit pixels"):
        bpy.ops.object.bake_displaced_normals()
    assert not out.exists() and tuple(loaded.size) == (16, 16)
    # a float EXR image from a file, of another size, is baked into and resized
    exr = tmp_path / "float.exr"
    f = bpy.data.images.new("Float", 8, 8, float_buffer=True)
    f.filepath_raw = str(exr)
    f.file_format = 'OPEN_EXR'
    f.save()
    bpy.data.images.remove(f)
    bpy.data.images.remove(loaded)
    target = bpy.data.images.load(str(exr))
    target.name = f"{obj.name}_displaced_normal"
    settings(bpy, filepath="")
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    assert bpy.data.images[f"{obj.name}_displaced_normal"] == target
    assert tuple(target.size) == (32, 32) and target.colorspace_settings.name == 'Non-Color'
    v = image_rgb(target) * 2 - 1
    assert np.allclose(np.linalg.norm(v, axis=-1), 1.0, atol=1e-3)


def test_long_object_names_find_their_image_again(bpy):
    add_sphere(bpy, name="R" * 60)
    settings(bpy, width=16, height=16)
    for _ in range(3):
        assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    assert len([i for i in bpy.data.images if i.name.startswith("R" * 20)]) == 1


def test_directx_green_is_not_wired_into_materials(bpy):
    obj = add_sphere(bpy)
    materials = len(bpy.data.materials)
    settings(bpy, width=16, height=16, green='DIRECTX', apply_material=True)
    with pytest.raises(RuntimeError, match="Apply to Material needs OpenGL green"):
        bpy.ops.object.bake_displaced_normals()
    assert len(bpy.data.materials) == materials and len(obj.material_slots) == 0
    assert f"{obj.name}_displaced_normal" not in bpy.data.images


def test_method_setting_reaches_the_bake(bpy):
    """The Scene setting takes its default from the core's and is the method the operator bakes
    with: each method's map equals the bake of a Job with that method, and the two differ."""
    from displaced_normals.core.settings import BakeSettings
    from displaced_normals.operators.bridge import job as J
    assert bpy.context.scene.displaced_normals.method == BakeSettings().method == J.Job().method == 'SMOOTH'
    obj = add_sphere(bpy)
    expr = "0.02 * sin(9 * Px) * sin(7 * Pz)"
    baked = {}
    for method in ('SMOOTH', 'PAPER'):
        settings(bpy, expression=expr, width=64, height=32, margin=0, method=method)
        assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
        baked[method] = image_rgb(bpy.data.images[f"{obj.name}_displaced_normal"]).copy()
        job = J.Job(expression=expr, width=64, height=32, margin=0, method=method)
        direct = J.bake_object(obj, bpy.context.evaluated_depsgraph_get(), job).result.maps["displaced_normal"]
        assert np.abs(direct - baked[method]).max() < FLOAT_TOL
    assert np.abs(baked['SMOOTH'] - baked['PAPER']).max() > 1e-3


class _Layout:
    """Records what a panel draws."""

    def __init__(self, log):
        self.log, self.active = log, True
        self.use_property_split = self.use_property_decorate = False

    def row(self, **kw):
        return _Layout(self.log)

    column = row

    def prop(self, data, name, **kw):
        self.log.append((name, self.active))

    def prop_search(self, data, name, *args, **kw):
        self.log.append((name, self.active))


def test_quality_panel_offers_the_method_and_greys_out_the_blur_for_the_smooth_one(bpy):
    from types import SimpleNamespace

    from displaced_normals.ui import VIEW3D_PT_displaced_normals_quality as Panel
    add_sphere(bpy)
    for method, blur_active in (('SMOOTH', False), ('PAPER', True)):
        settings(bpy, method=method)
        log = []
        panel = SimpleNamespace(layout=_Layout(log))
        panel._layout = functools.partial(Panel._layout, panel)
        Panel.draw(panel, bpy.context)
        names = [name for name, _ in log]
        assert names.index("method") < names.index("blur")
        assert dict(log)["blur"] == blur_active
