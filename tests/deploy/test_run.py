"""End to end: ``dynobs run`` of a short scenario in lockstep, real processes over loopback."""

from __future__ import annotations

import queue
import re
from pathlib import Path
from typing import Any

import msgpack
import pytest
import zenoh

from deploy import cli
from deploy.evaluate import resolve_methods, run_all
from deploy.graph import Graph, load_graph
from deploy.launcher import RunOptions, command_for, connect_endpoint, plan, scored_methods
from deploy.record import read_recording
from deploy.results import eval_json, format_table
from protocol import keys
from sim.scenario import load_scenario
from tests.transport.helpers import REPO, endpoint, output, process, wait_until
from transport.config import profile, to_zenoh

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

    # The score table at the end is the in-process evaluation of the same scenario (fig18 is
    # scripted, so no controller ran): every figure but the compute time column.
    methods = resolve_methods(None, lambda _text: None)
    local = run_all([load_scenario(scenario)], methods, show_progress=False)
    expected = format_table(eval_json(local, methods.names), local).splitlines()
    printed = score_lines(log)
    assert len(printed) == len(expected) == len(methods.names) + 3, log
    assert printed[0] == expected[0] and printed[-1] == expected[-1]
    assert printed[-1].startswith("1 scenarios, 0 collisions, min clearance "), log
    for got, want in zip(printed[2:-1], expected[2:-1], strict=True):
        assert got.rsplit(maxsplit=1)[0] == want.rsplit(maxsplit=1)[0], (got, want)
    assert [row.split()[0] for row in printed[2:-1]] == methods.names
    assert "the recorder did not receive everything" not in log, log


def score_lines(log: str) -> list[str]:
    """The score table's lines in a launcher log: its header through the scenario count."""
    lines = log.splitlines()
    start = max(i for i, line in enumerate(lines) if line.startswith("method "))
    end = next(i for i in range(start, len(lines)) if " scenarios, " in lines[i])
    return lines[start:end + 1]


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

    from transport.session import query_json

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


def names(g: Graph) -> set[str]:
    return {s.name for s in g.services}


def test_plan_runs_a_scripted_scenario_open_loop_and_honours_exclude() -> None:
    graph = load_graph()
    scripted = load_scenario(FIG18)
    goal = load_scenario(REPO / "sim/scenarios/paper/fig27.toml")
    assert scripted.robot.goal is None and goal.robot.goal is not None
    opts = RunOptions(scenario=FIG18)
    g_goal, _ = plan(graph, opts, ["kf"], goal)
    g_script, _ = plan(graph, opts, ["kf"], scripted)
    assert {"controller", "fusion", "kf"} <= names(g_goal)
    assert "controller" not in names(g_script) and "fusion" in names(g_script)
    assert "--controlled" not in command_for(g_script.service("simulator"), opts, g_script)
    assert "--controlled" in command_for(g_goal.service("simulator"), opts, g_goal)
    assert scored_methods(g_script) == ["kf", "fused"]

    no_fusion, _ = plan(graph, RunOptions(exclude=("fusion",)), ["kf"], goal)
    # without fusion nothing publishes tracks, so the controller goes too
    assert names(no_fusion) == {"simulator", "odometry", "features", "kf"}
    assert scored_methods(no_fusion) == ["kf"]
    with pytest.raises(ValueError, match="exclude"):
        plan(graph, RunOptions(exclude=("nosuch",)), ["kf"], goal)
    with pytest.raises(ValueError, match="exclude"):
        plan(graph, RunOptions(exclude=("simulator",)), ["kf"], goal)


def test_fusion_waits_for_every_classifier_in_lockstep() -> None:
    g, _ = plan(load_graph(), RunOptions(), ["kf"], load_scenario(FIG18))
    fusion = g.service("fusion")
    lockstep = command_for(fusion, RunOptions(await_timeout_s=8.0), g)
    assert lockstep[lockstep.index("--deadline-s") + 1] == "4.0"
    assert "--deadline-s" not in command_for(fusion, RunOptions(realtime=True), g)
    chosen = command_for(fusion, RunOptions(realtime=True, fusion_deadline_s=0.2), g)
    assert chosen[chosen.index("--deadline-s") + 1] == "0.2"
    with pytest.raises(ValueError, match="fusion_deadline_s"):
        RunOptions(fusion_deadline_s=0.0)
    with pytest.raises(ValueError, match="record_timeout_s"):
        RunOptions(record_timeout_s=-1.0)


def test_connect_endpoint_replaces_wildcard_listen_addresses() -> None:
    assert connect_endpoint("tcp/0.0.0.0:7447") == "tcp/127.0.0.1:7447"
    assert connect_endpoint("tcp/[::]:7447") == "tcp/[::1]:7447"
    assert connect_endpoint("tcp/127.0.0.1:7447") == "tcp/127.0.0.1:7447"


def test_dynobs_run_of_two_scenarios_scores_each_and_pools_them(tmp_path: Path) -> None:
    # DESIGN §8: `dynobs run [SCENARIO…]`. Each scenario is its own run; with --record each
    # gets its own file; at the end one table pools both.
    first = short_scenario(tmp_path, 4)
    second = tmp_path / "second.toml"
    second.write_text(first.read_text().replace('name = "fig18"', 'name = "fig18-again"'))
    record = tmp_path / "both.mcap"
    with process(["-m", "deploy", "run", str(first), str(second), "--methods", "mba",
                  "--listen", endpoint(27412), "--record", str(record)]) as proc:
        log = output(proc, 150.0)
    assert proc.returncode == 0, log
    assert "=== 1/2:" in log and "=== 2/2:" in log, log
    assert log.count("4 samples published, 0 lockstep timeouts") == 2, log
    pooled = log[log.index("=== pooled over 2 scenarios"):]
    assert "mba" in pooled and "fused" in pooled and "2 scenarios" in pooled, pooled
    for stem in ("short", "second"):
        path = tmp_path / f"both-{stem}.mcap"
        scans = [m for m in read_recording(path) if m.key.endswith("/sim/scan")]
        assert len(scans) == 4, (path, len(scans))
