"""Foxglove's LaserScan and FrameTransforms of dynobs messages, in metres (no Zenoh here).

The scan is in frame ``base_link`` (x forward, y left): ranges from the robot centre, i.e.
the range from the sensor on the rim plus ``sensor_radius``, start and end angle the first and
last bearing (a dynobs scan's beams are evenly spaced). The pose is the transform ``world`` ->
``base_link``. ``world`` is design §3's world frame (x right, y up: REP 103's x east, y north).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from protocol import Pose, Scan
from protocol.units import Units, quaternion_z

WORLD_FRAME = "world"
BASE_FRAME = "base_link"


def tf_topic(key: str) -> str:
    """``/dynobs/{robot}/tf`` for any key ``dynobs/{robot}/...`` of that robot."""
    return "/" + "/".join(key.lstrip("/").split("/")[:2]) + "/tf"


def timestamp(stamp_s: float) -> Any:
    """A Foxglove Timestamp of seconds (0 for what is not a positive finite time)."""
    from foxglove.messages import Timestamp

    stamp_s = stamp_s if math.isfinite(stamp_s) and stamp_s > 0.0 else 0.0
    sec = int(stamp_s)
    return Timestamp(sec, min(int((stamp_s - sec) * 1e9), 999_999_999))


def laser_scan(msg: Scan, units: Units) -> Any:
    """``foxglove.LaserScan`` of `msg` in ``base_link``, metres."""
    from foxglove.messages import LaserScan, Quaternion, Vector3
    from foxglove.messages import Pose as FgPose

    bearings = np.asarray(msg.bearings_rad, dtype=np.float64)
    ranges = (np.asarray(msg.ranges, dtype=np.float64) + msg.sensor_radius) / units.px_per_m
    return LaserScan(
        timestamp=timestamp(msg.stamp), frame_id=BASE_FRAME,
        pose=FgPose(position=Vector3(x=0.0, y=0.0, z=0.0),
                    orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
        start_angle=float(bearings[0]) if bearings.size else 0.0,
        end_angle=float(bearings[-1]) if bearings.size else 0.0,
        ranges=[float(r) for r in ranges], intensities=[])


def transforms(msg: Pose, units: Units) -> Any:
    """``foxglove.FrameTransforms``: ``world`` -> ``base_link`` at the estimated pose."""
    from foxglove.messages import FrameTransform, FrameTransforms, Quaternion, Vector3

    qx, qy, qz, qw = quaternion_z(msg.theta_rad)
    return FrameTransforms(transforms=[FrameTransform(
        timestamp=timestamp(msg.stamp), parent_frame_id=WORLD_FRAME, child_frame_id=BASE_FRAME,
        translation=Vector3(x=units.m(msg.x), y=units.m(msg.y), z=0.0),
        rotation=Quaternion(x=qx, y=qy, z=qz, w=qw))])
