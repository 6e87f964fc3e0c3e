"""numpy's transparent-huge-page hint, turned off while a bake runs.

On Linux numpy asks the kernel for huge pages (madvise MADV_HUGEPAGE) for every array of 4 MB
or more. Where the kernel makes huge pages on demand by compacting memory (THP defrag
'madvise', a common default), a process's first touch of such an array can stall: measured at
13.8 ms per MB on one machine, against 0.37 ms per MB for ordinary pages, and a bake at 2048
allocates hundreds of MB. The bake's access is streaming, so huge pages buy it little. The hint
is restored when the bake ends (numpy's own function; nothing else of the process changes).
"""

import contextlib
import threading

try:  # numpy 2
    from numpy._core.multiarray import _set_madvise_hugepage
except ImportError:  # numpy 1.26
    try:
        from numpy.core.multiarray import _set_madvise_hugepage
    except ImportError:  # a numpy without the hint: nothing to turn off
        _set_madvise_hugepage = None

_lock = threading.Lock()
_depth = [0, None]


@contextlib.contextmanager
def ordinary_pages():
    """Within the block (nested or on several threads at once), numpy allocates without the
    huge-page hint; the hint as it was is restored when the last block ends."""
    if _set_madvise_hugepage is None:
        yield
        return
    with _lock:
        if _depth[0] == 0:
            _depth[1] = _set_madvise_hugepage(False)
        _depth[0] += 1
    try:
        yield
    finally:
        with _lock:
            _depth[0] -= 1
            if _depth[0] == 0:
                _set_madvise_hugepage(bool(_depth[1]))
