"""Job files run on worker processes: local ones (``--workers N``) or a Dask cluster's
(``--dask ADDRESS``, ``--dask local:N``).

Every worker is a process of its own with its own Blender (the bpy module), baking one job
at a time (:func:`run_task`): Blender's Python is not thread-safe, and each bake already uses
a thread per core. A worker that dies in the middle of a job is replaced, and its job is
tried once more; a job that takes down its worker twice ends failed. Dask is imported only
here and only for ``--dask``: the extension inside Blender never needs it.
"""

import json
import os
import queue
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from collections import deque

from ...core.errors import BakeError
from ...core.io import fingerprint
from ...core.jobs import jobfile, options

# a job may take down its worker this many times before it is given up
TRIES = 2
# deaths of its worker a task survives on a LocalCluster (its start counter, ``_attempt``,
# fails it after TRIES starts first)
DASK_ALLOWED_FAILURES = 8
# seconds a task waits for its start counter (set by the client before the task is submitted)
COUNTER_SECONDS = 60
# seconds a worker let go has to leave once the run's last answer is in, before it is killed
LEAVE_SECONDS = 30
# seconds with no worker alive (lost, or none ever joined) before the jobs not done end failed
# (--worker-timeout)
WORKER_TIMEOUT = 120.0
# Dask: seconds to reach the scheduler, for each question to it, and to close a client or a
# LocalCluster; how often the futures are polled and the workers asked for
CONNECT_SECONDS = 30
ASK_SECONDS = 30
CLOSE_SECONDS = 30
POLL_SECONDS = 0.1
CHECK_SECONDS = 2.0
CRASHED = "the job crashed its worker twice (the worker process died while baking it: out of memory, or a crash)"
# a local worker: its answers on the stdout it was started with, Blender's own prints (from the
# import of bpy on) to the null device
_BOOT = ("import os, runpy, sys; answer = os.dup(1); null = os.open(os.devnull, os.O_WRONLY); "
         "os.dup2(null, 1); os.dup2(null, 2); runpy.run_path(sys.argv[1])['load_package'](); "
         "from displaced_normals.operators.bridge import batch; batch.serve(answer)")
_MARK = "dnb-entry "
_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


# --------------------------------------------------------------------------- one job, in a worker

def run_task(task):
    """Bake one task (``core.jobs.jobfile.tasks``, with ``fingerprint`` and ``threads``) in this
    process's Blender; returns its report entry. Never raises for a job's failure."""
    t0 = time.perf_counter()
    entry = {"blend": task["blend"], "object": task["object"] or "", "output": [], "status": "failed",
             "seconds": 0.0, "error": "", "warnings": []}
    try:
        outcome, name = _bake_task(task)
        entry.update(object=name, output=list(outcome.files), status="done", warnings=list(outcome.warnings))
    except BakeError as exc:
        entry["error"] = str(exc)
    except Exception as exc:  # noqa: BLE001 - one job's failure, reported; the others go on
        entry["error"] = f"internal failure: {type(exc).__name__}: {exc}"
        entry["traceback"] = traceback.format_exc()
    entry["seconds"] = round(time.perf_counter() - t0, 3)
    return entry


def _bake_task(task):
    import bpy

    from .job import Job, bake_object
    package = sys.modules["displaced_normals"]
    if not hasattr(bpy.types.Scene, "displaced_normals"):
        package.register()
    try:
        bpy.ops.wm.open_mainfile(filepath=task["blend"], load_ui=False)
    except RuntimeError as exc:
        detail = str(exc).strip().splitlines()[-1].removeprefix("Error: ")
        raise BakeError(f"cannot open {task['blend']}: {detail}") from None
    job = Job.from_settings(bpy.context.scene.displaced_normals)
    options.apply(job, task["values"])
    job.filepath, job.apply_material, job.image_name, job.images = task["output"], False, "", False
    job.fingerprint, job.threads = task.get("fingerprint", ""), task.get("threads", 0)
    obj = _object(bpy, task["object"])
    return bake_object(obj, bpy.context.evaluated_depsgraph_get(), job), obj.name


