"""The extension zips, as Blender installs them: one per platform, each with that platform's wheels.

    python tools/build.py [--output-dir dist] [--build-dir build] [--wheels-cache DIR]
                          [--platform NAME] [--python X.Y] [--no-accel | --no-wheels] [--validate-only]

Stages what ships (``__init__.py``, ``bake.py``, ``core/``, ``operators/``, ``ui/``, the
manifest, README.md and LICENSE when present) into ``<build-dir>/stage``, fetches the wheels
pinned in requirements.txt (OpenEXR, and numba with llvmlite for core/compiled/__init__.py) for Python 3.11
(Blender 4.2 to 5.0) and 3.13 (Blender 5.1 and later) on Linux x64, macOS arm64 and x64 and
Windows x64 into ``<build-dir>/wheels-cache`` (reused when present), lists them as ``wheels``
and the platforms as ``platforms`` in the staged manifest only, and builds with Blender's own
``blender_ext.py`` (found in the bpy module of this Python, run as a plain script) with
``--split-platforms``: ``displaced_normals-<version>-<platform>.zip``, each holding only its
platform's wheels (llvmlite is about 60 MB a wheel). A wheel the index lacks leaves its zip
without it, with a note: numba ships only with its llvmlite, and without them the numpy path
runs. Every zip's contents are checked afterwards.

``--platform NAME`` builds that platform's zip only; ``--python X.Y`` fetches the wheels of that
Python only. ``--no-accel`` leaves numba and llvmlite out: one zip for every platform with the
OpenEXR wheels (or the one platform's, with ``--platform``). ``--no-wheels`` builds one zip
without wheels and without the network: EXR files are then written by ``core/io/exr_writer.py``.
``--validate-only`` checks the source manifest and stops.
"""

