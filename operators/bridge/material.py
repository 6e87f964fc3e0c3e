""""Apply to Material": wire the baked map into the object's materials.

Image Texture (the baked image, Non-Color) -> Normal Map (the bake's space and UV map) ->
the Normal input of the BSDF that feeds the material output. Nodes are added beside the
existing ones and found again by name on the next bake; nothing else in the tree changes
except the link into that Normal input. An object without a material gets a new one.
"""

import bpy

from .compat import material_node_tree

TEXTURE_NODE = "Displaced Normals Texture"
NORMAL_MAP_NODE = "Displaced Normals Map"


def _surface_shader(tree):
    """The shader node linked to the active material output's Surface, creating a Principled
    BSDF only when nothing is."""
    outputs = [n for n in tree.nodes if n.bl_idname == 'ShaderNodeOutputMaterial']
    output = next((n for n in outputs if n.is_active_output), outputs[0] if outputs else None)
    if output is None:
        output = tree.nodes.new('ShaderNodeOutputMaterial')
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


def _wire(material, image, space, uv_map):
    tree = material_node_tree(material)
    shader = _surface_shader(tree)
    tex = tree.nodes.get(TEXTURE_NODE) or tree.nodes.new('ShaderNodeTexImage')
    tex.name = tex.label = TEXTURE_NODE
    nmap = tree.nodes.get(NORMAL_MAP_NODE) or tree.nodes.new('ShaderNodeNormalMap')
    nmap.name = nmap.label = NORMAL_MAP_NODE
    tex.image = image
    tex.location = (shader.location.x - 560, shader.location.y - 420)
    nmap.location = (shader.location.x - 240, shader.location.y - 420)
    nmap.space = space
    nmap.uv_map = uv_map
    if not any(link.to_node == nmap for link in tex.outputs["Color"].links):
        tree.links.new(tex.outputs["Color"], nmap.inputs["Color"])
    tree.links.new(nmap.outputs["Normal"], shader.inputs["Normal"])


def displacement_warnings(obj):
    """One warning per material of ``obj`` that keeps its own displacement (which Apply to
    Material leaves as it is): renders show both it and the map."""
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


def apply(obj, image, space, uv_map):
    """Wire ``image`` into every material of ``obj`` (a new material if it has none)."""
    materials = [slot.material for slot in obj.material_slots if slot.material is not None]
    if not materials:
        material = bpy.data.materials.new(f"{obj.name}_material")
        obj.data.materials.append(material)
        materials = [material]
    for material in dict.fromkeys(materials):
        _wire(material, image, space, uv_map)
    return materials
