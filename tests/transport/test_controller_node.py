"""services.controller.node: watchdog rules, start-up checks, and the real node process.

Ports 7720-7729 are this file's.
"""

from __future__ import annotations

import itertools
import math
import queue
import signal
import time
from pathlib import Path
from typing import Any

import pytest

from protocol import Features, Pose, Track, Tracks, VelocityCommand, decode, encode, keys
from protocol.messages import Label
from services.controller.core import ControllerConfig, DynamicHold, plan
from services.controller.node import ControllerNodeConfig, Watchdog, main, obstacles
from services.types import PoseEstimate
from tests.transport.helpers import client, endpoint, output, process, router, wait_until
from transport.session import alive_services, query_json

REPO = Path(__file__).resolve().parents[2]

SCENARIO = """
name = "ctl"
samples = 50
sample_period_s = 0.2

[robot]
start = [200.0, 40.0, 90.0]
speed = 3.0
goal = [200.0, 380.0]
"""
"""Goal straight north of the start; 0.2 s periods give the watchdog 0.6 s on a busy host."""


EYE4 = ((1.0, 0.0, 0.0, 0.0), (0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0))


def _track(position: tuple[float, float], velocity: tuple[float, float], label: Label,
           track_id: int = 1) -> Track:
    return Track(id=track_id, label=label, confidence=0.9, votes={"mba": label}, position=position,
                 velocity=velocity, covariance=EYE4, state="confirmed")


# ---------------------------------------------------------------------------- pure parts


def test_watchdog_counts_from_start_until_the_first_message_then_from_the_last() -> None:
    dog = Watchdog(0.3, started_at=10.0)
    assert not dog.pose_stale(10.29) and dog.pose_stale(10.31)
    assert dog.tracks_stale(10.31)  # the start-up grace is over, no tracks ever came
    dog.saw_pose(11.0)
    dog.saw_tracks(11.2)
    assert not dog.pose_stale(11.29) and dog.pose_stale(11.31)
    assert not dog.tracks_stale(11.49) and dog.tracks_stale(11.51)
    with pytest.raises(ValueError, match="stale_after_s"):
        Watchdog(0.0, 0.0)


def test_node_config_checks_name_the_field() -> None:
    assert ControllerNodeConfig(sample_period_s=0.2).stale_after_s == pytest.approx(0.6)
    for name in ("sample_period_s", "stale_periods", "deadline_s"):
        with pytest.raises(ValueError, match=name):
            ControllerNodeConfig(**{name: 0.0})


def test_only_dynamic_tracks_move_as_obstacles() -> None:
    msg = Tracks(robot="r1", seq=1, stamp=0.0, methods=("mba",),
                 tracks=(_track((1.0, 2.0), (3.0, 0.0), "dynamic"),
                         _track((5.0, 6.0), (0.5, 0.0), "static", track_id=2)))
    moving, standing = obstacles(msg, DynamicHold(0))
    assert moving.dynamic and moving.velocity == (3.0, 0.0) and moving.position == (1.0, 2.0)
    assert not standing.dynamic
    assert obstacles(None, DynamicHold(0)) == []


def test_a_scripted_scenario_is_refused_with_a_clear_error(
    capsys: pytest.CaptureFixture[str],
) -> None:
    scripted = REPO / "sim" / "scenarios" / "paper" / "fig18.toml"
    with pytest.raises(SystemExit) as exc:
        main(["--scenario", str(scripted)])
    assert exc.value.code == 2
    assert "no [robot] goal" in capsys.readouterr().err


# ---------------------------------------------------------------------------- real process


class Pipeline:
    """Stands in for odometry, features and fusion: publishes their real encoded messages."""

    def __init__(self, session: Any) -> None:
        self.pose = session.declare_publisher(keys.pose())
        self.features = session.declare_publisher(keys.features())
        self.tracks = session.declare_publisher(keys.tracks())
        self.commands: queue.Queue[VelocityCommand] = queue.Queue()
        session.declare_subscriber(keys.cmd_vel(), lambda s: self.commands.put(
            decode(s.payload.to_bytes(), expected=VelocityCommand)))

    def step(self, seq: int, x: float, y: float, theta_deg: float,
             tracks: tuple[Track, ...] | None = ()) -> VelocityCommand:
        self.features.put(encode(Features(robot="r1", seq=seq, stamp=0.0)))
        if tracks is not None:
            self.tracks.put(encode(Tracks(robot="r1", seq=seq, stamp=0.0, methods=("mba",),
                                          tracks=tracks)))
        self.pose.put(encode(Pose(robot="r1", seq=seq, stamp=0.0, x=x, y=y,
                                  theta_rad=math.radians(theta_deg))))
        return self.command(lambda c: c.seq == seq)

    def command(self, match: Any, timeout_s: float = 10.0) -> VelocityCommand:
        while True:
            cmd = self.commands.get(timeout=timeout_s)
            if match(cmd):
                return cmd


