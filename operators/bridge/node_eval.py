"""Displacement from a Geometry Nodes group, evaluated by Blender on the texels.

The contract: a Geometry Nodes group with any of the Vector inputs ``Position``, ``Normal``
and ``UV`` (the texel's undisplaced object-space position, unit shading normal, and UV with
z = 0) and one output, ``Height`` (Float, along the normal) or ``Offset`` (Vector, object
space). Other inputs keep their defaults.

For each chunk of texels the values go into a throw-away point mesh (one vertex per texel,
at the texel's position, the normal and UV as attributes); a throw-away wrapper group feeds
them to the user's group and stores its output as an attribute, which is read back with
``foreach_get``. Every temporary data-block is removed afterwards, also when evaluation fails.
"""

import bpy
import numpy as np

from ...core.errors import BakeError

INPUTS = {"Position": 'NodeSocketVector', "Normal": 'NodeSocketVector', "UV": 'NodeSocketVector'}
OUTPUTS = {"Height": 'NodeSocketFloat', "Offset": 'NodeSocketVector'}
_PREFIX = ".dnb_tmp"
_NORMAL = "dnb_normal"
_UV = "dnb_uv"
_OUT = "dnb_out"
_TYPE_WORDS = {"NodeSocketFloat": "Float", "NodeSocketVector": "Vector", "NodeSocketInt": "Integer",
               "NodeSocketColor": "Color", "NodeSocketBool": "Boolean", "NodeSocketGeometry": "Geometry",
               "NodeSocketRotation": "Rotation", "NodeSocketMatrix": "Matrix", "NodeSocketString": "String"}


class NodeGroupError(BakeError, ValueError):
    """The node group does not fit the contract or cannot be evaluated."""


def _word(socket_type):
    return _TYPE_WORDS.get(socket_type, socket_type.replace("NodeSocket", ""))


def _sockets(group, in_out):
    return [item for item in group.interface.items_tree
            if item.item_type == 'SOCKET' and item.in_out == in_out]


def check_group(group, name=None):
    """Refuse a group that does not fit the contract; returns the output name."""
    if group is None:
        raise NodeGroupError(f"no node group named '{name}'" if name else
                             "no node group chosen: pick a Geometry Nodes group or use an expression")
    if group.bl_idname != 'GeometryNodeTree':
        kind = {"ShaderNodeTree": "shader", "CompositorNodeTree": "compositing",
                "TextureNodeTree": "texture"}.get(group.bl_idname, group.bl_idname)
        raise NodeGroupError(f"'{group.name}' is a {kind} node group: displacement needs a Geometry Nodes group")
    outputs = {s.name: s.socket_type for s in _sockets(group, 'OUTPUT')}
    found = [n for n in OUTPUTS if n in outputs]
    if not found:
        raise NodeGroupError(f"'{group.name}' needs an output named 'Height' (Float) or 'Offset' (Vector)")
    if len(found) > 1:
        raise NodeGroupError(f"'{group.name}' has both a 'Height' and an 'Offset' output: keep one")
    out = found[0]
    if outputs[out] != OUTPUTS[out]:
        raise NodeGroupError(f"the '{out}' output of '{group.name}' must be a {_word(OUTPUTS[out])} socket, "
                             f"not {_word(outputs[out])}")
    for s in _sockets(group, 'INPUT'):
        if s.name in INPUTS and s.socket_type != INPUTS[s.name]:
            raise NodeGroupError(f"the '{s.name}' input of '{group.name}' must be a Vector socket, "
                                 f"not {_word(s.socket_type)}")
    return out


def _used_inputs(group):
    """The contract's inputs the group reads: declared, and linked from one of its Group Input
    nodes (an input nothing reads is not filled in)."""
    declared = {s.name for s in _sockets(group, 'INPUT')} & set(INPUTS)
    used = set()
    for node in group.nodes:
        if node.bl_idname == 'NodeGroupInput':
            used |= {s.name for s in node.outputs if s.is_linked and s.name in declared}
    return used


def _build_wrapper(group, output, wanted):
    wrapper = bpy.data.node_groups.new(_PREFIX + "_wrapper", 'GeometryNodeTree')
    wrapper.interface.new_socket("Geometry", in_out='INPUT', socket_type='NodeSocketGeometry')
    wrapper.interface.new_socket("Geometry", in_out='OUTPUT', socket_type='NodeSocketGeometry')
    nodes, links = wrapper.nodes, wrapper.links
    gin = nodes.new('NodeGroupInput')
    gout = nodes.new('NodeGroupOutput')
    user = nodes.new('GeometryNodeGroup')
    user.node_tree = group
    if "Position" in wanted:
        links.new(nodes.new('GeometryNodeInputPosition').outputs[0], user.inputs["Position"])
    for name, attr in (("Normal", _NORMAL), ("UV", _UV)):
        if name in wanted:
            read = nodes.new('GeometryNodeInputNamedAttribute')
            read.data_type = 'FLOAT_VECTOR'
            read.inputs["Name"].default_value = attr
            links.new(read.outputs["Attribute"], user.inputs[name])
    store = nodes.new('GeometryNodeStoreNamedAttribute')
    store.data_type = 'FLOAT' if output == "Height" else 'FLOAT_VECTOR'
    store.domain = 'POINT'
    store.inputs["Name"].default_value = _OUT
    links.new(gin.outputs[0], store.inputs["Geometry"])
    links.new(user.outputs[output], store.inputs["Value"])
    links.new(store.outputs[0], gout.inputs[0])
    return wrapper


