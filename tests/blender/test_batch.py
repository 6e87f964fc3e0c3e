"""Many bakes from the command line: several objects, job files over two .blend files on
local worker processes and on a Dask LocalCluster, workers killed in the middle of a job,
--skip-existing and the report. Every file is checked against the same bake run alone."""

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from helpers import ROOT, add_grid, add_sphere, bake_py

pytest.importorskip("bpy")  # the tests get it from the bpy fixture
pytest.importorskip("distributed")
psutil = pytest.importorskip("psutil")


EXPR = "0.02 * sin(20 * u) * cos(9 * v)"



def spread_uvs(obj, factor):
    layer = obj.data.uv_layers[0].uv
    uv = np.empty(len(layer) * 2, dtype=np.float32)
    layer.foreach_get("vector", uv)
    uv = uv.reshape(-1, 2)
    uv[:, 0] *= factor
    layer.foreach_set("vector", uv.ravel())


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    """a.blend: Rock (a sphere), Grid; b.blend: Tile (a grid over UDIM tiles 1001-1003), Camera."""
    # bpy itself, not the bpy fixture: that one is function-scoped, so a module-scoped fixture cannot
    # take it (this one resets the file itself, and saves no extension data)
    import bpy
    folder = tmp_path_factory.mktemp("scenes")
    for name, build in (("a", lambda: (add_sphere(bpy, 16, 8, "Rock"), add_grid(bpy, cuts=4, name="Grid"))),
                        ("b", lambda: (spread_uvs(add_grid(bpy, cuts=6, name="Tile"), 3.0),
                                       bpy.ops.object.camera_add()))):
        bpy.ops.wm.read_homefile(app_template="")
        for obj in list(bpy.data.objects):
            bpy.data.objects.remove(obj)
        build()
        bpy.ops.wm.save_as_mainfile(filepath=str(folder / f"{name}.blend"), copy=True)
    bpy.ops.wm.read_homefile(app_template="")
    return folder


JOBS = f'''
[defaults]
size = 24
expr = "{EXPR}"

[[job]]
blend = "a.blend"
object = ["Rock", "Grid"]
output = "out/a_{{object}}.exr"

[[job]]
blend = "b.blend"
object = "Tile"
output = "out/tile.<UDIM>.png"
margin = 3

[[job]]
blend = "b.blend"
object = "Camera"
output = "out/camera.exr"
'''


def job_folder(scenes, tmp_path, text=JOBS):
    for name in ("a.blend", "b.blend"):
        (tmp_path / name).write_bytes((scenes / name).read_bytes())
    (tmp_path / "out").mkdir()
    (tmp_path / "jobs.toml").write_text(text)
    return tmp_path


@pytest.fixture(scope="module")
def references(scenes, tmp_path_factory):
    """Each object baked alone by bake.py (one process, no job file)."""
    folder = tmp_path_factory.mktemp("references")
    for blend, obj, out, extra in (("a", "Rock", "Rock.exr", []), ("a", "Grid", "Grid.exr", []),
                                   ("b", "Tile", "tile.<UDIM>.png", ["--margin", "3"])):
        code, _, err = bake_py("--blend", str(scenes / f"{blend}.blend"), "--object", obj, "--size", "24",
                               "--expr", EXPR, "--output", str(folder / out), "--quiet", *extra)
        assert code == 0, err
    return folder


