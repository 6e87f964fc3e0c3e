"""The Scene properties of the panel, the bake settings: ``bpy.types.Scene.displaced_normals``."""

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty, StringProperty

from ...core.settings import (
    ALL_MAPS,
    DEFAULT_EXPRESSION,
    DEFAULT_MARGIN,
    DEFAULT_SIZE,
    MAX_BLUR,
    MAX_MARGIN,
    MAX_SIZE,
    SAMPLE_COUNTS,
    BakeSettings,
)

_MAP_HELP = {
    "normal": "The interpolated shading normal",
    "geometric_normal": "The undisplaced surface's normal",
    "geometric_displaced_normal": "The displaced surface's normal",
    "displaced_normal": "The displaced normal map, to shade the low-poly mesh with",
    "height": "The displacement along the base normal, times Scale (object units)",
    "displacement": "The offset to the displaced point, in the bake's space (Vector Displacement node)",
    "curvature": "The displaced surface's mean curvature, 1 / object units, positive where it bulges outward",
    "position": "The undisplaced object-space position (files only)",
    "displaced_position": "The displaced object-space position (files only)",
}

_DEFAULTS = BakeSettings()


def _is_geometry_group(self, tree):
    return tree.bl_idname == 'GeometryNodeTree'


class DisplacedNormalsSettings(bpy.types.PropertyGroup):
    source: EnumProperty(
        name="Source", description="Where the displacement comes from",
        items=(('EXPRESSION', "Expression", "A Python-like expression of Px Py Pz Nx Ny Nz u v"),
               ('NODE_GROUP', "Node Group", "A Geometry Nodes group with a Height or Offset output"),
               ('MATERIAL', "Material", "The displacement of the object's own materials (their Material "
                                        "Output's Displacement), evaluated by Cycles")),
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
    margin_type: EnumProperty(
        name="Margin Type", description="How the margin beyond the UV islands is filled",
        items=(('ADJACENT_FACES', "Adjacent Faces", "Bake the surface that continues across the nearest seam, "
                                                    "in the island's own tangent frame (Extend where nothing "
                                                    "continues: mesh boundaries)"),
               ('EXTEND', "Extend", "Copy the nearest texel of the island outward")),
        default=_DEFAULTS.margin_type)
    blur: IntProperty(
        name="Blur", description="Paper method: blur radius in texels of the undisplaced positions, "
                                 "against faceting on coarse meshes (0: off)",
        default=0, min=0, max=MAX_BLUR, soft_max=16)
    method: EnumProperty(
        name="Method", description="How the displaced surface's normals are found",
        items=(('SMOOTH', "Smooth", "Displace the smooth surface the mesh's corner normals describe, and take "
                                    "each texel's normal from exact derivatives (the most accurate)"),
               ('PAPER', "Paper", "The paper's method: displace the flat triangles, normals from the position "
                                  "maps, facets removed with the shading normal")),
        default=_DEFAULTS.method)
    maps: EnumProperty(
        name="Maps", description="Which maps to bake",
        items=(('DISPLACED', "Displaced Normal", "Only the displaced normal map"),
               ('ALL', "All Maps", "Every map: the four normal maps, height, displacement, curvature (and, in "
                                   "files, the positions and the coverage)"),
               ('CHOSEN', "Chosen Maps", "The maps chosen below")),
        default='DISPLACED')
    chosen_maps: EnumProperty(
        name="Chosen Maps", description="The maps to bake (shift-click to choose several)",
        items=[(name, name.replace("_", " ").title(), _MAP_HELP[name], 1 << i) for i, name in enumerate(ALL_MAPS)],
        options={'ENUM_FLAG'}, default={"displaced_normal"})
    samples: EnumProperty(
        name="Samples", description="Samples per texel, a square grid in each: the map holds their normalized "
                                    "average (anti-aliasing; time grows with the count)",
        items=[(str(n), f"{n}" if n == 1 else f"{n} ({int(n ** 0.5)}x{int(n ** 0.5)})", f"{n} per texel")
               for n in SAMPLE_COUNTS],
        default='1')
    bitangent: EnumProperty(
        name="Bitangent", description="How the engine that reads the tangent-space map forms its bitangent",
        items=(('PIXEL', "Per Pixel", "sign x cross(N, T) per pixel from the interpolated normal and tangent: "
                                      "Blender, Unreal, MikkTSpace's recommendation"),
               ('VERTEX', "Per Vertex", "Per-vertex bitangents interpolated like N and T: Unity's built-in "
                                        "pipeline, xNormal")),
        default='PIXEL')
    filepath: StringProperty(
        name="File", description="Also save to this .exr (every map as a layer) or .png (16-bit "
                                 "displaced normal map); empty: no file",
        default="", subtype='FILE_PATH')
    udim: BoolProperty(
        name="UDIM", description="Bake every UDIM tile the UVs touch (tiles 1001 + u + 10 v), each at the map "
                                 "size, into one tiled image; a file name needs <UDIM>, as in rock.<UDIM>.exr",
        default=False)
    half: BoolProperty(
        name="Half Float", description="Write EXR layers as 16-bit half floats instead of 32-bit floats",
        default=False)
    image_name: StringProperty(
        name="Image", description="Image to bake into; empty: '<object>_displaced_normal'", default="")
    apply_material: BoolProperty(
        name="Apply to Material",
        description="Wire the baked map into the object's materials: the displacement (or height) map as true "
                    "displacement into the Material Output, else the displaced normal map through a Normal Map node",
        default=False)


classes = (DisplacedNormalsSettings,)


def register_properties():
    bpy.types.Scene.displaced_normals = PointerProperty(type=DisplacedNormalsSettings)


def unregister_properties():
    del bpy.types.Scene.displaced_normals
