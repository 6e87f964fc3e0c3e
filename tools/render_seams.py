"""A seam before and after: what a renderer reads from a normal map's mip level where UV islands
meet, with the margins copied outward (Extend) and baked from the surface across the seam
(Adjacent Faces).

    python tools/render_seams.py OUT.png [--size 1024] [--mip 3] [--render 360] [--samples 16]

A smooth UV sphere (64 x 32) unwrapped by Smart UV Project (islands with gaps, seams in every
direction) gets a height of a few bumps and is baked in tangent space with a 16-texel margin,
once with each margin type. Mip level ``--mip`` is made as a GPU makes it, by averaging the
colours of 2**mip x 2**mip texels, and is what a renderer reads at a distance; Cycles (CPU,
background) renders a close-up of the sphere with it, Linear interpolation, through a Normal Map
node: a texel of the mip level at an island's border averages texels of the island and of its
margin, so with Extend's copies the shading steps along the seams, and with the baked margin it
goes on across them. Top row: close-up renders of a seam with the mip level of each margin type,
and their difference (dark where they differ: along the seams only); bottom row: the mip level's
colours around the seam (nearest-neighbour close-ups of the same UV window), with the island
outlines of the full map in grey.

It also prints what a renderer reads by the island borders, for mip levels 1 to 3: bilinear
lookups at the covered texels within 8 texels of a border, decoded with each texel's own frame
(its interpolated corner normal and MikkTSpace tangent, as Blender decodes), against the same
lookups of the object-space map (Adjacent Faces: the surface across the seams), in degrees.

The composition, labels and PNG writer are tools/render_figure.py's.
"""

import argparse
import os
import sys
import tempfile

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import render_figure as rf  # noqa: E402  (the figure tool beside this one)

EXPRESSION = "0.02 * sin(13 * Px + 1) * sin(12 * Py + 2) * sin(11 * Pz)"
MARGIN = 16
VIEW_DISTANCE = 4.0    # orthographic camera along the seam point's normal, tilted by VIEW_TILT
VIEW_TILT = (0.25, 0.15, 0.0)
ORTHO_SCALE = 0.8      # a close-up: about a sixth of the sphere across
SUN_ELEVATION = 25.0   # degrees above the surface at the seam point: a grazing light
LABELS = ("MIP {mip}, EXTEND", "MIP {mip}, ADJACENT FACES", "DIFFERENCE X{gain}")
DIFFERENCE_GAIN = 8


def mip_level(colours, level):
    """(h, w, 3) colours averaged over 2**level squares, as GPUs build mip levels."""
    f = 2 ** level
    h, w = colours.shape[0] // f, colours.shape[1] // f
    return colours[:h * f, :w * f].reshape(h, f, w, f, -1).mean(axis=(1, 3))


def blender_image(bpy, name, colours):
    """A float, Non-Color Blender image holding ``colours`` (row 0 at the bottom)."""
    h, w = colours.shape[:2]
    image = bpy.data.images.new(name, width=w, height=h, alpha=False, float_buffer=True)
    image.colorspace_settings.name = 'Non-Color'
    rgba = np.ones((h, w, 4), dtype=np.float32)
    rgba[..., :3] = colours
    image.pixels.foreach_set(rgba.ravel())
    return image


def islands_sphere(bpy):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=64, ring_count=32, radius=1.0, calc_uvs=True)
    obj = bpy.context.active_object
    obj.name = "SeamSphere"
    obj.data.shade_smooth()
    bpy.ops.object.mode_set(mode='EDIT')
    bpy.ops.mesh.select_all(action='SELECT')
    bpy.ops.uv.smart_project(island_margin=0.03)
    bpy.ops.object.mode_set(mode='OBJECT')
    return obj


def close_up(bpy, scene, size, samples, point, normal):
    """The camera looking down at ``point`` (3-D, on the sphere) along about its ``normal``, the
    sun grazing it."""
    rf.setup_render(bpy, scene, size, samples)
    cam = scene.camera
    cam.data.ortho_scale = ORTHO_SCALE
    view = normal + np.asarray(VIEW_TILT)
    cam.location = tuple(point + VIEW_DISTANCE * view / np.linalg.norm(view))
    rf.look_at(cam, tuple(point))
    side = np.cross(normal, (0.0, 0.0, 1.0))
    side /= max(np.linalg.norm(side), 1e-9)
    e = np.radians(SUN_ELEVATION)
    sun = bpy.data.objects["FigureKey"]
    sun.location = tuple(point + 3.0 * (np.cos(e) * side + np.sin(e) * normal))
    rf.look_at(sun, tuple(point))


