"""The ROS 2 bridge (service ``ros2``): dynobs's outputs as ROS 2 topics over rmw_zenoh, and a
ROS 2 robot's LaserScan and Odometry as dynobs's inputs.

``python -m services.ros2_bridge.node [--robot R] [--domain N] [--scan-topic /scan]
[--odom-topic /odom] [--inputs]`` (also ``dynobs ros2 bridge``, and ``dynobs run --with
ros2``) joins the dynobs network like every node and speaks rmw_zenoh on the same Zenoh
network (or on ``--ros-connect ENDPOINT``, a ROS 2 router such as ``ros2 run rmw_zenoh_cpp
rmw_zenohd``). Formats: :mod:`services.ros2_bridge.rmw_zenoh`; conversions:
:mod:`services.ros2_bridge.to_ros`, :mod:`services.ros2_bridge.from_ros`.

Outputs (a publisher each, declared with its first message, with its liveliness token): the
pose estimate as ``nav_msgs/Odometry`` on ``/dynobs/odom``, each method's report as
``visualization_msgs/MarkerArray`` on ``/dynobs/{method}/markers``, the fused tracks as a
``MarkerArray`` on ``/dynobs/tracks/markers`` and as ``costmap_converter_msgs/ObstacleArrayMsg``
on ``/dynobs/obstacles``; when dynobs is the robot (a simulated run, no ``--inputs``) also the
scan as ``sensor_msgs/LaserScan`` on the scan topic and ``odom`` -> ``base_link`` on ``/tf``.

Inputs (``--inputs``, a live robot): the robot's LaserScan and Odometry topics are subscribed
on rmw_zenoh's keys (any type hash, so that another distribution's definitions still arrive),
with the subscriptions' liveliness tokens; each scan becomes ``sim/scan`` and ``sim/odom`` of
the same seq, so the odometry service (started at ``--start 0,0,0``), the features, the
classifiers and fusion run on the robot; every output of a seq carries that scan's header
stamp. Outputs are then put back into the robot's ``odom``
frame (its pose at the first scan is dynobs's origin), and neither ``/scan`` nor ``/tf`` is
published (the robot has its own).

The node token ``NN`` is declared first, then each entity's; ``alive/ros2`` once every dynobs
subscription exists. A message that does not decode (either side) is counted and skipped.
Status: per-topic counts of ROS messages published and received (``ros_published``,
``ros_received``, ``ros_rejected``). Exit status 0 on SIGINT/SIGTERM, 1 when the network
cannot be reached, 2 for a bad command line.
"""

from __future__ import annotations

import argparse
import logging
import queue
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import msgspec
import numpy as np

from protocol import ObjectReport, Pose, ReportedObject, Scan, Track, Tracks, keys
from protocol.units import DEFAULT_PX_PER_M, DEFAULT_SAMPLE_PERIOD_S, Units
from services.params import add_set_argument, apply_or_exit, override, published
from services.ros2_bridge import msgdefs, rmw_zenoh
from services.ros2_bridge.from_ros import RosInput
from services.ros2_bridge.to_ros import RosConverter, Topics
from services.runtime import (
    Node,
    NodeConfig,
    add_node_arguments,
    node_config_from_args,
    setup_logging,
)

log = logging.getLogger("dynobs.ros2")

SERVICE = "ros2"
STAMPS_KEPT = 256
"""Seqs whose input stamps are remembered (outputs come back within a few samples)."""


