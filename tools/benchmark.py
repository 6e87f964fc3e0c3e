"""Benchmark: our bake of the paper's demo against Blender's own way of baking a displaced normal map.

    .venv/bin/python tools/benchmark.py [--sizes 1024,2048,4096] [--no-cycles] [--quick]
                                        [--no-nodes] [--no-material] [--no-quality]
                                        [--no-fragmented]
    .venv/bin/python tools/benchmark.py --batch [--batch-size 512]   (the batch section alone)
    .venv/bin/python tools/benchmark.py --goals [--sizes 1024,2048,4096] [--no-dense]
                                        (the goals of fast defaults alone)
    .venv/bin/python tools/benchmark.py --goals [--sizes ...]          (the goals of fast defaults alone)
    .venv/bin/python tools/benchmark.py --sources-goals [--sizes 1024,2048]
                                        (the node group's and the material's goals alone)

Ours: the demo sphere (192 x 100 UV sphere, 38,016 triangles) with the paper's displacement,
baked as the operator bakes by default (the smooth method, tangent space, the displaced normal
map only, 16-texel margin, into a Blender image) through ``operators.bridge.job.bake_object``.
A further figure times the default (smooth) method against the paper's, for the expression and
for a node group.

Blender's alternative: a copy of the demo sphere with a Subdivision Surface modifier (3 levels,
Catmull-Clark), applied through ``bpy.data.meshes.new_from_object`` of the evaluated object;
its vertices are then displaced in numpy by the paper's expression evaluated on the subdivided
vertex positions, vertex normals and UVs (a vertex on the UV seam takes the UV of one of its
corners), and the result is baked by Cycles on the CPU, 1 sample, "Selected to Active" onto
the demo sphere into a float Non-Color image of the same size (margin 16, tangent space).
Building the high-poly and the bake step are timed separately.

Every measurement runs in a fresh subprocess (one per size and method). Memory: the baseline
is the resident set (VmRSS) after importing bpy and building the scene; the peak is
``resource.getrusage(RUSAGE_SELF).ru_maxrss`` after the work; the report is the difference.
Timings of ours are the median of ``--repeats`` bakes in the same process (the first one
included); the table's peak is the first bake's, and the peak over all of them (baking again
over the existing image) is noted. Cycles is run once per size, and skipped at a size where
its bake step, extrapolated by texel count, would exceed CYCLES_BUDGET_SECONDS.

Two further sections price the displacement sources Blender evaluates, at the two smallest
sizes: a Geometry Nodes group (``--no-nodes`` skips it) and a material evaluated by Cycles
(``--no-material`` skips it: the bake's displace stage per million texels, and one call on a
million random points of the mesh, per million points).

The goals section (in the default run and ``--goals``) adds the displacement sources against
Cycles at the sizes up to 2048 (``--no-sources-goals`` skips them, ``--sources-goals`` runs them
alone; ``worker_sources``): the starter node group on the demo sphere against a 3-level copy
displaced by the group through a Set Position modifier (Cycles' bake step alone), and
``_material`` on a 96 x 48 UV sphere against a Catmull-Clark copy of about a vertex per texel
with the material's true displacement (Cycles' build plus bake step).

The machine is whatever runs it: on a shared one, run it twice and compare.

Margin types and samples per texel have a table of their own (``worker_quality``): the demo
with Extend margins, 4 and 16 samples, and a many-island object with each margin type, each
against the default bake of the same object in the same process, with the margin stage's share
of the bake's CPU time; the fragmented-UV case (the many-island object at 2048, Extend margins)
prints that share against its target.

The output is Markdown, ready to paste into docs/speed.md.
"""

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
# the tests' helpers (helpers.enable_cycles, bake_target, colour_angle_deg), imported where they are used
TESTS = os.path.join(ROOT, "tests")
if TESTS not in sys.path:
    sys.path.insert(0, TESTS)
PACKAGE = "displaced_normals"
SUBDIVISION_LEVELS = 3
UV_SMOOTH = 'NONE'
CAGE_EXTRUSION = 0.1  # the paper's displacement moves points by at most 0.05
MAX_RAY_DISTANCE = 0.25
MARGIN = 16
# skip a Cycles size when the bake step, extrapolated from the previous size by texel count,
# would take longer than this
CYCLES_BUDGET_SECONDS = 300.0
# targets of the product spec
# ours against Cycles' bake step at every size, in the paper's configuration
TARGET_SPEEDUP = 10.0
# a million-triangle mesh's bake step against the demo's, at DENSE_SIZE
TARGET_DENSE_RATIO = 1.5
DENSE_SIZE = 2048
DENSE_SEGMENTS, DENSE_RINGS = 1000, 500  # a UV sphere of 998,000 triangles
# bake.py of the demo at MEMORY_SIZE into an EXR, peak resident MB above a MEMORY_SMALL bake's
MEMORY_SIZE, MEMORY_SMALL = 8192, 256
TARGET_MEMORY_MB = 1536.0
TARGET_PEAK_MB_4096 = 1536.0
# the margin's share of the bake's CPU time on fragmented UVs (Extend margins)
TARGET_MARGIN_SHARE = 0.1
FRAGMENTED_SIZE = 2048
FRAGMENTED_CASE = ("islands", "the paper's configuration")
# what the comparison with Cycles bakes: the paper's method, Extend margins, one sample per texel
PAPER_CONFIGURATION = {"method": "PAPER", "margin_type": "EXTEND", "samples": 1}
# per-megatexel time may wobble this much between sizes and still count as "no faster
# than texel count" (timing noise on a shared machine)
GROWTH_SLACK = 1.10


# ----------------------------------------------------------------------------- workers

def _rss_mb():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS in /proc/self/status")


def _maxrss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kilobytes


def _load_package():
    sys.path.insert(0, ROOT)
    import bake  # noqa: E402  (the repository's bake.py loads this folder as 'displaced_normals')
    return bake.load_package()


def _scene():
    """bpy with the extension registered, a clean file and the demo sphere (active)."""
    import bpy
    package = _load_package()
    bpy.ops.wm.read_homefile(app_template="")
    package.register()
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)
    from displaced_normals.operators.bridge.demo import build_demo_object
    obj = build_demo_object(bpy.context)
    bpy.context.evaluated_depsgraph_get()
    return bpy, obj


def worker_ours(size, repeats, save=None, expression=None):
    import gc

    import numpy as np
    bpy, obj = _scene()
    from displaced_normals.core.expression import PAPER_EXPRESSION
    from displaced_normals.operators.bridge.job import Job, bake_object
    expression = expression or PAPER_EXPRESSION
    baseline = _rss_mb()
    peak_before = _maxrss_mb()
    runs = []
    for _ in range(repeats):
        job = Job(expression=expression, width=size, height=size, **PAPER_CONFIGURATION)
        t0 = time.perf_counter()
        out = bake_object(obj, bpy.context.evaluated_depsgraph_get(), job)
        wall = time.perf_counter() - t0
        runs.append({"wall": wall, "steps": dict(out.seconds), "stages": dict(out.result.timings),
                     "covered": out.result.covered, "path": out.result.path})
        last = out.result.maps["displaced_normal"], out.result.coverage
        if not runs[1:]:
            peak_first = _maxrss_mb()
        del out
        gc.collect()
    peak = _maxrss_mb()
    if save and save != "-":
        np.savez(save, colours=last[0], coverage=last[1])
    return {"method": "ours", "size": size, "baseline_mb": baseline, "peak_before_mb": peak_before,
            "peak_first_mb": peak_first, "peak_mb": peak, "runs": runs}


def worker_nodes(size):
    """The starter displacement group (a Noise Texture into Height) evaluated by Blender on
    the texels, against the same bake with a constant expression: the difference is the
    cost of evaluating the group."""
    bpy, obj = _scene()
    from displaced_normals.operators.bridge.job import Job, bake_object
    from displaced_normals.operators.bridge.node_eval import new_displacement_group
    group = new_displacement_group()
    out = {}
    for label, job in (("nodes", Job(source='NODE_GROUP', node_group=group.name, width=size, height=size)),
                       ("constant", Job(expression="0.01", width=size, height=size))):
        bake_object(obj, bpy.context.evaluated_depsgraph_get(), job)  # warm up
        t0 = time.perf_counter()
        r = bake_object(obj, bpy.context.evaluated_depsgraph_get(), job)
        out[label] = {"wall": time.perf_counter() - t0, "stages": dict(r.result.timings),
                      "covered": r.result.covered}
    return {"method": "nodes", "size": size, **out}


# the defaults and the quality settings, each timed against the paper's configuration in one
# process (ratios measured in one run)
QUALITY_SIZE = 1024
QUALITY_CASES = (("demo", "the paper's configuration", PAPER_CONFIGURATION),
                 ("demo", "Adjacent Faces margins", {**PAPER_CONFIGURATION, "margin_type": "ADJACENT_FACES"}),
                 ("demo", "the smooth method", {**PAPER_CONFIGURATION, "method": "SMOOTH"}),
                 ("demo", "the defaults (smooth, Adjacent Faces, 1 sample)", {}),
                 ("demo", "4 samples per texel", {**PAPER_CONFIGURATION, "samples": 4}),
                 ("demo", "16 samples per texel", {**PAPER_CONFIGURATION, "samples": 16}),
                 # each further map beside the displaced normal one, with the defaults
                 ("demo", "the defaults + height", {"maps": ("displaced_normal", "height")}),
                 ("demo", "the defaults + displacement", {"maps": ("displaced_normal", "displacement")}),
                 ("demo", "the defaults + curvature", {"maps": ("displaced_normal", "curvature")}),
                 ("demo", "the defaults, all maps", {"maps": "ALL"}),
                 ("islands", "the paper's configuration", PAPER_CONFIGURATION),
                 ("islands", "Adjacent Faces margins", {**PAPER_CONFIGURATION, "margin_type": "ADJACENT_FACES"}),
                 ("islands", "the defaults (smooth, Adjacent Faces, 1 sample)", {}))


