"""dynobs messages as ROS 2 messages: SI units, REP 103 frames, the ``rosbags`` type store.

One :class:`RosConverter` per robot turns decoded dynobs messages (px, samples) into type-store
messages (metres, seconds, radians) that :func:`services.ros2_bridge.msgdefs.serialize` writes
as CDR. The bag writer (``dynobs record --ros2``, ``dynobs export``) and the bridge
(:mod:`services.ros2_bridge.node`) both use it, so a bag and the live topics carry the same
numbers. Conventions (docs/ros2.md):

- Frames: the world frame is ``odom`` (the pose estimate is integrated odometry, REP 105),
  the robot is ``base_link`` (x forward, y left, z up). :class:`Origin` places dynobs's world
  frame in ``odom`` (identity for a simulated run; the robot's pose at its first scan when the
  bridge reads a real robot, whose odometry service then starts at 0, 0, 0).
- ``Scan`` -> ``sensor_msgs/LaserScan`` in ``base_link``: ranges from the robot centre, i.e.
  dynobs's range from the sensor on the rim plus ``sensor_radius``, in metres; no echo stays
  ``+inf`` (REP 117); ``range_min`` is the rim, ``range_max`` the rim plus ``max_range``. A
  sonar's cone has no LaserScan field: it is the ``cone_rad`` of the msgpack recording.
- ``Pose`` -> ``nav_msgs/Odometry`` ``odom`` -> ``base_link``; the twist (in ``base_link``)
  is ``speed`` and ``omega_rad`` per second. The same pose is also the ``/tf`` transform.
- ``ObjectReport`` -> ``visualization_msgs/MarkerArray``: a ``DELETEALL`` of the method's
  namespace, then one marker per detection (red dynamic, blue static, the method's shape)
  and its edge as a line strip.
- ``Tracks`` -> ``MarkerArray`` (a translucent sphere per track, an arrow to where a dynamic
  track will be in 1 s, its id and state as text) and
  ``costmap_converter_msgs/ObstacleArrayMsg``: one point obstacle per track with radius
  :data:`OBSTACLE_RADIUS_PX`, its id, and its velocity (m/s, in ``odom``) with covariance;
  a track fusion labels static gets velocity 0 (the planner should not predict it moving:
  that is what the classification is for).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from protocol import Message, ObjectReport, Pose, Scan, Tracks
from protocol.units import Units, quaternion_z, stamp_parts
from services.ros2_bridge import msgdefs

WORLD_FRAME = "odom"
BASE_FRAME = "base_link"
DETECTION_SIZE_PX = 3.0
"""A detection marker's size (0.15 m at the default scale)."""
TRACK_SIZE_PX = 8.0
"""A track sphere's diameter (0.4 m at the default scale)."""
OBSTACLE_RADIUS_PX = 5.0
"""Radius of a track's point obstacle for a planner: the paper's robot radius (0.25 m at the
default scale), about a walking person's; dynobs tracks carry no size."""
ARROW_S = 1.0
"""A dynamic track's arrow ends where the track will be after this many seconds."""
MARKER_Z_M = 0.05
"""Markers float this high over the ground so the scan does not hide them."""

METHOD_SHAPES: dict[str, str] = {"sta": "SPHERE", "mba": "CUBE", "cba1": "CYLINDER",
                                 "cba2": "CUBE", "kf": "SPHERE"}
"""The marker type of each method's detections (any other: SPHERE); their topic tells apart
methods that share a shape."""
DYNAMIC_RGBA = (0.84, 0.15, 0.16, 1.0)
STATIC_RGBA = (0.12, 0.37, 0.75, 1.0)


@dataclass(frozen=True)
class Topics:
    """The ROS 2 topics of a robot's dynobs outputs (docs/ros2.md has the list)."""

    scan: str = "/scan"
    """``sensor_msgs/LaserScan``: the scan, when dynobs is its source (a simulated run)."""
    tf: str = "/tf"
    """``tf2_msgs/TFMessage``: ``odom`` -> ``base_link``, when dynobs is the pose's source."""
    odom: str = "/dynobs/odom"
    """``nav_msgs/Odometry``: dynobs's pose estimate."""
    prefix: str = "/dynobs"

    def markers(self, method: str) -> str:
        """``visualization_msgs/MarkerArray`` of one method, or of the fused tracks."""
        return f"{self.prefix}/{'tracks' if method == 'fused' else method}/markers"

    @property
    def obstacles(self) -> str:
        """``costmap_converter_msgs/ObstacleArrayMsg`` of the fused tracks."""
        return f"{self.prefix}/obstacles"


