"""Shared by the transport and deploy tests: loopback sessions and node subprocesses.

Every test uses its own fixed port on 127.0.0.1 with multicast scouting off, so tests (and
other engineers' runs) on this host never meet.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import zenoh

from protocol import keys
from transport.config import profile, to_zenoh
from transport.session import query_json

REPO = Path(__file__).resolve().parents[2]


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


@contextmanager
def router(port: int) -> Iterator[Any]:
    session = zenoh.open(to_zenoh(profile("router", listen=[endpoint(port)])))
    try:
        yield session
    finally:
        session.close()


@contextmanager
def client(port: int) -> Iterator[Any]:
    session = zenoh.open(to_zenoh(profile("client", connect=[endpoint(port)])))
    try:
        yield session
    finally:
        session.close()


def wait_until(cond: Callable[[], Any], timeout_s: float, step_s: float = 0.05) -> Any:
    """Poll `cond` until it returns something truthy; that value, or None on timeout."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = cond()
        if value:
            return value
        if time.monotonic() > deadline:
            return None
        time.sleep(step_s)


@contextmanager
def process(argv: Sequence[str],
            env: Mapping[str, str] | None = None) -> Iterator[subprocess.Popen[str]]:
    """A child `python ...` in the repo, killed (whole group) if still running at the end;
    `env` adds to (or overrides) this process's environment."""
    proc = subprocess.Popen(
        [sys.executable, *argv],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        text=True,
        start_new_session=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})},
    )
    try:
        yield proc
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        if proc.stdout is not None:
            proc.stdout.close()


def output(proc: subprocess.Popen[str], timeout_s: float) -> str:
    """Wait for `proc` to end (killing it after `timeout_s`) and return what it printed."""
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
    return out or ""


def service_status(session: Any, service: str, robot: str = keys.DEFAULT_ROBOT) -> dict[str, Any]:
    """`service`'s ``admin/{service}/status`` reply (JSON), ``{}`` if it did not answer."""
    key = keys.admin(service, robot=robot)
    reply = query_json(session, key, 2.0).get(key, {})
    return reply if isinstance(reply, dict) else {}
