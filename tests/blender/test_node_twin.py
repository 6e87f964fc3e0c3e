"""The node groups' compiled twins (operators/bridge/node_twin.py) against Blender's own
evaluation of the same groups (operators/bridge/node_eval.py), node by node and operation by
operation, at the same random points; Blender's Noise Texture against core.noise over its
settings; the nodes without a twin left to Blender, with the reason; and a bake by the twin
against the bake by Blender."""

import numpy as np
import pytest

from helpers import add_sphere, colour_angle_deg, math_node, xyz_node

# Blender evaluates in 32-bit floats: its values are those of the float32 inputs to about 1e-6,
# more where the finest octave's coordinates are large (1e-5: detail 6 at lacunarity 3.1 measured
# 2.5e-6, a float32 step of its coordinates there being 1e-4)
TOLERANCE = 1e-5
# the distortion adds noises at offsets of 100 to 200, where a float32 step is 1.5e-5
DISTORTED_TOLERANCE = 1e-4
K = 3000


def points(seed=0):
    from displaced_normals.core.displacement import SurfacePoints
    rng = np.random.default_rng(seed)
    # float32 inputs, as Blender reads them
    P = rng.uniform(-2.5, 2.5, (K, 3)).astype(np.float32).astype(np.float64)
    N = rng.normal(size=(K, 3))
    N = (N / np.linalg.norm(N, axis=1, keepdims=True)).astype(np.float32).astype(np.float64)
    uv = rng.uniform(0, 1, (K, 2)).astype(np.float32).astype(np.float64)
    return SurfacePoints(np.zeros(K, np.intp), np.full((K, 3), 1 / 3), P, N, uv)


def new_group(bpy, name="Twin", inputs=("Position", "Normal", "UV"), output=("Height", 'NodeSocketFloat')):
    g = bpy.data.node_groups.new(name, 'GeometryNodeTree')
    for n in inputs:
        g.interface.new_socket(n, in_out='INPUT', socket_type='NodeSocketVector')
    g.interface.new_socket(output[0], in_out='OUTPUT', socket_type=output[1])
    return g, g.nodes.new('NodeGroupInput'), g.nodes.new('NodeGroupOutput')


def by_blender(group):
    from displaced_normals.operators.bridge.node_eval import NodeGroupDisplacement
    source = NodeGroupDisplacement(group)
    try:
        return source(points())
    finally:
        source.release()


def by_twin(group, output="Height"):
    from displaced_normals.operators.bridge import node_twin
    twin = node_twin.twin_of(group, output)
    assert twin is not None, node_twin.twin_reason(group, output)
    return twin(points())


def noise_group(bpy, settings, vector=True):
    g, gin, gout = new_group(bpy)
    noise = g.nodes.new('ShaderNodeTexNoise')
    for name, value in zip(("Scale", "Detail", "Roughness", "Lacunarity", "Distortion"), settings):
        noise.inputs[name].default_value = value
    if vector:
        g.links.new(gin.outputs["Position"], noise.inputs["Vector"])
    g.links.new(noise.outputs["Fac"], gout.inputs["Height"])
    return g


@pytest.mark.parametrize("settings", [(5.0, 2.0, 0.5, 2.0, 0.0), (8.0, 0.0, 0.5, 2.0, 0.0), (3.3, 2.5, 0.7, 2.2, 0.0),
                                      (2.0, 4.2, 0.4, 1.7, 0.0), (4.0, 1.0, 1.3, 2.0, 0.0), (4.0, 17.0, 0.5, 2.0, 0.0),
                                      (4.0, -1.0, -0.5, 2.0, 0.0), (0.7, 6.0, 0.6, 3.1, 0.0), (5.0, 2.0, 0.5, 2.0, 1.3),
                                      (2.5, 3.5, 0.55, 2.0, -0.6)])
def test_the_noise_is_blenders(bpy, settings):
    """Blender's Noise Texture (3D, fBM, normalized) against core.noise through the twin, over
    its settings: scale, fractional and clamped detail, roughness above 1 and below 0,
    lacunarity, distortion of either sign."""
    g = noise_group(bpy, settings)
    reference, ours = by_blender(g), by_twin(g)
    tolerance = DISTORTED_TOLERANCE if settings[4] else TOLERANCE
    error = np.abs(ours - reference)
    print(f"\n{settings}: max {error.max():.2e}, range {reference.min():.3f} to {reference.max():.3f}")
    assert reference.std() > 0.03  # the noise varies over the points
    assert error.max() < tolerance


