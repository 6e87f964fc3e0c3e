"""The extension zip, as Blender installs it, with the OpenEXR wheels for every platform.

    python tools/build.py [--output-dir dist] [--no-wheels] [--validate-only] [--build-dir build]

Stages what ships (``__init__.py``, ``bake.py``, ``core/``, ``operators/``, ``ui/``, the
manifest, README.md and LICENSE when present) into ``<build-dir>/stage``, fetches the
OpenEXR wheels pinned in requirements.txt for Python 3.11 (Blender 4.2 to 5.0) and 3.13
(Blender 5.1 and later) on Linux x64, macOS arm64 and x64 and Windows x64 into
``<build-dir>/wheels-cache`` (reused when present), lists them as ``wheels`` in the staged
manifest only, and builds with Blender's own ``blender_ext.py`` (found in the bpy module of
this Python, run as a plain script). The zip's contents are checked afterwards.

``--no-wheels`` builds without wheels and without the network: EXR files are then written
by ``core/exr_writer.py``. ``--validate-only`` checks the source manifest and stops.
"""

import argparse
import glob
import importlib.util
import os
import re
import shutil
import subprocess
import sys
import zipfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MANIFEST = "blender_manifest.toml"
SHIPPED_FILES = ("__init__.py", "bake.py", MANIFEST)
SHIPPED_OPTIONAL = ("README.md", "LICENSE")
SHIPPED_DIRS = ("core", "operators", "ui")
# top-level names that must never reach the zip
FORBIDDEN = ("tests", "tools", "docs", "out", "build", "dist", "Makefile", ".venv", ".ci", ".git",
             "wheels-cache")

# Python versions of the Blender releases we support
PYTHON_VERSIONS = ("3.11", "3.13")
# Blender's platforms -> pip platform tags (pip expands manylinux2014 and macosx_11_0 to the
# older compatible tags; Blender 4.2 needs glibc 2.28 and macOS 11.2 anyway)
PLATFORMS = {
    "linux-x64": ("manylinux_2_28_x86_64", "manylinux2014_x86_64"),
    "macos-arm64": ("macosx_11_0_arm64",),
    "macos-x64": ("macosx_11_0_x86_64",),
    "windows-x64": ("win_amd64",),
}
# what a wheel's platform tag must match to serve a Blender platform
PLATFORM_PATTERNS = {
    "linux-x64": r"manylinux\w*_x86_64",
    "macos-arm64": r"macosx_\d+_\d+_(arm64|universal2)",
    "macos-x64": r"macosx_\d+_\d+_(x86_64|universal2)",
    "windows-x64": r"win_amd64",
}
# what Blender bundles: the only run-time dependency a wheel may have
BUNDLED = {"numpy"}


class BuildError(Exception):
    pass


def find_blender_ext():
    """(blender_ext.py, tags.py) of the bpy module installed for this Python, without importing it."""
    spec = importlib.util.find_spec("bpy")
    if spec is None:
        raise BuildError("the bpy module is not installed for this Python: run with .venv/bin/python "
                         "(make venv), Blender's blender_ext.py comes with it")
    base = (list(spec.submodule_search_locations or []) or [os.path.dirname(spec.origin)])[0]
    found = sorted(glob.glob(os.path.join(base, "*", "scripts", "addons_core", "bl_pkg", "cli",
                                          "blender_ext.py")))
    if not found:
        raise BuildError(f"no addons_core/bl_pkg/cli/blender_ext.py under {base}")
    scripts = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(found[-1]))))
    tags = os.path.join(scripts, "modules", "_bpy_internal", "extensions", "tags.py")
    return found[-1], (tags if os.path.isfile(tags) else "")