def same_maps(path, reference):
    from displaced_normals.core.io.files import read_exr, read_png
    if str(path).endswith(".png"):
        return np.array_equal(read_png(str(path)), read_png(str(reference)))
    a, b = read_exr(str(path)), read_exr(str(reference))
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def check_run(folder, references, code, out, err):
    assert code == 3, (out, err)
    report = json.loads((folder / "report.json").read_text())["jobs"]
    assert [(e["object"], e["status"]) for e in report] == [
        ("Rock", "done"), ("Grid", "done"), ("Tile", "done"), ("Camera", "failed")]
    assert report[3]["error"] == "'Camera' is a camera, not a mesh" and report[3]["output"] == []
    assert all(e["error"] == "" and e["seconds"] > 0 for e in report[:3])
    assert report[0]["blend"] == str(folder / "a.blend")
    assert report[2]["output"] == [str(folder / "out" / f"tile.{n}.png") for n in (1001, 1002, 1003)]
    for entry, refs in zip(report[:3], (["Rock.exr"], ["Grid.exr"], [f"tile.{n}.png" for n in (1001, 1002, 1003)])):
        for path, ref in zip(entry["output"], refs):
            assert same_maps(path, references / ref), path
    assert sorted(os.listdir(folder / "out")) == ["a_Grid.exr", "a_Rock.exr"] + [
        f"tile.{n}.png" for n in (1001, 1002, 1003)]
    assert "error: job 3 'Camera' (b.blend): 'Camera' is a camera, not a mesh" in err
    assert out.count("done: ") == 3 and out.count("failed: ") == 1
    return report


@pytest.mark.parametrize("runner", [["--workers", "2"], ["--dask", "local:2"]])
def test_job_file_over_two_blends_with_a_failing_job(scenes, references, tmp_path, runner):
    folder = job_folder(scenes, tmp_path)
    code, out, err = bake_py("--jobs", "jobs.toml", *runner, "--report", "report.json", cwd=folder)
    check_run(folder, references, code, out, err)


def test_skip_existing_keeps_files_with_the_same_fingerprint(scenes, references, tmp_path):
    folder = job_folder(scenes, tmp_path)
    code, out, err = bake_py("--jobs", "jobs.toml", "--report", "report.json", cwd=folder)
    check_run(folder, references, code, out, err)
    stamps = {p: p.stat().st_mtime_ns for p in (folder / "out").iterdir()}
    # a file without a fingerprint is baked again; the rest are skipped
    from displaced_normals.core.io.files import read_exr, write_exr
    grid = folder / "out" / "a_Grid.exr"
    layers = read_exr(str(grid))
    write_exr(str(grid), {k: v for k, v in layers.items() if k != "coverage"}, layers["coverage"][..., 0] > 0.5)
    code, out, err = bake_py("--jobs", "jobs.toml", "--skip-existing", "--report", "report.json", cwd=folder)
    assert code == 3, err
    report = json.loads((folder / "report.json").read_text())["jobs"]
    assert [e["status"] for e in report] == ["skipped", "done", "skipped", "failed"]
    assert report[2]["output"] == [str(folder / "out" / f"tile.{n}.png") for n in (1001, 1002, 1003)]
    for path, stamp in stamps.items():
        assert (path.stat().st_mtime_ns == stamp) == (path != grid), path
    assert same_maps(grid, references / "Grid.exr")
    # a changed setting in the job file bakes the job again
    (folder / "jobs.toml").write_text(JOBS.replace('margin = 3', 'margin = 2'))
    code, out, err = bake_py("--jobs", "jobs.toml", "--skip-existing", "--report", "report.json", cwd=folder)
    assert [e["status"] for e in json.loads((folder / "report.json").read_text())["jobs"]] == [
        "skipped", "skipped", "done", "failed"]


SLOW = '''
[[job]]
blend = "b.blend"
object = "Tile"
output = "out/slow.<UDIM>.exr"
size = 768
maps = "all"
expr = "0.02 * sin(40 * u) * sin(30 * v) + 0.01 * cos(70 * Px * Py)"

[[job]]
blend = "a.blend"
object = "Rock"
output = "out/rock.exr"
size = 16
'''


def workers_of(pid):
    """The worker processes under bake.py: local workers, or Dask's (spawned by its nanny)."""
    out = []
    try:
        children = psutil.Process(pid).children(recursive=True)
    except psutil.Error:  # it has ended
        return out
    for child in children:
        try:
            line = " ".join(child.cmdline())
        except psutil.Error:
            continue
        if "batch.serve(" in line or ("spawn_main" in line and "resource_tracker" not in line):
            out.append(child)
    return out