def islands_object(bpy):
    """Suzanne, subdivided twice (15,744 triangles), smooth, unwrapped by Smart UV Project: many
    islands (64) with seams between them and margins around each."""
    bpy.ops.mesh.primitive_monkey_add()
    obj = bpy.context.active_object
    obj.name = "Islands"
    mod = obj.modifiers.new("Subdivision", 'SUBSURF')
    mod.levels = 2
    bpy.ops.object.modifier_apply(modifier=mod.name)
    bpy.ops.object.mode_set(mode='EDIT')
    bpy.ops.mesh.select_all(action='SELECT')
    bpy.ops.uv.smart_project(island_margin=0.02)
    bpy.ops.object.mode_set(mode='OBJECT')
    obj.data.shade_smooth()
    return obj


def worker_quality(size, repeats, cases=None):
    """Margin types and samples per texel against the default bake, the demo's paper displacement
    (and, for margins, the islands object with the same displacement): the median of ``repeats``
    bakes each, in one process. ``cases``: the labels of QUALITY_CASES to run (default all)."""
    bpy, demo = _scene()
    from displaced_normals.core.expression import PAPER_EXPRESSION
    from displaced_normals.operators.bridge.job import Job, bake_object
    objects = {"demo": demo, "islands": islands_object(bpy)}
    out = []
    for which, label, settings in QUALITY_CASES:
        if cases is not None and (which, label) not in cases:
            continue
        obj = objects[which]
        bake_object(obj, bpy.context.evaluated_depsgraph_get(), Job(expression=PAPER_EXPRESSION, width=64, height=64))
        walls, stages = [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            r = bake_object(obj, bpy.context.evaluated_depsgraph_get(),
                            Job(expression=PAPER_EXPRESSION, width=size, height=size, **settings))
            walls.append(time.perf_counter() - t0)
            stages.append(r.result.timings)
        out.append({"object": which, "label": label, "wall": _median(walls),
                    "stages": {k: _median([st.get(k, 0.0) for st in stages]) for k in stages[0]},
                    "covered": r.result.covered})
    return {"method": "quality", "size": size, "cases": out}


# each map beside the displaced normal map, with the defaults on the demo: (label, settings,
# the curvature from the expression's second derivatives (else differenced, as a node group's))
MAPS_CASES = (("the displaced normal map (the default)", {}, True),
              ("+ height", {"maps": ("displaced_normal", "height")}, True),
              ("+ displacement (tangent space)", {"maps": ("displaced_normal", "displacement")}, True),
              ("+ curvature (from the expression's second derivatives)",
               {"maps": ("displaced_normal", "curvature")}, True),
              ("+ curvature, differenced (as a node group's or a material's)",
               {"maps": ("displaced_normal", "curvature")}, False),
              ("all maps (9 layers)", {"maps": "ALL"}, True))


def worker_maps(size, rounds):
    """The cost of each map (MAPS_CASES) on the demo with the paper's displacement: one bake of
    each first, then ``rounds`` rounds of one bake each, the cases alternating; medians."""
    bpy, demo = _scene()
    from displaced_normals.core import smooth_curvature
    from displaced_normals.core.expression import PAPER_EXPRESSION
    from displaced_normals.operators.bridge.job import Job, bake_object

    def bake(settings, exact):
        smooth_curvature.EXACT = exact
        try:
            t0 = time.perf_counter()
            r = bake_object(demo, bpy.context.evaluated_depsgraph_get(),
                            Job(expression=PAPER_EXPRESSION, width=size, height=size, **settings))
            return time.perf_counter() - t0, r.result
        finally:
            smooth_curvature.EXACT = True
    for _, settings, exact in MAPS_CASES:
        bake(settings, exact)
    runs = {label: [] for label, _, _ in MAPS_CASES}
    for _ in range(rounds):
        for label, settings, exact in MAPS_CASES:
            wall, result = bake(settings, exact)
            runs[label].append({"wall": wall, "stages": dict(result.timings)})
    out = []
    for label, _, _ in MAPS_CASES:
        stages = {k: _median([run["stages"].get(k, 0.0) for run in runs[label]]) for k in runs[label][0]["stages"]}
        out.append({"label": label, "wall": _median([run["wall"] for run in runs[label]]), "stages": stages})
    return {"size": size, "rounds": rounds, "path": result.path, "cases": out}


def report_maps(result):
    base, size = result["cases"][0]["wall"], result["size"]
    lines = ["", f"Each map beside the displaced normal map: the demo, the defaults, {size}x{size}, "
             f"the paper's displacement; the median of {result['rounds']} rounds of one bake each, the cases "
             f"alternating, through the operator's code path ({result['path']}), stages in CPU seconds summed over "
             "the threads.", "",
             "| maps | ours (s) | against the displaced normal map alone | encode stage (s) | curvature stage (s) |",
             "|---|---:|---:|---:|---:|"]
    for case in result["cases"]:
        curvature = case["stages"].get("curvature", 0.0)
        lines.append(f"| {case['label']} | {case['wall']:.2f} | {case['wall'] / base:.2f}x | "
                     f"{case['stages'].get('encode', 0.0):.2f} | {fmt(curvature) if curvature else ''} |")
    return "\n".join(lines)


def report_fragmented(result, repeats):
    """The margin's share of the bake on fragmented UVs (the islands object, Extend margins)."""
    case = result["cases"][0]
    stages = case["stages"]
    share = stages["margin"] / max(sum(stages.values()), 1e-9)
    return "\n".join(["", f"Fragmented UVs: the islands object (Smart UV Project, 64 islands) at {result['size']}, "
                          f"Extend margin {MARGIN}, median of {repeats} bakes: {case['wall']:.2f} s; margin stage "
                          f"{stages['margin']:.2f} of {sum(stages.values()):.2f} CPU s in all stages: a share of "
                          f"{share:.3f} (target at most {TARGET_MARGIN_SHARE})."])


def report_quality(result, repeats):
    size = result["size"]
    lines = ["", f"The defaults and quality settings against the paper's configuration, {size}x{size}, the paper's "
             "displacement, tangent space, "
             f"margin {MARGIN}; median of {repeats} bakes each through the operator's code path, all in one process. "
             "Islands: Suzanne subdivided twice (15,744 triangles), Smart UV Project (64 islands).", "",
             "| object | setting | ours (s) | against the paper's configuration | seams stage (s) | margin stage (s) "
             "| margin share |",
             "|---|---|---:|---:|---:|---:|---:|"]
    base = {}
    for case in result["cases"]:
        base.setdefault(case["object"], case["wall"])
        stages = case["stages"]
        # the margin's part of the bake's CPU time (stages summed over the worker threads)
        share = stages.get("margin", 0.0) / max(sum(stages.values()), 1e-9)
        lines.append(f"| {case['object']} | {case['label']} | {case['wall']:.2f} | "
                     f"{case['wall'] / base[case['object']]:.2f}x | {stages.get('seams', 0.0):.2f} | "
                     f"{stages.get('margin', 0.0):.2f} | {share:.3f} |")
    return "\n".join(lines)


def worker_methods(size, repeats, expression=None):
    """The default (smooth) method against the paper's on the demo, bakes alternating between
    the two (so that the machine's load falls on both alike), for the expression and for the
    starter node group (Blender evaluating it at the smooth method's stencil points too)."""
    bpy, obj = _scene()
    from displaced_normals.core.expression import PAPER_EXPRESSION
    from displaced_normals.operators.bridge import job as J
    from displaced_normals.operators.bridge.node_eval import new_displacement_group
    group = new_displacement_group()
    sources = {"expression": dict(expression=expression or PAPER_EXPRESSION),
               "node group": dict(source='NODE_GROUP', node_group=group.name)}
    out = {}
    for label, source in sources.items():
        times = {"SMOOTH": [], "PAPER": []}
        stages = {"SMOOTH": [], "PAPER": []}
        for _ in range(repeats if label == "expression" else 1):
            for method in times:
                job = J.Job(width=size, height=size, method=method, **source)
                t0 = time.perf_counter()
                r = J.bake_object(obj, bpy.context.evaluated_depsgraph_get(), job)
                times[method].append(time.perf_counter() - t0)
                stages[method].append(dict(r.result.timings))
        out[label] = {"times": times, "stages": stages}
    return {"method": "methods", "size": size, **out}


def report_methods(results):
    lines = ["", "The smooth method (the default) against the paper's, the same bakes as above (median wall s; "
             "stages summed over the worker threads):", "",
             "| size | source | paper (s) | smooth (s) | smooth / paper | smooth's stages: base, displace, kernel |",
             "|---:|---|---:|---:|---:|---|"]
    for size, r in sorted(results.items()):
        for label in ("expression", "node group"):
            t = r[label]["times"]
            paper, smooth = _median(t["PAPER"]), _median(t["SMOOTH"])
            st = r[label]["stages"]["SMOOTH"]
            parts = ", ".join(f"{_median([s.get(k, 0.0) for s in st]):.2f}"
                              for k in ("smooth base", "displace", "kernel"))
            lines.append(f"| {size} | {label} | {paper:.2f} | {smooth:.2f} | {smooth / paper:.1f}x | {parts} |")
    return "\n".join(lines)


def report_nodes(results):
    lines = ["", "Node-group displacement (the starter group: a Noise Texture into Height), evaluated by "
             "Blender on the texels, against the same bake with a constant expression:", "",
             "| size | group bake (s) | constant bake (s) | group evaluation (s, displace stage) | "
             "evaluation s per million texels |", "|---:|---:|---:|---:|---:|"]
    for size, r in sorted(results.items()):
        ev = r["nodes"]["stages"]["displace"]
        mt = r["nodes"]["covered"] / 1e6
        lines.append(f"| {size} | {r['nodes']['wall']:.2f} | {r['constant']['wall']:.2f} | {ev:.2f} | "
                     f"{ev / mt:.2f} |")
    return "\n".join(lines)


def _material(bpy, obj):
    """The starter group's displacement as a material: a Noise Texture (scale 8) of the
    Object coordinates, centred, times 0.05, into a Displacement node (Object space)."""
    mat = bpy.data.materials.new("BenchNoise")
    if mat.node_tree is None:
        mat.use_nodes = True
    nt = mat.node_tree
    out = next(n for n in nt.nodes if n.bl_idname == 'ShaderNodeOutputMaterial')
    coords = nt.nodes.new('ShaderNodeTexCoord')
    noise = nt.nodes.new('ShaderNodeTexNoise')
    noise.inputs["Scale"].default_value = 8.0
    nt.links.new(coords.outputs["Object"], noise.inputs["Vector"])
    height = nt.nodes.new('ShaderNodeMath')
    height.operation = 'MULTIPLY_ADD'
    height.inputs[1].default_value = 0.05
    height.inputs[2].default_value = -0.025
    nt.links.new(noise.outputs["Fac"], height.inputs[0])
    disp = nt.nodes.new('ShaderNodeDisplacement')
    disp.space = 'OBJECT'
    disp.inputs["Midlevel"].default_value = 0.0
    disp.inputs["Scale"].default_value = 1.0
    nt.links.new(height.outputs[0], disp.inputs["Height"])
    nt.links.new(disp.outputs[0], out.inputs["Displacement"])
    obj.data.materials.clear()
    obj.data.materials.append(mat)
    return mat


def worker_dense(size, repeats):
    """A UV sphere of about a million triangles (DENSE_SEGMENTS x DENSE_RINGS) baked as the demo
    is (the paper's configuration and displacement): its steps, the mesh step (Blender's
    evaluation, tangents and triangulation, read into numpy) apart from the bake step."""
    bpy, _ = _scene()
    from displaced_normals.core.expression import PAPER_EXPRESSION
    from displaced_normals.operators.bridge.job import Job, bake_object
    bpy.ops.mesh.primitive_uv_sphere_add(segments=DENSE_SEGMENTS, ring_count=DENSE_RINGS)
    obj = bpy.context.active_object
    obj.data.shade_smooth()
    runs = []
    for _ in range(repeats):
        job = Job(expression=PAPER_EXPRESSION, width=size, height=size, **PAPER_CONFIGURATION)
        out = bake_object(obj, bpy.context.evaluated_depsgraph_get(), job)
        runs.append({"steps": dict(out.seconds), "stages": dict(out.result.timings)})
    triangles = sum(len(p.vertices) - 2 for p in obj.data.polygons)
    return {"method": "dense", "size": size, "triangles": triangles, "runs": runs}


def report_dense(result, demo):
    """The million-triangle bake step against the demo's at the same size (medians, compile out)."""
    def bake_step(run):
        return run["steps"]["bake"] - run["stages"].get("compile", 0.0)
    dense = _median([bake_step(r) for r in result["runs"]])
    mesh = _median([r["steps"]["mesh"] for r in result["runs"]])
    ratio = dense / demo["steps"]["bake"]
    stages = {k: _median([r["stages"].get(k, 0.0) for r in result["runs"]]) for k in result["runs"][0]["stages"]}
    parts = ", ".join(f"{k} {v:.2f}" for k, v in stages.items() if k != "compile")
    verdict = "met" if ratio <= TARGET_DENSE_RATIO else "NOT met"
    return "\n".join(["", f"Dense mesh: a UV sphere of {result['triangles']:,} triangles at {result['size']} in "
                          f"the paper's configuration, median of {len(result['runs'])} bakes: bake step {dense:.2f} s "
                          f"against the demo's {demo['steps']['bake']:.2f} s: {ratio:.2f}x (target at most "
                          f"{TARGET_DENSE_RATIO}x: {verdict}); Blender's mesh step (evaluation, tangents, "
                          f"triangulation) {mesh:.2f} s on top. Its stages (CPU s): {parts}."])


def worker_memory(size):
    """bake.py of the demo at ``size`` into an EXR in a child process; its peak resident MB."""
    out = tempfile.mkdtemp(prefix="dnb_bench_mem_")
    try:
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, os.path.join(ROOT, "bake.py"), "--", "--demo", "--size", str(size),
                               "--method", "paper", "--margin-type", "extend", "--output",
                               os.path.join(out, "demo.exr"), "--quiet"], capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            raise RuntimeError(proc.stderr[-2000:])
        peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    finally:
        shutil.rmtree(out, ignore_errors=True)
    return {"method": "memory", "size": size, "peak_mb": peak, "wall": wall}


