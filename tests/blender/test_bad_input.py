"""Bad input, through both front ends: ``bake.py`` in a subprocess and the operator in the
bpy module.

The rule under test: bad input gets one clear line and changes nothing. ``bake.py`` exits 2
with exactly one ``error: ...`` line on stderr and no traceback; an existing ``--output``
file is byte-for-byte unchanged and no other file appears beside it. The operator is
cancelled with an error report (``bpy.ops`` raises RuntimeError carrying it); the image it
bakes into, every scene setting, every data-block and the output file are as they were.

Every case starts from a baseline that does bake (checked too, so the invariants are
not vacuous) and changes one thing.
"""

import os
import re
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from helpers import ROOT, add_grid, add_sphere, image_rgb

pytest.importorskip("bpy")  # both front ends need it; the tests get it from the bpy fixture

# the baseline bake.py run, before a case's own arguments (argparse: the last value wins)
BASE_EXPR = "0.01 * sin(20 * u)"
BASE_SIZE = "16"
# cases run in parallel subprocesses: one per core
WORKERS = 2
# a refused run allocates nothing beyond loading Blender: its peak may exceed the cheapest
# refusal's by this much at most (a 30000x30000 bake would need tens of GB)
REFUSAL_RSS_SLACK = 150 * 2**20

# Runs the command given after the first argument, then writes its peak resident memory
# (ru_maxrss of its only child, kilobytes on Linux) to the file named by the first argument.
LAUNCHER = """
import resource, subprocess, sys
code = subprocess.run(sys.argv[2:]).returncode
with open(sys.argv[1], "w") as f:
    f.write(str(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss))
sys.exit(code)
"""


# --------------------------------------------------------------------------- the scene

