"""The materials' Geometry Nodes twins (operators/bridge/material_twin.py) against Cycles' own
evaluation of the same materials (operators/bridge/material_eval.py with the twins off), node
type by node type and mode by mode, at the same points: every mode this Blender offers (the
enum items read from its own node types), the Texture Coordinate outputs, Mapping, node groups;
and the nodes without a twin left to Cycles.

Each case is one material slot of one object, its node's every output summed (weighted) into a
Vector Displacement node in Object space (midlevel 0, scale 1): the offset is the value itself.
All cases are evaluated in one Cycles bake.
"""

import numpy as np
import pytest

from helpers import NodeTree, add_sphere, enable_cycles

# float32 evaluation on both sides, by Blender's own implementation of each node
TOLERANCE = 2e-4
# cases with jumps (cells, steps, hashes): points within a float32 rounding of a jump may fall
# on either side; at least this share agrees
JUMP_SHARE = 0.97
POINTS_PER_CASE = 48


def _items(bl_idname, prop):
    import bpy
    return [item.identifier for item in getattr(bpy.types, bl_idname).bl_rna.properties[prop].enum_items]


def _has(bl_idname, prop=None):
    import bpy
    cls = getattr(bpy.types, bl_idname, None)
    return cls is not None and (prop is None or prop in cls.bl_rna.properties)


def _enabled(node, name):
    """The node's enabled input ``name``, or None (a disabled one is not found by name on 5.x)."""
    return next((s for s in node.inputs if s.name == name and s.enabled), None)


class Case:
    """A material slot whose displacement is ``build(t)``'s vector."""

    def __init__(self, name, build, jumps=False, constant=False):
        self.name, self.build, self.jumps, self.constant = name, build, jumps, constant


class T(NodeTree):
    """Node building on one material's tree."""

    def __init__(self, material):
        from displaced_normals.operators.bridge.compat import material_node_tree
        super().__init__(material_node_tree(material))
        self.out = next(n for n in self.nt.nodes if n.bl_idname == 'ShaderNodeOutputMaterial')
        self.tc = self.nt.nodes.new('ShaderNodeTexCoord')

    def vm(self, op, a, b=None, scale=None):
        n = self.node('ShaderNodeVectorMath', operation=op)
        for socket, value in ((n.inputs[0], a), (n.inputs[1], b)):
            if value is None:
                continue
            if isinstance(value, tuple):
                socket.default_value = value
            else:
                self.link(value, socket)
        if scale is not None:
            n.inputs["Scale"].default_value = scale
        return n.outputs["Vector"]

    @property
    def P(self):
        return self.tc.outputs["Object"]

    def set(self, socket, value):
        if isinstance(value, (int, float, tuple)):
            socket.default_value = value
        else:
            self.link(value, socket)

    def outputs(self, node):
        """The node's enabled outputs, weighted and summed as one vector."""
        total = None
        for i, out in enumerate([o for o in node.outputs if o.enabled]):
            term = self.vm('SCALE', out, scale=1.0 / (1 + 0.7 * i))
            total = term if total is None else self.vm('ADD', total, term)
        return total


def _texture(kind, props, vector=True, w=True, quantize=False, jumps=False, constant=False, reach=1.0):
    def build(t):
        n = t.node(kind, **props)
        if vector and "Vector" in n.inputs:
            v = t.vm('MULTIPLY', t.P, (1.3 * reach, 1.1 * reach, 0.9 * reach))
            t.link(t.vm('FLOOR', t.vm('SCALE', v, scale=4.0)) if quantize else v, n.inputs["Vector"])
        if w and "W" in n.inputs and n.inputs["W"].enabled:
            x = t.xyz(t.P)[0]
            t.link(t.math('FLOOR', t.math('MULTIPLY', x, 4.0)) if quantize else t.math('MULTIPLY', x, 0.7),
                   n.inputs["W"])
        return t.outputs(n)
    name = kind.replace("ShaderNodeTex", "") + "".join(f" {v}" for v in props.values()) + \
        ("" if vector else " generated")
    return Case(name, build, jumps, constant=constant)