def report_memory(large, small):
    above = large["peak_mb"] - small["peak_mb"]
    verdict = "met" if above <= TARGET_MEMORY_MB else "NOT met"
    return "\n".join(["", f"Memory: bake.py of the demo at {large['size']} into an EXR (the paper's "
                          f"configuration) peaked at {large['peak_mb']:.0f} MB resident, {above:.0f} MB above a "
                          f"{small['size']} bake's {small['peak_mb']:.0f} MB (target at most {TARGET_MEMORY_MB:.0f} MB "
                          f"above: {verdict}); {large['wall']:.1f} s from start to exit."])


def worker_material(size, points=1_000_000):
    """The material source: a Noise Texture displacement evaluated by Cycles, (a) in the
    bake (its displace stage, against the same bake with a constant expression) and (b) on
    ``points`` random points of the mesh in one call (arbitrary points, not texels)."""
    import numpy as np
    bpy, obj = _scene()
    from helpers import enable_cycles
    enable_cycles(bpy)
    _material(bpy, obj)
    from displaced_normals.core.displacement import SurfacePoints
    from displaced_normals.operators.bridge import job as J
    from displaced_normals.operators.bridge.material_eval import MaterialDisplacement
    from displaced_normals.operators.bridge.mesh_data import extract_soup
    out = {}
    for label, job in (("material", J.Job(source='MATERIAL', width=size, height=size)),
                       ("constant", J.Job(expression="0.01", width=size, height=size))):
        J.bake_object(obj, bpy.context.evaluated_depsgraph_get(), job)  # warm up
        t0 = time.perf_counter()
        r = J.bake_object(obj, bpy.context.evaluated_depsgraph_get(), job)
        out[label] = {"wall": time.perf_counter() - t0, "stages": dict(r.result.timings),
                      "covered": r.result.covered}
    source = MaterialDisplacement(obj)
    soup, _ = extract_soup(obj, bpy.context.evaluated_depsgraph_get(), need_tangents=False,
                           extra=source.corner_data)
    rng = np.random.default_rng(1)
    tri = rng.integers(0, len(soup), points)
    w = rng.random((points, 3))
    w /= w.sum(1, keepdims=True)
    n = np.einsum("kj,kjc->kc", w, soup.normals[tri])
    record = SurfacePoints(tri, w, np.einsum("kj,kjc->kc", w, soup.positions[tri]),
                           n / np.linalg.norm(n, axis=1, keepdims=True),
                           np.einsum("kj,kjc->kc", w, soup.uvs[tri]), soup)
    source.prepare()
    try:
        source(SurfacePoints(tri[:1000], w[:1000], record.position[:1000], record.normal[:1000],
                             record.uv[:1000], soup))  # warm up
        t0 = time.perf_counter()
        source(record)
        out["points"] = {"count": points, "seconds": time.perf_counter() - t0}
    finally:
        source.release()
    return {"method": "material", "size": size, **out}


def report_material(results):
    lines = ["", "Material displacement (a Noise Texture of the Object coordinates into a Displacement node), "
             "evaluated by Cycles: in the bake, against the same bake with a constant expression, and on "
             "random points of the mesh in one call:", "",
             "| size | material bake (s) | constant bake (s) | evaluation (s, displace stage) | "
             "evaluation s per million texels | s per million random points |", "|---:|---:|---:|---:|---:|---:|"]
    for size, r in sorted(results.items()):
        ev = r["material"]["stages"]["displace"]
        mt = r["material"]["covered"] / 1e6
        per_point = r["points"]["seconds"] / (r["points"]["count"] / 1e6)
        lines.append(f"| {size} | {r['material']['wall']:.2f} | {r['constant']['wall']:.2f} | {ev:.2f} | "
                     f"{ev / mt:.2f} | {per_point:.2f} |")
    return "\n".join(lines)


