"""Test set-up: the repository is loaded as the package ``displaced_normals`` whatever its
folder is called, and Blender tests get a fresh file."""

import importlib.util
import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load_package():
    """bake.py's loader: the folder as the package 'displaced_normals'."""
    spec = importlib.util.spec_from_file_location("_dnb_bake_loader", ROOT / "bake.py")
    loader = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(loader)
    return loader.load_package()


_load_package()
if str(ROOT / "tests") not in sys.path:
    sys.path.insert(0, str(ROOT / "tests"))

_registered = False


@pytest.fixture
def bpy():
    """The bpy module with the extension registered and the file reset to the default scene;
    without bpy the test is skipped. Tests take ``bpy`` as a parameter, and test modules keep no
    module-level ``bpy``: a test that forgot the parameter would silently use it, unreset."""
    global _registered
    module = pytest.importorskip("bpy")
    module.ops.wm.read_homefile(app_template="")
    if not _registered:
        sys.modules["displaced_normals"].register()
        _registered = True
    return module


_exit_status = 0


def pytest_sessionfinish(session, exitstatus):
    # the bpy module of Blender 4.5 hangs at exit while Python classes are still registered
    global _registered, _exit_status
    _exit_status = int(exitstatus)
    if _registered:
        sys.modules["displaced_normals"].unregister()
        _registered = False


def pytest_unconfigure(config):
    # ...and the one of Blender 4.2 crashes at exit whatever we do: leave once all is reported
    if "bpy" in sys.modules:
        from displaced_normals.operators.bridge import compat
        if compat.teardown_crashes():
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(_exit_status)