def _object(bpy, name):
    if name is None:
        obj = bpy.context.view_layer.objects.active
        if obj is None:
            raise BakeError("the .blend file has no active object: name one with object = \"NAME\"")
        return obj
    obj = bpy.data.objects.get(name)
    if obj is None:
        raise BakeError(f"no object named '{name}' in the file")
    return obj


def serve(fd):
    """A local worker: tasks as JSON lines on stdin, entries as marked JSON lines on ``fd``."""
    answer = os.fdopen(fd, "w", encoding="utf-8")
    for line in sys.stdin:
        entry = run_task(json.loads(line))
        answer.write(_MARK + json.dumps(entry) + "\n")
        answer.flush()
    answer.close()
    # the bpy module of Blender 4.5 hangs at exit with the classes still registered (in a static
    # destructor, on the condition variable of Blender's delayed-close thread), 4.2's crashes
    import bpy
    if hasattr(bpy.types.Scene, "displaced_normals"):
        sys.modules["displaced_normals"].unregister()
    from . import compat
    if compat.teardown_crashes():
        os._exit(0)


# --------------------------------------------------------------------------- local workers

class _Worker:
    """One local worker process and the reader thread that hands its answers to ``inbox``."""

    def __init__(self, number, inbox, scratch):
        self.number, self.task, self.seen = number, None, time.monotonic()
        self.tmp = tempfile.mkdtemp(prefix=f"worker{number}-", dir=scratch)
        env = dict(os.environ, TMPDIR=self.tmp, TEMP=self.tmp, TMP=self.tmp)
        self.process = subprocess.Popen([sys.executable, "-c", _BOOT, os.path.join(_ROOT, "bake.py")],
                                        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                        text=True, encoding="utf-8", env=env)
        threading.Thread(target=self._read, args=(inbox,), daemon=True).start()

    def _read(self, inbox):
        try:
            for line in self.process.stdout:
                if line.startswith(_MARK):
                    inbox.put((self, json.loads(line[len(_MARK):])))
        finally:
            inbox.put((self, None))

    def give(self, task):
        self.task = task
        try:
            self.process.stdin.write(json.dumps(task) + "\n")
            self.process.stdin.flush()
        except OSError:  # it died already: its reader reports the loss, and the task is tried again
            self.stop()

    def stop(self):
        try:
            self.process.stdin.close()
        except OSError:
            pass

    def reap(self, timeout=None):
        """Wait for the ended process (killed if it has not left within ``timeout`` seconds);
        its exit status. Removes its temporary folder."""
        self.stop()  # a pipe with unsent bytes would raise when collected, once the process is gone
        try:
            code = self.process.wait(timeout)
        except subprocess.TimeoutExpired:
            self.process.kill()
            code = self.process.wait()
        shutil.rmtree(self.tmp, ignore_errors=True)
        return code


