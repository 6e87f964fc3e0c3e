"""Snapshots of baked maps, to prove a refactor leaves them unchanged bit for bit.

    python tools/map_snapshot.py bake --tree DIR --out OUTDIR [--blend REF/cases.blend]
                                      [--cases a,b] [--accel numpy,numba] [--check-path] [--keep-going]
    python tools/map_snapshot.py compare A_DIR B_DIR [--allow-coverage-udim]

``bake`` runs the checkout at DIR (its own ``bake.py``, each bake in a fresh process of
PYTHON) over a fixed set of cases and writes every case's multi-layer EXR (``--maps all``)
into OUTDIR: ``<case>-numpy.exr`` (``DNB_ACCEL=numpy``: the numpy path) and
``<case>-numba.exr`` (``DNB_ACCEL=numba``: the compiled path, compiling the kernels where the
tree's numba cache lacks them), UDIM cases
as ``<case>-<accel>.<tile>.exr``. First it builds OUTDIR/cases.blend (Suzanne with Smart UV
seams and a displacement material, a UV sphere, a grid whose UVs span tiles 1001 and 1002,
and the Geometry Nodes group "Bumps"; the sphere's faces in a canonical order, as Blender's
UV sphere orders them differently in every process), or copies ``--blend``'s (a reference
snapshot's, so both bake the same input). OUTDIR/manifest.json records the tree's commit, the
command lines and the times. Any failed bake.py run ends the tool with its stderr and exit
status 1 (``--keep-going``: after the other cases). ``--check-path`` runs bake.py without
``--quiet`` and checks its "path:" line: numba for the -numba cases, numpy for -numpy.

``compare`` reads every EXR of A_DIR and the same-named one of B_DIR with the OpenEXR module,
every part, layer and channel, and reports per file and layer whether the raw arrays are equal
bit for bit (same dtype and shape, NaNs equal), else how many texels differ and by how much at
most. Exit status 0 only when everything is equal; a missing (or extra) file, layer or channel
is a difference. ``--allow-coverage-udim``: the ``coverage`` layer of files whose name starts
with "udim" may differ in value (reported, not failing).

Standard library, numpy and OpenEXR only; run it with any Python that has them (the venv's).
"""

import argparse
import glob
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

PYTHON = "/work/main/.venv/bin/python"
SIZE = 512
BLEND = "cases.blend"
ACCELS = ("numpy", "numba")

# the expressions name the position Px Py Pz (bake.py refuses plain x y z)
SPHERE_EXPR = "0.05*sin(10*Px)*cos(7*Py)"
OFFSET_EXPR = "0.02*sin(9*Pz), 0.02*cos(8*Px), 0.03*sin(7*Py)"
SUZANNE_EXPR = "0.03*sin(12*Px)*sin(9*Pz)"
TILES_EXPR = "0.05*sin(6*Px)"

# name -> bake.py options besides --blend, --maps, --size, --output, --quiet
CASES = {
    "expr-smooth-tangent": ["--object", "Sphere", "--expr", SPHERE_EXPR],
    "expr-paper-object": ["--object", "Sphere", "--expr", SPHERE_EXPR,
                          "--method", "paper", "--space", "object", "--margin-type", "extend"],
    "expr-paper-blur": ["--object", "Sphere", "--expr", SPHERE_EXPR, "--method", "paper", "--blur", "2"],
    "expr-offset": ["--object", "Sphere", "--expr", OFFSET_EXPR],
    "seams-smooth": ["--object", "Suzanne", "--expr", SUZANNE_EXPR],
    "seams-paper-extend": ["--object", "Suzanne", "--expr", SUZANNE_EXPR,
                           "--method", "paper", "--margin-type", "extend"],
    "samples4": ["--object", "Suzanne", "--expr", SUZANNE_EXPR, "--samples", "4"],
    "directx-vertex": ["--object", "Suzanne", "--expr", SUZANNE_EXPR,
                       "--green", "directx", "--bitangent", "vertex"],
    "udim": ["--object", "Tiles", "--expr", TILES_EXPR, "--udim"],
    "udim-samples": ["--object", "Tiles", "--expr", TILES_EXPR, "--udim", "--samples", "4"],
    "nodegroup": ["--object", "Sphere", "--node-group", "Bumps"],
    "nodegroup-paper": ["--object", "Sphere", "--node-group", "Bumps", "--method", "paper"],
    "material": ["--object", "Suzanne", "--material"],
}
# the tiles the UDIM cases must write
UDIM_TILES = ("1001", "1002")

