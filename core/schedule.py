"""The threads of a bake: the map's tiles, the pools that run them (with the displacement on the
calling thread where the source must stay there), and the clock of the stages' seconds.
"""

import queue
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor

from .errors import BakeCancelled


class Clock:
    def __init__(self):
        self.lock = threading.Lock()
        self.totals = {}

    def add(self, stage, seconds):
        with self.lock:
            self.totals[stage] = self.totals.get(stage, 0.0) + seconds


def timed(fn, *args):
    """(fn(*args), the seconds it took)."""
    t0 = time.perf_counter()
    return fn(*args), time.perf_counter() - t0


def map_tiles(width, height, size):
    return [(x, y, min(x + size, width), min(y + size, height))
            for y in range(0, height, size) for x in range(0, width, size)]


# how long a worker future is waited on before the generator yields a "still working" tick
_TICK = 0.05


def wait(future, tick=False):
    """Generator: wait for a future, yielding ``tick`` at every tick; returns its result."""
    while True:
        try:
            return future.result(timeout=_TICK)
        except TimeoutError:
            yield tick


def build(fn, *args, tick=False):
    """Generator: ``fn(*args)`` on a thread of its own (the bake's set-up), yielding ``tick``
    at every tick while it runs, so that the caller's thread (an event loop's) is never held
    longer than a tick; returns its result. Closing it (or an interrupt while it waits) waits for
    ``fn`` to end (a set-up cannot be stopped half-way) and closes its result, if any."""
    pool = ThreadPoolExecutor(max_workers=1)
    future = pool.submit(fn, *args)
    try:
        return (yield from wait(future, tick))
    except BaseException:
        pool.shutdown(wait=True)
        if future.exception() is None and hasattr(future.result(), "close"):
            future.result().close()
        raise
    finally:
        pool.shutdown(wait=True)


def run(tasks, fn, workers, working=None):
    """Generator: run fn over tasks on a pool of ``workers`` threads (each task through
    ``working(fn, task)`` when given: :meth:`Baker.working`); yields True per task done and
    False while waiting. Closing it cancels the tasks not yet started."""
    if workers <= 1:
        for task in tasks:
            fn(task)
            yield True
        return
    with ThreadPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(fn, task) if working is None else pool.submit(working, fn, task) for task in tasks]
        try:
            for f in futures:
                yield from wait(f)
                yield True
        except BaseException:
            for f in futures:
                f.cancel()
            raise


class Served:
    """A displacement source that must stay on one thread (``thread_safe`` False: Blender's node
    evaluation), callable from any thread: a call from another thread waits while the owner's
    loop (:func:`run_served`) makes it. The tiles then run whole on the pool, and the owner's
    thread does nothing but the source's own calls. The source's other attributes read through;
    its methods are served the same way."""

    thread_safe = True

    def __init__(self, source):
        self._source = source
        self._owner = threading.get_ident()
        self._requests = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._closed = False

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        value = getattr(self._source, name)
        if callable(value):
            def method(*args, **kwargs):
                return self._call(value, args, kwargs)
            return method
        return value

    def __call__(self, points):
        return self._call(self._source, (points,), {})

    def _call(self, fn, args, kwargs):
        if threading.get_ident() == self._owner:
            return fn(*args, **kwargs)
        future = Future()
        with self._lock:
            if self._closed:
                raise BakeCancelled()
            self._requests.put((future, fn, args, kwargs))
        return future.result()

    def serve(self, timeout):
        """Make one waiting call (waiting up to ``timeout`` s for one): whether one was made."""
        try:
            future, fn, args, kwargs = self._requests.get(timeout=timeout)
        except queue.Empty:
            return False
        try:
            result = fn(*args, **kwargs)
        except BaseException as error:
            future.set_exception(error if isinstance(error, Exception) else BakeCancelled())
            if not isinstance(error, Exception):
                raise
        else:
            future.set_result(result)
        return True

    def close(self):
        """Refuse further calls and fail the waiting ones (their threads then end their tiles)."""
        with self._lock:
            self._closed = True
        while True:
            try:
                future, *_ = self._requests.get_nowait()
            except queue.Empty:
                return
            future.set_exception(BakeCancelled())


def run_served(tasks, fn, workers, working, served):
    """Generator: :func:`run` for a :class:`Served` source: the pool runs the tasks whole and
    this thread (the source's) makes their calls to the source, one call per step; yields
    True per task done and False after each call or tick. Closing it fails the calls waiting
    and cancels the tasks not yet started."""
    with ThreadPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(working, fn, task) for task in tasks]
        try:
            for f in futures:
                while not f.done():
                    # one call of the source per step: an event loop's step holds at most one
                    served.serve(_TICK)
                    yield False
                f.result()
                yield True
        except BaseException:
            for f in futures:
                f.cancel()
            raise
        finally:
            # (before the pool waits for its threads: those waiting on a call are failed)
            served.close()