class LocalPool:
    """``workers`` local worker processes running tasks; ``done(task, entry)`` as each ends.

    Every task ends with an entry: a worker that dies is replaced and its task tried once more
    (TRIES in all); when no worker process can be started and none is left, the tasks not done
    end failed with that reason."""

    def __init__(self, workers, done):
        self.workers, self.done = workers, done
        self.inbox, self.pool, self.started = queue.Queue(), [], 0
        self.todo, self.tries = deque(), {}
        self.scratch, self.leaving = None, []  # workers let go, waited for at the end

    def run(self, tasks):
        self.todo.extend(tasks)
        self.scratch = tempfile.mkdtemp(prefix="dnb-workers-")
        try:
            for _ in range(min(self.workers, len(self.todo))):
                self._start()
            while self.pool:
                try:
                    worker, entry = self.inbox.get(timeout=CHECK_SECONDS)
                except queue.Empty:
                    self._check()
                    continue
                if worker not in self.pool:
                    continue  # the end of a worker already let go
                if entry is None:
                    self._lost(worker)
                else:
                    self.done(worker.task, entry)
                    self._next(worker)
        finally:
            for worker in self.pool:
                worker.process.kill()
                worker.reap()
            for worker in self.leaving:
                worker.reap(timeout=LEAVE_SECONDS)
            shutil.rmtree(self.scratch, ignore_errors=True)

    def _check(self):
        """No answer for a while: a worker whose process has ended without its reader saying
        so (a child of it holding the pipe) is lost all the same."""
        now = time.monotonic()
        for worker in list(self.pool):
            if worker.process.poll() is None:
                worker.seen = now
            elif now - worker.seen > CHECK_SECONDS:
                self._lost(worker)

    def _start(self):
        """A new worker with the next task; when none can be started and no other is left to
        take the tasks, they end failed."""
        self.started += 1
        try:
            worker = _Worker(self.started, self.inbox, self.scratch)
        except OSError as exc:
            if not self.pool:
                for task in self.todo:
                    self.done(task, failed_entry(task, f"cannot start a worker process: {exc}"))
                self.todo.clear()
            return
        self.pool.append(worker)
        self._next(worker)

    def _next(self, worker):
        """Give the worker the next task, or let it go."""
        worker.task = None
        if self.todo:
            worker.give(self.todo.popleft())
        else:  # not waited for here: the other workers' answers keep coming in meanwhile
            worker.stop()
            self.pool.remove(worker)
            self.leaving.append(worker)

    def _lost(self, worker):
        """A worker died: its task is tried again (at most TRIES times in all), on a new worker."""
        self.pool.remove(worker)
        code = worker.reap(timeout=LEAVE_SECONDS)
        task = worker.task
        if task is not None:
            sweep_temporaries(task["output"])
            self.tries[id(task)] = self.tries.get(id(task), 0) + 1
            if self.tries[id(task)] < TRIES:
                self.todo.appendleft(task)
            else:
                self.done(task, failed_entry(task, f"{CRASHED}; its last exit status was {code}"))
        if self.todo:
            self._start()


def failed_entry(task, error):
    return {"blend": task["blend"], "object": task["object"] or "", "output": [], "status": "failed",
            "seconds": 0.0, "error": error, "warnings": []}


def sweep_temporaries(output):
    """Remove the temporaries a killed worker left beside ``output`` (every tile of a set)."""
    from ...core.io import files
    for path in files.temporaries_of(output):
        try:
            os.unlink(path)
        except OSError:
            pass


# --------------------------------------------------------------------------- Dask

# Blender must be used from the thread that imported it: on a Dask worker that is the task
# thread (one per worker: --nthreads 1), so the task is a small function sent by value that
# imports this module (and with it bpy) there, never on the worker's event loop
_TRAMPOLINE = """
def dnb_task(task, code):
    import importlib
    return importlib.import_module("displaced_normals.operators.bridge.batch").dask_task(task, code)
"""
_BPY_THREAD = threading.get_ident()


def _trampoline():
    namespace = {"__name__": "__dnb_dask_task__"}
    exec(_TRAMPOLINE, namespace)
    return namespace["dnb_task"]


def dask_task(task, code):
    """A task on a Dask worker (``code``: the digest of the extension's code the client sent)."""
    here = sys.modules["displaced_normals"].__file__ or ""
    if code not in here:
        return failed_entry(task, "this Dask worker runs another version of the extension's code: "
                                  "restart the Dask workers")
    if threading.get_ident() != _BPY_THREAD:
        return failed_entry(task, "this Dask worker runs tasks on several threads, and Blender needs one: "
                                  "start it with --nthreads 1")
    if _attempt(task) > TRIES:
        return failed_entry(task, CRASHED)
    with _silent_stdout():
        return run_task(task)


