"""Failures while a map file is written: a full disk half-way through, a real file-size
limit of the operating system, an interrupt (Ctrl+C) inside the writer, and a cancelled
bake.

Whatever happens the old file is intact byte for byte, no temporary file is left beside it,
and the error is an OutputError naming the file and the system's reason, which the operator
and ``bake.py`` report in one line without touching the Blender image.
"""

import errno
import importlib.util
import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from displaced_normals.core.errors import BakeCancelled, OutputError
from displaced_normals.core.io import files

from helpers import ROOT, add_sphere, image_rgb

NO_SPACE = os.strerror(errno.ENOSPC)  # "No space left on device"
OLD = b"the previous map, which must survive\n" * 40


def listing(folder):
    return sorted(os.listdir(folder))


def a_map(h=32, w=48, seed=0):
    return np.random.default_rng(seed).random((h, w, 3)).astype(np.float32)


# --------------------------------------------------------------------------- a full disk

class FullDisk:
    """A disk with ``free`` bytes left, for every writer of core/io/files.py and its fallback
    EXR writer: files opened for writing take bytes until the disk is full, then raise
    OSError(ENOSPC) (or ``error``) with the bytes that fitted already written; the OpenEXR
    package's writer fails the way the library does, with a RuntimeError naming the file.
    """

    def __init__(self, monkeypatch, free, error=None):
        self.free = free
        self.error = error
        self.written = 0
        self.opened = []
        import builtins
        real_open = builtins.open

        def fake_open(file, mode="r", *args, **kwargs):
            f = real_open(file, mode, *args, **kwargs)
            if "w" in mode:
                self.opened.append(str(file))
                return _Filling(f, self)
            return f
        monkeypatch.setattr(files, "open", fake_open, raising=False)
        try:
            from displaced_normals.core.io import exr_writer
        except ImportError:
            exr_writer = None
        if exr_writer is not None:
            monkeypatch.setattr(exr_writer, "open", fake_open, raising=False)
        try:
            import OpenEXR
        except ImportError:
            OpenEXR = None
        if OpenEXR is not None:
            disk, real_file = self, OpenEXR.File

            class File:
                """OpenEXR.File whose write fills the disk: the real bytes, cut short."""

                def __init__(self, *args, **kwargs):
                    self.real = real_file(*args, **kwargs)

                def __enter__(self):
                    return self

                def __exit__(self, *exc):
                    return False

                def write(self, tmp):
                    scratch = tmp + ".scratch"
                    self.real.write(scratch)
                    with real_open(scratch, "rb") as f:
                        data = f.read()
                    os.unlink(scratch)
                    disk.opened.append(tmp)
                    with real_open(tmp, "wb") as f:
                        _Filling(f, disk, library=tmp).write(data)
            monkeypatch.setattr(OpenEXR, "File", File)

    def take(self, n):
        fits = max(0, min(n, self.free - self.written))
        self.written += fits
        return fits


class _Filling:
    """A file object on a :class:`FullDisk`."""

    def __init__(self, f, disk, library=None):
        self.f, self.disk, self.library = f, disk, library

    def write(self, data):
        data = bytes(data)
        fits = self.disk.take(len(data))
        self.f.write(data[:fits])
        if fits < len(data):
            self.f.flush()
            if self.disk.error is not None:
                raise self.disk.error
            if self.library is not None:
                raise RuntimeError(f'Failed to write pixel data to image file "{self.library}". {NO_SPACE}.')
            raise OSError(errno.ENOSPC, NO_SPACE)
        return len(data)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.f.close()
        return False

    def __getattr__(self, name):
        return getattr(self.f, name)


def writers():
    out = [("png", lambda p, m: files.write_png(p, m)),
           ("exr", lambda p, m: files.write_exr(p, {"displaced_normal": m, "normal": m}, coverage=m[..., 0] > 0.5))]
    return out


def full_size(kind, tmp_path):
    """Bytes of the complete file, to fill the disk half-way through it."""
    probe = tmp_path / "probe" / f"map.{kind}"
    probe.parent.mkdir()
    dict(writers())[kind](str(probe), a_map())
    size = probe.stat().st_size
    probe.unlink()
    probe.parent.rmdir()
    return size


