"""End to end: ``dynobs run`` of a short scenario in lockstep, real processes over loopback."""

from __future__ import annotations

import queue
import re
from pathlib import Path
from typing import Any

import msgpack
import zenoh

from deploy import cli
from deploy.zenoh_config import profile, to_zenoh
from protocol import keys
from tests.transport.helpers import REPO, endpoint, output, process, wait_until

FIG18 = REPO / "sim/scenarios/paper/fig18.toml"
SPINE = {"Scan", "Odometry", "GroundTruth", "Pose", "PointWindow", "Features"}


def short_scenario(tmp: Path, samples: int) -> Path:
    text = re.sub(r"(?m)^samples\s*=\s*\d+", f"samples = {samples}", FIG18.read_text())
    path = tmp / "short.toml"
    path.write_text(text)
    return path


def test_dynobs_run_lockstep_end_to_end_seen_by_a_plain_msgpack_client(tmp_path: Path) -> None:
    port = 27410
    samples = 6
    scenario = short_scenario(tmp_path, samples)
    seen: queue.Queue[tuple[str, dict]] = queue.Queue()
    with process(["-m", "deploy", "run", str(scenario), "--lockstep",
                  "--listen", endpoint(port), "--wait-for", "probe",
                  "--await-timeout-s", "20"]) as proc:
        # The launcher starts the simulator only once this probe's token is up, so it is
        # subscribed before sample 0.
        s = wait_until(lambda: _open_client(port), 30.0, step_s=0.2)
        assert s is not None, output(proc, 1.0)
        try:
            s.declare_subscriber(
                f"{keys.robot_prefix()}/**",
                lambda smp: seen.put((str(smp.key_expr),
                                      msgpack.unpackb(smp.payload.to_bytes(), raw=False))),
            )
            token = s.liveliness().declare_token(keys.alive("probe"))
            log = output(proc, 90.0)
            token.undeclare()
        finally:
            s.close()
    assert proc.returncode == 0, log
    assert f"{samples} samples published, 0 lockstep timeouts" in log, log
    # The final table: every spine stage published one message per sample.
    for stage, key in [("simulator", "sim/scan"), ("odometry", "map/pose"),
                       ("features", "features/objects")]:
        assert re.search(rf"(?m)^{stage}\s+{key}\s+0\s+{samples}\s+0\s+0$", log), log

    by_type: dict[str, set[int]] = {}
    while not seen.empty():
        key, msg = seen.get()
        assert isinstance(msg, dict), key
        for field in ("v", "type", "robot", "seq", "stamp"):
            assert field in msg, (key, field)
        assert msg["v"] == 1 and msg["robot"] == "r1"
        by_type.setdefault(msg["type"], set()).add(msg["seq"])
    for t in SPINE:
        assert by_type.get(t) == set(range(samples)), (t, by_type.get(t))


def _open_client(port: int) -> Any:
    """A client session once the launcher's router listens (None until then)."""
    try:
        return zenoh.open(to_zenoh(profile("client", connect=[endpoint(port)])))
    except zenoh.ZError:
        return None


def test_echo_formats_a_message_and_flags_garbage() -> None:
    line = cli.format_message("dynobs/r1/x", msgpack.packb(
        {"v": 1, "type": "Odometry", "robot": "r1", "seq": 2, "stamp": 1.5,
         "d_forward": 3.0, "d_theta_rad": 0.0}))
    assert line.startswith('dynobs/r1/x: {"v":1,"type":"Odometry"')
    assert "<rejected: payload: not valid msgpack" in cli.format_message("k", b"\xc1")


def test_ctrl_c_stops_every_service_and_exits_130(tmp_path: Path) -> None:
    import os
    import signal

    from services.runtime import query_json

    port = 27411
    scenario = short_scenario(tmp_path, 200)  # 20 s in real time: interrupted long before
    with process(["-m", "deploy", "run", str(scenario), "--realtime", "--methods", "none",
                  "--listen", endpoint(port), "--wait-for", "probe"]) as proc:
        s = wait_until(lambda: _open_client(port), 30.0, step_s=0.2)
        assert s is not None, output(proc, 1.0)
        try:
            scans: queue.Queue[bytes] = queue.Queue()
            s.declare_subscriber(keys.scan(), lambda smp: scans.put(b""))
            token = s.liveliness().declare_token(keys.alive("probe"))
            scans.get(timeout=30.0)  # the simulator is running
            pids = [st["pid"] for st in query_json(s, keys.admin("*", "status"), 2.0).values()]
            assert len(pids) == 3  # simulator, odometry, features
            proc.send_signal(signal.SIGINT)
            log = output(proc, 20.0)
            token.undeclare()
        finally:
            s.close()
    assert proc.returncode == 130, log
    for pid in pids:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            continue
        raise AssertionError(f"service pid {pid} still running after Ctrl-C\n{log}")