def test_an_unlinked_noise_vector_is_the_position(bpy):
    g = noise_group(bpy, (3.0, 2.0, 0.5, 2.0, 0.0), vector=False)
    assert np.abs(by_twin(g) - by_blender(g)).max() < TOLERANCE


def _math_group(bpy, op, clamp=False, b=None):
    """op(f(P), g(N), h(UV)) of three varying floats (b: a number for the second operand)."""
    g, gin, gout = new_group(bpy)
    p, n, uv = xyz_node(g, gin.outputs["Position"]), xyz_node(g, gin.outputs["Normal"]), xyz_node(g, gin.outputs["UV"])
    node = g.nodes.new('ShaderNodeMath')
    node.operation = op
    node.use_clamp = clamp
    g.links.new(math_node(g, 'MULTIPLY', p[0], 0.7), node.inputs[0])
    if b is None:
        g.links.new(math_node(g, 'ADD', n[1], p[2]), node.inputs[1])
    else:
        node.inputs[1].default_value = b
    g.links.new(uv[0], node.inputs[2])
    g.links.new(node.outputs[0], gout.inputs["Height"])
    return g


MATH_CASES = [("ADD", False, None), ("SUBTRACT", False, None), ("MULTIPLY", False, None),
              ("MULTIPLY_ADD", False, None), ("ABSOLUTE", False, None), ("MINIMUM", False, None),
              ("MAXIMUM", False, None), ("SINE", False, None), ("COSINE", False, None), ("SQRT", False, None),
              ("DIVIDE", False, 1.7), ("DIVIDE", False, -0.3), ("POWER", False, 3.0), ("POWER", False, 2.0),
              ("ADD", True, None), ("MULTIPLY", True, None), ("SINE", True, None)]


@pytest.mark.parametrize("op, clamp, b", MATH_CASES)
def test_math_operations(bpy, op, clamp, b):
    g = _math_group(bpy, op, clamp, b)
    reference = by_blender(g)
    assert np.abs(by_twin(g) - reference).max() < TOLERANCE * max(1.0, np.abs(reference).max())


@pytest.mark.parametrize("op", ["ADD", "SUBTRACT", "MULTIPLY", "SCALE", "DOT_PRODUCT"])
def test_vector_math_operations(bpy, op):
    """Vector Math of the position and the normal (SCALE: by u) into an Offset (DOT_PRODUCT's
    Value into every component of it: a float into a vector socket)."""
    g, gin, gout = new_group(bpy, output=("Offset", 'NodeSocketVector'))
    node = g.nodes.new('ShaderNodeVectorMath')
    node.operation = op
    g.links.new(gin.outputs["Position"], node.inputs[0])
    g.links.new(gin.outputs["Normal"], node.inputs[1])
    if op == "SCALE":
        g.links.new(xyz_node(g, gin.outputs["UV"])[0], node.inputs["Scale"])
    g.links.new(node.outputs["Value" if op == "DOT_PRODUCT" else "Vector"], gout.inputs["Offset"])
    reference = by_blender(g)
    assert reference.shape == (K, 3)
    assert np.abs(by_twin(g, "Offset") - reference).max() < TOLERANCE * max(1.0, np.abs(reference).max())


def test_combine_value_reroute_inputs_position_and_conversions(bpy):
    """Combine XYZ of a Value node, a Reroute, the Position node and a vector read as a float
    (Blender's average of its components); a group input beyond the contract at its default."""
    g, gin, gout = new_group(bpy, inputs=("Position", "UV"), output=("Offset", 'NodeSocketVector'))
    strength = g.interface.new_socket("Strength", in_out='INPUT', socket_type='NodeSocketFloat')
    strength.default_value = 0.3
    shift = g.interface.new_socket("Shift", in_out='INPUT', socket_type='NodeSocketVector')
    shift.default_value = (0.1, -0.2, 0.4)
    value = g.nodes.new('ShaderNodeValue')
    value.outputs[0].default_value = 1.25
    reroute = g.nodes.new('NodeReroute')
    g.links.new(gin.outputs["UV"], reroute.inputs[0])
    position = g.nodes.new('GeometryNodeInputPosition')
    add = g.nodes.new('ShaderNodeVectorMath')
    add.operation = 'ADD'
    g.links.new(position.outputs[0], add.inputs[0])
    g.links.new(gin.outputs["Shift"], add.inputs[1])
    comb = g.nodes.new('ShaderNodeCombineXYZ')
    g.links.new(math_node(g, 'MULTIPLY', value.outputs[0], gin.outputs["Strength"]), comb.inputs[0])
    g.links.new(math_node(g, 'ADD', reroute.outputs[0], 0.5), comb.inputs[1])  # the UV averaged: a float
    g.links.new(xyz_node(g, add.outputs[0])[2], comb.inputs[2])
    g.links.new(comb.outputs[0], gout.inputs["Offset"])
    reference = by_blender(g)
    assert np.abs(by_twin(g, "Offset") - reference).max() < TOLERANCE * 4


