"""The threads of a bake: the map's tiles, the pools that run them (with the displacement on the
calling thread where the source must stay there), and the clock of the stages' seconds.
"""

import threading
import time
from concurrent.futures import ThreadPoolExecutor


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


def run_split(baker, tiles, workers):
    """Generator for tiles whose displacement must stay on this thread: the pool rasterizes
    and finishes tiles while this thread evaluates the displacement, a few tiles ahead (the
    pool on the cores the helper thread leaves: :meth:`Baker.working`; this thread is Blender's
    and not counted)."""
    if workers <= 1:
        yield from run(tiles, baker.tile, 1)
        return
    ahead = workers + 1
    with ThreadPoolExecutor(max_workers=workers) as pool:
        prepared = [pool.submit(baker.working, baker.prepare, box) for box in tiles[:ahead]]
        finishing = []
        try:
            for i in range(len(tiles)):
                tile = yield from wait(prepared[i])
                prepared[i] = None
                if i + ahead < len(tiles):
                    prepared.append(pool.submit(baker.working, baker.prepare, tiles[i + ahead]))
                if tile is not None:
                    baker.displace(tile)
                    finishing.append(pool.submit(baker.working, baker.finish, tile))
                    # one tile's evaluation per step: an event loop's step holds at most one
                    yield False
                else:
                    yield True
                while finishing and (finishing[0].done() or len(finishing) > ahead):
                    yield from wait(finishing.pop(0))
                    yield True
            for f in finishing:
                yield from wait(f)
                yield True
        except BaseException:
            for f in prepared + finishing:
                if f is not None:
                    f.cancel()
            raise
