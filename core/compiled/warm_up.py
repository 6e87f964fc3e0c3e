"""Whether numba's cache holds this install's kernels, told without importing numba, and the
background process that compiles them into it.

numba caches a kernel beside its module (``core/compiled/__pycache__``, or numba's own cache
folder where that cannot be written), stamped with the module's source and numba's version: a
new copy of the extension (an install, an update) starts with an empty cache, and its first
bake would compile for seconds (20 to 30 s for the bake's kernels on a 2-core machine, 14 s
more for the set-up's). Whether that cache is warm can only be learnt from numba by importing
it (about a second) and loading the kernels, so a process that loaded them writes a marker
(:func:`record`) into the user's cache folder: a JSON file named by this install's key (the
folder of the code, the sources of the kernels, Python's and numba's versions, numba's cache
folder setting), listing numba's index file of every kernel it loaded. The cache is warm
(:func:`is_warm`) while that marker exists and every index file it lists is there, written by
that numba version; deleting numba's cache, moving or updating the extension, or another numba
or Python, makes it cold again.

:func:`start` runs :func:`main` in a process of its own (the same Python, at low priority),
which compiles the kernels (the bake's and the set-up's) and writes the marker. At most one
runs per install key: an attempt file, made exclusively, stands for it until it has ended; it is
removed when the warm-up succeeded or was stopped by this process's exit (:func:`stop`, run at
exit), says so where the warm-up itself failed, so that it is not tried again for this install,
and is taken over where it names a process that no longer runs (its parent crashed). The
process ends with its parent: it reads a pipe from the parent, which the system closes when the
parent ends however it ends, and exits at the end of that pipe. Front ends decide when to start
it (the interface only, never in background mode: operators/).

This module imports nothing of the package at import time (core.compiled imports it).
"""

import atexit
import hashlib
import importlib.util
import json
import os
import subprocess
import sys
import threading

_HERE = os.path.dirname(os.path.abspath(__file__))
# the sources of the kernels numba caches, the bake's (kernels.py, which re-exports the smooth
# method's of surface.py) and the set-up's: the install key changes with any of them
SOURCES = ("kernels.py", "setup.py", "surface.py")
_lock = threading.Lock()
_memo = {}
_running = {}


def numba_version():
    """The installed numba's version, without importing it (its package metadata), or None
    where numba is not installed."""
    module = sys.modules.get("numba")
    if module is not None:
        return module.__version__
    if "numba" not in _memo:
        version = None
        if importlib.util.find_spec("numba") is not None:
            from importlib import metadata
            try:
                version = metadata.version("numba")
            except metadata.PackageNotFoundError:
                version = None
        _memo["numba"] = version
    return _memo["numba"]


def install_key():
    """This install's key (hex): the code's folder, the kernels' sources, Python's and
    numba's versions and NUMBA_CACHE_DIR; None where numba is not installed."""
    version = numba_version()
    if version is None:
        return None
    if "sources" not in _memo:
        digest = hashlib.sha256()
        try:
            for name in SOURCES:
                # through the module's loader: the code may be imported from a zip (Dask workers)
                digest.update(hashlib.sha256(__loader__.get_data(os.path.join(_HERE, name))).digest())
        except OSError:
            return None
        _memo["sources"] = digest.hexdigest()
    parts = (_HERE, _memo["sources"], sys.version, getattr(sys, "abiflags", ""), version,
             os.environ.get("NUMBA_CACHE_DIR", ""))
    return hashlib.sha256("\0".join(parts).encode()).hexdigest()[:32]


def _marker_path(root, key):
    return os.path.join(root, "kernels", key + ".json")


def _read_marker(root, key):
    try:
        with open(_marker_path(root, key), encoding="utf-8") as f:
            marker = json.load(f)
    except (OSError, ValueError):
        return {}
    return marker if isinstance(marker, dict) else {}


