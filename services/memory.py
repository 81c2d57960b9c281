"""Give freed memory back to the system: glibc malloc settings for every service process
(issue #16, "the memory of every service stays within 20 % of its baseline"; decision:
docs/decisions/malloc-thresholds.md).

glibc's malloc serves a request of at least ``M_MMAP_THRESHOLD`` bytes (128 KiB at start) by
its own ``mmap`` and unmaps it on free. But the threshold is *dynamic*: freeing such a chunk
raises the threshold to its size (up to 32 MiB on 64-bit), and the trim threshold to twice
that. After one large payload (Zenoh's reassembly, the ``bytes`` copy handed to Python, the
decoded objects) every later buffer of that size comes from the heap, and what is freed there
stays in the process: a 7.8 MB payload doubled a receiver's RSS for good. Setting both
thresholds explicitly turns the dynamic adjustment off (mallopt(3)), so a large buffer is
unmapped when freed and a heap top over the trim threshold is returned. Zenoh's Rust side
uses the same (system) allocator, so one call covers both.

Where libc has no ``mallopt`` (musl, macOS) this is a no-op and says so in the log.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging

log = logging.getLogger("dynobs.memory")

M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
"""mallopt(3) parameter numbers (glibc's malloc.h)."""

MMAP_THRESHOLD_BYTES = 128 * 1024
"""glibc's initial value, now fixed: buffers of this size and more are mmapped and unmapped
when freed (a payload budget is up to 8 MiB: protocol.messages.Budget)."""
TRIM_THRESHOLD_BYTES = 256 * 1024
"""A free heap top larger than this is returned (glibc's rule: twice the mmap threshold)."""

_applied: bool | None = None


def return_freed_memory() -> bool:
    """Fix glibc's mmap and trim thresholds for this process (once; later calls return the
    first result). True if applied, False (logged) where libc has no mallopt."""
    global _applied
    if _applied is not None:
        return _applied
    _applied = False
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name) if name else ctypes.CDLL(None)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        log.info("memory: libc has no mallopt (not glibc): malloc thresholds left as they are")
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    ok = (mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) == 1
          and mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES) == 1)
    if not ok:
        log.info("memory: mallopt refused the thresholds: malloc thresholds left as they are")
    _applied = ok
    return ok