def texture_cases():
    cases = []
    noise_types = _items('ShaderNodeTexNoise', 'noise_type') if _has('ShaderNodeTexNoise', 'noise_type') else [None]
    for dims in _items('ShaderNodeTexNoise', 'noise_dimensions'):
        for kind in noise_types:
            props = {"noise_dimensions": dims, **({"noise_type": kind} if kind else {})}
            cases.append(_texture('ShaderNodeTexNoise', props))
    cases.append(_texture('ShaderNodeTexNoise', {"normalize": False}))
    cases.append(_texture('ShaderNodeTexNoise', {}, vector=False))
    for dims in _items('ShaderNodeTexVoronoi', 'voronoi_dimensions'):
        for feature in _items('ShaderNodeTexVoronoi', 'feature'):
            cases.append(_texture('ShaderNodeTexVoronoi', {"voronoi_dimensions": dims, "feature": feature},
                                  jumps=True))
    for distance in _items('ShaderNodeTexVoronoi', 'distance'):
        cases.append(_texture('ShaderNodeTexVoronoi', {"distance": distance}, jumps=True))
    cases.append(_texture('ShaderNodeTexVoronoi', {}, vector=False, jumps=True))
    for wave in _items('ShaderNodeTexWave', 'wave_type'):
        directions = 'bands_direction' if wave == 'BANDS' else 'rings_direction'
        for direction in _items('ShaderNodeTexWave', directions):
            for profile in _items('ShaderNodeTexWave', 'wave_profile'):
                cases.append(_texture('ShaderNodeTexWave', {"wave_type": wave, directions: direction,
                                                            "wave_profile": profile}, jumps=profile == 'SAW'))
    cases.append(_texture('ShaderNodeTexWave', {}, vector=False))
    for depth in (2, 5):
        cases.append(_texture('ShaderNodeTexMagic', {"turbulence_depth": depth}))
    cases.append(_texture('ShaderNodeTexMagic', {}, vector=False))
    for gradient in _items('ShaderNodeTexGradient', 'gradient_type'):
        # (within the unit ball: the spherical gradient is 0 outside it)
        cases.append(_texture('ShaderNodeTexGradient', {"gradient_type": gradient}, reach=0.6))
    cases.append(_texture('ShaderNodeTexGradient', {}, vector=False))
    for kind in ('ShaderNodeTexChecker', 'ShaderNodeTexBrick'):
        cases.append(_texture(kind, {}, jumps=True))
        cases.append(_texture(kind, {}, vector=False, jumps=True))
    for dims in _items('ShaderNodeTexWhiteNoise', 'noise_dimensions'):
        cases.append(_texture('ShaderNodeTexWhiteNoise', {"noise_dimensions": dims}, quantize=True, jumps=True))
    # White Noise's unlinked Vector is its own value (0), not Generated as the others': one value
    cases.append(_texture('ShaderNodeTexWhiteNoise', {}, vector=False, w=False, constant=True))
    if _has('ShaderNodeTexGabor'):
        for gabor in _items('ShaderNodeTexGabor', 'gabor_type'):
            cases.append(_texture('ShaderNodeTexGabor', {"gabor_type": gabor}))
        cases.append(_texture('ShaderNodeTexGabor', {}, vector=False))
    return cases


def _height_image(name, float_buffer, alpha_mode='STRAIGHT', colorspace="Non-Color", seed=4):
    """A 17 x 13 image of random pixels (alpha too), in ``colorspace``."""
    import bpy
    image = bpy.data.images.new(name, 17, 13, alpha=True, float_buffer=float_buffer)
    image.colorspace_settings.name = colorspace
    image.alpha_mode = alpha_mode
    image.pixels.foreach_set(np.random.default_rng(seed).random(17 * 13 * 4).astype(np.float32))
    return image


