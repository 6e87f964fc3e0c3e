"""The paper's own example: a smooth UV sphere of 38,016 triangles."""

import bpy

DEMO_SEGMENTS = 192
DEMO_RINGS = 100
DEMO_SIZE = 1024
DEMO_NAME = "DemoSphere"


def build_demo_object(context):
    """Add the demo sphere (192 segments, 100 rings, smooth, unit radius) and make it active."""
    bpy.ops.mesh.primitive_uv_sphere_add(segments=DEMO_SEGMENTS, ring_count=DEMO_RINGS, radius=1.0,
                                         calc_uvs=True, location=(0.0, 0.0, 0.0))
    obj = context.active_object
    obj.name = DEMO_NAME
    obj.data.name = DEMO_NAME
    obj.data.shade_smooth()
    return obj
