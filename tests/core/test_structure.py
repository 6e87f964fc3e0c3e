"""The codebase's shape, kept by tests: the core never imports bpy, and no function of the
shipped code is longer than MAX_FUNCTION_LINES (short functions with one job each)."""

import ast
import importlib.util
import subprocess
import sys

import pytest

from helpers import ROOT

MAX_FUNCTION_LINES = 60
SHIPPED = ["__init__.py", "bake.py", "core", "operators", "ui"]


def shipped_files():
    out = []
    for name in SHIPPED:
        path = ROOT / name
        out += sorted(path.rglob("*.py")) if path.is_dir() else [path]
    return out


def core_modules():
    """Every module of core/ and its subpackages (the compiled kernels only where numba is
    installed: core.compiled imports them only then)."""
    skip = {"compiled.kernels", "compiled.setup"} if importlib.util.find_spec("numba") is None else set()
    names = []
    for path in sorted((ROOT / "core").rglob("*.py")):
        parts = path.relative_to(ROOT / "core").with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        if name not in skip:
            names.append("displaced_normals.core" + (f".{name}" if name else ""))
    return names


def test_core_modules_include_the_subpackages():
    """The no-bpy check sees every family of core/ (a flat glob once dropped subpackages)."""
    modules = core_modules()
    for name in ("compiled", "expression.dual", "io.files", "jobs.options", "seams"):
        assert f"displaced_normals.core.{name}" in modules


def test_every_core_module_imports_without_bpy():
    """In a fresh interpreter, importing every core module loads neither bpy nor anything under
    operators/ or ui/ (glTF-Blender-IO's io/ shows how such a rule erodes unchecked)."""
    modules = core_modules()
    assert len(modules) >= 10
    script = "\n".join([
        "import importlib.util, sys",
        f"spec = importlib.util.spec_from_file_location('_loader', {str(ROOT / 'bake.py')!r})",
        "loader = importlib.util.module_from_spec(spec); spec.loader.exec_module(loader)",
        "loader.load_package()",
        *[f"import {m}" for m in modules],
        "bad = sorted(m for m in sys.modules if m == 'bpy' or m.startswith(('bpy.', 'bmesh', 'mathutils',"
        " 'displaced_normals.operators', 'displaced_normals.ui')))",
        "print(','.join(bad))",
    ])
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "", f"core imported: {run.stdout.strip()}"


def test_the_pipeline_does_not_import_udim():
    """core.uv_tiles is a leaf (numpy, core.tolerances, core.errors), and the pipeline, which names
    the tiles of UVs outside the 0..1 square, imports it and not core.udim (which imports the
    pipeline): no import circle."""
    script = "\n".join([
        "import importlib.util, sys",
        f"spec = importlib.util.spec_from_file_location('_loader', {str(ROOT / 'bake.py')!r})",
        "loader = importlib.util.module_from_spec(spec); spec.loader.exec_module(loader)",
        "loader.load_package()",
        "before = set(sys.modules)",
        "import displaced_normals.core.uv_tiles",
        "tiles = sorted(m for m in set(sys.modules) - before if m.startswith('displaced_normals.core.'))",
        "import displaced_normals.core.pipeline",
        "print(','.join(tiles), 'displaced_normals.core.udim' in sys.modules)",
    ])
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    leaf = ",".join(f"displaced_normals.core.{m}" for m in ("errors", "tolerances", "uv_tiles"))
    assert run.stdout.split() == [leaf, "False"]


def long_functions(path):
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            start = min([node.lineno] + [d.lineno for d in node.decorator_list])
            length = node.end_lineno - start + 1
            if length > MAX_FUNCTION_LINES:
                name = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path
                yield f"{name}:{node.lineno} {node.name} ({length} lines)"


def test_no_shipped_function_is_longer_than_the_limit():
    files = shipped_files()
    assert len(files) >= 20
    found = [f for path in files for f in long_functions(path)]
    assert not found, "split these functions:\n" + "\n".join(found)


def test_the_length_check_sees_a_long_function(tmp_path):
    """The check above can fail: a function one line over the limit is reported."""
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_FUNCTION_LINES - 1))
    path = tmp_path / "long.py"
    path.write_text(f"def long():\n{body}\n\n\ndef short():\n    return 1\n")
    assert not list(long_functions(path))  # exactly the limit: allowed
    path.write_text(f"def long():\n{body}\n    y = 0\n")
    assert len(list(long_functions(path))) == 1


def test_lint_is_clean():
    """ruff with the repository's configuration (pyflakes, bugbear, import order, line length)."""
    pytest.importorskip("ruff")
    run = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", str(ROOT)],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