def image_cases():
    """Image Textures of float and byte Non-Color images: every interpolation but Smart, every
    extension, the Vector linked (partly beyond the image: the extensions differ there) or the
    UV; and the alpha modes but None."""
    cases = []
    images = {}

    def build(t, key, interpolation, extension, linked):
        if key not in images:
            images[key] = _height_image(f"Height {key[0]} {key[1]}", key[0] == "float", key[1])
        n = t.node('ShaderNodeTexImage', interpolation=interpolation, extension=extension)
        n.image = images[key]
        if linked:
            t.link(t.vm('ADD', t.vm('MULTIPLY', t.P, (0.7, 0.6, 1.0)), (0.5, 0.5, 0.0)), n.inputs["Vector"])
        return t.outputs(n)
    for kind in ("float", "byte"):
        for interpolation in (i for i in _items('ShaderNodeTexImage', 'interpolation') if i != 'Smart'):
            for extension in _items('ShaderNodeTexImage', 'extension'):
                if (interpolation, extension) == ('Closest', 'CLIP'):
                    continue  # (left to Cycles: UNTWINNED)
                for linked in (True, False):
                    # (Closest steps between pixels; Clip cuts at the image's edge)
                    cases.append(Case(f"Image {kind} {interpolation} {extension} {linked}",
                                      lambda t, a=(kind, 'STRAIGHT'), b=interpolation, c=extension, d=linked:
                                      build(t, a, b, c, d), jumps=interpolation == 'Closest' or extension == 'CLIP'))
    for mode in ('PREMUL', 'CHANNEL_PACKED'):
        cases.append(Case(f"Image float {mode}", lambda t, mode=mode: build(t, ("float", mode), 'Linear', 'REPEAT',
                                                                             True)))
    return cases


_MATH_JUMPS = {'FLOOR', 'CEIL', 'ROUND', 'TRUNC', 'MODULO', 'FLOORED_MODULO', 'WRAP', 'SNAP', 'COMPARE',
               'LESS_THAN', 'GREATER_THAN', 'SIGN', 'FRACT', 'PINGPONG'}


_POLES = {'DIVIDE', 'MODULO', 'FLOORED_MODULO', 'SNAP', 'WRAP', 'POWER', 'PINGPONG'}


def math_cases():
    cases = []
    for op in _items('ShaderNodeMath', 'operation'):
        def build(t, op=op):
            x, y, z = t.xyz(t.P)
            n = t.node('ShaderNodeMath', operation=op)
            if op == 'COMPARE':  # equal within an epsilon: about half the points
                t.link(x, n.inputs[0])
                t.link(y, n.inputs[1])
                n.inputs[2].default_value = 0.5
                return t.outputs(n)
            # arguments off the operations' poles (a divisor near 0, the tangent near its
            # asymptotes), where the points' float32 roundings (about 1e-7) would be all the
            # difference; elsewhere across the domains' edges (the safe operations' 0 for a
            # negative square root or logarithm)
            t.link(t.math('MULTIPLY', x, 1.2 if op == 'TANGENT' else 3.0), n.inputs[0])
            t.link(t.math('ADD', t.math('MULTIPLY', y, 2.0), 2.5 if op in _POLES else 0.25), n.inputs[1])
            t.link(t.math('ADD', z, 0.5), n.inputs[2])
            return t.outputs(n)
        cases.append(Case(f"Math {op}", build, op in _MATH_JUMPS))

    def clamped(t):
        n = t.node('ShaderNodeMath', operation='MULTIPLY', use_clamp=True)
        t.link(t.xyz(t.P)[0], n.inputs[0])
        n.inputs[1].default_value = 3.0
        return t.outputs(n)
    cases.append(Case("Math clamped", clamped))
    for op in _items('ShaderNodeVectorMath', 'operation'):
        def build(t, op=op):
            n = t.node('ShaderNodeVectorMath', operation=op)
            # the tangent's argument off its poles; divisors and wrap's range (second minus third)
            # not near 0:
            # there the points' float32 roundings (about 1e-7) would be all the difference
            t.link(t.vm('SCALE', t.P, scale=0.7 if op == 'TANGENT' else 2.0), n.inputs[0])
            offset = {'WRAP': (1.1, 1.2, 1.3), 'DIVIDE': (0.6, 0.7, 0.8), 'MODULO': (0.6, 0.7, 0.8),
                      'SNAP': (0.6, 0.7, 0.8)}.get(op, (0.1, -0.2, 0.3))
            t.link(t.vm('ADD', t.tc.outputs["Generated"], offset), n.inputs[1])
            t.link(t.vm('ADD', t.vm('SCALE', t.tc.outputs["Normal"], scale=0.2) if op == 'WRAP'
                        else t.tc.outputs["Normal"], (-0.5, -0.5, -0.5) if op == 'WRAP' else (0.5, 0.5, 0.5)),
                   n.inputs[2])
            if n.inputs[3].enabled:
                t.link(t.math('ADD', t.xyz(t.P)[2], 1.5), n.inputs[3])
            return t.outputs(n)
        cases.append(Case(f"Vector Math {op}", build,
                          op in {'FLOOR', 'CEIL', 'MODULO', 'FRACTION', 'SNAP', 'WRAP', 'SIGN'}))
    return cases


