"""Displacement from the object's materials, evaluated by Cycles.

Each material is held against an equivalent expression, node group or point function
(0.01 degree mean, 0.1 at the 99th percentile); the render path against Cycles' own
Selected-to-Active bake of a Catmull-Clark-subdivided copy with true displacement; then
every refusal, and the user's data exactly as before after a success, a refusal, a failure
and a cancel, with no data-block left behind.
"""

import subprocess
import sys

import numpy as np
import pytest

from helpers import ROOT, NodeTree, add_sphere, bake_py, colour_angle_deg, enable_cycles, image_rgb

MEAN_DEG = 0.01
P99_DEG = 0.1
W, H = 128, 64


@pytest.fixture
def scene(bpy, monkeypatch):
    """Cycles on; the materials differenced on the stencil (+- h; core.smooth.NEIGHBOURS = 0), as
    the expressions' exact derivatives are taken, and the expressions' curvature differenced as
    the materials' is (core.smooth_curvature.EXACT): the tests of the material's evaluation (the
    render path's test bakes the default, between neighbouring texels)."""
    from displaced_normals.core import smooth, smooth_curvature
    from displaced_normals.operators.bridge import material_eval
    enable_cycles(bpy)
    monkeypatch.setattr(smooth, "NEIGHBOURS", 0)
    monkeypatch.setattr(smooth_curvature, "EXACT", False)
    # Cycles' evaluation (the Geometry Nodes twins: the fixture ``both``, test_material_twin.py)
    monkeypatch.setattr(material_eval, "TWINS", False)
    return bpy


@pytest.fixture(params=["cycles", "twins"])
def both(request, scene, monkeypatch):
    """``scene``, the materials evaluated by Cycles and then by their Geometry Nodes twins
    (operators/bridge/material_twin.py; the test's materials all have one: checked), compiled
    where the twins' nodes have compiled twins."""
    from displaced_normals.operators.bridge import material_eval
    monkeypatch.setattr(material_eval, "TWINS", request.param == "twins")
    calls = {"twins": 0, "cycles": 0}
    source = material_eval.MaterialDisplacement
    by_twins, by_cycles, by_compiled = source._by_twins, source._bake, source._derivatives

    def twins(self, *args):
        calls["twins"] += 1
        return by_twins(self, *args)

    def compiled(self, *args):  # the twins compiled (operators/bridge/node_twin.py): with derivatives
        calls["twins"] += 1
        return by_compiled(self, *args)
    monkeypatch.setattr(material_eval.MaterialDisplacement, "_derivatives", compiled)
    def cycles(self, *args, **kwargs):
        calls["cycles"] += 1
        return by_cycles(self, *args, **kwargs)
    monkeypatch.setattr(material_eval.MaterialDisplacement, "_by_twins", twins)
    monkeypatch.setattr(material_eval.MaterialDisplacement, "_bake", cycles)
    yield scene
    # a World or Tangent space node has no twin: Cycles then evaluates, twins or not
    space = getattr(request.node, "callspec", None) and request.node.callspec.params.get("space", "OBJECT")
    expected = "twins" if request.param == "twins" and space in (None, "OBJECT") else "cycles"
    assert calls[expected] > 0 and calls["twins" if expected == "cycles" else "cycles"] == 0, calls


def bake(bpy, obj, **job):
    from displaced_normals.operators.bridge import job as J
    j = J.Job(**{"width": W, "height": H, "margin": 0, **job})
    return J.bake_object(obj, bpy.context.evaluated_depsgraph_get(), j)


def agree(a, b, mean=MEAN_DEG, p99=P99_DEG):
    """Both bakes' displaced normal maps agree; and the displacement is real."""
    err = colour_angle_deg(a.maps["displaced_normal"], b.maps["displaced_normal"])[b.coverage]
    assert (a.coverage == b.coverage).all()
    print(f"\nagreement: mean {err.mean():.5f} deg, 99th pct {np.percentile(err, 99):.5f}, max {err.max():.5f}")
    assert err.mean() < mean and np.percentile(err, 99) < p99, (err.mean(), np.percentile(err, 99), err.max())
    neutral = np.broadcast_to(np.array([0.5, 0.5, 1.0], np.float32), b.maps["displaced_normal"].shape)
    tilt = colour_angle_deg(b.maps["displaced_normal"], neutral)[b.coverage]
    assert tilt.max() > 2.0, tilt.max()
    return err


# ----------------------------------------------------------------------------- node building

class Tree(NodeTree):
    """A material's node tree, with shorthands to wire functions."""

    def __init__(self, bpy, name, obj=None):
        from displaced_normals.operators.bridge.compat import material_node_tree
        self.material = bpy.data.materials.new(name)
        super().__init__(material_node_tree(self.material))
        self.output = next(n for n in self.nt.nodes if n.bl_idname == 'ShaderNodeOutputMaterial')
        if obj is not None:
            obj.data.materials.append(self.material)

    def combine(self, x, y, z):
        c = self.node('ShaderNodeCombineXYZ')
        for i, s in enumerate((x, y, z)):
            if isinstance(s, (int, float)):
                c.inputs[i].default_value = s
            else:
                self.link(s, c.inputs[i])
        return c.outputs[0]

    def coords(self, name):
        tc = self.nt.nodes.get("coords") or self.node('ShaderNodeTexCoord', name="coords")
        return tc.outputs[name]

    def displacement(self, height, space='OBJECT', midlevel=0.0, scale=1.0):
        d = self.node('ShaderNodeDisplacement', space=space)
        d.inputs["Midlevel"].default_value = midlevel
        d.inputs["Scale"].default_value = scale
        self.link(height, d.inputs["Height"])
        return d.outputs[0]

    def vector_displacement(self, vector, space, midlevel=0.0, scale=1.0):
        d = self.node('ShaderNodeVectorDisplacement', space=space)
        d.inputs["Midlevel"].default_value = midlevel
        d.inputs["Scale"].default_value = scale
        self.link(vector, d.inputs["Vector"])
        return d.outputs[0]

    def output_displacement(self, socket):
        self.link(socket, self.output.inputs["Displacement"])
        return self.material


def wave(t, p, k1=10.0, k2=7.0):
    """0.02 sin(k1 x) cos(k2 y) of the vector socket ``p``."""
    c = t.xyz(p)
    return t.math('MULTIPLY', t.math('MULTIPLY', t.math('SINE', t.math('MULTIPLY', c[0], k1)),
                                     t.math('COSINE', t.math('MULTIPLY', c[1], k2))), 0.02)


WAVE = "0.02 * sin(10 * Px) * cos(7 * Py)"


# ----------------------------------------------------------------------------- equivalences

def test_math_on_uv_object_and_normal_matches_the_expression(both):
    """Texture Coordinate UV, Object and Normal through Math nodes = the expression."""
    bpy = both
    obj = add_sphere(bpy)
    t = Tree(bpy, "Mix", obj)
    uv = t.xyz(t.coords("UV"))
    n = t.xyz(t.coords("Normal"))
    a = wave(t, t.coords("Object"))
    b = t.math('MULTIPLY', t.math('SINE', t.math('MULTIPLY', uv[0], 20.0)), n[2])
    c = t.math('MULTIPLY', t.math('COSINE', t.math('MULTIPLY', uv[1], 9.0)), 0.01)
    total = t.math('ADD', t.math('ADD', a, t.math('MULTIPLY', b, 0.01)), c)
    t.output_displacement(t.displacement(total))
    expression = f"{WAVE} + 0.01 * sin(20 * u) * Nz + 0.01 * cos(9 * v)"
    for space in ('TANGENT', 'OBJECT'):
        ours = bake(bpy, obj, source='MATERIAL', space=space, scale=1.5, maps='ALL').result
        ref = bake(bpy, obj, expression=expression, space=space, scale=1.5, maps='ALL').result
        agree(ours, ref)
        # the displaced points themselves: float32 evaluation noise only
        cov = ref.coverage
        assert np.abs(ours.maps["displaced_position"][cov] - ref.maps["displaced_position"][cov]).max() < 2e-6
        # the height and displacement maps (in the bake's space) from the material as from the expression
        for name in ("height", "displacement"):
            assert np.abs(ref.maps[name]).max() > 0.01, name
            assert np.abs(ours.maps[name][cov] - ref.maps[name][cov]).max() < 2e-6, (space, name)
        curvature = np.abs(ours.maps["curvature"] - ref.maps["curvature"])[cov] / np.abs(ref.maps["curvature"]).max()
        print(f"curvature, material against expression: mean {curvature.mean():.5f}, max {curvature.max():.5f}")
        assert curvature.mean() < 2e-4 and np.percentile(curvature, 99) < 2e-3, space


