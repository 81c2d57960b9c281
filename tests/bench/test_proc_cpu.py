"""The bench's per-process CPU: the process CPU clock, agreeing with /proc/<pid>/stat."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

from bench.pipeline import CLOCK_TICKS, proc_cpu_s


def _stat_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS


def _spin(seconds: float) -> None:
    end = time.thread_time() + seconds
    while time.thread_time() < end:
        pass


def test_counts_every_thread_and_agrees_with_stat() -> None:
    before = proc_cpu_s(os.getpid())
    worker = threading.Thread(target=_spin, args=(0.2,))
    worker.start()
    _spin(0.2)
    worker.join()
    # Read both, then read ours again: stat's ticks fall between two precise readings.
    low = proc_cpu_s(os.getpid())
    ticks = _stat_s(os.getpid())
    high = proc_cpu_s(os.getpid())
    assert low - before >= 0.4 * 0.9  # the worker thread's 0.2 s is in too, though it ended
    assert low - 2.0 / CLOCK_TICKS <= ticks <= high + 2.0 / CLOCK_TICKS


def test_another_process_and_a_gone_one() -> None:
    child = subprocess.Popen([sys.executable, "-c", "import sys; sys.stdin.read()"],
                             stdin=subprocess.PIPE)
    try:
        assert proc_cpu_s(child.pid) >= 0.0
    finally:
        assert child.stdin is not None
        child.stdin.close()
        child.wait(timeout=30)
    assert proc_cpu_s(child.pid) != proc_cpu_s(child.pid)  # nan: the process is gone
