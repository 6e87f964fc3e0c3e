"""The extension zip as users get it: built by tools/build.py (without wheels: offline), free of
development files, accepted by Blender's validator, then installed through Blender's own
extensions operator into throw-away user folders, baked with, written to EXR (also through
the numpy writer, OpenEXR hidden), disabled and re-enabled without leftovers; there the numpy
path runs. A linux-x64 zip with the numba and llvmlite wheels of the running Python (when they
can be fetched, or are in pytest's cache folder; else skipped) installs them, and the installed
extension takes the numba path with the zip's own numba. Each child hides the interpreter's own
numba (see CHILD), so the path is chosen by what the zip brings.

Blender runs in a subprocess: the user folders are chosen by environment variables read at
start-up, and the bpy modules of 4.2 and 4.5 crash or hang at exit with an extension's
classes registered once, so the child prints its findings as JSON and leaves by os._exit.
"""

import importlib.util
import json
import os
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

from helpers import ROOT

MODULE = "bl_ext.user_default.displaced_normals"
SUBPROCESS_TIMEOUT = 120

pytest.importorskip("bpy")  # the build needs the bpy module's blender_ext.py
pytest.importorskip("OpenEXR")  # the child reads the EXR files back with it


def _build_module():
    spec = importlib.util.spec_from_file_location("dnb_build", ROOT / "tools" / "build.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def package_zip(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("package")
    result = subprocess.run([sys.executable, str(ROOT / "tools" / "build.py"), "--no-wheels",
                             "--output-dir", str(tmp / "dist"), "--build-dir", str(tmp / "build")],
                            capture_output=True, text=True, timeout=SUBPROCESS_TIMEOUT)
    assert result.returncode == 0, result.stdout + result.stderr
    zips = list((tmp / "dist").glob("*.zip"))
    assert [z.name for z in zips] == ["displaced_normals-1.0.0.zip"]
    assert str(zips[0]) in result.stdout
    return zips[0]


def test_zip_holds_only_what_ships_and_validates(package_zip):
    with zipfile.ZipFile(package_zip) as z:
        names = z.namelist()
    tops = {n.split("/", 1)[0] for n in names}
    assert tops == {"__init__.py", "bake.py", "blender_manifest.toml", "core", "operators", "ui"} | (
        tops & {"README.md", "LICENSE"})
    for name in ("core/io/exr_writer.py", "core/io/files.py", "operators/__init__.py", "ui/__init__.py"):
        assert name in names
    assert not any("__pycache__" in n or n.endswith(".pyc") for n in names)
    with zipfile.ZipFile(package_zip) as z:
        manifest = z.read("blender_manifest.toml").decode()
    manifest = tomllib.loads(manifest)
    assert manifest["id"] == "displaced_normals" and manifest["version"] == "1.0.0"
    assert "wheels" not in manifest  # --no-wheels

    build = _build_module()
    script, tags = build.find_blender_ext()
    assert tags, "Blender's tag list was not found beside the bpy module"
    for source in (package_zip, ROOT):
        result = subprocess.run([sys.executable, script, "validate", f"--valid-tags={tags}", str(source)],
                                capture_output=True, text=True, timeout=SUBPROCESS_TIMEOUT)
        assert result.returncode == 0, result.stdout + result.stderr
        assert "Success" in result.stdout


def test_build_refuses_a_zip_with_development_files(tmp_path):
    build = _build_module()
    bad = tmp_path / "bad.zip"
    with zipfile.ZipFile(bad, "w") as z:
        for name in ("__init__.py", "bake.py", "blender_manifest.toml", "core/io/exr_writer.py",
                     "operators/__init__.py", "ui/__init__.py", "tests/test_x.py", "Makefile"):
            z.writestr(name, "")
    with pytest.raises(build.BuildError, match="Makefile, tests"):
        build.check_zip(str(bad))


CHILD = r'''
import importlib.machinery, json, os, site, sys, sysconfig, traceback

out = {}


class HideInterpretersNumba:
    """numba and llvmlite may come from anywhere on sys.path but this interpreter's own
    site-packages (the venv's copies): first on sys.meta_path, so no other finder sees them."""

    names = ("numba", "llvmlite")
    own = {os.path.realpath(p) for p in (*site.getsitepackages(), sysconfig.get_paths()["purelib"],
                                         sysconfig.get_paths()["platlib"])}

    def find_spec(self, name, path=None, target=None):
        if name not in self.names:
            return None
        elsewhere = [p for p in sys.path if os.path.realpath(p or ".") not in self.own]
        spec = importlib.machinery.PathFinder.find_spec(name, elsewhere)
        if spec is None:
            raise ModuleNotFoundError(f"No module named {name!r} (the interpreter's own is hidden)", name=name)
        return spec


sys.meta_path.insert(0, HideInterpretersNumba())


def finish():
    print("RESULT " + json.dumps(out), flush=True)
    sys.stderr.flush()
    os._exit(0)


def registered():
    """What of the extension's registrations can be seen from bpy."""
    import bpy
    seen = [name for name in ("OBJECT_OT_bake_displaced_normals", "NODE_OT_dnb_new_displacement_group",
                              "VIEW3D_PT_displaced_normals", "DisplacedNormalsSettings")
            if hasattr(bpy.types, name)]
    if hasattr(bpy.types.Scene, "displaced_normals"):
        seen.append("Scene.displaced_normals")
    for op in (bpy.ops.object.bake_displaced_normals, bpy.ops.node.dnb_new_displacement_group):
        try:
            op.get_rna_type()
            seen.append(op.idname_py())
        except Exception:
            pass
    return seen


def exr_channels(path):
    import numpy as np
    import OpenEXR
    with OpenEXR.File(path, separate_channels=True) as f:
        return {k: np.array(v.pixels) for k, v in f.channels().items()}


def accel_facts(module):
    """Which path the installed extension takes, and where numba and llvmlite came from."""
    accel = __import__(module + ".core.compiled", fromlist=["path"])
    out["accel_path"], out["accel_describe"] = accel.path(), accel.describe()
    for name in HideInterpretersNumba.names:
        out[name + "_file"] = getattr(sys.modules.get(name), "__file__", None)


try:
    try:
        import numba  # noqa: F401
        out["numba_hidden"] = False
    except ImportError:
        out["numba_hidden"] = True
    import bpy
    import numpy as np

    zip_path, work, module, mode = sys.argv[1:5]
    out["paths"] = {k: bpy.utils.user_resource(k) for k in ("CONFIG", "SCRIPTS", "EXTENSIONS", "DATAFILES")}
    out["paths"]["USER"] = bpy.utils.resource_path("USER")
    repos = bpy.context.preferences.extensions.repos
    if "user_default" not in [r.module for r in repos]:
        repos.new(name="User Default", module="user_default")
    out["repo"] = next(r.directory for r in repos if r.module == "user_default")
    out["before"] = registered()

    out["install"] = sorted(bpy.ops.extensions.package_install_files(
        filepath=zip_path, repo="user_default", enable_on_install=True))
    out["enabled"] = module in bpy.context.preferences.addons
    out["module_file"] = sys.modules[module].__file__
    out["after_install"] = registered()
    accel_facts(module)
    if mode == "accel":
        # one bake by the installed extension's compiled kernels (compiled here on first use)
        job = __import__(module + ".operators.bridge.job", fromlist=["Job"])
        bpy.ops.mesh.primitive_uv_sphere_add(segments=24, ring_count=12, radius=1.0, calc_uvs=True)
        baked = job.bake_object(bpy.context.active_object, bpy.context.evaluated_depsgraph_get(),
                                job.Job(expression="0.02 * sin(40 * u)", width=512, height=512, method="PAPER",
                                        margin_type="EXTEND"))
        out["accel_bake"] = {"path": baked.result.path, "compile": baked.result.timings.get("compile", 0.0),
                             "covered": baked.result.covered}
        accel_facts(module)
        finish()

    bpy.ops.mesh.primitive_uv_sphere_add(segments=24, ring_count=12, radius=1.0, calc_uvs=True)
    obj = bpy.context.active_object
    obj.data.shade_smooth()
    settings = bpy.context.scene.displaced_normals
    settings.expression = "0.02 * sin(40 * u) * sin(20 * v)"
    settings.width = 64
    settings.height = 32
    settings.maps = 'ALL'
    settings.filepath = os.path.join(work, "maps.exr")
    out["bake"] = sorted(bpy.ops.object.bake_displaced_normals())
    image = bpy.data.images[f"{obj.name}_displaced_normal"]
    w, h = image.size
    buf = np.empty(w * h * 4, dtype=np.float32)
    image.pixels.foreach_get(buf)
    rgb = buf.reshape(h, w, 4)[..., :3]
    out["image"] = {"size": [w, h], "float": image.is_float, "colorspace": image.colorspace_settings.name,
                    "unit_error": float(np.abs(np.linalg.norm(rgb * 2 - 1, axis=-1) - 1).max())}
    library = exr_channels(settings.filepath)
    out["exr_channels"] = sorted(library)
    dn = np.stack([library[f"displaced_normal.{c}"] for c in "RGB"], axis=-1)[::-1]
    out["exr_vs_image"] = float(np.abs(dn - rgb).max())

    # the same bake written by the numpy writer, as on a platform without an OpenEXR wheel
    real = sys.modules.get("OpenEXR")
    sys.modules["OpenEXR"] = None
    settings.filepath = os.path.join(work, "maps_fallback.exr")
    out["bake_fallback"] = sorted(bpy.ops.object.bake_displaced_normals())
    sys.modules["OpenEXR"] = real
    fallback = exr_channels(settings.filepath)
    out["fallback_channels"] = sorted(fallback)
    out["fallback_differs"] = sorted(k for k in library if k not in fallback
                                     or fallback[k].tobytes() != library[k].tobytes())

    bpy.ops.preferences.addon_disable(module=module)
    out["enabled_after_disable"] = module in bpy.context.preferences.addons
    out["after_disable"] = registered()
    bpy.ops.preferences.addon_enable(module=module)
    out["after_enable_again"] = registered()
    bpy.ops.preferences.addon_disable(module=module)
    out["after_disable_again"] = registered()
except BaseException:
    out["error"] = traceback.format_exc()
finish()
'''


def run_installed(zip_path, tmp_path, mode):
    """Run CHILD on a fresh Blender with every user folder inside tmp_path: ``mode`` "full"
    installs, bakes, disables and re-enables; "accel" installs and reports core/compiled/__init__.py's path.
    Returns (the child's findings, the user folder)."""
    user = tmp_path / "blender-user"
    work = tmp_path / "work"
    work.mkdir()
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    env.pop("DNB_ACCEL", None)  # the path is chosen by what is installed
    if mode == "accel":
        # a fresh install's first bake takes the numpy path while numba's cache is cold, unless
        # asked for the compiled path (core/compiled/warm_up.py)
        env["DNB_ACCEL"] = "numba"
    # every user folder inside tmp_path: BLENDER_USER_RESOURCES roots them all (4.2 to 5.3), and
    # each one is also set on its own
    env["BLENDER_USER_RESOURCES"] = str(user)
    for kind in ("CONFIG", "SCRIPTS", "EXTENSIONS", "DATAFILES"):
        env[f"BLENDER_USER_{kind}"] = str(user / kind.lower())
    child = tmp_path / "child.py"
    child.write_text(CHILD)
    result = subprocess.run([sys.executable, str(child), str(zip_path), str(work), MODULE, mode],
                            cwd=str(work), env=env, capture_output=True, text=True, timeout=SUBPROCESS_TIMEOUT)
    lines = [line for line in result.stdout.splitlines() if line.startswith("RESULT ")]
    assert lines, f"no result (exit {result.returncode}):\n{result.stdout}\n{result.stderr}"
    out = json.loads(lines[-1][len("RESULT "):])
    assert "error" not in out, out["error"] + "\n" + result.stderr
    assert out["numba_hidden"], "the interpreter's own numba was not hidden from the child"
    return out, user


def test_install_bake_and_disable_in_isolated_user_folders(package_zip, tmp_path):
    out, user = run_installed(package_zip, tmp_path, "full")
    for path in out["paths"].values():
        assert Path(path).is_relative_to(user), out["paths"]
    assert Path(out["repo"]).is_relative_to(user)
    assert out["before"] == []

    assert out["install"] == ["FINISHED"]
    assert out["enabled"]
    assert Path(out["module_file"]).is_relative_to(Path(out["repo"]))  # the installed copy, not the repo
    assert set(out["after_install"]) >= {"OBJECT_OT_bake_displaced_normals", "NODE_OT_dnb_new_displacement_group",
                                         "VIEW3D_PT_displaced_normals", "Scene.displaced_normals",
                                         "object.bake_displaced_normals", "node.dnb_new_displacement_group"}

    assert out["bake"] == ["FINISHED"]
    # no wheels in the zip and the interpreter's numba hidden: the numpy path
    assert out["accel_path"] == "numpy", out["accel_describe"]
    assert out["numba_file"] is None
    assert out["image"]["size"] == [64, 32]
    assert out["image"]["float"] and out["image"]["colorspace"] == "Non-Color"
    assert out["image"]["unit_error"] < 1e-4
    layers = {"displaced_normal", "normal", "geometric_normal", "geometric_displaced_normal"}
    assert set(out["exr_channels"]) >= {f"{n}.{c}" for n in layers for c in "RGB"} | {"coverage.Y"}
    assert out["exr_vs_image"] < 1e-6

    assert out["bake_fallback"] == ["FINISHED"]
    assert out["fallback_channels"] == out["exr_channels"]
    assert out["fallback_differs"] == []

    assert not out["enabled_after_disable"]
    assert out["after_disable"] == []
    assert set(out["after_enable_again"]) == set(out["after_install"])
    assert out["after_disable_again"] == []


@pytest.fixture(scope="module")
def accel_zip(tmp_path_factory, request):
    """A linux-x64 zip with the OpenEXR, numba and llvmlite wheels of the running Python only
    (about 65 MB). The wheels are kept in pytest's cache folder, so only the first run needs the
    network (or pip's own cache); without either the test is skipped, saying so."""
    if not sys.platform.startswith("linux") or os.uname().machine != "x86_64":
        pytest.skip("the bundled wheels are installed on linux-x64 only")
    tmp = tmp_path_factory.mktemp("package-accel")
    cache = (request.config.cache.mkdir("dnb-wheels-cache") if getattr(request.config, "cache", None)
             else tmp / "wheels-cache")  # -p no:cacheprovider
    python = f"{sys.version_info[0]}.{sys.version_info[1]}"
    env = dict(os.environ, PIP_RETRIES="0", PIP_TIMEOUT="15")  # offline: fail fast, then skip
    result = subprocess.run([sys.executable, str(ROOT / "tools" / "build.py"), "--platform", "linux-x64",
                             "--python", python, "--wheels-cache", str(cache),
                             "--output-dir", str(tmp / "dist"), "--build-dir", str(tmp / "build")],
                            capture_output=True, text=True, timeout=SUBPROCESS_TIMEOUT, env=env)
    log = result.stdout + result.stderr
    if result.returncode != 0 and "no wheel could be fetched" in log:
        pytest.skip("no wheel could be fetched (no network, nothing in pip's cache):\n" + log)
    assert result.returncode == 0, log
    if "goes without numba" in log:
        pytest.skip(f"no numba or llvmlite wheel for Python {python} on linux-x64 could be fetched:\n" + log)
    zips = list((tmp / "dist").glob("*.zip"))
    assert [z.name for z in zips] == ["displaced_normals-1.0.0-linux_x64.zip"], log
    assert f"numba for Python {python}" in log
    return zips[0]


def test_accel_zip_lists_its_wheels_for_linux_only(accel_zip):
    with zipfile.ZipFile(accel_zip) as z:
        names = z.namelist()
        manifest = tomllib.loads(z.read("blender_manifest.toml").decode())
    wheels = sorted(n.split("/")[1].split("-")[0].lower() for n in names if n.startswith("wheels/"))
    assert wheels == ["llvmlite", "numba", "openexr"]
    assert all("x86_64" in n for n in names if n.startswith("wheels/"))
    assert manifest["build"]["generated"]["platforms"] == ["linux-x64"]
    assert sorted(manifest["build"]["generated"]["wheels"]) == sorted(
        "./" + n for n in names if n.startswith("wheels/"))
    _build_module().check_zip(str(accel_zip))


def test_installed_accel_zip_takes_the_numba_path_with_its_own_numba(accel_zip, tmp_path):
    """The zip's numba, not the interpreter's: the child hides the interpreter's own numba and
    llvmlite (HideInterpretersNumba, first on sys.meta_path, finds them anywhere on sys.path but
    in that site-packages; checked by an import before Blender starts), and both modules' files
    must lie in the site-packages Blender installs bundled wheels into, under the throw-away
    extensions folder (``.local/lib/python3.X/site-packages``)."""
    out, user = run_installed(accel_zip, tmp_path, "accel")
    assert out["install"] == ["FINISHED"] and out["enabled"]
    assert out["accel_path"] == "numba", out["accel_describe"]
    assert out["accel_describe"].startswith("numba ")
    assert out["accel_bake"]["path"] == out["accel_describe"] and out["accel_bake"]["covered"] > 0
    assert out["accel_bake"]["compile"] > 0
    site_packages = Path(out["paths"]["EXTENSIONS"]) / ".local" / "lib" / f"python3.{sys.version_info[1]}"
    site_packages = site_packages / "site-packages"
    assert Path(out["paths"]["EXTENSIONS"]).is_relative_to(user)
    for name in ("numba", "llvmlite"):
        assert out[f"{name}_file"] and Path(out[f"{name}_file"]).is_relative_to(site_packages), out