def _index_written_by(path, version):
    """True when numba's index file ``path`` exists and starts with ``version`` (numba pickles
    its version first, and ignores an index of another version)."""
    try:
        with open(path, "rb") as f:
            head = f.read(64)
    except OSError:
        return False
    return version.encode() in head


def is_warm(part, root):
    """True when numba's cache holds this install's ``part`` ('bake' or 'setup') kernels, as
    recorded under the cache folder ``root`` by a process that loaded them."""
    key = install_key()
    if key is None:
        return False
    marker = _read_marker(root, key)
    files = marker.get(part)
    if not isinstance(files, list) or not files or marker.get("numba") != numba_version():
        return False
    return all(isinstance(p, str) and _index_written_by(p, marker["numba"]) for p in files)


def index_files(module):
    """numba's index files of the cached kernels of ``module`` that exist (those compiled or
    loaded), from each dispatcher's cache."""
    out = []
    for value in vars(module).values():
        cache_file = getattr(getattr(value, "_cache", None), "_cache_file", None)
        path = getattr(cache_file, "_index_path", None)
        if isinstance(path, str) and os.path.isfile(path):
            out.append(path)
    return sorted(set(out))


def record(part, module, root):
    """Write (or extend) the marker: ``part``'s kernels, the loaded ``module``, are in numba's
    cache. Nothing where it is recorded already, where numba cached none of them (no cache
    folder it could write: every process compiles them again, so the cache stays cold and bakes
    take the numpy path) or where the cache folder cannot be written."""
    key = install_key()
    files = index_files(module)
    if key is None or not files or is_warm(part, root):
        return
    with _lock:
        marker = _read_marker(root, key)
        if marker.get("numba") != numba_version():
            marker = {"numba": numba_version(), "python": sys.version, "folder": _HERE}
        marker[part] = files
        path = _marker_path(root, key)
        temporary = f"{path}.{os.getpid()}.tmp"
        try:
            os.makedirs(os.path.dirname(path), exist_ok=True)
            with open(temporary, "w", encoding="utf-8") as f:
                json.dump(marker, f, indent=1)
            os.replace(temporary, path)
        except OSError:
            return


def failed(root):
    """The log of this install's warm-up where it failed (its attempt file says so), else None."""
    key = install_key()
    if key is None:
        return None
    try:
        with open(_attempt_path(root, key), encoding="ascii") as f:
            text = f.read()
    except (OSError, ValueError):
        return None
    return os.path.join(root, "kernels", key + ".log") if text.startswith("failed") else None


def running():
    """True while a warm-up started by this process runs."""
    process = _running.get("process")
    return process is not None and process.poll() is None


# the warm-up process: the package under the parent's name, without the package's own
# __init__ (the extension's registration, which needs Blender), then core.compiled.warm_up.main
_CHILD = """
import importlib, json, sys, types
package, folder, path = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
sys.path[:] = path
parts = package.split(".")
for i in range(1, len(parts) + 1):
    module = types.ModuleType(".".join(parts[:i]))
    module.__path__ = [folder] if i == len(parts) else []
    sys.modules.setdefault(module.__name__, module)
importlib.import_module(package + ".core.compiled.warm_up").main()
"""


def _attempt_path(root, key):
    return os.path.join(root, "kernels", key + ".attempt")


def _claim(root, key):
    """Make the attempt file exclusively (holding this process's id); False where another
    warm-up has it. An attempt whose process has ended without a word (a crash of its parent:
    POSIX only) is taken over."""
    path = _attempt_path(root, key)
    for _ in range(2):
        try:
            os.makedirs(os.path.dirname(path), exist_ok=True)
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            if not _abandoned(path):
                return False
            _remove(path)
            continue
        except OSError:
            return False
        with os.fdopen(fd, "w") as f:
            f.write(f"{os.getpid()}\n")
        return True
    return False


def _abandoned(path):
    """True for an attempt file naming a process that no longer runs (not one that says its
    warm-up failed, and never on Windows, where no process is asked)."""
    try:
        with open(path, encoding="ascii") as f:
            text = f.read().strip()
    except (OSError, ValueError):
        return False
    if os.name != "posix" or not text.isdecimal():
        return False
    try:
        os.kill(int(text), 0)
    except ProcessLookupError:
        return True
    except OSError:
        return False
    return False