@pytest.mark.parametrize("kind, library", [("png", "zlib"), ("exr", "OpenEXR"), ("exr", "fallback")])
def test_disk_full_half_way_keeps_the_old_file(kind, library, tmp_path, monkeypatch):
    if library == "fallback":
        if importlib.util.find_spec("displaced_normals.core.io.exr_writer") is None:
            pytest.skip("no fallback EXR writer")
        monkeypatch.setitem(sys.modules, "OpenEXR", None)  # import OpenEXR fails: the fallback writes
    elif library == "OpenEXR":
        pytest.importorskip("OpenEXR")
    size = full_size(kind, tmp_path)
    path = tmp_path / f"map.{kind}"
    path.write_bytes(OLD)
    before = listing(tmp_path)
    disk = FullDisk(monkeypatch, free=size // 2)
    with pytest.raises(OutputError) as info:
        dict(writers())[kind](str(path), a_map())
    monkeypatch.undo()
    assert disk.written == size // 2 > 0  # the disk really filled half-way through the write
    assert disk.opened and all(os.path.dirname(p) == str(tmp_path) for p in disk.opened)
    message = str(info.value)
    assert message == f"cannot write {path}: {NO_SPACE}", message
    assert "no space left on device" in message.lower()
    assert path.read_bytes() == OLD
    assert listing(tmp_path) == before


@pytest.mark.parametrize("kind", ["png", "exr"])
def test_interrupt_inside_the_writer_keeps_the_old_file(kind, tmp_path, monkeypatch):
    """Ctrl+C half-way through the real writer: the interrupt goes on (it is not turned into
    an error message), the old file stays, the temporary goes."""
    if kind == "exr":
        pytest.importorskip("OpenEXR")
    size = full_size(kind, tmp_path)
    path = tmp_path / f"map.{kind}"
    path.write_bytes(OLD)
    before = listing(tmp_path)
    disk = FullDisk(monkeypatch, free=size // 2, error=KeyboardInterrupt())
    with pytest.raises(KeyboardInterrupt):
        dict(writers())[kind](str(path), a_map())
    monkeypatch.undo()
    assert disk.written == size // 2 > 0
    assert path.read_bytes() == OLD
    assert listing(tmp_path) == before


def test_no_room_for_the_temporary_file(tmp_path, monkeypatch):
    """A disk too full to create even the temporary file: the same one-line OutputError."""
    path = tmp_path / "map.png"
    path.write_bytes(OLD)

    def mkstemp(*args, **kwargs):
        raise OSError(errno.ENOSPC, NO_SPACE)
    monkeypatch.setattr(files.tempfile, "mkstemp", mkstemp)
    with pytest.raises(OutputError, match=f"^cannot write {path}: {NO_SPACE}$"):
        files.write_png(str(path), a_map())
    assert path.read_bytes() == OLD
    assert listing(tmp_path) == ["map.png"]


# a real limit of the operating system: RLIMIT_FSIZE makes the kernel refuse to let a file
# grow past the limit (EFBIG, "File too large"), inside the real writers and the C++ library
FSIZE_SCRIPT = textwrap.dedent("""
    import json, os, resource, signal, sys
    sys.path.insert(0, sys.argv[1])
    import conftest  # the package as displaced_normals
    import numpy as np
    from displaced_normals.core.io import files
    folder, limit = sys.argv[2], int(sys.argv[3])
    old = b"the previous map, which must survive\\n" * 40
    m = np.random.default_rng(0).random((128, 128, 3)).astype(np.float32)
    writers = {"map.png": lambda p: files.write_png(p, m),
               "map.exr": lambda p: files.write_exr(p, {"displaced_normal": m, "position": m})}
    for name in writers:
        with open(os.path.join(folder, name), "wb") as f:
            f.write(old)
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # the write fails instead of killing us
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    out = {}
    for name, write in writers.items():
        path = os.path.join(folder, name)
        try:
            write(path)
            out[name] = ["written", ""]
        except BaseException as exc:
            out[name] = [type(exc).__name__, str(exc)]
        with open(path, "rb") as f:
            out[name].append(f.read() == old)
    out["listing"] = sorted(os.listdir(folder))
    print(json.dumps(out))
""")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_FSIZE and SIGXFSZ as on Linux")
def test_real_file_size_limit_of_the_system(tmp_path):
    pytest.importorskip("OpenEXR")
    limit = 20_000  # bytes: well under either 128x128 map
    proc = subprocess.run([sys.executable, "-c", FSIZE_SCRIPT, str(ROOT / "tests"), str(tmp_path), str(limit)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    reason = os.strerror(errno.EFBIG)  # "File too large"
    for name in ("map.png", "map.exr"):
        kind, message, intact = out[name]
        assert kind == "OutputError", out[name]
        assert message == f"cannot write {tmp_path / name}: {reason}", message
        assert intact
    assert out["listing"] == ["map.exr", "map.png"]


# --------------------------------------------------------------------------- in Blender

@pytest.fixture
def baked_sphere(bpy, tmp_path):
    """A sphere baked once into the image 'Target' and tmp_path/old.exr (and old.png)."""
    add_sphere(bpy, name="Rock")
    props = bpy.context.scene.displaced_normals
    props.image_name = "Target"
    props.width = props.height = 32
    props.expression = "0.01 * sin(20 * u)"
    for name in ("old.png", "old.exr"):
        props.filepath = str(tmp_path / name)
        assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    props.expression = "0.03 * sin(40 * v)"  # a different map from now on
    return props


def state(bpy, props, tmp_path):
    settings = {p.identifier: getattr(props, p.identifier) for p in props.bl_rna.properties
                if p.identifier not in ("rna_type", "node_group")}
    return dict(pixels=image_rgb(bpy.data.images["Target"]).tobytes(), settings=settings,
                images=sorted(i.name for i in bpy.data.images),
                files={n: (tmp_path / n).read_bytes() for n in listing(tmp_path)})


@pytest.mark.parametrize("name", ["old.exr", "old.png"])
def test_operator_on_a_full_disk(name, baked_sphere, bpy, tmp_path, monkeypatch):
    baked_sphere.filepath = str(tmp_path / name)
    before = state(bpy, baked_sphere, tmp_path)
    disk = FullDisk(monkeypatch, free=200)  # bytes: less than either file needs
    with pytest.raises(RuntimeError) as info:
        bpy.ops.object.bake_displaced_normals()
    monkeypatch.undo()
    assert disk.written == 200
    report = str(info.value).strip()
    assert report == f"Error: Cannot write {tmp_path / name}: {NO_SPACE}", report
    assert state(bpy, baked_sphere, tmp_path) == before


def test_job_on_a_full_disk(baked_sphere, bpy, tmp_path, monkeypatch):
    from displaced_normals.operators.bridge.job import Job, bake_object
    baked_sphere.filepath = str(tmp_path / "old.exr")
    before = state(bpy, baked_sphere, tmp_path)
    FullDisk(monkeypatch, free=200)
    with pytest.raises(OutputError, match=f"cannot write .*old.exr: {NO_SPACE}$"):
        bake_object(bpy.context.active_object, bpy.context.evaluated_depsgraph_get(), Job.from_settings(baked_sphere))
    monkeypatch.undo()
    assert state(bpy, baked_sphere, tmp_path) == before


def load_bake_script():
    spec = importlib.util.spec_from_file_location("dnb_bake_script", ROOT / "bake.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_bake_script_on_a_full_disk(baked_sphere, bpy, tmp_path, monkeypatch, capsys):
    """bake.py's main, in this process, on the same fake disk: exit status 2 and one line."""
    script = load_bake_script()
    before = state(bpy, baked_sphere, tmp_path)
    capsys.readouterr()
    FullDisk(monkeypatch, free=200)
    code = script.main(["--object", "Rock", "--size", "32", "--expr", "0.02 * sin(9 * u)",
                        "--output", str(tmp_path / "old.exr"), "--quiet"])
    monkeypatch.undo()
    out, err = capsys.readouterr()
    assert code == 2, err
    assert err.splitlines() == [f"error: cannot write {tmp_path / 'old.exr'}: {NO_SPACE}"], err
    assert "Traceback" not in out + err
    assert state(bpy, baked_sphere, tmp_path) == before


@pytest.mark.parametrize("after", [0, 3])
def test_cancelled_bake_changes_nothing(after, baked_sphere, bpy, tmp_path):
    """A bake cancelled at once, or after a few steps of a several-tile bake."""
    from displaced_normals.operators.bridge.job import Job, bake_object
    baked_sphere.filepath = str(tmp_path / "old.exr")
    baked_sphere.width = baked_sphere.height = 600  # 3x3 tiles of 256
    before = state(bpy, baked_sphere, tmp_path)
    polls, seen = [], []

    def cancelled():
        polls.append(1)
        return len(polls) > after

    with pytest.raises(BakeCancelled):
        bake_object(bpy.context.active_object, bpy.context.evaluated_depsgraph_get(), Job.from_settings(baked_sphere),
                    progress=lambda done, total: seen.append((done, total)), cancelled=cancelled)
    assert len(polls) == after + 1
    assert all(done < total for done, total in seen)  # stopped before the end
    assert state(bpy, baked_sphere, tmp_path) == before