def noise_group(bpy, texspace_loc, texspace_size):
    """A Geometry Nodes group: a Noise Texture of the Generated coordinates computed from
    Position (texture space: (P - loc) / (2 size) + 0.5), centred, times 0.05."""
    g = bpy.data.node_groups.new("Noise", 'GeometryNodeTree')
    g.interface.new_socket("Position", in_out='INPUT', socket_type='NodeSocketVector')
    g.interface.new_socket("Height", in_out='OUTPUT', socket_type='NodeSocketFloat')
    gin, gout = g.nodes.new('NodeGroupInput'), g.nodes.new('NodeGroupOutput')
    sub = g.nodes.new('ShaderNodeVectorMath')
    sub.operation = 'SUBTRACT'
    sub.inputs[1].default_value = texspace_loc
    g.links.new(gin.outputs["Position"], sub.inputs[0])
    mad = g.nodes.new('ShaderNodeVectorMath')
    mad.operation = 'MULTIPLY_ADD'
    mad.inputs[1].default_value = [0.5 / s for s in texspace_size]
    mad.inputs[2].default_value = (0.5, 0.5, 0.5)
    g.links.new(sub.outputs[0], mad.inputs[0])
    noise = g.nodes.new('ShaderNodeTexNoise')
    noise.inputs["Scale"].default_value = 4.0
    g.links.new(mad.outputs[0], noise.inputs["Vector"])
    centre = g.nodes.new('ShaderNodeMath')
    centre.operation = 'MULTIPLY_ADD'
    centre.inputs[1].default_value = 0.05
    centre.inputs[2].default_value = -0.025
    g.links.new(noise.outputs["Fac"], centre.inputs[0])
    g.links.new(centre.outputs[0], gout.inputs["Height"])
    return g


def test_noise_texture_matches_the_node_group(both):
    """A Noise Texture on its default vector (Generated coordinates) = the same noise in
    Geometry Nodes on the Generated coordinates computed from the texture space."""
    bpy = both
    obj = add_sphere(bpy)
    obj.data.vertices[0].co.z += 0.3  # the texture space is the bounding box: not the unit cube
    t = Tree(bpy, "Noise", obj)
    noise = t.node('ShaderNodeTexNoise')
    noise.inputs["Scale"].default_value = 4.0
    height = t.math('MULTIPLY_ADD', noise.outputs["Fac"], 0.05)
    height.node.inputs[2].default_value = -0.025
    t.output_displacement(t.displacement(height))
    mesh = obj.evaluated_get(bpy.context.evaluated_depsgraph_get()).data
    noise_group(bpy, tuple(mesh.texspace_location), tuple(mesh.texspace_size))
    ours = bake(bpy, obj, source='MATERIAL').result
    ref = bake(bpy, obj, source='NODE_GROUP', node_group="Noise").result
    agree(ours, ref)


def scaled_sphere(bpy, scale=(1.6, 0.7, 1.1)):
    obj = add_sphere(bpy)
    obj.scale = scale
    obj.rotation_euler = (0.3, 0.0, 0.5)
    bpy.context.view_layer.update()
    return obj


def _linear(obj):
    return np.array(obj.matrix_world, dtype=np.float64)[:3, :3]


class ObjectOffset:
    """A point function source: the object-space offset of a world-space function of the
    object-space normal (``fn(P, N) -> (k, 3) world offsets``), as Cycles' world-space
    nodes give it, turned into object space."""

    thread_safe = True

    def __init__(self, obj, fn):
        self.M = _linear(obj)
        self.fn = fn

    def __call__(self, points):
        world = self.fn(points.position, points.normal, points)
        return np.linalg.solve(self.M, world.T).T


def _world_normal(M, N):
    n = np.linalg.solve(M.T, N.T).T  # M^-T N
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def _wave(P):
    return 0.02 * np.sin(10 * P[:, 0]) * np.cos(7 * P[:, 1])


@pytest.mark.parametrize("space", ['OBJECT', 'WORLD'])
def test_displacement_node_on_a_non_uniformly_scaled_object(both, monkeypatch, space):
    """Displacement in Object space moves along the object's normal (object_dir_transform
    of the object normal), in World space along the world normal: each turned into object
    space. Midlevel and scale as Cycles applies them."""
    bpy = both
    from displaced_normals.operators.bridge import job as J
    obj = scaled_sphere(bpy)
    t = Tree(bpy, "Scaled", obj)
    t.output_displacement(t.displacement(t.math('ADD', wave(t, t.coords("Object")), 0.3),
                                         space=space, midlevel=0.3, scale=1.7))
    M = _linear(obj)
    if space == 'OBJECT':
        fn = lambda P, N, pts: (1.7 * _wave(P))[:, None] * (M @ N.T).T  # noqa: E731
    else:
        fn = lambda P, N, pts: (1.7 * _wave(P))[:, None] * _world_normal(M, N)  # noqa: E731
    ours = bake(bpy, obj, source='MATERIAL', maps='ALL').result
    monkeypatch.setattr(J, "displacement_for", lambda job, o=None: ObjectOffset(obj, fn))
    ref = bake(bpy, obj, maps='ALL').result
    agree(ours, ref)


@pytest.mark.parametrize("space", ['TANGENT', 'OBJECT', 'WORLD'])
def test_vector_displacement(both, monkeypatch, space):
    """Vector Displacement: (x, y, z) along (tangent, normal, bitangent) in Tangent space
    (the default UV map's interpolated MikkTSpace tangent), object axes in Object space,
    world axes in World space; midlevel and scale."""
    bpy = both
    from displaced_normals.operators.bridge import job as J
    obj = scaled_sphere(bpy) if space != 'TANGENT' else add_sphere(bpy)
    t = Tree(bpy, "Vector", obj)
    p = t.xyz(t.coords("Object"))
    x = t.math('ADD', t.math('MULTIPLY', t.math('SINE', t.math('MULTIPLY', p[2], 9.0)), 0.01), 0.5)
    y = t.math('ADD', t.math('MULTIPLY', t.math('COSINE', t.math('MULTIPLY', p[0], 5.0)), 0.02), 0.5)
    z = t.math('ADD', t.math('MULTIPLY', t.math('SINE', t.math('MULTIPLY', p[1], 7.0)), 0.015), 0.5)
    t.output_displacement(t.vector_displacement(t.combine(x, y, z), space, midlevel=0.5, scale=1.3))
    M = _linear(obj)

    def vec(P):
        return 1.3 * np.stack([0.01 * np.sin(9 * P[:, 2]), 0.02 * np.cos(5 * P[:, 0]),
                               0.015 * np.sin(7 * P[:, 1])], 1)

    if space == 'TANGENT':
        def fn(P, N, pts):
            # true displacement evaluates at the vertices of the subdivided mesh, where
            # MikkTSpace's tangent is a unit vector perpendicular to the normal: the
            # interpolated one, made so
            tan = pts.interpolate(pts.soup.tangents)
            T = tan[:, :3] - N * (tan[:, :3] * N).sum(1, keepdims=True)
            T /= np.linalg.norm(T, axis=1, keepdims=True)
            B = np.cross(N, T)
            B /= np.linalg.norm(B, axis=1, keepdims=True)
            B *= np.where(tan[:, 3:] < 0, -1.0, 1.0)
            v = vec(P)
            return (M @ (T * v[:, :1] + N * v[:, 1:2] + B * v[:, 2:]).T).T
    elif space == 'OBJECT':
        def fn(P, N, pts):
            return (M @ vec(P).T).T
    else:
        def fn(P, N, pts):
            return vec(P)
    ours = bake(bpy, obj, source='MATERIAL', maps='ALL').result
    monkeypatch.setattr(J, "displacement_for", lambda job, o=None: ObjectOffset(obj, fn))
    ref = bake(bpy, obj, maps='ALL').result
    agree(ours, ref)


