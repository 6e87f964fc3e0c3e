"""A material's displacement evaluated by Geometry Nodes instead of Cycles, where every node
under its Displacement socket has a twin there (the twin of the material).

Blender's procedural textures, math, vector and colour nodes are the same node types in a
Geometry Nodes tree (``TWINS``); the twin is a throw-away Geometry Nodes group built from the
material's nodes (properties and unlinked values copied;
reroutes, muted nodes and node groups followed as Cycles follows them), with the points'
inputs in for what Cycles reads of the shading point:

- Texture Coordinate: Object (no object chosen) is the position, Normal the object-space
  normal, UV the default UV map, Generated the position in the mesh's texture space
  ``(P - location) / (2 size) + 0.5``, as Cycles computes it (and a procedural texture's
  unlinked Vector reads Generated, as in Cycles, but White Noise's); UV Map of the default UV map;
- Mapping (no Geometry Nodes twin) as Vector Rotate and Vector Math nodes, by Cycles' formulas;
- Image Texture, flat, of a still image in the Non-Color space (height maps are data), as
  Geometry Nodes' Image Texture (its unlinked Vector the default UV map, as Cycles'), with its
  interpolation (Linear, Closest, Cubic) and extension;
- the Displacement node (Object space, its Normal unlinked): ``(Height - Midlevel) Scale N``,
  and the Vector Displacement node (Object space): ``(Vector - Midlevel) Scale``: object-space
  offsets, as the Cycles evaluation's.

Any other node (attributes, the Geometry node, images in a colour space, ...), another space, a texture's own
texture mapping, or a node this Blender cannot add to a Geometry Nodes tree leaves the
material to Cycles (:func:`why_not`). The tests prove each node type and mode against Cycles'
own evaluation (tests/blender/test_material_twin.py).
"""

import bpy

from .material_inspect import _live_links, displacement_link

_PREFIX = ".dnb_tmp_twin"

# node types that are the same in a Geometry Nodes tree (when this Blender has them)
TWINS = ('ShaderNodeTexNoise', 'ShaderNodeTexVoronoi', 'ShaderNodeTexWave', 'ShaderNodeTexMagic',
         'ShaderNodeTexGradient', 'ShaderNodeTexChecker', 'ShaderNodeTexBrick', 'ShaderNodeTexWhiteNoise',
         'ShaderNodeTexGabor', 'ShaderNodeMath', 'ShaderNodeVectorMath', 'ShaderNodeMapRange',
         'ShaderNodeClamp', 'ShaderNodeMix', 'ShaderNodeSeparateXYZ', 'ShaderNodeCombineXYZ',
         'ShaderNodeVectorRotate', 'ShaderNodeValue')
# not twins: the Color Ramp and the curves, which Cycles looks up in tables of 256 values (their
# values within 5e-3 of the exact ones, but their slopes not: at a linear ramp's corner the
# table's slope is off by all of its change over a 255th; a Voronoi-edge material through a
# ramp baked by the exact ramp differed from Cycles' by 12 degrees at the 99th percentile)
# twins that match Cycles only from a version on (tests/blender/test_material_twin.py): before
# Blender 5.3 the Geometry Nodes Gradient Texture did not clamp (Linear, Quadratic, Diagonal off
# by up to 1.8)
_SINCE = {'ShaderNodeTexGradient': (5, 3, 0)}
# the shader's colour nodes and their Geometry Nodes counterparts (the same modes)
_RENAMED = {'ShaderNodeSeparateColor': 'FunctionNodeSeparateColor',
            'ShaderNodeCombineColor': 'FunctionNodeCombineColor'}
# textures whose unlinked Vector reads the Generated coordinates in Cycles (White Noise's reads
# its own value, 0)
# an Image Texture's twin: still images in the Non-Color space (data, as height maps are; Cycles
# and Geometry Nodes convert the others' colours differently: sRGB images 0.29 apart), an alpha
# mode other than None (whose Color differs by up to 0.5), flat, these interpolations (Cycles'
# Smart picks between them by the view)
_STILL_IMAGES = ('FILE', 'GENERATED')
_IMAGE_INTERPOLATIONS = ('Linear', 'Closest', 'Cubic')
_GENERATED = {'ShaderNodeTexNoise', 'ShaderNodeTexVoronoi', 'ShaderNodeTexWave', 'ShaderNodeTexMagic',
              'ShaderNodeTexGradient', 'ShaderNodeTexChecker', 'ShaderNodeTexBrick', 'ShaderNodeTexGabor'}