def kill_in_the_middle(proc, folder, times, root=None):
    """Kill the worker baking the slow UDIM job once its first tile is written (to a
    temporary), ``times`` times: a worker process under bake.py, or under the process
    ``root`` (a farm's worker). Returns the number of kills."""
    kills, deadline, old = 0, time.monotonic() + 240, set()
    while kills < times and proc.poll() is None and time.monotonic() < deadline:
        staged = {n for n in os.listdir(folder / "out") if n.startswith(".slow.")} - old
        workers = workers_of(root or proc.pid) if staged else []
        if workers:
            for worker in workers:
                worker.kill()
            psutil.wait_procs(workers, timeout=10)
            kills += 1
            # the killed attempt's temporaries (the parent sweeps them later)
            old |= {n for n in os.listdir(folder / "out") if n.startswith(".slow.")}
        time.sleep(0.005)
    return kills


def communicate_or_kill(proc, timeout):
    """``proc.communicate()``; a run still going after ``timeout`` seconds is killed with its
    workers (nothing of it outlives the test) and the test fails with its last words."""
    try:
        return proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        for child in psutil.Process(proc.pid).children(recursive=True):
            child.kill()
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"bake.py still ran after {timeout} s; its stderr ends: {err[-2000:]}")


@pytest.mark.parametrize("runner, times", [(["--workers", "1"], 1), (["--dask", "local:1"], 1),
                                           (["--workers", "1"], 2), (["--dask", "local:1"], 2)])
def test_a_worker_killed_in_the_middle_of_a_job(scenes, tmp_path, runner, times):
    """Killed once, the job is tried again on a new worker and done; killed twice, it ends
    failed with a clear error and leaves no file, and the other job is done either way."""
    folder = job_folder(scenes, tmp_path, SLOW)
    scratch = tmp_path / "tmp"  # the run's temporary folder: empty once it ends
    scratch.mkdir()
    proc = subprocess.Popen([sys.executable, str(ROOT / "bake.py"), "--", "--jobs", "jobs.toml", *runner,
                             "--report", "report.json"], cwd=folder, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=dict(os.environ, TMPDIR=str(scratch)))
    kills = kill_in_the_middle(proc, folder, times)
    out, err = communicate_or_kill(proc, 300)
    assert kills == times, (out, err)
    assert os.listdir(scratch) == [], "temporaries left behind"
    report = json.loads((folder / "report.json").read_text())["jobs"]
    assert report[1]["status"] == "done", (report, err)
    names = sorted(os.listdir(folder / "out"))
    if times == 1:
        assert proc.returncode == 0, err
        assert report[0]["status"] == "done"
        assert names == ["rock.exr"] + [f"slow.{n}.exr" for n in (1001, 1002, 1003)]
    else:
        assert proc.returncode == 3, err
        assert report[0]["status"] == "failed"
        assert report[0]["error"].startswith("the job crashed its worker twice")
        assert names == ["rock.exr"]  # no partial output, no temporary left


def test_several_objects_one_failing(scenes, tmp_path):
    out = tmp_path / "maps"
    out.mkdir()
    code, stdout, err = bake_py("--blend", str(scenes / "a.blend"), "--object", "Rock", "--object", "Nope",
                                "--object", "Grid", "--size", "16", "--expr", EXPR, "--output",
                                str(out / "m_{object}.png"))
    assert code == 3, err
    assert err.strip() == "error: 'Nope': no object named 'Nope' in the file"
    assert sorted(os.listdir(out)) == ["m_Grid.png", "m_Rock.png"]
    assert "baked 'Rock'" in stdout and "baked 'Grid'" in stdout
    code, _, err = bake_py("--blend", str(scenes / "a.blend"), "--all", "--size", "16", "--output",
                           str(out / "all.png"), cwd=tmp_path)
    assert code == 2 and err.strip() == ("error: 2 objects bake into one file: put {object} in --output, "
                                         "as in all_{object}.png")
    code, _, err = bake_py("--blend", str(scenes / "a.blend"), "--all", "--size", "16", "--quiet", "--output",
                           str(out / "all_{object}.exr"))
    assert code == 0, err
    assert {"all_Grid.exr", "all_Rock.exr"} <= set(os.listdir(out))
    code, _, err = bake_py("--jobs", "x.toml", "--size", "16")
    assert code == 2 and err.strip() == ("error: with --jobs, only --workers, --dask, --worker-timeout, --report, "
                                         "--skip-existing and --quiet may be given: put --size in the job file")
    code, _, err = bake_py("--workers", "2", "--size", "16")
    assert code == 2 and "--workers runs the jobs of a job file: give --jobs FILE.toml" in err