@dataclass(frozen=True)
class BridgeConfig:
    """The bridge's settings (``--set FIELD=VALUE``)."""

    domain: int = 0
    """ROS_DOMAIN_ID: the first chunk of every rmw_zenoh key."""
    scan_topic: str = "/scan"
    """The robot's ``sensor_msgs/LaserScan`` (input with `inputs`, else the output)."""
    odom_topic: str = "/odom"
    """The robot's ``nav_msgs/Odometry`` (input with `inputs`)."""
    inputs: bool = False
    """Read the robot's scan and odometry and publish them as ``sim/scan``, ``sim/odom``."""
    px_per_m: float = DEFAULT_PX_PER_M
    """The robot's scale (protocol.units)."""
    sample_period_s: float = DEFAULT_SAMPLE_PERIOD_S
    """Seconds per sample: converts px/sample and rad/sample to SI."""
    distro: str = msgdefs.DEFAULT_DISTRO
    """Whose message definitions (and type hashes): humble, jazzy or kilted."""
    node_name: str = "dynobs_bridge"
    namespace: str = "/"
    prefix: str = "/dynobs"
    """Where the outputs' topics live (``/dynobs/odom`` ...)."""
    depth: int = rmw_zenoh.DEFAULT_DEPTH
    """Keep-last depth announced in the QoS of every entity."""

    def __post_init__(self) -> None:
        if not 0 <= self.domain <= 232:
            raise ValueError(f"domain: a ROS domain id is 0..232, got {self.domain}")
        for name in ("scan_topic", "odom_topic", "prefix"):
            rmw_zenoh.check_topic(getattr(self, name))
        if self.namespace != "/":
            rmw_zenoh.check_topic(self.namespace)
        if self.distro not in msgdefs.DISTROS:
            raise ValueError(f"distro: one of {', '.join(msgdefs.DISTROS)}, got {self.distro!r}")
        if not self.node_name.isidentifier():
            raise ValueError(f"node_name: letters, digits and '_', got {self.node_name!r}")
        if self.depth < 1:
            raise ValueError(f"depth: must be >= 1, got {self.depth}")
        Units(self.px_per_m, self.sample_period_s)

    @property
    def units(self) -> Units:
        return Units(self.px_per_m, self.sample_period_s)


class RosPublisher:
    """One ROS 2 publisher on rmw_zenoh: the data key, the liveliness token, the attachment."""

    def __init__(self, session: Any, who: rmw_zenoh.NodeIdentity, entity_id: int, topic: str,
                 msgtype: str, config: BridgeConfig) -> None:
        import zenoh

        type_name = msgdefs.dds_type_name(msgtype)
        type_hash = msgdefs.type_hash(msgtype, config.distro)
        self.topic = topic
        self.key = rmw_zenoh.topic_key(config.domain, topic, type_name, type_hash)
        self.token_key = who.entity_token(entity_id, rmw_zenoh.PUBLISHER_KIND, topic,
                                          type_name, type_hash, rmw_zenoh.qos_string(config.depth))
        self.gid = rmw_zenoh.gid_of(self.token_key)
        self.distro = config.distro
        self._pub = session.declare_publisher(self.key,
                                              congestion_control=zenoh.CongestionControl.BLOCK)
        self._token = session.liveliness().declare_token(self.token_key)
        self.sequence = 1

    def put(self, ros_msg: Any) -> None:
        payload = msgdefs.serialize(ros_msg, self.distro)
        self._pub.put(payload, attachment=rmw_zenoh.attachment(self.sequence, time.time_ns(),
                                                              self.gid))
        self.sequence += 1

    def close(self) -> None:
        for handle in (self._token, self._pub):
            try:
                handle.undeclare()
            except Exception as err:  # the session may be closing; best-effort
                log.debug("undeclare failed: %s", err)