# properties of a node that are not its function
_NOT_COPIED = {"rna_type", "name", "label", "location", "width", "height", "dimensions", "select", "hide",
               "mute", "parent", "color", "use_custom_color", "show_options", "show_preview", "show_texture",
               "bl_idname", "bl_label", "bl_description", "bl_icon", "bl_static_type", "bl_width_default",
               "bl_width_min", "bl_width_max", "bl_height_default", "bl_height_min", "bl_height_max",
               "inputs", "outputs", "internal_links", "type", "location_absolute", "warning_propagation",
               "color_tag"}


class Untranslatable(Exception):
    """The material's displacement has a node without a twin (its message says which)."""


def _available(bl_idname):
    return hasattr(bpy.types, bl_idname)


def why_not(material, default_uv):
    """None when the displacement of ``material`` has a Geometry Nodes twin, else why not."""
    try:
        _Twin(material, default_uv, None, build=False)
    except Untranslatable as reason:
        return str(reason)
    return None


def build(material, default_uv, texspace):
    """The twin of ``material``'s displacement: a new (temporary) Geometry Nodes group with the
    Vector inputs Position, Normal and UV and the Vector output Offset (object space).
    ``texspace``: the mesh's (location, size)."""
    return _Twin(material, default_uv, texspace, build=True).tree


def _identity_mapping(mapping):
    return (tuple(mapping.translation) == (0, 0, 0) and tuple(mapping.rotation) == (0, 0, 0)
            and tuple(mapping.scale) == (1, 1, 1) and not mapping.use_min and not mapping.use_max
            and mapping.vector_type == 'POINT' and mapping.mapping == 'FLAT'
            and (mapping.mapping_x, mapping.mapping_y, mapping.mapping_z) == ('X', 'Y', 'Z'))