# --------------------------------------------------------------------------- runs that cannot go on

def start_run(folder, *args):
    scratch = folder / "tmp"
    scratch.mkdir(exist_ok=True)
    return subprocess.Popen([sys.executable, str(ROOT / "bake.py"), "--", "--jobs", "jobs.toml", *args,
                             "--report", "report.json"], cwd=folder, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=dict(os.environ, TMPDIR=str(scratch)))


def check_all_failed(folder, proc, out, err, words):
    """Exit status 3, every job in the report failed with ``words`` in its reason, one error
    line per job and no traceback, no file and no temporary left."""
    assert proc.returncode == 3, (out, err)
    report = json.loads((folder / "report.json").read_text())["jobs"]
    assert [e["status"] for e in report] == ["failed", "failed"], report
    assert all(words in e["error"] for e in report), report
    assert "Traceback" not in err and "Traceback" not in out, err
    assert err.count("error: job ") == 2, err
    assert os.listdir(folder / "out") == []
    assert os.listdir(folder / "tmp") == [], "temporaries left behind"
    return report


def kill_every_worker(proc, stop):
    """Kill every worker process of ``proc`` as soon as it appears, until ``stop`` is set."""
    killed = 0
    while not stop.is_set() and proc.poll() is None:
        for worker in workers_of(proc.pid):
            try:
                worker.kill()
                killed += 1
            except psutil.Error:
                pass
        time.sleep(0.002)
    return killed


@pytest.mark.parametrize("runner, words", [(["--workers", "2"], "the job crashed its worker twice"),
                                           (["--dask", "local:1", "--worker-timeout", "10"], "")])
def test_every_worker_killed_as_soon_as_it_appears(scenes, tmp_path, runner, words):
    """Workers that never live: every job ends failed with its reason, no traceback, no hang."""
    import threading
    folder = job_folder(scenes, tmp_path, SLOW)
    proc = start_run(folder, *runner)
    stop, kills = threading.Event(), []
    killer = threading.Thread(target=lambda: kills.append(kill_every_worker(proc, stop)), daemon=True)
    killer.start()
    try:
        out, err = communicate_or_kill(proc, 240)
    finally:
        stop.set()
        killer.join(10)
    assert kills and kills[0] >= 1, (out, err)
    report = check_all_failed(folder, proc, out, err, words)
    if runner[0] == "--dask":  # the cluster could not start, or it never kept a worker for 10 s
        assert all(e["error"].startswith(("the local Dask cluster could not start",
                                          "no Dask worker was alive for 10 s",
                                          "the job crashed its worker twice")) for e in report), report


@pytest.fixture
def scheduler(tmp_path):
    """A Dask scheduler of its own process (as a farm's is), on a free port; its address."""
    info = tmp_path / "scheduler.json"
    proc = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                             "--port", "0", "--no-dashboard", "--scheduler-file", str(info)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while not info.exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert info.exists(), "the scheduler did not start"
    time.sleep(0.2)  # the file is written whole
    yield proc, json.loads(info.read_text())["address"]
    proc.kill()
    proc.wait(30)


def dask_worker(address, folder):
    return subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1",
                             "--no-dashboard", "--local-directory", str(folder)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env=dict(os.environ, TMPDIR=str(folder)))


def test_no_worker_ever_joins(scenes, tmp_path, scheduler):
    """A farm's scheduler with no worker: the jobs end failed after --worker-timeout."""
    folder = job_folder(scenes, tmp_path, SLOW)
    t0 = time.monotonic()
    proc = start_run(folder, "--dask", scheduler[1], "--worker-timeout", "4")
    out, err = communicate_or_kill(proc, 120)
    check_all_failed(folder, proc, out, err, "no Dask worker was alive for 4 s (--worker-timeout)")
    assert time.monotonic() - t0 < 90


