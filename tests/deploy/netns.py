"""Two hosts on one machine for the multi-host tests: network namespaces joined by a veth pair.

Each test that uses them runs a real ``dynobs launch`` per namespace (:func:`launch_in`), so
the hosts' routers can reach each other only over the veth link. Needs root and ``ip netns``;
:func:`veth_pair` skips the test otherwise, and removes the namespaces (killing whatever is
left in them) whatever happens.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import subprocess
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path

import pytest

from tests.transport.helpers import REPO


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, timeout=20)


def teardown(namespaces: list[str]) -> None:
    for ns in namespaces:
        for pid in ip("netns", "pids", ns, check=False).stdout.split():
            with contextlib.suppress(ProcessLookupError, ValueError):
                os.kill(int(pid), signal.SIGKILL)  # only this test's processes live in there
        ip("netns", "del", ns, check=False)


@contextlib.contextmanager
def veth_pair(tag: str, ip_a: str, ip_b: str) -> Iterator[tuple[str, str]]:
    """Namespaces (``dynobs-{tag}a-PID``, ``dynobs-{tag}b-PID``) joined by a veth pair,
    `ip_a`/24 <-> `ip_b`/24; `tag` keeps each test file's namespaces and devices apart."""
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root")
    if shutil.which("ip") is None:
        pytest.skip("iproute2 (`ip`) is not installed")
    pid = os.getpid()
    a, b = f"dynobs-{tag}a-{pid}", f"dynobs-{tag}b-{pid}"
    # veth names: at most 15 characters, created inside the namespaces' own stacks only.
    va, vb = f"d{tag[:1]}a{pid}", f"d{tag[:1]}b{pid}"
    made: list[str] = []
    try:
        for ns in (a, b):
            probe = ip("netns", "add", ns, check=False)
            if probe.returncode != 0:
                pytest.skip(f"ip netns is unavailable here: {probe.stderr.strip()}")
            made.append(ns)
        ip("-n", a, "link", "add", va, "type", "veth", "peer", "name", vb, "netns", b)
        ip("-n", a, "addr", "add", f"{ip_a}/24", "dev", va)
        ip("-n", b, "addr", "add", f"{ip_b}/24", "dev", vb)
        for ns, dev in ((a, va), (b, vb)):
            ip("-n", ns, "link", "set", "lo", "up")
            ip("-n", ns, "link", "set", dev, "up")
        yield a, b
    finally:
        teardown(made)
        assert not {a, b} & set(ip("netns", "list").stdout.split()), "namespaces left behind"


def launch_in(ns: str, launch_file: Path, host: str, scenario: Path,
              log: Path) -> subprocess.Popen[bytes]:
    """``dynobs launch LAUNCH --host HOST`` inside namespace `ns`, its output into `log`."""
    with log.open("wb") as out:
        return subprocess.Popen(
            ["ip", "netns", "exec", ns, sys.executable, "-m", "deploy", "launch",
             str(launch_file), "--host", host, "--scenario", str(scenario),
             "--peer-timeout-s", "40"],
            cwd=REPO, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            env=dict(os.environ, PYTHONUNBUFFERED="1"), start_new_session=True,
        )


def stop(procs: Sequence[subprocess.Popen[bytes]]) -> None:
    """SIGKILL the process group of every launcher still running."""
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=10)


def counts(log: str, service: str, key: str) -> tuple[int, int, int, int] | None:
    """(received, published, rejected, dropped) of `service` on `key` in a launcher's table."""
    m = re.search(rf"(?m)^{re.escape(service)}\s+{re.escape(key)}\s+(\d+)\s+(\d+)\s+(\d+)\s+"
                  r"(\d+)$", log)
    return None if m is None else (int(m[1]), int(m[2]), int(m[3]), int(m[4]))