@dataclass(frozen=True)
class Origin:
    """dynobs's world frame in the ROS world frame: where its origin is (m) and how it is
    turned (rad)."""

    x_m: float = 0.0
    y_m: float = 0.0
    yaw_rad: float = 0.0

    def point(self, x_m: float, y_m: float) -> tuple[float, float]:
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return (self.x_m + c * x_m - s * y_m, self.y_m + s * x_m + c * y_m)

    def vector(self, x: float, y: float) -> tuple[float, float]:
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return (c * x - s * y, s * x + c * y)

    def rotation(self) -> np.ndarray:
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return np.array([[c, -s], [s, c]])


class RosConverter:
    """dynobs -> ROS 2 messages for one robot (module docstring)."""

    def __init__(self, units: Units | None = None, distro: str = msgdefs.DEFAULT_DISTRO,
                 origin: Origin | None = None, world_frame: str = WORLD_FRAME,
                 base_frame: str = BASE_FRAME) -> None:
        self.units = units if units is not None else Units()
        self.distro = distro
        self.origin = origin if origin is not None else Origin()
        self.world_frame = world_frame
        self.base_frame = base_frame
        self._t = msgdefs.typestore(distro).types

    # -- building blocks

    def header(self, stamp_s: float, frame: str) -> Any:
        sec, nanosec = stamp_parts(stamp_s)
        return self._t["std_msgs/msg/Header"](
            stamp=self._t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
            frame_id=frame)

    def _point(self, x: float, y: float, z: float = 0.0) -> Any:
        return self._t["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=float(z))

    def _vector(self, x: float, y: float, z: float = 0.0) -> Any:
        return self._t["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))

    def _quat(self, yaw_rad: float) -> Any:
        x, y, z, w = quaternion_z(yaw_rad)
        return self._t["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)

    def _pose(self, x: float, y: float, z: float = 0.0, yaw_rad: float = 0.0) -> Any:
        return self._t["geometry_msgs/msg/Pose"](position=self._point(x, y, z),
                                                 orientation=self._quat(yaw_rad))

    def _color(self, rgba: Sequence[float]) -> Any:
        r, g, b, a = rgba
        return self._t["std_msgs/msg/ColorRGBA"](r=r, g=g, b=b, a=a)

    def world_xy(self, x_px: float, y_px: float) -> tuple[float, float]:
        """A dynobs world position (px) in the ROS world frame (m)."""
        return self.origin.point(self.units.m(x_px), self.units.m(y_px))

    # -- messages

    def scan(self, msg: Scan) -> Any:
        """``sensor_msgs/LaserScan`` in ``base_link``; ValueError for bearings that are not
        evenly spaced (a LaserScan cannot say where its beams point otherwise)."""
        bearings = np.asarray(msg.bearings_rad, dtype=np.float64)
        n = bearings.size
        increment = float((bearings[-1] - bearings[0]) / (n - 1)) if n > 1 else 0.0
        if n > 2 and not np.allclose(np.diff(bearings), increment, atol=1e-6):
            raise ValueError(f"Scan seq {msg.seq}: bearings are not evenly spaced; a LaserScan "
                             "needs angle_min + i * angle_increment")
        radius = float(msg.sensor_radius)
        ranges = (np.asarray(msg.ranges, dtype=np.float64) + radius) / self.units.px_per_m
        u = self.units
        return self._t[msgdefs.LASER_SCAN](
            header=self.header(msg.stamp, self.base_frame),
            angle_min=float(bearings[0]) if n else 0.0,
            angle_max=float(bearings[-1]) if n else 0.0,
            angle_increment=increment, time_increment=0.0, scan_time=u.sample_period_s,
            range_min=u.m(radius), range_max=u.m(radius + float(msg.max_range)),
            ranges=ranges.astype(np.float32), intensities=np.zeros(0, dtype=np.float32))

    def robot_pose(self, msg: Pose) -> tuple[float, float, float]:
        """The robot's pose in the ROS world frame: x m, y m, yaw rad."""
        x, y = self.world_xy(msg.x, msg.y)
        return x, y, float(msg.theta_rad) + self.origin.yaw_rad

    def odometry(self, msg: Pose) -> Any:
        """``nav_msgs/Odometry`` from the pose estimate (covariances unknown: zeros)."""
        x, y, yaw = self.robot_pose(msg)
        t = self._t
        twist = t["geometry_msgs/msg/Twist"](
            linear=self._vector(self.units.m_per_s(msg.speed), 0.0),
            angular=self._vector(0.0, 0.0, self.units.rad_per_s(msg.omega_rad)))
        return t[msgdefs.ODOMETRY](
            header=self.header(msg.stamp, self.world_frame), child_frame_id=self.base_frame,
            pose=t["geometry_msgs/msg/PoseWithCovariance"](
                pose=self._pose(x, y, 0.0, yaw), covariance=np.zeros(36)),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](twist=twist,
                                                             covariance=np.zeros(36)))

    def tf(self, msg: Pose) -> Any:
        """``tf2_msgs/TFMessage``: ``odom`` -> ``base_link`` from the pose estimate."""
        x, y, yaw = self.robot_pose(msg)
        t = self._t
        return t[msgdefs.TF_MESSAGE](transforms=[t["geometry_msgs/msg/TransformStamped"](
            header=self.header(msg.stamp, self.world_frame), child_frame_id=self.base_frame,
            transform=t["geometry_msgs/msg/Transform"](translation=self._vector(x, y),
                                                        rotation=self._quat(yaw)))])

    def _marker(self, stamp_s: float, ns: str, mid: int, kind: str, **fields: Any) -> Any:
        t = self._t
        marker_cls = t[msgdefs.MARKER]
        base: dict[str, Any] = dict(
            header=self.header(stamp_s, self.world_frame), ns=ns, id=mid,
            type=getattr(marker_cls, kind), action=marker_cls.ADD, pose=self._pose(0, 0),
            scale=self._vector(1.0, 1.0, 1.0), color=self._color((1.0, 1.0, 1.0, 1.0)),
            lifetime=t["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
            frame_locked=False, points=[], colors=[], texture_resource="",
            texture=t["sensor_msgs/msg/CompressedImage"](
                header=self.header(0.0, ""), format="", data=np.zeros(0, dtype=np.uint8)),
            uv_coordinates=[], text="", mesh_resource="",
            mesh_file=t["visualization_msgs/msg/MeshFile"](filename="",
                                                           data=np.zeros(0, dtype=np.uint8)),
            mesh_use_embedded_materials=False)
        base.update(fields)
        fieldnames = marker_cls.__dataclass_fields__
        return marker_cls(**{k: v for k, v in base.items() if k in fieldnames})

    def _delete_all(self, stamp_s: float, ns: str) -> Any:
        marker_cls = self._t[msgdefs.MARKER]
        return self._marker(stamp_s, ns, 0, "ARROW", action=marker_cls.DELETEALL)

    def report_markers(self, msg: ObjectReport) -> Any:
        """One method's detections as a ``MarkerArray`` in namespace ``dynobs/{method}``."""
        ns = f"dynobs/{msg.method}"
        kind = METHOD_SHAPES.get(msg.method, "SPHERE")
        size = self.units.m(DETECTION_SIZE_PX)
        markers = [self._delete_all(msg.stamp, ns)]
        for i, obj in enumerate(msg.objects):
            rgba = DYNAMIC_RGBA if obj.label == "dynamic" else STATIC_RGBA
            x, y = self.world_xy(*obj.center)
            markers.append(self._marker(
                msg.stamp, ns, 2 * i + 1, kind, pose=self._pose(x, y, MARKER_Z_M),
                scale=self._vector(size, size, size), color=self._color(rgba)))
            if obj.endpoints is not None:
                ends = [self._point(*self.world_xy(*p), MARKER_Z_M) for p in obj.endpoints]
                markers.append(self._marker(
                    msg.stamp, ns, 2 * i + 2, "LINE_STRIP", points=ends,
                    scale=self._vector(size / 3.0, 0.0, 0.0), color=self._color(rgba)))
        return self._t[msgdefs.MARKER_ARRAY](markers=markers)

    def track_velocity(self, label: str, velocity: Sequence[float]) -> tuple[float, float]:
        """A track's velocity in the ROS world frame, m/s (0 for a static track)."""
        if label != "dynamic":
            return (0.0, 0.0)
        vx, vy = (self.units.m_per_s(v) for v in velocity)
        return self.origin.vector(vx, vy)

    def track_markers(self, msg: Tracks) -> Any:
        """The fused tracks as a ``MarkerArray`` in namespace ``dynobs/tracks``."""
        ns = "dynobs/tracks"
        size = self.units.m(TRACK_SIZE_PX)
        markers = [self._delete_all(msg.stamp, ns)]
        for track in msg.tracks:
            r, g, b, _ = DYNAMIC_RGBA if track.label == "dynamic" else STATIC_RGBA
            x, y = self.world_xy(*track.position)
            base_id = 3 * track.id
            markers.append(self._marker(
                msg.stamp, ns, base_id, "SPHERE", pose=self._pose(x, y, MARKER_Z_M),
                scale=self._vector(size, size, size), color=self._color((r, g, b, 0.4))))
            vx, vy = self.track_velocity(track.label, track.velocity)
            if math.hypot(vx, vy) > 1e-9:
                end = (x + vx * ARROW_S, y + vy * ARROW_S)
                markers.append(self._marker(
                    msg.stamp, ns, base_id + 1, "ARROW",
                    points=[self._point(x, y, MARKER_Z_M), self._point(*end, MARKER_Z_M)],
                    scale=self._vector(size / 8.0, size / 4.0, size / 4.0),
                    color=self._color((r, g, b, 1.0))))
            markers.append(self._marker(
                msg.stamp, ns, base_id + 2, "TEXT_VIEW_FACING",
                pose=self._pose(x, y, MARKER_Z_M + size), scale=self._vector(0, 0, size / 2),
                color=self._color((r, g, b, 1.0)), text=f"{track.id} {track.state}"))
        return self._t[msgdefs.MARKER_ARRAY](markers=markers)

    def obstacles(self, msg: Tracks) -> Any:
        """The fused tracks as a ``costmap_converter_msgs/ObstacleArrayMsg``."""
        t = self._t
        rot = self.origin.rotation()
        scale = (self.units.px_per_m * self.units.sample_period_s) ** 2
        out = []
        for track in msg.tracks:
            x, y = self.world_xy(*track.position)
            vx, vy = self.track_velocity(track.label, track.velocity)
            cov6 = np.zeros((6, 6))
            if track.label == "dynamic":
                cov = np.asarray(track.covariance, dtype=np.float64)[2:, 2:] / scale
                cov6[:2, :2] = rot @ cov @ rot.T
            yaw = math.atan2(vy, vx) if math.hypot(vx, vy) > 1e-9 else 0.0
            out.append(t[msgdefs.OBSTACLE](
                header=self.header(msg.stamp, self.world_frame),
                polygon=t["geometry_msgs/msg/Polygon"](
                    points=[t["geometry_msgs/msg/Point32"](x=x, y=y, z=0.0)]),
                radius=self.units.m(OBSTACLE_RADIUS_PX), id=int(track.id),
                orientation=self._quat(yaw),
                velocities=t["geometry_msgs/msg/TwistWithCovariance"](
                    twist=t["geometry_msgs/msg/Twist"](linear=self._vector(vx, vy),
                                                       angular=self._vector(0.0, 0.0)),
                    covariance=cov6.reshape(36))))
        return t[msgdefs.OBSTACLE_ARRAY](header=self.header(msg.stamp, self.world_frame),
                                         obstacles=out)

    def outputs(self, msg: Message, topics: Topics | None = None, scan: bool = True,
                tf: bool = True) -> list[tuple[str, Any]]:
        """``(topic, ROS message)`` for one decoded dynobs message: the scan (with `scan`),
        the pose as odometry and (with `tf`) as ``/tf``, each method's markers, the tracks'
        markers and obstacles; nothing for what ROS users do not get (points, features,
        truth, velocity commands)."""
        t = topics if topics is not None else Topics()
        if isinstance(msg, Scan):
            return [(t.scan, self.scan(msg))] if scan else []
        if isinstance(msg, Pose):
            return [(t.odom, self.odometry(msg)), *([(t.tf, self.tf(msg))] if tf else [])]
        if isinstance(msg, ObjectReport):
            return [(t.markers(msg.method), self.report_markers(msg))]
        if isinstance(msg, Tracks):
            return [(t.markers("fused"), self.track_markers(msg)),
                    (t.obstacles, self.obstacles(msg))]
        return []