def _untwinned(bpy, kind):
    g, gin, gout = new_group(bpy)
    if kind == "voronoi":
        node = g.nodes.new('ShaderNodeTexVoronoi')
        g.links.new(node.outputs["Distance"], gout.inputs["Height"])
    elif kind in ("4D", "ridged", "color", "normalize", "varying scale"):
        node = g.nodes.new('ShaderNodeTexNoise')
        if kind == "4D":
            node.noise_dimensions = '4D'
        if kind == "ridged":
            node.noise_type = 'RIDGED_MULTIFRACTAL'
        if kind == "normalize":
            node.normalize = False
        if kind == "varying scale":
            g.links.new(xyz_node(g, gin.outputs["UV"])[0], node.inputs["Scale"])
        g.links.new(node.outputs["Color" if kind == "color" else "Fac"], gout.inputs["Height"])
    elif kind == "divide by a field":
        g.links.new(math_node(g, 'DIVIDE', 1.0, xyz_node(g, gin.outputs["Position"])[0]), gout.inputs["Height"])
    elif kind == "fractional power":
        g.links.new(math_node(g, 'POWER', xyz_node(g, gin.outputs["UV"])[0], 0.5), gout.inputs["Height"])
    elif kind == "logarithm":
        g.links.new(math_node(g, 'LOGARITHM', xyz_node(g, gin.outputs["UV"])[0], 2.0), gout.inputs["Height"])
    elif kind == "muted":
        out = math_node(g, 'MULTIPLY', xyz_node(g, gin.outputs["UV"])[0], 2.0)
        out.node.mute = True
        g.links.new(out, gout.inputs["Height"])
    elif kind == "normal node":
        node = g.nodes.new('GeometryNodeInputNormal')
        g.links.new(xyz_node(g, node.outputs[0])[2], gout.inputs["Height"])
    return g


@pytest.mark.parametrize("kind, reason", [
    ("voronoi", "has no compiled twin"), ("4D", "the twin is 3D fBM"), ("ridged", "the twin is 3D fBM"),
    ("color", "the Color output"), ("normalize", "without Normalize"), ("varying scale", "the Scale of"),
    ("divide by a field", "divides by a value that varies"), ("fractional power", "a power other than"),
    ("logarithm", "(Logarithm) has no compiled twin"), ("muted", "the muted node"),
    ("normal node", "has no compiled twin")])
def test_nodes_without_a_twin_stay_with_blender(bpy, kind, reason):
    from displaced_normals.operators.bridge import node_twin
    from displaced_normals.operators.bridge.job import Job, displacement_for
    needs = {"ridged": "noise_type", "normalize": "normalize"}.get(kind)
    if needs and needs not in bpy.types.ShaderNodeTexNoise.bl_rna.properties:
        pytest.skip(f"this Blender's Noise Texture has no {needs}")
    g = _untwinned(bpy, kind)
    assert reason in node_twin.twin_reason(g, "Height")
    assert node_twin.twin_of(g, "Height") is None
    source = displacement_for(Job(source='NODE_GROUP', node_group=g.name))
    assert type(source).__name__ == "NodeGroupDisplacement"
    assert "by Blender" in source.evaluation and reason in source.evaluation


def test_the_starter_group_bakes_by_its_twin_as_by_blender(bpy, monkeypatch):
    """The starter group (a Noise Texture of the position) baked by its twin, with exact
    derivatives, against the bake by Blender's evaluation differenced on the stencil (a
    fraction of a texel around each texel, core.smooth.NEIGHBOURS = 0): the same displaced
    positions, the same normals to the float32 evaluation's noise in the differences."""
    from displaced_normals.operators.bridge import node_twin
    from displaced_normals.operators.bridge.job import Job, bake_object
    from displaced_normals.operators.bridge.node_eval import new_displacement_group
    obj = add_sphere(bpy, 64, 32)
    group = new_displacement_group()
    job = Job(source='NODE_GROUP', node_group=group.name, width=256, height=128, margin=0, maps='ALL')
    twin = bake_object(obj, bpy.context.evaluated_depsgraph_get(), job)
    assert "compiled twin" in twin.evaluation
    from displaced_normals.core import smooth
    monkeypatch.setattr(node_twin, "twin_of", lambda group, output: None)
    monkeypatch.setattr(smooth, "NEIGHBOURS", 0)
    blender = bake_object(obj, bpy.context.evaluated_depsgraph_get(), job)
    assert "by Blender" in blender.evaluation
    covered = twin.result.coverage
    assert np.array_equal(covered, blender.result.coverage)
    moved = np.abs(twin.result.maps["displaced_position"] - blender.result.maps["displaced_position"])[covered]
    assert moved.max() < 1e-5
    angle = colour_angle_deg(twin.result.maps["displaced_normal"], blender.result.maps["displaced_normal"])[covered]
    print(f"\ntwin against Blender's evaluation: mean {angle.mean():.4f}, max {angle.max():.4f} degrees")
    assert angle.mean() < 0.05 and angle.max() < 0.25