def build_scene(bpy):
    """Every object and node group the cases need, with no active object."""
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)
    add_sphere(bpy, name="Sphere")
    # one quad, two triangles, UV = the unit square exactly
    quad = add_grid(bpy, size=2.0, cuts=2, name="Quad")
    quad.data.uv_layers.new(name="Second")  # a copy of UVMap, which stays the render UV map
    bpy.ops.object.camera_add()
    bpy.context.active_object.name = "Cam"
    bpy.ops.curve.primitive_bezier_curve_add()
    bpy.context.active_object.name = "Curve"
    bpy.ops.object.empty_add()
    bpy.context.active_object.name = "Empty"
    mesh = bpy.data.meshes.new("NoFaces")
    mesh.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [(0, 1), (1, 2)], [])
    bpy.context.scene.collection.objects.link(bpy.data.objects.new("NoFaces", mesh))
    bpy.ops.mesh.primitive_cube_add(calc_uvs=False)
    cube = bpy.context.active_object
    cube.name = "NoUV"
    while cube.data.uv_layers:
        cube.data.uv_layers.remove(cube.data.uv_layers[0])
    for name in ("Outside", "ZeroArea"):
        grid = add_grid(bpy, size=2.0, cuts=4, name=name)
        layer = grid.data.uv_layers[0].uv
        uv = np.empty(len(layer) * 2, dtype=np.float32)
        layer.foreach_get("vector", uv)
        uv = uv.reshape(-1, 2)
        if name == "Outside":
            uv += 3.0  # every UV outside the 0..1 square
        else:
            uv[:, 1] = uv[:, 0]  # on the diagonal: every UV triangle has zero area
        layer.foreach_set("vector", uv.ravel())
    shader = bpy.data.node_groups.new("ShaderGroup", 'ShaderNodeTree')
    shader.use_fake_user = True
    bpy.context.view_layer.objects.active = None


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """The scene as a .blend file, a corrupt and a truncated one, and an old output map."""
    import bpy  # module scope: the bpy fixture is per test
    folder = tmp_path_factory.mktemp("inputs")
    bpy.ops.wm.read_homefile(app_template="")
    build_scene(bpy)
    blend = folder / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=True)
    bpy.ops.wm.read_homefile(app_template="")
    garbage = folder / "garbage.blend"
    garbage.write_bytes(np.random.default_rng(7).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    truncated = folder / "truncated.blend"
    truncated.write_bytes(blend.read_bytes()[:blend.stat().st_size // 3])
    old = folder / "old.exr"
    code, _, err, _ = bake_py(["--blend", str(blend), "--object", "Sphere", "--size", "8", "--expr", "0",
                               "--output", str(old), "--quiet"])
    assert code == 0, err
    return dict(blend=str(blend), garbage=str(garbage), truncated=str(truncated), old=old.read_bytes())


def bake_py(args, cwd=None, rss_file=None):
    """Run bake.py; returns (exit code, stdout, stderr, peak resident bytes or None)."""
    command = [sys.executable, str(ROOT / "bake.py"), "--", *args]
    if rss_file is not None:
        command = [sys.executable, "-c", LAUNCHER, str(rss_file)] + command
    proc = subprocess.run(command, cwd=cwd, capture_output=True, text=True, timeout=300)
    rss = int(Path(rss_file).read_text()) * 1024 if rss_file is not None and Path(rss_file).exists() else None
    return proc.returncode, proc.stdout, proc.stderr, rss


# --------------------------------------------------------------------------- bake.py cases

def memory_case(images=True):
    """True where a 30000x30000 bake into an EXR file cannot fit in this machine's memory (the
    case applies); ``images``: the bake also makes Blender images (the operator; bake.py does
    not)."""
    import tempfile

    from displaced_normals.core.errors import SettingsError
    from displaced_normals.operators.bridge.job import Job, check_job
    try:
        check_job(Job(width=30000, height=30000, expression="0", images=images,
                      filepath=os.path.join(tempfile.gettempdir(), "memory_case.exr")))
    except SettingsError as exc:
        return "memory" in str(exc)
    return False


SHAPE = "the UV map covers no texel"
# id -> (arguments replacing or added to the baseline, regular expression the one line matches)
CASES = {
    # objects
    "no-active-object": (["--object", None], r"no active object: name one with --object NAME$"),
    "missing-object": (["--object", "Missing"], r"no object named 'Missing' in the file$"),
    "object-name-with-newline": (["--object", "Sphere\nrm -rf"], r"no object named 'Sphere\\nrm -rf'"),
    "empty-object-name": (["--object", ""], r"--object needs an object name"),
    "camera": (["--object", "Cam"], r"'Cam' is a camera, not a mesh$"),
    "curve": (["--object", "Curve"], r"'Curve' is a curve, not a mesh$"),
    "empty": (["--object", "Empty"], r"'Empty' is an empty, not a mesh$"),
    "mesh-without-faces": (["--object", "NoFaces"], r"'NoFaces' has no faces$"),
    "mesh-without-uv-map": (["--object", "NoUV"], r"'NoUV' has no UV map: unwrap it first"),
    "uvs-outside-the-square": (["--object", "Outside"], SHAPE),
    "zero-area-uv-triangles": (["--object", "ZeroArea"], SHAPE),
    "missing-uv-map-name": (["--uv-map", "Nope"], r"'Sphere' has no UV map named 'Nope' \(it has 'UVMap'\)$"),
    # expressions
    "empty-expression": (["--expr", ""], r"the expression is empty$"),
    "blank-expression": (["--expr", "   "], r"the expression is empty$"),
    "two-values": (["--expr", "u, v"], r"the expression gives 2 values; write one \(a height\) or three"),
    "constant-overflow": (["--expr", "u + 9**9**9"], r"'9\*\*9\*\*9' overflows.* at column 5$"),
    "constant-nan": (["--expr", "sin(u) * (0/0)"], r"'0/0' is not finite.* at column 11$"),
    "constant-log-zero": (["--expr", "log(0)"], r"'log\(0\)' is not finite.* at column 1$"),
    # Python's parser warns (SyntaxWarning) about '1if': still exactly one line
    "parser-warning-text": (["--expr", "1if u < 0.5 else foo"], r"unknown name 'foo' at column 18$"),
    "code-injection": (["--expr", "__import__('os').system('touch pwned')"],
                       r"only the listed functions can be called at column 1$"),
    "expr-and-node-group": (["--node-group", "ShaderGroup"], r"give --expr or --node-group, not both$"),
    "non-finite-column": (["--object", "Quad", "--size", "15x9", "--expr", "1/(u-0.5)"],
                          r"the displacement is not finite \(NaN or infinite\) at (\d+) texels$"),
    "non-finite-sqrt": (["--size", "32", "--expr", "sqrt(Px)"],
                        r"the displacement is not finite \(NaN or infinite\) at (\d+) texels$"),
    # sizes
    "size-zero": (["--size", "0"], r"width must be between 1 and 32768 texels, got 0$"),
    "size-negative": (["--size", "-5"], r"width must be between 1 and 32768 texels, got -5$"),
    "size-not-a-number": (["--size", "abc"], r"--size must be N or WxH \(like 2048 or 2048x1024\), got 'abc'$"),
    "size-superscript-digit": (["--size", "²"], r"--size must be N or WxH"),
    "height-zero": (["--size", "16x0"], r"height must be between 1 and 32768 texels, got 0$"),
    "size-above-maximum": (["--size", "32769"], r"width must be between 1 and 32768 texels, got 32769$"),
    "size-out-of-memory": (["--size", "30000"],
                           r"a 30000x30000 bake needs about [\d.]+ GB of memory and [\d.]+ GB are available: "
                           r"bake smaller or with fewer maps$"),
    "margin-negative": (["--margin", "-1"], r"margin must be between 0 and 1024 texels, got -1$"),
    "blur-negative": (["--blur", "-1"], r"blur must be between 0 and 64 texels, got -1$"),
    "unknown-space": (["--space", "world"], r"argument --space: invalid choice: 'world'"),
    "unknown-green": (["--green", "up"], r"argument --green: invalid choice: 'up'"),
    "unknown-maps": (["--maps", "some"], r"--maps: unknown map 'some': choose displaced, all or names of normal, "),
    "no-maps": (["--maps", ","], r"--maps: no map named: choose displaced, all or names of "),
    "png-of-several-maps": (["--maps", "height,displacement", "--output", "{out}/map.png"],
                            r"a PNG file holds one map and this bake makes 2: put \{map\} in the file name, as in "
                            r"map_\{map\}\.png, or write an EXR file$"),
    "map-token-in-exr": (["--output", "{out}/map_{{map}}.exr"],
                         r"an EXR file holds every map as a layer: \{map\} in its name is for PNG files$"),
    "tangent-displacement-of-another-uv-map": (
        ["--object", "Quad", "--uv-map", "Second", "--maps", "displacement"],
        r"a tangent-space displacement map is read in the tangents of the render UV map \('UVMap'\): bake it with "
        r"that UV map, or in object space, not with 'Second'$"),
    "unknown-method": (["--method", "best"], r"argument --method: invalid choice: 'best'"),
    # files
    "missing-blend": (["--blend", "{missing}/scene.blend"], r"no such .blend file: .*scene\.blend$"),
    "empty-blend-name": (["--blend", ""], r"--blend needs a \.blend file"),
    "corrupt-blend": (["--blend", "{garbage}"], r"cannot open .*garbage\.blend: (?!Error)"),
    "truncated-blend": (["--blend", "{truncated}"], r"cannot open .*truncated\.blend: (?!Error)"),
    "output-folder-under-a-file": (["--output", "{out}/old.exr/new/map.exr"],
                                   r"cannot make the output folder .*old\.exr/new: .*old\.exr is a file$"),
    "output-unsupported-type": (["--output", "{out}/map.jpg"], r"unsupported output type '\.jpg': use \.exr or \.png$"),
    "output-is-a-folder": (["--output", "{out}/folder.png"], r"the output path is a folder: "),
    "empty-output-name": (["--output", ""], r"--output needs an \.exr or \.png file"),
    # node groups
    "missing-node-group": (["--expr", None, "--node-group", "Missing"], r"no node group named 'Missing'$"),
    "shader-node-group": (["--expr", None, "--node-group", "ShaderGroup"],
                          r"'ShaderGroup' is a shader node group: displacement needs a Geometry Nodes group$"),
}


def case_args(files, out, overrides):
    """The baseline arguments with a case's overrides (None drops the option)."""
    options = {"--blend": files["blend"], "--object": "Sphere", "--size": BASE_SIZE, "--expr": BASE_EXPR,
               "--output": str(out / "old.exr")}
    extra = []
    for key, value in zip(overrides[::2], overrides[1::2]):
        if value is not None:
            value = value.format(missing=str(out / "missing"), garbage=files["garbage"],
                                 truncated=files["truncated"], out=str(out))
        if key in options:
            options[key] = value
        else:
            extra += [key, value]
    args = []
    for key, value in options.items():
        if value is not None:
            args += [key, value]
    return args + extra + ["--quiet"]


def listing(folder):
    return sorted(os.listdir(folder))


@pytest.fixture(scope="module")
def results(files, tmp_path_factory):
    """Every case (and the baseline) run once, WORKERS at a time."""
    root = tmp_path_factory.mktemp("cases")
    runs = {}

    def one(name, overrides):
        out = root / name
        out.mkdir()
        (out / "old.exr").write_bytes(files["old"])
        (out / "folder.png").mkdir()
        before = listing(out)
        rss = out.parent / f"{name}.rss" if sys.platform.startswith("linux") else None
        code, stdout, stderr, peak = bake_py(case_args(files, out, overrides), cwd=out, rss_file=rss)
        return name, dict(code=code, stdout=stdout, stderr=stderr, peak=peak, before=before,
                          after=listing(out), old=(out / "old.exr").read_bytes())

    with ThreadPoolExecutor(WORKERS) as pool:
        todo = [("baseline", [])] + [(name, case[0]) for name, case in CASES.items()
                                     if name != "size-out-of-memory" or memory_case(images=False)]
        for name, run in pool.map(lambda c: one(*c), todo):
            runs[name] = run
    return runs


@pytest.fixture(scope="module")
def reference_counts(files, tmp_path_factory):
    """Texels where each non-finite case's expression is not finite, counted independently
    of the expression: from the coverage and position layers of zero-displacement bakes."""
    from displaced_normals.core.io.files import read_exr
    folder = tmp_path_factory.mktemp("reference")
    counts = {}
    for name, obj, size in (("non-finite-column", "Quad", "15x9"), ("non-finite-sqrt", "Sphere", "32")):
        path = folder / f"{name}.exr"
        code, _, err, _ = bake_py(["--blend", files["blend"], "--object", obj, "--size", size, "--expr", "0",
                                   "--maps", "all", "--space", "object", "--margin", "0", "--output", str(path),
                                   "--quiet"])
        assert code == 0, err
        layers = read_exr(str(path))
        covered = layers["coverage"][..., 0] > 0.5
        h, w = covered.shape
        if name == "non-finite-column":
            # 1 / (u - 0.5): infinite where the texel centre's u is exactly 0.5
            u = (np.arange(w) + 0.5) / w
            counts[name] = int((covered & (u == 0.5)[None, :]).sum())
        else:
            # sqrt(Px): NaN where the undisplaced position has x < 0
            counts[name] = int((covered & (layers["position"][..., 0] < 0)).sum())
        assert counts[name] > 0
    return counts


def test_baseline_bakes_and_replaces_the_file(results, files):
    """The invariants below are not vacuous: the same command with good input writes."""
    run = results["baseline"]
    assert run["code"] == 0, run["stderr"]
    assert run["stderr"] == ""
    assert run["old"] != files["old"]
    assert run["after"] == run["before"]  # replaced in place, no temporary left


@pytest.mark.parametrize("name", list(CASES))
def test_bake_script_refuses(name, results, files, reference_counts):
    if name == "size-out-of-memory" and not memory_case(images=False):
        pytest.skip("this machine has the memory for a 30000x30000 bake")
    run = results[name]
    assert run["code"] == 2, (run["stdout"][-2000:], run["stderr"][-2000:])
    lines = run["stderr"].splitlines()
    assert len(lines) == 1, run["stderr"]
    assert lines[0].startswith("error: ")
    message = lines[0][len("error: "):]
    match = re.search(CASES[name][1], message)
    assert match, message
    assert "Traceback" not in run["stdout"] + run["stderr"]
    assert run["old"] == files["old"]  # byte for byte
    assert run["after"] == run["before"]  # nothing else appeared
    if name in reference_counts:
        assert int(match.group(1)) == reference_counts[name], message


def test_refusal_for_memory_allocates_nothing(results):
    """The 30000x30000 bake is refused before anything is allocated: its peak memory is
    that of a refusal that never gets near the bake."""
    if not memory_case(images=False):
        pytest.skip("this machine has the memory for a 30000x30000 bake")
    if results["size-zero"]["peak"] is None:
        pytest.skip("peak memory of a child process is read on Linux only")
    peak, baseline = results["size-out-of-memory"]["peak"], results["size-zero"]["peak"]
    assert peak < baseline + REFUSAL_RSS_SLACK, (peak / 2**20, baseline / 2**20)


# --------------------------------------------------------------------------- the operator

def snapshot_settings(bpy, props):
    out = {}
    for prop in props.bl_rna.properties:
        if prop.identifier == "rna_type":
            continue
        value = getattr(props, prop.identifier)
        out[prop.identifier] = value.name if isinstance(value, bpy.types.ID) else value
    return out


def data_blocks(bpy):
    return {kind: sorted(b.name for b in getattr(bpy.data, kind))
            for kind in ("objects", "meshes", "images", "node_groups", "materials", "collections")}


@pytest.fixture
def baked_scene(bpy, tmp_path):
    """The scene, baked once with good settings into the image 'Target' and old.exr."""
    build_scene(bpy)
    props = bpy.context.scene.displaced_normals
    props.image_name = "Target"
    props.width = props.height = 16
    props.margin = 2
    props.expression = BASE_EXPR
    props.filepath = str(tmp_path / "old.exr")
    bpy.context.view_layer.objects.active = bpy.data.objects["Sphere"]
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    (tmp_path / "folder.png").mkdir()
    return props


def expected_count(bpy, obj_name, width, height, where):
    """Independent count of texels for the non-finite cases: zero-displacement maps."""
    from displaced_normals.operators.bridge.job import Job, bake_object
    result = bake_object(bpy.data.objects[obj_name], bpy.context.evaluated_depsgraph_get(),
                         Job(expression="0", width=width, height=height, maps='ALL', space='OBJECT', margin=0)).result
    return int((result.coverage & where(result)).sum())


def _column(result):
    w = result.coverage.shape[1]
    return ((np.arange(w) + 0.5) / w == 0.5)[None, :]


# id -> (active object or None for no change, settings, regular expression of the report)
OPERATOR_CASES = {
    "no-active-object": ("", {}, r"No active object: select the mesh to bake"),
    "camera": ("Cam", {}, r"'Cam' is a camera, not a mesh"),
    "curve": ("Curve", {}, r"'Curve' is a curve, not a mesh"),
    "empty": ("Empty", {}, r"'Empty' is an empty, not a mesh"),
    "mesh-without-faces": ("NoFaces", {}, r"'NoFaces' has no faces"),
    "mesh-without-uv-map": ("NoUV", {}, r"'NoUV' has no UV map"),
    "uvs-outside-the-square": ("Outside", {}, r"The UV map covers no texel"),
    "zero-area-uv-triangles": ("ZeroArea", {}, r"The UV map covers no texel"),
    "missing-uv-map-name": (None, {"uv_map": "Nope"}, r"'Sphere' has no UV map named 'Nope'"),
    "empty-expression": (None, {"expression": ""}, r"The expression is empty"),
    "two-values": (None, {"expression": "1, 2"}, r"The expression gives 2 values"),
    "constant-overflow": (None, {"expression": "exp(1000) * u"}, r"'exp\(1000\)' overflows.* at column 1"),
    "non-finite-column": ("Quad", {"expression": "1/(u-0.5)", "width": 15, "height": 9},
                          r"The displacement is not finite \(NaN or infinite\) at (\d+) texels"),
    "non-finite-sqrt": (None, {"expression": "sqrt(Px)", "width": 32, "height": 32},
                        r"The displacement is not finite \(NaN or infinite\) at (\d+) texels"),
    "size-out-of-memory": (None, {"width": 30000, "height": 30000},
                           r"A 30000x30000 bake needs about [\d.]+ GB of memory and [\d.]+ GB are available"),
    "output-folder-under-a-file": (None, {"filepath": "{tmp}/old.exr/{{object}}/map.exr"},
                                   r"Cannot make the output folder .*old\.exr/Sphere: .*old\.exr is a file"),
    "output-unsupported-type": (None, {"filepath": "{tmp}/map.jpg"}, r"Unsupported output type '\.jpg'"),
    "output-is-a-folder": (None, {"filepath": "{tmp}/folder.png"}, r"The output path is a folder"),
    "no-node-group": (None, {"source": 'NODE_GROUP'}, r"No node group chosen: pick a Geometry Nodes group"),
    "shader-node-group": (None, {"source": 'NODE_GROUP', "node_group": "ShaderGroup"},
                          r"'ShaderGroup' is a shader node group"),
}
EXPECTED = {"non-finite-column": ("Quad", 15, 9, _column),
            "non-finite-sqrt": ("Sphere", 32, 32, lambda r: r.maps["position"][..., 0] < 0)}


@pytest.mark.parametrize("name", list(OPERATOR_CASES))
def test_operator_refuses_and_changes_nothing(name, baked_scene, bpy, tmp_path):
    active, values, pattern = OPERATOR_CASES[name]
    if name == "size-out-of-memory" and not memory_case():
        pytest.skip("this machine has the memory for a 30000x30000 bake")
    want = None
    if name in EXPECTED:
        obj_name, w, h, where = EXPECTED[name]
        want = expected_count(bpy, obj_name, w, h, where)
        assert want > 0
    if active is not None:
        bpy.context.view_layer.objects.active = bpy.data.objects[active] if active else None
    for key, value in values.items():
        if key == "node_group":
            value = bpy.data.node_groups[value]
        elif isinstance(value, str):
            value = value.format(tmp=str(tmp_path))
        setattr(baked_scene, key, value)
    image = bpy.data.images["Target"]
    pixels = image_rgb(image).copy()
    size = tuple(image.size)
    settings = snapshot_settings(bpy, baked_scene)
    blocks = data_blocks(bpy)
    old = (tmp_path / "old.exr").read_bytes()
    before = listing(tmp_path)

    with pytest.raises(RuntimeError) as info:
        bpy.ops.object.bake_displaced_normals()
    report = str(info.value)
    match = re.search(pattern, report)
    assert match, report
    assert "Traceback" not in report
    assert len(report.strip().splitlines()) == 1, report
    if want is not None:
        assert int(match.group(1)) == want, report

    assert tuple(image.size) == size
    assert np.array_equal(image_rgb(image), pixels)
    assert snapshot_settings(bpy, baked_scene) == settings
    assert data_blocks(bpy) == blocks
    assert (tmp_path / "old.exr").read_bytes() == old
    assert listing(tmp_path) == before


def test_operator_baseline_does_change_the_image(baked_scene, bpy, tmp_path):
    """The invariants above are not vacuous: a good second bake changes image and file."""
    image = bpy.data.images["Target"]
    pixels = image_rgb(image).copy()
    old = (tmp_path / "old.exr").read_bytes()
    baked_scene.expression = "0.02 * sin(30 * v)"
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    assert not np.array_equal(image_rgb(image), pixels)
    assert (tmp_path / "old.exr").read_bytes() != old
    assert listing(tmp_path) == ["folder.png", "old.exr"]
