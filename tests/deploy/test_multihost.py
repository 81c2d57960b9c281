"""``dynobs launch LAUNCH.toml --host NAME``: the graph spread over hosts (design §8).

The file's checks, each host's plan and the ``host-router`` profile are tested without a
network. The end-to-end test runs the shipped ``deploy/launch/two-host.toml`` unchanged over
two network namespaces joined by a veth pair (192.0.2.1 robot, 192.0.2.2 base: TEST-NET-1,
the project's own test hosts), so the robot's share and the base's share can reach each other
only through their routers. It needs root and ``ip netns``; the namespaces are removed (and
any process left in them killed) whatever happens. Loopback port 7860 is this file's.
"""

from __future__ import annotations

import contextlib
import json
import re
import signal
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from deploy import cli
from deploy.graph import load_graph
from deploy.host_plan import plan_host
from deploy.launch_file import LaunchError, is_wildcard, load_launch, parse_launch
from protocol import keys
from services.params import set_items
from tests.deploy.netns import counts, launch_in, stop, veth_pair
from tests.transport.helpers import REPO, wait_until
from transport.config import (
    DEFAULT_HOST_LEASE_MS,
    HOST_CONNECT_RETRY,
    PROFILES,
    host_router,
    to_zenoh,
)

LAUNCH_DIR = REPO / "deploy/launch"
TWO_HOST = LAUNCH_DIR / "two-host.toml"
LOCAL = LAUNCH_DIR / "local.toml"
FIG27 = REPO / "sim/scenarios/paper/fig27.toml"
FIG18 = REPO / "sim/scenarios/paper/fig18.toml"
METHODS = ("sta", "mba", "cba1", "cba2")
ROBOT_IP, BASE_IP = "192.0.2.1", "192.0.2.2"


def short_scenario(tmp: Path, samples: int, source: Path = FIG27) -> Path:
    text = re.sub(r"(?m)^samples\s*=\s*\d+", f"samples = {samples}", source.read_text())
    path = tmp / f"short-{source.stem}.toml"
    path.write_text(text)
    return path


def base_data() -> dict[str, Any]:
    return {
        "scenario": str(FIG27),
        "host": {
            "robot": {"listen": [f"tcp/{ROBOT_IP}:7447"],
                      "services": ["simulator", "odometry", "features"]},
            "base": {"listen": [f"tcp/{BASE_IP}:7447"],
                     "services": ["classifier:mba", "fusion", "controller"]},
        },
    }


# --------------------------------------------------------------------------- the file format

def test_shipped_launch_files_run_every_service_of_the_graph_once() -> None:
    # Opt-in services (the ROS 2 bridge) run only when asked for (--with, or a host naming it).
    graph_names = {s.name for s in load_graph().services if not (s.per_method or s.opt_in)}
    for path in (LOCAL, TWO_HOST):
        launch = load_launch(path)
        assigned = [s for h in launch.hosts for s in h.services]
        assert sorted(assigned) == sorted(graph_names), path
        assert launch.methods == METHODS, path
        assert launch.scenario == FIG27.resolve(), path  # relative to the launch file
        assert not launch.realtime and launch.score
    local = load_launch(LOCAL)
    assert local.host(None).name == "local"  # the only host needs no --host
    assert local.host(None).connect == ()
    two = load_launch(TWO_HOST)
    robot, base = two.host("robot"), two.host("base")
    assert robot.services == ("simulator", "odometry", "features") and robot.methods == ()
    assert base.methods == METHODS and set(base.services) == {"fusion", "controller"}
    # Each router connects to the other's listen endpoint: either host may start first.
    assert robot.connect == base.listen == (f"tcp/{BASE_IP}:7447",)
    assert base.connect == robot.listen == (f"tcp/{ROBOT_IP}:7447",)
    assert two.host_of("sta") is base and two.host_of("simulator") is robot


def _mutate(path: tuple[str, ...], value: Any) -> dict[str, Any]:
    data = base_data()
    node = data
    for k in path[:-1]:
        node = node[k]
    if value is _DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return data


_DELETE = object()


