"""The maps by name in Blender: the images of the height and displacement maps, the panel's
multi-select, and the displacement map read back by Blender itself.

The reference of the tangent-space displacement map is Cycles: the map, as the Blender image the
bake made, drives a material through an Image Texture and the Vector Displacement node (Tangent
space, Midlevel 0, Scale 1); that material, baked with Source: Material (Cycles evaluates the
node in its own tangent frame), must give the expression's own displaced normal map. Then the
height map the same way through the Displacement node, and the PNG files of the maps through
the node's Midlevel 0.5 and Scale 2 * range.
"""

import numpy as np
import pytest

from helpers import colour_angle_deg, enable_cycles, image_rgb

# the displacement read back through Cycles against the expression's own normal map (degrees)
MEAN_DEG = 0.5
P99_DEG = 3.0
# whole periods in u and v: the displacement continues across the torus's UV seams
TAU = "6.283185307179586"
EXPRESSION = (f"0.012 * sin({TAU} * 8 * u) * cos({TAU} * 3 * v), 0.01 * cos({TAU} * 6 * v), "
              f"0.01 * sin({TAU} * (4 * v + 3 * u))")
HEIGHT_EXPRESSION = f"0.01 * sin({TAU} * 8 * u) * cos({TAU} * 5 * v)"


def add_torus(bpy, name="Torus"):
    """Blender's torus with its UVs: the map covers the unit square and continues across both of
    its borders, so an image read with Repeat has the surface's neighbourhood everywhere."""
    bpy.ops.mesh.primitive_torus_add(major_segments=96, minor_segments=48, major_radius=1.0, minor_radius=0.35,
                                     generate_uvs=True)
    obj = bpy.context.active_object
    obj.name = name
    bpy.ops.object.shade_smooth()
    return obj


def bake(bpy, obj, **job):
    from displaced_normals.operators.bridge import job as J
    j = J.Job(**{"width": 256, "height": 128, **job})
    return J.bake_object(obj, bpy.context.evaluated_depsgraph_get(), j)


def reading_material(bpy, obj, image, vector=True, midlevel=0.0, scale=1.0):
    """A material whose displacement is ``image`` read by the Vector Displacement node in tangent
    space (or, ``vector`` False, by the Displacement node along the normal)."""
    from displaced_normals.operators.bridge.compat import material_node_tree
    material = bpy.data.materials.new("Reading")
    nt = material_node_tree(material)
    output = next(n for n in nt.nodes if n.bl_idname == 'ShaderNodeOutputMaterial')
    tex = nt.nodes.new('ShaderNodeTexImage')
    tex.image, tex.interpolation, tex.extension = image, 'Linear', 'REPEAT'
    if vector:
        node = nt.nodes.new('ShaderNodeVectorDisplacement')
        node.space = 'TANGENT'
        nt.links.new(tex.outputs["Color"], node.inputs["Vector"])
    else:
        node = nt.nodes.new('ShaderNodeDisplacement')
        node.space = 'OBJECT'
        nt.links.new(tex.outputs["Color"], node.inputs["Height"])
    node.inputs["Midlevel"].default_value = midlevel
    node.inputs["Scale"].default_value = scale
    nt.links.new(node.outputs[0], output.inputs["Displacement"])
    obj.data.materials.clear()
    obj.data.materials.append(material)
    return material


def compare(ours, reference):
    err = colour_angle_deg(ours.maps["displaced_normal"], reference.maps["displaced_normal"])[reference.coverage]
    print(f"\nread back: mean {err.mean():.4f} deg, 99th pct {np.percentile(err, 99):.4f}, max {err.max():.4f}")
    neutral = np.broadcast_to(np.array([0.5, 0.5, 1.0], np.float32), reference.maps["displaced_normal"].shape)
    tilt = colour_angle_deg(reference.maps["displaced_normal"], neutral)[reference.coverage]
    assert tilt.mean() > 2.0, tilt.mean()  # the displacement is real
    assert err.mean() < MEAN_DEG and np.percentile(err, 99) < P99_DEG, (err.mean(), np.percentile(err, 99))


@pytest.mark.parametrize("method", ["SMOOTH", "PAPER"])
def test_the_displacement_map_read_by_the_vector_displacement_node_gives_the_expressions_normal_map(bpy, method):
    enable_cycles(bpy)
    obj = add_torus(bpy)
    reference = bake(bpy, obj, expression=EXPRESSION, maps=("displaced_normal", "displacement"), method=method)
    image = bpy.data.images[f"{obj.name}_displacement"]
    assert np.allclose(image_rgb(image), reference.result.maps["displacement"], atol=0)
    reading_material(bpy, obj, image)
    ours = bake(bpy, obj, source='MATERIAL', method=method)
    compare(ours.result, reference.result)


