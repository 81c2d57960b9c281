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
import pytest

from deploy.graph import load_graph
from deploy.run_plan import RunOptions, plan, process_specs
from deploy.supervisor import Supervisor
from protocol import keys
from sim.scenario import load_scenario
from tests.deploy.test_orphans import client_when_up
from tests.transport.helpers import REPO, endpoint, wait_until
from transport.config import RUN_ID_ENV, new_run_id
from transport.session import alive_services, query_json

pytestmark = pytest.mark.timeout(180)
"""Each fault test is bounded in time (issue #16 item 7): about 30 s each here."""

FIG18 = REPO / "sim/scenarios/paper/fig18.toml"

ROUTER = """
import sys, time
sys.path.insert(0, {repo!r})
from transport.session import open_session
from transport.config import profile
session = open_session({{**profile("router", listen=[{listen!r}]), "id": {zid!r}}})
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


# ------------------------------------------------------------------ a cut between two hosts

ROBOT_IP, BASE_IP = "192.0.2.51", "192.0.2.52"
HOSTS_PORT = 28322  # inside the namespaces
FIG27 = REPO / "sim/scenarios/paper/fig27.toml"

PROBE = """
import sys, time, msgpack
sys.path.insert(0, {repo!r})
from transport.session import TransportError, client_session
deadline = time.monotonic() + 60.0
while True:  # the router comes up with the launcher
    try:
        session = client_session({connect!r})
        break
    except TransportError:
        if time.monotonic() > deadline:
            raise
        time.sleep(0.1)
out = open({path!r}, "a", buffering=1)
def on(sample):
    m = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
    out.write(f"{{time.time():.3f}}\\t{{m['seq']}}\\t{{m['speed']}}\\t{{m['reason']}}\\n")
session.declare_subscriber({key!r}, on)
print("probe up", flush=True)
while True:
    time.sleep(1.0)
"""


def _launch_file(tmp: Path, scenario: Path) -> Path:
    path = tmp / "cut.toml"
    path.write_text(
        f'scenario = "{scenario}"\npace = "realtime"\nscore = false\n'
        f'[host.robot]\nlisten = ["tcp/{ROBOT_IP}:{HOSTS_PORT}"]\n'
        'services = ["simulator", "odometry", "features", "controller"]\n'
        f'[host.base]\nlisten = ["tcp/{BASE_IP}:{HOSTS_PORT}"]\n'
        'services = ["classifier:mba", "fusion"]\n')
    return path


def _commands(path: Path) -> list[tuple[float, int, float, str]]:
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        parts = line.split("\t")
        if len(parts) == 4:
            rows.append((float(parts[0]), int(parts[1]), float(parts[2]), parts[3]))
    return rows


def test_a_5_s_cut_between_two_hosts_stops_the_robot_and_the_loop_resumes(
    tmp_path: Path,
) -> None:
    import contextlib

    from tests.deploy.netns import ip, launch_in, stop, veth_pair

    scene = tmp_path / "fig27-long.toml"
    # 20 s of real time: the loop runs ~1.5 s before the cut and resumes ~8 s in (measured,
    # start-up not counted: the simulator starts with the hosts); the rest is margin.
    scene.write_text(re.sub(r"(?m)^samples\s*=\s*\d+", "samples = 200", FIG27.read_text()))
    launch = _launch_file(tmp_path, scene)
    commands = tmp_path / "cmd_vel.tsv"
    with veth_pair("f", ROBOT_IP, BASE_IP) as (ns_robot, ns_base):
        dev = f"dfa{os.getpid()}"  # the robot's end of the pair (netns.veth_pair's naming)
        robot_log, base_log = tmp_path / "robot.log", tmp_path / "base.log"
        procs = [launch_in(ns_base, launch, "base", scene, base_log),
                 launch_in(ns_robot, launch, "robot", scene, robot_log)]
        base, robot = procs
        probe = subprocess.Popen(
            ["ip", "netns", "exec", ns_robot, sys.executable, "-c",
             PROBE.format(repo=str(REPO), connect=f"tcp/{ROBOT_IP}:{HOSTS_PORT}",
                          path=str(commands), key=keys.cmd_vel())],
            stdout=(tmp_path / "probe.log").open("wb"), stderr=subprocess.STDOUT,
            start_new_session=True)
        try:
            def planned_since(at: float) -> list[tuple[float, int, float, str]]:
                return [c for c in _commands(commands)
                        if c[0] >= at and not c[3].startswith("watchdog") and c[2] > 0.0]

            assert wait_until(lambda: len(planned_since(0.0)) >= 10, 120.0, step_s=0.2), (
                robot_log.read_text(), base_log.read_text())
            ip("-n", ns_robot, "link", "set", dev, "down")
            cut_at = time.time()
            time.sleep(5.0)
            ip("-n", ns_robot, "link", "set", dev, "up")
            up_at = time.time()
            resumed = wait_until(lambda: len(planned_since(up_at)) >= 10, 30.0, step_s=0.2)
            for p in procs:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    p.wait(timeout=90)
        finally:
            stop(procs)
            if probe.poll() is None:
                os.killpg(probe.pid, signal.SIGKILL)
            probe.wait(timeout=10)
    rlog, blog = robot_log.read_text(), base_log.read_text()
    during = [c for c in _commands(commands) if cut_at <= c[0] <= up_at]
    stops = [c for c in during if c[2] == 0.0 and c[3] == "watchdog: stale tracks"]
    assert stops, (during, (tmp_path / "probe.log").read_text())
    # Once the watchdog stopped it, nothing but stops until the link was back.
    first_stop = min(c[0] for c in stops)
    assert all(c[2] == 0.0 for c in during if c[0] >= first_stop), during
    assert resumed, (_commands(commands)[-20:], rlog[-3000:], blog[-3000:])
    assert robot.returncode == 0, rlog
    assert base.returncode == 0, blog
    assert "went away" not in rlog + blog
    # The cut outlasted the host lease: each host lost sight of the other and waited for it.
    assert "warning: host base is out of sight" in rlog and "host base is back" in rlog, rlog
    assert "warning: host robot is out of sight" in blog and "host robot is back" in blog, blog
