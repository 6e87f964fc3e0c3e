"""Helpers for the tests: angles between vectors and between the normals that colours encode,
running bake.py and judging its refusals, random expressions of the language, and building
blocks of Blender scenes.

Beside it, the tests' two other shared modules: ``analytic.py``, analytic surfaces and meshes with
known normals, and ``cycles_reference.py``, Blender's own bakes as references. All three live in
``tests/``, which ``conftest.py`` puts on ``sys.path`` for the tests of ``tests/core/`` and
``tests/blender/`` (``tools/benchmark.py`` puts it there itself). Test modules import these, never
each other.

At import it loads numpy and the standard library only (:func:`valid_expression` imports the
expression language when called), so the core tests use it without bpy; the functions that take
``bpy`` get it from the ``bpy`` fixture (``conftest.py``) or from a script that imported it.
"""

import subprocess
import sys
from pathlib import Path

import numpy as np

# the repository's root, for the tests in tests/core/ and tests/blender/ alike
ROOT = Path(__file__).resolve().parents[1]


def bake_py(*args, cwd=None, env=None):
    """Run ``bake.py -- args`` in a fresh interpreter; returns (exit status, stdout, stderr)."""
    proc = subprocess.run([sys.executable, str(ROOT / "bake.py"), "--", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)
    return proc.returncode, proc.stdout, proc.stderr


def assert_one_line_error(code, stderr, words):
    """A user's mistake: exit status 2 and one ``error:`` line on stderr that contains ``words``."""
    assert code == 2, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and words in lines[0], stderr


def angle_deg(a, b):
    """Angles in degrees between the vectors along the last axis of ``a`` and ``b`` (broadcast).

    The atan2 form, atan2(|a x b|, a . b): accurate near 0 and 180 degrees, where the arccos of
    the dot product of unit vectors is off by up to ~1e-6 degree, and independent of the
    vectors' lengths. A zero vector has no direction: its angles are NaN, which fail every bound.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    s = np.linalg.norm(np.cross(a, b), axis=-1)
    c = np.einsum("...k,...k->...", a, b)
    degrees = np.degrees(np.arctan2(s, c))
    zero = (np.linalg.norm(a, axis=-1) == 0) | (np.linalg.norm(b, axis=-1) == 0)
    return np.where(zero, np.nan, degrees)


def colour_angle_deg(a, b):
    """Angles in degrees between the normals encoded by colours ``a`` and ``b`` (c * 2 - 1),
    along the last axis: :func:`angle_deg` of the decoded vectors."""
    return angle_deg(np.asarray(a, dtype=np.float64) * 2.0 - 1.0, np.asarray(b, dtype=np.float64) * 2.0 - 1.0)


def decode_colours(colours):
    """Unit vectors of colours (c * 2 - 1, normalized; a zero vector stays zero), independent of
    ``core.tangent.from_colour``."""
    v = np.asarray(colours, dtype=np.float64) * 2.0 - 1.0
    length = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(length > 0, length, 1.0)


# --------------------------------------------------------------------------- generated expressions

# the seed of the expression fuzz corpus (test_expression_fuzz.py draws from SEED and SEED + 1, the
# compiled path's test of generated expressions from SEED + 2)
SEED = 20240611


def valid_expression(rng, depth=0):
    """A random expression of the language (may be deep or give non-finite values)."""
    from displaced_normals.core import expression as expr_module  # the package: loaded by conftest.py
    r = rng.random()
    if depth > 5 or r < 0.25:
        leaf = rng.random()
        if leaf < 0.6:
            return rng.choice(expr_module.VARIABLES)
        if leaf < 0.7:
            return "pi"
        return rng.choice(["0", "1", "2", "0.5", "3.25", "1e-3", "17", "600", ".25", "1e2"])
    if r < 0.55:
        op = rng.choice(["+", "-", "*", "/", "**", "%", "<", "<=", ">", ">="])
        return f"({valid_expression(rng, depth + 1)} {op} {valid_expression(rng, depth + 1)})"
    if r < 0.62:
        return f"-{valid_expression(rng, depth + 1)}"
    if r < 0.68:
        return (f"({valid_expression(rng, depth + 1)} if {valid_expression(rng, depth + 1)} "
                f"else {valid_expression(rng, depth + 1)})")
    name = rng.choice(list(expr_module.FUNCTIONS))
    lo, hi, _ = expr_module.FUNCTIONS[name]
    n = lo if hi == lo else rng.randint(lo, lo + 3)
    return f"{name}({', '.join(valid_expression(rng, depth + 1) for _ in range(n))})"


# --------------------------------------------------------------------------- Blender

def image_rgb(image):
    """(h, w, 3) float32 of a Blender image, row 0 at the bottom."""
    w, h = image.size
    buf = np.empty(w * h * 4, dtype=np.float32)
    image.pixels.foreach_get(buf)
    return buf.reshape(h, w, 4)[..., :3]


def add_grid(bpy, size=2.0, cuts=32, name="Grid"):
    """A flat grid in the XY plane, UV = (x, y) / size + 0.5, made active."""
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=cuts, y_subdivisions=cuts, size=size, calc_uvs=True)
    obj = bpy.context.active_object
    obj.name = name
    return obj


def add_sphere(bpy, segments=32, rings=16, name="Sphere"):
    """A smooth-shaded unit UV sphere at the origin, made active."""
    bpy.ops.mesh.primitive_uv_sphere_add(segments=segments, ring_count=rings, radius=1.0, calc_uvs=True)
    obj = bpy.context.active_object
    obj.name = name
    obj.data.shade_smooth()
    return obj


def move_uvs_raw(obj, du, dv):
    """Move every UV of ``obj``'s first UV map by (du, dv), as they are (into other UDIM tiles,
    or off the 0..1 square)."""
    layer = obj.data.uv_layers[0].uv
    uv = np.empty(len(layer) * 2, dtype=np.float32)
    layer.foreach_get("vector", uv)
    uv = uv.reshape(-1, 2) + np.array([du, dv], dtype=np.float32)
    layer.foreach_set("vector", uv.ravel())


def enable_cycles(bpy):
    """Enable the bundled Cycles add-on (read_homefile(app_template='') may leave it off)."""
    import addon_utils
    if "cycles" not in bpy.context.preferences.addons:
        addon_utils.enable("cycles", default_set=True)


def bake_target(bpy, obj, size, name):
    """Give ``obj`` a material whose active node is an Image Texture with a float Non-Color
    ``size`` x ``size`` image named ``name``, the target of a Cycles bake (an image of that name
    is removed first). Returns the image."""
    image = bpy.data.images.get(name)
    if image is not None:
        bpy.data.images.remove(image)
    image = bpy.data.images.new(name, width=size, height=size, alpha=False, float_buffer=True)
    image.colorspace_settings.name = 'Non-Color'
    mat = bpy.data.materials.new(name + "_material")
    if mat.node_tree is None:  # Blender before 5.0 makes node-less materials
        mat.use_nodes = True
    node = mat.node_tree.nodes.new("ShaderNodeTexImage")
    node.image = image
    mat.node_tree.nodes.active = node
    node.select = True
    obj.data.materials.clear()
    obj.data.materials.append(mat)
    return image


# the compiled path's maps against the numpy path's: within this much of the encoded colour (of
# the value, for maps of values; relative to the value where its magnitude is over 1 for the
# curvature, whose values grow as 1 / the detail's size: the compiled path takes the smooth
# base's second derivatives by differences of its exact first ones, core.smooth_curvature)
PATHS_TOLERANCE = 1e-5


def assert_same_maps(compiled, reference, tolerance=PATHS_TOLERANCE):
    """Two bakes' results, the first by the compiled path and the second by numpy: the same
    coverage and map names, and every map within ``tolerance``."""
    assert compiled.path.startswith("numba"), compiled.path
    assert reference.path.startswith("numpy"), reference.path
    assert np.array_equal(compiled.coverage, reference.coverage)
    assert compiled.maps.keys() == reference.maps.keys()
    for name in reference.maps:
        difference = np.abs(compiled.maps[name].astype(np.float64) - reference.maps[name])
        if name == "curvature":
            difference /= np.maximum(np.abs(reference.maps[name]), 1.0)
        assert difference.max() <= tolerance, (name, float(difference.max()), int((difference > tolerance).sum()))


def math_node(tree, op, a=None, b=None):
    """A Math node ``op`` in the node tree ``tree`` of the sockets or numbers ``a`` and ``b``
    (None: left as they are): its output socket."""
    n = tree.nodes.new('ShaderNodeMath')
    n.operation = op
    for i, x in enumerate((a, b)):
        if x is None:
            continue
        if isinstance(x, (int, float)):
            n.inputs[i].default_value = x
        else:
            tree.links.new(x, n.inputs[i])
    return n.outputs[0]


def xyz_node(tree, vector_socket):
    """A Separate XYZ node of ``vector_socket`` in ``tree``: its outputs."""
    sep = tree.nodes.new('ShaderNodeSeparateXYZ')
    tree.links.new(vector_socket, sep.inputs[0])
    return sep.outputs


class NodeTree:
    """Shorthands to build a node tree ``nt``: nodes with settings, links, Math and Separate XYZ."""

    def __init__(self, nt):
        self.nt = nt

    def node(self, kind, **props):
        n = self.nt.nodes.new(kind)
        for k, v in props.items():
            setattr(n, k, v)
        return n

    def link(self, a, b):
        self.nt.links.new(a, b)

    def math(self, op, a, b=None):
        return math_node(self.nt, op, a, b)

    def xyz(self, socket):
        return xyz_node(self.nt, socket)
