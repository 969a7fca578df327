"""Keep freed memory in the process: the C allocator setting of a simulating worker.

A look-ahead decision allocates arrays of a few MB (the engine's outputs for every node of a
level, numpy's temporaries over them) and frees them before the next decision. glibc's
``malloc`` serves a block above its mmap threshold with a fresh ``mmap`` and, when enough
memory is free at the top of the heap, gives it back to the kernel (the trim threshold);
either way the next decision's arrays land on pages the kernel must fault in and zero again.
At l = 4, m = 7 (scenario 1, 50 runs in one batch) that was about 1.8 million page faults and
a quarter of the batch's time, in system CPU.

:func:`retain_freed_memory` raises both thresholds (``mallopt``), so that freed blocks stay in
the heap and are reused: the same arithmetic on the same values, only fewer page faults. It
is called once per process by the machinery that simulates or analyses (:func:`pipeline.
execution.run_batch`, ``aoa-analyze``, the benchmarks); :mod:`aoa_ipp` itself leaves the
allocator alone. It does nothing where there is no glibc ``mallopt`` (macOS, Windows, musl)
or where the user chose a setting of their own (the ``MALLOC_MMAP_THRESHOLD_``,
``MALLOC_TRIM_THRESHOLD_`` or ``GLIBC_TUNABLES`` environment variables).
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os

#: glibc's mallopt parameters (malloc.h)
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
#: blocks up to this size come from the heap (glibc's own upper bound for the dynamic
#: threshold on 64-bit systems)
MMAP_THRESHOLD = 32 * 2**20
#: free memory kept at the top of the heap before any of it is returned to the kernel
TRIM_THRESHOLD = 512 * 2**20
USER_SETTINGS = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "MALLOC_TOP_PAD_",
                 "GLIBC_TUNABLES")

_state: dict[str, str] = {}


def retain_freed_memory() -> str:
    """Set glibc's mmap and trim thresholds for this process, once; return what was done
    (``"mallopt: ..."``, ``"left to the user's MALLOC_* / GLIBC_TUNABLES"`` or ``"no glibc
    mallopt"``), for benchmarks to record."""
    if "done" in _state:
        return _state["done"]
    if any(os.environ.get(name) for name in USER_SETTINGS):
        result = "left to the user's " + ", ".join(n for n in USER_SETTINGS if os.environ.get(n))
    else:
        result = "no glibc mallopt"
        name = ctypes.util.find_library("c")
        try:
            libc = ctypes.CDLL(name) if name else None
            mallopt = getattr(libc, "mallopt", None) if libc is not None else None
        except OSError:
            mallopt = None
        if mallopt is not None and (mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
                                    and mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1):
            result = (f"mallopt: mmap threshold {MMAP_THRESHOLD // 2**20} MiB, trim threshold "
                      f"{TRIM_THRESHOLD // 2**20} MiB")
    _state["done"] = result
    return result
