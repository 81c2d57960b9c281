"""The run guard's backstop: a node whose loop ignores stops still leaves (issue #16 item 5).

A guarded Node (run id in its environment) runs in a child process whose loop never looks at
``node.running``, the case the clean stop cannot end. Two ways out, each with its exit status
(services/run_guard.py):

- its router goes away and stays away: after ``ROUTER_GRACE_S`` the guard asks a clean stop,
  and ``STOP_GRACE_S`` later it ends the process with ``EXIT_RUN_LOST``;
- its session links to another run's router on the same port: the guard asks a clean stop at
  once, and ``STOP_GRACE_S`` later ends the process with ``EXIT_OTHER_RUN``.

Both children run at once (their graces overlap). Ports 29011-29012 are this file's.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest
import zenoh

from services.run_guard import EXIT_OTHER_RUN, EXIT_RUN_LOST, STOP_GRACE_S
from tests.transport.helpers import REPO, endpoint
from transport.config import ROUTER_GRACE_S, RUN_ID_ENV, new_run_id, profile, to_zenoh

pytestmark = pytest.mark.timeout(120)

PORT = 29011

STUBBORN = """
import sys, time
from services.runtime import Node, NodeConfig
with Node("stubborn", NodeConfig(connect=(sys.argv[1],)), handle_signals=False) as node:
    assert node._run_guard is not None, "not guarded"
    print("joined", flush=True)
    while True:  # a loop that never looks at node.running
        time.sleep(0.05)
"""


def _router(port: int, run_id: str) -> zenoh.Session:
    return zenoh.open(to_zenoh({**profile("router", listen=[endpoint(port)]), "id": run_id}))


def _start(port: int, run_id: str) -> subprocess.Popen[str]:
    child = subprocess.Popen(
        [sys.executable, "-c", STUBBORN, endpoint(port)], cwd=REPO, text=True,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        env={**os.environ, RUN_ID_ENV: run_id, "PYTHONPATH": str(REPO)})
    assert child.stdout is not None
    line = child.stdout.readline()
    assert line.strip() == "joined", line + child.stdout.read()
    return child


def _ended(child: subprocess.Popen[str], timeout_s: float) -> tuple[int, str]:
    try:
        code = child.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        child.kill()
        child.wait()
        raise AssertionError("the stubborn node outlived its guard's backstop") from None
    assert child.stdout is not None
    return code, child.stdout.read()


def test_a_node_that_ignores_stops_is_ended_after_losing_its_router_or_meeting_another_run(
) -> None:
    lost_id, moved_id, other_id = new_run_id(), new_run_id(), new_run_id()
    lost_router = _router(PORT, lost_id)
    moved_router = _router(PORT + 1, moved_id)
    lost = moved = None
    try:
        lost = _start(PORT, lost_id)
        moved = _start(PORT + 1, moved_id)
        lost_router.close()  # gone for good
        lost_at = time.monotonic()
        moved_router.close()
        moved_router = _router(PORT + 1, other_id)  # the next run on the same port
        moved_code, moved_log = _ended(moved, STOP_GRACE_S + 30.0)
        lost_code, lost_log = _ended(lost, ROUTER_GRACE_S + STOP_GRACE_S + 30.0)
        lost_after_s = time.monotonic() - lost_at
    finally:
        for child in (lost, moved):
            if child is not None and child.poll() is None:
                child.kill()
                child.wait()
        lost_router.close()  # closing twice is harmless
        moved_router.close()
    assert moved_code == EXIT_OTHER_RUN, moved_log
    assert "which is not this service's run" in moved_log, moved_log
    assert "did not stop within" in moved_log, moved_log
    assert lost_code == EXIT_RUN_LOST, lost_log
    assert f"has been gone for {ROUTER_GRACE_S:g} s: stopping" in lost_log, lost_log
    assert "did not stop within" in lost_log, lost_log
    # It waited for its router first, then for its clean stop (0.9: the lease's head start).
    assert lost_after_s >= (ROUTER_GRACE_S + STOP_GRACE_S) * 0.9, lost_log
    assert "Traceback" not in lost_log + moved_log