def blender_ext(script, tags, *args):
    """Run Blender's extension tool; its output goes to ours. Raises BuildError on failure."""
    command = [sys.executable, script, *args]
    if tags:
        command.append(f"--valid-tags={tags}")
    result = subprocess.run(command, capture_output=True, text=True)
    out = (result.stdout + result.stderr).strip()
    if out:
        print("\n".join("  " + line for line in out.splitlines()))
    if result.returncode != 0:
        raise BuildError(f"blender_ext.py {args[0]} failed (exit {result.returncode})")
    return out


def openexr_version():
    with open(os.path.join(ROOT, "requirements.txt"), encoding="utf-8") as f:
        for line in f:
            m = re.match(r"\s*openexr\s*==\s*([\w.]+)", line, re.IGNORECASE)
            if m:
                return m.group(1)
    raise BuildError("requirements.txt pins no OpenEXR version (OpenEXR==X.Y.Z)")


def stage(folder):
    """Copy what ships into ``folder`` (emptied first)."""
    if os.path.isdir(folder):
        shutil.rmtree(folder)
    os.makedirs(folder)
    for name in SHIPPED_FILES:
        shutil.copy2(os.path.join(ROOT, name), folder)
    for name in SHIPPED_OPTIONAL:
        if os.path.isfile(os.path.join(ROOT, name)):
            shutil.copy2(os.path.join(ROOT, name), folder)
    for name in SHIPPED_DIRS:
        shutil.copytree(os.path.join(ROOT, name), os.path.join(folder, name),
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))


def _wheel_matches(filename, version, python, platform):
    m = re.fullmatch(r"openexr-([\w.]+)-cp(\d+)-cp\d+-([\w.]+)\.whl", filename, re.IGNORECASE)
    return (m is not None and m.group(1) == version and m.group(2) == python.replace(".", "")
            and any(re.fullmatch(PLATFORM_PATTERNS[platform], tag) for tag in m.group(3).split(".")))


def _cached(cache, version, python, platform):
    names = sorted(n for n in os.listdir(cache) if _wheel_matches(n, version, python, platform))
    return os.path.join(cache, names[-1]) if names else None


def _check_dependencies(path):
    """Refuse a wheel that needs anything at run time that Blender does not bundle."""
    with zipfile.ZipFile(path) as z:
        meta = next(n for n in z.namelist() if n.endswith(".dist-info/METADATA"))
        text = z.read(meta).decode("utf-8")
    needs = []
    for line in text.splitlines():
        if line.startswith("Requires-Dist:"):
            requirement, _, marker = line.split(":", 1)[1].partition(";")
            if re.search(r"\bextra\s*==", marker):
                continue  # optional: only with an extra such as [test]
            needs.append(re.match(r"\s*([\w.-]+)", requirement).group(1).lower())
    extra = sorted(set(needs) - BUNDLED)
    if extra:
        raise BuildError(f"{os.path.basename(path)} needs {', '.join(extra)}, which Blender does not bundle")


def fetch_wheels(cache, version):
    """The OpenEXR wheels for every (Python, platform), downloaded into ``cache`` unless there.

    Returns the sorted list of wheel paths; a combination without a wheel is skipped with a note.
    """
    os.makedirs(cache, exist_ok=True)
    wheels = set()
    for python in PYTHON_VERSIONS:
        for platform, tags in PLATFORMS.items():
            path = _cached(cache, version, python, platform)
            if path is None:
                command = [sys.executable, "-m", "pip", "download", "--quiet", "--disable-pip-version-check",
                           "--only-binary=:all:", "--no-deps", "--implementation", "cp",
                           "--python-version", python, "--dest", cache]
                for tag in tags:
                    command += ["--platform", tag]
                result = subprocess.run(command + [f"OpenEXR=={version}"], capture_output=True, text=True)
                path = _cached(cache, version, python, platform)
                if result.returncode != 0 or path is None:
                    reason = (result.stderr.strip().splitlines() or ["no wheel"])[-1]
                    print(f"note: no OpenEXR {version} wheel for Python {python} on {platform}, skipped ({reason})")
                    continue
                how = "fetched"
            else:
                how = "cached "
            _check_dependencies(path)
            print(f"  {how} {os.path.basename(path)}  ({os.path.getsize(path) / 1e6:.2f} MB)  "
                  f"Python {python}, {platform}")
            wheels.add(path)
    return sorted(wheels)