def subdivided_high_poly(bpy, low, levels=SUBDIVISION_LEVELS, expression=None):
    """The displaced high-poly as Blender's own workflow makes it: a copy of ``low`` subdivided
    by Blender (Catmull-Clark, a Subdivision Surface modifier applied), its vertices displaced
    in numpy (see the module docstring).

    Returns the object and the seconds of its two parts: 'subdivide' (modifier evaluated and
    applied) and 'displace' (expression evaluated, vertices written)."""
    import numpy as np
    t0 = time.perf_counter()
    from displaced_normals.core.expression import PAPER_EXPRESSION, compile_expression
    copy = low.copy()
    copy.data = low.data.copy()
    bpy.context.scene.collection.objects.link(copy)
    mod = copy.modifiers.new("Subdivision", 'SUBSURF')
    mod.levels = levels
    mod.render_levels = levels
    mod.uv_smooth = UV_SMOOTH
    depsgraph = bpy.context.evaluated_depsgraph_get()
    mesh = bpy.data.meshes.new_from_object(copy.evaluated_get(depsgraph), preserve_all_data_layers=True,
                                           depsgraph=depsgraph)
    old = copy.data
    copy.modifiers.clear()
    copy.data = mesh
    bpy.data.meshes.remove(old)
    copy.name = mesh.name = "DemoSphereHighPoly"
    t1 = time.perf_counter()
    n = len(mesh.vertices)
    co = np.empty(n * 3, dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    co = co.reshape(n, 3).astype(np.float64)
    normals = np.empty(n * 3, dtype=np.float32)
    mesh.vertices.foreach_get("normal", normals)
    normals = normals.reshape(n, 3).astype(np.float64)
    loops = len(mesh.loops)
    loop_vert = np.empty(loops, dtype=np.int32)
    mesh.loops.foreach_get("vertex_index", loop_vert)
    loop_uv = np.empty(loops * 2, dtype=np.float32)
    mesh.uv_layers.active.uv.foreach_get("vector", loop_uv)
    uv = np.zeros((n, 2))
    uv[loop_vert] = loop_uv.reshape(loops, 2)  # on the seam, one corner's UV wins
    offset = compile_expression(expression or PAPER_EXPRESSION).evaluate(co, normals, uv[:, 0], uv[:, 1])
    if offset.ndim == 1:  # a height along the normal
        offset = offset[:, None] * normals
    mesh.vertices.foreach_set("co", (co + offset).astype(np.float32).ravel())
    mesh.update()
    return copy, {"subdivide": t1 - t0, "displace": time.perf_counter() - t1}


def triangle_count(mesh):
    import numpy as np
    sizes = np.empty(len(mesh.polygons), dtype=np.int32)
    mesh.polygons.foreach_get("loop_total", sizes)
    return int((sizes - 2).sum())


def _cycles_scene(bpy, enable_cycles):
    """Cycles on the CPU with one sample, as every Cycles bake of this benchmark runs."""
    enable_cycles(bpy)
    scene = bpy.context.scene
    scene.render.engine = 'CYCLES'
    scene.cycles.device = 'CPU'
    scene.cycles.samples = 1


def worker_cycles(size, save=None, expression=None):
    import numpy as np

    from helpers import bake_target, enable_cycles
    bpy, low = _scene()
    _cycles_scene(bpy, enable_cycles)
    image = bake_target(bpy, low, size, "cycles_bake")
    bpy.context.evaluated_depsgraph_get()
    baseline = _rss_mb()
    peak_before = _maxrss_mb()
    t0 = time.perf_counter()
    high, parts = subdivided_high_poly(bpy, low, expression=expression)
    build = time.perf_counter() - t0
    triangles = triangle_count(high.data)
    bake = _cycles_bake_step(bpy, low, high)
    peak = _maxrss_mb()
    if save:
        pixels = np.empty(size * size * 4, dtype=np.float32)
        image.pixels.foreach_get(pixels)
        np.savez(save, colours=pixels.reshape(size, size, 4)[..., :3])
    return {"method": "cycles", "size": size, "baseline_mb": baseline, "peak_before_mb": peak_before,
            "peak_mb": peak, "build": build, "build_parts": parts, "bake": bake,
            "triangles": triangles, "image": list(image.size)}


# ----------------------------------------------------------------------------- the goals

# "Fast by default": ours (the operator's whole job: the median of GOAL_BAKES bakes after a first
# one, the compile stage apart) against Cycles' Selected-to-Active bake step, in one process,
# GOAL_ROUNDS rounds each printed; the ratio is the rounds' median
GOAL_ROUNDS = 3
GOAL_BAKES = 3
TARGET_DEFAULTS_SPEEDUP = 10.0
# bake.py in fresh processes: the dense sphere's bake step against the demo's at DENSE_SIZE, and
# the first bake after installing against the second
TARGET_FRESH_DENSE_RATIO = 2.0
TARGET_FIRST_BAKE_RATIO = 2.0
TARGET_FIRST_LINE_SECONDS = 2.0


def worker_goals(size, rounds):
    """One process: the demo and its Cycles high-poly built once; per round the defaults and the
    paper's configuration (median of GOAL_BAKES bakes each) and one Cycles bake step."""
    from helpers import bake_target, enable_cycles
    bpy, low = _scene()
    from displaced_normals.core.expression import PAPER_EXPRESSION
    from displaced_normals.operators.bridge.job import Job, bake_object
    _cycles_scene(bpy, enable_cycles)
    bake_target(bpy, low, size, "cycles_bake")
    high, _ = subdivided_high_poly(bpy, low)
    configurations = {"defaults": {}, "paper": PAPER_CONFIGURATION}

    def ours(settings):
        job = Job(expression=PAPER_EXPRESSION, width=size, height=size, **settings)
        t0 = time.perf_counter()
        out = bake_object(low, bpy.context.evaluated_depsgraph_get(), job)
        return time.perf_counter() - t0 - out.result.timings.get("compile", 0.0), dict(out.result.timings)
    for settings in configurations.values():
        ours(settings)  # the first bake: compiles or loads the kernels
    out = []
    for r in range(rounds):
        row = {"round": r + 1}
        for label, settings in configurations.items():
            runs = [ours(settings) for _ in range(GOAL_BAKES)]
            row[label] = _median([t for t, _ in runs])
            row[label + "_stages"] = {k: _median([st.get(k, 0.0) for _, st in runs]) for k in runs[0][1]}
        row["cycles"] = _cycles_bake_step(bpy, low, high)
        print(f"# goals {size}: round {r + 1}: defaults {row['defaults']:.2f} s, paper {row['paper']:.2f} s, "
              f"Cycles bake step {row['cycles']:.2f} s", file=sys.stderr, flush=True)
        out.append(row)
    return {"method": "goals", "size": size, "rounds": out}


def report_goals(results):
    lines = ["", f"Fast by default: ours (the operator's whole job, median of {GOAL_BAKES} bakes after a first one, "
             "the compile stage apart) against Cycles' Selected-to-Active bake step of the 3-level high-poly, in one "
             f"process per size; each round printed, the ratio the rounds' median (target at least "
             f"{TARGET_DEFAULTS_SPEEDUP:.0f}x for both):", "",
             "| size | round | defaults (s) | paper's configuration (s) | Cycles bake step (s) | defaults ratio "
             "| paper ratio |", "|---:|---:|---:|---:|---:|---:|---:|"]
    verdicts = []
    for size, r in sorted(results.items()):
        ratios = {"defaults": [], "paper": []}
        for row in r["rounds"]:
            for k in ratios:
                ratios[k].append(row["cycles"] / row[k])
            lines.append(f"| {size} | {row['round']} | {row['defaults']:.2f} | {row['paper']:.2f} | "
                         f"{row['cycles']:.2f} | {ratios['defaults'][-1]:.1f}x | {ratios['paper'][-1]:.1f}x |")
        med = {k: _median(v) for k, v in ratios.items()}
        lines.append(f"| {size} | median | | | | **{med['defaults']:.1f}x** | **{med['paper']:.1f}x** |")
        for k, v in med.items():
            verdicts.append(f"{k} at {size}: {v:.1f}x ({'met' if v >= TARGET_DEFAULTS_SPEEDUP else 'NOT met'})")
    lines.append("")
    for size, r in sorted(results.items()):
        stages = r["rounds"][-1]["defaults_stages"]
        lines.append(f"- The defaults' stages at {size} (CPU s summed over the threads, last round): "
                     + ", ".join(f"{k} {v:.2f}" for k, v in stages.items() if k != "compile") + ".")
    lines += ["", "Goals: " + "; ".join(verdicts) + "."]
    return "\n".join(lines)


# the displacement sources Blender evaluates (the starter node group, a material) against Cycles
# baking a high-poly displaced the same way, in one process per size: GOAL_ROUNDS rounds each
# printed, the ratio the rounds' median
TARGET_SOURCES_SPEEDUP = 2.0
SOURCES_MAX_SIZE = 2048
MATERIAL_SEGMENTS, MATERIAL_RINGS = 96, 48


def material_levels(size):
    """Catmull-Clark levels giving the 96 x 48 sphere about a vertex per texel (4 at 1024, 5 at 2048)."""
    import math
    return max(1, round(math.log(size * size / (MATERIAL_SEGMENTS * MATERIAL_RINGS), 4)))


def _set_position_group(bpy, group):
    """A modifier's tree: Set Position with offset Normal * Height, the group fed the position,
    the normal and the UV map of the mesh it modifies."""
    tree = bpy.data.node_groups.new("BenchSetPosition", 'GeometryNodeTree')
    tree.interface.new_socket("Geometry", in_out='INPUT', socket_type='NodeSocketGeometry')
    tree.interface.new_socket("Geometry", in_out='OUTPUT', socket_type='NodeSocketGeometry')
    n, links = tree.nodes, tree.links
    gin, gout = n.new('NodeGroupInput'), n.new('NodeGroupOutput')
    user = n.new('GeometryNodeGroup')
    user.node_tree = group
    normal = n.new('GeometryNodeInputNormal')
    links.new(n.new('GeometryNodeInputPosition').outputs[0], user.inputs["Position"])
    links.new(normal.outputs[0], user.inputs["Normal"])
    uv = n.new('GeometryNodeInputNamedAttribute')
    uv.data_type = 'FLOAT_VECTOR'
    uv.inputs["Name"].default_value = "UVMap"
    links.new(uv.outputs["Attribute"], user.inputs["UV"])
    scale = n.new('ShaderNodeVectorMath')
    scale.operation = 'SCALE'
    links.new(normal.outputs[0], scale.inputs[0])
    links.new(user.outputs["Height"], scale.inputs["Scale"])
    setpos = n.new('GeometryNodeSetPosition')
    links.new(gin.outputs[0], setpos.inputs["Geometry"])
    links.new(scale.outputs[0], setpos.inputs["Offset"])
    links.new(setpos.outputs[0], gout.inputs[0])
    return tree


def _applied_copy(bpy, low, name, modifiers):
    """A copy of ``low`` with ``modifiers`` [(type, {attribute: value})] applied through
    ``new_from_object`` of the evaluated copy (its materials kept)."""
    copy = low.copy()
    copy.data = low.data.copy()
    bpy.context.scene.collection.objects.link(copy)
    for kind, settings in modifiers:
        mod = copy.modifiers.new(kind, kind)
        for k, v in settings.items():
            setattr(mod, k, v)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    mesh = bpy.data.meshes.new_from_object(copy.evaluated_get(depsgraph), preserve_all_data_layers=True,
                                           depsgraph=depsgraph)
    old = copy.data
    copy.modifiers.clear()
    copy.data = mesh
    bpy.data.meshes.remove(old)
    copy.name = mesh.name = name
    return copy


def _cycles_bake_step(bpy, low, high):
    """Cycles' Selected-to-Active bake of ``high`` onto ``low`` (worker_cycles' settings), every
    other object hidden from the render so that Cycles syncs only these two; its seconds."""
    hidden = []
    for obj in bpy.context.view_layer.objects:
        obj.select_set(False)
        if obj not in (low, high) and not obj.hide_render:
            obj.hide_render = True
            hidden.append(obj)
    high.select_set(True)
    low.select_set(True)
    bpy.context.view_layer.objects.active = low
    t0 = time.perf_counter()
    bpy.ops.object.bake(type='NORMAL', normal_space='TANGENT', use_selected_to_active=True, use_cage=False,
                        cage_extrusion=CAGE_EXTRUSION, max_ray_distance=MAX_RAY_DISTANCE, margin=MARGIN,
                        target='IMAGE_TEXTURES', use_clear=True)
    seconds = time.perf_counter() - t0
    for obj in hidden:
        obj.hide_render = False
    return seconds


def worker_sources(size, rounds):
    """One process: the node-group case (the demo sphere and the starter group; Cycles' 3-level
    high-poly displaced by the group through a Set Position modifier, applied, built once) and
    the material case (a 96 x 48 sphere with ``_material``; Cycles' high-poly a Catmull-Clark
    copy of about a vertex per texel with the material's true displacement, built again in each
    round). Per round: ours (median of GOAL_BAKES bakes, the compile stage apart) and Cycles."""
    from helpers import bake_target, enable_cycles
    bpy, demo = _scene()
    from displaced_normals.operators.bridge.job import Job, bake_object
    from displaced_normals.operators.bridge.node_eval import new_displacement_group
    _cycles_scene(bpy, enable_cycles)
    group = new_displacement_group()
    group.use_fake_user = True
    bake_target(bpy, demo, size, "cycles_bake_nodes")
    t0 = time.perf_counter()
    high_nodes = _applied_copy(bpy, demo, "DemoSphereGroupHighPoly", [
        ('SUBSURF', {"levels": SUBDIVISION_LEVELS, "render_levels": SUBDIVISION_LEVELS, "uv_smooth": UV_SMOOTH}),
        ('NODES', {"node_group": _set_position_group(bpy, group)})])
    nodes_build = time.perf_counter() - t0
    bpy.ops.mesh.primitive_uv_sphere_add(segments=MATERIAL_SEGMENTS, ring_count=MATERIAL_RINGS)
    sphere = bpy.context.active_object
    sphere.data.shade_smooth()
    material = _material(bpy, sphere)
    for owner in (material, getattr(material, "cycles", None)):  # true displacement (4.2+: the material's)
        if owner is not None and hasattr(owner, "displacement_method"):
            owner.displacement_method = 'DISPLACEMENT'
    image = bpy.data.images.new("cycles_bake_material", width=size, height=size, alpha=False, float_buffer=True)
    image.colorspace_settings.name = 'Non-Color'
    target = material.node_tree.nodes.new("ShaderNodeTexImage")
    target.image = image
    material.node_tree.nodes.active = target
    levels = material_levels(size)
    jobs = {"nodes": (demo, Job(source='NODE_GROUP', node_group=group.name, width=size, height=size)),
            "material": (sphere, Job(source='MATERIAL', width=size, height=size))}

    def ours(case):
        obj, job = jobs[case]
        t0 = time.perf_counter()
        out = bake_object(obj, bpy.context.evaluated_depsgraph_get(), job)
        return time.perf_counter() - t0 - out.result.timings.get("compile", 0.0)
    for case in jobs:
        ours(case)  # the first bake: compiles or loads the kernels
    out = []
    vertices = triangles = 0
    for r in range(rounds):
        row = {"round": r + 1}
        row["nodes"] = _median([ours("nodes") for _ in range(GOAL_BAKES)])
        row["nodes_cycles_bake"] = _cycles_bake_step(bpy, demo, high_nodes)
        row["material"] = _median([ours("material") for _ in range(GOAL_BAKES)])
        t0 = time.perf_counter()
        high = _applied_copy(bpy, sphere, "MaterialSphereHighPoly", [
            ('SUBSURF', {"levels": levels, "render_levels": levels, "uv_smooth": UV_SMOOTH})])
        row["material_cycles_build"] = time.perf_counter() - t0
        vertices, triangles = len(high.data.vertices), triangle_count(high.data)
        row["material_cycles_bake"] = _cycles_bake_step(bpy, sphere, high)
        mesh = high.data
        bpy.data.objects.remove(high)
        bpy.data.meshes.remove(mesh)
        print(f"# sources {size}: round {r + 1}: node group ours {row['nodes']:.2f} s, Cycles bake step "
              f"{row['nodes_cycles_bake']:.2f} s (built once in {nodes_build:.2f} s); material ours "
              f"{row['material']:.2f} s, Cycles build {row['material_cycles_build']:.2f} s + bake "
              f"{row['material_cycles_bake']:.2f} s", file=sys.stderr, flush=True)
        out.append(row)
    return {"method": "sources", "size": size, "rounds": out, "nodes_build": nodes_build,
            "nodes_triangles": triangle_count(high_nodes.data), "levels": levels,
            "material_vertices": vertices, "material_triangles": triangles, "texels": size * size}


def report_sources(results):
    lines = ["", "The displacement sources Blender evaluates, with the defaults: ours (the operator's whole job, "
             f"median of {GOAL_BAKES} bakes after a first one, the compile stage apart) against Cycles baking "
             "Selected to Active a high-poly displaced the same way, in one process per size; each round "
             "printed, the ratio the rounds' median (target at least "
             f"{TARGET_SOURCES_SPEEDUP:.0f}x for both). Node group: the starter group (a Noise Texture of the "
             f"position into Height) on the demo sphere, against a {SUBDIVISION_LEVELS}-level copy displaced by "
             "a Set Position modifier driven by the group's Height along the normal (applied, built once): "
             "Cycles' bake step alone. Material: a Noise Texture into a Displacement node on a "
             f"{MATERIAL_SEGMENTS} x {MATERIAL_RINGS} UV sphere, against a Catmull-Clark copy (applied, built "
             "in each round) with the material's true displacement (displacement method Displacement): "
             "Cycles' build plus bake step.", "",
             "| size | round | group: ours (s) | group: Cycles bake step (s) | group ratio | material: ours (s) "
             "| material: Cycles build (s) | material: Cycles bake step (s) | material ratio |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    verdicts, notes = [], []
    for size, r in sorted(results.items()):
        ratios = {"node group": [], "material": []}
        for row in r["rounds"]:
            cycles_material = row["material_cycles_build"] + row["material_cycles_bake"]
            ratios["node group"].append(row["nodes_cycles_bake"] / row["nodes"])
            ratios["material"].append(cycles_material / row["material"])
            lines.append(f"| {size} | {row['round']} | {row['nodes']:.2f} | {row['nodes_cycles_bake']:.2f} | "
                         f"{ratios['node group'][-1]:.1f}x | {row['material']:.2f} | "
                         f"{row['material_cycles_build']:.2f} | {row['material_cycles_bake']:.2f} | "
                         f"{ratios['material'][-1]:.1f}x |")
        med = {k: _median(v) for k, v in ratios.items()}
        lines.append(f"| {size} | median | | | **{med['node group']:.1f}x** | | | | **{med['material']:.1f}x** |")
        for k, v in med.items():
            verdicts.append(f"{k} at {size}: {v:.1f}x ({'met' if v >= TARGET_SOURCES_SPEEDUP else 'NOT met'})")
        notes.append(f"- At {size}: the group's high-poly {r['nodes_triangles']:,} triangles, built (subdivided, "
                     f"displaced, applied) in {r['nodes_build']:.2f} s; the material's {r['levels']} levels, "
                     f"{r['material_vertices']:,} vertices for {r['texels']:,} texels, {r['material_triangles']:,} "
                     "triangles.")
    lines += [""] + notes + ["", "Sources' goals: " + "; ".join(verdicts) + "."]
    return "\n".join(lines)


def _bake_py(args, env=None, cwd=None, script=None):
    """bake.py in a fresh process: (wall s, its printed steps {mesh, bake}, seconds to its first
    progress line or None)."""
    cmd = [sys.executable, script or os.path.join(ROOT, "bake.py"), "--", *args]
    t0 = time.perf_counter()
    # DNB_ACCEL as a user has it (unset: the compiled path once numba's cache holds the kernels)
    # unless ``env`` sets it
    base = {k: v for k, v in os.environ.items() if k != "DNB_ACCEL"}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=cwd,
                            env={**base, **(env or {})})
    first, lines = None, []
    for line in proc.stdout:
        if first is None and line.startswith("bake:"):
            first = time.perf_counter() - t0
        lines.append(line)
    proc.wait()
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError("".join(lines[-20:]))
    steps = {}
    for line in lines:
        if line.strip().startswith("steps (s):"):
            for part in line.split(":", 1)[1].split(","):
                name, value = part.split()
                steps[name] = float(value)
    return wall, steps, first


def worker_fresh(size, repeats):
    """bake.py in fresh processes (as users and farm jobs run it), one warm-up process first (with
    DNB_ACCEL=numba: it compiles what numba's cache lacks), the measured ones as a user runs them:
    the dense sphere (DENSE_SEGMENTS x DENSE_RINGS) against the demo, the defaults and the paper's
    configuration; and the first bake after installing: a new copy of the project with both
    caches empty (numba's beside the code, the expressions' and the kernels' marker in
    DNB_CACHE_DIR), against the same command again."""
    _load_package()
    from displaced_normals.core.expression import PAPER_EXPRESSION
    folder = tempfile.mkdtemp(prefix="dnb_fresh_")
    try:
        blend = os.path.join(folder, "dense.blend")
        code = (f"import bpy\nbpy.ops.wm.read_homefile(app_template='')\n"
                "[bpy.data.objects.remove(o) for o in list(bpy.data.objects)]\n"
                f"bpy.ops.mesh.primitive_uv_sphere_add(segments={DENSE_SEGMENTS}, ring_count={DENSE_RINGS})\n"
                "bpy.context.active_object.name = 'Dense'\nbpy.context.active_object.data.shade_smooth()\n"
                f"bpy.ops.wm.save_as_mainfile(filepath={blend!r})\n")
        subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, timeout=600)
        paper = ["--method", "paper", "--margin-type", "extend"]
        cases = {("dense", "defaults"): ["--blend", blend, "--object", "Dense", "--expr", PAPER_EXPRESSION],
                 ("demo", "defaults"): ["--demo"]}
        cases[("dense", "paper")] = cases[("dense", "defaults")] + paper
        cases[("demo", "paper")] = cases[("demo", "defaults")] + paper
        out = {"cases": {}}
        for (which, config), args in cases.items():
            args = [*args, "--size", str(size)]
            _bake_py(args, env={"DNB_ACCEL": "numba"})  # the warm-up process: compiles what the cache lacks
            runs = [_bake_py(args)[1] for _ in range(repeats)]
            out["cases"][f"{which} {config}"] = {k: _median([r[k] for r in runs]) for k in ("mesh", "bake")}
            print(f"# fresh {which} {config}: bake step {out['cases'][f'{which} {config}']['bake']:.2f} s",
                  file=sys.stderr, flush=True)
        copy = os.path.join(folder, "copy")
        shutil.copytree(ROOT, copy, ignore=shutil.ignore_patterns(".git", ".venv*", "__pycache__", "out", "dist",
                                                                  "*.pyc"))
        env = {"DNB_CACHE_DIR": os.path.join(folder, "cache")}
        script = os.path.join(copy, "bake.py")
        first = _bake_py(["--demo"], env=env, script=script)
        second = _bake_py(["--demo"], env=env, script=script)
        out["first"] = {"wall": first[0], "line": first[2], "bake": first[1].get("bake")}
        out["second"] = {"wall": second[0], "line": second[2], "bake": second[1].get("bake")}
        return {"method": "fresh", "size": size, "repeats": repeats, **out}
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def report_fresh(r):
    c = r["cases"]
    lines = ["", f"bake.py in fresh processes at {r['size']} (one warm-up process, then the median of "
             f"{r['repeats']}; the bake step it prints, the mesh step beside it):", "",
             "| case | mesh step (s) | bake step (s) | against the demo |", "|---|---:|---:|---:|"]
    verdicts = []
    for config in ("defaults", "paper"):
        demo = c[f"demo {config}"]["bake"]
        for which in ("demo", "dense"):
            case = c[f"{which} {config}"]
            lines.append(f"| {which}, {config} | {case['mesh']:.2f} | {case['bake']:.2f} | "
                         f"{case['bake'] / demo:.2f}x |")
        ratio = c[f"dense {config}"]["bake"] / demo
        verdicts.append(f"dense {config} {ratio:.2f}x ({'met' if ratio <= TARGET_FRESH_DENSE_RATIO else 'NOT met'})")
    f, s = r["first"], r["second"]
    ratio = f["wall"] / s["wall"]
    late = (f["line"] or float("inf")) - (s["line"] or 0.0)
    lines += ["", f"The first bake after installing (`bake.py -- --demo` from a new copy of the project, both caches "
              f"empty): {f['wall']:.1f} s, its first progress line at {fmt(f['line'], 1)} s; the same command again: "
              f"{s['wall']:.1f} s, at {fmt(s['line'], 1)} s: {ratio:.1f}x (target at most "
              f"{TARGET_FIRST_BAKE_RATIO:.0f}x: {'met' if ratio <= TARGET_FIRST_BAKE_RATIO else 'NOT met'}), its "
              f"first line {late:.1f} s later (target at most {TARGET_FIRST_LINE_SECONDS:.0f} s: "
              f"{'met' if late <= TARGET_FIRST_LINE_SECONDS else 'NOT met'}).",
              "", "Goals: " + "; ".join(verdicts) + "."]
    return "\n".join(lines)


