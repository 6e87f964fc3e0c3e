"""The bake settings: ``bpy.types.Scene.displaced_normals``."""

import bpy
from bpy.props import (BoolProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty,
                       StringProperty)

from ...core.settings import (DEFAULT_EXPRESSION, DEFAULT_MARGIN, DEFAULT_SIZE, MAX_BLUR, MAX_MARGIN,
                              MAX_SIZE, BakeSettings)

_DEFAULTS = BakeSettings()


def _is_geometry_group(self, tree):
    return tree.bl_idname == 'GeometryNodeTree'


class DisplacedNormalsSettings(bpy.types.PropertyGroup):
    source: EnumProperty(
        name="Source", description="Where the displacement comes from",
        items=(('EXPRESSION', "Expression", "A Python-like expression of Px Py Pz Nx Ny Nz u v"),
               ('NODE_GROUP', "Node Group", "A Geometry Nodes group with a Height or Offset output")),
        default='EXPRESSION')
    expression: StringProperty(
        name="Expression",
        description="Displacement per texel: one value is a height along the normal, three "
                    "comma-separated values an object-space offset. Names: Px Py Pz Nx Ny Nz u v pi",
        default=DEFAULT_EXPRESSION)
    node_group: PointerProperty(
        name="Node Group", type=bpy.types.NodeTree, poll=_is_geometry_group,
        description="Geometry Nodes group with Position/Normal/UV inputs and a Height or Offset output")
    scale: FloatProperty(
        name="Scale", description="Multiplies the displacement", default=1.0, soft_min=-10.0,
        soft_max=10.0)
    width: IntProperty(name="Width", description="Map width in texels", default=DEFAULT_SIZE, min=1,
                       max=MAX_SIZE, soft_max=8192)
    height: IntProperty(name="Height", description="Map height in texels", default=DEFAULT_SIZE, min=1,
                        max=MAX_SIZE, soft_max=8192)
    uv_map: StringProperty(
        name="UV Map", description="UV map to bake into; empty: the active render UV map", default="")
    space: EnumProperty(
        name="Space", description="Space of the baked normals",
        items=(('TANGENT', "Tangent", "Tangent space, as Blender's Normal Map node decodes it"),
               ('OBJECT', "Object", "Object space")),
        default='TANGENT')
    green: EnumProperty(
        name="Green", description="Direction of the tangent-space green channel",
        items=(('OPENGL', "OpenGL (Y+)", "Green up: Blender, Unity, Godot"),
               ('DIRECTX', "DirectX (Y-)", "Green flipped: Unreal, 3ds Max")),
        default='OPENGL')
    margin: IntProperty(name="Margin", description="Texels to extend the map beyond the UV islands",
                        default=DEFAULT_MARGIN, min=0, max=MAX_MARGIN, soft_max=64)
    blur: IntProperty(
        name="Blur", description="Paper method: blur radius in texels of the undisplaced positions, "
                                 "against faceting on coarse meshes (0: off)",
        default=0, min=0, max=MAX_BLUR, soft_max=16)
    method: EnumProperty(
        name="Method", description="How the displaced surface's normals are found",
        items=(('SMOOTH', "Smooth", "Displace the smooth surface the mesh's corner normals describe, and take "
                                    "each texel's normal from exact derivatives (the most accurate)"),
               ('PAPER', "Paper", "The paper's method: displace the flat triangles, normals from the position "
                                  "maps, facets removed with the shading normal (as baked before)")),
        default=_DEFAULTS.method)
    maps: EnumProperty(
        name="Maps", description="Which maps to bake",
        items=(('DISPLACED', "Displaced Normal", "Only the displaced normal map"),
               ('ALL', "All Maps", "Also the normal, geometric normal and geometric displaced normal maps")),
        default='DISPLACED')
    filepath: StringProperty(
        name="File", description="Also save to this .exr (every map as a layer) or .png (16-bit "
                                 "displaced normal map); empty: no file",
        default="", subtype='FILE_PATH')
    half: BoolProperty(
        name="Half Float", description="Write EXR layers as 16-bit half floats instead of 32-bit floats",
        default=False)
    image_name: StringProperty(
        name="Image", description="Image to bake into; empty: '<object>_displaced_normal'", default="")
    apply_material: BoolProperty(
        name="Apply to Material",
        description="Wire the baked map into the object's material through a Normal Map node",
        default=False)


classes = (DisplacedNormalsSettings,)


def register_properties():
    bpy.types.Scene.displaced_normals = PointerProperty(type=DisplacedNormalsSettings)


def unregister_properties():
    del bpy.types.Scene.displaced_normals