def _attempt(task):
    """How many times this task has started on the cluster (a Dask Variable per task, set to
    0 by the client)."""
    from distributed import Variable
    counter = Variable(task["key"] + "-starts")
    count = counter.get(timeout=COUNTER_SECONDS) + 1
    counter.set(count)
    return count


def package_zip(folder):
    """The extension's code as ``displaced_normals_<digest>.zip`` in ``folder`` (for Dask's
    ``upload_file``: workers import the client's code); returns (path, digest)."""
    import hashlib
    import zipfile
    members = []
    for top in ("__init__.py", "blender_manifest.toml", "core", "operators", "ui"):
        base = os.path.join(_ROOT, top)
        walk = [(base, None)] if os.path.isfile(base) else [
            (os.path.join(d, f), None) for d, _, fs in os.walk(base) for f in sorted(fs) if f.endswith(".py")]
        members += [p for p, _ in walk if "__pycache__" not in p]
    h = hashlib.sha256()
    for path in sorted(members):
        h.update(os.path.relpath(path, _ROOT).encode() + b"\0")
        with open(path, "rb") as f:
            h.update(f.read())
    digest = h.hexdigest()[:16]
    out = os.path.join(folder, f"displaced_normals_{digest}.zip")
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
        for path in sorted(members):
            z.write(path, os.path.join("displaced_normals", os.path.relpath(path, _ROOT)))
    return out, digest


def run_dask(tasks, address, done, quiet=True, plain_path=None, worker_timeout=None):
    """Run ``tasks`` on a Dask cluster: the scheduler at ``address``, or with ``local:N`` a
    LocalCluster of N single-threaded worker processes started here (from ``plain_path``, the
    module search path without Blender's entries, while the run lasts).

    Every task ends with ``done(task, entry)``, whatever happens to the cluster: a scheduler
    that cannot be reached or is lost, a LocalCluster that cannot start, or no worker alive for
    ``worker_timeout`` seconds (WORKER_TIMEOUT by default) end the tasks not done as failed,
    with that reason. Nothing here waits without a timeout."""
    saved = list(sys.path)
    if plain_path is not None:
        sys.path[:] = plain_path
    pending = {task["slot"]: task for task in tasks}

    def finish(task, entry):
        if pending.pop(task["slot"], None) is not None:
            done(task, entry)
    try:
        with _one_line_logs():
            reason = _run_dask(tasks, address, finish, quiet, WORKER_TIMEOUT if worker_timeout is None
                               else worker_timeout)
    finally:
        sys.path[:] = saved
    for task in list(pending.values()):
        finish(task, failed_entry(task, reason or "not run: the Dask run ended before it"))


class _OneLine:
    """A logging filter: Dask's own records without their tracebacks (a lost scheduler or a
    nanny that gave up logs its internals' CancelledError), and those that were only one."""

    def filter(self, record):
        record.exc_info = record.exc_text = record.stack_info = None
        return bool(record.getMessage().strip())


class _one_line_logs:
    """While a Dask run lasts, the records of Dask's loggers' handlers (distributed's own
    configuration puts one on its top logger) pass through :class:`_OneLine`; what becomes of
    the jobs is in their entries."""

    def __enter__(self):
        import logging

        import distributed  # noqa: F401 - its import configures its loggers' handlers
        self.filter, self.handlers = _OneLine(), []
        for name in ("distributed", "tornado", ""):
            for handler in logging.getLogger(name).handlers:
                handler.addFilter(self.filter)
                self.handlers.append(handler)

    def __exit__(self, *exc):
        for handler in self.handlers:
            handler.removeFilter(self.filter)
        return False


class _ClusterLost(Exception):
    """The run on the cluster cannot go on: its message is the reason of the jobs not done."""