# ----------------------------------------------------------------------------- driver

def run_worker(args, expression=None, env=None):
    """Run one measurement in a fresh interpreter; returns its JSON result. The compiled path
    unless ``env`` says DNB_ACCEL=numpy: DNB_ACCEL=numba, so that a checkout's first run
    compiles the kernels (a compile stage of its own) rather than bake by numpy while numba's
    cache is cold."""
    cmd = [sys.executable, os.path.abspath(__file__)]
    if expression:
        cmd += ["--expression", expression]
    cmd += ["--worker"] + args
    proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "DNB_ACCEL": "numba", **(env or {})})
    for line in reversed(proc.stdout.splitlines()):
        if line.startswith("RESULT "):
            return json.loads(line[len("RESULT "):])
    sys.stderr.write(proc.stdout[-4000:] + proc.stderr[-4000:])
    raise RuntimeError(f"benchmark worker {' '.join(args)} failed (exit {proc.returncode})")


def agreement(ours_file, cycles_file):
    """Angles (degrees) between our map and Cycles' on covered texels two texels from an island
    border: median and 90th percentile."""
    import numpy as np

    from helpers import colour_angle_deg
    o = np.load(ours_file)
    c = np.load(cycles_file)["colours"]
    mask = o["coverage"].copy()
    for _ in range(2):
        p = np.pad(mask, 1)
        h, w = mask.shape
        mask = np.logical_and.reduce([p[dy:dy + h, dx:dx + w] for dy in range(3) for dx in range(3)])
    angles = colour_angle_deg(o["colours"][mask], c[mask])
    return {"median": float(np.median(angles)), "p90": float(np.percentile(angles, 90))}


