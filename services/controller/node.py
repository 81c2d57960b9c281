"""Avoidance-controller node: ``map/pose`` + ``features/objects`` + ``perception/fused/tracks``
-> ``control/cmd_vel``.

Per pose sample the node runs :func:`services.controller.core.plan` toward the scenario's goal
(design §6 ``[robot] goal``; a scripted scenario has no goal and is refused at start) with
the latest feature extractor edges as static obstacles and the latest fused tracks as
``ObstacleTrack`` s (a track labelled ``dynamic`` moves with its velocity unless
``--treat-all-static``), and publishes a ``VelocityCommand`` with the pose's seq (design §5).
Robot limits (radius, cruise and top speed, turn rate) come from the scenario, so the
planner never asks for more than the simulator will do.

Choices of this adapter (the paper shows avoidance only as an illustration, Fig. 27):

- The features and tracks of a pose's seq arrive after the pose (they are computed from
  the same sample, further down the graph). So the node holds a pose until the features and
  tracks of its seq are there, or ``deadline_s`` after the pose arrived, and then plans with
  the newest of each it has. A stream never seen yet is waited for too: the first tracks of a
  run come after the first pose, and planning seq 0 blind would make it differ from the
  in-process runner. In lockstep (with a deadline longer than the pipeline's latency) the
  command is thus a function of one sample; in real time a slow or absent upstream costs at
  most ``deadline_s`` per pose. A newer pose flushes a held one at once.
- Every track is an obstacle, tentative and coasting ones included: a track the fusion keeps
  is something there, and the cost of swerving around a phantom is small next to hitting an
  object. Static edges are used whatever their seq, since static edges stay where they are in
  the world frame.
- Watchdog (wall clock, ``stale_periods`` × the scenario's ``sample_period_s``, 3 × 0.1 s
  by default):

  * *stale pose*: when no pose arrived for that long (counted from start until the first
    pose), a stop ``"watchdog: stale pose"`` is published once per sample period. It belongs
    to no sample, so its seq is -1: a lockstep simulator takes only the command of the seq
    it is waiting for and cannot mistake the stop for a planned answer, while a real-time
    consumer applies the latest command whatever its seq.
  * *stale tracks*: when a pose is planned and the newest tracks arrived that long ago (or,
    before any tracks arrived, the node started that long ago: a grace of the same length
    for the pipeline to come up), the answer for that pose's seq is a stop
    ``"watchdog: stale tracks"``: without fusion the robot is blind to what moves.
- A pose whose seq is lower than the last planned one starts a new run only when the source
  announced one (its liveliness token came back, ``Node.watch_source``): features and tracks
  of a higher seq (the old run) are forgotten. Unannounced, such a pose is late: counted
  (``late_poses``) and ignored. A pose, features or tracks more than ``SEQ_WINDOW`` beyond the
  last planned seq is rejected (reason ``ahead``), never adopted; before the first pose,
  beyond the seq the source will publish next when the controller joined
  (``Node.stream_start_seq``), announced or not.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from protocol import Features, Pose, Tracks, VelocityCommand, keys
from services.controller.core import (
    Command,
    ControllerConfig,
    DynamicHold,
    ObstacleTrack,
    config_for_robot,
    plan,
)
from services.convert import features_to_segments, pose_to_estimate
from services.params import add_set_argument, apply_or_exit, override_with_node, published
from services.runtime import (
    SEQ_WINDOW,
    Node,
    NodeConfig,
    Outlet,
    add_node_arguments,
    node_config_from_args,
    setup_logging,
)
from sim.scenario import ScenarioError, load_scenario

SERVICE = "controller"
WATCHDOG_SEQ = -1
"""The seq of a stale-pose stop, which answers no sample (see the module docstring)."""


@dataclass(frozen=True)
class ControllerNodeConfig:
    """Timing of the controller node (dynobs' choices; the paper gives no controller)."""

    sample_period_s: float = 0.1
    """Wall-clock seconds per sample (design §3 default; the node takes the scenario's)."""
    stale_periods: float = 3.0
    """Pose or tracks older than this many sample periods stop the robot (issue #6)."""
    deadline_s: float = 0.05
    """How long a pose waits for the features and tracks of its seq: half a sample period."""

    def __post_init__(self) -> None:
        for name in ("sample_period_s", "stale_periods", "deadline_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be a finite number > 0, got {value}")

    @property
    def stale_after_s(self) -> float:
        return self.stale_periods * self.sample_period_s


class Watchdog:
    """Ages of the pose and track streams against the wall clock; the clock is passed in."""

    def __init__(self, stale_after_s: float, started_at: float) -> None:
        if not stale_after_s > 0:
            raise ValueError(f"stale_after_s: must be > 0, got {stale_after_s}")
        self.stale_after_s = stale_after_s
        self.started_at = started_at
        self.pose_at: float | None = None
        self.tracks_at: float | None = None

    def saw_pose(self, now: float) -> None:
        self.pose_at = now

    def saw_tracks(self, now: float) -> None:
        self.tracks_at = now

    def pose_stale(self, now: float) -> bool:
        return now - (self.pose_at if self.pose_at is not None else self.started_at) > (
            self.stale_after_s
        )

    def tracks_stale(self, now: float) -> bool:
        """Before the first tracks, the time since start is their age (the start-up grace)."""
        return now - (self.tracks_at if self.tracks_at is not None else self.started_at) > (
            self.stale_after_s
        )


def obstacles(msg: Tracks | None, hold: DynamicHold) -> list[ObstacleTrack]:
    """Every fused track as the planner sees it (`hold` remembers which were dynamic);
    ``treat_all_static`` is the planner's own."""
    if msg is None:
        return []
    return hold.obstacles(msg.seq, msg.tracks)


def command_message(cmd: Command, robot: str, seq: int, stamp: float) -> VelocityCommand:
    return VelocityCommand(robot=robot, seq=seq, stamp=stamp, speed=float(cmd.speed),
                           omega_rad=float(cmd.omega_rad), reason=cmd.reason)


class _State:
    """What the loop knows between messages."""

    def __init__(self) -> None:
        self.held: Pose | None = None
        self.held_at = 0.0
        self.features: Features | None = None
        self.tracks: Tracks | None = None
        self.last_planned: int | None = None
        self.start_seq = 0
        """Where the seq window starts before the first pose (``Node.stream_start_seq``)."""
        self.counts = {"planned": 0, "stale_pose": 0, "stale_tracks": 0, "by_deadline": 0,
                       "new_runs": 0}
        self.last_reason = ""
        self.announced = False
        """The source announced a new run (set on a Zenoh thread; one flag)."""
        self.late_poses = 0
        self.compute_cpu_s = 0.0
        """This thread's CPU seconds planning (status ``compute_cpu_s``)."""

    def inputs_of_held_seq_here(self) -> bool:
        assert self.held is not None
        seq = self.held.seq
        return all(m is not None and m.seq >= seq for m in (self.features, self.tracks))

    def new_run(self, seq: int) -> None:
        if self.features is not None and self.features.seq > seq:
            self.features = None
        if self.tracks is not None and self.tracks.seq > seq:
            self.tracks = None
        self.counts["new_runs"] += 1


def run(
    goal: tuple[float, float],
    controller_config: ControllerConfig,
    node_config: ControllerNodeConfig,
    conf: NodeConfig,
) -> int:
    settings = published(controller_config, node_config, goal=goal)
    with Node(SERVICE, conf, config=settings) as node:
        robot = conf.robot
        node.subscribe(keys.pose(robot), Pose)
        node.subscribe(keys.features(robot), Features)
        node.subscribe(keys.tracks(robot), Tracks)
        out = node.publisher(keys.cmd_vel(robot))
        st = _State()

        def on_restart() -> None:
            st.announced = True

        node.watch_source(on_restart)
        st.start_seq = node.stream_start_seq()  # the window before the first pose
        node.add_status(lambda: {
            "last_planned_seq": st.last_planned, "last_reason": st.last_reason,
            "commands": st.counts["planned"], "watchdog_pose": st.counts["stale_pose"],
            "watchdog_tracks": st.counts["stale_tracks"],
            "planned_by_deadline": st.counts["by_deadline"],
            "new_runs": st.counts["new_runs"], "late_poses": st.late_poses,
            "compute_cpu_s": round(st.compute_cpu_s, 6)})
        node.announce()
        _loop(node, out, goal, controller_config, node_config, st)
    return 0


def _loop(
    node: Node,
    out: Outlet,
    goal: tuple[float, float],
    cfg: ControllerConfig,
    ncfg: ControllerNodeConfig,
    st: _State,
) -> None:
    robot = node.robot
    period_s = ncfg.sample_period_s
    dog = Watchdog(ncfg.stale_after_s, time.monotonic())
    hold = DynamicHold(cfg.dynamic_hold_samples)
    last_stop_at = -math.inf

    def answer(pose: Pose, now: float) -> None:
        if dog.tracks_stale(now):
            cmd = Command(0.0, 0.0, "watchdog: stale tracks")
            st.counts["stale_tracks"] += 1
        else:
            segments = features_to_segments(st.features) if st.features is not None else ()
            cpu_started = time.thread_time()
            cmd = plan(pose_to_estimate(pose), goal, segments, obstacles(st.tracks, hold), cfg)
            st.compute_cpu_s += time.thread_time() - cpu_started
            st.counts["planned"] += 1
        out.put(command_message(cmd, robot, pose.seq, time.time()))
        st.last_planned = pose.seq
        st.last_reason = cmd.reason

    while node.running:
        now = time.monotonic()
        # Wake for the next stale-pose stop only when one can be due: the pose goes stale at
        # pose_at + stale_after_s, and stops repeat once per period (not a 1 ms poll).
        pose_seen = dog.pose_at if dog.pose_at is not None else dog.started_at
        stop_due = max(pose_seen + dog.stale_after_s, last_stop_at + period_s)
        waits = [0.2, stop_due - now]
        if st.held is not None:
            waits.append(st.held_at + ncfg.deadline_s - now)
        # receive() with a zero timeout returns without reading, hence the floor.
        got = node.receive(timeout_s=max(0.001, min(waits)))
        now = time.monotonic()
        if got is not None:
            msg = got.msg
            newest = st.last_planned if st.held is None else st.held.seq
            # Before the first pose the window starts where the stream was on joining, and an
            # announcement (the source's first token) opens nothing.
            ref = st.start_seq if newest is None else newest
            if msg.seq > ref + SEQ_WINDOW and (newest is None or not st.announced):
                node.reject(got.key, "ahead", f"seq {msg.seq} on {got.key} is over "
                            f"{SEQ_WINDOW} beyond {ref}: ignored")
                msg = None
            if isinstance(msg, Pose):
                if newest is None:
                    st.announced = False  # the first token: nothing to reset
                elif msg.seq > newest + SEQ_WINDOW:
                    st.announced = False  # a rejoin after the announcement
                    st.new_run(msg.seq)
                if st.last_planned is not None and msg.seq <= st.last_planned:
                    if not st.announced:
                        st.late_poses += 1
                        msg = None
                    else:
                        st.announced = False
                        st.new_run(msg.seq)
            if isinstance(msg, Pose):
                dog.saw_pose(now)
                if st.held is not None:
                    answer(st.held, now)  # superseded: answer it with what is there
                st.held, st.held_at = msg, now
            elif isinstance(msg, Tracks):
                dog.saw_tracks(now)
                st.tracks = msg
            elif isinstance(msg, Features):
                st.features = msg
        if st.held is not None:
            if st.inputs_of_held_seq_here():
                answer(st.held, now)
                st.held = None
            elif now - st.held_at >= ncfg.deadline_s:
                st.counts["by_deadline"] += 1
                answer(st.held, now)
                st.held = None
        if dog.pose_stale(now) and now - last_stop_at >= period_s:
            out.put(command_message(Command(0.0, 0.0, "watchdog: stale pose"), robot,
                                    WATCHDOG_SEQ, time.time()))
            st.counts["stale_pose"] += 1
            st.last_reason = "watchdog: stale pose"
            last_stop_at = now


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.controller.node",
                                     description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_node_arguments(parser)
    parser.add_argument("--scenario", required=True, type=Path,
                        help="scenario TOML: the goal, the robot's limits, the sample period")
    parser.add_argument("--treat-all-static", action="store_true",
                        help="predict every track as standing still (what classification "
                             "buys; = --set treat_all_static=true)")
    parser.add_argument("--deadline-s", type=float, default=None,
                        help="how long a pose waits for its seq's features and tracks "
                             f"(default {ControllerNodeConfig.deadline_s}; "
                             "= --set node.deadline_s=S)")
    add_set_argument(parser, "ControllerConfig (after the scenario's robot limits), or "
                             "node.FIELD of ControllerNodeConfig")
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    try:
        scenario = load_scenario(args.scenario)
    except (OSError, ScenarioError) as exc:
        parser.error(f"--scenario: {exc}")
    robot = scenario.robot
    if robot.goal is None:
        parser.error(f"--scenario {args.scenario}: scenario {scenario.name!r} is scripted "
                     "([robot] script) and has no [robot] goal to drive to")
    try:
        controller_config = config_for_robot(robot)
        node_config = ControllerNodeConfig(sample_period_s=scenario.sample_period_s)
    except ValueError as exc:
        parser.error(str(exc))
    aliases = [*(["treat_all_static=true"] if args.treat_all_static else []),
               *([] if args.deadline_s is None else [f"node.deadline_s={args.deadline_s!r}"])]
    controller_config, node_config = apply_or_exit(
        parser, override_with_node, controller_config, node_config, [*aliases, *args.set])
    goal = (float(robot.goal[0]), float(robot.goal[1]))
    return run(goal, controller_config, node_config, node_config_from_args(args))


if __name__ == "__main__":
    raise SystemExit(main())