BUILD_SCRIPT = r'''
import sys
import bpy

path = sys.argv[-1]
bpy.ops.wm.read_homefile(app_template="")
for obj in list(bpy.data.objects):
    bpy.data.objects.remove(obj, do_unlink=True)


def finish(name, location):
    obj = bpy.context.active_object
    obj.name = obj.data.name = name
    obj.location = location
    obj.data.shade_smooth()
    return obj


# Suzanne: Smart UV Project (seams), a displacement material (Noise Fac -> Displacement Height)
bpy.ops.mesh.primitive_monkey_add()
suzanne = finish("Suzanne", (0.0, 0.0, 0.0))
bpy.ops.object.mode_set(mode='EDIT')
bpy.ops.mesh.select_all(action='SELECT')
bpy.ops.uv.smart_project()
bpy.ops.object.mode_set(mode='OBJECT')
mat = bpy.data.materials.new("NoiseDisplacement")
if mat.node_tree is None:  # Blender before 5.0 makes node-less materials
    mat.use_nodes = True
nt = mat.node_tree
out = next(n for n in nt.nodes if n.bl_idname == 'ShaderNodeOutputMaterial')
noise = nt.nodes.new('ShaderNodeTexNoise')
noise.inputs["Scale"].default_value = 4.0
disp = nt.nodes.new('ShaderNodeDisplacement')
nt.links.new(noise.outputs["Fac"], disp.inputs["Height"])
nt.links.new(disp.outputs["Displacement"], out.inputs["Displacement"])
suzanne.data.materials.append(mat)

# Sphere: 48 segments, 24 rings, its own UVs. Blender (5.3 at least) orders the sphere's faces
# differently in every process (its vertices alike), which moves the baked maps by a few units in
# the last place: the faces are put in a canonical order (each face's loops from its lowest vertex
# index, the faces sorted by their vertex indices), their UVs kept.
bpy.ops.mesh.primitive_uv_sphere_add(segments=48, ring_count=24, calc_uvs=True)
sphere = bpy.context.active_object
old = sphere.data
uv_old = old.uv_layers.active
faces = []
for poly in old.polygons:
    idx = list(poly.vertices)
    uvs = [tuple(uv_old.data[i].uv) for i in poly.loop_indices]
    r = idx.index(min(idx))
    faces.append((idx[r:] + idx[:r], uvs[r:] + uvs[:r]))
faces.sort(key=lambda f: f[0])
mesh = bpy.data.meshes.new("Sphere")
mesh.from_pydata([tuple(v.co) for v in old.vertices], [], [f[0] for f in faces])
uv_new = mesh.uv_layers.new(name=uv_old.name)
for poly, (_, uvs) in zip(mesh.polygons, faces):
    for i, uv in zip(poly.loop_indices, uvs):
        uv_new.data[i].uv = uv
mesh.validate()
sphere.data = mesh
bpy.data.meshes.remove(old)
finish("Sphere", (3.0, 0.0, 0.0))

# Tiles: a 16 x 16 grid, u scaled by 2: UDIM tiles 1001 and 1002
bpy.ops.mesh.primitive_grid_add(x_subdivisions=16, y_subdivisions=16, size=2, calc_uvs=True)
tiles = finish("Tiles", (-3.0, 0.0, 0.0))
for loop in tiles.data.uv_layers.active.data:
    loop.uv = (loop.uv[0] * 2.0, loop.uv[1])
us = [d.uv[0] for d in tiles.data.uv_layers.active.data]
vs = [d.uv[1] for d in tiles.data.uv_layers.active.data]
assert abs(min(us)) < 1e-6 and abs(max(us) - 2) < 1e-6 and abs(min(vs)) < 1e-6 and abs(max(vs) - 1) < 1e-6, \
    (min(us), max(us), min(vs), max(vs))

# "Bumps": Height = 0.05 * sin(10 Px) * cos(7 Py), as tests/blender/test_node_groups.py builds groups
g = bpy.data.node_groups.new("Bumps", 'GeometryNodeTree')
for n in ("Position", "Normal", "UV"):
    g.interface.new_socket(n, in_out='INPUT', socket_type='NodeSocketVector')
g.interface.new_socket("Height", in_out='OUTPUT', socket_type='NodeSocketFloat')
gin, gout = g.nodes.new('NodeGroupInput'), g.nodes.new('NodeGroupOutput')


def math(op, a, b=None):
    n = g.nodes.new('ShaderNodeMath')
    n.operation = op
    for i, x in enumerate((a, b)):
        if x is None:
            continue
        if isinstance(x, (int, float)):
            n.inputs[i].default_value = x
        else:
            g.links.new(x, n.inputs[i])
    return n.outputs[0]


sep = g.nodes.new('ShaderNodeSeparateXYZ')
g.links.new(gin.outputs["Position"], sep.inputs[0])
wave = math('MULTIPLY', math('SINE', math('MULTIPLY', sep.outputs[0], 10.0)),
            math('COSINE', math('MULTIPLY', sep.outputs[1], 7.0)))
g.links.new(math('MULTIPLY', wave, 0.05), gout.inputs["Height"])
g.use_fake_user = True

bpy.context.view_layer.objects.active = suzanne
bpy.ops.wm.save_as_mainfile(filepath=path)

# a digest of each object's geometry (vertices, loops, UVs, faces; as saved), to tell two
# snapshots baked from different input apart
import hashlib
import json
import numpy as np

digests = {}
for obj in sorted(bpy.data.objects, key=lambda o: o.name):
    me, h = obj.data, hashlib.sha256()
    for coll, attr, k, dt in ((me.vertices, "co", 3, np.float32), (me.loops, "vertex_index", 1, np.int32),
                              (me.uv_layers.active.data, "uv", 2, np.float32),
                              (me.polygons, "loop_start", 1, np.int32), (me.polygons, "use_smooth", 1, bool)):
        a = np.empty(len(coll) * k, dt)
        coll.foreach_get(attr, a)
        h.update(a.tobytes())
    h.update(np.array(obj.matrix_world, dtype=np.float32).tobytes())
    digests[obj.name] = h.hexdigest()[:16]
print("BUILT " + json.dumps({"blender": bpy.app.version_string, "geometry": digests}))
'''


