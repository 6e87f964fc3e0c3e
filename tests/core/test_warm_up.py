"""The first bake after installing (core/compiled/warm_up.py, core.compiled.decide): numba's cache
told cold or warm without importing numba, the numpy path while it is cold (the same maps as the
compiled path's), and the background warm-up: at most once per install, ended with its parent.

Every test points the extension's cache folder (DNB_CACHE_DIR, where the marker lives) at a
fresh folder: a cache numba has filled for this checkout is cold there until a process that
loads the kernels records them. The tests bake with core.compiled as a fresh process would
(core.compiled.reset) and check the paths taken themselves."""

import json
import os
import subprocess
import sys
import time

import pytest

from displaced_normals.core import compiled
from displaced_normals.core.compiled import warm_up
from displaced_normals.core.expression import PAPER_EXPRESSION, compile_expression
from displaced_normals.core.pipeline import BakeSettings, bake

from analytic import sphere_mesh
from helpers import ROOT, assert_same_maps

needs_numba = pytest.mark.skipif(warm_up.numba_version() is None, reason="numba is not installed")


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A fresh cache folder, the path chosen as by default (no DNB_ACCEL), nothing loaded."""
    monkeypatch.setenv("DNB_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("DNB_ACCEL", raising=False)
    compiled.reset()
    yield tmp_path / "cache"
    compiled.reset()


@needs_numba
def test_a_cold_cache_bakes_by_numpy_with_the_compiled_paths_maps(cache, monkeypatch):
    soup, settings = sphere_mesh(48, 24), BakeSettings(width=512, height=512)
    assert compiled.cold("bake") and compiled.cold("setup")
    first = bake(soup, compile_expression(PAPER_EXPRESSION), settings)
    assert first.path == ("numpy (numba's kernels are not compiled yet, the first bake after installing: "
                          "DNB_ACCEL=numba compiles them in the bake)")
    assert "compile" not in first.timings
    # DNB_ACCEL=numba: the bake compiles the kernels (or reads numba's cache) and records them
    monkeypatch.setenv("DNB_ACCEL", "numba")
    assert compiled.compiles(512 * 512) and not compiled.compiles(256 * 256)
    said = []
    compiled.announce(said.append)
    try:
        second = bake(soup, compile_expression(PAPER_EXPRESSION), settings)
    finally:
        compiled.announce(None)
    assert said == ["bake"]
    assert second.path == compiled.describe() and second.timings["compile"] > 0
    assert_same_maps(second, first)
    # a later process, by default: the cache is warm, the bake takes the compiled path
    monkeypatch.delenv("DNB_ACCEL")
    compiled.reset()
    assert not compiled.cold("bake") and compiled.cold("setup")
    third = bake(soup, compile_expression(PAPER_EXPRESSION), settings)
    assert third.path == compiled.describe()
    assert compiled.paths_taken() == ["numba"]
    # a mesh of SETUP_FROM triangles or more with the set-up's kernels not recorded: numpy's set-up
    kernels = compiled.decide(compiled.LOAD_FROM, compiled.SETUP_FROM)
    assert kernels.compiled and kernels.setup is None
    assert kernels.path == compiled.describe() + " (the set-up by numpy: numba's set-up kernels are not compiled yet)"
    assert compiled.decide(compiled.LOAD_FROM, compiled.SETUP_FROM - 1).path == compiled.describe()
    # ...and with DNB_ACCEL=numba the compiled set-up, said first and recorded
    monkeypatch.setenv("DNB_ACCEL", "numba")
    compiled.announce(said.append)
    try:
        kernels = compiled.decide(compiled.LOAD_FROM, compiled.SETUP_FROM)
    finally:
        compiled.announce(None)
    assert said == ["bake", "setup"] and kernels.setup is not None and kernels.path == compiled.describe()
    monkeypatch.delenv("DNB_ACCEL")
    assert not compiled.cold("setup")


@needs_numba
def test_small_bakes_and_forced_paths_are_not_told_cold(cache, monkeypatch):
    soup = sphere_mesh(24, 12)
    small = bake(soup, compile_expression("0.01 * sin(20 * u)"), BakeSettings(width=128, height=128))
    assert small.path == "numpy (a small bake: numba is loaded by bakes of 512 x 512 texels or more)"
    with compiled.numpy_path():
        forced = bake(soup, compile_expression("0.01 * sin(20 * u)"), BakeSettings(width=512, height=512))
    assert forced.path == "numpy (the numpy path was asked for)"
    monkeypatch.setenv("DNB_ACCEL", "numpy")
    assert not compiled.cold("bake") and compiled.start_warm_up() is None
    assert not (cache / "kernels").exists()


def _fake_marker(root, files):
    key = warm_up.install_key()
    (root / "kernels").mkdir(parents=True, exist_ok=True)
    marker = {"numba": warm_up.numba_version(), "bake": [str(f) for f in files]}
    (root / "kernels" / f"{key}.json").write_text(json.dumps(marker))


@needs_numba
def test_the_marker_holds_while_numbas_index_files_do(cache, tmp_path, monkeypatch):
    index = tmp_path / "kernels.fans-404.py313.nbi"
    # numba's index file starts with numba's version, pickled
    index.write_bytes(b"\x80\x05\x95\x0a\x00\x00\x00\x00\x00\x00\x00\x8c\x06" + warm_up.numba_version().encode())
    _fake_marker(cache, [index])
    assert warm_up.is_warm("bake", str(cache)) and not warm_up.is_warm("setup", str(cache))
    index.write_bytes(b"\x80\x05\x95\x0a\x00\x00\x00\x00\x00\x00\x00\x8c\x060.1.0")  # another numba's
    assert not warm_up.is_warm("bake", str(cache))
    index.unlink()  # numba's cache deleted
    assert not warm_up.is_warm("bake", str(cache))
    # another numba cache folder, another install key: no marker
    index.write_bytes(b"\x8c\x06" + warm_up.numba_version().encode())
    assert warm_up.is_warm("bake", str(cache))
    _fake_marker(cache, [])  # numba cached none of them (no folder it could write)
    assert not warm_up.is_warm("bake", str(cache))
    _fake_marker(cache, [index])
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "elsewhere"))
    assert not warm_up.is_warm("bake", str(cache))


@needs_numba
def test_the_warm_up_runs_once_per_install(cache):
    process = compiled.start_warm_up()
    assert process is not None
    assert compiled.start_warm_up() is None  # one at a time
    assert [p.suffix for p in (cache / "kernels").iterdir() if p.suffix != ".log"] == [".attempt"]
    assert process.wait(timeout=900) == 0, (cache / "kernels").glob("*.log")
    for _ in range(100):  # the attempt goes once the warm-up has succeeded
        if not list((cache / "kernels").glob("*.attempt")):
            break
        time.sleep(0.05)
    assert [p.suffix for p in (cache / "kernels").iterdir() if p.suffix != ".log"] == [".json"]
    assert not compiled.cold("bake") and not compiled.cold("setup")
    marker = json.loads(next((cache / "kernels").glob("*.json")).read_text())
    assert len(marker["bake"]) >= 10 and len(marker["setup"]) >= 10
    assert all(os.path.isfile(p) for p in marker["bake"] + marker["setup"])
    assert compiled.start_warm_up() is None  # warm: never again
    # a warm-up that failed leaves its attempt: the install is not tried again
    next((cache / "kernels").glob("*.json")).unlink()
    (cache / "kernels" / f"{warm_up.install_key()}.attempt").write_text("failed (1)\n")
    assert compiled.cold("bake") and compiled.start_warm_up() is None
    log = cache / "kernels" / f"{warm_up.install_key()}.log"
    assert compiled.why_numpy(compiled.LOAD_FROM) == (f"numba's kernels could not be compiled in the background "
                                                       f"(see {log})")


PARENT = """
import os, sys, time
sys.path.insert(0, {root!r})
import bake
bake.load_package()
from displaced_normals.core import compiled
process = compiled.start_warm_up()
print(process.pid if process is not None else 0, os.getpid(), flush=True)
time.sleep(1.0)
if sys.argv[1] == "killed":
    os.kill(os.getpid(), 9)
