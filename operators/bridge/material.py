""""Apply to Material": wire the baked map into the object's materials.

One map is wired, the first of :data:`APPLIED_MAPS` the bake made (:func:`applied_map`):

- the displacement map: Image Texture (the baked image, Non-Color) -> Vector Displacement (the
  bake's space, Midlevel 0, Scale 1) -> the Material Output's Displacement;
- else the height map: Image Texture -> Displacement (Object space, Midlevel 0, Scale 1) -> the
  Material Output's Displacement;
- else the displaced normal map: Image Texture -> Normal Map (the bake's space and UV map) ->
  the Normal input of the BSDF that feeds the material output.

The Image Texture reads the baked UV map through a UV Map node. A displacement map or height map
is true displacement: the material's displacement method becomes Displacement (Both stays Both),
and it is not wired together with the normal map, whose detail it already holds. Nodes are added
beside the existing ones, named (and labelled) as this feature's, and found again by name on the
next bake; wiring one kind removes this feature's nodes of the other, so that a material never
shows the detail twice. Nothing else in the tree changes except the link into the socket wired
(the BSDF's Normal, or the output's Displacement). An object without a material gets a new one.
"""

import bpy

from .compat import material_node_tree

# the maps Apply to Material can wire, the one it prefers first: the displacement is the full
# offset, the height only its part along the normal; either holds the normal map's detail
APPLIED_MAPS = ("displacement", "height", "displaced_normal")

UV_NODE = "Displaced Normals UV Map"
TEXTURE_NODE = "Displaced Normals Texture"
NORMAL_MAP_NODE = "Displaced Normals Map"
DISPLACEMENT_TEXTURE_NODE = "Displaced Normals Displacement Texture"
DISPLACEMENT_NODE = "Displaced Normals Displacement"
_NORMAL_NODES = (TEXTURE_NODE, NORMAL_MAP_NODE)
_DISPLACEMENT_NODES = (DISPLACEMENT_TEXTURE_NODE, DISPLACEMENT_NODE)
OWN_NODES = (UV_NODE, *_NORMAL_NODES, *_DISPLACEMENT_NODES)

SUBDIVISION_WARNING = ("true displacement needs a subdivided mesh: add a Subdivision Surface modifier "
                       "(Adaptive with Cycles' experimental features), the bake added none")


def applied_map(map_names):
    """The map Apply to Material wires among ``map_names``, or None when it can wire none."""
    return next((name for name in APPLIED_MAPS if name in map_names), None)


def _output(tree):
    """The active Material Output (the first when none is active), made when there is none."""
    outputs = [n for n in tree.nodes if n.bl_idname == 'ShaderNodeOutputMaterial']
    output = next((n for n in outputs if n.is_active_output), outputs[0] if outputs else None)
    return output if output is not None else tree.nodes.new('ShaderNodeOutputMaterial')


def _surface_shader(tree, output):
    """The shader node linked to ``output``'s Surface, creating a Principled BSDF only when
    nothing is."""
    surface = output.inputs["Surface"]
    if surface.is_linked:
        node = surface.links[0].from_node
        if "Normal" in node.inputs:
            return node
    shaders = [n for n in tree.nodes if n.bl_idname == 'ShaderNodeBsdfPrincipled']
    if shaders:
        return shaders[0]
    bsdf = tree.nodes.new('ShaderNodeBsdfPrincipled')
    bsdf.location = (output.location.x - 300, output.location.y)
    if not surface.is_linked:
        tree.links.new(bsdf.outputs[0], surface)
    return bsdf


def _own(tree, name, kind):
    """This feature's node ``name`` of type ``kind``: found again, or made (one of another type
    under that name is replaced)."""
    node = tree.nodes.get(name)
    if node is not None and node.bl_idname != kind:
        tree.nodes.remove(node)
        node = None
    if node is None:
        node = tree.nodes.new(kind)
    node.name = node.label = name
    return node


def _remove(tree, names):
    for name in names:
        node = tree.nodes.get(name)
        if node is not None:
            tree.nodes.remove(node)


def _link(tree, from_socket, to_socket):
    if not any(link.from_socket == from_socket for link in to_socket.links):
        tree.links.new(from_socket, to_socket)


def _texture(tree, name, image, uv_map, location):
    """The Image Texture ``name`` of ``image``, reading the UV map ``uv_map``."""
    tex = _own(tree, name, 'ShaderNodeTexImage')
    tex.image = image
    tex.location = location
    uv = _own(tree, UV_NODE, 'ShaderNodeUVMap')
    uv.uv_map = uv_map
    uv.location = (location[0] - 200, location[1])
    _link(tree, uv.outputs["UV"], tex.inputs["Vector"])
    return tex


