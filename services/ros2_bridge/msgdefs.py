"""The ROS 2 types dynobs speaks, in one ``rosbags`` type store.

The store is ``rosbags``' own for a ROS 2 distribution (default Jazzy, the LTS rmw_zenoh is
a tier-1 middleware of), with ``costmap_converter_msgs`` registered from the ``.msg`` text of
its ``ros2`` branch (rst-tu-dortmund/costmap_converter, costmap_converter_msgs 0.1.2): the
obstacle array teb_local_planner reads, with each obstacle's velocity (docs/ros2.md says why
this one). CDR (de)serialisation, the ``ros2msg`` definitions written into bags and the
RIHS01 type hashes in rmw_zenoh's key expressions all come from this store, never by hand.
"""

from __future__ import annotations

from functools import cache
from typing import Any

DISTROS = ("humble", "jazzy", "kilted")
"""The ROS 2 distributions whose message definitions dynobs can write."""
DEFAULT_DISTRO = "jazzy"

LASER_SCAN = "sensor_msgs/msg/LaserScan"
ODOMETRY = "nav_msgs/msg/Odometry"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
MARKER = "visualization_msgs/msg/Marker"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
OBSTACLE_ARRAY = "costmap_converter_msgs/msg/ObstacleArrayMsg"
OBSTACLE = "costmap_converter_msgs/msg/ObstacleMsg"

OBSTACLE_MSG = """\
# Special types:
# Polygon with 1 vertex: Point obstacle (you might also specify a non-zero value for radius)
# Polygon with 2 vertices: Line obstacle
# Polygon with more than 2 vertices: First and last points are assumed to be connected

std_msgs/Header header

# Obstacle footprint (polygon descriptions)
geometry_msgs/Polygon polygon

# Specify the radius for circular/point obstacles
float64 radius

# Obstacle ID
# Specify IDs in order to provide (temporal) relationships
# between obstacles among multiple messages.
int64 id

# Individual orientation (centroid)
geometry_msgs/Quaternion orientation

# Individual velocities (centroid)
geometry_msgs/TwistWithCovariance velocities
"""
"""costmap_converter_msgs/msg/ObstacleMsg.msg as upstream has it."""

OBSTACLE_ARRAY_MSG = """\
# Message that contains a list of polygon shaped obstacles.
# Special types:
# Polygon with 1 vertex: Point obstacle
# Polygon with 2 vertices: Line obstacle
# Polygon with more than 2 vertices: First and last points are assumed to be connected

std_msgs/Header header

costmap_converter_msgs/ObstacleMsg[] obstacles
"""
"""costmap_converter_msgs/msg/ObstacleArrayMsg.msg as upstream has it."""


@cache
def typestore(distro: str = DEFAULT_DISTRO) -> Any:
    """The ``rosbags`` type store of `distro` with costmap_converter_msgs registered."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    if distro not in DISTROS:
        raise ValueError(f"ROS 2 distribution {distro!r}: one of {', '.join(DISTROS)}")
    store = get_typestore(Stores[f"ROS2_{distro.upper()}"])
    types = {}
    types.update(get_types_from_msg(OBSTACLE_MSG, OBSTACLE))
    types.update(get_types_from_msg(OBSTACLE_ARRAY_MSG, OBSTACLE_ARRAY))
    store.register(types)
    return store


def serialize(msg: Any, distro: str = DEFAULT_DISTRO) -> bytes:
    """`msg` (a type-store message) as CDR, encapsulation header included."""
    return bytes(typestore(distro).serialize_cdr(msg, msg.__msgtype__))


def deserialize(data: bytes, msgtype: str, distro: str = DEFAULT_DISTRO) -> Any:
    """CDR bytes as a type-store message of `msgtype`."""
    return typestore(distro).deserialize_cdr(data, msgtype)


@cache
def type_hash(msgtype: str, distro: str = DEFAULT_DISTRO) -> str:
    """The ``RIHS01_<sha256>`` hash of `msgtype` (REP 2011), as rosidl computes it."""
    return str(typestore(distro).hash_rihs01(msgtype))


def dds_type_name(msgtype: str) -> str:
    """``pkg/msg/Name`` as rmw_zenoh names it in key expressions: ``pkg::msg::dds_::Name_``."""
    pkg, kind, name = msgtype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def make(msgtype: str, distro: str = DEFAULT_DISTRO, /, **fields: Any) -> Any:
    """A message of `msgtype` from the store."""
    return typestore(distro).types[msgtype](**fields)