def converter_cases():
    cases = []
    for data in _items('ShaderNodeMapRange', 'data_type'):
        for interpolation in _items('ShaderNodeMapRange', 'interpolation_type'):
            for clamp in (False, True):
                def build(t, data=data, interpolation=interpolation, clamp=clamp):
                    n = t.node('ShaderNodeMapRange', data_type=data, interpolation_type=interpolation, clamp=clamp)
                    value = n.inputs["Vector" if data == 'FLOAT_VECTOR' else "Value"]
                    t.link(t.vm('SCALE', t.P, scale=1.5) if data == 'FLOAT_VECTOR' else
                           t.math('MULTIPLY', t.xyz(t.P)[0], 1.5), value)
                    for socket in n.inputs:
                        if socket.enabled and socket.name in ("To Min", "To Max", "Steps"):
                            v = {"To Min": -1.0, "To Max": 2.0, "Steps": 4.0}[socket.name]
                            socket.default_value = (v, v * 0.5, v * 0.25) if data == 'FLOAT_VECTOR' else v
                    return t.outputs(n)
                cases.append(Case(f"Map Range {data} {interpolation} {clamp}", build, interpolation == 'STEPPED'))
    for kind in _items('ShaderNodeClamp', 'clamp_type'):
        def build(t, kind=kind):
            n = t.node('ShaderNodeClamp', clamp_type=kind)
            t.link(t.math('MULTIPLY', t.xyz(t.P)[0], 3.0), n.inputs["Value"])
            # Range also swaps a minimum above the maximum
            low, high = (-0.5, 0.7) if kind == 'MINMAX' else (0.7, -0.5)
            n.inputs["Min"].default_value, n.inputs["Max"].default_value = low, high
            return t.outputs(n)
        cases.append(Case(f"Clamp {kind}", build))
    for data in ('FLOAT', 'VECTOR', 'RGBA'):  # a shader's (ROTATION is Geometry Nodes')
        blends = _items('ShaderNodeMix', 'blend_type') if data == 'RGBA' else [None]
        modes = _items('ShaderNodeMix', 'factor_mode') if data == 'VECTOR' else [None]
        for blend in blends:
            for mode in modes:
                for clamp in ((False, True) if data == 'RGBA' and blend in (None, 'MIX', 'ADD', 'BURN') else (False,)):
                    def build(t, data=data, blend=blend, mode=mode, clamp=clamp):
                        props = {"data_type": data, **({"blend_type": blend, "clamp_result": clamp} if blend else {}),
                                 **({"factor_mode": mode} if mode else {})}
                        n = t.node('ShaderNodeMix', **props)
                        ins = [s for s in n.inputs if s.enabled]
                        factor, a, b = ins[0], ins[1], ins[2]
                        x, y, z = t.xyz(t.P)
                        t.link(t.vm('MULTIPLY', t.P, (0.6, 0.4, 0.8)) if factor.type == 'VECTOR'
                               else t.math('ADD', t.math('MULTIPLY', y, 0.6), 0.5), factor)
                        t.link(t.tc.outputs["Generated"], a)
                        t.link(t.vm('ADD', t.vm('SCALE', t.P, scale=0.5), (0.5, 0.5, 0.5)) if a.type != 'VALUE'
                               else t.math('ADD', x, 0.3), b)
                        return t.outputs(n)
                    cases.append(Case(f"Mix {data} {blend or ''} {mode or ''} {clamp}", build))
    return cases