def _median(values):
    return statistics.median(values)


def summarize_ours(r):
    """Medians of a worker's bakes; the compile stage (numba importing and compiling, or reading
    its cache: the first bake after start-up only) is taken out of the wall time and kept apart."""
    runs = r["runs"]
    stages = sorted({k for run in runs for k in run["stages"]})
    steps = sorted({k for run in runs for k in run["steps"]})
    return {
        "total": _median([run["wall"] - run["stages"].get("compile", 0.0) for run in runs]),
        "compile": runs[0]["stages"].get("compile", 0.0),
        "path": runs[0].get("path", ""),
        "first": runs[0]["wall"],
        "stages": {k: _median([run["stages"].get(k, 0.0) for run in runs]) for k in stages},
        "steps": {k: _median([run["steps"].get(k, 0.0) for run in runs]) for k in steps},
        "peak": r["peak_first_mb"] - r["baseline_mb"],
        "peak_rebake": r["peak_mb"] - r["baseline_mb"],
        "baseline": r["baseline_mb"],
        "covered": runs[0]["covered"],
    }


def fmt(x, digits=2):
    return "–" if x is None else f"{x:.{digits}f}"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", default=None, help="comma-separated map sizes (default 1024,2048,4096)")
    p.add_argument("--no-cycles", action="store_true", help="only time our bake")
    p.add_argument("--quick", action="store_true",
                   help="a smoke run: sizes 256,512 (unless --sizes), one bake each, Cycles at the smallest only")
    p.add_argument("--repeats", type=int, default=None,
                   help="bakes per size for our timings (default 3, 1 with --quick)")
    p.add_argument("--expression", default=None,
                   help="another displacement for both bakers (default: the paper's); a height moves along the normal")
    p.add_argument("--no-nodes", action="store_true", help="skip the node-group evaluation cost")
    p.add_argument("--no-material", action="store_true", help="skip the material evaluation cost")
    p.add_argument("--no-quality", action="store_true",
                   help="skip the margin types and samples per texel against the default bake")
    p.add_argument("--no-methods", action="store_true", help="skip the smooth method's cost against the paper's")
    p.add_argument("--no-fragmented", action="store_true",
                   help=f"skip the margin's share on fragmented UVs (the islands object at {FRAGMENTED_SIZE}, Extend)")
    p.add_argument("--no-dense", action="store_true",
                   help=f"skip the million-triangle mesh against the demo at {DENSE_SIZE}")
    p.add_argument("--no-memory", action="store_true",
                   help=f"skip bake.py's peak memory at {MEMORY_SIZE} against {MEMORY_SMALL}")
    p.add_argument("--no-numpy", action="store_true", help="skip the numpy path's timings beside the compiled path's")
    p.add_argument("--worker", nargs="+", help=argparse.SUPPRESS)
    p.add_argument("--batch", action="store_true", help="only the batch section: 16 jobs on 1 and 2 workers and Dask")
    p.add_argument("--no-batch", action="store_true", help="skip the batch section")
    p.add_argument("--batch-size", type=int, default=BATCH_SIZE, help=f"map size of the batch's jobs ({BATCH_SIZE})")
    p.add_argument("--goals", action="store_true",
                   help="only the goals of fast defaults: the rounds against Cycles and bake.py in fresh processes")
    p.add_argument("--no-goals", action="store_true", help="skip the goals section")
    p.add_argument("--no-sources-goals", action="store_true",
                   help="skip the goals of the node group and the material against Cycles (in the goals section)")
    p.add_argument("--maps-cost", action="store_true",
                   help="only the cost of each map beside the displaced normal map (the demo at 1024, 5 rounds)")
    p.add_argument("--sources-goals", action="store_true",
                   help=f"only the goals of the node group and the material against Cycles (sizes up to "
                        f"{SOURCES_MAX_SIZE})")
    args = p.parse_args(argv)
    if args.batch:
        print(report_batch(run_batch(args.batch_size)))
        return 0
    if args.maps_cost and not args.worker:
        size = int((args.sizes or "1024").split(",")[0])
        print(report_maps(run_worker(["maps", str(size), "-", str(args.repeats or 5)])))
        return 0
    if args.sources_goals and not args.worker:
        print(run_sources(args))
        return 0
    if args.goals and not args.worker:
        print(run_goals(args))
        return 0

    if args.worker:
        kind, size, save = args.worker[0], int(args.worker[1]), args.worker[2]
        if kind == "ours":
            result = worker_ours(size, int(args.worker[3]), save, args.expression)
        elif kind == "nodes":
            result = worker_nodes(size)
        elif kind == "material":
            result = worker_material(size)
        elif kind == "quality":
            result = worker_quality(size, int(args.worker[3]))
        elif kind == "methods":
            result = worker_methods(size, int(args.worker[3]), args.expression)
        elif kind == "fragmented":
            result = worker_quality(size, int(args.worker[3]), [FRAGMENTED_CASE])
        elif kind == "dense":
            result = worker_dense(size, int(args.worker[3]))
        elif kind == "memory":
            result = worker_memory(size)
        elif kind == "goals":
            result = worker_goals(size, int(args.worker[3]))
        elif kind == "maps":
            result = worker_maps(size, int(args.worker[3]))
        elif kind == "sources":
            result = worker_sources(size, int(args.worker[3]))
        elif kind == "fresh":
            result = worker_fresh(size, int(args.worker[3]))
        else:
            result = worker_cycles(size, save, args.expression)
        print("RESULT " + json.dumps(result), flush=True)
        return 0

    sizes = [int(s) for s in (args.sizes or ("256,512" if args.quick else "1024,2048,4096")).split(",")]
    repeats = args.repeats or (1 if args.quick else 3)
    started = time.perf_counter()
    ours, cycles = {}, {}
    tmp = tempfile.mkdtemp(prefix="dnb_bench_")

    def saved(kind, size):
        return os.path.join(tmp, f"{kind}_{size}.npz")

    numpy_path = {}
    for size in sizes:
        print(f"# ours {size}x{size} ({repeats} bakes)...", file=sys.stderr, flush=True)
        ours[size] = summarize_ours(run_worker(["ours", str(size), saved("ours", size), str(repeats)], args.expression))
        if not args.no_numpy:
            print(f"# ours, the numpy path, {size}x{size} ({repeats} bakes)...", file=sys.stderr, flush=True)
            numpy_path[size] = summarize_ours(run_worker(["ours", str(size), "-", str(repeats)], args.expression,
                                                         env={"DNB_ACCEL": "numpy"}))
    if not args.no_cycles:
        previous = None
        for size in (sizes[:1] if args.quick else sizes):
            if previous is not None:
                estimate = cycles[previous]["bake"] * (size / previous) ** 2
                if estimate > CYCLES_BUDGET_SECONDS:
                    print(f"# Cycles {size}x{size} skipped: about {estimate:.0f} s expected", file=sys.stderr)
                    continue
            print(f"# Cycles {size}x{size}...", file=sys.stderr, flush=True)
            cycles[size] = run_worker(["cycles", str(size), saved("cycles", size)], args.expression)
            cycles[size]["agreement"] = agreement(saved("ours", size), saved("cycles", size))
            previous = size
    nodes = {}
    if not args.no_nodes:
        for size in sizes[:2]:
            print(f"# node group {size}x{size}...", file=sys.stderr, flush=True)
            nodes[size] = run_worker(["nodes", str(size), "-"])
    material = {}
    if not args.no_material:
        for size in sizes[:2]:
            print(f"# material {size}x{size}...", file=sys.stderr, flush=True)
            material[size] = run_worker(["material", str(size), "-"])
    quality = None
    if not args.no_quality:
        size = min(QUALITY_SIZE, max(sizes))
        print(f"# margin types and samples {size}x{size}...", file=sys.stderr, flush=True)
        quality = run_worker(["quality", str(size), "-", str(repeats)])
    methods = {}
    if not args.no_methods:
        for size in sizes[:2]:
            print(f"# smooth against paper {size}x{size}...", file=sys.stderr, flush=True)
            methods[size] = run_worker(["methods", str(size), "-", str(repeats)], args.expression)
    fragmented = None
    if not args.no_fragmented:
        size = min(FRAGMENTED_SIZE, max(sizes))
        print(f"# fragmented UVs {size}x{size}...", file=sys.stderr, flush=True)
        fragmented = run_worker(["fragmented", str(size), "-", str(repeats)])
    dense = None
    if not args.no_dense and DENSE_SIZE in ours:
        print(f"# dense mesh {DENSE_SIZE}x{DENSE_SIZE}...", file=sys.stderr, flush=True)
        dense = run_worker(["dense", str(DENSE_SIZE), "-", str(repeats)])
    memory = None
    if not args.no_memory:
        print(f"# memory at {MEMORY_SIZE} and {MEMORY_SMALL}...", file=sys.stderr, flush=True)
        memory = [run_worker(["memory", str(size), "-"]) for size in (MEMORY_SIZE, MEMORY_SMALL)]
    shutil.rmtree(tmp, ignore_errors=True)
    elapsed = time.perf_counter() - started
    print(report(sizes, ours, cycles, repeats, elapsed, args.expression, numpy_path))
    if not args.no_goals:
        print(run_goals(args))
    if dense:
        print(report_dense(dense, ours[DENSE_SIZE]))
    if memory:
        print(report_memory(*memory))
    if nodes:
        print(report_nodes(nodes))
    if not args.no_batch:
        print(report_batch(run_batch(256 if args.quick else args.batch_size)))
    if material:
        print(report_material(material))
    if quality:
        print(report_quality(quality, repeats))
    if methods:
        print(report_methods(methods))
    if fragmented:
        print(report_fragmented(fragmented, repeats))
    return 0


