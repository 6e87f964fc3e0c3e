"""The paper's Figure 2, rendered: Cycles (CPU, background) renders of the demo sphere over the
four baked maps, composed into one PNG.

    python tools/render_figure.py OUT.png [--size 1024] [--render 360] [--samples 16]

Top row, the 38,016-triangle smooth UV sphere of the paper under one grazing key light:

(a) its original (smooth, interpolated) normals: a plain material, no normal map;
(b) the *geometric displaced normal* map: the normal of the displaced position map, i.e. of
    the displaced flat triangles, so it carries the mesh's faceting;
(c) the *displaced normal* map: shading normal + (geometric displaced - geometric normal),
    the smooth displaced result the paper is after.

Both maps go Image Texture (Non-Color, the baked Blender image) -> Normal Map -> Principled
BSDF Normal. Spaces: (c) is baked in TANGENT space and decoded by a Tangent-space Normal Map
node on the sphere's UV map, as a user would use it. (b) is baked in OBJECT space and decoded
by an Object-space Normal Map node (``--geometric-space object``, the default), so that the
render shows exactly the normals that map holds, whatever tangent frame the shader builds.
(A tangent-space map is relative to the smooth frame; the baker's frame, from the interpolated
corner normal and the MikkTSpace tangent, is the one Cycles decodes with, so the tangent-space
geometric displaced map renders the same: ``--geometric-space tangent`` differed from object
space by 0.004 of an 8-bit level on average, 4 levels at most, when this was written.)

Bottom row: the four maps (normal, geometric normal, geometric displaced normal, displaced
normal) in OBJECT space, like the paper's colourful maps (a second bake with space='OBJECT'),
written linearly as data (colour = n * 0.5 + 0.5), scaled to the width of the top row.

What to expect of (b) against (c): on this mesh the two look alike. The facet tilt that (b)
carries is the angle between the geometric and the interpolated normal, at most about 1 degree
on the 192 x 100 sphere (median 0.4 degrees between the object-space geometric displaced and
displaced maps), while the paper's displacement tilts the normal by 45 degrees on median: the
faceting is real but far below what shading at this scale shows (``--difference 8`` adds a
fourth panel |(b) - (c)| x 8, which stays nearly black). The tilt is half the angle between
neighbouring vertex normals, so it grows on a coarser mesh; this figure keeps the paper's mesh
and displacement.

Scene: orthographic camera framing the whole sphere from 20 degrees above the equator; a sun
(2 degrees wide) from the upper left and in front, so the terminator crosses the visible half
and the light grazes the relief near it; a dim neutral grey world as fill; a mid-grey Principled
material (roughness 0.35); the default view transform (AgX); denoising off. Renders are written
to PNG files in a temporary folder and read back (``Render Result`` is not readable in
background mode); their pixels are display-referred sRGB and are composed as they are. Labels
are drawn with a small built-in 5x7 bitmap font (no PIL). The figure is an 8-bit PNG with
per-row PNG filters, a few hundred KB.
"""

import argparse
import math
import os
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

MAPS = ("normal", "geometric_normal", "geometric_displaced_normal", "displaced_normal")
MAP_LABELS = ("NORMAL", "GEOMETRIC NORMAL", "GEOMETRIC DISPLACED NORMAL", "DISPLACED NORMAL")
RENDER_LABELS = ("(A) ORIGINAL MESH", "(B) GEOMETRIC DISPLACED NORMAL", "(C) DISPLACED NORMAL")


# --------------------------------------------------------------------------- small 5x7 font