def other_cases():
    cases = []

    def xyz(t):
        x, y, z = t.xyz(t.P)
        c = t.node('ShaderNodeCombineXYZ')
        t.link(z, c.inputs[0])
        t.link(t.math('MULTIPLY', x, 2.0), c.inputs[1])
        t.link(y, c.inputs[2])
        return c.outputs[0]
    cases.append(Case("Separate and Combine XYZ", xyz))
    for mode in _items('ShaderNodeSeparateColor', 'mode'):
        def colour(t, mode=mode):
            s = t.node('ShaderNodeSeparateColor', mode=mode)
            t.link(t.tc.outputs["Generated"], s.inputs[0])
            c = t.node('ShaderNodeCombineColor', mode=mode)
            t.link(s.outputs[1], c.inputs[0])
            t.link(t.math('MULTIPLY', s.outputs[0], 0.5), c.inputs[1])
            t.link(s.outputs[2], c.inputs[2])
            return t.vm('ADD', t.outputs(s), c.outputs[0])
        cases.append(Case(f"Separate and Combine Color {mode}", colour))
    for kind in _items('ShaderNodeVectorRotate', 'rotation_type'):
        for invert in (False, True):
            def rotate(t, kind=kind, invert=invert):
                n = t.node('ShaderNodeVectorRotate', rotation_type=kind, invert=invert)
                t.link(t.P, n.inputs["Vector"])
                for name, v in (("Center", (0.1, 0.2, 0.3)), ("Axis", (1.0, 2.0, 3.0)),
                                ("Rotation", (0.3, -0.7, 0.5))):
                    if _enabled(n, name):
                        _enabled(n, name).default_value = v
                if _enabled(n, "Angle"):
                    t.link(t.math('MULTIPLY', t.xyz(t.P)[0], 2.0), _enabled(n, "Angle"))
                return t.outputs(n)
            cases.append(Case(f"Vector Rotate {kind} {invert}", rotate))

    def value(t):
        n = t.node('ShaderNodeValue')
        n.outputs[0].default_value = 0.37
        return t.vm('MULTIPLY', t.P, n.outputs[0])
    cases.append(Case("Value", value))
    for kind in _items('ShaderNodeMapping', 'vector_type'):
        def mapping(t, kind=kind):
            n = t.node('ShaderNodeMapping', vector_type=kind)
            t.link(t.P, n.inputs["Vector"])
            for name, v in (("Location", (0.1, -0.2, 0.3)), ("Rotation", (0.4, 0.5, -0.6)),
                            ("Scale", (1.5, 0.5, 2.0))):
                if _enabled(n, name):
                    _enabled(n, name).default_value = v
            if _enabled(n, "Location"):
                t.link(t.vm('SCALE', t.tc.outputs["Normal"], scale=0.2), _enabled(n, "Location"))
            return t.outputs(n)
        cases.append(Case(f"Mapping {kind}", mapping))
    for name in ("Object", "Generated", "Normal", "UV"):
        cases.append(Case(f"Texture Coordinate {name}", lambda t, name=name: t.tc.outputs[name]))

    def uv_map(t):
        n = t.node('ShaderNodeUVMap')
        return t.vm('SCALE', n.outputs[0], scale=0.5)
    cases.append(Case("UV Map", uv_map))

    def group(t):
        import bpy
        g = bpy.data.node_groups.new("Twin group", 'ShaderNodeTree')
        g.interface.new_socket("In", in_out='INPUT', socket_type='NodeSocketVector')
        g.interface.new_socket("Out", in_out='OUTPUT', socket_type='NodeSocketVector')
        gin, gout = g.nodes.new('NodeGroupInput'), g.nodes.new('NodeGroupOutput')
        noise = g.nodes.new('ShaderNodeTexNoise')
        reroute = g.nodes.new('NodeReroute')
        g.links.new(gin.outputs[0], reroute.inputs[0])
        g.links.new(reroute.outputs[0], noise.inputs["Vector"])
        muted = g.nodes.new('ShaderNodeVectorMath')
        muted.operation, muted.mute = 'SCALE', True
        g.links.new(noise.outputs["Color"], muted.inputs[0])
        g.links.new(muted.outputs[0], gout.inputs[0])
        node = t.node('ShaderNodeGroup')
        node.node_tree = g
        t.link(t.P, node.inputs[0])
        return node.outputs[0]
    cases.append(Case("Group, reroute, muted node", group))
    return cases