def _run_dask(tasks, address, done, quiet, worker_timeout):
    """The run on the cluster; returns the reason the jobs not done failed ('' when all ended)."""
    import dask
    from distributed import Client, LocalCluster
    cluster = None
    # the run's folder, removed at its end: the code sent to the workers, and a LocalCluster's
    # workers' temporary folders (Dask's and Blender's), so that a killed worker's cannot stay.
    # A LocalCluster's scheduler sends a worker one job at a time (saturation 1.0 of its one
    # thread; by default it sends a second one, queued there): a worker's death then counts
    # against the job it was baking only, not against one queued behind it
    with tempfile.TemporaryDirectory(prefix="dnb-dask-") as folder, dask.config.set(
            {"distributed.scheduler.allowed-failures": DASK_ALLOWED_FAILURES, "temporary-directory": folder,
             "distributed.scheduler.worker-saturation": 1.0}):
        try:
            if address.startswith("local:"):
                try:
                    cluster = LocalCluster(n_workers=int(address[6:]), threads_per_worker=1, processes=True,
                                           dashboard_address=":0", silence_logs=50 if quiet else 30,
                                           env=dict(TMPDIR=folder, TEMP=folder, TMP=folder))
                except Exception as exc:  # noqa: BLE001 - whatever stopped it, the jobs end failed
                    raise _ClusterLost(f"the local Dask cluster could not start: {_reason(exc)}") from None
            client = _connect(Client, cluster or address)
            try:
                zipped, code = package_zip(folder)
                try:
                    client.upload_file(zipped)
                except Exception as exc:  # noqa: BLE001
                    raise _ClusterLost(f"cannot send the extension's code to the Dask workers: "
                                       f"{_reason(exc)}") from None
                _submit_all(client, tasks, code, done, _Watch(client, worker_timeout, address, cluster))
            finally:
                _close(client.close)
            return ""
        except _ClusterLost as exc:
            return str(exc)
        finally:
            if cluster is not None:
                _close(cluster.close)
            if address.startswith("local:"):
                _kill_spawned()


def _reason(exc):
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[-1]}" if text else type(exc).__name__


def _close(close):
    """``close(timeout=CLOSE_SECONDS)`` of a client or a cluster, whatever it raises (the run
    is over: a cluster that does not close cleanly is killed after it)."""
    try:
        close(timeout=CLOSE_SECONDS)
    except Exception:  # noqa: BLE001, S110 - the jobs have their entries; what is left is killed
        pass


def _kill_spawned():
    """Kill what is left of a LocalCluster's worker processes (spawned children of this
    process), so that nothing of the run outlives it."""
    import psutil
    for child in psutil.Process().children(recursive=True):
        try:
            if "spawn_main" in " ".join(child.cmdline()):
                child.kill()
        except psutil.Error:
            pass


def _submit_all(client, tasks, code, done, watch):
    """Submit every task with its start counter; ``done`` as each ends. Each result is released
    once read (a worker lost afterwards must not run its job again), and the counters are
    deleted only when the run ends (a job run again would wait for its counter).

    The futures are polled, never waited on without a timeout, and the cluster is watched
    (``watch``, a _Watch: raises _ClusterLost when the run cannot go on)."""
    from distributed import Variable
    token, call, futures, counters = os.urandom(6).hex(), _trampoline(), {}, []
    try:
        for i, task in enumerate(tasks):
            task = dict(task, key=f"dnb-{token}-{i}")
            counter = Variable(task["key"] + "-starts", client=client)
            counter.set(0, timeout=ASK_SECONDS)
            counters.append(counter)
            futures[client.submit(call, task, code, key=task["key"], pure=False)] = task
        while futures:
            # ended ones only: a "lost" future (its result's worker died) is computed again
            for future in [f for f in futures if f.status in ("finished", "error", "cancelled")]:
                task = futures.pop(future)
                if future.status == "cancelled":
                    watch.check(force=True)  # a lost scheduler cancels every future
                entry = _dask_entry(future, task)
                future.release()
                done(task, entry)
            if futures:
                watch.check()
                time.sleep(POLL_SECONDS)
    except _ClusterLost:
        raise
    except Exception as exc:  # noqa: BLE001 - a comm error of the client: the scheduler is gone
        raise _ClusterLost(f"lost the Dask scheduler at {watch.address}: {_reason(exc)}") from None
    finally:
        if client.status == "running":
            for counter in counters:
                try:
                    counter.delete()
                except Exception:  # noqa: BLE001, S110 - the run is over; the scheduler forgets them
                    pass


