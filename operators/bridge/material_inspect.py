"""What a material's displacement is made of, read from its node tree (no Cycles, no bake):
the panel's summary line, and the refusals and needs of ``material_eval``'s source.

The displacement of a material is the vector that reaches the Displacement socket of the
Material Output Cycles uses (the active output whose target is Cycles or All; see
:func:`cycles_output`); a material without such a link has none (:func:`displacement_link`).
:func:`check_material` walks every node that feeds the socket (through reroutes, muted nodes
and node groups) and collects what they read of the mesh (:class:`Needs`: UV maps, tangents,
attributes, colours, Generated coordinates).

Values that depend on more than the point are refused before baking, with the node that
asks for them: Pointiness, True Normal, Backfacing, Random Per Island, Parametric and
Incoming (Geometry), Ambient Occlusion, Bevel, Wireframe, Light Path, Layer Weight,
Fresnel, Camera Data, Bump, scripts, Environment and Sky textures, Object Info's Random,
the Camera, Window and Reflection coordinates, Attribute nodes of the Object, Instancer
and View Layer kinds, and Generated coordinates (also a texture's default vector) on an
object whose modifiers or shape keys deform the mesh away from its undeformed shape.
"""

from dataclasses import dataclass, field

from ...core.errors import BakeError

# textures whose unlinked Vector input reads the Generated coordinates (White Noise's reads its
# own value: tests/blender/test_material_twin.py)
_PROCEDURAL = {'ShaderNodeTexNoise', 'ShaderNodeTexVoronoi', 'ShaderNodeTexWave', 'ShaderNodeTexMagic',
               'ShaderNodeTexGradient', 'ShaderNodeTexChecker', 'ShaderNodeTexBrick',
               'ShaderNodeTexMusgrave', 'ShaderNodeTexGabor'}
# modifiers after which the Generated coordinates (the undeformed mesh) still are the
# evaluated positions: they only build, cut or renormal the surface
_SHAPE_KEEPING = {'SUBSURF', 'TRIANGULATE', 'EDGE_SPLIT', 'WEIGHTED_NORMAL', 'NORMAL_EDIT', 'UV_PROJECT',
                  'UV_WARP', 'MIRROR', 'DATA_TRANSFER', 'MULTIRES'}

# node type -> why its value at a point cannot be reproduced (any output)
_REFUSED_NODES = {
    'ShaderNodeAmbientOcclusion': "Ambient Occlusion traces rays around the surface",
    'ShaderNodeBevel': "Bevel traces rays around the surface",
    'ShaderNodeWireframe': "Wireframe depends on the mesh's edges",
    'ShaderNodeLightPath': "Light Path depends on the ray being rendered",
    'ShaderNodeLayerWeight': "Layer Weight depends on the view direction",
    'ShaderNodeFresnel': "Fresnel depends on the view direction",
    'ShaderNodeCameraData': "Camera Data depends on the camera",
    'ShaderNodeBump': "Bump takes derivatives over the rendered surface",
    'ShaderNodeScript': "script (OSL) nodes need the OSL shading system",
    'ShaderNodeTexEnvironment': "Environment Texture depends on the view direction",
    'ShaderNodeTexSky': "Sky Texture depends on the view direction",
    'ShaderNodeLightFalloff': "Light Falloff only applies to lights",
    'ShaderNodeTexIES': "IES Texture only applies to lights",
}
# (node type, output name) -> why
_REFUSED_OUTPUTS = {
    ('ShaderNodeNewGeometry', "Pointiness"): "Pointiness depends on the mesh around the point",
    ('ShaderNodeNewGeometry', "True Normal"): "True Normal is the normal of the rendered facet",
    ('ShaderNodeNewGeometry', "Backfacing"): "Backfacing depends on the view direction",
    ('ShaderNodeNewGeometry', "Random Per Island"): "Random Per Island depends on the mesh's islands",
    ('ShaderNodeNewGeometry', "Parametric"): "Parametric depends on the rendered triangle",
    ('ShaderNodeNewGeometry', "Incoming"): "Incoming depends on the view direction",
    ('ShaderNodeObjectInfo', "Random"): "Object Info's Random depends on the object's name",
    ('ShaderNodeTexCoord', "Camera"): "Camera coordinates depend on the camera",
    ('ShaderNodeTexCoord', "Window"): "Window coordinates depend on the camera",
    ('ShaderNodeTexCoord', "Reflection"): "Reflection coordinates depend on the view direction",
}