def all_cases():
    """The cases of the nodes that have twins in this Blender (material_twin._SINCE)."""
    import bpy

    from displaced_normals.operators.bridge.material_twin import _SINCE
    cases = texture_cases() + image_cases() + math_cases() + converter_cases() + other_cases()
    left = [kind for kind, version in _SINCE.items() if bpy.app.version < version]
    words = {'ShaderNodeTexGradient': "Gradient"}
    return [c for c in cases if not any(c.name.startswith(words[kind]) for kind in left)]


@pytest.fixture
def cases_object(bpy):
    """A sphere with one material slot per case (faces dealt round the slots)."""
    enable_cycles(bpy)
    obj = add_sphere(bpy, segments=64, rings=32)
    cases = all_cases()
    for case in cases:
        material = bpy.data.materials.new(case.name)
        t = T(material)
        d = t.node('ShaderNodeVectorDisplacement', space='OBJECT')
        d.inputs["Midlevel"].default_value, d.inputs["Scale"].default_value = 0.0, 1.0
        t.link(case.build(t), d.inputs["Vector"])
        t.link(d.outputs[0], t.out.inputs["Displacement"])
        obj.data.materials.append(material)
    mesh = obj.data
    mesh.polygons.foreach_set("material_index", (np.arange(len(mesh.polygons)) % len(cases)).astype(np.int32))
    mesh.update()
    return obj, cases


def _points(bpy, obj, source, per_slot, seed=3):
    """Random points on the faces of every slot (the bake's SurfacePoints)."""
    from displaced_normals.core.displacement import SurfacePoints
    from displaced_normals.operators.bridge.material_eval import MATERIAL_KEY
    from displaced_normals.operators.bridge.mesh_data import extract_soup
    soup, _ = extract_soup(obj, bpy.context.evaluated_depsgraph_get(), need_tangents=False,
                           extra=source.corner_data)
    rng = np.random.default_rng(seed)
    slot = np.rint(soup.attributes[MATERIAL_KEY][:, 0, 0]).astype(int)
    tri = np.concatenate([rng.choice(np.flatnonzero(slot == s), per_slot) for s in range(len(obj.material_slots))])
    bary = rng.dirichlet((2.0, 2.0, 2.0), tri.size)
    position = np.einsum("kj,kjc->kc", bary, soup.positions[tri].astype(np.float64))
    normal = np.einsum("kj,kjc->kc", bary, soup.normals[tri].astype(np.float64))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    uv = np.einsum("kj,kjc->kc", bary, soup.uvs[tri].astype(np.float64))
    return SurfacePoints(triangle=tri, barycentric=bary, position=position, normal=normal, uv=uv, soup=soup), tri.size


def _evaluate(bpy, obj, twins, monkeypatch):
    from displaced_normals.operators.bridge import material_eval
    monkeypatch.setattr(material_eval, "TWINS", twins)
    source = material_eval.MaterialDisplacement(obj)
    assert source.by_twins == twins, source.twin_reason
    points, _ = _points(bpy, obj, source, POINTS_PER_CASE)
    source.prepare()
    try:
        return source(points)
    finally:
        source.release()


