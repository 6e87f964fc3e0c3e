"""A source that must stay on one thread, called from the workers (core.schedule.Served):
errors, interrupts and a stopped bake end every thread and leave none waiting."""

import threading

import numpy as np
import pytest

from displaced_normals.core.displacement import PointFunction
from displaced_normals.core.errors import BakeCancelled, DisplacementError
from displaced_normals.core.pipeline import BakeSettings, bake, iter_bake
from displaced_normals.core.schedule import Served

from analytic import sphere_mesh

SETTINGS = BakeSettings(width=128, height=64, margin=0, threads=2, tile=16)


def height(P, N, u, v):
    return 0.02 * np.sin(9 * P[:, 2])


def test_calls_from_other_threads_are_made_on_the_owners():
    made = []

    class Source:
        thread_safe = False
        kind = "height"

        def __call__(self, points):
            made.append(threading.get_ident())
            return points * 2

        def twice(self, x):
            made.append(threading.get_ident())
            return 2 * x
    served = Served(Source())
    assert served.kind == "height" and served.thread_safe
    results = []
    worker = threading.Thread(target=lambda: results.append((served(np.arange(3)), served.twice(5))))
    worker.start()
    while worker.is_alive() or len(made) < 2:
        served.serve(0.01)
        if not worker.is_alive() and len(made) < 2:
            break
    worker.join()
    assert results[0][0].tolist() == [0, 2, 4] and results[0][1] == 10
    assert made == [threading.get_ident()] * 2
    # the owner's own calls are made directly; a closed one refuses the others' and fails none of its own
    served.close()
    assert served(np.ones(1)).tolist() == [2.0]
    refused = []
    worker = threading.Thread(target=lambda: refused.append(pytest.raises(BakeCancelled, served, np.ones(1))))
    worker.start()
    worker.join(5)
    assert not worker.is_alive() and refused


class Failing(PointFunction):
    """A one-thread source that fails (or is interrupted) at its ``at``-th call."""

    def __init__(self, error, at):
        super().__init__(height, thread_safe=False)
        self.error, self.at, self.calls = error, at, 0

    def __call__(self, points):
        self.calls += 1
        if self.calls == self.at:
            raise self.error
        return super().__call__(points)


@pytest.mark.parametrize("at", [1, 5])
def test_an_error_of_the_source_is_the_bakes_and_every_worker_ends(at):
    before = set(threading.enumerate())
    with pytest.raises(DisplacementError, match="broken on purpose"):
        bake(sphere_mesh(16, 8), Failing(DisplacementError("broken on purpose"), at), SETTINGS)
    assert set(threading.enumerate()) <= before


def test_an_interrupt_in_the_source_stops_the_bake():
    before = set(threading.enumerate())
    with pytest.raises(KeyboardInterrupt):
        bake(sphere_mesh(16, 8), Failing(KeyboardInterrupt(), 4), SETTINGS)
    assert set(threading.enumerate()) <= before


def test_a_stopped_bake_leaves_no_thread_waiting():
    before = set(threading.enumerate())
    source = PointFunction(height, thread_safe=False)
    steps = iter_bake(sphere_mesh(16, 8), source, SETTINGS)
    seen = 0
    for _ in steps:
        seen += 1
        if seen == 12:
            break
    steps.close()
    assert set(threading.enumerate()) <= before
    # the same source bakes again to the end
    assert bake(sphere_mesh(16, 8), source, SETTINGS).covered > 0