class _Watch:
    """The cluster seen from the client, every CHECK_SECONDS: the scheduler must answer
    (within ASK_SECONDS), and some worker must have been alive within ``timeout`` seconds.

    A LocalCluster is also kept whole: Dask's nanny restarts a killed worker, but a restart
    that fails (the new process killed or dying as it starts) closes the nanny for good; the
    cluster then forgets it and never starts another, and the jobs would wait for a worker
    forever. ``_heal`` starts the workers missing from the cluster's specification."""

    def __init__(self, client, timeout, address, cluster=None):
        self.client, self.timeout, self.address, self.cluster = client, timeout, address, cluster
        self.asked = self.alive = time.monotonic()

    def check(self, force=False):
        now = time.monotonic()
        if not force and now - self.asked < CHECK_SECONDS:
            return
        self.asked = now
        if self.client.status in ("closing", "closed", "failed"):  # its reconnection timed out
            raise _ClusterLost(f"lost the Dask scheduler at {self.address} (the client is {self.client.status})")
        try:
            workers = self.client.nthreads(callback_timeout=ASK_SECONDS)
        except Exception as exc:  # noqa: BLE001 - no answer in time, or no connection
            raise _ClusterLost(f"lost the Dask scheduler at {self.address}: {_reason(exc)}") from None
        if workers:
            self.alive = now
        elif now - self.alive > self.timeout:
            raise _ClusterLost(f"no Dask worker was alive for {self.timeout:g} s (--worker-timeout)")
        if self.cluster is not None and len(workers) < len(self.cluster.worker_spec):
            try:
                self.cluster.sync(_heal, self.cluster, callback_timeout=ASK_SECONDS)
            except Exception:  # noqa: BLE001, S110 - the new worker did not start: tried again at the next check
                pass


async def _heal(cluster):
    """On the LocalCluster's loop: forget its closed nannies (Dask keeps one that failed to
    start among its workers, and one that gave up until the scheduler's lost-worker timeout),
    then start the workers its specification misses."""
    from distributed.core import Status
    for name, nanny in list(cluster.workers.items()):
        if nanny.status in (Status.closing, Status.closed, Status.failed):
            del cluster.workers[name]
    await cluster._correct_state()


def _connect(Client, where):
    try:
        return Client(where, timeout=f"{CONNECT_SECONDS}s")
    except (OSError, TimeoutError) as exc:
        raise _ClusterLost(f"cannot reach the Dask scheduler at {where}: {_reason(exc)}") from None


def _dask_entry(future, task):
    try:
        return future.result(timeout=ASK_SECONDS)
    except Exception as exc:  # noqa: BLE001 - whatever the cluster raised ends this job only
        from distributed import KilledWorker
        if isinstance(exc, KilledWorker):
            return failed_entry(task, CRASHED)
        return failed_entry(task, f"internal failure on the cluster: {type(exc).__name__}: {exc}")


# --------------------------------------------------------------------------- a job file, end to end

def list_objects(blend):
    """Every mesh object with a UV map in the view layer of ``blend`` (for ``all = true``)."""
    import bpy
    with _silent_stdout():
        try:
            bpy.ops.wm.open_mainfile(filepath=blend, load_ui=False)
        except RuntimeError as exc:
            detail = str(exc).strip().splitlines()[-1].removeprefix("Error: ")
            raise BakeError(f"cannot open {blend}: {detail}") from None
        names = mesh_names(bpy.context.view_layer)
        bpy.ops.wm.read_homefile(app_template="")
    return names


