"""Giving freed memory back to the system during a long training run.

A PPO update allocates and frees the same few hundred kilobytes of arrays and tensors every time;
glibc's allocator keeps what is freed in its heaps rather than returning it, and over a run of
thousands of updates the heaps only grow: a 15,000-episode run of the authors' recipe on 16 x 128
samples per update reached 13.6 GB (two side by side exhausted a 24 GB machine). `malloc_trim`
returns the free pages (measured: 409 MB back to 268 MB after 59 updates). It touches no value
the run computes, so runs stay bit for bit what they were. Elsewhere than glibc it does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
from functools import cache


@cache
def _malloc_trim():
    name = ctypes.util.find_library("c")
    try:
        return ctypes.CDLL(name).malloc_trim if name else None
    except (OSError, AttributeError):  # not glibc
        return None


def release_freed_memory() -> None:
    """Return the allocator's free pages to the system (glibc's malloc_trim(0)); a no-op elsewhere."""
    trim = _malloc_trim()
    if trim is not None:
        trim(0)