def test_the_height_map_read_by_the_displacement_node_gives_the_expressions_normal_map(bpy):
    enable_cycles(bpy)
    obj = add_torus(bpy)
    reference = bake(bpy, obj, expression=HEIGHT_EXPRESSION, maps=("displaced_normal", "height"))
    image = bpy.data.images[f"{obj.name}_height"]
    grey = image_rgb(image)
    assert np.array_equal(grey[..., 0], reference.result.maps["height"][..., 0])
    assert np.array_equal(grey[..., 0], grey[..., 2])
    reading_material(bpy, obj, image, vector=False)
    ours = bake(bpy, obj, source='MATERIAL')
    compare(ours.result, reference.result)


def test_png_maps_read_with_midlevel_half_and_twice_the_range(bpy, tmp_path):
    """The PNG files of the maps, loaded by Blender and read by the nodes with Midlevel 0.5 and
    Scale 2 * range, give the expression's normal map as the float images do."""
    enable_cycles(bpy)
    obj = add_torus(bpy)
    path = tmp_path / "torus_{map}.png"
    reference = bake(bpy, obj, expression=EXPRESSION, maps=("displaced_normal", "displacement"), filepath=str(path))
    assert reference.files == [str(tmp_path / "torus_displaced_normal.png"), str(tmp_path / "torus_displacement.png")]
    scale = reference.ranges[str(tmp_path / "torus_displacement.png")]
    assert scale == pytest.approx(float(np.abs(reference.result.maps["displacement"]).max()))
    image = bpy.data.images.load(str(tmp_path / "torus_displacement.png"))
    image.colorspace_settings.name = 'Non-Color'
    reading_material(bpy, obj, image, midlevel=0.5, scale=2 * scale)
    ours = bake(bpy, obj, source='MATERIAL')
    compare(ours.result, reference.result)


def test_the_panels_chosen_maps_make_their_images(bpy):
    from helpers import add_sphere
    obj = add_sphere(bpy)
    props = bpy.context.scene.displaced_normals
    props.width, props.height, props.margin = 32, 16, 2
    props.maps = 'CHOSEN'
    props.chosen_maps = {"height", "displacement"}
    import types

    from displaced_normals.ui import status_lines
    context = types.SimpleNamespace(active_object=obj, scene=bpy.context.scene)
    assert status_lines(context)[0] == (f"Bakes '{obj.name}' into '{obj.name}_height'", 'IMAGE_DATA')
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    assert f"{obj.name}_height" in bpy.data.images and f"{obj.name}_displacement" in bpy.data.images
    assert f"{obj.name}_displaced_normal" not in bpy.data.images
    height = image_rgb(bpy.data.images[f"{obj.name}_height"])
    assert np.abs(height).max() > 0.005
    from displaced_normals.operators.bridge.job import Job
    assert Job.from_settings(props).maps == ("height", "displacement")
    props.chosen_maps = set()
    assert Job.from_settings(props).maps == "DISPLACED"


@pytest.mark.parametrize(("name", "space"), [("displacement", 'TANGENT'), ("displacement", 'OBJECT'),
                                            ("height", 'TANGENT')])
def test_the_map_apply_to_material_wires_gives_the_expressions_normal_map(bpy, name, space):
    """Apply to Material's own wiring of the displacement map (tangent or object space) or of the height map,
    read back by Cycles (Source: Material), gives the expression's own displaced normal map: the
    nodes, their space, Midlevel and Scale, and the UV map it reads are the right ones."""
    from displaced_normals.operators.bridge import material as M
    enable_cycles(bpy)
    obj = add_torus(bpy)
    expression = EXPRESSION if name == "displacement" else HEIGHT_EXPRESSION
    reference = bake(bpy, obj, expression=expression, maps=("displaced_normal", name), space=space,
                     apply_material=True)
    assert reference.warnings == [M.SUBDIVISION_WARNING]
    tree = obj.material_slots[0].material.node_tree
    output = next(n for n in tree.nodes if n.bl_idname == 'ShaderNodeOutputMaterial')
    assert output.inputs["Displacement"].links[0].from_node == tree.nodes[M.DISPLACEMENT_NODE]
    # the Source: Material bake writes the displaced normal map only: it may read the wired image
    ours = bake(bpy, obj, source='MATERIAL', space=space)
    compare(ours.result, reference.result)
