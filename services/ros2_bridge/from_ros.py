"""A ROS 2 robot's ``sensor_msgs/LaserScan`` and ``nav_msgs/Odometry`` as dynobs's ``Scan`` and
``Odometry``: metres in, px inside (``px_per_m``, :mod:`protocol.units`).

- Each LaserScan is one sample: ``seq`` counts scans from 0, ``stamp`` is its header stamp,
  and it is converted exactly as a bag's scans are (:mod:`services.bag.scan`, issue #11):
  ranges × ``px_per_m``, no echo (NaN, ±inf, ≤ 0, outside ``range_min``..``range_max``) as
  ``inf``, bearings ``angle_min + i · angle_increment`` in the laser's frame (taken as the
  robot's: x forward, y left), cone 0, sensor radius 0; ranges and angles that disagree are
  refused.
- The odometry of a sample is the motion of the robot's ``nav_msgs/Odometry`` pose (at the
  scan's stamp, :class:`RosInput`) from the previous scan to this one, as design §3's
  increments: ``dθ`` the change of yaw, ``d`` the displacement projected on the heading
  ``θ + dθ/2``. Sample 0 has zero motion.
  Without any odometry message the robot is stationary (all increments 0), and the log says so.
- :attr:`RosInput.origin` is the robot's ``odom`` pose at its first scan: dynobs's world frame
  starts there (the odometry service starts at 0, 0, 0), and the bridge's outputs are put
  back into ``odom`` through it.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from protocol import Odometry, Scan
from protocol.units import Units, yaw_of
from services.bag.scan import LaserGeometry, laser_to_scan_data
from services.convert import data_to_scan
from services.ros2_bridge.to_ros import Origin


def _stamp_s(header: Any) -> float:
    return float(header.stamp.sec) + float(header.stamp.nanosec) * 1e-9


def _wrap(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))


def scan_from_ros(msg: Any, robot: str, seq: int, units: Units) -> Scan:
    """A LaserScan as a ``Scan``, converted as a bag's scans are
    (:func:`services.bag.scan.laser_to_scan_data`); ValueError naming what makes it
    unusable."""
    geometry = LaserGeometry(angle_min=float(msg.angle_min), angle_max=float(msg.angle_max),
                             angle_increment=float(msg.angle_increment),
                             range_min=float(msg.range_min), range_max=float(msg.range_max))
    data = laser_to_scan_data(np.asarray(msg.ranges, dtype=np.float64), geometry,
                              units.px_per_m)
    return data_to_scan(data, robot, seq, max(_stamp_s(msg.header), 0.0))


def pose_from_ros(msg: Any) -> tuple[float, float, float]:
    """x m, y m, yaw rad of a ``nav_msgs/Odometry``'s pose."""
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    return float(p.x), float(p.y), yaw_of(float(q.x), float(q.y), float(q.z), float(q.w))


ODOM_WAIT_S = 0.25
"""How long a scan may wait for the odometry at or after its stamp (it is then paired with
the latest pose there is)."""


class RosInput:
    """Pairs each LaserScan with the robot's pose at its stamp (module docstring).

    A scan is held until an Odometry at or after its stamp has arrived (or
    :data:`ODOM_WAIT_S` passed, or no Odometry was ever seen after the first scan's wait),
    so that the two topics may arrive in any order; the pose at the scan's stamp is
    interpolated between the Odometry messages around it (the latest one before it when
    none is after, the first one when none is before).
    """

    def __init__(self, robot: str, units: Units,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.robot = robot
        self.units = units
        self.seq = 0
        self.origin: Origin | None = None
        """The robot's odom pose at the first scan (None until then)."""
        self._clock = clock
        self._odoms: deque[tuple[float, float, float, float]] = deque(maxlen=512)
        self._pending: deque[tuple[float, Any]] = deque()
        self._previous: tuple[float, float, float] | None = None
        self.odometry_seen = False

    def on_odometry(self, msg: Any) -> None:
        x, y, yaw = pose_from_ros(msg)
        stamp = _stamp_s(msg.header)
        if self._odoms and stamp < self._odoms[-1][0]:
            return  # out of order: the poses stay sorted by stamp
        self._odoms.append((stamp, x, y, yaw))
        self.odometry_seen = True

    def on_scan(self, msg: Any) -> None:
        """Hold `msg` until its pose is known (:meth:`ready` hands it over)."""
        self._pending.append((self._clock(), msg))

    def pose_at(self, stamp: float) -> tuple[float, float, float]:
        """The robot's pose (m, m, rad) at `stamp` from the Odometry received."""
        if not self._odoms:
            return (0.0, 0.0, 0.0)
        after = next((i for i, o in enumerate(self._odoms) if o[0] >= stamp), None)
        if after is None:
            return self._odoms[-1][1:]
        t1, x1, y1, th1 = self._odoms[after]
        if after == 0 or t1 == stamp:
            return (x1, y1, th1)
        t0, x0, y0, th0 = self._odoms[after - 1]
        f = (stamp - t0) / (t1 - t0) if t1 > t0 else 1.0
        return (x0 + f * (x1 - x0), y0 + f * (y1 - y0), th0 + f * _wrap(th1 - th0))

    def _due(self, held_since: float, stamp: float) -> bool:
        if self._odoms and self._odoms[-1][0] >= stamp:
            return True
        if not self.odometry_seen and self.seq > 0:
            return True  # no odometry topic: a stationary robot, no reason to wait
        return self._clock() - held_since >= ODOM_WAIT_S

    def ready(self) -> tuple[list[tuple[Scan, Odometry]], list[str]]:
        """The scans whose pose is now known, as ``Scan`` and ``Odometry`` of one seq each, in
        order, and why each unusable scan was dropped."""
        out: list[tuple[Scan, Odometry]] = []
        errors: list[str] = []
        while self._pending:
            held_since, msg = self._pending[0]
            if not self._due(held_since, _stamp_s(msg.header)):
                break
            self._pending.popleft()
            try:
                out.append(self._pair(msg))
            except ValueError as exc:
                errors.append(str(exc))
        return out, errors

    def _pair(self, msg: Any) -> tuple[Scan, Odometry]:
        scan = scan_from_ros(msg, self.robot, self.seq, self.units)
        current = self.pose_at(_stamp_s(msg.header))
        if self.origin is None:
            self.origin = Origin(*current)
        d_forward_px = d_theta = 0.0
        if self._previous is not None:
            x0, y0, th0 = self._previous
            x1, y1, th1 = current
            d_theta = _wrap(th1 - th0)
            heading = th0 + d_theta / 2.0
            d_m = (x1 - x0) * math.cos(heading) + (y1 - y0) * math.sin(heading)
            d_forward_px = self.units.px(d_m)
        self._previous = current
        odom = Odometry(robot=self.robot, seq=self.seq, stamp=scan.stamp,
                        d_forward=d_forward_px, d_theta_rad=d_theta)
        self.seq += 1
        return scan, odom
