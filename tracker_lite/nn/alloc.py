"""Keep freed memory in the process heap, so the learner's per-update arrays reuse warm pages.

One update allocates and frees the same arrays again and again: the imagined rollout's
(starts, horizon, features) buffers and the batched heads' caches, from tens of kB to a few MB.
glibc's malloc serves those above its mmap threshold (128 kB to start) with fresh mmap()s and
hands freed heap tops back to the kernel, so the next update takes page faults and zeroes the
pages again. Raising the mmap threshold to its 32 MB ceiling and never trimming keeps them in the
heap: the process holds on to about one update's worth of arrays (a few MB at the default size).
Elsewhere than glibc (musl, macOS) this is a no-op.
"""
from __future__ import annotations

import ctypes
import ctypes.util

_M_TRIM_THRESHOLD = -1                            # glibc's mallopt parameter numbers (malloc.h)
_M_MMAP_THRESHOLD = -3
_MMAP_MAX_THRESHOLD = 32 * 1024 * 1024            # glibc's ceiling on 64-bit (DEFAULT_MMAP_THRESHOLD_MAX)
_done = False


def keep_freed_memory() -> bool:
    """Tune glibc malloc once per process as the module docstring says; True if it took effect."""
    global _done
    if _done:
        return True
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False                              # not glibc: nothing to tune
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    ok = mallopt(_M_MMAP_THRESHOLD, _MMAP_MAX_THRESHOLD) == 1
    ok = mallopt(_M_TRIM_THRESHOLD, 2 ** 31 - 1) == 1 and ok
    _done = ok
    return ok
