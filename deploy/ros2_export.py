"""``dynobs export RUN.mcap --ros2 OUT``: a recording (``dynobs record``, ``run --record``) as a
ROS 2 bag, the same bag ``dynobs record --ros2 OUT`` writes live (:mod:`deploy.ros2_bag` says
what is in it: rosbag2 with MCAP storage, profile ``ros2``, ``ros2msg`` schemas, CDR, SI units
and REP 103 frames; the topics are listed in docs/ros2.md).

Exit status 2 names what is wrong: a recording that cannot be read, an OUT that exists, a bad
scale or robot id.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from deploy.ros2_bag import Ros2Bag, add_ros2_arguments, bag_summary, open_bag
from protocol import keys


def export(args: argparse.Namespace) -> int:
    from deploy.record import RecordingError, read_recording

    try:
        keys.robot_prefix(args.robot)
    except ValueError as exc:
        print(f"dynobs export: --robot: {exc}", file=sys.stderr)
        return 2
    try:
        messages = read_recording(Path(args.recording))
        first = next(messages, None)
    except RecordingError as exc:
        print(f"dynobs export: {exc}", file=sys.stderr)
        return 2
    bag = open_bag(args, args.robot)
    if not isinstance(bag, Ros2Bag):
        print(f"dynobs export: --ros2: {bag}", file=sys.stderr)
        return 2
    try:
        if first is not None:
            bag.write(first.key, first.payload, first.log_ns, first.publish_ns)
        for m in messages:
            bag.write(m.key, m.payload, m.log_ns, m.publish_ns)
    except RecordingError as exc:
        print(f"dynobs export: {exc}", file=sys.stderr)
        return 2
    finally:
        bag.close()
    for line in bag_summary(bag):
        print(line, file=sys.stderr)
    return 0


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("export", help="convert a recording (MCAP) into a ROS 2 bag",
                              description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("recording", type=Path, metavar="RUN.mcap")
    p.add_argument("--robot", default=keys.DEFAULT_ROBOT,
                   help="the robot whose messages to convert (default r1)")
    add_ros2_arguments(p, required=True)
    p.set_defaults(func=export)