def test_every_node_and_mode_matches_cycles(bpy, cases_object, monkeypatch):
    obj, cases = cases_object
    before = {name: len(getattr(bpy.data, name)) for name in ("node_groups", "objects", "meshes", "scenes",
                                                               "images", "materials")}
    twin = _evaluate(bpy, obj, True, monkeypatch)
    cycles = _evaluate(bpy, obj, False, monkeypatch)
    assert before == {name: len(getattr(bpy.data, name)) for name in before}
    failures = []
    for i, case in enumerate(cases):
        a, b = (v[i * POINTS_PER_CASE:(i + 1) * POINTS_PER_CASE] for v in (twin, cycles))
        both_nan = np.isnan(a) & np.isnan(b)
        error = np.where(both_nan, 0.0, np.abs(a - b) / np.maximum(1.0, np.abs(b)))
        within = (np.nan_to_num(error, nan=np.inf) <= TOLERANCE).all(axis=1)
        share = within.mean()
        varied = np.ptp(np.nan_to_num(b), axis=0).max()
        if share < (JUMP_SHARE if case.jumps else 1.0):
            failures.append(f"{case.name}: {share:.3f} within, largest error {np.nanmax(error):.3g}")
        # the case is a real one: its value changes over the surface (or is the constant it must be)
        if (varied == 0) != case.constant:
            failures.append(f"{case.name}: {'constant' if varied == 0 else 'varies'} {b[0]}")
    print(f"\n{len(cases)} cases, {len(failures)} failing")
    assert not failures, "\n".join(failures)


def _single(bpy, build):
    obj = add_sphere(bpy)
    material = bpy.data.materials.new("Untwinned")
    t = T(material)
    t.link(build(t), t.out.inputs["Displacement"])
    obj.data.materials.append(material)
    return obj


def _vector_displacement(t, vector, space='OBJECT'):
    d = t.node('ShaderNodeVectorDisplacement', space=space)
    t.link(vector, d.inputs["Vector"])
    return d.outputs[0]


def _displacement(t, height, space='OBJECT'):
    d = t.node('ShaderNodeDisplacement', space=space)
    t.link(height, d.inputs["Height"])
    return d.outputs[0]


def _image(t, colorspace="sRGB", alpha_mode='STRAIGHT', **props):
    n = t.node('ShaderNodeTexImage', **props)
    n.image = _height_image("Twinless", False, alpha_mode, colorspace)
    return n.outputs["Color"]


def _textured(t):
    n = t.node('ShaderNodeTexNoise')
    n.texture_mapping.scale = (2.0, 1.0, 1.0)
    return n.outputs["Fac"]


def _on_object(t):
    import bpy
    t.tc.object = bpy.data.objects["Sphere"]
    return t.tc.outputs["Object"]