def _python():
    """The interpreter to run the warm-up with: this one's (Blender's own Python in Blender),
    or None where sys.executable is no Python (a program embedding one)."""
    executable = sys.executable or ""
    name = os.path.basename(executable).lower()
    return executable if name.startswith("python") and os.path.isfile(executable) else None


def start(root, package):
    """Start the warm-up (:func:`main` in a process of its own) unless the cache is warm, numba
    is missing, no Python to run it is known or a warm-up of this install has been tried;
    returns the process (a ``subprocess.Popen``) or None. ``package``: the extension's package
    name (``core.compiled`` is ``<package>.core.compiled``)."""
    key, python = install_key(), _python()
    if key is None or python is None or (is_warm("bake", root) and is_warm("setup", root)):
        return None
    with _lock:
        if running() or not _claim(root, key):
            return None
        folder = os.path.dirname(os.path.dirname(_HERE))
        options = {}
        if sys.platform == "win32":
            options["creationflags"] = subprocess.BELOW_NORMAL_PRIORITY_CLASS | subprocess.CREATE_NO_WINDOW
        try:
            log = open(os.path.join(root, "kernels", key + ".log"), "wb")  # noqa: SIM115 - the child's
        except OSError:
            log = subprocess.DEVNULL
        try:
            process = subprocess.Popen([python, "-c", _CHILD, package, folder, json.dumps(sys.path)],
                                       stdin=subprocess.PIPE, stdout=log, stderr=log, **options)
        except OSError:
            os.remove(_attempt_path(root, key))
            return None
        finally:
            if log is not subprocess.DEVNULL:
                log.close()
        _running.update(process=process, root=root, key=key)
        threading.Thread(target=_settle, args=(process, root, key), daemon=True).start()
    return process


def _settle(process, root, key):
    """When the warm-up ends by itself: its attempt file goes where it succeeded (the marker
    says the rest) and says so where it failed, so that this install is not tried again."""
    code = process.wait()
    with _lock:
        if _running.get("process") is not process:
            return  # stopped (stop): its attempt is freed there
        if code == 0:
            _remove(_attempt_path(root, key))
            return
        try:
            with open(_attempt_path(root, key), "w", encoding="ascii") as f:
                f.write(f"failed ({code})\n")
        except OSError:
            pass


def _remove(path):
    try:
        os.remove(path)
    except OSError:
        pass


def stop():
    """Stop this process's warm-up if it still runs (at exit, and when the extension is
    unregistered), and free its attempt: a later session may try again."""
    with _lock:
        process = _running.pop("process", None)
        if process is None:
            return
        if process.poll() is None:
            process.terminate()
            try:
                process.wait(timeout=2)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
            _remove(_attempt_path(_running["root"], _running["key"]))
        if process.stdin is not None:
            process.stdin.close()


atexit.register(stop)


def _watch_parent():
    """Exit at the end of stdin: the parent has ended (the system closed its end of the pipe)."""
    try:
        while sys.stdin.buffer.read(1 << 16):
            pass
    finally:
        os._exit(0)


def main():
    """The warm-up process: compile the bake's kernels and the set-up's (numba caches them, and
    core.compiled records the marker), at low priority, ending with the parent."""
    threading.Thread(target=_watch_parent, daemon=True).start()
    if hasattr(os, "nice"):
        try:
            os.nice(10)
        except OSError:
            pass
    from .. import compiled
    kernels, _ = compiled.load_kernels()
    if kernels is not None:
        compiled.load_setup()
    else:
        print(f"warm-up: the compiled path cannot run: {compiled.describe()}", file=sys.stderr)
    sys.stdout.flush()
    sys.stderr.flush()
    # not through the interpreter's shutdown, which cannot end the thread reading stdin
    os._exit(0 if kernels is not None else 1)
