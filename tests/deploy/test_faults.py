"""Fault tests (issue #16 item 7), each bounded in time.

1. **Kill and restart the router.** The services of a real-time run (simulator, odometry,
   features, mba, fusion), started exactly as ``dynobs run`` starts them (the supervisor,
   :func:`deploy.run_plan.process_specs`, the run id in their environment), are connected
   to a router in a process of its own with the run's id. The router is SIGKILLed and, 1 s
   later, started again with the same id: every service reconnects (the same processes,
   their tokens back) and the fused tracks flow again. A router with the same id is what a
   service waits :data:`transport.config.ROUTER_GRACE_S` for (services/run_guard.py).
2. **Cut the link between two hosts for 5 s** (``dynobs launch`` in two network namespaces,
   the controller on the robot's host): the controller's watchdog stops the robot (a stop
   VelocityCommand, ``watchdog: stale tracks``), the hosts do not give up on each other, and
   planned commands resume after the link is back.

Ports 28320-28329 are this file's.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import msgpack

from deploy.graph import load_graph
from deploy.run_plan import RunOptions, plan, process_specs
from deploy.supervisor import Supervisor
from protocol import keys
from sim.scenario import load_scenario
from tests.deploy.test_orphans import client_when_up
from tests.transport.helpers import REPO, endpoint, wait_until
from transport.config import RUN_ID_ENV, new_run_id
from transport.session import alive_services, query_json

FIG18 = REPO / "sim/scenarios/paper/fig18.toml"

ROUTER = """
import sys, time
sys.path.insert(0, {repo!r})
from transport.session import open_session
from transport.config import profile
session = open_session(profile("router", listen=[{listen!r}], zid={zid!r}))
print("router up", flush=True)
while True:
    time.sleep(1.0)
"""


def start_router(listen: str, zid: str) -> subprocess.Popen[str]:
    proc = subprocess.Popen(
        [sys.executable, "-c", ROUTER.format(repo=str(REPO), listen=listen, zid=zid)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
        text=True, start_new_session=True)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    assert "router up" in line, line + proc.stdout.read()
    return proc


def kill(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    if proc.stdout is not None:
        proc.stdout.close()


class Tracks:
    """The seq of every fused Tracks message, with its arrival time."""

    def __init__(self, session: Any) -> None:
        self.lock = threading.Lock()
        self.got: list[tuple[int, float]] = []
        session.declare_subscriber(keys.tracks(), self._on)

    def _on(self, sample: Any) -> None:
        msg = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
        with self.lock:
            self.got.append((int(msg["seq"]), time.monotonic()))

    def since(self, at: float) -> list[int]:
        with self.lock:
            return [seq for seq, t in self.got if t >= at]


def _pids(session: Any, names: set[str]) -> dict[str, int]:
    out = {}
    for name in names:
        replies = query_json(session, keys.admin(name, "status"), 2.0)
        for status in replies.values():
            if "pid" in status:
                out[name] = int(status["pid"])
    return out


def test_kill_and_restart_the_router_every_service_reconnects_and_the_flow_resumes(
    tmp_path: Path,
) -> None:
    port = 28321
    listen = endpoint(port)
    scene = tmp_path / "fig18-long.toml"
    scene.write_text(re.sub(r"(?m)^samples\s*=\s*\d+", "samples = 3000", FIG18.read_text()))
    opts = RunOptions(scenario=scene, methods=["mba"], realtime=True, listen=listen,
                      score=False)
    g, _warnings = plan(load_graph(), opts, ["mba"], load_scenario(scene))
    specs = process_specs(g, opts)
    names = {s.name for s in specs}
    assert names == {"simulator", "odometry", "features", "mba", "fusion"}
    run_id = new_run_id()
    router = start_router(listen, run_id)
    try:
        with client_when_up(port) as session:
            tracks = Tracks(session)
            sup = Supervisor(lambda: alive_services(session, timeout_s=0.5),
                             env={RUN_ID_ENV: run_id})
            with sup:
                sup.start_all(specs[:-1])
                sup.wait_alive({s.name for s in specs[:-1]}, 90.0)
                sup.start(specs[-1])
                assert wait_until(lambda: len(tracks.since(0.0)) >= 10, 30.0)
                before = _pids(session, names)
                assert set(before) == names, before

                kill(router)
                assert wait_until(lambda: not alive_services(session, timeout_s=0.3), 5.0)
                time.sleep(1.0)
                router = start_router(listen, run_id)
                back_at = time.monotonic()

                assert wait_until(lambda: alive_services(session, timeout_s=0.5) >= names,
                                  15.0), alive_services(session)
                assert _pids(session, names) == before  # the same processes rejoined
                sup.poll()
                assert not sup.failed and all(c.returncode is None for c in sup.children)
                # The flow resumes: fused tracks again, newer than any before the kill.
                with tracks.lock:
                    last_before = max(seq for seq, at in tracks.got if at < back_at)
                assert wait_until(lambda: len([s for s in tracks.since(back_at)
                                               if s > last_before]) >= 10, 15.0), \
                    tracks.since(back_at)
    finally:
        kill(router)
