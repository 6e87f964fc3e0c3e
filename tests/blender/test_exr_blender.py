"""Blender loads the numpy EXR writer's files (core/io/exr_writer.py): single-layer pixels and multilayer passes."""

import sys

import numpy as np
import pytest

from displaced_normals.core.io import exr_writer
from displaced_normals.core.io.files import write_exr

# as in tests/core/test_exr_writer.py: the multilayer test compares with the OpenEXR package's file
pytest.importorskip("OpenEXR")


def maps(h, w, seed=0):
    rng = np.random.default_rng(seed)
    layers = {name: rng.random((h, w, 3)).astype(np.float32) * 2 - 1
              for name in ("displaced_normal", "normal", "geometric_displaced_normal")}
    return layers, rng.random((h, w)) < 0.5


def blender_pixels(bpy, path):
    image = bpy.data.images.load(str(path))
    try:
        image.colorspace_settings.name = 'Non-Color'
        w, h = image.size
        buf = np.empty(w * h * 4, dtype=np.float32)
        image.pixels.foreach_get(buf)
        return image.type, (w, h), buf.reshape(h, w, 4)
    finally:
        bpy.data.images.remove(image)


@pytest.mark.parametrize("dtype", [np.float32, np.float16])
@pytest.mark.parametrize("h,w", [(5, 37), (1, 1), (17, 3)])
def test_blender_loads_single_layer_files(tmp_path, h, w, dtype):
    bpy = pytest.importorskip("bpy")
    rng = np.random.default_rng(h * w)
    rgba = (rng.random((h, w, 4)) * 4 - 1).astype(dtype)  # row 0: the top, the file's first scanline
    path = tmp_path / "single.exr"
    exr_writer.write_channels(str(path), {c: rgba[..., i] for i, c in enumerate("RGBA")})
    kind, size, px = blender_pixels(bpy, path)
    assert kind == 'IMAGE' and size == (w, h)
    # Blender's row 0 is the bottom: the file's last scanline
    np.testing.assert_array_equal(px, rgba[::-1].astype(np.float32))
    exr_writer.write_channels(str(path), {c: rgba[..., i] for i, c in enumerate("RGB")})
    _, _, px = blender_pixels(bpy, path)
    np.testing.assert_array_equal(px[..., :3], rgba[::-1, :, :3].astype(np.float32))
    assert (px[..., 3] == 1.0).all()


def blender_passes(bpy, path):
    """Blender's image type and the passes a compositor Image node offers for the file."""
    image = bpy.data.images.load(str(path))
    tree = bpy.data.node_groups.new("exr passes", "CompositorNodeTree")
    try:
        node = tree.nodes.new("CompositorNodeImage")
        node.image = image
        return image.type, {o.name: o.type for o in node.outputs}
    finally:
        bpy.data.node_groups.remove(tree)
        bpy.data.images.remove(image)


@pytest.mark.parametrize("half", [False, True])
def test_blender_loads_multilayer_files_like_the_librarys(tmp_path, monkeypatch, half):
    bpy = pytest.importorskip("bpy")
    layers, coverage = maps(17, 37)
    library = tmp_path / "library.exr"
    write_exr(str(library), layers, coverage, half=half)
    monkeypatch.setitem(sys.modules, "OpenEXR", None)
    fallback = tmp_path / "fallback.exr"
    write_exr(str(fallback), layers, coverage, half=half)
    kind, passes = blender_passes(bpy, fallback)
    assert kind == 'MULTILAYER'
    assert passes == {"displaced_normal": 'RGBA', "normal": 'RGBA', "geometric_displaced_normal": 'RGBA',
                      "coverage": 'VALUE'}
    assert blender_passes(bpy, library) == (kind, passes)