def _wire_normal(material, image, space, uv_map):
    tree = material_node_tree(material)
    _remove(tree, _DISPLACEMENT_NODES)
    shader = _surface_shader(tree, _output(tree))
    x, y = shader.location.x, shader.location.y
    tex = _texture(tree, TEXTURE_NODE, image, uv_map, (x - 560, y - 420))
    nmap = _own(tree, NORMAL_MAP_NODE, 'ShaderNodeNormalMap')
    nmap.location = (x - 240, y - 420)
    nmap.space = space
    nmap.uv_map = uv_map
    _link(tree, tex.outputs["Color"], nmap.inputs["Color"])
    tree.links.new(nmap.outputs["Normal"], shader.inputs["Normal"])


def _wire_displacement(material, image, map_name, space, uv_map):
    """Wire the displacement or height map into the output's Displacement; returns the name of
    the user's node whose link into it was replaced, or None."""
    tree = material_node_tree(material)
    _remove(tree, _NORMAL_NODES)
    output = _output(tree)
    socket = output.inputs["Displacement"]
    replaced = next((link.from_node.name for link in socket.links if link.from_node.name != DISPLACEMENT_NODE),
                    None)
    x, y = output.location.x, output.location.y
    tex = _texture(tree, DISPLACEMENT_TEXTURE_NODE, image, uv_map, (x - 520, y - 300))
    if map_name == "displacement":
        node = _own(tree, DISPLACEMENT_NODE, 'ShaderNodeVectorDisplacement')
        node.space = space
        into = node.inputs["Vector"]
    else:  # the height, in object units along the object-space normal
        node = _own(tree, DISPLACEMENT_NODE, 'ShaderNodeDisplacement')
        node.space = 'OBJECT'
        into = node.inputs["Height"]
    # the images hold the values as they are (float, Non-Color)
    node.inputs["Midlevel"].default_value = 0.0
    node.inputs["Scale"].default_value = 1.0
    node.location = (x - 220, y - 300)
    _link(tree, tex.outputs["Color"], into)
    tree.links.new(node.outputs["Displacement"], socket)
    if material.displacement_method == 'BUMP':
        material.displacement_method = 'DISPLACEMENT'
    return replaced


def _subdivided(obj):
    return any(m.type == 'SUBSURF' and m.show_render for m in obj.modifiers)


def displacement_warnings(obj):
    """One warning per material of ``obj`` that keeps its own displacement (which Apply to
    Material leaves as it is when it wires the normal map): renders show both it and the map."""
    from .material_inspect import displacement_link
    out = []
    for material in dict.fromkeys(s.material for s in obj.material_slots if s.material is not None):
        if displacement_link(material) is None:
            continue
        method = getattr(material, "displacement_method", None) or getattr(
            getattr(material, "cycles", None), "displacement_method", "BUMP")
        how = {"BUMP": "as bump", "DISPLACEMENT": "as true displacement",
               "BOTH": "as true displacement and bump"}.get(method, method.lower())
        out.append(f"'{material.name}' keeps its own displacement ({how}): renders will show both the "
                   "displacement and the map; disconnect its Material Output's Displacement to see the map alone")
    return out


def apply(obj, images, space, uv_map):
    """Wire the map :func:`applied_map` chooses among ``images`` ({map name: bpy.types.Image},
    the bake's images) into every material of ``obj`` (a new material if it has none).
    Returns the warnings: a material's own displacement kept or replaced, and (once) that true
    displacement needs a subdivided mesh."""
    name = applied_map(images)
    if name is None:
        raise ValueError(f"Apply to Material has none of {', '.join(APPLIED_MAPS)} to wire")
    materials = [slot.material for slot in obj.material_slots if slot.material is not None]
    if not materials:
        material = bpy.data.materials.new(f"{obj.name}_material")
        obj.data.materials.append(material)
        materials = [material]
    if name == "displaced_normal":
        for material in dict.fromkeys(materials):
            _wire_normal(material, images[name], space, uv_map)
        return displacement_warnings(obj)
    warnings = []
    for material in dict.fromkeys(materials):
        replaced = _wire_displacement(material, images[name], name, space, uv_map)
        if replaced is not None:
            warnings.append(f"the baked {name} map replaces the displacement of '{material.name}' (its node "
                            f"'{replaced}', left in the tree unlinked from the Material Output)")
    if not _subdivided(obj):
        warnings.append(SUBDIVISION_WARNING)
    return warnings
