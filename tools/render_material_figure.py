"""The material source, rendered: Cycles' true displacement of a material on a subdivided
mesh beside the low-poly mesh with the normal map this extension bakes from that material.

    python tools/render_material_figure.py OUT.png [--size 1024] [--render 400] [--samples 24]

The low-poly mesh is a smooth 48 x 24 UV sphere (2,208 triangles). Its material displaces it
with a Displacement node (Object space) fed by a Voronoi Texture (F1 distance, hammered-metal
dimples) plus a fine Noise Texture, both of the Object coordinates. Left (a): a copy with a
Catmull-Clark Subdivision Surface modifier (5 levels, 2.3 million triangles) and the material
set to Displacement Only, so that Cycles moves its vertices: the reference. Right (b): the
low-poly sphere itself with the tangent-space map baked by ``source='MATERIAL'`` (the same
material, evaluated by Cycles on the map's texels) through a Normal Map node, and no
displacement. The silhouette of (b) stays the low-poly's (a normal map only shades); inside
it the relief is the same. Same scene as ``render_figure.py``: orthographic camera, a sun from
the upper left, a dim grey world, AgX.
"""

import argparse
import os
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import render_figure as rf  # noqa: E402

LABELS = ("(A) CYCLES, TRUE DISPLACEMENT, SUBDIVIDED", "(B) LOW POLY, BAKED MAP")


def displacement_material(bpy, name):
    mat = rf.material(bpy, name)
    nt = mat.node_tree
    out = next(n for n in nt.nodes if n.bl_idname == 'ShaderNodeOutputMaterial')
    coords = nt.nodes.new('ShaderNodeTexCoord')
    voronoi = nt.nodes.new('ShaderNodeTexVoronoi')
    voronoi.inputs["Scale"].default_value = 5.0
    nt.links.new(coords.outputs["Object"], voronoi.inputs["Vector"])
    noise = nt.nodes.new('ShaderNodeTexNoise')
    noise.inputs["Scale"].default_value = 12.0
    noise.inputs["Detail"].default_value = 4.0
    nt.links.new(coords.outputs["Object"], noise.inputs["Vector"])
    cells = nt.nodes.new('ShaderNodeMath')
    cells.operation = 'MULTIPLY'
    cells.inputs[1].default_value = 0.12
    nt.links.new(voronoi.outputs["Distance"], cells.inputs[0])
    grain = nt.nodes.new('ShaderNodeMath')
    grain.operation = 'MULTIPLY_ADD'
    grain.inputs[1].default_value = 0.03
    nt.links.new(noise.outputs["Fac"], grain.inputs[0])
    nt.links.new(cells.outputs[0], grain.inputs[2])
    disp = nt.nodes.new('ShaderNodeDisplacement')
    disp.space = 'OBJECT'
    disp.inputs["Midlevel"].default_value = 0.06
    disp.inputs["Scale"].default_value = 1.0
    nt.links.new(grain.outputs[0], disp.inputs["Height"])
    nt.links.new(disp.outputs[0], out.inputs["Displacement"])
    for owner in (mat, getattr(mat, "cycles", None)):
        if owner is not None and hasattr(owner, "displacement_method"):
            owner.displacement_method = 'DISPLACEMENT'
    return mat


def row(renders, labels, gap=8):
    """The panels side by side over their labels, white background, row 0 at the bottom."""
    size = renders[0].shape[0]
    scale = rf.fitting_scale(labels, size)
    strip_h = int(round(7 * scale)) + 10
    columns = []
    for panel, label in zip(renders, labels):
        columns.append(np.concatenate([rf.label_strip(size, strip_h, label, scale), panel[..., :3]], axis=0))
        columns.append(np.ones((size + strip_h, gap, 3), dtype=np.float32))
    body = np.concatenate(columns[:-1], axis=1)
    out = np.ones((body.shape[0] + 2 * gap, body.shape[1] + 2 * gap, 3), dtype=np.float32)
    out[gap:-gap, gap:-gap] = body
    return out


def parse(argv):
    p = argparse.ArgumentParser(prog="render_material_figure.py", description=__doc__.split("\n\n")[0])
    p.add_argument("output", help="the figure, .png")
    p.add_argument("--size", type=int, default=1024, help="map size in texels (default 1024)")
    p.add_argument("--render", type=int, default=400, help="render size per panel in pixels (default 400)")
    p.add_argument("--samples", type=int, default=24, help="Cycles samples per pixel (default 24)")
    p.add_argument("--levels", type=int, default=5, help="subdivision levels of the reference (default 5)")
    return p.parse_args(argv)


def main(argv=None):
    return rf.run_registered(_run, parse(sys.argv[1:] if argv is None else argv))


def _run(bpy, args, t_start):
    from displaced_normals.operators.bridge.job import Job, bake_object
    context = bpy.context
    scene = context.scene
    bpy.ops.mesh.primitive_uv_sphere_add(segments=48, ring_count=24, radius=1.0, calc_uvs=True)
    low = context.active_object
    low.name = "LowPoly"
    low.data.shade_smooth()
    rock = displacement_material(bpy, "Hammered")
    low.data.materials.append(rock)
    t0 = time.perf_counter()
    outcome = bake_object(low, context.evaluated_depsgraph_get(),
                            Job(source='MATERIAL', width=args.size, height=args.size, space='TANGENT'))
    print(f"bake from the material {args.size}x{args.size}: {time.perf_counter() - t0:.1f} s", flush=True)

    high = low.copy()
    high.data = low.data.copy()
    high.name = "Subdivided"
    scene.collection.objects.link(high)
    sub = high.modifiers.new("Subdivision", 'SUBSURF')
    sub.subdivision_type = 'CATMULL_CLARK'
    sub.levels = 1
    sub.render_levels = args.levels
    baked = rf.material(bpy, "Baked", outcome.images[0], 'TANGENT', outcome.uv_map)
    low.data.materials[0] = baked
    rf.setup_render(bpy, scene, args.render, args.samples)

    renders = []
    with tempfile.TemporaryDirectory(prefix="dnb_material_figure_") as tmp:
        for key, shown, hidden in (("a", high, low), ("b", low, high)):
            shown.hide_render, hidden.hide_render = False, True
            t0 = time.perf_counter()
            renders.append(rf.render_to(bpy, scene, os.path.join(tmp, f"{key}.png")))
            print(f"render ({key}) {shown.name}: {args.render}x{args.render}, {args.samples} samples, "
                  f"{time.perf_counter() - t0:.1f} s", flush=True)
    figure = row(renders, LABELS)
    rf.save_figure(args.output, figure, t_start)
    return 0


if __name__ == "__main__":
    code = main()
    sys.path.insert(0, os.path.dirname(HERE))
    import bake
    bake._exit(code)
