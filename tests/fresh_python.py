"""Checks that need a fresh interpreter (what a module imports, nothing another test loaded),
started all at once: each pays for its own imports and they share nothing but the machine,
so on a 2-core runner the second core works instead of waiting."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_python(code: str) -> subprocess.CompletedProcess[str]:
    """`code` in a fresh interpreter, run from the repository's root."""
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)


class FreshChecks:
    """Fresh interpreters started ahead (:meth:`started`, e.g. from a module fixture); a test
    waits for its own with :meth:`result`, or runs one of its own if none was started."""

    def __init__(self) -> None:
        self._started: dict[str, Future[subprocess.CompletedProcess[str]]] = {}

    @contextmanager
    def started(self, codes: Iterable[str], workers: int = 4) -> Iterator[None]:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            self._started.update({code: pool.submit(run_python, code) for code in codes})
            try:
                yield
            finally:
                self._started.clear()

    def result(self, code: str) -> subprocess.CompletedProcess[str]:
        started = self._started.get(code)
        return started.result() if started is not None else run_python(code)