class MaterialError(BakeError, ValueError):
    """A material cannot give its displacement at a point, or the object has none."""


def cycles_output(tree):
    """The Material Output node Cycles renders with: the active one among those whose target
    is All or Cycles (the first of them when none is active), or None."""
    outputs = [n for n in tree.nodes if n.bl_idname == 'ShaderNodeOutputMaterial'
               and n.target in ('ALL', 'CYCLES')]
    return next((n for n in outputs if n.is_active_output), outputs[0] if outputs else None)


def _live_links(socket):
    return [link for link in socket.links if link.is_valid and not link.is_muted]


def displacement_link(material):
    """The link into the Displacement socket of the material's Cycles output, or None when
    the material has no displacement."""
    if material is None or material.node_tree is None:
        return None
    output = cycles_output(material.node_tree)
    if output is None or output.mute:
        return None
    links = _live_links(output.inputs["Displacement"])
    return links[0] if links else None


def slot_materials(obj):
    """[(slot index, material or None, has displacement)] of ``obj``'s material slots."""
    return [(i, slot.material, displacement_link(slot.material) is not None)
            for i, slot in enumerate(obj.material_slots)]


def summary(obj):
    """One line for the panel: the materials found, and those without displacement."""
    if obj is None or obj.type != 'MESH':
        return "no mesh selected"
    slots = slot_materials(obj)
    with_disp = list(dict.fromkeys(m.name for _, m, d in slots if d))
    without = list(dict.fromkeys(m.name for _, m, d in slots if m is not None and not d))
    empty = any(m is None for _, m, _ in slots)
    if not with_disp:
        return "no material of this object has displacement"
    text = "displacement from " + ", ".join(with_disp)
    if without or empty:
        rest = without + (["empty slots"] if empty else [])
        text += "; not displaced: " + ", ".join(rest)
    return text


@dataclass
class Needs:
    """What the displacement of a set of materials reads of the mesh."""

    uv_maps: set = field(default_factory=set)        # names; "" is the default (render) UV map
    tangents: set = field(default_factory=set)       # UV map names whose tangents are read
    attributes: set = field(default_factory=set)     # generic attribute names
    colors: set = field(default_factory=set)         # colour attribute names; "" the default
    generated: list = field(default_factory=list)    # nodes reading Generated coordinates


def _upstream(socket):
    """Every (node, output socket) whose value reaches the input ``socket``, through
    reroutes, muted nodes and node groups (each group entered with the path of group nodes
    that leads to it). Yields also (node, None) for the nodes reached, with their unlinked
    inputs left for the caller."""
    stack = [(socket, ())]
    seen = set()
    while stack:
        sock, path = stack.pop()
        for link in _live_links(sock):
            node, out = link.from_node, link.from_socket
            key = (node.as_pointer(), out.identifier, tuple(n.as_pointer() for n in path))
            if key in seen:
                continue
            seen.add(key)
            if node.bl_idname == 'NodeReroute':
                stack.append((node.inputs[0], path))
            elif node.mute:
                for internal in node.internal_links:
                    if internal.to_socket == out:
                        stack.append((internal.from_socket, path))
            elif node.bl_idname == 'ShaderNodeGroup':
                tree = node.node_tree
                group_out = None if tree is None else next(
                    (n for n in tree.nodes if n.bl_idname == 'NodeGroupOutput' and n.is_active_output),
                    next((n for n in tree.nodes if n.bl_idname == 'NodeGroupOutput'), None))
                if group_out is not None:
                    inner = next((s for s in group_out.inputs if s.identifier == out.identifier), None)
                    if inner is not None:
                        stack.append((inner, path + (node,)))
            elif node.bl_idname == 'NodeGroupInput':
                if path:
                    parent = path[-1]
                    outer = next((s for s in parent.inputs if s.identifier == out.identifier), None)
                    if outer is not None:
                        stack.append((outer, path[:-1]))
            else:
                yield node, out
                for inp in node.inputs:
                    if inp.enabled:
                        stack.append((inp, path))