def window(coverage, colours_mip, level, side=24):
    """The corner (row, column) of the square window of ``side`` texels of the mip level that
    holds the most island-border texels of the full map (a window across seams)."""
    f = 2 ** level
    border = coverage & ~np.logical_and.reduce([np.roll(coverage, s, a) for a in (0, 1) for s in (-1, 1)])
    per_mip = border[:colours_mip.shape[0] * f, :colours_mip.shape[1] * f]
    per_mip = per_mip.reshape(colours_mip.shape[0], f, colours_mip.shape[1], f).sum(axis=(1, 3))
    c = np.cumsum(np.cumsum(np.pad(per_mip, ((1, 0), (1, 0))), 0), 1)
    sums = c[side:, side:] - c[:-side, side:] - c[side:, :-side] + c[:-side, :-side]
    y, x = np.unravel_index(np.argmax(sums), sums.shape)
    return y, x


def seam_point(soup, coverage, level, y, x, side=24):
    """The 3-D position and unit normal of the island-border texel nearest the centre of the
    window (row ``y``, column ``x`` of the mip level): where the close-up looks."""
    from displaced_normals.core.raster import RasterSetup, rasterize
    f = 2 ** level
    border = coverage & ~np.logical_and.reduce([np.roll(coverage, s, a) for a in (0, 1) for s in (-1, 1)])
    rows, cols = np.nonzero(border)
    centre = ((y + side / 2) * f, (x + side / 2) * f)
    i = np.argmin((rows - centre[0]) ** 2 + (cols - centre[1]) ** 2)
    h, w = coverage.shape
    tri, bary = rasterize(RasterSetup(soup.uvs, w, h), int(cols[i]), int(rows[i]), int(cols[i]) + 1, int(rows[i]) + 1)
    point = bary[0, 0] @ soup.positions[tri[0, 0]]
    return point, point / np.linalg.norm(point)      # the unit sphere's normal


def crop(colours_mip, coverage, level, y, x, side=24, zoom=12):
    """That window of the mip level, upscaled ``zoom`` times (nearest), with the full map's island
    outlines in grey."""
    f = 2 ** level
    part = colours_mip[y:y + side, x:x + side]
    big = np.kron(part, np.ones((zoom, zoom, 1)))
    outline = coverage[y * f:(y + side) * f, x * f:(x + side) * f]
    edge = outline ^ np.roll(outline, 1, 0) | outline ^ np.roll(outline, 1, 1)
    edge = rf.resize(edge[..., None].astype(np.float32), side * zoom, side * zoom)[..., 0] > 0.2
    big[edge] = 0.35
    return big.astype(np.float32)


def bilinear(image, u, v):
    """Bilinear lookups of an (h, w, 3) image at UVs (k,), clamped at the border, as GPUs read."""
    h, w = image.shape[:2]
    x, y = u * w - 0.5, v * h - 0.5
    x0, y0 = np.clip(np.floor(x).astype(int), 0, w - 2), np.clip(np.floor(y).astype(int), 0, h - 2)
    fx, fy = np.clip(x - x0, 0, 1)[:, None], np.clip(y - y0, 0, 1)[:, None]
    return ((image[y0, x0] * (1 - fx) + image[y0, x0 + 1] * fx) * (1 - fy)
            + (image[y0 + 1, x0] * (1 - fx) + image[y0 + 1, x0 + 1] * fx) * fy)


def lookup_figures(soup, colours, reference, size):
    """Mean and 99th percentile (degrees) per margin type and mip level 1 to 3 of the lookups by
    the borders (see the module docstring). colours: margin type -> tangent-space colours;
    reference: the object-space colours."""
    from displaced_normals.core.raster import RasterSetup, rasterize
    tri, bary = rasterize(RasterSetup(soup.uvs, size, size), 0, 0, size, size)
    covered = tri >= 0
    n = np.einsum("kc,kcd->kd", bary[covered], soup.normals[tri[covered]])
    t = np.einsum("kc,kcd->kd", bary[covered], soup.tangents[tri[covered]])
    b = np.where(t[:, 3:] < 0, -1.0, 1.0) * np.cross(n, t[:, :3])
    inner = covered.copy()
    for _ in range(8):
        inner &= np.logical_and.reduce([np.roll(inner, s, a) for a in (0, 1) for s in (-1, 1)])
    band = (covered & ~inner)[covered]
    u, v = np.meshgrid((np.arange(size) + 0.5) / size, (np.arange(size) + 0.5) / size)
    u, v = u[covered], v[covered]
    out = {}
    for level in (1, 2, 3):
        ref = bilinear(mip_level(reference, level), u, v) * 2 - 1
        ref /= np.linalg.norm(ref, axis=1, keepdims=True)
        for kind, c in colours.items():
            ts = bilinear(mip_level(c, level), u, v) * 2 - 1
            got = ts[:, :1] * t[:, :3] + ts[:, 1:2] * b + ts[:, 2:] * n
            got /= np.linalg.norm(got, axis=1, keepdims=True)
            angle = np.degrees(np.arctan2(np.linalg.norm(np.cross(got, ref), axis=1), (got * ref).sum(axis=1)))
            out[kind, level] = float(angle[band].mean()), float(np.percentile(angle[band], 99))
    return out