class _Twin:
    def __init__(self, material, default_uv, texspace, build):
        self.build, self.default_uv, self.texspace = build, default_uv, texspace
        self.memo = {}
        self.tree = None
        link = displacement_link(material)
        if build:
            tree = self.tree = bpy.data.node_groups.new(_PREFIX, 'GeometryNodeTree')
            for name in ("Position", "Normal", "UV"):
                tree.interface.new_socket(name, in_out='INPUT', socket_type='NodeSocketVector')
            tree.interface.new_socket("Offset", in_out='OUTPUT', socket_type='NodeSocketVector')
            self.gin = tree.nodes.new('NodeGroupInput')
            self.gout = tree.nodes.new('NodeGroupOutput')
        try:
            offset = self._offset(link.to_socket)
            if build:
                tree.links.new(offset, self.gout.inputs["Offset"])
        except BaseException:
            if self.tree is not None:
                bpy.data.node_groups.remove(self.tree)
                self.tree = None
            raise

    # -- the shader tree, as Cycles follows it

    def _source(self, socket, path):
        """What feeds the input ``socket`` (inside the groups ``path``): ('link', node, output,
        path) of the node that computes it, ('value', socket) whose default value it is, or None
        (unlinked)."""
        links = _live_links(socket)
        if not links:
            return None
        node, out = links[0].from_node, links[0].from_socket
        if node.bl_idname == 'NodeReroute':
            return self._source(node.inputs[0], path) or ('value', node.inputs[0])
        if node.mute:
            inner = next((i.from_socket for i in node.internal_links if i.to_socket == out), None)
            if inner is None:
                raise Untranslatable(f"the muted node '{node.name}' passes no value on")
            return self._source(inner, path) or ('value', inner)
        if node.bl_idname == 'ShaderNodeGroup':
            tree = node.node_tree
            outputs = [] if tree is None else [n for n in tree.nodes if n.bl_idname == 'NodeGroupOutput']
            group_out = next((n for n in outputs if n.is_active_output), outputs[0] if outputs else None)
            inner = None if group_out is None else next(
                (s for s in group_out.inputs if s.identifier == out.identifier), None)
            if inner is None:
                raise Untranslatable(f"the group '{node.name}' has no output '{out.name}'")
            return self._source(inner, path + (node,)) or ('value', inner)
        if node.bl_idname == 'NodeGroupInput':
            if not path:
                raise Untranslatable("a Group Input node outside a group")
            parent = path[-1]
            outer = next((s for s in parent.inputs if s.identifier == out.identifier), None)
            if outer is None:
                raise Untranslatable(f"the group '{parent.name}' has no input '{out.name}'")
            return self._source(outer, path[:-1]) or ('value', outer)
        return ('link', node, out, path)

    def _value(self, socket, path, default=None):
        """The Geometry Nodes output socket for the value that reaches the shader input
        ``socket``, or None where it is the input's own value (copied by :meth:`_feed`)."""
        found = self._source(socket, path)
        if found is None or found[0] == 'value':
            return default() if (found is None and default is not None) else found
        _, node, out, inner_path = found
        return self._output(node, out, inner_path)

    def _feed(self, target, socket, path, default=None):
        """Link or set the Geometry Nodes input ``target`` as the shader input ``socket`` is."""
        value = self._value(socket, path, default)
        if not self.build:
            return
        if value is None:
            _copy_default(target, socket)
        elif isinstance(value, tuple):
            _copy_default(target, value[1])
        else:
            self.tree.links.new(value, target)

    # -- the nodes

    def _output(self, node, out, path):
        key = (node.as_pointer(), out.identifier, tuple(n.as_pointer() for n in path))
        if key not in self.memo:
            self.memo[key] = self._translate(node, out, path)
        return self.memo[key]

    def _new(self, bl_idname):
        return self.tree.nodes.new(bl_idname) if self.build else None

    def _input(self, name):
        return self.gin.outputs[name] if self.build else None

    def _translate(self, node, out, path):
        kind = node.bl_idname
        where = f"'{node.name}'"
        if kind == 'ShaderNodeTexCoord':
            if out.name == "Object" and node.object is None:
                return self._input("Position")
            if out.name == "Normal":
                return self._input("Normal")
            if out.name == "UV":
                return self._input("UV")
            if out.name == "Generated":
                return self._generated()
            raise Untranslatable(f"Texture Coordinate {where}'s {out.name} output")
        if kind == 'ShaderNodeUVMap':
            if node.uv_map in ("", self.default_uv) and not node.from_instancer:
                return self._input("UV")
            raise Untranslatable(f"UV Map {where} reads the UV map '{node.uv_map}'")
        if kind == 'ShaderNodeMapping':
            return self._mapping(node, path)
        if kind == 'ShaderNodeTexImage':
            return self._image(node, out, path)
        if kind in TWINS or kind in _RENAMED:
            twin = _RENAMED.get(kind, kind)
            if not _available(twin) or bpy.app.version < _SINCE.get(kind, (0, 0, 0)):
                raise Untranslatable(f"{node.bl_label} {where} has no Geometry Nodes twin in this Blender")
            mapping = getattr(node, "texture_mapping", None)
            if mapping is not None and not _identity_mapping(mapping):
                raise Untranslatable(f"{node.bl_label} {where} has its own texture mapping")
            return self._copy(node, out, path, twin)
        raise Untranslatable(f"{node.bl_label} {where} has no Geometry Nodes twin")

    def _image(self, node, out, path):
        """An Image Texture of a still image, flat, as Geometry Nodes' Image Texture (its unlinked
        Vector the UV, as Cycles' is)."""
        where = f"Image Texture '{node.name}'"
        image = node.image
        if image is None:
            raise Untranslatable(f"{where} has no image")
        if image.source not in _STILL_IMAGES:
            raise Untranslatable(f"{where}: its image is a {image.source.lower()} source")
        space = image.colorspace_settings
        if not getattr(space, "is_data", space.name == "Non-Color"):
            # (Cycles and Geometry Nodes convert other colour spaces differently)
            raise Untranslatable(f"{where}: its image's colour space is {space.name}, not Non-Color")
        if image.alpha_mode == 'NONE':
            raise Untranslatable(f"{where}: its image's alpha mode is None")
        if node.projection != 'FLAT':
            raise Untranslatable(f"{where}'s {node.projection.title()} projection")
        if node.interpolation not in _IMAGE_INTERPOLATIONS:
            raise Untranslatable(f"{where}'s {node.interpolation} interpolation")
        if node.interpolation == 'Closest' and node.extension == 'CLIP':
            # (the two cut at the image's edge differently: 6 % of the points of a case apart)
            raise Untranslatable(f"{where}'s Closest interpolation with Clip extension")
        mapping = getattr(node, "texture_mapping", None)
        if mapping is not None and not _identity_mapping(mapping):
            raise Untranslatable(f"{where} has its own texture mapping")
        new = self._new('GeometryNodeImageTexture')
        if self.build:
            try:
                new.interpolation, new.extension = node.interpolation, node.extension
            except (TypeError, ValueError):
                raise Untranslatable(f"{where}'s {node.extension.title()} extension has no twin") from None
            new.inputs["Image"].default_value = image
        vector = node.inputs["Vector"]
        self._feed(None if new is None else new.inputs["Vector"], vector, path, lambda: self._input("UV"))
        if not self.build:
            return None
        return new.outputs["Alpha" if out.name == "Alpha" else "Color"]

    def _copy(self, node, out, path, twin):
        new = self._new(twin)
        if self.build:
            _copy_properties(node, new)
        if node.bl_idname in _GENERATED:
            generated = self._generated
        elif node.bl_idname.startswith('ShaderNodeTex'):
            # Geometry Nodes would read the position into an unlinked Vector: its own value here
            vector = next((s for s in node.inputs if s.name == "Vector"), None)

            def generated(socket=vector):
                if not self.build:
                    return None
                holder = self.tree.nodes.new('FunctionNodeInputVector')
                holder.vector = tuple(socket.default_value)[:3]
                return holder.outputs[0]
        else:
            generated = None
        for socket in node.inputs:
            if not socket.enabled and not socket.is_linked:
                continue
            target = None
            if self.build:
                target = _matching(new.inputs, socket)
                if target is None:
                    raise Untranslatable(f"{node.bl_label} '{node.name}': its input '{socket.name}' has no twin")
            self._feed(target, socket, path, generated if socket.name == "Vector" else None)
        if not self.build:
            return None
        result = _matching(new.outputs, out)
        if result is None:
            raise Untranslatable(f"{node.bl_label} '{node.name}': its output '{out.name}' has no twin")
        return result

    def _generated(self):
        """The position in the mesh's texture space, as Cycles' Generated coordinates."""
        if not self.build:
            return None
        location, size = self.texspace
        factor = tuple(0.5 / s if s != 0 else 0.0 for s in size)
        offset = self._vector_math('SUBTRACT', self._input("Position"), tuple(location))
        scaled = self._vector_math('MULTIPLY', offset, factor)
        return self._vector_math('ADD', scaled, (0.5, 0.5, 0.5))

    def _vector_math(self, operation, a, b):
        if operation == 'SCALE_NEGATIVE':
            node = self.tree.nodes.new('ShaderNodeVectorMath')
            node.operation = 'SCALE'
            self.tree.links.new(a, node.inputs[0])
            node.inputs["Scale"].default_value = -1.0
            return node.outputs["Vector"]
        node = self.tree.nodes.new('ShaderNodeVectorMath')
        node.operation = operation
        for socket, value in zip(node.inputs[:2], (a, b)):
            if isinstance(value, tuple):
                socket.default_value = value
            else:
                self.tree.links.new(value, socket)
        return node.outputs["Vector"]

    def _mapping(self, node, path):
        """Cycles' Mapping node: Point ``R (v S) + L``, Texture ``R^T (v - L) / S``, Vector
        ``R (v S)``, Normal ``normalize(R (v / S))``, R the Euler XYZ rotation."""
        inputs = {s.name: s for s in node.inputs}
        kind = node.vector_type
        if not self.build:
            for name in ("Vector", "Location", "Rotation", "Scale"):
                if name in inputs and inputs[name].enabled:
                    self._value(inputs[name], path)
            return None
        nodes, links = self.tree.nodes, self.tree.links

        def value_of(name):
            """A Geometry Nodes socket giving the input ``name`` (linked or its own value)."""
            v = self._value(inputs[name], path)
            if v is not None and not isinstance(v, tuple):
                return v
            holder = nodes.new('FunctionNodeInputVector')
            holder.vector = tuple((inputs[name] if v is None else v[1]).default_value)
            return holder.outputs[0]

        def rotate(vector, invert):
            r = nodes.new('ShaderNodeVectorRotate')
            r.rotation_type = 'EULER_XYZ'
            r.invert = invert
            links.new(vector, r.inputs["Vector"])
            links.new(value_of("Rotation"), r.inputs["Rotation"])
            r.inputs["Center"].default_value = (0.0, 0.0, 0.0)
            return r.outputs[0]
        vector = value_of("Vector")
        if kind == 'TEXTURE':
            moved = self._vector_math('SUBTRACT', vector, value_of("Location"))
            return self._vector_math('DIVIDE', rotate(moved, True), value_of("Scale"))
        if kind == 'NORMAL':
            divided = self._vector_math('DIVIDE', vector, value_of("Scale"))
            normal = nodes.new('ShaderNodeVectorMath')
            normal.operation = 'NORMALIZE'
            links.new(rotate(divided, False), normal.inputs[0])
            return normal.outputs["Vector"]
        turned = rotate(self._vector_math('MULTIPLY', vector, value_of("Scale")), False)
        if kind == 'VECTOR':
            return turned
        return self._vector_math('ADD', turned, value_of("Location"))

    def _offset(self, root, path=()):
        """The object-space offset that reaches the shader input ``root`` on its way to the
        Material Output's Displacement socket (None: none). Cycles' Displacement nodes give
        world-space vectors, which the Cycles evaluation turns into object space: the twin gives
        their object-space offsets, and so only where the vectors between them and the socket
        are added, subtracted or scaled (which the turn commutes with)."""
        found = self._source(root, path)
        if found is None or (found[0] == 'value' and not any(found[1].default_value)):
            return None
        if found[0] != 'link':
            raise Untranslatable("the displacement is a constant vector (in world space)")
        _, node, out, path = found
        if node.bl_idname == 'ShaderNodeVectorMath' and node.operation in ('ADD', 'SUBTRACT', 'SCALE'):
            return self._offsets_combined(node, path)
        if node.bl_idname in ('ShaderNodeDisplacement', 'ShaderNodeVectorDisplacement'):
            return self._displacement_node(node, path)
        raise Untranslatable(f"the displacement goes through {node.bl_label} '{node.name}' (only Displacement "
                             "and Vector Displacement nodes, added, subtracted or scaled, have twins)")

    def _offsets_combined(self, node, path):
        """The offsets of a Vector Math node's Add, Subtract or Scale of offsets."""
        inputs = [s for s in node.inputs if s.enabled]
        a = self._offset(inputs[0], path)
        if node.operation == 'SCALE':
            if a is None or not self.build:
                self._value(node.inputs["Scale"], path)
                return a
            scaled = self.tree.nodes.new('ShaderNodeVectorMath')
            scaled.operation = 'SCALE'
            self.tree.links.new(a, scaled.inputs[0])
            self._feed(scaled.inputs["Scale"], node.inputs["Scale"], path)
            return scaled.outputs["Vector"]
        b = self._offset(inputs[1], path)
        if a is None or b is None or not self.build:
            if b is not None and node.operation == 'SUBTRACT' and self.build:
                return self._vector_math('SCALE_NEGATIVE', b, None)
            return a if a is not None else b
        return self._vector_math(node.operation, a, b)

    def _displacement_node(self, node, path):
        """The object-space offset of a Displacement or Vector Displacement node."""
        inputs = {s.name: s for s in node.inputs}
        if node.bl_idname == 'ShaderNodeDisplacement':
            if node.space != 'OBJECT':
                raise Untranslatable(f"the Displacement node '{node.name}' is in {node.space.title()} space")
            if self._source(inputs["Normal"], path) is not None:
                raise Untranslatable(f"the Displacement node '{node.name}' has its Normal linked")
            if not self.build:
                for name in ("Height", "Midlevel", "Scale"):
                    self._value(inputs[name], path)
                return None
            height = self._math('SUBTRACT', inputs["Height"], inputs["Midlevel"], path)
            amount = self._math('MULTIPLY', None, inputs["Scale"], path, first=height)
            scale = self.tree.nodes.new('ShaderNodeVectorMath')
            scale.operation = 'SCALE'
            self.tree.links.new(self._input("Normal"), scale.inputs[0])
            self.tree.links.new(amount, scale.inputs["Scale"])
            return scale.outputs["Vector"]
        if node.bl_idname == 'ShaderNodeVectorDisplacement':
            if node.space != 'OBJECT':
                raise Untranslatable(f"the Vector Displacement node '{node.name}' is in {node.space.title()} space")
            if not self.build:
                for name in ("Vector", "Midlevel", "Scale"):
                    self._value(inputs[name], path)
                return None
            vector = self.tree.nodes.new('ShaderNodeVectorMath')
            vector.operation = 'SUBTRACT'
            self._feed(vector.inputs[0], inputs["Vector"], path)
            mid = self._math('ADD', inputs["Midlevel"], None, path)
            self.tree.links.new(mid, vector.inputs[1])
            scale = self.tree.nodes.new('ShaderNodeVectorMath')
            scale.operation = 'SCALE'
            self.tree.links.new(vector.outputs["Vector"], scale.inputs[0])
            self._feed(scale.inputs["Scale"], inputs["Scale"], path)
            return scale.outputs["Vector"]

    def _math(self, operation, a, b, path, first=None):
        """A Math node of the shader inputs ``a`` and ``b`` (None: 0), or of ``first`` and ``b``."""
        node = self.tree.nodes.new('ShaderNodeMath')
        node.operation = operation
        node.inputs[0].default_value = node.inputs[1].default_value = 0.0
        if first is not None:
            self.tree.links.new(first, node.inputs[0])
        elif a is not None:
            self._feed(node.inputs[0], a, path)
        if b is not None:
            self._feed(node.inputs[1], b, path)
        return node.outputs[0]