# --------------------------------------------------------------------------- bake

class Failure(Exception):
    pass


def _env(accel):
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    env.pop("DNB_ACCEL", None)
    # numba: compiled whatever numba's cache of the tree holds (by default a tree's first bakes
    # take the numpy path until a process has compiled the kernels: core/compiled/warm_up.py)
    env["DNB_ACCEL"] = "numpy" if accel == "numpy" else "numba"
    return env


def _run(cmd, env, cwd):
    t0 = time.perf_counter()
    p = subprocess.run(cmd, env=env, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return p, time.perf_counter() - t0


def _report_failure(what, cmd, p):
    print(f"FAILED {what}: exit status {p.returncode}", file=sys.stderr)
    print("  command: " + subprocess.list2cmdline(cmd), file=sys.stderr)
    if p.stdout.strip():
        print("  stdout:\n" + p.stdout.rstrip(), file=sys.stderr)
    print("  stderr:\n" + (p.stderr.rstrip() or "(empty)"), file=sys.stderr)


def _git_head(tree):
    try:
        p = subprocess.run(["git", "-C", tree, "rev-parse", "HEAD"], capture_output=True, text=True)
        head = p.stdout.strip() if p.returncode == 0 else ""
        p = subprocess.run(["git", "-C", tree, "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True)
        dirty = bool(p.stdout.strip()) if p.returncode == 0 else None
        return head, dirty
    except OSError:
        return "", None


def build_blend(python, out, cwd, reuse=None):
    """OUTDIR/cases.blend, built (or copied from ``reuse``); returns its path and what the build
    reported (Blender's version, a digest of each object's geometry)."""
    path = os.path.join(out, BLEND)
    if reuse is None or os.path.abspath(reuse) != path:
        if os.path.exists(path):
            os.remove(path)
        if reuse is not None:
            shutil.copyfile(reuse, path)
    cmd = [python, "-c", BUILD_SCRIPT, path]
    if reuse is not None:
        # digest only: open the copy instead of building
        cmd = [python, "-c", "import bpy, sys; bpy.ops.wm.open_mainfile(filepath=sys.argv[-1], load_ui=False)\n"
               + BUILD_SCRIPT[BUILD_SCRIPT.index("import hashlib"):], path]
    p, seconds = _run(cmd, _env(None), cwd)
    info = {}
    for line in p.stdout.splitlines():
        if line.startswith("BUILT "):
            info = json.loads(line[len("BUILT "):])
    if p.returncode != 0 or not os.path.isfile(path) or not info:
        _report_failure(("reading " if reuse else "building ") + BLEND, cmd, p)
        raise Failure(BLEND)
    how = f"copied from {reuse}" if reuse else "built"
    print(f"{BLEND:<28} {how} in {seconds:.1f} s (Blender {info['blender']}; geometry "
          + ", ".join(f"{k} {v}" for k, v in info["geometry"].items()) + ")", flush=True)
    return path, info


def _outputs(out, name, udim):
    """The output option of a case, and the glob of the files it writes."""
    if udim:
        return os.path.join(out, f"{name}.<UDIM>.exr"), os.path.join(out, glob.escape(name) + ".[0-9]*.exr")
    path = os.path.join(out, name + ".exr")
    return path, glob.escape(path)


def _path_line(stdout):
    lines = [ln.strip()[len("path:"):].strip() for ln in stdout.splitlines() if ln.strip().startswith("path:")]
    return lines


def bake_case(python, tree, out, blend, case, accel, check_path, cwd):
    name = f"{case}-{accel}"
    options = CASES[case]
    udim = "--udim" in options
    output, pattern = _outputs(out, name, udim)
    for stale in glob.glob(pattern):
        os.remove(stale)
    cmd = [python, os.path.join(tree, "bake.py"), "--", "--blend", blend, *options,
           "--maps", "all", "--size", str(SIZE), "--output", output]
    if not check_path:
        cmd.append("--quiet")
    p, seconds = _run(cmd, _env(accel), cwd)
    record = {"case": name, "command": cmd, "DNB_ACCEL": "numpy" if accel == "numpy" else "numba",
              "seconds": round(seconds, 2), "returncode": p.returncode}
    if p.returncode != 0:
        _report_failure(name, cmd, p)
        raise Failure(name)
    files = sorted(os.path.basename(f) for f in glob.glob(pattern))
    record["files"] = files
    expected = [f"{name}.{t}.exr" for t in UDIM_TILES] if udim else [name + ".exr"]
    missing = [f for f in expected if f not in files]
    if missing:
        _report_failure(f"{name}: bake.py wrote no {', '.join(missing)}", cmd, p)
        raise Failure(name)
    note = ""
    if check_path:
        paths = _path_line(p.stdout)
        record["path"] = paths
        if not paths:
            note = "  (no 'path:' line to check)"
        elif not all(s.startswith(accel) for s in paths):
            _report_failure(f"{name}: bake.py took the path {paths!r}, not {accel}", cmd, p)
            raise Failure(name)
        else:
            note = "  path: " + "; ".join(paths)
    tiles = f" ({len(files)} files)" if udim else ""
    print(f"{name:<28} {seconds:6.1f} s{tiles}{note}", flush=True)
    return record


def cmd_bake(args):
    tree = os.path.abspath(args.tree)
    out = os.path.abspath(args.out)
    if not os.path.isfile(os.path.join(tree, "bake.py")):
        print(f"error: no bake.py in {tree}", file=sys.stderr)
        return 2
    cases = list(CASES) if not args.cases else [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = [c for c in cases if c not in CASES]
    accels = list(ACCELS) if not args.accel else [a.strip() for a in args.accel.split(",") if a.strip()]
    unknown += [a for a in accels if a not in ACCELS]
    if unknown:
        print(f"error: unknown case or path: {', '.join(unknown)} (cases: {', '.join(CASES)})", file=sys.stderr)
        return 2
    if args.blend and not os.path.isfile(args.blend):
        print(f"error: no such .blend file: {args.blend}", file=sys.stderr)
        return 2
    os.makedirs(out, exist_ok=True)
    head, dirty = _git_head(tree)
    print(f"tree {tree} at {head or '?'}{' (with uncommitted changes)' if dirty else ''}; out {out}", flush=True)
    manifest = {"tree": tree, "commit": head, "dirty": dirty, "python": args.python, "size": SIZE,
                "started": time.strftime("%Y-%m-%d %H:%M:%S"), "cases": []}
    failed = []
    t0 = time.perf_counter()
    # bake.py runs in an empty folder, so nothing depends on the caller's working directory
    with tempfile.TemporaryDirectory(prefix="map_snapshot_") as cwd:
        try:
            blend, info = build_blend(args.python, out, cwd, args.blend)
        except Failure:
            return 1
        manifest["blend"] = {"reused": os.path.abspath(args.blend) if args.blend else None, **info}
        for case in cases:
            for accel in accels:
                try:
                    manifest["cases"].append(bake_case(args.python, tree, out, blend, case, accel,
                                                       args.check_path, cwd))
                except Failure as exc:
                    failed.append(str(exc))
                    if not args.keep_going:
                        break
            if failed and not args.keep_going:
                break
    total = time.perf_counter() - t0
    manifest["seconds"] = round(total, 1)
    manifest["failed"] = failed
    with open(os.path.join(out, "manifest.json"), "w") as f:
        json.dump(manifest, f, indent=1)
    if failed:
        print(f"FAILED: {', '.join(failed)} ({total:.0f} s)", file=sys.stderr)
        return 1
    print(f"baked {len(manifest['cases'])} cases in {total:.0f} s into {out}", flush=True)
    return 0


# --------------------------------------------------------------------------- compare

def read_layers(path):
    """{layer: {channel: raw array}} of every part of an EXR ("part/layer" where it has several
    parts), and its header's other attributes."""
    import OpenEXR
    layers, header = {}, {}
    with OpenEXR.File(path, separate_channels=True) as f:
        parts = f.parts
        for i, part in enumerate(parts):
            prefix = ""
            if len(parts) > 1:
                prefix = (part.name() or str(i)) + "/"
            for key, channel in part.channels.items():
                layer, _, comp = key.rpartition(".")
                layers.setdefault(prefix + layer, {})[comp] = np.array(channel.pixels)
            for k, v in part.header.items():
                if k not in ("channels",):
                    header[prefix + k] = repr(v)
    return layers, header


def _compare_channel(a, b):
    """None when equal bit for bit, else (differing mask or None, max abs diff, note)."""
    if a.dtype != b.dtype:
        return (None, None, f"dtype {a.dtype} vs {b.dtype}")
    if a.shape != b.shape:
        return (None, None, f"shape {a.shape} vs {b.shape}")
    if a.dtype.kind == "f":
        # bit for bit: the values equal (NaNs equal to NaNs) and, beyond np.array_equal, the
        # same sign of zero (the bits of every non-NaN value)
        nan_a, nan_b = np.isnan(a), np.isnan(b)
        bits = np.dtype(f"u{a.dtype.itemsize}")
        same = (a.view(bits) == b.view(bits)) | (nan_a & nan_b)
        if same.all():
            return None
        diff = ~same
        both = diff & ~nan_a & ~nan_b
        with np.errstate(invalid="ignore", over="ignore"):
            err = np.abs(a[both].astype(np.float64) - b[both].astype(np.float64))
        notes = []
        nan_only = int((diff & (nan_a ^ nan_b)).sum())
        if nan_only:
            notes.append(f"{nan_only} NaN in one only")
        zeros = int((both & (a == b)).sum())
        if zeros:
            notes.append(f"{zeros} zero(s) of the other sign")
        return diff, float(err.max()) if err.size else float("nan"), ", ".join(notes)
    if np.array_equal(a, b):
        return None
    diff = a != b
    return diff, float(np.abs(a[diff].astype(np.float64) - b[diff].astype(np.float64)).max()), ""


def compare_layer(la, lb):
    """(equal, text) of one layer's channels."""
    if set(la) != set(lb):
        return False, f"channels {sorted(la)} vs {sorted(lb)}"
    mask, worst, notes, shape = None, 0.0, [], None
    for comp in sorted(la):
        r = _compare_channel(la[comp], lb[comp])
        shape = la[comp].shape
        if r is None:
            continue
        m, e, note = r
        if m is None:
            return False, f"channel {comp}: {note}"
        mask = m if mask is None else (mask | m)
        if e == e:  # not NaN
            worst = max(worst, e)
        if note:
            notes.append(f"{comp}: {note}")
    if mask is None:
        comps = [c for c in "RGBAY" if c in la] + sorted(c for c in la if c not in "RGBAY")
        return True, f"equal ({''.join(comps)}, {shape[1]}x{shape[0]})"
    n = int(mask.sum())
    return False, (f"DIFFERENT: {n} of {mask.size} texels ({100.0 * n / mask.size:.3g}%), "
                   f"max abs diff {worst:.6g}" + ("; " + "; ".join(notes) if notes else ""))


def _manifest(folder):
    try:
        with open(os.path.join(folder, "manifest.json")) as f:
            return json.load(f)
    except (OSError, ValueError):
        return {}


def _compare_manifests(a_dir, b_dir):
    """Notes (not differences) from the folders' manifest.json: the trees, and whether the
    .blend files held the same geometry (else map differences may come from the input)."""
    ma, mb = _manifest(a_dir), _manifest(b_dir)
    for label, m in (("A", ma), ("B", mb)):
        if m:
            print(f"{label} baked by {m.get('tree')} at {m.get('commit') or '?'}"
                  f"{' (with uncommitted changes)' if m.get('dirty') else ''}")
    ga, gb = (m.get("blend", {}).get("geometry") for m in (ma, mb))
    if ga and gb:
        differ = sorted(k for k in set(ga) | set(gb) if ga.get(k) != gb.get(k))
        print("the .blend files hold the same geometry" if not differ else
              f"NOTE: the .blend files hold different geometry for {', '.join(differ)}: "
              "their maps may differ for that reason, not the code's")


def cmd_compare(args):
    a_dir, b_dir = os.path.abspath(args.a), os.path.abspath(args.b)
    for d in (a_dir, b_dir):
        if not os.path.isdir(d):
            print(f"error: no such folder: {d}", file=sys.stderr)
            return 2
    names_a = sorted(os.path.basename(p) for p in glob.glob(os.path.join(glob.escape(a_dir), "*.exr")))
    names_b = sorted(os.path.basename(p) for p in glob.glob(os.path.join(glob.escape(b_dir), "*.exr")))
    if not names_a:
        print(f"error: no .exr file in {a_dir}", file=sys.stderr)
        return 2
    print(f"A {a_dir}\nB {b_dir}")
    _compare_manifests(a_dir, b_dir)
    failing, allowed, equal_files = [], [], 0
    for name in names_a:
        pb = os.path.join(b_dir, name)
        if not os.path.isfile(pb):
            print(f"{name}: MISSING in B")
            failing.append(name)
            continue
        try:
            la, ha = read_layers(os.path.join(a_dir, name))
            lb, hb = read_layers(pb)
        except (OSError, RuntimeError, ValueError) as exc:  # an unreadable file is a difference
            print(f"{name}: UNREADABLE: {type(exc).__name__}: {exc}")
            failing.append(name)
            continue
        file_ok, lines = True, []
        for layer in sorted(set(la) | set(lb)):
            label = layer or "(no layer name)"
            if layer not in lb:
                lines.append(f"  {label}: MISSING in B")
                file_ok = False
                continue
            if layer not in la:
                lines.append(f"  {label}: EXTRA in B (not in A)")
                file_ok = False
                continue
            ok, text = compare_layer(la[layer], lb[layer])
            if not ok and args.allow_coverage_udim and name.startswith("udim") \
                    and layer.rpartition("/")[2] == "coverage" and text.startswith("DIFFERENT"):
                allowed.append(f"{name}:{layer}")
                text += " (allowed by --allow-coverage-udim)"
                ok = True
            file_ok &= ok
            lines.append(f"  {label}: {text}")
        header_notes = sorted(k for k in set(ha) | set(hb) if ha.get(k) != hb.get(k))
        if header_notes:
            lines.append(f"  (header attributes differ, not compared: {', '.join(header_notes)})")
        state = "DIFFERENT" if not file_ok else "equal" if not any(a.startswith(name + ":") for a in allowed) \
            else "equal but for the allowed coverage layer"
        print(f"{name}: {state} ({len(la)} layers)")
        for line in lines:
            print(line)
        if file_ok:
            equal_files += 1
        else:
            failing.append(name)
    for name in names_b:
        if name not in names_a:
            print(f"{name}: EXTRA in B (not in A)")
            failing.append(name)
    print()
    if allowed:
        print(f"allowed differences (--allow-coverage-udim): {', '.join(allowed)}")
    if failing:
        print(f"DIFFERENT: {len(failing)} file(s): {', '.join(failing)}; {equal_files} of {len(names_a)} equal")
        return 1
    print(f"all {len(names_a)} files equal bit for bit" + (" (but for the allowed coverage layers)" if allowed else ""))
    return 0


def main(argv=None):
    p = argparse.ArgumentParser(prog="map_snapshot.py", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    b = sub.add_parser("bake", help="bake the fixed cases with the checkout DIR")
    b.add_argument("--tree", required=True, metavar="DIR", help="the checkout whose bake.py bakes")
    b.add_argument("--out", required=True, metavar="OUTDIR", help="folder of the .blend, the EXRs, manifest.json")
    b.add_argument("--python", default=PYTHON, help=f"the Python with bpy (default {PYTHON})")
    b.add_argument("--blend", metavar="FILE",
                   help=f"copy this {BLEND} (e.g. a reference snapshot's) instead of building one")
    b.add_argument("--cases", metavar="A,B", help=f"only these cases (default all: {', '.join(CASES)})")
    b.add_argument("--accel", metavar="numpy,numba", help="only these paths (default both)")
    b.add_argument("--check-path", action="store_true",
                   help="run bake.py without --quiet and check the path it reports (numba / numpy)")
    b.add_argument("--keep-going", action="store_true", help="bake the other cases after a failure")
    c = sub.add_parser("compare", help="compare the EXRs of two snapshot folders bit for bit")
    c.add_argument("a", metavar="A_DIR")
    c.add_argument("b", metavar="B_DIR")
    c.add_argument("--allow-coverage-udim", action="store_true",
                   help="the coverage layer of udim* files may differ (reported, not failing)")
    args = p.parse_args(argv)
    return cmd_bake(args) if args.command == "bake" else cmd_compare(args)


if __name__ == "__main__":
    sys.exit(main())