"""


def parent_pid(parent):
    return int(parent.stdout.split()[1])


def _alive(pid):
    """The process runs (a zombie, ended but not yet reaped, does not count)."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@needs_numba
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("end", ["exits", "killed"])
def test_the_warm_up_does_not_outlive_its_parent(cache, tmp_path, monkeypatch, end):
    # a numba cache folder of its own: the warm-up compiles for many seconds
    env = {**os.environ, "DNB_CACHE_DIR": str(cache), "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    env.pop("DNB_ACCEL", None)
    parent = subprocess.run([sys.executable, "-c", PARENT.format(root=str(ROOT)), end], env=env,
                            capture_output=True, text=True, timeout=120)
    assert parent.returncode == (0 if end == "exits" else -9), parent.stderr
    pid = int(parent.stdout.split()[0])
    assert pid > 0
    deadline = time.monotonic() + 10
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(pid)
    assert not list((cache / "kernels").glob("*.json"))
    # stopped at its parent's exit, its attempt is freed; a killed parent leaves it, naming a
    # process that no longer runs: either way a later session may try again
    attempts = list((cache / "kernels").glob("*.attempt"))
    assert [a.read_text().strip() for a in attempts] == ([] if end == "exits" else [str(parent_pid(parent))])
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "numba"))
    process = compiled.start_warm_up()
    assert process is not None
    warm_up.stop()
    assert process.poll() is not None and not list((cache / "kernels").glob("*.attempt"))


def test_the_set_up_runs_beside_the_callers_ticks():
    """core.schedule.build, the bake's set-up on a thread of its own: the caller gets ticks
    while it runs (one per 50 ms of waiting); closed early, it waits for the set-up and closes what it
    made, leaving no thread behind."""
    import threading

    from displaced_normals.core.schedule import build

    class Made:
        closed = False

        def close(self):
            self.closed = True

    made = []

    def set_up(seconds):
        time.sleep(seconds)
        made.append(Made())
        return made[-1]

    steps = build(set_up, 0.3, tick=(0, 9))
    ticks, t0 = [], time.perf_counter()
    try:
        while True:
            ticks.append((next(steps), time.perf_counter() - t0))
    except StopIteration as stop:
        assert stop.value is made[0] and not made[0].closed
    assert len(ticks) >= 4 and {t for t, _ in ticks} == {(0, 9)}
    # the ticks come while the set-up runs (0.3 s), not after it: the caller is never held for it
    # (a wall-clock bound on the gaps would fail on a loaded machine)
    assert sum(1 for _, at in ticks if at < 0.25) >= 2
    before = threading.active_count()
    steps = build(set_up, 0.3, tick=(0, 9))
    assert next(steps) == (0, 9)
    steps.close()
    assert made[1].closed and threading.active_count() <= before
