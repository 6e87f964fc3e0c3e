"""Displacement from Geometry Nodes groups, evaluated by Blender on the texels (the groups'
compiled twins are off here: tests/blender/test_node_twin.py tests them against this path)."""

import subprocess
import sys

import numpy as np
import pytest

from helpers import ROOT, add_sphere, colour_angle_deg, math_node, xyz_node

# groups and expressions computing the same function agree to float32 evaluation noise, with
# the group differenced on the stencil (+- h; core.smooth.NEIGHBOURS = 0)...
SAME_FUNCTION_DEG = 0.01
# ... and within this between neighbouring texels (the default: its error on this 96 x 48 map,
# detail of 4 to 9 texels per wave, measured 0.13 degree at most; docs/accuracy.md)
NEIGHBOURS_DEG = 0.25


@pytest.fixture(autouse=True)
def by_blender(monkeypatch):
    """Every group evaluated by Blender, as a group without a compiled twin is."""
    from displaced_normals.operators.bridge import node_twin
    monkeypatch.setattr(node_twin, "twin_of", lambda group, output: None)


@pytest.fixture
def stencil(monkeypatch):
    """Groups differenced on the stencil, as the expressions' exact derivatives are taken: the
    tests of the group's evaluation."""
    from displaced_normals.core import smooth
    monkeypatch.setattr(smooth, "NEIGHBOURS", 0)


def bake(bpy, obj, **job):
    from displaced_normals.operators.bridge.job import Job, bake_object
    j = Job(**{"width": 96, "height": 48, "margin": 0, **job})
    return bake_object(obj, bpy.context.evaluated_depsgraph_get(), j).result


def new_group(bpy, name, inputs=("Position", "Normal", "UV"), output=("Height", 'NodeSocketFloat')):
    g = bpy.data.node_groups.new(name, 'GeometryNodeTree')
    for n in inputs:
        g.interface.new_socket(n, in_out='INPUT', socket_type='NodeSocketVector')
    g.interface.new_socket(output[0], in_out='OUTPUT', socket_type=output[1])
    return g, g.nodes.new('NodeGroupInput'), g.nodes.new('NodeGroupOutput')


math, xyz = math_node, xyz_node


def height_group(bpy, name="Wave"):
    """Height = 0.02 * sin(10 Px) * cos(7 Py) + 0.01 * sin(20 u) * Nz"""
    g, gin, gout = new_group(bpy, name)
    p = xyz(g, gin.outputs["Position"])
    uv = xyz(g, gin.outputs["UV"])
    n = xyz(g, gin.outputs["Normal"])
    a = math(g, 'MULTIPLY', math(g, 'SINE', math(g, 'MULTIPLY', p[0], 10.0)),
             math(g, 'COSINE', math(g, 'MULTIPLY', p[1], 7.0)))
    b = math(g, 'MULTIPLY', math(g, 'SINE', math(g, 'MULTIPLY', uv[0], 20.0)), n[2])
    total = math(g, 'ADD', math(g, 'MULTIPLY', a, 0.02), math(g, 'MULTIPLY', b, 0.01))
    g.links.new(total, gout.inputs["Height"])
    return g


HEIGHT_EXPR = "0.02 * sin(10 * Px) * cos(7 * Py) + 0.01 * sin(20 * u) * Nz"


def test_height_group_matches_expression(bpy, stencil):
    obj = add_sphere(bpy)
    height_group(bpy)
    for space in ('TANGENT', 'OBJECT'):
        a = bake(bpy, obj, source='NODE_GROUP', node_group="Wave", space=space, scale=2.0)
        b = bake(bpy, obj, expression=HEIGHT_EXPR, space=space, scale=2.0)
        err = colour_angle_deg(a.maps["displaced_normal"], b.maps["displaced_normal"])[b.coverage]
        assert err.max() < SAME_FUNCTION_DEG, err.max()
        # and the displacement is real: far from the undisplaced normal
        flat = bake(bpy, obj, expression="0", space=space)
        assert colour_angle_deg(a.maps["displaced_normal"], flat.maps["displaced_normal"])[b.coverage].max() > 5


# the curvature maps of a node group and of the same expression, relative to the largest curvature
CURVATURE_AGREEMENT = 1e-4
# ... and between the group's differenced curvature and the expression's exact one, on this 96 x 48
# map between 30 degrees south and north (the differences' error over a texel: measured 1.0 %
# mean, 2.6 % at the 99th percentile)
CURVATURE_DIFFERENCED = 0.02