class NodeGroupDisplacement:
    """A displacement source (``core.displacement.Displacement``) evaluated by Blender.

    Not thread safe: the baker calls it from the thread that made it.
    """

    thread_safe = False

    def __init__(self, group):
        self.output = check_group(group)
        self.group = group
        self.kind = "height" if self.output == "Height" else "offset"
        self._wrapper = self._mesh = self._object = None
        self._collection = None
        self._inputs = set()

    @classmethod
    def from_name(cls, name):
        if not name:
            raise NodeGroupError("no node group chosen: pick a Geometry Nodes group or use an expression")
        group = bpy.data.node_groups.get(name)
        check_group(group, name)
        return cls(group)

    def prepare(self):
        """Make the temporary data-blocks (called once before baking)."""
        if self._object is not None:
            return
        try:
            self._inputs = _used_inputs(self.group)
            self._wrapper = _build_wrapper(self.group, self.output, self._inputs)
            self._mesh = bpy.data.meshes.new(_PREFIX + "_points")
            self._object = bpy.data.objects.new(_PREFIX + "_points", self._mesh)
            mod = self._object.modifiers.new("Displacement", 'NODES')
            mod.node_group = self._wrapper
            self._collection = bpy.context.scene.collection
            self._collection.objects.link(self._object)
        except BaseException:
            self.release()
            raise

    def release(self):
        """Remove every temporary data-block."""
        if self._object is not None:
            bpy.data.objects.remove(self._object)
        if self._mesh is not None:
            bpy.data.meshes.remove(self._mesh)
        if self._wrapper is not None:
            bpy.data.node_groups.remove(self._wrapper)
        self._object = self._mesh = self._wrapper = None

    def __call__(self, points):
        """Heights (k,) or offsets (k, 3) at a ``core.displacement.SurfacePoints`` record."""
        if self._object is None:
            self.prepare()
        positions, normals, u, v = points.position, points.normal, points.uv[:, 0], points.uv[:, 1]
        k = positions.shape[0]
        mesh = self._mesh
        mesh.clear_geometry()
        mesh.vertices.add(k)
        # the position attribute itself: MeshVertex.co goes through RNA vertex by vertex
        position = np.ascontiguousarray(positions, dtype=np.float32).ravel()
        mesh.attributes["position"].data.foreach_set("vector", position)
        if "Normal" in self._inputs:
            nattr = mesh.attributes.new(_NORMAL, 'FLOAT_VECTOR', 'POINT')
            nattr.data.foreach_set("vector", np.ascontiguousarray(normals, dtype=np.float32).ravel())
        if "UV" in self._inputs:
            uv = np.zeros((k, 3), dtype=np.float32)
            uv[:, 0], uv[:, 1] = u, v
            mesh.attributes.new(_UV, 'FLOAT_VECTOR', 'POINT').data.foreach_set("vector", uv.ravel())
        mesh.update()
        depsgraph = bpy.context.evaluated_depsgraph_get()
        depsgraph.update()
        evaluated = self._object.evaluated_get(depsgraph).data
        attr = evaluated.attributes.get(_OUT)
        if attr is None or len(attr.data) != k:
            raise NodeGroupError(f"the node group '{self.group.name}' failed to evaluate "
                                 "(open it in the Geometry Nodes editor to see its errors)")
        if self.output == "Height":
            out = np.empty(k, dtype=np.float32)
            attr.data.foreach_get("value", out)
        else:
            out = np.empty(k * 3, dtype=np.float32)
            attr.data.foreach_get("vector", out)
            out = out.reshape(k, 3)
        return out.astype(np.float64)


def new_displacement_group(name="Displacement"):
    """A starter group that fits the contract: a Noise Texture of Position into Height."""
    group = bpy.data.node_groups.new(name, 'GeometryNodeTree')
    for sname in ("Position", "Normal", "UV"):
        group.interface.new_socket(sname, in_out='INPUT', socket_type='NodeSocketVector')
    group.interface.new_socket("Height", in_out='OUTPUT', socket_type='NodeSocketFloat')
    strength = group.interface.new_socket("Strength", in_out='INPUT', socket_type='NodeSocketFloat')
    strength.default_value = 0.05
    nodes, links = group.nodes, group.links
    gin = nodes.new('NodeGroupInput')
    gin.location = (-500, 0)
    noise = nodes.new('ShaderNodeTexNoise')
    noise.location = (-250, 0)
    noise.inputs["Scale"].default_value = 8.0
    centre = nodes.new('ShaderNodeMath')
    centre.operation = 'SUBTRACT'
    centre.inputs[1].default_value = 0.5
    centre.location = (0, 0)
    mul = nodes.new('ShaderNodeMath')
    mul.operation = 'MULTIPLY'
    mul.location = (200, -40)
    gout = nodes.new('NodeGroupOutput')
    gout.location = (400, 0)
    links.new(gin.outputs["Position"], noise.inputs["Vector"])
    links.new(noise.outputs["Fac"], centre.inputs[0])
    links.new(centre.outputs[0], mul.inputs[0])
    links.new(gin.outputs["Strength"], mul.inputs[1])
    links.new(mul.outputs[0], gout.inputs["Height"])
    return group