@pytest.mark.parametrize(
    ("path", "value", "key", "reason"),
    [
        (("extra",), 1, "extra", "unknown key"),
        (("scenario",), _DELETE, "scenario", "required"),
        (("pace",), "fast", "pace", "lockstep"),
        (("robot",), "r 1", "robot", "robot id"),
        (("await_timeout_s",), 0, "await_timeout_s", "> 0"),
        (("score",), "yes", "score", "true or false"),
        (("host",), {}, "host", "at least one"),
        (("host", "base", "port"), 1, "host.base.port", "unknown key"),
        (("host", "base", "listen"), [], "host.base.listen", "at least one"),
        (("host", "base", "listen"), ["192.0.2.2:7447"], "host.base.listen[0]",
         "not a Zenoh endpoint"),
        (("host", "base", "listen"), ["tcp/192.0.2.2:99999"], "host.base.listen[0]", "port"),
        (("host", "base", "listen"), [f"tcp/{ROBOT_IP}:7447"], "host.base.listen[0]",
         "also host.robot's"),
        (("host", "base", "connect"), "tcp/192.0.2.1:7447", "host.base.connect",
         "list of endpoint"),
        (("host", "base", "services"), ["classifier:mba", "fusoin"],
         "host.base.services[1]", "no service 'fusoin'"),
        (("host", "base", "services"), ["classifier:m/x"], "host.base.services[0]",
         "letters, digits"),
        (("host", "base", "services"), ["classifier:mba", "features"], "host.base.services",
         "'features' is listed more than once (also on host.robot)"),
        (("host", "base", "services"), _DELETE, "host.base.services", "required"),
        (("host", "robot", "services"), ["odometry", "features"], "host",
         "no host runs the simulator"),
        (("host", "robot", "services"), ["simulator", "odometry"], "host",
         "no host runs features; only optional services (fusion, controller, ros2)"),
        (("host", "b@se"), {"listen": ["tcp/192.0.2.3:7447"], "services": ["fusion"]},
         "host.b@se", "letters, digits"),
    ],
)
def test_a_bad_launch_file_is_refused_naming_the_file_and_the_key(
    path: tuple[str, ...], value: Any, key: str, reason: str
) -> None:
    with pytest.raises(LaunchError) as err:
        parse_launch(_mutate(path, value), "site.toml")
    message = str(err.value)
    assert message.startswith(f"site.toml: {key}: "), message
    assert reason in message, message


def test_connect_defaults_skip_wildcards_and_an_unreachable_host_is_refused() -> None:
    data = base_data()
    data["host"]["base"]["listen"] = ["tcp/0.0.0.0:7447"]
    launch = parse_launch(data, "site.toml")
    # Nobody can connect to a wildcard; base still reaches the robot, which links the pair.
    assert launch.host("robot").connect == ()
    assert launch.host("base").connect == (f"tcp/{ROBOT_IP}:7447",)
    assert is_wildcard("tcp/0.0.0.0:7447") and is_wildcard("tcp/[::]:7447")
    assert not is_wildcard(f"tcp/{ROBOT_IP}:7447")

    data["host"]["robot"]["listen"] = ["tcp/[::]:7447"]
    with pytest.raises(LaunchError, match=r"^site.toml: host.robot: isolated"):
        parse_launch(data, "site.toml")
    data["host"]["robot"]["connect"] = [f"tcp/{BASE_IP}:7447"]
    assert parse_launch(data, "site.toml").host("robot").connect == (f"tcp/{BASE_IP}:7447",)


def test_choosing_the_host() -> None:
    two = load_launch(TWO_HOST)
    with pytest.raises(LaunchError, match=r"two-host.toml: host: 2 hosts \(robot, base\); "
                                          "choose one with --host"):
        two.host(None)
    with pytest.raises(LaunchError, match=r"two-host.toml: host.lab: no such host"):
        two.host("lab")