def test_height_group_between_neighbours(bpy):
    """The default: the group evaluated once per texel and differenced between neighbouring
    texels where that holds, against the expression's exact derivatives."""
    obj = add_sphere(bpy)
    height_group(bpy)
    a = bake(bpy, obj, source='NODE_GROUP', node_group="Wave", space='OBJECT', scale=2.0)
    b = bake(bpy, obj, expression=HEIGHT_EXPR, space='OBJECT', scale=2.0)
    err = colour_angle_deg(a.maps["displaced_normal"], b.maps["displaced_normal"])[b.coverage]
    print(f"\nheight group between neighbours: mean {err.mean():.4f}, 99th pct {np.percentile(err, 99):.4f}, "
          f"max {err.max():.4f} deg")
    assert err.max() < NEIGHBOURS_DEG and err.mean() < 0.1 * NEIGHBOURS_DEG, (err.mean(), err.max())


def test_offset_group_matches_expression(bpy, stencil, monkeypatch):
    obj = add_sphere(bpy)
    g, gin, gout = new_group(bpy, "Shift", inputs=("Position",), output=("Offset", 'NodeSocketVector'))
    p = xyz(g, gin.outputs["Position"])
    comb = g.nodes.new('ShaderNodeCombineXYZ')
    g.links.new(math(g, 'MULTIPLY', math(g, 'SINE', math(g, 'MULTIPLY', p[2], 9.0)), 0.01), comb.inputs[0])
    g.links.new(math(g, 'MULTIPLY', math(g, 'COSINE', math(g, 'MULTIPLY', p[0], 5.0)), 0.02), comb.inputs[2])
    g.links.new(comb.outputs[0], gout.inputs["Offset"])
    a = bake(bpy, obj, source='NODE_GROUP', node_group="Shift", maps='ALL')
    b = bake(bpy, obj, expression="0.01 * sin(9 * Pz), 0, 0.02 * cos(5 * Px)", maps='ALL')
    err = colour_angle_deg(a.maps["displaced_normal"], b.maps["displaced_normal"])[b.coverage]
    assert err.max() < SAME_FUNCTION_DEG, err.max()
    assert np.abs(a.maps["displaced_position"] - b.maps["displaced_position"]).max() < 1e-6
    # the height and displacement maps (tangent space) from the group as from the expression
    for name in ("height", "displacement"):
        assert np.abs(b.maps[name]).max() > 0.005, name
        assert np.abs(a.maps[name] - b.maps[name]).max() < 1e-6, name
    # the curvature: the group's is differenced from the texels' displaced positions and normals,
    # the expression's comes from its second derivatives (core.smooth_curvature)...
    # the rows between 30 degrees south and north (nearer the poles the differences of this coarse
    # map err by up to half the curvature, and the pole fans' texels hold 0 where differenced)
    largest = np.abs(b.maps["curvature"]).max()
    middle = b.coverage.copy()
    middle[:8], middle[40:] = False, False
    exact = np.abs(a.maps["curvature"] - b.maps["curvature"])[..., 0][middle] / largest
    print(f"\ncurvature, group against the expression's exact: mean {exact.mean():.5f}, "
          f"99th pct {np.percentile(exact, 99):.5f}, max {exact.max():.5f}")
    assert exact.mean() < CURVATURE_DIFFERENCED and np.percentile(exact, 99) < 3 * CURVATURE_DIFFERENCED
    # ... and like with like, the expression's differenced too: float32 evaluation noise
    from displaced_normals.core import smooth_curvature
    monkeypatch.setattr(smooth_curvature, "EXACT", False)
    c = bake(bpy, obj, expression="0.01 * sin(9 * Pz), 0, 0.02 * cos(5 * Px)", maps='ALL')
    curvature = np.abs(a.maps["curvature"] - c.maps["curvature"])[b.coverage] / largest
    print(f"curvature, group against expression: mean {curvature.mean():.5f}, max {curvature.max():.5f}")
    assert curvature.mean() < CURVATURE_AGREEMENT and np.percentile(curvature, 99) < 5 * CURVATURE_AGREEMENT


