"""Helpers for tests that run in the bpy module."""

import numpy as np


def image_rgb(image):
    """(h, w, 3) float32 of a Blender image, row 0 at the bottom."""
    w, h = image.size
    buf = np.empty(w * h * 4, dtype=np.float32)
    image.pixels.foreach_get(buf)
    return buf.reshape(h, w, 4)[..., :3]


def unit(colours):
    v = np.asarray(colours, dtype=np.float64) * 2.0 - 1.0
    length = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(length > 0, length, 1.0)


def angles_deg(a, b):
    return np.degrees(np.arccos(np.clip((unit(a) * unit(b)).sum(-1), -1.0, 1.0)))


def add_grid(bpy, size=2.0, cuts=32, name="Grid"):
    """A flat grid in the XY plane, UV = (x, y) / size + 0.5, made active."""
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=cuts, y_subdivisions=cuts, size=size, calc_uvs=True)
    obj = bpy.context.active_object
    obj.name = name
    return obj


def add_sphere(bpy, segments=32, rings=16, name="Sphere"):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=segments, ring_count=rings, radius=1.0, calc_uvs=True)
    obj = bpy.context.active_object
    obj.name = name
    obj.data.shade_smooth()
    return obj
