"""Progress lines for front ends without a progress bar (headless bakes)."""

import sys
import time


class ProgressPrinter:
    """A ``progress(done, total)`` callback printing ``<label> NN% (done/total steps, T s)`` at
    every tenth of the way, once the work has taken ``after`` seconds."""

    def __init__(self, label, after=0.0, stream=None):
        self.label = label
        self.after = after
        self.stream = stream
        self.start = time.perf_counter()
        self.shown = -1

    def __call__(self, done, total):
        elapsed = time.perf_counter() - self.start
        if elapsed < self.after:
            return
        tenth = int(10 * done / max(total, 1))
        if tenth > self.shown:
            self.shown = tenth
            print(f"{self.label} {10 * tenth:3d}%  ({done}/{total} steps, {elapsed:.1f} s)",
                  file=self.stream or sys.stdout, flush=True)