def test_inputs_read_through_any_group_input_node_and_unread_ones(bpy, stencil):
    """Only the inputs the group reads are filled in (core of its speed): one read through a
    second Group Input node still is, and an input declared but unread changes nothing."""
    obj = add_sphere(bpy)
    g, gin, gout = new_group(bpy, "Two inputs")
    second = g.nodes.new('NodeGroupInput')
    p, uv = xyz(g, gin.outputs["Position"]), xyz(g, second.outputs["UV"])
    total = math(g, 'ADD', math(g, 'MULTIPLY', math(g, 'SINE', math(g, 'MULTIPLY', p[0], 10.0)), 0.02),
                 math(g, 'MULTIPLY', math(g, 'SINE', math(g, 'MULTIPLY', uv[0], 20.0)), 0.01))
    g.links.new(total, gout.inputs["Height"])
    from displaced_normals.operators.bridge.node_eval import _used_inputs
    assert _used_inputs(g) == {"Position", "UV"}
    a = bake(bpy, obj, source='NODE_GROUP', node_group="Two inputs")
    b = bake(bpy, obj, expression="0.02 * sin(10 * Px) + 0.01 * sin(20 * u)")
    err = colour_angle_deg(a.maps["displaced_normal"], b.maps["displaced_normal"])[b.coverage]
    assert err.max() < SAME_FUNCTION_DEG, err.max()


def test_nested_group(bpy, stencil):
    obj = add_sphere(bpy)
    inner = height_group(bpy, "Inner")
    g, gin, gout = new_group(bpy, "Outer")
    node = g.nodes.new('GeometryNodeGroup')
    node.node_tree = inner
    for name in ("Position", "Normal", "UV"):
        g.links.new(gin.outputs[name], node.inputs[name])
    g.links.new(node.outputs["Height"], gout.inputs["Height"])
    a = bake(bpy, obj, source='NODE_GROUP', node_group="Outer")
    b = bake(bpy, obj, expression=HEIGHT_EXPR)
    err = colour_angle_deg(a.maps["displaced_normal"], b.maps["displaced_normal"])[b.coverage]
    assert err.max() < SAME_FUNCTION_DEG, err.max()


def test_noise_group_against_blenders_own_displaced_mesh(bpy):
    """The starter group (a Noise Texture) on our texels equals Blender displacing a mesh whose
    vertices sit on the texel centres with the same group."""
    from displaced_normals.operators.bridge.node_eval import new_displacement_group
    group = new_displacement_group("Noise")
    w = h = 48
    xs = (np.arange(w) + 0.5) / w
    X, Y = np.meshgrid(xs, xs)
    verts = np.stack([X.ravel(), Y.ravel(), np.zeros(w * h)], 1).astype(np.float32)
    idx = np.arange(w * h).reshape(h, w)
    quads = np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]], -1).reshape(-1, 4)
    mesh = bpy.data.meshes.new("Sheet")
    mesh.from_pydata(verts.tolist(), [], quads.tolist())
    uv = mesh.uv_layers.new(name="UVMap")
    loop_vert = np.empty(len(mesh.loops), dtype=np.int32)
    mesh.loops.foreach_get("vertex_index", loop_vert)
    uv.uv.foreach_set("vector", verts[loop_vert, :2].ravel())
    obj = bpy.data.objects.new("Sheet", mesh)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    ours = bake(bpy, obj, source='NODE_GROUP', node_group="Noise", width=w, height=h, maps='ALL')
    # Blender's own: Set Position with offset Normal * Height, fields fed the same way
    mod_group = bpy.data.node_groups.new("Apply", 'GeometryNodeTree')
    mod_group.interface.new_socket("Geometry", in_out='INPUT', socket_type='NodeSocketGeometry')
    mod_group.interface.new_socket("Geometry", in_out='OUTPUT', socket_type='NodeSocketGeometry')
    n = mod_group.nodes
    gin, gout = n.new('NodeGroupInput'), n.new('NodeGroupOutput')
    user = n.new('GeometryNodeGroup')
    user.node_tree = group
    mod_group.links.new(n.new('GeometryNodeInputPosition').outputs[0], user.inputs["Position"])
    scale = n.new('ShaderNodeVectorMath')
    scale.operation = 'SCALE'
    scale.inputs[0].default_value = (0.0, 0.0, 1.0)
    mod_group.links.new(user.outputs["Height"], scale.inputs["Scale"])
    setpos = n.new('GeometryNodeSetPosition')
    mod_group.links.new(gin.outputs[0], setpos.inputs["Geometry"])
    mod_group.links.new(scale.outputs[0], setpos.inputs["Offset"])
    mod_group.links.new(setpos.outputs[0], gout.inputs[0])
    obj.modifiers.new("Apply", 'NODES').node_group = mod_group
    dg = bpy.context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(dg).data
    theirs = np.empty(len(ev.vertices) * 3, dtype=np.float32)
    ev.vertices.foreach_get("co", theirs)
    theirs = theirs.reshape(h, w, 3)
    # texel centres on the sheet's right and top edges belong to no triangle (top-left rule)
    cov = ours.coverage
    assert cov[:-1, :-1].all()
    assert theirs[..., 2].std() > 1e-3  # the noise displaces
    assert np.abs(ours.maps["displaced_position"][cov] - theirs[cov]).max() < 1e-5