def test_scheduler_unreachable(scenes, tmp_path):
    import socket
    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    folder = job_folder(scenes, tmp_path, SLOW)
    proc = start_run(folder, "--dask", f"tcp://127.0.0.1:{port}")
    out, err = communicate_or_kill(proc, 150)
    check_all_failed(folder, proc, out, err, f"cannot reach the Dask scheduler at tcp://127.0.0.1:{port}")


def test_scheduler_killed_during_the_run(scenes, tmp_path, scheduler):
    """The farm's scheduler dies while a job bakes: the jobs not done end failed with that
    reason, none is reported done without its file, and no temporary of the run is left."""
    sched, address = scheduler
    folder = job_folder(scenes, tmp_path, SLOW)
    worker_tmp = tmp_path / "worker"
    worker_tmp.mkdir()
    worker = dask_worker(address, worker_tmp)
    try:
        proc = start_run(folder, "--dask", address, "--worker-timeout", "60")
        deadline = time.monotonic() + 180
        while (proc.poll() is None and time.monotonic() < deadline
               and not any(n.startswith(".slow.") for n in os.listdir(folder / "out"))):
            time.sleep(0.01)
        sched.kill()
        out, err = communicate_or_kill(proc, 200)
    finally:
        for child in psutil.Process(worker.pid).children(recursive=True):
            child.kill()
        worker.kill()
        worker.wait(30)
    assert proc.returncode == 3, (out, err)
    report = json.loads((folder / "report.json").read_text())["jobs"]
    assert report[0]["status"] == "failed", report
    assert "lost the Dask scheduler at " + address in report[0]["error"], report
    for entry in report:
        assert entry["status"] in ("done", "failed")
        assert all(os.path.exists(p) for p in entry["output"]) and bool(entry["output"]) == (entry["status"] == "done")
    assert "Traceback" not in err, err


def test_worker_timeout_option(tmp_path):
    (tmp_path / "jobs.toml").write_text("")
    code, _, err = bake_py("--jobs", "jobs.toml", "--worker-timeout", "5", cwd=tmp_path)
    assert code == 2 and err.strip() == ("error: --worker-timeout applies to --dask runs (local workers are "
                                         "started by the run)")
    for bad in ("0", "-3", "soon", "inf", "nan"):
        code, _, err = bake_py("--jobs", "jobs.toml", "--dask", "local:1", "--worker-timeout", bad, cwd=tmp_path)
        assert code == 2 and err.strip() == f"error: --worker-timeout must be a number of seconds above 0, got '{bad}'"


def test_a_local_cluster_whose_nanny_gives_up_gets_its_worker_back(scenes, tmp_path):
    """Dask's nanny restarts a killed worker, but one whose restarted process dies as it starts
    closes for good, and the LocalCluster never starts another: the run used to wait forever.
    The worker is killed while it bakes, then each new one 50 ms after it appears, for 20 s
    (the nanny gives up within a few); the run brings a worker back and bakes both jobs."""
    folder = job_folder(scenes, tmp_path, SLOW)
    proc = start_run(folder, "--dask", "local:1", "--worker-timeout", "60")
    deadline = time.monotonic() + 180
    while (proc.poll() is None and time.monotonic() < deadline
           and not any(n.startswith(".slow.") for n in os.listdir(folder / "out"))):
        time.sleep(0.005)
    seen, end = set(), time.monotonic() + 20
    while proc.poll() is None and time.monotonic() < end:
        for worker in workers_of(proc.pid):
            if worker.pid not in seen:
                time.sleep(0.05)
                try:
                    worker.kill()
                except psutil.Error:
                    pass
                seen.add(worker.pid)
        time.sleep(0.005)
    out, err = communicate_or_kill(proc, 240)
    assert len(seen) >= 3, (out, err)
    assert proc.returncode == 0, err
    assert "Traceback" not in err, err  # Dask's own records of the nanny's end, one line each
    report = json.loads((folder / "report.json").read_text())["jobs"]
    assert [e["status"] for e in report] == ["done", "done"], report
    assert sorted(os.listdir(folder / "out")) == ["rock.exr"] + [f"slow.{n}.exr" for n in (1001, 1002, 1003)]