_GLYPHS = {
    "A": ".###.#...##...#######...##...##...#",
    "B": "####.#...##...#####.#...##...#####.",
    "C": ".###.#...##....#....#....#...#.###.",
    "D": "####.#...##...##...##...##...#####.",
    "E": "######....#....####.#....#....#####",
    "F": "######....#....####.#....#....#....",
    "G": ".###.#...##....#.####...##...#.####",
    "H": "#...##...##...#######...##...##...#",
    "I": ".###...#....#....#....#....#...###.",
    "J": "..###...#....#....#....#.#..#..##..",
    "K": "#...##..#.#.#..##...#.#..#..#.#...#",
    "L": "#....#....#....#....#....#....#####",
    "M": "#...###.###.#.##.#.##...##...##...#",
    "N": "#...##...###..##.#.##..###...##...#",
    "O": ".###.#...##...##...##...##...#.###.",
    "P": "####.#...##...#####.#....#....#....",
    "R": "####.#...##...#####.#.#..#..#.#...#",
    "S": ".#####....#.....###.....#....#####.",
    "T": "#####..#....#....#....#....#....#..",
    "U": "#...##...##...##...##...##...#.###.",
    "V": "#...##...##...##...##...#.#.#...#..",
    "W": "#...##...##...##.#.##.#.##.#.#.#.#.",
    "X": "#...##...#.#.#...#...#.#.#...##...#",
    "Y": "#...##...#.#.#...#....#....#....#..",
    "(": "...#...#...#....#....#.....#.....#.",
    ")": ".#.....#.....#....#....#...#...#...",
    "-": "...............#####...............",
    ",": "......................##...#...#...",
    ".": "..............................##...",
    "0": ".###.#...##..###.#.###..##...#.###.",
    "1": "..#...##....#....#....#....#...###.",
    "2": ".###.#...#....#...#...#...#...#####",
    "3": "#####...#...#.....#.....##...#.###.",
    "4": "...#...##..#.#.#..#.#####...#....#.",
    "5": "######....####.....#....##...#.###.",
    "6": "..##..#...#....####.#...##...#.###.",
    "7": "#####....#...#...#...#....#....#...",
    "8": ".###.#...##...#.###.#...##...#.###.",
    "9": ".###.#...##...#.####....#...#..##..",
    "|": "..#....#....#....#....#....#....#..",
}


def text_mask(text, scale):
    """A boolean (h, w) mask of ``text`` (upper case) in the 5x7 font, row 0 at the TOP."""
    cols = []
    for ch in text.upper():
        bits = _GLYPHS.get(ch, "")
        glyph = np.array([c == "#" for c in bits.ljust(35, ".")[:35]], dtype=bool).reshape(7, 5)
        cols += [glyph, np.zeros((7, 1), dtype=bool)]
    mask = np.concatenate(cols[:-1], axis=1) if cols else np.zeros((7, 0), dtype=bool)
    return np.kron(mask, np.ones((scale, scale), dtype=bool))


def text_width(text):
    """Width of ``text`` in font units (5 per glyph, 1 between glyphs)."""
    return max(6 * len(text) - 1, 1)


def label_strip(width, height, text, scale):
    """A white (height, width, 3) strip (row 0 at the bottom) with ``text`` centred in dark grey,
    at a font ``scale`` (pixels per font unit, any positive number: the glyphs are drawn 8 times
    larger and area-averaged down, so they come out antialiased)."""
    strip = np.ones((height, width, 3), dtype=np.float32)
    big = text_mask(text, 8)[::-1].astype(np.float32)[..., None]
    th = max(1, int(round(7 * scale)))
    tw = min(width, max(1, int(round(text_width(text) * scale))))
    ink = resize(big, tw, th)[..., 0]
    y0, x0 = (height - th) // 2, (width - tw) // 2
    strip[y0:y0 + th, x0:x0 + tw] -= (1.0 - 0.15) * ink[..., None]
    return strip


def fitting_scale(texts, width, cap=2.0):
    """The largest font scale (at most ``cap``) at which every text fits ``width`` with a margin."""
    return min(cap, min((width - 8) / text_width(t) for t in texts))


# --------------------------------------------------------------------------- images