def run_goals(args):
    """The goals section: the rounds at each size, then bake.py in fresh processes."""
    sizes = [int(x) for x in (args.sizes or ("256,512" if args.quick else "1024,2048,4096")).split(",")]
    results = {}
    for size in sizes:
        print(f"# goals {size}x{size} ({GOAL_ROUNDS} rounds)...", file=sys.stderr, flush=True)
        results[size] = run_worker(["goals", str(size), "-", str(GOAL_ROUNDS)])
    out = report_goals(results)
    if not args.no_sources_goals:
        print(out, flush=True)
        out = run_sources(args)
    if not args.no_dense:
        print(out, flush=True)
        print(f"# bake.py in fresh processes at {DENSE_SIZE}...", file=sys.stderr, flush=True)
        out = report_fresh(run_worker(["fresh", str(DENSE_SIZE), "-", "3"]))
    return out


def run_sources(args):
    """The sources' goals at each size up to SOURCES_MAX_SIZE (1024 and 2048 by default)."""
    sizes = [int(x) for x in (args.sizes or ("256,512" if args.quick else "1024,2048")).split(",")]
    results = {}
    for size in [s for s in sizes if s <= SOURCES_MAX_SIZE]:
        print(f"# sources {size}x{size} ({GOAL_ROUNDS} rounds)...", file=sys.stderr, flush=True)
        results[size] = run_worker(["sources", str(size), "-", str(GOAL_ROUNDS)])
    return report_sources(results) if results else ""


# ----------------------------------------------------------------------------- batch

BATCH_JOBS = 16
BATCH_SIZE = 512
BATCH_RUNNERS = (("1 local worker", ["--workers", "1"]), ("2 local workers", ["--workers", "2"]),
                 ("Dask LocalCluster, 2 workers", ["--dask", "local:2"]))


def _batch_scene(folder):
    """A .blend of 16 smooth UV spheres (32 x 16), and a job file baking each into its own EXR."""
    code = (f"import bpy, sys; sys.path.insert(0, {ROOT!r}); import bake; bake.load_package()\n"
            "bpy.ops.wm.read_homefile(app_template='')\n"
            "[bpy.data.objects.remove(o) for o in list(bpy.data.objects)]\n"
            f"for i in range({BATCH_JOBS}):\n"
            "    bpy.ops.mesh.primitive_uv_sphere_add(segments=32, ring_count=16, location=(3 * i, 0, 0))\n"
            "    bpy.context.active_object.name = f'Rock{i:02d}'\n"
            "    bpy.context.active_object.data.shade_smooth()\n"
            f"bpy.ops.wm.save_as_mainfile(filepath={os.path.join(folder, 'rocks.blend')!r})\n")
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, timeout=300)