def test_two_displacements_added_through_groups_and_reroutes(both):
    """Two Displacement nodes added with Vector Math, one inside a shader node group, and a
    reroute and a muted node on the way."""
    bpy = both
    obj = add_sphere(bpy)
    t = Tree(bpy, "Sum", obj)
    first = t.displacement(wave(t, t.coords("Object")))
    group = bpy.data.node_groups.new("Inner", 'ShaderNodeTree')
    group.interface.new_socket("Normal", in_out='INPUT', socket_type='NodeSocketVector')
    group.interface.new_socket("Offset", in_out='OUTPUT', socket_type='NodeSocketVector')
    gin, gout = group.nodes.new('NodeGroupInput'), group.nodes.new('NodeGroupOutput')
    sep = group.nodes.new('ShaderNodeSeparateXYZ')
    group.links.new(gin.outputs[0], sep.inputs[0])
    mul = group.nodes.new('ShaderNodeMath')
    mul.operation = 'MULTIPLY'
    mul.inputs[1].default_value = 0.03
    group.links.new(sep.outputs[2], mul.inputs[0])
    d = group.nodes.new('ShaderNodeDisplacement')
    d.space = 'OBJECT'
    d.inputs["Midlevel"].default_value = 0.0
    d.inputs["Scale"].default_value = 1.0
    group.links.new(mul.outputs[0], d.inputs["Height"])
    group.links.new(d.outputs[0], gout.inputs[0])
    node = t.node('ShaderNodeGroup')
    node.node_tree = group
    t.link(t.coords("Normal"), node.inputs[0])
    add = t.node('ShaderNodeVectorMath', operation='ADD')
    t.link(first, add.inputs[0])
    t.link(node.outputs[0], add.inputs[1])
    reroute = t.node('NodeReroute')
    t.link(add.outputs[0], reroute.inputs[0])
    muted = t.node('ShaderNodeVectorMath', operation='SCALE', mute=True)
    muted.inputs["Scale"].default_value = 100.0
    t.link(reroute.outputs[0], muted.inputs[0])
    t.output_displacement(muted.outputs[0])
    ours = bake(bpy, obj, source='MATERIAL').result
    ref = bake(bpy, obj, expression=f"{WAVE} + 0.03 * Nz").result
    agree(ours, ref)


def test_image_texture_on_a_second_uv_map(scene):
    """An Image Texture height map read through a second UV map (u and v swapped and
    shrunk into the image), linear interpolation: the expression of the same function."""
    bpy = scene
    obj = add_sphere(bpy)
    mesh = obj.data
    first = np.empty(len(mesh.loops) * 2, dtype=np.float32)
    mesh.uv_layers["UVMap"].uv.foreach_get("vector", first)
    second = mesh.uv_layers.new(name="Heights")
    swapped = first.reshape(-1, 2)[:, ::-1] * 0.8 + 0.1
    second.uv.foreach_set("vector", swapped.astype(np.float32).ravel())
    mesh.uv_layers["UVMap"].active_render = True
    size = 1024
    image = bpy.data.images.new("Heights", size, size, float_buffer=True)
    image.colorspace_settings.name = 'Non-Color'
    c = (np.arange(size) + 0.5) / size
    X, Y = np.meshgrid(c, c)  # image x = the second map's u (our v), y = its v (our u)
    value = 0.5 + 0.5 * np.sin(7 * X) * np.cos(5 * Y)
    px = np.ones((size, size, 4), np.float32)
    px[..., :3] = value[..., None]
    image.pixels.foreach_set(px.ravel())
    t = Tree(bpy, "Image", obj)
    uvnode = t.node('ShaderNodeUVMap', uv_map="Heights")
    tex = t.node('ShaderNodeTexImage', image=image, interpolation='Linear', extension='EXTEND')
    t.link(uvnode.outputs[0], tex.inputs["Vector"])
    t.output_displacement(t.displacement(tex.outputs["Color"], midlevel=0.5, scale=0.04))
    ours = bake(bpy, obj, source='MATERIAL').result
    expression = "0.04 * 0.5 * sin(7 * (0.1 + 0.8 * v)) * cos(5 * (0.1 + 0.8 * u))"
    ref = bake(bpy, obj, expression=expression).result
    agree(ours, ref)


def test_image_texture_height_map_on_the_default_uv_map(both):
    """A Non-Color float height image read by an unlinked Image Texture (the default UV map),
    linear interpolation: the expression of the same function of (u, v), by Cycles and by the
    Image Texture's Geometry Nodes twin."""
    bpy = both
    obj = add_sphere(bpy)
    size = 1024
    image = bpy.data.images.new("Heights", size, size, float_buffer=True)
    image.colorspace_settings.name = 'Non-Color'
    c = (np.arange(size) + 0.5) / size
    X, Y = np.meshgrid(c, c)  # image x = u, y = v
    px = np.ones((size, size, 4), np.float32)
    px[..., :3] = (0.5 + 0.5 * np.sin(6 * X) * np.cos(9 * Y))[..., None]
    image.pixels.foreach_set(px.ravel())
    t = Tree(bpy, "Image", obj)
    tex = t.node('ShaderNodeTexImage', image=image, interpolation='Linear', extension='EXTEND')
    t.output_displacement(t.displacement(tex.outputs["Color"], midlevel=0.5, scale=0.04))
    ours = bake(bpy, obj, source='MATERIAL').result
    ref = bake(bpy, obj, expression="0.04 * 0.5 * sin(6 * u) * cos(9 * v)").result
    agree(ours, ref)


def test_attribute_and_color_attribute(scene, monkeypatch):
    """An Attribute node (a float on the points) and a Color Attribute node (the default,
    byte colours on the corners), interpolated at the point as Cycles interpolates them."""
    bpy = scene
    from displaced_normals.operators.bridge import job as J
    from displaced_normals.operators.bridge.mesh_data import extract_soup
    obj = add_sphere(bpy)
    mesh = obj.data
    co = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3)
    bumps = np.sin(5 * co[:, 0]) * np.cos(4 * co[:, 2])
    mesh.attributes.new("bumps", 'FLOAT', 'POINT').data.foreach_set("value", bumps)
    colours = mesh.color_attributes.new("Paint", 'BYTE_COLOR', 'CORNER')
    loop_vert = np.empty(len(mesh.loops), dtype=np.int32)
    mesh.loops.foreach_get("vertex_index", loop_vert)
    rgba = np.ones((len(mesh.loops), 4), dtype=np.float32)
    rgba[:, 0] = 0.5 + 0.5 * np.sin(3 * co[loop_vert, 1])
    colours.data.foreach_set("color", rgba.ravel())
    mesh.color_attributes.render_color_index = mesh.color_attributes.find("Paint")
    t = Tree(bpy, "Painted", obj)
    attr = t.node('ShaderNodeAttribute', attribute_name="bumps")
    paint = t.node('ShaderNodeVertexColor', layer_name="")
    red = t.node('ShaderNodeSeparateColor')
    t.link(paint.outputs["Color"], red.inputs[0])
    height = t.math('ADD', t.math('MULTIPLY', attr.outputs["Fac"], 0.02), t.math('MULTIPLY', red.outputs[0], 0.03))
    t.output_displacement(t.displacement(height))
    ours = bake(bpy, obj, source='MATERIAL', maps='ALL').result
    soup, _ = extract_soup(obj, bpy.context.evaluated_depsgraph_get(), need_tangents=False,
                           extra=(("b", 'ATTRIBUTE', "bumps"), ("p", 'ATTRIBUTE', "Paint")))
    bumps, paint_rgba = soup.attributes["b"], soup.attributes["p"]

    def fn(P, N, pts):
        h = 0.02 * pts.interpolate(bumps)[:, 0] + 0.03 * pts.interpolate(paint_rgba)[:, 0]
        return (_linear(obj) @ (h[:, None] * N).T).T

    monkeypatch.setattr(J, "displacement_for", lambda job, o=None: ObjectOffset(obj, fn))
    ref = bake(bpy, obj, maps='ALL').result
    agree(ours, ref)