def resize(img, w, h):
    """Area-average to about the target size, then bilinear to exactly (h, w)."""
    factor = max(1, min(img.shape[0] // h, img.shape[1] // w))
    if factor > 1:
        hh, ww = img.shape[0] // factor * factor, img.shape[1] // factor * factor
        img = img[:hh, :ww].reshape(hh // factor, factor, ww // factor, factor, -1).mean(axis=(1, 3))
    sh, sw = img.shape[:2]
    ys = np.clip((np.arange(h) + 0.5) * sh / h - 0.5, 0, sh - 1)
    xs = np.clip((np.arange(w) + 0.5) * sw / w - 0.5, 0, sw - 1)
    y0, x0 = np.floor(ys).astype(int), np.floor(xs).astype(int)
    y1, x1 = np.minimum(y0 + 1, sh - 1), np.minimum(x0 + 1, sw - 1)
    fy, fx = (ys - y0)[:, None, None], (xs - x0)[None, :, None]
    top = img[y0][:, x0] * (1 - fx) + img[y0][:, x1] * fx
    bottom = img[y1][:, x0] * (1 - fx) + img[y1][:, x1] * fx
    return (top * (1 - fy) + bottom * fy).astype(np.float32)


def compose(renders, maps, render_labels=RENDER_LABELS, gap=8):
    """The figure: the renders in the top row, the maps in the bottom row at the same width,
    each panel over its label; white background. Row 0 at the bottom."""
    r = renders[0].shape[0]
    width = len(renders) * r + (len(renders) - 1) * gap
    m = (width - (len(maps) - 1) * gap) // len(maps)
    scale = min(fitting_scale(render_labels, r), fitting_scale(MAP_LABELS, m))   # one size for all

    def row(panels, labels, size, scale):
        strip_h = int(round(7 * scale)) + 10
        columns = []
        for panel, label in zip(panels, labels):
            columns.append(np.concatenate([label_strip(size, strip_h, label, scale), panel], axis=0))
            columns.append(np.ones((size + strip_h, gap, 3), dtype=np.float32))
        body = np.concatenate(columns[:-1], axis=1)
        pad = width - body.shape[1]
        if pad:
            white = np.ones((body.shape[0], pad, 3), dtype=np.float32)
            body = np.concatenate([white[:, :pad // 2], body, white[:, pad // 2:]], axis=1)
        return body

    top = row([x[..., :3] for x in renders], render_labels, r, scale)
    bottom = row([resize(x[..., :3], m, m) for x in maps], MAP_LABELS, m, scale)
    spacer = np.ones((gap, width, 3), dtype=np.float32)
    sheet = np.concatenate([bottom, spacer, top], axis=0)      # row 0 at the bottom
    border = gap
    out = np.ones((sheet.shape[0] + 2 * border, width + 2 * border, 3), dtype=np.float32)
    out[border:-border, border:-border] = sheet
    return out


# --------------------------------------------------------------------------- scene

def load_package():
    sys.path.insert(0, ROOT)
    import bake  # noqa: E402  (the repository's bake.py: loads this folder as 'displaced_normals')
    return bake.load_package()


def reset_scene(bpy):
    bpy.ops.wm.read_homefile(app_template="")
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)
    import addon_utils
    if "cycles" not in bpy.context.preferences.addons:
        addon_utils.enable("cycles", default_set=True)


def look_at(obj, target):
    from mathutils import Vector
    direction = Vector(target) - obj.location
    obj.rotation_euler = direction.to_track_quat('-Z', 'Y').to_euler()


# the scene's look (module constants, so that experiments can change them)
CAMERA_AZIMUTH = 0.0        # degrees about +Z from the -Y axis
CAMERA_ELEVATION = 20.0     # degrees above the equator
SUN_DIRECTION = (-4.0, -2.5, 3.0)  # where the sun light comes from: upper left, in front
SUN_STRENGTH = 4.0
SUN_ANGLE = 2.0             # degrees, the sun's apparent size
WORLD_STRENGTH = 0.15
ROUGHNESS = 0.35
BASE_GREY = 0.45


def setup_render(bpy, scene, size, samples):
    scene.render.engine = 'CYCLES'
    scene.cycles.device = 'CPU'
    scene.cycles.samples = samples
    scene.cycles.use_adaptive_sampling = False
    scene.cycles.use_denoising = False
    scene.cycles.max_bounces = 4
    scene.render.threads_mode = 'AUTO'
    scene.render.resolution_x = scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = False
    scene.render.image_settings.file_format = 'PNG'
    scene.render.image_settings.color_mode = 'RGB'
    scene.render.image_settings.color_depth = '8'
    scene.view_settings.view_transform = 'AgX'
    scene.view_settings.look = 'None'

    world = bpy.data.worlds.new("FigureWorld")
    if world.node_tree is None:          # Blender 4.x; 5.x makes the node tree with the world
        world.use_nodes = True
    bg = world.node_tree.nodes.get("Background")
    bg.inputs["Color"].default_value = (0.5, 0.5, 0.5, 1.0)
    bg.inputs["Strength"].default_value = WORLD_STRENGTH
    scene.world = world

    cam_data = bpy.data.cameras.new("FigureCamera")
    cam_data.type = 'ORTHO'
    cam_data.ortho_scale = 2.3
    cam = bpy.data.objects.new("FigureCamera", cam_data)
    scene.collection.objects.link(cam)
    az, el = math.radians(CAMERA_AZIMUTH), math.radians(CAMERA_ELEVATION)
    cam.location = (6.0 * math.cos(el) * math.sin(az), -6.0 * math.cos(el) * math.cos(az), 6.0 * math.sin(el))
    look_at(cam, (0.0, 0.0, 0.0))
    scene.camera = cam

    sun_data = bpy.data.lights.new("FigureKey", type='SUN')
    sun_data.energy = SUN_STRENGTH
    sun_data.angle = math.radians(SUN_ANGLE)
    sun = bpy.data.objects.new("FigureKey", sun_data)
    scene.collection.objects.link(sun)
    # from the upper left and in front: the terminator crosses the visible half, where the light grazes
    sun.location = SUN_DIRECTION
    look_at(sun, (0.0, 0.0, 0.0))


def material(bpy, name, image=None, space='TANGENT', uv_map=""):
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:
        mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    bsdf = nodes.get("Principled BSDF")
    bsdf.inputs["Base Color"].default_value = (BASE_GREY, BASE_GREY, BASE_GREY, 1.0)
    bsdf.inputs["Roughness"].default_value = ROUGHNESS
    if image is not None:
        tex = nodes.new("ShaderNodeTexImage")
        tex.image = image
        tex.interpolation = 'Linear'
        tex.location = (-700, -200)
        nmap = nodes.new("ShaderNodeNormalMap")
        nmap.space = space
        if space == 'TANGENT':
            nmap.uv_map = uv_map
        nmap.location = (-350, -200)
        links.new(tex.outputs["Color"], nmap.inputs["Color"])
        links.new(nmap.outputs["Normal"], bsdf.inputs["Normal"])
    return mat


def render_to(bpy, scene, path):
    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)
    image = bpy.data.images.load(path)
    w, h = image.size
    px = np.empty(w * h * 4, dtype=np.float32)
    image.pixels.foreach_get(px)          # an 8-bit sRGB PNG: its display values, as they are
    bpy.data.images.remove(image)
    return px.reshape(h, w, 4)


# --------------------------------------------------------------------------- main

def parse(argv):
    p = argparse.ArgumentParser(prog="render_figure.py", description=__doc__.split("\n\n")[0])
    p.add_argument("output", help="the figure, .png")
    p.add_argument("--size", type=int, default=1024, help="map size in texels (default 1024)")
    p.add_argument("--render", type=int, default=360, help="render size per panel in pixels (default 360)")
    p.add_argument("--samples", type=int, default=16, help="Cycles samples per pixel (default 16)")
    p.add_argument("--geometric-space", choices=("object", "tangent"), default="object",
                   help="space of the geometric displaced map rendered in (b) (default object)")
    p.add_argument("--difference", type=float, default=0.0, metavar="GAIN",
                   help="add a fourth panel |(b) - (c)| x GAIN (default 0: none)")
    args = p.parse_args(argv)
    for name in ("size", "render", "samples"):
        if getattr(args, name) < 1:
            p.error(f"--{name} must be a positive whole number")
    if args.render < 64:
        p.error("--render must be at least 64 pixels (the labels need the room)")
    return args


def run_registered(run, args):
    """``run(bpy, args, t_start)`` in a reset scene with the extension registered (the figure
    tools' common frame); returns what it returns."""
    t_start = time.perf_counter()
    import bpy
    package = load_package()
    reset_scene(bpy)
    package.register()
    try:
        return run(bpy, args, t_start)
    finally:
        package.unregister()


def main(argv=None):
    return run_registered(_run, parse(sys.argv[1:] if argv is None else argv))


def _run(bpy, args, t_start):
    from displaced_normals.core.expression import PAPER_EXPRESSION
    from displaced_normals.operators.bridge import demo
    from displaced_normals.operators.bridge.job import Job, bake_object

    context = bpy.context
    scene = context.scene
    obj = demo.build_demo_object(context)

    def bake(space, maps):
        t0 = time.perf_counter()
        outcome = bake_object(obj, context.evaluated_depsgraph_get(),
                              Job(expression=PAPER_EXPRESSION, width=args.size, height=args.size,
                                  maps=maps, space=space, method='PAPER'))  # the paper's four maps
        images = {im.name[len(obj.name) + 1:]: im for im in outcome.images}
        for name, im in images.items():         # the next bake reuses these names: keep them apart
            im.name = f"{obj.name}_{name}_{space.lower()}"
        print(f"bake {space.lower():7s} {args.size}x{args.size}: {time.perf_counter() - t0:.1f} s", flush=True)
        return outcome, images

    tangent_maps = 'ALL' if args.geometric_space == "tangent" else 'DISPLACED'
    tangent, tangent_images = bake('TANGENT', tangent_maps)
    objspace, object_images = bake('OBJECT', 'ALL')
    uv = tangent.uv_map

    geometric_image = (object_images if args.geometric_space == "object" else tangent_images)[
        "geometric_displaced_normal"]
    materials = [
        material(bpy, "FigureOriginal"),
        material(bpy, "FigureGeometricDisplaced", geometric_image, args.geometric_space.upper(), uv),
        material(bpy, "FigureDisplaced", tangent_images["displaced_normal"], 'TANGENT', uv),
    ]
    setup_render(bpy, scene, args.render, args.samples)
    obj.data.materials.clear()
    obj.data.materials.append(materials[0])

    renders = []
    with tempfile.TemporaryDirectory(prefix="dnb_figure_") as tmp:
        for key, mat in zip("abc", materials):
            t0 = time.perf_counter()
            obj.data.materials[0] = mat
            renders.append(render_to(bpy, scene, os.path.join(tmp, f"{key}.png")))
            print(f"render ({key}) {mat.name}: {args.render}x{args.render}, {args.samples} samples, "
                  f"{time.perf_counter() - t0:.1f} s", flush=True)

    labels = RENDER_LABELS
    if args.difference > 0:
        diff = np.abs(renders[1][..., :3] - renders[2][..., :3]) * args.difference
        renders.append(np.clip(diff, 0.0, 1.0))
        labels = RENDER_LABELS + (f"|B - C| X{args.difference:g}",)
    maps = [objspace.result.maps[name] for name in MAPS]
    figure = compose(renders, maps, labels)
    save_figure(args.output, figure, t_start)
    return 0


def save_figure(path, figure, t_start):
    """Write a figure ((h, w, 3) float) as an 8-bit PNG, its folder made if needed, and say so
    with the time since ``t_start`` (``time.perf_counter()``)."""
    out = os.path.abspath(path)
    os.makedirs(os.path.dirname(out), exist_ok=True)
    from displaced_normals.core.io.files import write_png
    write_png(out, figure, bits=8, small=True)
    print(f"wrote {out} ({figure.shape[1]}x{figure.shape[0]}, {os.path.getsize(out) / 1024:.0f} KB) "
          f"in {time.perf_counter() - t_start:.1f} s", flush=True)


if __name__ == "__main__":
    code = main()
    import bake
    bake._exit(code)        # where the bpy module's teardown would crash (Blender 4.2), skip it