FOLDER_JOBS = f'''
[defaults]
size = 24
expr = "{EXPR}"

[[job]]
blend = "a.blend"
object = ["Rock", "Grid"]
output = "new/deeper/{{object}}/a.exr"

[[job]]
blend = "b.blend"
object = "Tile"
output = "new/tiles/<UDIM>/tile.png"
margin = 3
'''


def tree(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def test_job_file_into_missing_folders(scenes, references, tmp_path):
    """Two jobs into folders that do not exist: made with their parents (a folder per object,
    per tile), and the files are those of the same bakes run alone."""
    folder = job_folder(scenes, tmp_path, FOLDER_JOBS)
    code, out, err = bake_py("--jobs", "jobs.toml", "--workers", "1", "--quiet", cwd=folder)
    assert code == 0 and err == "", err
    made = [p for p in tree(folder) if p.startswith("new")]
    assert made == ["new", "new/deeper", "new/deeper/Grid", "new/deeper/Grid/a.exr", "new/deeper/Rock",
                    "new/deeper/Rock/a.exr", "new/tiles"] + [
        p for n in (1001, 1002, 1003) for p in (f"new/tiles/{n}", f"new/tiles/{n}/tile.png")]
    for path, ref in (("new/deeper/Rock/a.exr", "Rock.exr"), ("new/deeper/Grid/a.exr", "Grid.exr")) + tuple(
            (f"new/tiles/{n}/tile.png", f"tile.{n}.png") for n in (1001, 1002, 1003)):
        assert same_maps(folder / path, references / ref), path


@pytest.mark.parametrize("third", ['output = "a.blend/x.exr"', 'object = ["Rock", "plain"]\n'
                                   'output = "new/{object}/x.exr"'])
def test_job_file_with_a_folder_that_cannot_be_made_creates_nothing(scenes, tmp_path, third):
    """A job whose folder cannot be made (a plain file in its path) refuses the whole file
    before any job runs: exit 2, one line, and not one folder of the other jobs made."""
    folder = job_folder(scenes, tmp_path, FOLDER_JOBS + f'\n[[job]]\nblend = "a.blend"\n{third}\n')
    (folder / "new").mkdir()
    (folder / "new" / "plain").write_bytes(b"a file")
    before = tree(folder)
    code, out, err = bake_py("--jobs", "jobs.toml", "--workers", "1", "--report", "report.json", cwd=folder)
    assert code == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "job 3" in lines[0], err
    assert "cannot make the output folder " in lines[0] and lines[0].endswith(" is a file"), err
    assert "Traceback" not in err and "done:" not in out
    assert tree(folder) == before  # no folder made, no report


def test_several_objects_with_a_folder_that_cannot_be_made(scenes, tmp_path):
    """bake.py checks every object's folder before it bakes any."""
    (tmp_path / "maps").mkdir()
    (tmp_path / "maps" / "Rock").write_bytes(b"a file where Rock's folder would go")
    code, out, err = bake_py("--blend", str(scenes / "a.blend"), "--all", "--size", "16", "--expr", EXPR,
                             "--output", str(tmp_path / "maps" / "{object}" / "n.png"))
    assert code == 2, err
    assert err.strip() == (f"error: cannot make the output folder {tmp_path / 'maps' / 'Rock'}: "
                           f"{tmp_path / 'maps' / 'Rock'} is a file")
    assert "baked" not in out
    assert tree(tmp_path) == ["maps", "maps/Rock"]  # Grid was not baked either


@pytest.mark.parametrize("times", [1, 2])
def test_a_farm_worker_killed_in_the_middle_of_a_job(scenes, tmp_path, scheduler, times):
    """On a scheduler of its own (Dask's defaults: a task survives three deaths of its worker,
    and the client cannot change that), the job is still tried exactly once more: killed
    once, it is done; killed twice, it ends failed and the other job is done."""
    folder = job_folder(scenes, tmp_path, SLOW)
    worker_tmp = tmp_path / "worker"
    worker_tmp.mkdir()
    worker = dask_worker(scheduler[1], worker_tmp)  # the nanny restarts its killed worker
    try:
        proc = start_run(folder, "--dask", scheduler[1])
        kills = kill_in_the_middle(proc, folder, times, root=worker.pid)
        out, err = communicate_or_kill(proc, 300)
    finally:
        for child in psutil.Process(worker.pid).children(recursive=True):
            child.kill()
        worker.kill()
        worker.wait(30)
    assert kills == times, (out, err)
    report = json.loads((folder / "report.json").read_text())["jobs"]
    assert report[1]["status"] == "done", (report, err)
    if times == 1:
        assert proc.returncode == 0, err
        assert report[0]["status"] == "done", report
        assert sorted(os.listdir(folder / "out")) == ["rock.exr"] + [f"slow.{n}.exr" for n in (1001, 1002, 1003)]
    else:
        assert proc.returncode == 3, err
        assert report[0]["status"] == "failed" and report[0]["error"].startswith("the job crashed its worker twice")
        assert sorted(os.listdir(folder / "out")) == ["rock.exr"]


MAP_JOBS = f'''
[defaults]
size = 24
expr = "{EXPR}"

[[job]]
blend = "a.blend"
object = "Rock"
output = "out/rock_{{map}}.png"
maps = ["displacement", "height"]

[[job]]
blend = "b.blend"
object = "Tile"
output = "out/tile_{{map}}.<UDIM>.png"
maps = "height,displaced_normal"
'''


def test_a_job_file_names_its_maps_in_a_list_and_writes_a_png_per_map(scenes, tmp_path):
    """``maps`` as a list or a comma-separated string; ``{map}`` names each PNG file (with UDIM
    tiles too); --skip-existing knows every file of the set."""
    from displaced_normals.core.io.files import read_png, read_value_range
    folder = job_folder(scenes, tmp_path, MAP_JOBS)
    code, out, err = bake_py("--jobs", "jobs.toml", "--report", "report.json", cwd=folder)
    assert code == 0, err
    report = json.loads((folder / "report.json").read_text())["jobs"]
    rock = [str(folder / "out" / f"rock_{n}.png") for n in ("height", "displacement")]
    tiles = [str(folder / "out" / f"tile_{n}.{t}.png") for t in (1001, 1002, 1003)
             for n in ("displaced_normal", "height")]
    assert report[0]["output"] == rock
    assert sorted(report[1]["output"]) == sorted(tiles)
    assert read_png(rock[0]).shape == (24, 24, 1) and read_png(rock[1]).shape == (24, 24, 3)
    assert 0.005 < read_value_range(rock[0]) <= 0.02
    code, out, err = bake_py("--jobs", "jobs.toml", "--skip-existing", "--report", "report.json", cwd=folder)
    assert code == 0, err
    assert [e["status"] for e in json.loads((folder / "report.json").read_text())["jobs"]] == ["skipped", "skipped"]
    os.remove(rock[1])  # one file of the set missing: the job bakes again
    code, out, err = bake_py("--jobs", "jobs.toml", "--skip-existing", "--report", "report.json", cwd=folder)
    assert [e["status"] for e in json.loads((folder / "report.json").read_text())["jobs"]] == ["done", "skipped"]


def test_a_png_job_of_several_maps_without_the_map_token_is_refused_before_any_bake(scenes, tmp_path):
    folder = job_folder(scenes, tmp_path, MAP_JOBS.replace("rock_{map}.png", "rock.png"))
    code, out, err = bake_py("--jobs", "jobs.toml", cwd=folder)
    assert code == 2
    assert err.strip().endswith("a PNG file holds one map and this job makes 2: put {map} in the output name, "
                                "as in rock_{map}.png"), err
    assert os.listdir(folder / "out") == []