def test_animated_values_at_the_current_frame(scene):
    """A keyframed Scale is evaluated at the scene's current frame."""
    bpy = scene
    obj = add_sphere(bpy)
    t = Tree(bpy, "Animated", obj)
    t.output_displacement(t.displacement(wave(t, t.coords("Object"))))
    scale = next(n for n in t.nt.nodes if n.bl_idname == 'ShaderNodeDisplacement').inputs["Scale"]
    for frame, value in ((1, 0.0), (11, 2.0)):
        scale.default_value = value
        scale.keyframe_insert("default_value", frame=frame)
    bpy.context.scene.frame_set(6)
    ours = bake(bpy, obj, source='MATERIAL').result
    assert bpy.context.scene.frame_current == 6
    ref = bake(bpy, obj, expression=WAVE).result  # half way: a scale of 1 (Bezier: symmetric)
    agree(ours, ref)


def test_two_slots_one_without_displacement(both):
    """Faces of the upper half take the displaced material, the lower half a material
    without displacement: the lower half is not displaced."""
    bpy = both
    obj = add_sphere(bpy)
    t = Tree(bpy, "Displaced", obj)
    t.output_displacement(t.displacement(wave(t, t.coords("Object"))))
    Tree(bpy, "Plain", obj)
    mesh = obj.data
    centres = np.empty(len(mesh.polygons) * 3, dtype=np.float32)
    mesh.polygons.foreach_get("center", centres)
    mesh.polygons.foreach_set("material_index", np.where(centres[2::3] > 0, 0, 1).astype(np.int32))
    mesh.update()
    ours = bake(bpy, obj, source='MATERIAL').result
    ref = bake(bpy, obj, expression=f"({WAVE}) * (Pz > 0)").result
    agree(ours, ref)
    lower = ref.coverage.copy()
    lower[H // 2 - 2:] = False
    # the undisplaced surface's normal there (the neutral colour with the paper's method; the
    # smooth patch's own normal with the smooth one)
    flat = bake(bpy, obj, expression="0").result
    assert np.abs(ours.maps["displaced_normal"][lower] - flat.maps["displaced_normal"][lower]).max() < 1e-5


# ----------------------------------------------------------------------------- Cycles' render path

def test_true_displacement_matches_cycles_selected_to_active(both, monkeypatch):
    """Our bake of the material's displacement against Cycles' own render path: a copy
    subdivided by Catmull-Clark, its material displacing for real (Displacement Only),
    baked Selected to Active onto the low-poly sphere.

    The two surfaces under the displacement differ: ours is the smooth surface of the
    low-poly's shading normals (step 4), Cycles' the Catmull-Clark limit surface, whose
    normals ripple with the mesh. On a 32 x 16 sphere that alone costs 0.35 degree mean
    (growing toward the poles); on this 64 x 32 one 0.07 (measured, bpy 5.3)."""
    bpy = both
    import cycles_reference as ref
    low = ref.build_low_poly(bpy, 64, 32, radial_normals=True)
    t = Tree(bpy, "True", low)
    c = t.xyz(t.coords("Normal"))
    inner = t.math('MULTIPLY_ADD', c[0], 4.0)
    inner.node.inputs[2].default_value = 1.0
    h = t.math('MULTIPLY', t.math('MULTIPLY', t.math('SINE', inner),
                                  t.math('SINE', t.math('MULTIPLY', c[1], 3.0))), 0.04)
    t.output_displacement(t.displacement(h))
    material = t.material
    for owner in (material, getattr(material, "cycles", None)):
        if owner is not None and hasattr(owner, "displacement_method"):
            owner.displacement_method = 'DISPLACEMENT'
    size = 256
    from displaced_normals.core import smooth
    on_the_stencil = bake(bpy, low, source='MATERIAL', width=size, height=size, space='TANGENT').result
    monkeypatch.setattr(smooth, "NEIGHBOURS", 3)
    ours = bake(bpy, low, source='MATERIAL', width=size, height=size, space='TANGENT').result
    high = low.copy()
    high.data = low.data.copy()
    high.name = "TrueHigh"
    bpy.context.scene.collection.objects.link(high)
    sub = high.modifiers.new("Subdivision", 'SUBSURF')
    sub.subdivision_type = 'CATMULL_CLARK'
    sub.levels = sub.render_levels = 3
    theirs, _ = ref.cycles_bake(bpy, low, high, size, 0.15, 0.4)
    mask = ref.comparison_mask(ours.coverage, 2, v_margin=0.1)
    errors = colour_angle_deg(ours.maps["displaced_normal"][mask], theirs[mask])
    tilt = colour_angle_deg(theirs[mask], np.broadcast_to((0.5, 0.5, 1.0), (int(mask.sum()), 3)))
    print(f"\ntrue displacement, ours vs Cycles: mean {errors.mean():.3f}, 99th pct "
          f"{np.percentile(errors, 99):.3f}, max {errors.max():.3f} deg; Cycles' tilt mean {tilt.mean():.1f}")
    before = colour_angle_deg(on_the_stencil.maps["displaced_normal"][mask], theirs[mask])
    print(f"the same on the stencil: mean {before.mean():.3f}, 99th pct {np.percentile(before, 99):.3f}, "
          f"max {before.max():.3f} deg")
    assert tilt.mean() > 3.0  # Cycles did displace the copy
    assert errors.mean() < 0.3
    # the neighbours' differences cost no accuracy here (measured: 0.069 / 0.116 against 0.071 / 0.155)
    assert errors.mean() <= 1.1 * before.mean() and np.percentile(errors, 99) <= 1.1 * np.percentile(before, 99)


# ----------------------------------------------------------------------------- refusals

def _material_with(bpy, obj, kind, output=None, **props):
    t = Tree(bpy, kind.removeprefix("ShaderNode"), obj)
    n = t.node(kind, **props)
    socket = n.outputs[output] if output else n.outputs[0]
    t.output_displacement(t.displacement(socket))
    return t


REFUSALS = [
    ("ShaderNodeNewGeometry", "Pointiness", {}, "Pointiness depends on the mesh around the point"),
    ("ShaderNodeNewGeometry", "True Normal", {}, "True Normal is the normal of the rendered facet"),
    ("ShaderNodeNewGeometry", "Backfacing", {}, "Backfacing depends on the view direction"),
    ("ShaderNodeNewGeometry", "Random Per Island", {}, "Random Per Island depends on the mesh's islands"),
    ("ShaderNodeAmbientOcclusion", "AO", {}, "Ambient Occlusion traces rays"),
    ("ShaderNodeBevel", "Normal", {}, "Bevel traces rays"),
    ("ShaderNodeLightPath", "Is Camera Ray", {}, "Light Path depends on the ray"),
    ("ShaderNodeObjectInfo", "Random", {}, "Object Info's Random depends on the object's name"),
    ("ShaderNodeAttribute", "Fac", {"attribute_type": 'OBJECT'}, "an Attribute node of type Object"),
]


@pytest.mark.parametrize("kind, output, props, message", REFUSALS, ids=[r[0][10:] + "-" + r[1] for r in REFUSALS])
def test_refusals_name_the_node(scene, kind, output, props, message):
    bpy = scene
    from displaced_normals.core.errors import BakeError
    obj = add_sphere(bpy)
    t = _material_with(bpy, obj, kind, output, **props)
    before = user_state(bpy)
    with pytest.raises(BakeError) as info:
        bake(bpy, obj, source='MATERIAL')
    text = str(info.value)
    assert message in text and f"'{t.material.name}'" in text and "\n" not in text
    assert user_state(bpy) == before


def test_generated_under_a_deforming_modifier_is_refused(scene):
    bpy = scene
    from displaced_normals.core.errors import BakeError
    obj = add_sphere(bpy)
    t = Tree(bpy, "Gen", obj)
    noise = t.node('ShaderNodeTexNoise')  # its default vector: Generated
    t.output_displacement(t.displacement(noise.outputs["Fac"]))
    mod = obj.modifiers.new("Twist", 'SIMPLE_DEFORM')
    with pytest.raises(BakeError, match=r"reads Generated coordinates .*'Twist' of 'Sphere' deform"):
        bake(bpy, obj, source='MATERIAL')
    mod.show_viewport = False
    bake(bpy, obj, source='MATERIAL')  # without it, Generated is the mesh itself
    obj.modifiers.new("Smooth", 'SUBSURF')
    bake(bpy, obj, source='MATERIAL')  # subdivision keeps the undeformed shape


def test_no_displacement_is_refused(scene):
    bpy = scene
    from displaced_normals.core.errors import BakeError
    obj = add_sphere(bpy)
    with pytest.raises(BakeError, match=r"no material of 'Sphere' has displacement \(it has no material\)"):
        bake(bpy, obj, source='MATERIAL')
    Tree(bpy, "Plain", obj)
    with pytest.raises(BakeError, match=r"its materials \(Plain\) have none"):
        bake(bpy, obj, source='MATERIAL')


# ----------------------------------------------------------------------------- user data

def _socket_values(node):
    out = []
    for s in node.inputs:
        v = getattr(s, "default_value", None)
        out.append(tuple(v) if hasattr(v, "__len__") and not isinstance(v, str) else v)
    return tuple(out)


def _tree_state(tree):
    return (tuple(sorted((n.name, n.bl_idname, n.mute, _socket_values(n)) for n in tree.nodes)),
            tuple(sorted((k.from_node.name, k.from_socket.identifier, k.to_node.name, k.to_socket.identifier)
                         for k in tree.links)),
            tree.nodes.active.name if tree.nodes.active else None)


def user_state(bpy):
    """Everything of the user's that a material bake could touch."""
    scene = bpy.context.scene
    layer = bpy.context.view_layer
    state = {kind: sorted(x.name for x in getattr(bpy.data, kind))
             for kind in ("objects", "meshes", "materials", "images", "scenes", "node_groups", "textures",
                          "worlds", "collections", "cameras", "lights")}
    state["materials_state"] = {
        m.name: (_tree_state(m.node_tree) if m.node_tree else None,
                 getattr(m, "displacement_method", None), m.cycles.emission_sampling, m.users)
        for m in bpy.data.materials}
    state["groups_state"] = {g.name: _tree_state(g) for g in bpy.data.node_groups}
    state["images_state"] = {i.name: (tuple(i.size), i.is_dirty, i.source) for i in bpy.data.images}
    bake_settings = scene.render.bake
    state["render"] = (scene.render.engine, scene.cycles.samples, scene.cycles.device,
                       scene.cycles.use_denoising, bake_settings.margin, bake_settings.use_clear,
                       bake_settings.target, bake_settings.use_selected_to_active, bake_settings.normal_space,
                       scene.frame_current, scene.name)
    state["selection"] = sorted(o.name for o in layer.objects if o.select_get())
    state["active"] = layer.objects.active.name if layer.objects.active else None
    state["meshes_state"] = {m.name: (len(m.vertices), len(m.polygons), [u.name for u in m.uv_layers],
                                      [a.name for a in m.attributes]) for m in bpy.data.meshes}
    return state


def _scene_with_material(bpy):
    obj = add_sphere(bpy)
    other = add_sphere(bpy, name="Other")
    other.select_set(True)
    bpy.context.view_layer.objects.active = obj
    obj.select_set(False)
    t = Tree(bpy, "Wave", obj)
    t.output_displacement(t.displacement(wave(t, t.coords("Object"))))
    bpy.context.scene.render.engine = 'BLENDER_WORKBENCH'
    bpy.context.scene.cycles.samples = 77
    bake(bpy, obj, expression="0", width=256, height=256)  # the target image exists beforehand
    return obj


def test_user_data_unchanged_after_success_refusal_failure_and_cancel(scene, monkeypatch):
    bpy = scene
    from displaced_normals.core.errors import BakeCancelled, BakeError
    from displaced_normals.operators.bridge import job as J
    from displaced_normals.operators.bridge import material_eval
    obj = _scene_with_material(bpy)
    before = user_state(bpy)
    # success: only the baked image's pixels change
    bake(bpy, obj, source='MATERIAL', width=256, height=256)
    assert user_state(bpy) == before
    # refusal (at the check, before anything is made)
    with pytest.raises(BakeError):
        bake(bpy, obj, source='MATERIAL', width=0)
    assert user_state(bpy) == before
    # cancel between chunks
    calls = []

    def cancel_after_three():
        calls.append(1)
        return len(calls) > 3

    with pytest.raises(BakeCancelled):
        J.bake_object(obj, bpy.context.evaluated_depsgraph_get(),
                      J.Job(source='MATERIAL', width=512, height=512), cancelled=cancel_after_three)
    assert user_state(bpy) == before
    # failure of Cycles' bake: one line, nothing left
    original = material_eval.run_bake
    count = []

    def failing():
        count.append(1)
        if len(count) > 1:
            raise RuntimeError("Error: simulated failure\n")
        original()

    monkeypatch.setattr(material_eval, "run_bake", failing)
    with pytest.raises(BakeError, match=r"^Cycles could not evaluate the materials' displacement: simulated failure$"):
        bake(bpy, obj, source='MATERIAL', width=512, height=512)
    assert user_state(bpy) == before
    # an interruption (Ctrl+C) inside Cycles' bake
    monkeypatch.setattr(material_eval, "run_bake", lambda: (_ for _ in ()).throw(KeyboardInterrupt()))
    with pytest.raises(KeyboardInterrupt):
        bake(bpy, obj, source='MATERIAL')
    assert user_state(bpy) == before


def test_the_throw_away_mesh_is_valid(scene, monkeypatch):
    """Every edge and corner of the mesh Cycles bakes is consistent (Blender's validate
    finds nothing to fix), and it has one triangle per point."""
    bpy = scene
    from displaced_normals.operators.bridge import material_eval
    obj = add_sphere(bpy)
    t = Tree(bpy, "Wave", obj)
    t.output_displacement(t.displacement(wave(t, t.coords("Object"))))
    seen = []
    run = material_eval.run_bake

    def check():
        mesh = next(m for m in bpy.data.meshes if m.name.startswith(".dnb_tmp_material"))
        seen.append((len(mesh.polygons), len(mesh.edges), len(mesh.loops), len(mesh.vertices)))
        edges = np.empty(len(mesh.edges) * 2, dtype=np.int32)
        mesh.edges.foreach_get("vertices", edges)
        corner_edge = np.empty(len(mesh.loops), dtype=np.int32)
        mesh.loops.foreach_get("edge_index", corner_edge)
        corner_vert = np.empty(len(mesh.loops), dtype=np.int32)
        mesh.loops.foreach_get("vertex_index", corner_vert)
        assert (edges.reshape(-1, 2)[corner_edge, 0] == corner_vert).all()
        assert not mesh.validate(verbose=False)
        run()

    monkeypatch.setattr(material_eval, "run_bake", check)
    bake(bpy, obj, source='MATERIAL')
    k = seen[-1][0]
    assert k > 0 and seen[-1] == (k, 3 * k, 3 * k, 3 * k)


def test_where_the_bake_samples_is_measured(scene, monkeypatch):
    """Were Blender to sample texels elsewhere within the triangles, the calibration bake
    measures it and the triangles follow (the map stays exact); were it to miss them, the
    texels Cycles did not write are an error, not values."""
    bpy = scene
    from displaced_normals.core.errors import BakeError
    from displaced_normals.operators.bridge import material_eval
    obj = add_sphere(bpy)
    t = Tree(bpy, "Wave", obj)
    t.output_displacement(t.displacement(wave(t, t.coords("Object"))))
    ref = bake(bpy, obj, expression=WAVE).result
    monkeypatch.setattr(material_eval, "_SAMPLE", (0.35, 0.6))
    measured = []
    calibrate = material_eval.MaterialDisplacement._calibrate

    def spy(self, points, rows):
        calibrate(self, points, rows)
        measured.append(self.sample)

    monkeypatch.setattr(material_eval.MaterialDisplacement, "_calibrate", spy)
    agree(bake(bpy, obj, source='MATERIAL').result, ref)
    assert np.allclose(measured[0], (0.501, 0.502), atol=1e-4), measured
    monkeypatch.setattr(material_eval, "_SAMPLE", (0.0, 0.0))
    before = user_state(bpy)
    with pytest.raises(BakeError, match=r"Cycles' bake did not reach the points where expected"):
        bake(bpy, obj, source='MATERIAL')
    assert user_state(bpy) == before


def test_operator_bakes_and_panel_names_materials(scene, monkeypatch):
    bpy = scene
    from displaced_normals.operators import bake_displaced_normals as module
    from displaced_normals.operators.bridge import material_inspect
    from displaced_normals.ui import material_line
    obj = add_sphere(bpy)
    t = Tree(bpy, "Rock", obj)
    t.output_displacement(t.displacement(wave(t, t.coords("Object"))))
    Tree(bpy, "Glass", obj)
    obj.data.materials.append(None)
    assert material_inspect.summary(obj) == "displacement from Rock; not displaced: Glass, empty slots"
    props = bpy.context.scene.displaced_normals
    props.source = 'MATERIAL'
    props.width, props.height = 64, 32
    # (the scene fixture turns the twins off: the line says what a bake would do with them on)
    assert material_line(bpy.context) == ("Displacement from Rock; not displaced: Glass, empty slots; "
                                          "evaluated by Geometry Nodes", 'MATERIAL')
    image = t.node('ShaderNodeTexImage')
    image.image = bpy.data.images.new("Colours", 4, 4)  # (sRGB: no twin)
    t.link(image.outputs["Color"], t.nt.nodes["Displacement"].inputs["Scale"])
    assert material_line(bpy.context)[0].endswith(
        "evaluated by Cycles: 'Rock': Image Texture 'Image Texture': its image's colour space is sRGB, not Non-Color")
    # in the interface a material bakes modally, whichever evaluation runs
    monkeypatch.setattr(module, "no_event_loop", lambda context: False)
    assert not module.synchronous(bpy.context)
    t.nt.nodes.remove(image)
    assert not module.synchronous(bpy.context)
    monkeypatch.undo()
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    assert "Sphere_displaced_normal" in bpy.data.images
    bare = add_sphere(bpy, name="Bare")
    assert material_inspect.summary(bare) == "no material of this object has displacement"


def test_apply_to_material_keeps_the_displacement_and_warns(scene):
    bpy = scene
    obj = add_sphere(bpy)
    t = Tree(bpy, "Rock", obj)
    t.output_displacement(t.displacement(wave(t, t.coords("Object"))))
    if hasattr(t.material, "displacement_method"):
        t.material.displacement_method = 'DISPLACEMENT'
    outcome = bake(bpy, obj, source='MATERIAL', apply_material=True)
    assert t.output.inputs["Displacement"].is_linked
    assert any("'Rock' keeps its own displacement" in w and "both the displacement and the map" in w
               for w in outcome.warnings), outcome.warnings


def test_apply_the_displacement_map_replaces_the_materials_and_a_bake_reading_its_own_map_is_refused(scene):
    """Apply to Material with the displacement map links the baked map into the Material Output's
    Displacement in place of the material's own (whose nodes stay) and says so; the same bake then
    reads the image it would write: refused in one line before any work, nothing changed. A bake
    that reads the map but writes others is not refused."""
    bpy = scene
    from displaced_normals.core.errors import BakeError
    from displaced_normals.operators.bridge import material as M
    obj = add_sphere(bpy)
    t = Tree(bpy, "Rock", obj)
    own = t.displacement(wave(t, t.coords("Object"))).node
    t.output_displacement(own.outputs[0])
    nodes = {n.name for n in t.nt.nodes}
    outcome = bake(bpy, obj, source='MATERIAL', apply_material=True, maps=("displaced_normal", "displacement"))
    assert outcome.warnings == [
        f"the baked displacement map replaces the displacement of 'Rock' (its node '{own.name}', left in the tree "
        "unlinked from the Material Output)", M.SUBDIVISION_WARNING]
    assert t.output.inputs["Displacement"].links[0].from_node.name == M.DISPLACEMENT_NODE
    assert nodes <= {n.name for n in t.nt.nodes} and own.inputs["Height"].is_linked
    before = user_state(bpy)
    pixels = image_rgb(bpy.data.images["Sphere_displacement"]).copy()
    message = (r"^the displacement of 'Rock' \(node 'Displaced Normals Displacement Texture'\) reads the image "
               r"'Sphere_displacement', which this bake writes: a map cannot be baked from itself; link the "
               r"material's own displacement into its Material Output again, or rename the image$")
    for maps in (("displacement",), "ALL"):
        with pytest.raises(BakeError, match=message):
            bake(bpy, obj, source='MATERIAL', apply_material=True, maps=maps)
        assert user_state(bpy) == before
        assert np.array_equal(image_rgb(bpy.data.images["Sphere_displacement"]), pixels)
    # a bake that writes other maps reads the displacement map as any image
    outcome = bake(bpy, obj, source='MATERIAL', maps=("displaced_normal", "height"))
    assert np.abs(outcome.result.maps["height"]).max() > 0.005


def test_a_bake_reading_its_own_map_inside_a_node_group_is_refused(scene):
    """The image read inside a shader node group, through a reroute: the height map's image."""
    bpy = scene
    from displaced_normals.core.errors import BakeError
    obj = add_sphere(bpy)
    bake(bpy, obj, expression="0.01 * sin(9 * u)", maps=("height",))
    group = bpy.data.node_groups.new("Read", 'ShaderNodeTree')
    group.interface.new_socket("Height", in_out='OUTPUT', socket_type='NodeSocketFloat')
    tex = group.nodes.new('ShaderNodeTexImage')
    tex.image = bpy.data.images["Sphere_height"]
    reroute = group.nodes.new('NodeReroute')
    group.links.new(tex.outputs["Color"], reroute.inputs[0])
    group.links.new(reroute.outputs[0], group.nodes.new('NodeGroupOutput').inputs[0])
    t = Tree(bpy, "Grouped", obj)
    node = t.node('ShaderNodeGroup')
    node.node_tree = group
    t.output_displacement(t.displacement(node.outputs[0]))
    before = user_state(bpy)
    with pytest.raises(BakeError, match=r"^the displacement of 'Grouped' \(node 'Image Texture'\) reads the image "
                                        r"'Sphere_height', which this bake writes"):
        bake(bpy, obj, source='MATERIAL', maps=("displaced_normal", "height"))
    assert user_state(bpy) == before
    assert bake(bpy, obj, source='MATERIAL').result.covered > 0  # the displaced normal map alone: baked


@pytest.mark.parametrize("method", ['SMOOTH', 'PAPER'])
def test_cycles_bakes_with_no_other_thread_of_the_bake_alive(scene, monkeypatch, method):
    """Every Cycles bake of a material bake runs with no thread of ours beside it, with the
    settings that start the pipeline's helper thread (baked Adjacent Faces margins, the paper
    method, two threads): on Blender 4.2 and 4.5 the bake operator segfaulted (1 bake in 219)
    when that thread, building the seams' ghosts, held and let go the GIL meanwhile."""
    import threading

    from displaced_normals.operators.bridge import material_eval
    bpy = scene
    obj = add_sphere(bpy)
    t = Tree(bpy, "Rock", obj)
    t.output_displacement(t.displacement(wave(t, t.coords("Object"))))
    before = set(threading.enumerate())
    others = []
    original = material_eval.run_bake

    def run_bake():
        others.append([th.name for th in threading.enumerate() if th not in before])
        original()
    monkeypatch.setattr(material_eval, "run_bake", run_bake)
    bake(bpy, obj, source='MATERIAL', method=method, margin=16, margin_type='ADJACENT_FACES', threads=2)
    assert others and not any(others), others


def test_bake_script_material(scene, tmp_path):
    bpy = scene
    obj = add_sphere(bpy)
    t = Tree(bpy, "Rock", obj)
    t.output_displacement(t.displacement(wave(t, t.coords("Object"))))
    add_sphere(bpy, name="Bare")
    blend = tmp_path / "m.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=True)

    def run(*args):
        p = subprocess.run([sys.executable, str(ROOT / "bake.py"), "--", "--blend", str(blend), *args],
                           capture_output=True, text=True, timeout=300)
        return p.returncode, p.stdout, p.stderr
    code, out, err = run("--object", "Sphere", "--material", "--size", "32", "--output", str(tmp_path / "m.exr"))
    assert code == 0, err
    assert (tmp_path / "m.exr").exists()
    code, out, err = run("--object", "Bare", "--material", "--size", "32")
    assert code == 2 and err.strip().startswith("error: no material of 'Bare' has displacement"), err
    code, out, err = run("--material", "--expr", "0")
    assert code == 2 and err.strip() == "error: give --expr or --material, not both"
    code, out, err = run("--material", "--node-group", "G")
    assert code == 2 and err.strip() == "error: give --node-group or --material, not both"


# ----------------------------------------------------------------------------- Blender's output

# what Blender 5.3 printed during one Cycles bake of a material whose image file is missing,
# standard output a terminal (CLOG colours its levels), and Blender 4.2's status lines
CAPTURED_5_3_TTY = (
    "00:02.639  cycles           | \x1b[1;33mWARNING\x1b[0m Image file /tmp/m/nowhere.png does not exist.\n"
    "00:02.648  cycles           | \x1b[1;31mERROR\x1b[0m Failed to load 1 image files\n"
    "Info: Baking map saved to internal image, save it externally or pack it\n")
CAPTURED_4_2 = (
    "Fra:1 Mem:11.29M (Peak 12.14M) | Time:499463:35:26.54 | Mem:0.00M, Peak:0.00M | .dnb_tmp_material_scene "
    "| Synchronizing object | .dnb_tmp_material_object\n"
    "Fra:1 Mem:11.35M (Peak 12.14M) | Time:499463:35:26.54 | Mem:0.00M, Peak:0.00M | .dnb_tmp_material_scene "
    "| Initializing\n"
    "Info: Baking map saved to internal image, save it externally or pack it\n")
MISSING_IMAGE_WARNINGS = [
    "Cycles warned while evaluating the materials' displacement: Image file {} does not exist.",
    "Cycles reported an error while evaluating the materials' displacement: Failed to load 1 image files"]


def test_what_blender_printed_is_sorted():
    """Reports and log records of the info level, and status lines, are dropped; warnings and
    errors kept once per line printed; anything else passes (on text Blender printed)."""
    from displaced_normals.operators.bridge.blender_output import Note, sort_output
    passed, notes = sort_output(CAPTURED_5_3_TTY)
    assert passed == [] and notes == [Note("warning", "Cycles", "Image file /tmp/m/nowhere.png does not exist."),
                                      Note("error", "Cycles", "Failed to load 1 image files")]
    assert sort_output(CAPTURED_4_2) == ([], [])
    # a record's further lines (its source location), reports of each kind, and other lines
    text = ("00:01.000  blend            | Read blend: \"/x.blend\"\n"
            "01:02:03.004  image.io         | ERROR could not read\n"
            "                               | image_io.cc:12 read_file\n"
            "Warning: Modifier is disabled\nInvalid Input Error: bad value\nDebug: detail\n"
            "my handler | says hello\nFra:1 Mem:1M\nplain line\n")
    passed, notes = sort_output(text)
    assert passed == ["my handler | says hello", "plain line"]
    assert notes == [Note("error", "Blender", "could not read"), Note("warning", "Blender", "Modifier is disabled"),
                     Note("error", "Blender", "bad value")]


def _missing_image_material(bpy, obj, path):
    t = Tree(bpy, "Painted", obj)
    image = bpy.data.images.new("gone", 4, 4)
    image.source = 'FILE'
    image.filepath = str(path)
    tex = t.node('ShaderNodeTexImage', image=image)
    t.output_displacement(t.displacement(t.math('MULTIPLY', tex.outputs[0], 0.02)))
    return t.material


def test_a_missing_image_is_one_warning_each_and_nothing_is_printed(scene, tmp_path, monkeypatch, capfd):
    """Cycles 5.x logs a missing image file at every Cycles bake of the evaluation (three here:
    the calibration and two chunks); each distinct line becomes one warning of the bake, and
    nothing of Cycles' reaches the terminal. Cycles 4.x logs nothing of it."""
    bpy = scene
    obj = add_sphere(bpy)
    missing = tmp_path / "nowhere.png"
    _missing_image_material(bpy, obj, missing)
    from displaced_normals.operators.bridge import material_eval
    calls = []
    run = material_eval.run_bake

    def counted():
        calls.append(1)
        run()
    monkeypatch.setattr(material_eval, "run_bake", counted)
    capfd.readouterr()
    outcome = bake(bpy, obj, source='MATERIAL', width=64, height=64)
    printed = capfd.readouterr()
    assert len(calls) >= 3
    expected = [w.format(missing) for w in MISSING_IMAGE_WARNINGS] if bpy.app.version >= (5, 0, 0) else []
    assert outcome.warnings == expected
    assert printed.out == "" and printed.err == "", printed


def test_blender_reports_in_the_evaluation_become_warnings_once(scene, monkeypatch, capfd):
    """A warning report printed during the Cycles bakes (by an operator called there) is one
    warning of the bake however many bakes print it; a handler's own print passes through."""
    bpy = scene
    from displaced_normals.operators.bridge import material_eval

    class Warn(bpy.types.Operator):
        bl_idname = "dnb_test.warn"
        bl_label = "Warn"

        def execute(self, context):
            self.report({'WARNING'}, "the texture is half loaded")
            return {'FINISHED'}

    def handler(*args):
        print("handler sees the bake")
    obj = add_sphere(bpy)
    t = Tree(bpy, "Rock", obj)
    t.output_displacement(t.displacement(wave(t, t.coords("Object"))))
    run = material_eval.run_bake
    calls = []

    def warning_bake():
        calls.append(1)
        run()
        bpy.ops.dnb_test.warn()
        handler()
    bpy.utils.register_class(Warn)
    try:
        monkeypatch.setattr(material_eval, "run_bake", warning_bake)
        capfd.readouterr()
        outcome = bake(bpy, obj, source='MATERIAL')
    finally:
        bpy.utils.unregister_class(Warn)
    printed = capfd.readouterr()
    assert outcome.warnings == ["Blender warned while evaluating the materials' displacement: "
                                "the texture is half loaded"]
    assert printed.out == "handler sees the bake\n" * len(calls) and len(calls) >= 2, printed
    assert printed.err == ""


def test_a_failed_cycles_bake_is_one_error_and_prints_nothing(scene, monkeypatch, capfd):
    bpy = scene
    from displaced_normals.core.errors import BakeError
    from displaced_normals.operators.bridge import material_eval
    obj = add_sphere(bpy)
    t = Tree(bpy, "Rock", obj)
    t.output_displacement(t.displacement(wave(t, t.coords("Object"))))
    monkeypatch.setattr(material_eval, "run_bake", lambda: bpy.ops.object.bake(
        type='EMIT', margin=0, uv_layer="no such map", target='IMAGE_TEXTURES', save_mode='INTERNAL'))
    capfd.readouterr()
    with pytest.raises(BakeError, match=r"^Cycles could not evaluate the materials' displacement: "
                                        r"No UV layer named \"no such map\" found"):
        bake(bpy, obj, source='MATERIAL')
    printed = capfd.readouterr()
    assert printed.out == "" and printed.err == "", printed


def test_the_capture_is_undone_on_an_interruption(capfd):
    """Standard output (file descriptor 1 and sys.stdout) is as before after a KeyboardInterrupt;
    C's buffered output is taken too; lines not Blender's pass through in order."""
    import ctypes
    import os

    from displaced_normals.operators.bridge.blender_output import capture
    libc = ctypes.CDLL(None)
    stream, fd = sys.stdout, os.fstat(1)
    with pytest.raises(KeyboardInterrupt), capture() as printed:
        print("first")
        libc.printf(b"Fra:1 Mem:10.50M (Peak 10.50M) | Initializing\n")
        libc.printf(b"from C\n")
        os.write(1, b"00:00.769  cycles           | WARNING careful\nInfo: Baking map saved\n")
        print("last")
        raise KeyboardInterrupt
    assert sys.stdout is stream
    assert (os.fstat(1).st_ino, os.fstat(1).st_dev) == (fd.st_ino, fd.st_dev)
    print("after")
    assert capfd.readouterr().out == "first\nfrom C\nlast\nafter\n"
    assert [n.message for n in printed.notes] == ["careful"]


def test_a_ctrl_c_while_the_capture_is_undone_comes_after(monkeypatch, capfd):
    """A Ctrl+C arriving while standard output is being put back waits until it is back."""
    import os
    import signal
    import threading

    from displaced_normals.operators.bridge import blender_output
    stream, fd = sys.stdout, os.fstat(1)
    flush = blender_output._c_flush
    calls = []
    # Python's own Ctrl+C, not held back, whatever the process started with (a shell's
    # background job ignores SIGINT); only this thread's flushes counted
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)

    def interrupted_flush():
        if threading.current_thread() is threading.main_thread():
            calls.append(1)
            if len(calls) == 2:  # the flush after the block
                signal.raise_signal(signal.SIGINT)
        flush()
    monkeypatch.setattr(blender_output, "_c_flush", interrupted_flush)
    try:
        with pytest.raises(KeyboardInterrupt), blender_output.capture():
            os.write(1, b"inside\n")
    finally:
        signal.signal(signal.SIGINT, previous)
    assert len(calls) == 2
    assert sys.stdout is stream
    assert (os.fstat(1).st_ino, os.fstat(1).st_dev) == (fd.st_ino, fd.st_dev)
    print("after")
    assert capfd.readouterr().out == "after\n"