UNTWINNED = [
    ("image in sRGB", lambda t: _displacement(t, _image(t)), "its image's colour space is sRGB, not Non-Color"),
    ("image of alpha None", lambda t: _displacement(t, _image(t, "Non-Color", 'NONE')), "alpha mode is None"),
    ("image of Box projection", lambda t: _displacement(t, _image(t, "Non-Color", projection='BOX')),
     "Box projection"),
    ("image of Smart interpolation", lambda t: _displacement(t, _image(t, "Non-Color", interpolation='Smart')),
     "Smart interpolation"),
    ("image Closest and Clip", lambda t: _displacement(t, _image(t, "Non-Color", interpolation='Closest',
                                                                 extension='CLIP')), "Closest interpolation with Clip"),
    ("image node without image", lambda t: _displacement(t, t.node('ShaderNodeTexImage').outputs["Color"]),
     "has no image"),
    ("attribute", lambda t: _displacement(t, t.node('ShaderNodeAttribute', attribute_name="x").outputs["Fac"]),
     "Attribute 'Attribute' has no Geometry Nodes twin"),
    ("geometry", lambda t: _vector_displacement(t, t.node('ShaderNodeNewGeometry').outputs["Position"]),
     "Geometry 'Geometry' has no Geometry Nodes twin"),
    ("world", lambda t: _displacement(t, t.xyz(t.P)[0], 'WORLD'), "is in World space"),
    ("tangent", lambda t: _vector_displacement(t, t.P, 'TANGENT'), "is in Tangent space"),
    ("normal linked", lambda t: _link_normal(t), "has its Normal linked"),
    ("a world-space vector", lambda t: t.node("ShaderNodeCombineXYZ").outputs[0], "goes through Combine XYZ"),
    ("normalized", lambda t: t.vm('NORMALIZE', _displacement(t, t.xyz(t.P)[0])), "goes through Vector Math"),
    ("texture mapping", lambda t: _displacement(t, _textured(t)), "has its own texture mapping"),
    ("color ramp", lambda t: _displacement(t, _ramp(t, 'RGB', 'LINEAR')), "Color Ramp 'Color Ramp' has no"),
    ("float curve", lambda t: _displacement(t, _curve(t)), "Float Curve 'Float Curve' has no"),
    ("gradient before 5.3", lambda t: _displacement(t, _gradient(t)), "Gradient Texture"),
    ("object coordinates of an object", lambda t: _vector_displacement(t, _on_object(t)), "Object output"),
]


def _gradient(t):
    import bpy
    if bpy.app.version >= (5, 3, 0):
        pytest.skip("the Gradient Texture has a twin from Blender 5.3")
    return t.node('ShaderNodeTexGradient').outputs["Fac"]


def _ramp(t, mode, interpolation):
    n = t.node('ShaderNodeValToRGB')
    n.color_ramp.color_mode, n.color_ramp.interpolation = mode, interpolation
    t.link(t.xyz(t.P)[0], n.inputs["Fac"])
    return n.outputs["Color"]


def _curve(t):
    n = t.node('ShaderNodeFloatCurve')
    t.link(t.xyz(t.P)[0], n.inputs["Value"])
    return n.outputs[0]


def _link_normal(t):
    d = t.node('ShaderNodeDisplacement', space='OBJECT')
    t.link(t.xyz(t.P)[0], d.inputs["Height"])
    t.link(t.tc.outputs["Normal"], d.inputs["Normal"])
    return d.outputs[0]


@pytest.mark.parametrize("name, build, reason", UNTWINNED, ids=[u[0] for u in UNTWINNED])
def test_nodes_without_a_twin_are_left_to_cycles(bpy, monkeypatch, name, build, reason):
    enable_cycles(bpy)
    obj = _single(bpy, build)
    from displaced_normals.operators.bridge import material_eval
    source = material_eval.MaterialDisplacement(obj)
    assert not source.by_twins and source.exclusive
    assert reason in source.twin_reason, source.twin_reason
    assert source.twin_reason.startswith("'Untwinned': ")


def test_a_setting_the_twin_cannot_take_leaves_the_material_to_cycles(bpy, monkeypatch):
    """A setting found only in building the twin (its copy refused): the bake evaluates the
    material by Cycles after all, says so, and leaves nothing of the twin behind."""
    from displaced_normals.operators.bridge import material_eval, material_twin
    enable_cycles(bpy)
    obj = _single(bpy, lambda t: _displacement(t, t.node('ShaderNodeTexNoise').outputs["Fac"]))
    source = material_eval.MaterialDisplacement(obj)
    assert source.by_twins and not source.exclusive

    def refused(node, new):
        raise material_twin.Untranslatable(f"{node.bl_label} '{node.name}': its setting 'x' has no twin")
    monkeypatch.setattr(material_twin, "_copy_properties", refused)
    groups = len(bpy.data.node_groups)
    points, _ = _points(bpy, obj, source, 16)
    source.prepare()
    try:
        assert not source.by_twins and source.exclusive
        assert "Noise Texture 'Noise Texture': its setting 'x' has no twin" in source.evaluation
        assert np.isfinite(source(points)).all()
    finally:
        source.release()
    assert len(bpy.data.node_groups) == groups
