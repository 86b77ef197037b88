"""Keep freed tensor memory in the process instead of returning it to the OS (CPU training only).

A GAIL iteration allocates and frees hundreds of 2–20 MB tensors (activations of 50,000 × 100 floats).
glibc's malloc serves blocks above its mmap threshold with fresh ``mmap`` calls and ``munmap``s them on free,
so every such tensor costs thousands of page faults to zero-fill memory it just gave back; measured with
``bench/gail_throughput.py`` this is ~13 % of an iteration on the 2-core CPU. Raising the mmap threshold above
the largest tensor and the trim threshold above the working set makes malloc reuse the freed heap instead.
The computation is unchanged; only the process's resident memory stays at its peak (bounded by the trim
threshold). No effect (returns False) where the C library is not glibc, e.g. macOS.
"""

from __future__ import annotations

import ctypes
import ctypes.util

_M_TRIM_THRESHOLD = -1
_M_TOP_PAD = -2
_M_MMAP_THRESHOLD = -3
_MMAP_THRESHOLD_MAX_BYTES = 32 * 1024 * 1024  # glibc's ceiling on 64-bit (HEAP_MAX_SIZE / 2)


def retain_freed_memory(trim_threshold_bytes: int = 1024 * 1024 * 1024, top_pad_bytes: int = 256 * 1024 * 1024
                        ) -> bool:
    """Set glibc's mmap threshold to its maximum (32 MiB), its trim threshold and the padding by which the heap
    grows per ``sbrk`` (fewer, larger extensions); True when applied."""
    name = ctypes.util.find_library("c")
    if not name:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    ok = mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD_MAX_BYTES) == 1
    ok = ok and mallopt(_M_TRIM_THRESHOLD, int(trim_threshold_bytes)) == 1
    return bool(ok and mallopt(_M_TOP_PAD, int(top_pad_bytes)) == 1)
