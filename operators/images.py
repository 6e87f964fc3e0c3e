"""Blender images of the baked maps: made, or reused in place (same data-block)."""

import bpy
import numpy as np

from ..core.pipeline import NORMAL_MAPS


def target_name(object_name, map_name, image_name=""):
    if map_name == "displaced_normal" and image_name:
        return image_name
    return f"{object_name}_{map_name}"


def store(name, rgb):
    """Put ``rgb`` ((h, w, 3), or (h, w, 4) with alpha, float, row 0 at the bottom) into the
    float, Non-Color image ``name``, made if missing, resized if needed. Returns the image."""
    h, w = rgb.shape[:2]
    image = bpy.data.images.get(name)
    if image is None:
        image = bpy.data.images.new(name, width=w, height=h, alpha=False, float_buffer=True)
    elif image.source == 'GENERATED':
        if tuple(image.size) != (w, h) or not image.use_generated_float:
            image.generated_width = w
            image.generated_height = h
            image.use_generated_float = True
    elif tuple(image.size) != (w, h):
        image.scale(w, h)
    image.colorspace_settings.name = 'Non-Color'
    if rgb.shape[2] == 4 and rgb.dtype == np.float32 and rgb.flags.c_contiguous:
        rgba = rgb
    else:
        rgba = np.empty((h, w, 4), dtype=np.float32)
        rgba[..., :3] = rgb[..., :3]
        rgba[..., 3] = 1.0
    image.pixels.foreach_set(rgba.reshape(-1))
    image.update()
    return image


def store_result(object_name, result, image_name=""):
    """Store every baked normal map; the displaced normal map's image comes first."""
    names = ["displaced_normal"] + [n for n in NORMAL_MAPS if n != "displaced_normal" and n in result.maps]
    return [store(target_name(object_name, n, image_name), result.rgba.get(n, result.maps[n])) for n in names]