class Bridge:
    """The ROS side of the node: publishers made on first use, input subscriptions."""

    def __init__(self, node: Node, session: Any, config: BridgeConfig) -> None:
        self.node = node
        self.session = session
        self.config = config
        self.who = rmw_zenoh.NodeIdentity(config.domain, str(session.zid()),
                                          name=config.node_name, namespace=config.namespace)
        self.converter = RosConverter(config.units, config.distro)
        self.topics = Topics(scan=config.scan_topic, prefix=config.prefix)
        self._declared: list[Any] = [session.liveliness().declare_token(self.who.node_token())]
        self._publishers: dict[str, RosPublisher] = {}
        self._next_id = 1
        self.stamps: dict[int, float] = {}
        """With `inputs`: the robot's scan stamp of each recent seq."""
        self.inbox: queue.SimpleQueue[tuple[str, str, bytes]] = queue.SimpleQueue()
        self.counts: dict[str, dict[str, int]] = {"ros_published": {}, "ros_received": {},
                                                  "ros_rejected": {}}

    def warm_up(self) -> None:
        """Build the type store, the type hashes and ``rosbags``' serialisers of every output
        now, so that the first sample is not late (the bridge is outside lockstep)."""
        robot = self.node.robot
        cov = ((1.0, 0.0, 0.0, 0.0), (0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 1.0, 0.0),
               (0.0, 0.0, 0.0, 1.0))
        samples = [
            Scan(robot=robot, seq=0, stamp=0.0, ranges=np.ones(3),
                 bearings_rad=np.array([-0.1, 0.0, 0.1])),
            Pose(robot=robot, seq=0, stamp=0.0),
            ObjectReport(robot=robot, seq=0, stamp=0.0, method="warm-up", objects=(
                ReportedObject(center=(0.0, 0.0), label="dynamic", confidence=1.0,
                               endpoints=((0.0, 0.0), (1.0, 1.0))),)),
            Tracks(robot=robot, seq=0, stamp=0.0, tracks=(Track(
                id=0, label="dynamic", confidence=1.0, votes={}, position=(0.0, 0.0),
                velocity=(1.0, 0.0), covariance=cov, state="confirmed"),)),
        ]
        for sample in samples:
            for _topic, ros_msg in self.converter.outputs(sample, self.topics):
                msgdefs.type_hash(ros_msg.__msgtype__, self.config.distro)
                msgdefs.serialize(ros_msg, self.config.distro)
        for msgtype in (msgdefs.LASER_SCAN, msgdefs.ODOMETRY):
            msgdefs.type_hash(msgtype, self.config.distro)

    def _count(self, what: str, topic: str) -> None:
        table = self.counts[what]
        table[topic] = table.get(topic, 0) + 1

    def publish(self, msg: Any) -> None:
        """The ROS messages of one decoded dynobs message (stamped, with `inputs`, with the
        robot's scan of the same seq: tf lookups and message filters pair them)."""
        own_robot = not self.config.inputs
        stamp = self.stamps.get(msg.seq)
        if stamp is not None:
            msg = msgspec.structs.replace(msg, stamp=stamp)
        for topic, ros_msg in self.converter.outputs(msg, self.topics, scan=own_robot,
                                                     tf=own_robot):
            pub = self._publishers.get(topic)
            if pub is None:
                pub = RosPublisher(self.session, self.who, self._next_id, topic,
                                   ros_msg.__msgtype__, self.config)
                self._next_id += 1
                self._publishers[topic] = pub
                log.info("publishing %s on %s", topic, pub.key)
            pub.put(ros_msg)
            self._count("ros_published", topic)

    def subscribe_input(self, topic: str, msgtype: str) -> None:
        """rmw_zenoh's subscription to `topic` (any type hash) with its token."""
        type_name = msgdefs.dds_type_name(msgtype)
        expr = rmw_zenoh.topic_key(self.config.domain, topic, type_name, "*")
        token = self.who.entity_token(
            self._next_id, rmw_zenoh.SUBSCRIPTION_KIND, topic, type_name,
            msgdefs.type_hash(msgtype, self.config.distro), rmw_zenoh.qos_string(self.config.depth))
        self._next_id += 1

        def on_sample(sample: Any, topic: str = topic, msgtype: str = msgtype) -> None:
            self.inbox.put((topic, msgtype, sample.payload.to_bytes()))

        self._declared.append(self.session.declare_subscriber(expr, on_sample))
        self._declared.append(self.session.liveliness().declare_token(token))
        log.info("reading %s (%s) on %s", topic, msgtype, expr)

    def close(self) -> None:
        for pub in self._publishers.values():
            pub.close()
        for handle in reversed(self._declared):
            try:
                handle.undeclare()
            except Exception as err:  # best-effort, as Node does
                log.debug("undeclare failed: %s", err)


def _take_inputs(bridge: Bridge, ros_in: RosInput, scan_out: Any, odom_out: Any) -> None:
    """Every ROS input received so far; each scan whose pose is known becomes dynobs's scan
    and odometry of one seq."""
    while True:
        try:
            topic, msgtype, payload = bridge.inbox.get_nowait()
        except queue.Empty:
            break
        try:
            ros_msg = msgdefs.deserialize(payload, msgtype, bridge.config.distro)
            if msgtype == msgdefs.ODOMETRY:
                ros_in.on_odometry(ros_msg)
            else:
                ros_in.on_scan(ros_msg)
        except Exception as exc:  # a bad message from the robot must not stop the bridge
            bridge._count("ros_rejected", topic)
            bridge.node.record_error(f"{topic}: {type(exc).__name__}: {exc}", key=f"ros:{topic}")
            continue
        bridge._count("ros_received", topic)
    ready, errors = ros_in.ready()
    for error in errors:  # an unusable scan: dropped, the rest goes on
        bridge._count("ros_rejected", bridge.config.scan_topic)
        bridge.node.record_error(f"{bridge.config.scan_topic}: {error}", key="ros:scan")
    for scan, odom in ready:
        if ros_in.origin is not None:
            bridge.converter.origin = ros_in.origin
        if scan.seq == 0 and not ros_in.odometry_seen:
            log.warning("no %s: the robot is taken as stationary", bridge.config.odom_topic)
        bridge.stamps[scan.seq] = scan.stamp
        bridge.stamps.pop(scan.seq - STAMPS_KEPT, None)
        odom_out.put(odom)
        scan_out.put(scan)