import argparse
import glob
import importlib.util
import os
import re
import shutil
import subprocess
import sys
import tomllib
import zipfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MANIFEST = "blender_manifest.toml"
SHIPPED_FILES = ("__init__.py", "bake.py", MANIFEST)
SHIPPED_OPTIONAL = ("README.md", "LICENSE")
SHIPPED_DIRS = ("core", "operators", "ui")
# top-level names that must never reach the zip
FORBIDDEN = ("tests", "tools", "docs", "out", "build", "dist", "Makefile", "pytest.ini", ".venv", ".ci", ".git",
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
# numba and llvmlite for Apple silicon are built for macOS 12 and later: on macOS 11 (which Blender
# 4.2 to 5.x still run on) they fail to load and core/compiled/__init__.py takes the numpy path
ACCEL_PLATFORMS = {**PLATFORMS, "macos-arm64": ("macosx_12_0_arm64",)}
# what a wheel's platform tag must match to serve a Blender platform
PLATFORM_PATTERNS = {
    "linux-x64": r"manylinux\w*_x86_64",
    "macos-arm64": r"macosx_\d+_\d+_(arm64|universal2)",
    "macos-x64": r"macosx_\d+_\d+_(x86_64|universal2)",
    "windows-x64": r"win_amd64",
}
# what Blender bundles: a wheel may need it at run time, and else only wheels shipped beside it
BUNDLED = {"numpy"}
# the optional compiled path (core/compiled/__init__.py): numba and the one dependency Blender lacks, llvmlite;
# shipped only together, llvmlite first
ACCEL = ("llvmlite", "numba")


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


def pinned(name):
    """The version of ``name`` pinned in requirements.txt (``name==X.Y.Z``)."""
    with open(os.path.join(ROOT, "requirements.txt"), encoding="utf-8") as f:
        for line in f:
            m = re.match(rf"\s*{re.escape(name)}\s*==\s*([\w.]+)", line, re.IGNORECASE)
            if m:
                return m.group(1)
    raise BuildError(f"requirements.txt pins no {name} version ({name}==X.Y.Z)")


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


def _wheel_matches(filename, name, version, python, platform):
    m = re.fullmatch(r"([\w.]+?)-([\w.]+)-cp(\d+)-cp\d+-([\w.]+)\.whl", filename, re.IGNORECASE)
    return (m is not None and m.group(1).lower() == name.lower() and m.group(2) == version
            and m.group(3) == python.replace(".", "")
            and any(re.fullmatch(PLATFORM_PATTERNS[platform], tag) for tag in m.group(4).split(".")))


def _cached(cache, name, version, python, platform):
    names = sorted(n for n in os.listdir(cache) if _wheel_matches(n, name, version, python, platform))
    return os.path.join(cache, names[-1]) if names else None


def _check_dependencies(path, bundled_with=()):
    """Refuse a wheel that needs anything at run time that Blender does not bundle, nor the zip
    itself: ``bundled_with`` names the wheels that ship beside this one (numba's llvmlite)."""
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
    extra = sorted(set(needs) - BUNDLED - {n.lower() for n in bundled_with})
    if extra:
        raise BuildError(f"{os.path.basename(path)} needs {', '.join(extra)}, which Blender does not bundle")


def fetch_wheel(cache, name, version, python, platform, tags):
    """The wheel of ``name==version`` for (Python, platform): from ``cache``, else downloaded into it.

    Returns its path, or None with a note when the index has none (or is out of reach).
    """
    path = _cached(cache, name, version, python, platform)
    how = "cached "
    if path is None:
        command = [sys.executable, "-m", "pip", "download", "--quiet", "--disable-pip-version-check",
                   "--only-binary=:all:", "--no-deps", "--implementation", "cp",
                   "--python-version", python, "--dest", cache]
        for tag in tags:
            command += ["--platform", tag]
        result = subprocess.run(command + [f"{name}=={version}"], capture_output=True, text=True)
        path = _cached(cache, name, version, python, platform)
        if result.returncode != 0 or path is None:
            reason = (result.stderr.strip().splitlines() or ["no wheel"])[-1]
            print(f"note: no {name} {version} wheel for Python {python} on {platform} ({reason})")
            return None
        how = "fetched"
    print(f"  {how} {os.path.basename(path)}  ({os.path.getsize(path) / 1e6:.2f} MB)  Python {python}, {platform}")
    return path


def fetch_wheels(cache, pins, pythons=PYTHON_VERSIONS, platforms=tuple(PLATFORMS)):
    """The wheels of ``pins`` ({name: version}) for every (Python, platform), into ``cache``.

    OpenEXR ships wherever it has a wheel. numba ships only together with its llvmlite, for the
    same (Python, platform): a combination missing either goes without both (the numpy path
    runs there), with a note. Returns ({platform: [wheel paths]}, {platform: [Pythons with numba]}).
    """
    os.makedirs(cache, exist_ok=True)
    wheels = {platform: [] for platform in platforms}
    accel = {platform: [] for platform in platforms}
    for python in pythons:
        for platform in platforms:
            if "OpenEXR" in pins:
                path = fetch_wheel(cache, "OpenEXR", pins["OpenEXR"], python, platform, PLATFORMS[platform])
                if path is not None:
                    _check_dependencies(path)
                    wheels[platform].append(path)
            if not set(ACCEL) <= set(pins):
                continue
            found = {}
            for name in ACCEL:  # llvmlite first: numba is not fetched without it
                found[name] = fetch_wheel(cache, name, pins[name], python, platform, ACCEL_PLATFORMS[platform])
                if found[name] is None:
                    break
            if None in found.values():
                print(f"note: the {platform} zip goes without numba for Python {python} (the numpy path runs)")
                continue
            for i, name in enumerate(ACCEL):  # numba may need llvmlite: it ships beside it
                _check_dependencies(found[name], bundled_with=ACCEL[:i])
            wheels[platform] += found.values()
            accel[platform].append(python)
    return {p: sorted(set(w)) for p, w in wheels.items()}, accel


def write_manifest(manifest_path, wheels, platforms=()):
    """Add ``wheels = [...]`` (file names) and, when given, ``platforms = [...]`` to a (staged)
    manifest, as top-level keys before the first table."""
    with open(manifest_path, encoding="utf-8") as f:
        text = f.read()
    for key in ("wheels", "platforms"):
        if re.search(rf"^\s*{key}\s*=", text, re.MULTILINE):
            raise BuildError(f"{MANIFEST} already lists {key}: they are added at build time only")
    entry = "wheels = [\n" + "".join(f'  "./wheels/{n}",\n' for n in wheels) + "]\n\n" if wheels else ""
    if platforms:
        entry += "platforms = [" + ", ".join(f'"{p}"' for p in platforms) + "]\n\n"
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
    missing = [n for n in (*SHIPPED_FILES, "core/io/exr_writer.py", "operators/__init__.py", "ui/__init__.py")
               if n not in names]
    if missing:
        raise BuildError(f"{path} lacks {', '.join(missing)}")
    with zipfile.ZipFile(path) as z:
        manifest = tomllib.loads(z.read(MANIFEST).decode("utf-8"))
    # a split zip's own list is [build.generated]'s, which Blender swaps in when it installs
    listed = manifest.get("build", {}).get("generated", {}).get("wheels", manifest.get("wheels", []))
    listed = sorted(os.path.normpath(w).replace(os.sep, "/") for w in listed)
    held = sorted(n for n in names if n.startswith("wheels/") and n.endswith(".whl"))
    if listed != held:
        raise BuildError(f"{path}: the manifest lists the wheels {listed} but the zip holds {held}")
    return names


def parse_args(argv):
    p = argparse.ArgumentParser(prog="tools/build.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--output-dir", default=os.path.join(ROOT, "dist"), help="where the zips go (default dist/)")
    p.add_argument("--build-dir", default=os.path.join(ROOT, "build"),
                   help="staging folder and wheel cache (default build/)")
    p.add_argument("--wheels-cache", help="where fetched wheels are kept (default <build-dir>/wheels-cache)")
    p.add_argument("--no-wheels", action="store_true",
                   help="no wheels at all: one zip for every platform, fast and offline")
    p.add_argument("--no-accel", action="store_true",
                   help="OpenEXR wheels but not numba and llvmlite: one zip for every platform")
    p.add_argument("--platform", choices=sorted(PLATFORMS),
                   help="only this platform's zip (default: one zip per platform)")
    p.add_argument("--python", choices=PYTHON_VERSIONS, action="append",
                   help="wheels for this Python only (repeatable; default: %s)" % ", ".join(PYTHON_VERSIONS))
    p.add_argument("--validate-only", action="store_true", help="validate the source manifest and stop")
    args = p.parse_args(argv)
    if args.no_wheels and (args.platform or args.python or args.no_accel):
        p.error("--no-wheels builds one zip without wheels: --platform, --python and --no-accel do not apply")
    return args


def stage_wheels(staged, cache, args):
    """Fetch the wheels into ``cache``, copy them into ``staged``/wheels and list them (with the
    platforms to split into, unless one zip serves all) in the staged manifest.

    Returns ({platform: [wheel paths]}, {platform: [Pythons with numba]}), empty for --no-wheels.
    """
    if args.no_wheels:
        write_manifest(os.path.join(staged, MANIFEST), [])
        return {}, {}
    names = ("OpenEXR",) if args.no_accel else ("OpenEXR", *ACCEL)
    pins = {name: pinned(name) for name in names}
    platforms = (args.platform,) if args.platform else tuple(PLATFORMS)
    print("wheels: " + ", ".join(f"{n} {v}" for n, v in pins.items()))
    wheels, accel = fetch_wheels(cache, pins, tuple(args.python or PYTHON_VERSIONS), platforms)
    every = sorted({w for ws in wheels.values() for w in ws})
    if not every:
        raise BuildError("no wheel could be fetched (offline?): use --no-wheels for a zip without")
    os.makedirs(os.path.join(staged, "wheels"))
    for w in every:
        shutil.copy2(w, os.path.join(staged, "wheels"))
    split = platforms if (args.platform or not args.no_accel) else ()
    write_manifest(os.path.join(staged, MANIFEST), [os.path.basename(w) for w in every], split)
    if not split:  # one zip for every platform
        return {"": every}, {"": sorted({p for ps in accel.values() for p in ps})}
    return wheels, accel


def build_zips(script, tags, staged, output, split):
    """Run blender_ext.py build (split per platform when asked); returns the zips' paths."""
    os.makedirs(output, exist_ok=True)
    print(f"build {staged}")
    out = blender_ext(script, tags, "build", "--source-dir", staged, "--output-dir", output,
                      *(["--split-platforms"] if split else []))
    # blender_ext.py names every zip it starts ("building: NAME"), but only the last as created
    zips = [os.path.join(output, name) for name in re.findall(r"building: (\S+\.zip)", out)]
    if not zips or not all(os.path.isfile(z) for z in zips):
        raise BuildError("blender_ext.py build did not say which zips it made")
    return zips


def main(argv=None):
    args = parse_args(argv)
    try:
        script, tags = find_blender_ext()
        print(f"validate {os.path.join(ROOT, MANIFEST)}")
        blender_ext(script, tags, "validate", ROOT)
        if args.validate_only:
            return 0
        build_dir = os.path.abspath(args.build_dir)
        staged = os.path.join(build_dir, "stage")
        stage(staged)
        cache = os.path.abspath(args.wheels_cache or os.path.join(build_dir, "wheels-cache"))
        wheels, accel = stage_wheels(staged, cache, args)
        split = [p for p in wheels if p]
        zips = build_zips(script, tags, staged, os.path.abspath(args.output_dir), split)
        for zip_path in zips:
            names = check_zip(zip_path)
            platform = next((p for p in split if zip_path.endswith(f"-{p.replace('-', '_')}.zip")), "")
            if args.no_wheels or args.no_accel:
                numba = ""
            elif accel.get(platform):
                numba = ", numba for Python " + " and ".join(accel[platform])
            else:
                numba = ", without numba (the numpy path runs)"
            bundled = sum(n.startswith("wheels/") for n in names)
            print(f"zip: {zip_path}  ({os.path.getsize(zip_path) / 1e6:.2f} MB, {len(names)} files, "
                  f"{bundled} wheels{numba})")
    except BuildError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
