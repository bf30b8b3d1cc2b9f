"""Keep freed memory in the process instead of handing it back to the kernel.

Each frame allocates and frees a few hundred arrays of 0.1-8 MB (rays, Embree inputs, hits,
image planes). glibc serves blocks above its mmap threshold (128 KiB at start, raised
dynamically only after such a block is freed) with fresh mmap pages and trims the heap top
back to the kernel, so every frame pays a page fault per 4 KiB written: measured here, 9 ms
of a 24 ms teapot frame at 512x512, and more in some processes than in others, depending on
how the dynamic threshold had moved. Fixing both thresholds makes frames reuse the same
pages. The cost: the process keeps up to its peak heap after a frame.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import sys

M_TRIM_THRESHOLD = -1          # glibc's malloc.h
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD = 32 << 20      # glibc's largest allowed value on 64-bit
TRIM_THRESHOLD = 1 << 30

_done: dict = {}


def keep_freed_memory() -> bool:
    """Set glibc's malloc thresholds once per process; True where they were set (Linux with
    glibc), False elsewhere (other C libraries keep their own policy)."""
    if "ok" not in _done:
        ok = False
        if sys.platform.startswith("linux"):
            try:
                libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
                mallopt = libc.mallopt
                mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
                ok = bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and \
                    bool(mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD))
            except (OSError, AttributeError):
                ok = False
        _done["ok"] = ok
    return _done["ok"]