def _where(material, node):
    return f"'{material.name}' (node '{node.name}')"


def _deformers(obj):
    """Names of what moves ``obj``'s evaluated mesh away from its undeformed shape."""
    # the bake reads the mesh as the viewport evaluates it
    names = [m.name for m in obj.modifiers if m.show_viewport and m.type not in _SHAPE_KEEPING]
    keys = obj.data.shape_keys if obj.type == 'MESH' else None
    if keys is not None and len(keys.key_blocks) > 1:
        names.append("shape keys")
    return names


def check_material(material, obj, needs):
    """Refuse a material whose displacement Cycles cannot give at a point; add what it reads
    to ``needs``."""
    link = displacement_link(material)
    root = link.to_socket
    for node, out in _upstream(root):
        kind = node.bl_idname
        why = _REFUSED_NODES.get(kind) or _REFUSED_OUTPUTS.get((kind, out.name))
        if why:
            raise MaterialError(f"the displacement of {_where(material, node)} cannot be baked: {why}; "
                                "remove it from the displacement or bake the value into an image first")
        if kind == 'ShaderNodeAttribute':
            if node.attribute_type != 'GEOMETRY':
                raise MaterialError(
                    f"the displacement of {_where(material, node)} cannot be baked: an Attribute node of "
                    f"type {node.attribute_type.replace('_', ' ').title()} reads data outside the mesh; "
                    "use a Geometry attribute")
            needs.attributes.add(node.attribute_name)
        elif kind == 'ShaderNodeVertexColor':
            needs.colors.add(node.layer_name)
        elif kind == 'ShaderNodeUVMap':
            needs.uv_maps.add(node.uv_map)
        elif kind == 'ShaderNodeTexCoord' and out.name == "UV":
            needs.uv_maps.add("")
        elif kind == 'ShaderNodeTexCoord' and out.name == "Generated":
            needs.generated.append((material, node))
        elif kind == 'ShaderNodeNewGeometry' and out.name == "Tangent":
            needs.tangents.add("")
        elif kind == 'ShaderNodeTangent':
            if node.direction_type == 'UV_MAP':
                needs.tangents.add(node.uv_map)
            else:
                needs.generated.append((material, node))
        elif kind == 'ShaderNodeNormalMap' and node.space == 'TANGENT':
            needs.tangents.add(node.uv_map)
        elif kind == 'ShaderNodeVectorDisplacement' and node.space == 'TANGENT':
            needs.tangents.add("")
        elif kind == 'ShaderNodeVectorTransform' and 'CAMERA' in (node.convert_from, node.convert_to):
            raise MaterialError(f"the displacement of {_where(material, node)} cannot be baked: a Vector "
                                "Transform to or from Camera space depends on the camera")
        if "Vector" in node.inputs and not node.inputs["Vector"].is_linked:
            if kind in _PROCEDURAL:
                needs.generated.append((material, node))
            elif kind == 'ShaderNodeTexImage':
                needs.uv_maps.add("")
    if needs.generated:
        deformers = _deformers(obj)
        if deformers:
            mat, node = needs.generated[0]
            raise MaterialError(
                f"the displacement of {_where(mat, node)} reads Generated coordinates (the undeformed "
                f"mesh), which {', '.join(repr(d) for d in deformers[:3])} of '{obj.name}' "
                "deform(s): use Object coordinates, or apply the modifier")
    return needs


def check_not_reading(displaced, image_names):
    """Refuse a bake whose materials' displacement (``displaced``: [(slot index, material)])
    reads, through an Image Texture, one of the images the bake writes (``image_names``): the
    map would be baked from itself (as after Apply to Material wired it into the material)."""
    names = set(image_names)
    for material in dict.fromkeys(m for _, m in displaced):
        link = displacement_link(material)
        for node, _ in _upstream(link.to_socket):
            if node.bl_idname == 'ShaderNodeTexImage' and node.image is not None and node.image.name in names:
                raise MaterialError(
                    f"the displacement of {_where(material, node)} reads the image '{node.image.name}', which this "
                    "bake writes: a map cannot be baked from itself; link the material's own displacement into its "
                    "Material Output again, or rename the image")
