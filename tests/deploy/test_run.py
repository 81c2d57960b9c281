"""End to end: ``dynobs run`` of a short scenario in lockstep, real processes over loopback."""

from __future__ import annotations

import json
import queue
import re
from pathlib import Path
from typing import Any

import msgpack
import pytest
import zenoh

from deploy import cli
from deploy.evaluate import resolve_methods, run_all
from deploy.graph import RUN_SETTINGS, Graph, load_graph, parse_graph
from deploy.record import read_recording
from deploy.results import eval_json, format_table
from deploy.run_plan import (
    RunOptions,
    command_for,
    connect_endpoint,
    parse_service_sets,
    plan,
    run_settings,
    scored_methods,
)
from protocol import keys
from services.params import set_items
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
    table = format_table(eval_json(local, methods.names), local)
    expected = score_lines(table)
    printed = score_lines(log)
    # After it, the tracking table (kf and fused; no compute times, so exactly equal).
    tracking = table.splitlines()[len(expected):]
    assert any(line.startswith("tracking ") for line in tracking)
    assert "\n".join(tracking) in log, log
    rows = [*methods.names, "all-dynamic", "oracle"]  # the reference rows (design §7) too
    assert len(printed) == len(expected) == len(rows) + 3, log
    assert printed[0] == expected[0] and printed[-1] == expected[-1]
    assert printed[-1].startswith("1 scenarios, 0 collisions, min clearance "), log
    for got, want in zip(printed[2:-1], expected[2:-1], strict=True):
        assert got.rsplit(maxsplit=1)[0] == want.rsplit(maxsplit=1)[0], (got, want)
    assert [row.split()[0] for row in printed[2:-1]] == rows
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
            statuses = query_json(s, keys.admin("*", "status"), 2.0).values()
            by_service = {st["service"]: st["pid"] for st in statuses}
            # The spine, and the launcher's own scoring recorder (a Node in the launcher).
            assert set(by_service) == {"simulator", "odometry", "features", "recorder"}
            pids = list(by_service.values())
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