def test_a_file_that_does_not_parse_names_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[host.robot\n")
    with pytest.raises(LaunchError, match=re.escape(str(bad))):
        load_launch(bad)
    with pytest.raises(LaunchError, match="No such file"):
        load_launch(tmp_path / "missing.toml")


# -------------------------------------------------------------------------------- the plans

def test_each_host_plans_its_share_of_one_graph() -> None:
    two = load_launch(TWO_HOST)
    robot = plan_host(two, "robot", check_methods=False)
    base = plan_host(two, "base", check_methods=False)
    assert robot.graph == base.graph  # both hosts plan the same run
    assert [s.name for s in robot.local] == ["simulator", "odometry", "features"]
    assert [s.name for s in base.local] == [*METHODS, "fusion", "controller"]
    assert robot.runs_simulator and not base.runs_simulator
    assert base.remote_services() == {"simulator": "robot", "odometry": "robot",
                                      "features": "robot"}

    # Services connect to their own host's router; in lockstep the simulator on the robot
    # waits for every output of the base's services too, and (Fig. 27 has a goal) obeys the
    # base's controller.
    sim_cmd = robot.command(robot.graph.service("simulator"))
    assert sim_cmd[sim_cmd.index("--connect") + 1] == f"tcp/{ROBOT_IP}:7447"
    sim_sets = set_items(sim_cmd)
    awaited = set(json.loads(sim_sets["node.awaits"]))
    assert {keys.perception(m) for m in METHODS} | {keys.tracks(), keys.cmd_vel()} <= awaited
    assert sim_sets["node.controlled"] == "true" and sim_sets["node.pacing"] == "lockstep"
    for spec in base.local:
        cmd = base.command(spec)
        assert cmd[cmd.index("--connect") + 1] == f"tcp/{BASE_IP}:7447", cmd

    assert robot.router["mode"] == "router"
    assert robot.router["listen/endpoints"] == [f"tcp/{ROBOT_IP}:7447"]
    assert robot.router["connect/endpoints"] == [f"tcp/{BASE_IP}:7447"]
    extra = plan_host(two, "robot", connect=["tcp/198.51.100.7:7447"], check_methods=False)
    assert extra.router["connect/endpoints"] == [f"tcp/{BASE_IP}:7447", "tcp/198.51.100.7:7447"]
    with pytest.raises(LaunchError, match="--connect: endpoint: 'base:7447' is not"):
        plan_host(two, "robot", connect=["base:7447"], check_methods=False)


def test_plan_follows_the_scenario_and_names_what_cannot_run(tmp_path: Path) -> None:
    two = load_launch(TWO_HOST)
    # Fig. 18 is scripted: no goal, so no controller, and the simulator follows the script.
    base = plan_host(two, "base", scenario=FIG18, check_methods=False)
    assert "controller" not in {s.name for s in base.graph.services}
    assert any("controller does not run" in w for w in base.warnings)
    robot = plan_host(two, "robot", scenario=FIG18, check_methods=False)
    assert "node.controlled" not in set_items(robot.command(robot.graph.service("simulator")))

    with pytest.raises(LaunchError, match="--scenario: no such file"):
        plan_host(two, "robot", scenario=tmp_path / "none.toml", check_methods=False)
    data = base_data()
    data["scenario"] = "nowhere.toml"
    with pytest.raises(LaunchError, match="^site.toml: scenario: no such file"):
        plan_host(parse_launch(data, "site.toml", tmp_path), "robot")
    # Optional services may be left out (the controller, and fusion, which it needs) ...
    data = base_data()
    data["host"]["base"]["services"] = ["classifier:mba"]
    robot = plan_host(parse_launch(data, "site.toml"), "robot")
    assert {s.name for s in robot.graph.services} == {"simulator", "odometry", "features",
                                                      "mba"}
    assert "site.toml: on no host, not run: fusion, controller" in robot.warnings
    sim_sets = set_items(robot.command(robot.graph.service("simulator")))
    assert keys.tracks() not in json.loads(sim_sets["node.awaits"])
    assert "node.controlled" not in sim_sets
    data = base_data()
    data["host"]["base"]["services"] = ["classifier:nope", "fusion"]
    with pytest.raises(LaunchError, match="^site.toml: host.base.services: classifier:nope: "):
        plan_host(parse_launch(data, "site.toml"), "base")


def test_dynobs_launch_refuses_a_bad_request_before_any_network(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert cli.main(["launch", str(TWO_HOST)]) == 2
    assert "choose one with --host" in capsys.readouterr().err
    assert cli.main(["launch", str(TWO_HOST), "--host", "lab"]) == 2
    assert "host.lab: no such host" in capsys.readouterr().err
    assert cli.main(["launch", "--add", "classifier:kf", "--host", "base"]) == 2
    assert "--host needs a launch file" in capsys.readouterr().err
    assert cli.main(["launch", "--add", "classifier:kf", "--connect", "tcp/127.0.0.1:7860",
                     "--connect", "tcp/127.0.0.1:7861"]) == 2
    assert "one --connect" in capsys.readouterr().err
    assert cli.main(["launch", str(TWO_HOST), "--host", "base", "--robot", "r2"]) == 2
    assert "--robot only go with --add" in capsys.readouterr().err


# ------------------------------------------------------------------------------ the profile

def test_host_router_profile_listens_connects_retries_and_never_scouts() -> None:
    frag = host_router([f"tcp/{ROBOT_IP}:7447"], [f"tcp/{BASE_IP}:7447"])
    assert frag["mode"] == "router"
    assert frag["listen/endpoints"] == [f"tcp/{ROBOT_IP}:7447"]
    assert frag["connect/endpoints"] == [f"tcp/{BASE_IP}:7447"]
    assert frag["scouting/multicast/enabled"] is False
    assert frag["scouting/gossip/enabled"] is False
    # A peer router that is down when this host starts is retried forever in the background.
    assert frag["connect/timeout_ms"] == -1 and frag["connect/exit_on_failure"] is False
    assert frag["connect/retry"] == HOST_CONNECT_RETRY
    assert frag["transport/link/tx/lease"] == DEFAULT_HOST_LEASE_MS
    assert host_router(["tcp/127.0.0.1:7860"], lease_ms=500)["transport/link/tx/lease"] == 500
    for f in PROFILES.values():
        assert f["scouting/multicast/enabled"] is False
    conf = to_zenoh(frag)  # every fragment is a key zenoh accepts
    assert '"exit_on_failure":false' in conf.get_json("connect").replace(" ", "")
    with pytest.raises(ValueError, match="listen"):
        host_router([])
    with pytest.raises(ValueError, match="lease_ms"):
        host_router(["tcp/127.0.0.1:7860"], lease_ms=0)


# ----------------------------------------------------------- two hosts, two network stacks

@pytest.fixture
def two_hosts() -> Iterator[tuple[str, str]]:
    """Namespaces (robot, base) joined by a veth pair: 192.0.2.1/24 <-> 192.0.2.2/24."""
    with veth_pair("", ROBOT_IP, BASE_IP) as hosts:
        yield hosts


def test_two_hosts_in_their_own_network_namespaces_run_the_graph_in_lockstep(
    two_hosts: tuple[str, str], tmp_path: Path
) -> None:
    ns_robot, ns_base = two_hosts
    samples = 8
    scenario = short_scenario(tmp_path, samples)  # Fig. 27: the base's controller steers
    robot_log, base_log = tmp_path / "robot.log", tmp_path / "base.log"
    # The robot first: its router keeps retrying the base's until that one is up.
    robot = launch_in(ns_robot, TWO_HOST, "robot", scenario, robot_log)
    procs = [robot]
    try:
        assert wait_until(lambda: "router listening" in robot_log.read_text()
                          or robot.poll() is not None, 30.0, step_s=0.1)
        base = launch_in(ns_base, TWO_HOST, "base", scenario, base_log)
        procs.append(base)
        for p in procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=90)
    finally:
        stop(procs)
    rlog, blog = robot_log.read_text(), base_log.read_text()
    assert robot.returncode == 0, rlog
    assert base.returncode == 0, blog
    assert f"{samples} samples published, 0 lockstep timeouts" in rlog, rlog
    # The simulator (netns A) received every sample's answer of every service in netns B:
    # the reports, the fused tracks and the controller's command (which its watchdog may
    # also repeat between samples, hence "at least").
    for key in [*(f"perception/{m}/objects" for m in METHODS), "perception/fused/tracks",
                "map/pose", "features/objects"]:
        assert counts(rlog, "simulator", key) == (samples, 0, 0, 0), (key, rlog)
    cmd = counts(rlog, "simulator", "control/cmd_vel")
    assert cmd is not None and cmd[0] >= samples and cmd[1:] == (0, 0, 0), rlog
    # ... and the base's services each published one per sample, having received the
    # robot's scans, poses and features.
    for m in METHODS:
        assert counts(blog, m, f"perception/{m}/objects") == (0, samples, 0, 0), blog
        assert counts(blog, m, "map/pose") == (samples, 0, 0, 0), blog
    assert counts(blog, "fusion", "perception/fused/tracks") == (0, samples, 0, 0), blog
    assert counts(blog, "fusion", "perception/*/objects") == (len(METHODS) * samples, 0, 0, 0)
    # The robot's recorder (a client session in A) got every report and track for the score.
    assert re.search(r"(?m)^fused\s+\d+", rlog), rlog
    assert "did not receive everything" not in rlog, rlog


def test_a_host_that_leaves_mid_run_fails_the_other_host(
    two_hosts: tuple[str, str], tmp_path: Path
) -> None:
    ns_robot, ns_base = two_hosts
    scenario = short_scenario(tmp_path, 500)  # far longer than the test lets it run
    robot_log, base_log = tmp_path / "robot.log", tmp_path / "base.log"
    procs = [launch_in(ns_base, TWO_HOST, "base", scenario, base_log),
             launch_in(ns_robot, TWO_HOST, "robot", scenario, robot_log)]
    base, robot = procs
    try:
        running = wait_until(lambda: re.search(r"(?m)^\[\s*\d+\.\ds\] ", robot_log.read_text())
                             or robot.poll() is not None, 60.0, step_s=0.2)
        assert running and robot.poll() is None, robot_log.read_text()
        base.send_signal(signal.SIGTERM)  # the base's launcher stops its services and leaves
        for p in procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=30)
    finally:
        stop(procs)
    rlog, blog = robot_log.read_text(), base_log.read_text()
    assert base.returncode == 130, blog
    assert "interrupted, stopping services" in blog, blog
    assert robot.returncode == 1, rlog
    assert "error: host base went away before the run finished" in rlog, rlog