class _silent_stdout:
    """Blender's own lines ("Read blend: ...") to the null device while a file is opened."""

    def __enter__(self):
        sys.stdout.flush()
        self.saved = os.dup(1)
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, 1)
        os.close(null)

    def __exit__(self, *exc):
        os.dup2(self.saved, 1)
        os.close(self.saved)
        return False


def mesh_names(view_layer):
    """Names of the mesh objects with a UV map in a view layer, sorted."""
    return sorted(o.name for o in view_layer.objects if o.type == 'MESH' and len(o.data.uv_layers))


class JobRun:
    """A job file's run: the checked tasks, their fingerprints, the progress lines and the report."""

    def __init__(self, path, skip_existing=False, quiet=False, out=None, err=None):
        self.tasks = jobfile.tasks(jobfile.load(path), list_objects)
        self.quiet, self.out, self.err = quiet, out or sys.stdout, err or sys.stderr
        self.entries = [None] * len(self.tasks)
        version, digests = fingerprint.extension_version(), {}
        for i, task in enumerate(self.tasks):
            if task["blend"] not in digests:
                digests[task["blend"]] = fingerprint.file_digest(task["blend"])
            task.update(slot=i, fingerprint=fingerprint.of_task(task, digests[task["blend"]], version))
        self.todo = []
        for task in self.tasks:
            kept = (fingerprint.up_to_date(task["output"], task["fingerprint"], task["values"].get("maps"))
                    if skip_existing else None)
            if kept is None:
                self.todo.append(task)
            else:
                self.done(task, dict(failed_entry(task, ""), status="skipped", output=kept))

    def done(self, task, entry):
        entry["output"] = [os.path.abspath(p) for p in entry["output"]]
        trace = entry.pop("traceback", None)
        self.entries[task["slot"]] = entry
        finished = sum(e is not None for e in self.entries)
        name = entry["object"] or "(active object)"
        where = f"job {task['index']} '{name}' ({os.path.basename(task['blend'])})"
        if entry["status"] == "failed":
            if trace:
                print(trace, file=self.err, end="")
            print(f"error: {where}: {_one_line(entry['error'])}", file=self.err, flush=True)
        for warning in entry["warnings"]:
            print(f"warning: {where}: {_one_line(warning)}", file=self.err, flush=True)
        if not self.quiet:
            files = ", ".join(os.path.basename(p) for p in entry["output"]) or "-"
            print(f"[{finished}/{len(self.entries)}] {entry['status']}: {where} -> {files} "
                  f"({entry['seconds']:.1f} s)", file=self.out, flush=True)

    def run(self, workers=1, dask=None, plain_path=None, worker_timeout=None):
        """Run the tasks not skipped; returns the exit status: 0 when every job is done or
        skipped, 3 when any failed. Every task ends with an entry, whatever its workers do."""
        cores = os.cpu_count() or 1
        share = int(dask[6:]) if dask and dask.startswith("local:") else (0 if dask else workers)
        for task in self.todo:
            task["threads"] = max(1, cores // share) if share else 0
        try:
            if dask:
                run_dask(self.todo, dask, self.done, self.quiet, plain_path, worker_timeout)
            else:
                LocalPool(workers, self.done).run(self.todo)
        finally:
            for task in self.todo:
                sweep_temporaries(task["output"])
        return 0 if all(e is not None and e["status"] != "failed" for e in self.entries) else 3

    def write_report(self, path):
        """The report (``--report``): every job's entry, in the job file's order."""
        from ...core.io.files import atomic_write
        entries = [e if e is not None else failed_entry(t, "not run: the run was stopped")
                   for e, t in zip(self.entries, self.tasks)]
        text = json.dumps({"jobs": entries}, indent=2) + "\n"

        def write(tmp):
            with open(tmp, "w", encoding="utf-8") as f:
                f.write(text)
        atomic_write(os.path.abspath(path), write)


def _one_line(message):
    return str(message).replace("\r", "\\r").replace("\n", "\\n")
