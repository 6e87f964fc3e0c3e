"""core.memory: while a bake runs numpy allocates without the huge-page hint and glibc keeps
freed memory for the next tile; both are as before once the bake ends."""

import resource
import subprocess
import sys

import pytest

from core import memory

from helpers import ROOT

MB = 1 << 20
PAGES_PER_MB = MB // resource.getpagesize()


_CHURN = """
import resource, numpy as np
from core import memory
def churn(size, count=20):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(count):
        a = np.empty(size, dtype=np.uint8)
        a[::512] = 1
        del a
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before
with memory.ordinary_pages():
    churn(1 << 20, 2)
    inside = churn(1 << 20)
print(inside, churn(3 << 20))
"""


@pytest.mark.skipif(memory._GLIBC is None, reason="glibc's allocator only")
def test_freed_memory_is_reused_within_a_bake_and_returned_after():
    out = subprocess.run([sys.executable, "-c", _CHURN], capture_output=True, text=True, check=True,
                         cwd=ROOT).stdout
    inside, after = map(int, out.split())
    # inside: the freed megabyte is handed out again (no fresh page); after: glibc's default
    # threshold (128 KB) again, so each 3 MB block is mapped and unmapped, its touch fresh pages
    # (left at the bake's 32 MB they would come from the heap, touched once)
    assert inside < 2 * PAGES_PER_MB
    assert after >= 15 * 3 * PAGES_PER_MB


@pytest.mark.skipif(memory._set_madvise_hugepage is None, reason="this numpy has no huge-page hint")
def test_huge_page_hint_off_inside_and_restored_nested():
    hint = memory._set_madvise_hugepage
    for initial in (True, False):
        hint(initial)
        with memory.ordinary_pages():
            with memory.ordinary_pages():
                assert hint(False) is False  # off inside (reading it sets it: keep it off)
            assert hint(False) is False
        assert hint(initial) is initial
    hint(True)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux")
def test_glibc_found_on_linux():
    import platform
    if platform.libc_ver()[0] == "glibc":
        assert memory._GLIBC is not None
