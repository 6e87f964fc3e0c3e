"""Blender images of the baked maps: made, or reused in place (same data-block)."""

import bpy
import numpy as np

from ...core.errors import BakeError
from ...core.io.paths import safe_file_name
from ...core.settings import IMAGE_MAPS
from .compat import clip_name


class ImageError(BakeError, ValueError):
    """A target image cannot take the baked map."""


def target_name(object_name, map_name, image_name=""):
    """The image a map is baked into; names fit Blender's limit, so that the next bake finds
    the same image again."""
    if map_name == "displaced_normal" and image_name:
        return clip_name(image_name)
    suffix = f"_{map_name}"
    return clip_name(object_name, reserve=len(suffix.encode("utf-8"))) + suffix


def target_names(object_name, settings, image_name=""):
    """{map: image name} of the maps a bake makes images of (every map but the positions), the
    displaced normal map's first."""
    names = sorted((n for n in settings.map_names if n in IMAGE_MAPS), key=lambda n: n != "displaced_normal")
    return {n: target_name(object_name, n, image_name) for n in names}


def check_targets(names, udim=False):
    """Refuse, before baking, an existing target image that cannot take a float map (with
    ``udim``, a tiled image set; a generated image becomes one)."""
    for name in names:
        image = bpy.data.images.get(name)
        if image is None or image.source == 'GENERATED' or (udim and image.source == 'TILED'):
            continue
        if image.source == 'TILED':
            raise ImageError(f"the image '{name}' is a tiled (UDIM) image: bake UDIM tiles (the UDIM setting, "
                             "or <UDIM> in the file name) or choose another image name")
        if udim and image.source == 'FILE':
            raise ImageError(f"the image '{name}' is one image from a file, and a UDIM bake makes a tiled image: "
                             "choose another image name")
        if image.source != 'FILE':
            kind = image.source.lower().replace("_", " ")
            raise ImageError(f"the image '{name}' is a {kind} image, not one to bake into: "
                             "choose another image name")
        if image.size[0] == 0:
            raise ImageError(f"the image '{name}' cannot be loaded from its file "
                             f"({image.filepath or 'no file'}): choose another image name")
        if not image.is_float:
            raise ImageError(f"the image '{name}' holds 8-bit pixels from its file and would lose "
                             "the map's precision: choose another image name, or a float (EXR) image")


def store(name, rgb):
    """Put ``rgb`` ((h, w, 3), or (h, w, 4) with alpha, or (h, w, 1): grey, float, row 0 at the
    bottom) into the float, Non-Color image ``name``, made if missing, resized if needed.
    Returns the image."""
    h, w = rgb.shape[:2]
    image = bpy.data.images.get(name)
    if image is None:
        image = bpy.data.images.new(name, width=w, height=h, alpha=False, float_buffer=True)
    # setting the colour space of a file image reloads it from its file: first, and only if needed
    if image.colorspace_settings.name != 'Non-Color':
        image.colorspace_settings.name = 'Non-Color'
    if image.source == 'GENERATED':
        if tuple(image.size) != (w, h) or not image.use_generated_float:
            image.generated_width = w
            image.generated_height = h
            image.use_generated_float = True
    elif tuple(image.size) != (w, h):
        image.scale(w, h)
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
    """Store every baked map but the positions; the displaced normal map's image comes first."""
    names = target_names(object_name, result.settings, image_name)
    return [store(name, result.rgba.get(n, result.maps[n])) for n, name in names.items()]


def store_tiled(name, pattern, tiles, size):
    """Make the image ``name`` a float, Non-Color tiled image with exactly the UDIM tiles of
    the files ``pattern`` (a path with ``<UDIM>``), packed into the .blend (the files may be
    removed afterwards); made if missing, reused in place (same data-block). The bpy API
    writes ``Image.pixels`` to tile 1001 only: every tile is loaded from its file."""
    image = bpy.data.images.get(name)
    if image is None:
        image = bpy.data.images.new(name, width=size[0], height=size[1], alpha=False, float_buffer=True)
    if image.packed_files:
        image.unpack(method='REMOVE')
    image.filepath_raw = pattern
    image.source = 'TILED'
    image.filepath = pattern  # finds the tiles of the files, and only those
    image.reload()
    if image.colorspace_settings.name != 'Non-Color':
        image.colorspace_settings.name = 'Non-Color'
    found = sorted(t.number for t in image.tiles)
    if found != sorted(tiles):
        raise RuntimeError(f"the tiled image '{name}' loaded tiles {found}, expected {sorted(tiles)}")
    image.pack()
    image.filepath_raw = f"//{safe_file_name(name)}.<UDIM>.exr"
    return image