def test_the_starter_groups_twin_displaces_as_blender_displaces_a_mesh(bpy):
    """test_node_groups' comparison with Blender displacing a mesh whose vertices sit on the
    texel centres by the same group (Set Position), by the twin: the same positions to 1e-5."""
    import test_node_groups as groups

    from displaced_normals.operators.bridge import node_twin
    from displaced_normals.operators.bridge.node_eval import new_displacement_group
    assert node_twin.twin_of(new_displacement_group("Probe"), "Height") is not None
    groups.test_noise_group_against_blenders_own_displaced_mesh(bpy)


def test_a_twinned_group_bakes_as_its_expression(bpy):
    """test_node_groups' height group (Math of the position, normal and UV) by its twin against
    its expression: the same function with the same exact derivatives, so the same normals
    (the group's neighbours' differences were 0.0021 degree apart on average, 0.13 at most)."""
    import test_node_groups as groups
    obj = add_sphere(bpy)
    groups.height_group(bpy)
    twin = groups.bake(bpy, obj, source='NODE_GROUP', node_group="Wave")
    expression = groups.bake(bpy, obj, expression=groups.HEIGHT_EXPR)
    angle = colour_angle_deg(twin.maps["displaced_normal"], expression.maps["displaced_normal"])[expression.coverage]
    print(f"\nthe twin against the expression: max {angle.max():.2e} degrees")
    assert angle.max() < 1e-4


def test_the_panel_says_how_the_group_is_evaluated(bpy):
    """The line under the group field: by the compiled twin, or by Blender with the node that
    keeps it there; nothing for a group the contract refuses (the bake says why)."""
    from displaced_normals.operators.bridge.node_eval import new_displacement_group
    from displaced_normals.ui import node_group_line
    assert node_group_line(new_displacement_group("Starter")) == "Evaluated by its compiled twin"
    g = _untwinned(bpy, "voronoi")
    assert node_group_line(g) == (f"Evaluated by Blender: the node '{g.nodes['Voronoi Texture'].name}' "
                                  "(Voronoi Texture) has no compiled twin")
    assert node_group_line(None) == ""
    shader = bpy.data.node_groups.new("Shader", 'ShaderNodeTree')
    assert node_group_line(shader) == ""


def test_bake_script_prints_the_twin(bpy, tmp_path):
    """bake.py's summary names the evaluation: the starter group by its twin."""
    import subprocess
    import sys

    from displaced_normals.operators.bridge.node_eval import new_displacement_group

    from helpers import ROOT
    add_sphere(bpy)
    new_displacement_group("Starter").use_fake_user = True
    path = tmp_path / "g.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)
    run = subprocess.run([sys.executable, str(ROOT / "bake.py"), "--", "--blend", str(path), "--node-group", "Starter",
                          "--size", "64"], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert "displacement: the node group 'Starter' by its compiled twin" in run.stdout


def test_bake_script_says_when_it_compiles_a_new_expression(tmp_path):
    """A bake whose expression was never compiled on this machine says so before compiling it
    (seconds without progress with a noise()); the next bake reads numba's cache, silently."""
    import os

    from helpers import bake_py
    env = dict(os.environ, DNB_CACHE_DIR=str(tmp_path / "cache"), DNB_ACCEL="numba")
    args = ("--demo", "--size", "1024", "--expr", "0.02 * noise(Px, Py, Pz, 6.5, 1.5)")
    said = "compiling the displacement's kernels"
    code, first, err = bake_py(*args, env=env)
    assert code == 0, err
    assert sum(said in line for line in first.splitlines()) == 1, first
    code, second, err = bake_py(*args, env=env)
    assert code == 0, err
    assert said not in second, second