def _run_on_a_terminal(args):
    """``bake.py -- args`` with standard output a terminal (Blender's log then has colours);
    returns (exit status, stdout, stderr)."""
    import os
    import pty
    leader, follower = pty.openpty()
    proc = subprocess.Popen([sys.executable, str(ROOT / "bake.py"), "--", *args], stdout=follower,
                            stderr=subprocess.PIPE)
    os.close(follower)
    out = b""
    while True:
        try:
            chunk = os.read(leader, 65536)
        except OSError:  # the terminal's other end closed
            break
        if not chunk:
            break
        out += chunk
    os.close(leader)
    err = proc.stderr.read()
    proc.wait(timeout=300)
    return proc.returncode, out.decode().replace("\r\n", "\n"), err.decode()


def _untimed(text):
    """stdout's lines without Blender's log timestamps."""
    import re
    return [re.sub(r"^(?:\d+:)?\d\d:\d\d\.\d{3}\s+", "", line) for line in text.splitlines()]


def test_bake_script_material_prints_only_its_own_lines(scene, tmp_path):
    """``bake.py --material``: none of Cycles' reports (one "Info: Baking map saved..." per
    Cycles bake), log records or status lines on stdout, which has the lines of an expression
    bake (with --quiet: what Blender prints starting and loading the --blend file); the missing
    image's warnings on stderr, once each, also when stdout is a terminal."""
    bpy = scene
    obj = add_sphere(bpy)
    t = Tree(bpy, "Rock", obj)
    t.output_displacement(t.displacement(wave(t, t.coords("Object"))))
    missing = tmp_path / "nowhere.png"
    _missing_image_material(bpy, add_sphere(bpy, name="Painted"), missing)
    blend = tmp_path / "m.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=True)
    common = ("--blend", str(blend), "--size", "64", "--object")
    printed = {}
    for quiet in ((), ("--quiet",)):
        for name, source in (("Sphere", ("--material",)), ("Sphere", ("--expr", "0.01 * Px")),
                             ("Painted", ("--material",))):
            code, out, err = bake_py(*common, name, *source, *quiet, "--output", str(tmp_path / "m.exr"))
            assert code == 0, err
            printed[name, source[0], bool(quiet)] = out, err
    quiet_lines, err = printed["Sphere", "--material", True]
    assert err == "" and _untimed(quiet_lines) == _untimed(printed["Sphere", "--expr", True][0]), quiet_lines
    assert quiet_lines.splitlines()[-1].endswith(f'Read blend: "{blend}"'), quiet_lines
    out, err = printed["Sphere", "--material", False]
    assert err == ""

    def shape(text):  # each line's first word (the figures differ), but the evaluation's line
        return [line.split()[0] if line.split() else "" for line in _untimed(text)
                if not line.startswith("  displacement: ")]
    assert shape(out) == shape(printed["Sphere", "--expr", False][0]), out
    # the summary says which evaluation ran: the Rock's twins (compiled: operators/bridge/node_twin.py),
    # the Painted's image by Cycles
    assert "  displacement: materials by their Geometry Nodes twins, compiled" in out.splitlines(), out
    assert any(line.startswith("  displacement: materials by Cycles ('Painted': Image Texture")
               for line in printed["Painted", "--material", False][0].splitlines())
    assert not any(w in out for w in ("Info:", "Baking map", "Fra:", "cycles")), out
    expected = [w.format(missing) for w in MISSING_IMAGE_WARNINGS] if bpy.app.version >= (5, 0, 0) else []
    for quiet in (False, True):
        out, err = printed["Painted", "--material", quiet]
        assert err.splitlines() == [f"warning: {w}" for w in expected], err
        assert shape(out) == shape(printed["Sphere", "--material", quiet][0]), out
    code, out, err = _run_on_a_terminal((*common, "Painted", "--material", "--quiet", "--output",
                                         str(tmp_path / "p.exr")))
    assert code == 0 and _untimed(out) == _untimed(quiet_lines), out
    assert err.splitlines() == [f"warning: {w}" for w in expected], err