def write_wheels(manifest_path, names):
    """Add ``wheels = [...]`` to a (staged) manifest, as a top-level key before the first table."""
    with open(manifest_path, encoding="utf-8") as f:
        text = f.read()
    if re.search(r"^\s*wheels\s*=", text, re.MULTILINE):
        raise BuildError(f"{MANIFEST} already lists wheels: they are added at build time only")
    entry = "wheels = [\n" + "".join(f'  "./wheels/{n}",\n' for n in names) + "]\n\n"
    m = re.search(r"^\[", text, re.MULTILINE)
    at = m.start() if m else len(text)
    with open(manifest_path, "w", encoding="utf-8") as f:
        f.write(text[:at] + entry + text[at:])


def check_zip(path):
    """Refuse a zip holding anything that must not ship, or missing what must."""
    with zipfile.ZipFile(path) as z:
        names = z.namelist()
    tops = {n.split("/", 1)[0] for n in names}
    bad = sorted(t for t in tops if t in FORBIDDEN or t.startswith((".venv", ".git", "requirements")))
    bad += sorted(n for n in names if "__pycache__/" in n or n.endswith(".pyc"))
    if bad:
        raise BuildError(f"{path} holds what must not ship: {', '.join(bad)}")
    missing = [n for n in (*SHIPPED_FILES, "core/exr_writer.py", "operators/__init__.py", "ui/__init__.py")
               if n not in names]
    if missing:
        raise BuildError(f"{path} lacks {', '.join(missing)}")
    return names


def main(argv=None):
    p = argparse.ArgumentParser(prog="tools/build.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--output-dir", default=os.path.join(ROOT, "dist"), help="where the zip goes (default dist/)")
    p.add_argument("--build-dir", default=os.path.join(ROOT, "build"),
                   help="staging folder and wheel cache (default build/)")
    p.add_argument("--no-wheels", action="store_true", help="no OpenEXR wheels: fast and offline")
    p.add_argument("--validate-only", action="store_true", help="validate the source manifest and stop")
    args = p.parse_args(argv)
    try:
        script, tags = find_blender_ext()
        print(f"validate {os.path.join(ROOT, MANIFEST)}")
        blender_ext(script, tags, "validate", ROOT)
        if args.validate_only:
            return 0
        staged = os.path.join(os.path.abspath(args.build_dir), "stage")
        stage(staged)
        wheels = []
        if not args.no_wheels:
            version = openexr_version()
            print(f"OpenEXR {version} wheels:")
            wheels = fetch_wheels(os.path.join(os.path.abspath(args.build_dir), "wheels-cache"), version)
            if not wheels:
                raise BuildError("no OpenEXR wheel could be fetched (offline?): use --no-wheels for a zip without")
            os.makedirs(os.path.join(staged, "wheels"))
            for w in wheels:
                shutil.copy2(w, os.path.join(staged, "wheels"))
            write_wheels(os.path.join(staged, MANIFEST), [os.path.basename(w) for w in wheels])
        output = os.path.abspath(args.output_dir)
        os.makedirs(output, exist_ok=True)
        print(f"build {staged}")
        out = blender_ext(script, tags, "build", "--source-dir", staged, "--output-dir", output)
        m = re.search(r'created: "([^"]+\.zip)"', out)
        if not m:
            raise BuildError("blender_ext.py build did not say which zip it made")
        zip_path = m.group(1)
        names = check_zip(zip_path)
        print(f"zip: {zip_path}  ({os.path.getsize(zip_path) / 1e6:.2f} MB, {len(names)} files, "
              f"{len(wheels)} wheels)")
    except BuildError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