def _publish(bridge: Bridge, got: Any) -> None:
    try:
        bridge.publish(got.msg)
    except ValueError as exc:  # e.g. a scan whose bearings a LaserScan cannot say
        bridge.node.record_error(f"{got.key}: {exc}", key=f"out:{got.key}")


def run(config: BridgeConfig, conf: NodeConfig, ros_connect: Sequence[str] = ()) -> int:
    from transport.session import client_session

    robot = conf.robot
    with Node(SERVICE, conf, config=published(config)) as node:
        session = client_session(list(ros_connect)) if ros_connect else node.session
        bridge = Bridge(node, session, config)
        try:
            scan_out = odom_out = None
            if config.inputs:
                scan_out, odom_out = node.publisher(keys.scan(robot)), node.publisher(
                    keys.odom(robot))
                bridge.subscribe_input(config.odom_topic, msgdefs.ODOMETRY)
                bridge.subscribe_input(config.scan_topic, msgdefs.LASER_SCAN)
            else:
                node.subscribe(keys.scan(robot), Scan)
            node.subscribe(keys.pose(robot), Pose)
            node.subscribe(keys.perception("*", robot), ObjectReport)
            node.subscribe(keys.tracks(robot), Tracks)
            bridge.warm_up()
            node.announce()
            ros_in = RosInput(robot, config.units)
            while node.running:
                got = node.receive(timeout_s=0.02 if config.inputs else 0.5)
                if got is not None:
                    _publish(bridge, got)
                if config.inputs:
                    _take_inputs(bridge, ros_in, scan_out, odom_out)
                node.set_status(**bridge.counts)
            # Stopped: what was received still goes out (the run's last samples).
            node.unsubscribe()
            for got in node.drain():
                _publish(bridge, got)
        finally:
            bridge.close()
            if session is not node.session:
                session.close()
    return 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The bridge's command line (also ``dynobs ros2 bridge``)."""
    add_node_arguments(parser)
    parser.add_argument("--domain", type=int, default=None,
                        help="ROS_DOMAIN_ID (default 0; = --set domain=N)")
    parser.add_argument("--scan-topic", default=None,
                        help="the robot's LaserScan topic (default /scan)")
    parser.add_argument("--odom-topic", default=None,
                        help="the robot's Odometry topic (default /odom)")
    parser.add_argument("--inputs", action="store_true",
                        help="a live ROS 2 robot: read its scan and odometry as dynobs's "
                             "sim/scan and sim/odom (= --set inputs=true)")
    parser.add_argument("--px-per-m", type=float, default=None,
                        help=f"the robot's scale (default {DEFAULT_PX_PER_M:g} px per metre)")
    parser.add_argument("--ros-connect", action="append", default=[], metavar="ENDPOINT",
                        help="speak rmw_zenoh on this router (e.g. rmw_zenohd's "
                             "tcp/127.0.0.1:7447) instead of on the dynobs network")
    add_set_argument(parser, "BridgeConfig")


def run_from_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    from transport.session import is_transport_error

    try:
        keys.robot_prefix(args.robot)
    except ValueError as exc:
        parser.error(f"--robot: {exc}")
    aliases = [f"{name}={value}" for name, value in (
        ("domain", args.domain), ("scan_topic", args.scan_topic),
        ("odom_topic", args.odom_topic), ("px_per_m", args.px_per_m),
        ("inputs", True if args.inputs else None)) if value is not None]
    config = apply_or_exit(parser, override, BridgeConfig(), [*aliases, *args.set])
    setup_logging(args.log_level)
    try:
        return run(config, node_config_from_args(args), args.ros_connect)
    except Exception as exc:
        if not is_transport_error(exc):
            raise
        log.error("%s", exc)
        return 1


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.ros2_bridge.node",
                                     description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    return run_from_args(parser, parser.parse_args(argv))


if __name__ == "__main__":
    from services.runtime import run_main

    run_main(main)
