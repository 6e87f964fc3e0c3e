"""The compiled path against the numpy path where Blender is needed: bake.py's report and Blender's own meshes."""

import os

import pytest

from displaced_normals.core import compiled as accel
from displaced_normals.core.expression import PAPER_EXPRESSION

from helpers import assert_same_maps

# the kernels loaded (small bakes then use them; skipped without numba) and no bake run unless a
# test says otherwise: those comparing the two paths take both (conftest.bake_path)
pytestmark = pytest.mark.bake_path("numba", baked=False)


def test_bake_py_says_which_path_ran(tmp_path):
    from helpers import bake_py
    env = dict(os.environ, DNB_ACCEL="numpy")
    out = tmp_path / "n.png"
    code, stdout, stderr = bake_py("--demo", "--size", "512", "--method", "paper", "--output", str(out), env=env)
    assert code == 0, stderr
    assert "path: numpy (DNB_ACCEL=numpy)" in stdout
    code, stdout, stderr = bake_py("--demo", "--size", "512", "--method", "paper", "--output", str(out))
    assert code == 0, stderr
    assert "path: numba " in stdout
    code, stdout, stderr = bake_py("--demo", "--size", "64", "--output", str(out))
    assert code == 0, stderr
    assert "path: numpy (a small bake: numba is loaded by bakes of 512 x 512 texels or more)" in stdout


def test_bake_py_after_installing_takes_the_numpy_path_until_asked(tmp_path):
    """A cache folder whose marker says nothing of the kernels (the first bake after installing):
    bake.py (background mode) takes the numpy path and starts no warm-up; DNB_ACCEL=numba
    compiles them in the bake, saying so first, and records them: the next bake takes numba."""
    from helpers import bake_py
    env = dict(os.environ, DNB_CACHE_DIR=str(tmp_path / "cache"))
    env.pop("DNB_ACCEL", None)
    args = ("--demo", "--size", "512", "--method", "paper")
    code, stdout, stderr = bake_py(*args, env=env)
    assert code == 0, stderr
    assert ("path: numpy (numba's kernels are not compiled yet, the first bake after installing: "
            "DNB_ACCEL=numba compiles them in the bake)") in stdout
    assert "compiling" not in stdout and not (tmp_path / "cache" / "kernels").exists()
    code, stdout, stderr = bake_py(*args, env=dict(env, DNB_ACCEL="numba"))
    assert code == 0, stderr
    lines = stdout.splitlines()
    assert lines[0].startswith("bake:   0%")  # before the set-up, which compiles the kernels
    assert lines[1].startswith("compiling numba's kernels (the first bake after installing, DNB_ACCEL=numba")
    assert f"  path: {accel.describe()}" in lines
    assert [p.suffix for p in (tmp_path / "cache" / "kernels").iterdir()] == [".json"]
    code, stdout, stderr = bake_py(*args, env=env)
    assert code == 0, stderr
    assert f"  path: {accel.describe()}" in stdout.splitlines() and "compiling" not in stdout


@pytest.mark.bake_path("both")
@pytest.mark.parametrize("config", [dict(method="PAPER", margin_type="EXTEND"),
                                    dict(method="PAPER", margin_type="ADJACENT_FACES", space="OBJECT"),
                                    dict()], ids=["paper-extend", "paper-adjacent-object", "defaults"])
def test_blenders_own_meshes_agree(bpy, config):
    """Blender's UV sphere and Suzanne (smart-projected: many islands), as the operator reads them."""
    from displaced_normals.operators.bridge.job import Job, bake_object

    from helpers import add_sphere
    add_sphere(bpy, 48, 24)
    sphere = bpy.context.active_object
    bpy.ops.mesh.primitive_monkey_add(location=(3, 0, 0))
    monkey = bpy.context.active_object
    bpy.ops.object.mode_set(mode="EDIT")
    bpy.ops.mesh.select_all(action="SELECT")
    bpy.ops.uv.smart_project(island_margin=0.02)
    bpy.ops.object.mode_set(mode="OBJECT")
    monkey.data.shade_smooth()
    for obj in (sphere, monkey):
        job = Job(expression=PAPER_EXPRESSION, width=256, height=192, **config)
        compiled = bake_object(obj, bpy.context.evaluated_depsgraph_get(), job).result
        with accel.numpy_path():
            reference = bake_object(obj, bpy.context.evaluated_depsgraph_get(), job).result
        assert_same_maps(compiled, reference)
