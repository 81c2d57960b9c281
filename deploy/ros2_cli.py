"""``dynobs ros2 ...``: ROS 2 from the command line (docs/ros2.md).

``dynobs ros2 bridge [--robot R] [--domain N] [--scan-topic /scan] [--odom-topic /odom]
[--inputs]`` runs the bridge service (:mod:`services.ros2_bridge.node`) in this process:
dynobs's outputs as ROS 2 topics over rmw_zenoh and, with ``--inputs``, a ROS 2 robot's scan
and odometry as dynobs's inputs. ``dynobs run --with ros2`` starts the same service beside a
simulated run; ``dynobs record --ros2`` and ``dynobs export --ros2`` write ROS 2 bags.
"""

from __future__ import annotations

import argparse
from typing import Any

HELP = "ROS 2: the bridge over rmw_zenoh (dynobs ros2 bridge)"


def add_parser(subparsers: Any) -> None:
    from services.ros2_bridge import node

    p = subparsers.add_parser("ros2", help=HELP, description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="ros2_command", metavar="COMMAND", required=True)
    bridge = sub.add_parser("bridge", help="dynobs's outputs as ROS 2 topics over rmw_zenoh; "
                                           "with --inputs, a ROS 2 robot as dynobs's inputs",
                            description=node.__doc__,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    node.add_arguments(bridge)
    bridge.set_defaults(func=lambda args: node.run_from_args(bridge, args))