def test_starter_group_operator(bpy):
    add_sphere(bpy)
    assert bpy.ops.node.dnb_new_displacement_group() == {'FINISHED'}
    props = bpy.context.scene.displaced_normals
    assert props.source == 'NODE_GROUP' and props.node_group.name == "Displacement"
    props.width = props.height = 32
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}


def _refusal_groups(bpy):
    bpy.data.node_groups.new("Shader", 'ShaderNodeTree')
    new_group(bpy, "NoOutput", output=("Result", 'NodeSocketFloat'))
    new_group(bpy, "HeightVector", output=("Height", 'NodeSocketVector'))
    new_group(bpy, "OffsetFloat", output=("Offset", 'NodeSocketFloat'))
    g, _, _ = new_group(bpy, "Both")
    g.interface.new_socket("Offset", in_out='OUTPUT', socket_type='NodeSocketVector')
    g = bpy.data.node_groups.new("FloatPosition", 'GeometryNodeTree')
    g.interface.new_socket("Position", in_out='INPUT', socket_type='NodeSocketFloat')
    g.interface.new_socket("Height", in_out='OUTPUT', socket_type='NodeSocketFloat')


@pytest.mark.parametrize("name, message", [
    ("Missing", "no node group named 'Missing'"),
    ("", "no node group chosen"),
    ("Shader", "'Shader' is a shader node group: displacement needs a Geometry Nodes group"),
    ("NoOutput", "'NoOutput' needs an output named 'Height' (Float) or 'Offset' (Vector)"),
    ("HeightVector", "the 'Height' output of 'HeightVector' must be a Float socket, not Vector"),
    ("OffsetFloat", "the 'Offset' output of 'OffsetFloat' must be a Vector socket, not Float"),
    ("Both", "has both a 'Height' and an 'Offset' output"),
    ("FloatPosition", "the 'Position' input of 'FloatPosition' must be a Vector socket, not Float"),
])
def test_refusals(bpy, name, message):
    from displaced_normals.core.errors import BakeError
    obj = add_sphere(bpy)
    _refusal_groups(bpy)
    before = {k: len(getattr(bpy.data, k)) for k in ("objects", "meshes", "node_groups", "images")}
    with pytest.raises(BakeError) as info:
        bake(bpy, obj, source='NODE_GROUP', node_group=name)
    assert message in str(info.value)
    assert {k: len(getattr(bpy.data, k)) for k in before} == before


def test_nothing_left_behind_after_success_and_cancel(bpy):
    from displaced_normals.core.errors import BakeCancelled
    from displaced_normals.operators.bridge.job import Job, bake_object
    obj = add_sphere(bpy)
    height_group(bpy)
    bake(bpy, obj, expression="0")  # make the target image first
    before = {k: sorted(x.name for x in getattr(bpy.data, k)) for k in ("objects", "meshes", "node_groups", "images")}
    bake(bpy, obj, source='NODE_GROUP', node_group="Wave", width=512, height=512)
    calls = []

    def cancel_after_two():
        calls.append(1)
        return len(calls) > 2

    with pytest.raises(BakeCancelled):
        bake_object(obj, bpy.context.evaluated_depsgraph_get(),
                    Job(source='NODE_GROUP', node_group="Wave", width=512, height=512), cancelled=cancel_after_two)
    after = {k: sorted(x.name for x in getattr(bpy.data, k)) for k in before}
    assert after == before


def test_bake_script_node_group(bpy, tmp_path):
    add_sphere(bpy)
    height_group(bpy).use_fake_user = True
    blend = tmp_path / "g.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=True)

    def run(*args):
        p = subprocess.run([sys.executable, str(ROOT / "bake.py"), "--", "--blend", str(blend), *args],
                           capture_output=True, text=True, timeout=300)
        return p.returncode, p.stderr
    code, err = run("--node-group", "Wave", "--size", "32", "--output", str(tmp_path / "g.exr"))
    assert code == 0, err
    code, err = run("--node-group", "Nope", "--size", "32")
    assert code == 2 and err.strip() == "error: no node group named 'Nope'"
