"""Paper units inside, SI at the edges: the one place that knows how a px and a sample map to
metres and seconds (design §3).

Inside dynobs lengths are px and time is samples (the paper's units, so its thresholds carry
over). Everything a user touches outside (ROS 2 messages and bags, Foxglove views, the bridge's
inputs) is in metres, seconds and radians, in REP 103 frames: the world frame's x, y (x right,
y up in design §3) are the ENU x (east), y (north) of ROS's ``odom`` frame, and a bearing
counter-clockwise from the heading is an angle in ``base_link`` (x forward, y left, z up).

The scale is per robot: :attr:`Units.px_per_m`, default :data:`DEFAULT_PX_PER_M` (20: one px is
5 cm, which puts the paper's robot radius of 5 px at 25 cm and its 100 px sonar range at 5 m).
The sample period maps samples to seconds (a scenario's ``sample_period_s``, default 0.1 s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

DEFAULT_PX_PER_M = 20.0
"""px per metre when a robot does not say otherwise: 1 px = 5 cm."""
DEFAULT_SAMPLE_PERIOD_S = 0.1
"""Seconds per sample when a run does not say otherwise (a scenario's default)."""


@dataclass(frozen=True)
class Units:
    """One robot's scale: px per metre and seconds per sample."""

    px_per_m: float = DEFAULT_PX_PER_M
    sample_period_s: float = DEFAULT_SAMPLE_PERIOD_S

    def __post_init__(self) -> None:
        for name in ("px_per_m", "sample_period_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be a finite number > 0, got {value!r}")

    def m(self, px: float) -> float:
        """A length in px as metres."""
        return float(px) / self.px_per_m

    def px(self, m: float) -> float:
        """A length in metres as px."""
        return float(m) * self.px_per_m

    def m_per_s(self, px_per_sample: float) -> float:
        """A speed in px/sample as m/s."""
        return float(px_per_sample) / self.px_per_m / self.sample_period_s

    def rad_per_s(self, rad_per_sample: float) -> float:
        """A turn rate in rad/sample as rad/s."""
        return float(rad_per_sample) / self.sample_period_s

    def s(self, samples: float) -> float:
        """A duration in samples as seconds."""
        return float(samples) * self.sample_period_s

    def m2_per_s2(self, px2_per_sample2: float) -> float:
        """A velocity variance in px²/sample² as (m/s)²."""
        return float(px2_per_sample2) / (self.px_per_m * self.sample_period_s) ** 2


def quaternion_z(yaw_rad: float) -> tuple[float, float, float, float]:
    """The unit quaternion (x, y, z, w) of a rotation by `yaw_rad` about z."""
    half = 0.5 * float(yaw_rad)
    return (0.0, 0.0, math.sin(half), math.cos(half))


def yaw_of(x: float, y: float, z: float, w: float) -> float:
    """The rotation about z of quaternion (x, y, z, w), radians in (-pi, pi]."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def stamp_parts(stamp_s: float) -> tuple[int, int]:
    """Seconds as (sec, nanosec) of a ROS ``builtin_interfaces/Time`` (0 for what is not a
    positive finite time)."""
    if not (math.isfinite(stamp_s) and stamp_s > 0.0):
        return (0, 0)
    ns = round(stamp_s * 1e9)
    return (ns // 1_000_000_000, ns % 1_000_000_000)
