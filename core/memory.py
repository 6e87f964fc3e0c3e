"""How a bake's memory is allocated: numpy's transparent-huge-page hint off, and glibc's
allocator keeping freed memory for the next tile, while a bake runs.

On Linux numpy asks the kernel for huge pages (madvise MADV_HUGEPAGE) for every array of 4 MB
or more. Where the kernel makes huge pages on demand by compacting memory (THP defrag
'madvise', a common default), a process's first touch of such an array can stall: measured at
13.8 ms per MB on one machine, against 0.37 ms per MB for ordinary pages, and a bake at 2048
allocates hundreds of MB. The bake's access is streaming, so huge pages buy it little. The hint
is restored when the bake ends (numpy's own function).

Each tile allocates and frees some 10 MB of temporaries. glibc's allocator hands blocks of
128 KB or more (its dynamic threshold grows from there) straight to and from the kernel, so a
2048 bake touched 350 MB of fresh pages per bake (0.15 to 0.2 CPU s of page faults, an eighth
of the bake). While a bake runs, blocks up to 32 MB come from the allocator's heaps and freed
memory is kept for the next tile (mallopt M_MMAP_THRESHOLD and M_TRIM_THRESHOLD); when the last
bake ends the thresholds go back to glibc's documented defaults (128 KB) and malloc_trim returns
the kept memory to the system. Elsewhere (other C libraries, Windows, macOS) nothing changes.
"""

import contextlib
import ctypes
import sys
import threading

try:  # numpy 2
    from numpy._core.multiarray import _set_madvise_hugepage
except ImportError:  # numpy 1.26
    try:
        from numpy.core.multiarray import _set_madvise_hugepage
    except ImportError:  # a numpy without the hint: nothing to turn off
        _set_madvise_hugepage = None

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
# during a bake: blocks up to this size from the heaps (glibc's largest mmap threshold on
# 64-bit), and up to this much free memory kept at a heap's top
_BAKE_MMAP_THRESHOLD, _BAKE_TRIM_THRESHOLD = 32 << 20, 1 << 30
_GLIBC_DEFAULT = 128 << 10


def _glibc():
    """glibc's (mallopt, malloc_trim), or None elsewhere."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(None)
        libc.gnu_get_libc_version  # noqa: B018 - glibc only (musl has no effective mallopt)
        mallopt, trim = libc.mallopt, libc.malloc_trim
    except (OSError, AttributeError):
        return None
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    trim.argtypes, trim.restype = [ctypes.c_size_t], ctypes.c_int
    return mallopt, trim


_GLIBC = _glibc()
_lock = threading.Lock()
_depth = [0, None]


def _begin():
    if _set_madvise_hugepage is not None:
        _depth[1] = _set_madvise_hugepage(False)
    if _GLIBC is not None:
        mallopt, _ = _GLIBC
        mallopt(_M_MMAP_THRESHOLD, _BAKE_MMAP_THRESHOLD)
        mallopt(_M_TRIM_THRESHOLD, _BAKE_TRIM_THRESHOLD)


def _end():
    if _set_madvise_hugepage is not None:
        _set_madvise_hugepage(bool(_depth[1]))
    if _GLIBC is not None:
        mallopt, trim = _GLIBC
        mallopt(_M_MMAP_THRESHOLD, _GLIBC_DEFAULT)
        mallopt(_M_TRIM_THRESHOLD, _GLIBC_DEFAULT)
        trim(0)


@contextlib.contextmanager
def ordinary_pages():
    """Within the block (nested or on several threads at once), numpy allocates without the
    huge-page hint and glibc keeps freed memory; both are restored when the last block ends."""
    with _lock:
        if _depth[0] == 0:
            _begin()
        _depth[0] += 1
    try:
        yield
    finally:
        with _lock:
            _depth[0] -= 1
            if _depth[0] == 0:
                _end()
