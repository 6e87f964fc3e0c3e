"""Test set-up: the repository is loaded as the package ``displaced_normals`` whatever its
folder is called, Blender tests get a fresh file, every test module starts with the bake path
undecided (as in a fresh process: core.compiled.reset) and a test that means to cover one path says
which with ``@pytest.mark.bake_path(...)`` (:func:`bake_path`)."""

import contextlib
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

from displaced_normals.core import compiled  # noqa: E402 - the package is loaded above

BAKE_PATHS = ("numba", "numpy", "both")


def pytest_configure(config):
    # pytest.ini passes --strict-markers: a misspelt marker is an error, not a silent no-op
    config.addinivalue_line(
        "markers",
        "bake_path(path, setup=False, baked=True): the test runs on that path ('numba': the compiled "
        "kernels loaded, and with setup=True the compiled set-up; skipped without numba. 'numpy': "
        "core.compiled.numpy_path. 'both': the kernels loaded, the test forcing numpy on its reference "
        "side) and every bake it runs must take it ('both': each path at least once); baked=False: the "
        "test may run no bake")


@pytest.hookimpl(wrapper=True, tryfirst=True)
def pytest_runtest_makereport(item, call):
    # the call's report, for bake_path's check (made only when the test itself passed)
    report = yield
    if report.when == "call":
        item.bake_path_call_passed = report.passed
    return report


@pytest.fixture(autouse=True, scope="module")
def fresh_bake_path():
    """Every test module starts as a fresh process would: no kernels, set-up or expressions
    compiled, nothing forced, no bake recorded (a module that loads the kernels cannot change the
    path of the next module's small bakes)."""
    compiled.reset()
    yield
    compiled.reset()


@pytest.fixture(autouse=True)
def bake_path(request):
    """Put a test marked ``@pytest.mark.bake_path(path, setup=False, baked=True)`` on that path,
    and after it check that every bake it ran (core.compiled.paths_taken) took it; unmarked tests
    are left alone. Bakes in a subprocess (bake.py) are not seen: their process is fresh anyway."""
    marker = request.node.get_closest_marker("bake_path")
    if marker is None:
        yield None
        return
    path = marker.args[0] if marker.args else marker.kwargs.get("path")
    setup, baked = marker.kwargs.get("setup", False), marker.kwargs.get("baked", True)
    if path not in BAKE_PATHS or set(marker.kwargs) - {"path", "setup", "baked"}:
        pytest.fail(f"bake_path takes one of {BAKE_PATHS} and setup=, baked=: {marker}", pytrace=False)
    if path in ("numba", "both"):
        if not compiled.available():
            pytest.skip(f"the compiled path cannot run: {compiled.describe()}")
        compiled.load_kernels()
        if setup:
            compiled.load_setup()
        context = contextlib.nullcontext()
    else:
        context = compiled.numpy_path()
    before = len(compiled.paths_taken())
    with context:
        yield path
    if not getattr(request.node, "bake_path_call_passed", False):
        return  # the test's own failure says more
    taken = compiled.paths_taken()[before:]
    wanted = {"numba", "numpy"} if path == "both" else {path}
    if baked:
        assert taken, f"the test ran no bake on the {path} path (bake_path(..., baked=False) if it means none)"
        assert set(taken) == wanted, f"bake_path({path!r}): the bakes took {taken}"
    else:
        assert set(taken) <= wanted, f"bake_path({path!r}): the bakes took {taken}"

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
    if sys.modules.get("bpy") is not None:
        from displaced_normals.operators.bridge import compat
        if compat.teardown_crashes():
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(_exit_status)