def _connect(s: Any, proc: Any) -> Pipeline:
    """The stand-in pipeline, once the controller process is up and subscribed."""
    pipe = Pipeline(s)
    # Ready once its liveliness token is up (announce() follows the status fields).
    up = wait_until(lambda: "controller" in alive_services(s, timeout_s=0.5), 30.0)
    assert up, output(proc, 1.0)
    assert wait_until(lambda: pipe.pose.matching_status.matching
                      and pipe.tracks.matching_status.matching, 5.0)
    return pipe


def test_controller_node_steers_to_the_goal_avoids_and_stops_on_stale_inputs(
    tmp_path: Path,
) -> None:
    port = 7720
    scenario = tmp_path / "ctl.toml"
    scenario.write_text(SCENARIO)
    with router(port), client(port) as s, process(
        ["-m", "services.controller.node", "--scenario", str(scenario), "--connect",
         endpoint(port)]
    ) as proc:
        pipe = _connect(s, proc)

        # Before any pose: the watchdog holds the robot, on no sample's seq.
        stop = pipe.command(lambda c: c.reason == "watchdog: stale pose")
        assert (stop.seq, stop.speed, stop.omega_rad) == (-1, 0.0, 0.0)

        # The source's first token, then a pose at seq 10^9 before any pose: rejected
        # (before, it was planned and every later pose was late).
        token = s.liveliness().declare_token(keys.alive("simulator"))
        time.sleep(0.3)  # the token reaches the controller first
        pipe.pose.put(encode(Pose(robot="r1", seq=10**9, stamp=0.0, x=200.0, y=40.0,
                                  theta_rad=0.0)))
        ahead = pipe.step(0, 200.0, 40.0, 90.0)  # facing the goal
        assert ahead.reason == "goal" and ahead.speed > 0.0
        assert abs(ahead.omega_rad) < math.radians(5.0)
        east = pipe.step(1, 200.0, 40.0, 0.0)  # goal on the left: turn counter-clockwise
        assert east.omega_rad > 0.0

        # A walker coming straight down the robot's path: the command changes for it.
        walker = (_track((200.0, 90.0), (0.0, -4.0), "dynamic"),)
        dodge = pipe.step(2, 200.0, 40.0, 90.0, walker)
        assert dodge.reason.startswith("avoid")
        assert (dodge.speed, dodge.omega_rad) != (ahead.speed, ahead.omega_rad)

        near = pipe.step(3, 200.0, 377.0, 90.0)
        assert (near.reason, near.speed) == ("goal reached", 0.0)

        # Poses keep coming but fusion went quiet: the answer to each pose is a stop.
        fresh = pipe.step(4, 200.0, 40.0, 90.0, tracks=None)
        assert fresh.reason == "goal"  # the tracks of seq 3 are not stale yet
        seqs = itertools.count(5)
        assert wait_until(lambda: pipe.step(next(seqs), 200.0, 40.0, 90.0, tracks=None).reason
                          == "watchdog: stale tracks", 5.0, step_s=0.2)

        # Poses stop: within a few periods the robot is told to stop.
        assert pipe.step(next(seqs), 200.0, 40.0, 90.0).reason == "goal"
        stop = pipe.command(lambda c: c.reason == "watchdog: stale pose", timeout_s=5.0)
        assert (stop.seq, stop.speed) == (-1, 0.0)

        status = query_json(s, keys.admin("controller"), 2.0)[keys.admin("controller")]
        assert status["watchdog_pose"] >= 2 and status["watchdog_tracks"] >= 1
        assert status["keys"][keys.pose()]["received"] >= 7
        assert status["keys"][keys.pose()]["rejected_by"] == {"ahead": 1}
        token.undeclare()

        proc.send_signal(signal.SIGTERM)
        log = output(proc, 10.0)
        assert proc.returncode == 0, log


def test_treat_all_static_ignores_the_walkers_velocity(tmp_path: Path) -> None:
    port = 7721
    scenario = tmp_path / "ctl.toml"
    scenario.write_text(SCENARIO)
    # Off to the side now, crossing the robot's path: only its predicted motion is a threat.
    walker = _track((170.0, 70.0), (5.0, 0.0), "dynamic")
    pose = PoseEstimate(x=200.0, y=40.0, theta_rad=math.radians(90.0))
    for flag in (False, True):
        with router(port), client(port) as s, process(
            ["-m", "services.controller.node", "--scenario", str(scenario), "--connect",
             endpoint(port), *(["--treat-all-static"] if flag else [])]
        ) as proc:
            got = _connect(s, proc).step(0, pose.x, pose.y, 90.0, (walker,))
        # The scenario's limits (cruise 3, top speed 6, 30 deg/sample, radius 5) reach the core.
        cfg = ControllerConfig(robot_radius_px=5.0, max_speed=6.0, cruise_speed=3.0,
                               max_turn_rad=math.radians(30.0), treat_all_static=flag)
        expected = plan(pose, (200.0, 380.0), [], obstacles(Tracks(
            robot="r1", seq=0, stamp=0.0, tracks=(walker,)), DynamicHold(0)), cfg)
        assert (got.speed, got.omega_rad, got.reason) == (
            expected.speed, expected.omega_rad, expected.reason)
        # Predicted, the walker makes the robot slow down; standing still, it is no threat and
        # the robot keeps its cruise speed.
        assert got.speed == (3.0 if flag else 2.0)