def _matching(sockets, socket):
    """The socket of ``sockets`` with the identifier of ``socket`` (else the enabled one of its
    name and type), or None."""
    for s in sockets:
        if s.identifier == socket.identifier:
            return s
    return next((s for s in sockets if s.name == socket.name and s.type == socket.type and s.enabled), None)


def _copy_default(target, socket):
    if not hasattr(target, "default_value") or not hasattr(socket, "default_value"):
        return
    value = socket.default_value
    try:
        target.default_value = value
    except (TypeError, ValueError):
        # between sockets of other types (a colour into a vector, a float into a colour)
        values = list(value) if hasattr(value, "__len__") else [value]
        size = len(target.default_value) if hasattr(target.default_value, "__len__") else 1
        if size == 1:
            target.default_value = values[0]
        else:
            target.default_value = (values * size)[:size] if len(values) == 1 else values[:size]


def _copy_properties(node, new):
    for prop in node.bl_rna.properties:
        name = prop.identifier
        if name in _NOT_COPIED or prop.is_readonly or prop.type in ('POINTER', 'COLLECTION'):
            continue
        if not hasattr(new, name):
            continue
        try:
            setattr(new, name, getattr(node, name))
        except (AttributeError, TypeError, ValueError) as error:
            raise Untranslatable(f"{node.bl_label} '{node.name}': its setting '{name}' has no twin ({error})") from None
    if node.bl_idname == 'ShaderNodeValue':
        new.outputs[0].default_value = node.outputs[0].default_value
