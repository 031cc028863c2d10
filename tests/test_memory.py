"""Freed memory goes back to the system (study/memory.py): what a long training run needs."""

import os
import sys

import numpy as np
import pytest

from study.memory import release_freed_memory


def resident_mb() -> float:
    return int(open("/proc/self/statm").read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc_trim")
def test_heap_pages_freed_under_a_live_allocation_are_returned():
    # 64 KB arrays live on the heap (below glibc's mmap threshold); the last one pins the heap's
    # top, so freeing the others returns nothing until the free pages are trimmed
    arrays = [np.ones(8_000) for _ in range(2_000)]
    pinned = arrays[-1]
    del arrays
    before = resident_mb()
    release_freed_memory()
    assert before - resident_mb() > 50, "the 128 MB freed under the pinned array stayed resident"
    assert pinned.sum() == 8_000
