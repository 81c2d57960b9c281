"""Issue #17 over two hosts: ``dynobs launch two-host-tls.toml --secure DIR`` in two network
namespaces (192.0.2.41 robot, 192.0.2.42 base; addresses no other test uses).

The hosts' routers link over mutual TLS and admit each other by certificate; each applies
the graph's access control to its own clients. While the run goes on, a probe on the robot
host finds that a session without credentials is refused there and that an observer's
``admin/sta/stop`` (sta runs on the base) is dropped, where in issue #17's report one such
query ended the run on both hosts; the run then ends normally on both. Needs root and
``ip netns`` (skipped otherwise), like ``test_multihost.py`` and ``test_tls.py``.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from deploy import cli
from deploy.launch_file import DEFAULT_TLS_LOCAL
from tests.deploy.netns import counts, stop, veth_pair
from tests.deploy.test_tls import METHODS, copy_launch
from tests.transport.helpers import REPO, wait_until

ROBOT_IP, BASE_IP = "192.0.2.41", "192.0.2.42"
FIG27 = REPO / "sim/scenarios/paper/fig27.toml"
SAMPLES = 40

_PROBE = """
import json, sys, time
from pathlib import Path
import zenoh
from protocol import keys
from transport.auth import load_identity
from transport.config import profile, to_zenoh
from transport.session import client_session, query_json
e, secrets = sys.argv[1], Path(sys.argv[2])
out = {}
try:
    zenoh.open(to_zenoh(profile("client", connect=[e]))).close()
    out["anonymous"] = "admitted"
except zenoh.ZError:
    out["anonymous"] = "refused"
op = client_session(e, identity=load_identity(secrets, "r1", "operator"))
ob = client_session(e, identity=load_identity(secrets, "r1", "observer"))
status = lambda: query_json(op, keys.admin("sta", "status"), 1.0)
deadline = time.monotonic() + 120
while not status() and time.monotonic() < deadline:
    time.sleep(0.2)
out["sta_before"] = bool(status())
out["observer_stop_replies"] = (len(query_json(ob, keys.admin("sta", "stop"), 2.0))
                                + len(query_json(ob, keys.admin("*", "stop"), 2.0)))
out["observer_status"] = bool(query_json(ob, keys.admin("sta", "status"), 2.0))
out["sta_after"] = bool(status())
print(json.dumps(out))
op.close()
ob.close()
"""


@pytest.fixture
def hosts() -> Iterator[tuple[str, str]]:
    with veth_pair("sec-", ROBOT_IP, BASE_IP) as pair:
        yield pair


def _launch(ns: str, launch_file: Path, host: str, scenario: Path, secrets: Path,
            log: Path) -> subprocess.Popen[bytes]:
    with log.open("wb") as out:
        return subprocess.Popen(
            ["ip", "netns", "exec", ns, sys.executable, "-m", "deploy", "launch",
             str(launch_file), "--host", host, "--scenario", str(scenario),
             "--peer-timeout-s", "60", "--secure", str(secrets)],
            cwd=REPO, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            env=dict(os.environ, PYTHONUNBUFFERED="1"), start_new_session=True,
        )


def test_a_secured_two_host_launch_runs_end_to_end(hosts: tuple[str, str],
                                                   tmp_path: Path) -> None:
    ns_robot, ns_base = hosts
    site = copy_launch(tmp_path / "site", ROBOT_IP, BASE_IP)
    assert cli.main(["launch", str(site), "--make-certs", str(site.parent / "certs")]) == 0
    secrets = tmp_path / "secrets"
    assert cli.main(["secrets", "init", str(secrets), "--launch", str(site)]) == 0
    assert {"router-robot", "router-base"} <= {p.stem for p in (secrets / "r1").iterdir()}
    scenario = tmp_path / "fig27.toml"
    scenario.write_text(re.sub(r"(?m)^samples\s*=\s*\d+", f"samples = {SAMPLES}",
                               FIG27.read_text()))
    robot_log, base_log = tmp_path / "robot.log", tmp_path / "base.log"
    robot = _launch(ns_robot, site, "robot", scenario, secrets, robot_log)
    procs = [robot]
    try:
        assert wait_until(lambda: "router listening" in robot_log.read_text()
                          or robot.poll() is not None, 30.0, step_s=0.1)
        procs.append(_launch(ns_base, site, "base", scenario, secrets, base_log))
        probe = subprocess.run(["ip", "netns", "exec", ns_robot, sys.executable, "-c", _PROBE,
                                DEFAULT_TLS_LOCAL, str(secrets)], cwd=REPO, text=True,
                               capture_output=True, timeout=240)
        for p in procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=150)
    finally:
        stop(procs)
    rlog, blog = robot_log.read_text(), base_log.read_text()
    assert probe.returncode == 0, probe.stderr
    seen = json.loads(probe.stdout.splitlines()[-1])
    assert seen == {"anonymous": "refused", "sta_before": True, "observer_stop_replies": 0,
                    "observer_status": True, "sta_after": True}, (seen, rlog[-3000:])
    assert robot.returncode == 0, rlog
    assert procs[1].returncode == 0, blog
    for log in (rlog, blog):
        assert "(mutual TLS), secured by" in log, log[:1000]
    assert f"{SAMPLES} samples published, 0 lockstep timeouts" in rlog, rlog
    # The base's reports and tracks crossed to the robot's simulator, the robot's poses and
    # features to the base's classifiers: every sample, under both routers' access control.
    for key in [*(f"perception/{m}/objects" for m in METHODS), "perception/fused/tracks",
                "control/cmd_vel"]:
        got = counts(rlog, "simulator", key)
        assert got is not None and got[0] >= SAMPLES and got[2:] == (0, 0), (key, rlog)
    for m in METHODS:
        assert counts(blog, m, "map/pose") == (SAMPLES, 0, 0, 0), blog
        assert counts(blog, m, f"perception/{m}/objects") == (0, SAMPLES, 0, 0), blog
    assert "did not receive everything" not in rlog, rlog


def test_several_hosts_under_secure_need_tls(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    plain = REPO / "deploy/launch/two-host.toml"
    secrets = tmp_path / "secrets"
    assert cli.main(["secrets", "init", str(secrets), "--launch", str(plain)]) == 0
    assert cli.main(["launch", str(plain), "--host", "robot", "--secure", str(secrets)]) == 2
    err = capsys.readouterr().err
    assert "needs a [tls] table" in err and "Traceback" not in err
