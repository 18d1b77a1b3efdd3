"""Keep freed memory for reuse instead of handing it back to the system (glibc only).

A fit allocates arrays of a few MB in every pass (spectra, block states, products).
glibc serves large requests with fresh ``mmap`` pages and trims the heap when they are
freed, so the next pass page-faults the same memory in again: on the project's VM a
minor fault costs about 2.5 us, 5,000 of them per sweep of 90,000 samples, 10-25 % of its
time (``bench/README.md``). Raising the two thresholds once keeps such arrays in the heap:
the process's peak memory is what it holds at once, as before, but memory freed is kept
for the next pass rather than returned until the process ends.

Set ``FLEXRIG_MALLOC=default`` to leave the allocator as it is.
"""

from __future__ import annotations

import os
import sys

#: requests below this come from the heap (glibc's default starts at 128 KiB)
MMAP_THRESHOLD = 256 << 20
#: free memory at the top of the heap kept up to this (glibc's default 128 KiB, rising)
TRIM_THRESHOLD = 512 << 20

_done = False


def keep_freed_memory() -> bool:
    """Raise glibc's mmap and trim thresholds once; False where that does not apply."""
    global _done
    if _done:
        return True
    if not sys.platform.startswith("linux") or os.environ.get("FLEXRIG_MALLOC") == "default":
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None)
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return False
    m_trim_threshold, m_mmap_threshold = -1, -3  # glibc's <malloc.h>
    ok = bool(mallopt(m_mmap_threshold, MMAP_THRESHOLD)) and bool(
        mallopt(m_trim_threshold, TRIM_THRESHOLD))
    _done = ok
    return ok