def parse(argv):
    p = argparse.ArgumentParser(prog="render_seams.py", description=__doc__.split("\n\n")[0])
    p.add_argument("output", help="the figure, .png")
    p.add_argument("--size", type=int, default=1024, help="map size in texels (default 1024)")
    p.add_argument("--mip", type=int, default=3, help="the mip level rendered (default 3)")
    p.add_argument("--render", type=int, default=360, help="render size per panel in pixels (default 360)")
    p.add_argument("--samples", type=int, default=16, help="Cycles samples per pixel (default 16)")
    return p.parse_args(argv)


def print_lookups(bpy, obj, soup, colours, size):
    from displaced_normals.operators.bridge.job import Job, bake_object
    depsgraph = bpy.context.evaluated_depsgraph_get()
    reference = bake_object(obj, depsgraph, Job(expression=EXPRESSION, width=size, height=size, margin=MARGIN,
                                                    space='OBJECT', image_name="seams_object")).result
    figures = lookup_figures(soup, colours, reference.maps["displaced_normal"][..., :3], size)
    for (kind, level), (mean, p99) in sorted(figures.items(), key=lambda item: (item[0][1], item[0][0])):
        print(f"lookups by the borders, mip {level}, {kind}: {mean:.3f} mean, {p99:.2f} p99 degrees", flush=True)


def main(argv=None):
    return rf.run_registered(_run, parse(sys.argv[1:] if argv is None else argv))


def _run(bpy, args, t_start):
    from displaced_normals.operators.bridge.job import Job, bake_object
    context, scene = bpy.context, bpy.context.scene
    obj = islands_sphere(bpy)
    results = {}
    for kind in ("EXTEND", "ADJACENT_FACES"):
        outcome = bake_object(obj, context.evaluated_depsgraph_get(),
                                Job(expression=EXPRESSION, width=args.size, height=args.size, margin=MARGIN,
                                      margin_type=kind, image_name=f"seams_{kind.lower()}"))
        results[kind] = outcome
        print(f"bake {kind}: {outcome.seconds['bake']:.2f} s", flush=True)
    uv = results["EXTEND"].uv_map
    colours = {k: r.result.maps["displaced_normal"][..., :3].copy() for k, r in results.items()}
    from displaced_normals.operators.bridge.mesh_data import extract_soup
    soup, _ = extract_soup(obj, context.evaluated_depsgraph_get())
    print_lookups(bpy, obj, soup, colours, args.size)
    coverage = results["EXTEND"].result.coverage
    images = [blender_image(bpy, f"mip_{k.lower()}", mip_level(colours[k], args.mip)) for k in colours]
    mips = {k: mip_level(colours[k], args.mip) for k in colours}
    y, x = window(coverage, mips["EXTEND"], args.mip)
    point, normal = seam_point(soup, coverage, args.mip, y, x)
    close_up(bpy, scene, args.render, args.samples, point, normal)
    renders = []
    with tempfile.TemporaryDirectory(prefix="dnb_seams_") as tmp:
        for i, image in enumerate(images):
            obj.data.materials.clear()
            obj.data.materials.append(rf.material(bpy, f"Seams{i}", image, 'TANGENT', uv))
            renders.append(rf.render_to(bpy, scene, os.path.join(tmp, f"{i}.png")))
    difference = np.abs(renders[0][..., :3] - renders[1][..., :3]) * DIFFERENCE_GAIN
    renders.append(np.clip(1.0 - difference, 0.0, 1.0))   # dark where they differ
    crops = [crop(mips[k], coverage, args.mip, y, x) for k in ("EXTEND", "ADJACENT_FACES")]
    labels = tuple(label.format(mip=args.mip, gain=DIFFERENCE_GAIN) for label in LABELS)
    rf.MAP_LABELS = (f"MIP {args.mip} MAP, EXTEND", f"MIP {args.mip} MAP, ADJACENT FACES")
    figure = rf.compose(renders, crops, labels)
    rf.save_figure(args.output, figure, t_start)
    return 0


if __name__ == "__main__":
    code = main()
    import bake
    bake._exit(code)