def run_batch(size):
    """Wall time of bake.py --jobs over 16 jobs (16 objects of one .blend) per runner."""
    folder = tempfile.mkdtemp(prefix="dnb_batch_")
    _batch_scene(folder)
    with open(os.path.join(folder, "jobs.toml"), "w") as f:
        f.write(f'[defaults]\nblend = "rocks.blend"\nsize = {size}\nexpr = "0.02 * sin(40 * u) * sin(20 * v)"\n')
        for i in range(BATCH_JOBS):
            f.write(f'[[job]]\nobject = "Rock{i:02d}"\noutput = "out/rock{i:02d}.exr"\n')
    out = []
    for label, runner in BATCH_RUNNERS:
        shutil.rmtree(os.path.join(folder, "out"), ignore_errors=True)
        os.mkdir(os.path.join(folder, "out"))
        print(f"# batch: {label}...", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, os.path.join(ROOT, "bake.py"), "--", "--jobs", "jobs.toml", *runner,
                               "--quiet", "--report", "report.json"], cwd=folder, capture_output=True, text=True,
                              timeout=1800)
        wall = time.perf_counter() - t0
        with open(os.path.join(folder, "report.json")) as f:
            jobs = json.load(f)["jobs"]
        done = sum(j["status"] == "done" for j in jobs)
        out.append({"label": label, "wall": wall, "done": done, "code": proc.returncode,
                    "job_seconds": sum(j["seconds"] for j in jobs)})
    shutil.rmtree(folder, ignore_errors=True)
    return {"size": size, "runs": out}


def report_batch(batch):
    lines = [f"\nBatch: {BATCH_JOBS} jobs (one .blend, 16 spheres of 960 triangles, {batch['size']}x{batch['size']}, "
             "EXR each), bake.py --jobs, wall time from start to exit:\n",
             "| runner | wall (s) | jobs per minute | jobs done | job seconds summed |", "|---|---:|---:|---:|---:|"]
    for r in batch["runs"]:
        lines.append(f"| {r['label']} | {r['wall']:.1f} | {60 * BATCH_JOBS / r['wall']:.0f} | {r['done']}/{BATCH_JOBS} "
                     f"| {r['job_seconds']:.1f} |")
    return "\n".join(lines)


def report(sizes, ours, cycles, repeats, elapsed, expression=None, numpy_path=None):
    import platform
    lines = []
    cpu = os.cpu_count()
    what = f"the displacement `{expression}`" if expression else "the paper's displacement"
    lines.append(f"Demo: 192 x 100 UV sphere (38,016 triangles), {what}, tangent space, "
                 f"margin {MARGIN}, in the paper's configuration (its method, Extend margins, one sample; the "
                 f"defaults' own cost is the quality table's); {cpu} CPU cores, Python {platform.python_version()}, "
                 f"{_bpy_version()}. Ours: median of {repeats} bake(s) through the operator's code path. "
                 f"Cycles: CPU, 1 sample, Selected to Active from a {SUBDIVISION_LEVELS}-level "
                 f"Subdivision Surface copy displaced in numpy"
                 + (f" ({next(iter(cycles.values()))['triangles']:,} triangles)" if cycles else "") + ".")
    lines.append("")
    numpy_path = numpy_path or {}
    lines.append("| size | ours (s) | Cycles bake step (s) | Cycles end to end (s) | bake-step ratio "
                 "| end-to-end ratio | our peak MB above baseline | Cycles peak MB above baseline "
                 "| ours, numpy path (s) | numpy / ours |")
    lines.append("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for s in sizes:
        o = ours[s]
        c = cycles.get(s)
        n = numpy_path.get(s)
        bake = c["bake"] if c else None
        e2e = c["bake"] + c["build"] if c else None
        lines.append(f"| {s} | {fmt(o['total'])} | {fmt(bake)} | {fmt(e2e)} | "
                     f"{fmt(bake / o['total'], 1) + 'x' if c else '–'} | "
                     f"{fmt(e2e / o['total'], 1) + 'x' if c else '–'} | "
                     f"{o['peak']:.0f} | {fmt(c['peak_mb'] - c['baseline_mb'], 0) if c else '–'} | "
                     f"{fmt(n['total']) if n else '–'} | {fmt(n['total'] / o['total'], 1) + 'x' if n else '–'} |")
    lines.append("")
    first = ours[sizes[0]]
    lines.append(f"- Path: {first['path'] or 'unknown'}. Its compile stage (importing numba, reading its kernels "
                 f"from numba's cache or compiling them, compiling the expression) is left out of our times: "
                 + ", ".join(f"{ours[s]['compile']:.2f} s in the first bake at {s}" for s in sizes)
                 + " (each size runs in a fresh process)."
                 + (f" The numpy path: {next(iter(numpy_path.values()))['path']}." if numpy_path else ""))
    note = "- Our peak is the first bake's, the Blender image included"
    if repeats > 1:
        rebakes = ", ".join(f"{ours[s]['peak_rebake']:.0f} MB at {s}" for s in sizes)
        note += f"; baking again over the existing image ({repeats} bakes in one process) peaks at {rebakes}"
    lines.append(note + ".")
    if cycles:
        builds = "; ".join(f"at {s} {fmt(cycles[s]['build'])} s: "
                           f"subdivide {fmt(cycles[s]['build_parts']['subdivide'])}, "
                           f"displace {fmt(cycles[s]['build_parts']['displace'])}" for s in sizes if s in cycles)
        lines.append(f"- Cycles end to end = building the displaced high-poly ({builds}) + the bake step. "
                     "Cycles' peak covers both.")
        agree = "; ".join(f"median {c['agreement']['median']:.2f} deg, "
                          f"90th percentile {c['agreement']['p90']:.2f} deg at {s}" for s, c in cycles.items())
        lines.append(f"- Ours against Cycles' map, 2 texels in from island borders: {agree}. "
                     "For a displacement with tangential parts, as the paper's has (up to 0.05 units, many "
                     "periods of its sin(600uv) term), these are different maps by construction: we give each "
                     "texel the normal at its own displaced point, as the paper does, while Cycles casts the "
                     "texel's ray along the low-poly normal and meets some other displaced point. For heights "
                     "the two agree (tests/blender/test_cycles_reference.py; or try --expression with a height).")
    if len(cycles) < len(sizes) and cycles:
        lines.append("- Cycles was not run at " + ", ".join(str(s) for s in sizes if s not in cycles) + ".")

    stage_names = sorted({k for s in sizes for k in ours[s]["stages"]})
    step_names = ["mesh", "bake", "file", "images"]
    lines.append("")
    lines.append("Our time by step (s, wall) and by bake stage (s, summed over the worker threads):")
    lines.append("")
    lines.append("| size | " + " | ".join(step_names) + " | " + " | ".join(stage_names) + " |")
    lines.append("|---:|" + "---:|" * (len(step_names) + len(stage_names)))
    for s in sizes:
        o = ours[s]
        lines.append(f"| {s} | " + " | ".join(fmt(o["steps"].get(k, 0.0)) for k in step_names) + " | "
                     + " | ".join(fmt(o["stages"].get(k, 0.0)) for k in stage_names) + " |")

    lines.append("")
    lines.append("Growth with texel count (s per megatexel):")
    lines.append("")
    lines.append("| size | megatexels | ours s/Mtexel | Cycles bake s/Mtexel |")
    lines.append("|---:|---:|---:|---:|")
    base = None
    growth_ok = True
    for s in sizes:
        mt = s * s / 1e6
        per = ours[s]["total"] / mt
        if base is None:
            base = per
        elif per > base * GROWTH_SLACK:
            growth_ok = False
        c = cycles.get(s)
        lines.append(f"| {s} | {mt:.2f} | {per:.3f} | {fmt(c['bake'] / mt, 3) if c else '–'} |")

    lines.append("")
    lines.append("Targets:")
    lines.append("")
    for s in sizes:
        if s in cycles:
            ratio = cycles[s]["bake"] / ours[s]["total"]
            lines.append(f"- ours at {s} at least {TARGET_SPEEDUP:.0f}x faster than the Cycles bake step: "
                         f"{ratio:.1f}x, {'met' if ratio >= TARGET_SPEEDUP else 'NOT met'}")
        else:
            lines.append(f"- speed-up at {s}: not measured (Cycles not run at this size)")
    if len(sizes) > 1:
        lines.append(f"- time grows no faster than texel count (s/Mtexel within {GROWTH_SLACK:.2f}x of the "
                     f"smallest size): {'met' if growth_ok else 'NOT met'}")
    if 4096 in ours:
        peak = ours[4096]["peak"]
        lines.append(f"- peak memory at 4096 under {TARGET_PEAK_MB_4096:.0f} MB above Blender's own: "
                     f"{peak:.0f} MB, {'met' if peak < TARGET_PEAK_MB_4096 else 'NOT met'}")
    lines.append("")
    load = os.getloadavg()
    lines.append(f"Benchmark wall time: {elapsed:.0f} s "
                 f"(load average at the end {load[0]:.2f}, {load[1]:.2f}, {load[2]:.2f}).")
    return "\n".join(lines)


def _bpy_version():
    try:
        out = subprocess.run([sys.executable, "-c", "import bpy; print(bpy.app.version_string)"],
                             capture_output=True, text=True, timeout=120)
        return "Blender " + out.stdout.strip().splitlines()[-1]
    except (OSError, subprocess.SubprocessError, IndexError):  # no interpreter, a timeout, no output
        return "Blender (version unknown)"


if __name__ == "__main__":
    sys.exit(main())
