"""services/memory.py: with glibc's thresholds fixed, freed payload-sized buffers go back to
the system (docs/decisions/malloc-thresholds.md). Each case runs in a fresh interpreter, since
the setting is per process."""

from __future__ import annotations

import subprocess
import sys

from tests.transport.helpers import REPO

PROBE = """
import ctypes, sys
from pathlib import Path
if sys.argv[1] == "fixed":
    from services.memory import return_freed_memory
    assert return_freed_memory() is True
    assert return_freed_memory() is True  # once; later calls return the first result
libc = ctypes.CDLL("libc.so.6")
libc.malloc.restype = ctypes.c_void_p
libc.malloc.argtypes = (ctypes.c_size_t,)
libc.free.argtypes = (ctypes.c_void_p,)
def rss():
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
# One large buffer freed: glibc's dynamic threshold rises to its size (8 MiB) ...
big = libc.malloc(8 << 20); ctypes.memset(big, 1, 8 << 20); libc.free(big)
base = rss()
# ... so 1 MiB buffers (a payload's copies) now come from the heap.
bufs = [libc.malloc(1 << 20) for _ in range(64)]
pin = libc.malloc(100_000)  # live, above them on the heap: its top cannot shrink
for b in bufs:
    ctypes.memset(b, 1, 1 << 20)
for b in bufs:
    libc.free(b)
print(rss() - base)
"""


def _kept_kib(mode: str) -> int:
    out = subprocess.run([sys.executable, "-c", PROBE, mode], cwd=REPO, capture_output=True,
                         text=True, timeout=60, env={"PYTHONPATH": str(REPO)}, check=True)
    return int(out.stdout.split()[-1])


def test_freed_payload_buffers_go_back_to_the_system_with_the_thresholds_fixed() -> None:
    # glibc's default keeps the 64 MiB it handed out for 1 MiB buffers; fixed, it returns it
    assert _kept_kib("default") > 32 * 1024
    assert _kept_kib("fixed") < 8 * 1024
