"""ROS 2 bags of dynobs runs, for ``dynobs record --ros2 OUT`` and ``dynobs export``
(:mod:`deploy.ros2_export`).

OUT is a rosbag2 bag (a folder with ``metadata.yaml`` and ``OUT.mcap``), written with the
``rosbags`` writer: MCAP storage, profile ``ros2``, one ``ros2msg`` schema per type (the
definitions of the ``rosbags`` type store, costmap_converter_msgs included), CDR messages,
rosbag2 format version 9. ``ros2 bag play OUT``, ``ros2 bag info OUT``, rviz2 (through a play)
and Foxglove (``OUT/OUT.mcap``) open it; so does ``rosbags`` without ROS.

What goes in (:meth:`services.ros2_bridge.to_ros.RosConverter.outputs`, docs/ros2.md): the scan
as ``sensor_msgs/LaserScan`` on ``/scan``, the pose estimate as ``nav_msgs/Odometry`` on
``/dynobs/odom`` and ``tf2_msgs/TFMessage`` on ``/tf``, each method's detections as
``visualization_msgs/MarkerArray`` on ``/dynobs/{method}/markers``, the fused tracks as a
``MarkerArray`` (with velocity arrows) on ``/dynobs/tracks/markers`` and as
``costmap_converter_msgs/ObstacleArrayMsg`` on ``/dynobs/obstacles``. Units are SI and frames
REP 103 (``odom``, ``base_link``), at the scale ``--px-per-m`` (default 20 px per metre) and
``--sample-period-s`` (default 0.1 s, a scenario's default). Each message's bag timestamp and
header stamp is the dynobs message's ``stamp`` (the recorder's receive time when it has none).
The custom data ``dynobs`` of ``metadata.yaml`` records the robot, the scale and the period.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from protocol import ProtocolError, decode, keys
from protocol.units import DEFAULT_PX_PER_M, DEFAULT_SAMPLE_PERIOD_S, Units

DISTRO_HELP = "ROS 2 distribution whose message definitions to write (default jazzy)"


class Ros2Bag:
    """A rosbag2 bag (MCAP storage) being written from raw dynobs payloads of one robot."""

    def __init__(self, path: Path, robot: str = keys.DEFAULT_ROBOT, units: Units | None = None,
                 distro: str | None = None) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer

        from services.ros2_bridge import msgdefs
        from services.ros2_bridge.to_ros import RosConverter

        self.path = Path(path)
        self.robot = robot
        self.units = units if units is not None else Units()
        self.distro = distro or msgdefs.DEFAULT_DISTRO
        self.converter = RosConverter(self.units, self.distro)
        self._store = msgdefs.typestore(self.distro)
        self._prefix = keys.robot_prefix(robot) + "/"
        self._writer: Any = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.set_custom_data("dynobs", json.dumps({
            "robot": robot, "px_per_m": self.units.px_per_m,
            "sample_period_s": self.units.sample_period_s, "distro": self.distro}))
        self._writer.open()
        self._connections: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        """Messages written per ROS topic."""
        self.skipped = 0
        """Payloads of the robot that did not decode or convert."""

    def write(self, key: str, payload: bytes, log_ns: int, publish_ns: int = 0) -> None:
        """The ROS messages of one raw payload (nothing for another robot's or a key ROS
        users do not get)."""
        from services.ros2_bridge import msgdefs

        if not key.startswith(self._prefix):
            return
        try:
            msg = decode(payload)
            outputs = self.converter.outputs(msg)
        except (ProtocolError, ValueError):
            self.skipped += 1
            return
        stamp_ns = round(msg.stamp * 1e9) if msg.stamp > 0 else int(log_ns)
        for topic, ros_msg in outputs:
            conn = self._connections.get(topic)
            if conn is None:
                conn = self._writer.add_connection(topic, ros_msg.__msgtype__,
                                                   typestore=self._store)
                self._connections[topic] = conn
                self.counts[topic] = 0
            self._writer.write(conn, stamp_ns, msgdefs.serialize(ros_msg, self.distro))
            self.counts[topic] += 1

    def close(self) -> None:
        """Write the summary and ``metadata.yaml``; idempotent."""
        if self._writer is not None:
            writer, self._writer = self._writer, None
            writer.close()


def check_out(path: Path) -> str | None:
    """Why a bag cannot be written at `path`, or None."""
    if path.exists():
        return f"{path} exists already (a rosbag2 bag is a new folder)"
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        return f"{path}: directory {parent} does not exist"
    return None


def add_ros2_arguments(p: argparse.ArgumentParser, required: bool = False) -> None:
    """``--ros2 OUT`` and the scale it is written at (``record`` and ``export``)."""
    from services.ros2_bridge.msgdefs import DEFAULT_DISTRO, DISTROS

    p.add_argument("--ros2", type=Path, default=None, required=required, metavar="OUT",
                   help="write a ROS 2 bag (rosbag2, MCAP storage, CDR, SI units) into the "
                        "new folder OUT")
    p.add_argument("--px-per-m", type=float, default=DEFAULT_PX_PER_M,
                   help=f"the robot's scale: px per metre (default {DEFAULT_PX_PER_M:g})")
    p.add_argument("--sample-period-s", type=float, default=DEFAULT_SAMPLE_PERIOD_S,
                   help=f"seconds per sample (default {DEFAULT_SAMPLE_PERIOD_S:g})")
    p.add_argument("--distro", choices=DISTROS, default=DEFAULT_DISTRO, help=DISTRO_HELP)


def open_bag(args: argparse.Namespace, robot: str) -> Ros2Bag | str | None:
    """The bag ``--ros2`` asks for, None without it, or why it cannot be written."""
    if args.ros2 is None:
        return None
    try:
        units = Units(px_per_m=args.px_per_m, sample_period_s=args.sample_period_s)
    except ValueError as exc:
        return str(exc)
    problem = check_out(Path(args.ros2))
    if problem is not None:
        return problem
    try:
        return Ros2Bag(Path(args.ros2), robot, units, args.distro)
    except Exception as exc:  # rosbags' WriterError, OSError: named, never a traceback
        return f"cannot write {args.ros2}: {exc}"


def bag_summary(bag: Ros2Bag) -> list[str]:
    total = sum(bag.counts.values())
    lines = [f"ROS 2 bag: {total} messages on {len(bag.counts)} topics written to {bag.path} "
             f"(rosbag2, MCAP storage, {bag.distro}, {bag.units.px_per_m:g} px/m)"]
    lines += [f"  {topic}: {n}" for topic, n in sorted(bag.counts.items())]
    if bag.skipped:
        lines.append(f"  skipped {bag.skipped} messages that do not decode or convert")
    return lines