def test_status_shows_each_services_effective_config(
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    # dynobs run --set reaches the node, which answers admin/{service}/config with its
    # effective config; dynobs status --config prints it by the --set names.
    import signal

    port = 27413
    scenario = short_scenario(tmp_path, 200)  # 20 s in real time: stopped long before
    with process(["-m", "deploy", "run", str(scenario), "--realtime", "--methods", "kf",
                  "--listen", endpoint(port), "--wait-for", "probe", "--no-score",
                  "--set", "features.min_beams=3", "--set", "kf.min_hits=4",
                  "--set", "fusion.node.deadline_s=0.2"]) as proc:
        s = wait_until(lambda: _open_client(port), 30.0, step_s=0.2)
        assert s is not None, output(proc, 1.0)
        try:
            scans: queue.Queue[bytes] = queue.Queue()
            s.declare_subscriber(keys.scan(), lambda smp: scans.put(b""))
            token = s.liveliness().declare_token(keys.alive("probe"))
            scans.get(timeout=60.0)  # everything is up
            capsys.readouterr()
            assert cli.main(["status", "--connect", endpoint(port), "--config"]) == 0
            text = capsys.readouterr().out
            assert cli.main(["status", "--connect", endpoint(port), "--config", "--json"]) == 0
            doc = json.loads(capsys.readouterr().out)
            proc.send_signal(signal.SIGINT)
            log = output(proc, 20.0)
            token.undeclare()
        finally:
            s.close()
    assert proc.returncode == 130, log
    assert "  min_beams = 3" in text and "  min_hits = 4" in text, text
    assert "  node.deadline_s = 0.2" in text and "  vote_rule = " in text, text
    assert "  node.pacing = realtime" in text and "  node.linger = true" in text, text
    config = doc["config"]
    assert config["features"]["config"]["min_beams"] == 3
    assert config["kf"]["method"] == "kf" and config["kf"]["config"]["min_hits"] == 4
    assert config["fusion"]["node"]["deadline_s"] == 0.2
    assert config["simulator"]["node"]["pacing"] == "realtime"
    assert set(doc["status"]) == set(config) == {"simulator", "odometry", "features", "kf",
                                                 "fusion"}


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
    script_sets = set_items(command_for(g_script.service("simulator"), opts, g_script))
    goal_sets = set_items(command_for(g_goal.service("simulator"), opts, g_goal))
    assert "node.controlled" not in script_sets and goal_sets["node.controlled"] == "true"
    assert goal_sets["node.linger"] == "true" and goal_sets["node.pacing"] == "lockstep"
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
    lockstep = set_items(command_for(fusion, RunOptions(await_timeout_s=8.0), g))
    assert lockstep == {"node.deadline_s": "4.0"}
    assert set_items(command_for(fusion, RunOptions(realtime=True), g)) == {}
    chosen = command_for(fusion, RunOptions(realtime=True, fusion_deadline_s=0.2,
                                            fusion_rule="evidence"), g)
    assert set_items(chosen) == {"node.deadline_s": "0.2", "vote_rule": "evidence"}
    with pytest.raises(ValueError, match="fusion_deadline_s"):
        RunOptions(fusion_deadline_s=0.0)
    with pytest.raises(ValueError, match="record_timeout_s"):
        RunOptions(record_timeout_s=-1.0)


def test_run_settings_are_the_graphs_and_reach_services_by_run_params_only() -> None:
    g, _ = plan(load_graph(), RunOptions(), ["kf"], load_scenario(FIG18))
    assert set(run_settings(RunOptions(), g)) == set(RUN_SETTINGS)
    # command_for knows no service by name: a service declaring run_params gets them.
    other = parse_graph({"service": [
        {"name": "simulator", "module": "m.sim",
         "outputs": [{"key": "sim/scan", "type": "Scan"}]},
        {"name": "anything", "module": "m.x", "inputs": [{"key": "sim/scan", "type": "Scan"}],
         "run_params": {"node": {"mode": "pacing"}, "timeout": "await_timeout_s",
                        "rule": "fusion_rule"}},
    ], "params": {"anything": {"depth": 3, "inner": {"flag": True}}}})
    assert set_items(command_for(other.service("simulator"), RunOptions(), other)) == {}
    cmd = command_for(other.service("anything"), RunOptions(await_timeout_s=4.0), other)
    assert cmd[cmd.index("--set"):] == ["--set", "node.mode=lockstep", "--set", "timeout=4.0",
                                        "--set", "depth=3", "--set", "inner.flag=true"]
    rt = set_items(command_for(other.service("anything"), RunOptions(realtime=True), other))
    assert rt == {"node.mode": "realtime", "depth": "3", "inner.flag": "true"}


def test_controller_and_simulator_command_lines() -> None:
    goal = load_scenario(REPO / "sim/scenarios/paper/fig27.toml")
    opts = RunOptions(treat_all_static=True, await_timeout_s=8.0)
    g, _ = plan(load_graph(), opts, ["kf"], goal)
    assert set_items(command_for(g.service("controller"), opts, g)) == {
        "treat_all_static": "true", "node.deadline_s": "6.0"}
    assert set_items(command_for(g.service("controller"), RunOptions(realtime=True), g)) == {}
    sim = set_items(command_for(g.service("simulator"), opts, g))
    assert json.loads(sim["node.awaits"]) == g.lockstep_keys()
    assert keys.cmd_vel() in json.loads(sim["node.awaits"])
    assert sim["node.await_timeout_s"] == "8.0" and sim["node.controlled"] == "true"
    realtime = set_items(command_for(g.service("simulator"), RunOptions(realtime=True), g))
    assert realtime == {"node.pacing": "realtime", "node.controlled": "true",
                        "node.linger": "true"}


def test_params_of_graph_launch_and_command_line_come_in_that_order() -> None:
    graph = load_graph().with_params({"features": {"min_beams": 3, "jump_px": 5.0},
                                      "kf": {"min_hits": 4}})
    opts = RunOptions(params={"features": {"min_beams": "6"}, "fusion": {"node.deadline_s": 1}})
    g, _ = plan(graph, opts, ["kf"], load_scenario(FIG18))
    features = command_for(g.service("features"), opts, g)
    assert features[features.index("--set"):] == ["--set", "min_beams=3", "--set", "jump_px=5.0",
                                                  "--set", "min_beams=6"]
    assert set_items(features) == {"min_beams": "6", "jump_px": "5.0"}
    assert set_items(command_for(g.service("kf"), opts, g)) == {"min_hits": "4"}
    # the run's own deadline first, the explicit param after it (the last one wins)
    fusion = command_for(g.service("fusion"), opts, g)
    assert [a for a in fusion if a.startswith("node.deadline_s=")] == ["node.deadline_s=5.0",
                                                                       "node.deadline_s=1"]
    # a service that does not run in this scenario may have params; an unknown one may not
    plan(graph, RunOptions(params={"controller": {"x": 1}, "sta": {"y": 2}}), ["kf"],
         load_scenario(FIG18))
    with pytest.raises(ValueError, match="params: no service 'featurs'"):
        plan(graph, RunOptions(params={"featurs": {"x": 1}}), ["kf"], load_scenario(FIG18))


def test_launch_files_take_params_tables_over_the_graphs() -> None:
    from deploy.host_plan import plan_host
    from deploy.launch_file import LaunchError, parse_launch

    data: dict[str, Any] = {
        "scenario": str(FIG18),
        "host": {"local": {"listen": ["tcp/127.0.0.1:7447"],
                           "services": ["simulator", "odometry", "features", "classifier:kf",
                                        "fusion"]}},
        "params": {"features": {"min_beams": 3}, "classifier:kf": {"min_hits": 4},
                   "fusion": {"node": {"deadline_s": 2.0}}},
    }
    launch = parse_launch(data, "site.toml")
    assert launch.params == {"features": {"min_beams": 3}, "kf": {"min_hits": 4},
                             "fusion": {"node.deadline_s": 2.0}}
    host = plan_host(launch, check_methods=False)
    assert set_items(host.command(host.graph.service("features"))) == {"min_beams": "3"}
    assert set_items(host.command(host.graph.service("kf"))) == {"min_hits": "4"}
    assert set_items(host.command(host.graph.service("fusion")))["node.deadline_s"] == "2.0"
    data["params"] = {"featurs": {"min_beams": 3}}
    with pytest.raises(LaunchError, match=r"^site.toml: params.featurs: no service 'featurs'"):
        parse_launch(data, "site.toml")


def test_dynobs_run_set_takes_service_dot_field() -> None:
    assert parse_service_sets(["features.min_beams=3", "mba.pemd.crossing_px=12",
                               "features.min_beams=4"]) == {
        "features": {"min_beams": "4"}, "mba": {"pemd.crossing_px": "12"}}
    for bad in ("min_beams=3", "features.min_beams", ".x=1", "features.=1"):
        with pytest.raises(ValueError, match="expected SERVICE.FIELD=VALUE"):
            parse_service_sets([bad])
    assert cli.main(["run", "--set", "min_beams=3"]) == 2


def test_connect_endpoint_replaces_wildcard_listen_addresses() -> None:
    assert connect_endpoint("tcp/0.0.0.0:7447") == "tcp/127.0.0.1:7447"
    assert connect_endpoint("tcp/[::]:7447") == "tcp/[::1]:7447"
    assert connect_endpoint("tcp/127.0.0.1:7447") == "tcp/127.0.0.1:7447"


def test_dynobs_run_of_two_scenarios_scores_each_and_pools_them(tmp_path: Path) -> None:
    # design §8: `dynobs run [SCENARIO…]`. Each scenario is its own run; with --record each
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
