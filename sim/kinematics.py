"""Unicycle kinematics and wheel odometry, per sample (docs/architecture.md, design §3).

A sample's motion is a forward step d px and a turn dθ rad; the pose update integrates them
at the midpoint heading, exactly as the odometry integrator of the map builder does::

    x += d cos(θ + dθ/2);  y += d sin(θ + dθ/2);  θ += dθ
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "Pose",
    "UnicycleLimits",
    "clip_command",
    "integrate_pose",
    "odometry_increments",
    "pursue_goal",
    "wrap_angle",
]

Pose = tuple[float, float, float]
"""x px, y px, theta rad (counter-clockwise from +x)."""


def wrap_angle(angle_rad: float) -> float:
    """The angle in [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class UnicycleLimits:
    """What the robot's drive can do in one sample (paper silent; scenario [robot] table)."""

    max_speed_px: float = 6.0
    """|v| limit, px/sample."""
    max_turn_rad: float = math.radians(30.0)
    """|omega| limit, rad/sample."""

    def __post_init__(self) -> None:
        if not self.max_speed_px > 0.0:
            raise ValueError(f"max_speed_px: must be > 0, got {self.max_speed_px}")
        if not 0.0 < self.max_turn_rad <= math.pi:
            raise ValueError(f"max_turn_rad: must be in (0, pi], got {self.max_turn_rad}")


def clip_command(v_px: float, omega_rad: float, limits: UnicycleLimits) -> tuple[float, float]:
    """(v, omega) clipped to ``|v| <= max_speed``, ``|omega| <= max_turn``; NaN is refused."""
    if not (math.isfinite(v_px) and math.isfinite(omega_rad)):
        raise ValueError(f"command: must be finite, got ({v_px}, {omega_rad})")
    v = min(max(v_px, -limits.max_speed_px), limits.max_speed_px)
    w = min(max(omega_rad, -limits.max_turn_rad), limits.max_turn_rad)
    return float(v), float(w)


def integrate_pose(pose: Pose, d_px: float, d_theta_rad: float) -> Pose:
    """Pose after a step of ``d_px`` forward and ``d_theta_rad`` turn (midpoint rule)."""
    x, y, theta = pose
    mid = theta + d_theta_rad / 2.0
    return (
        x + d_px * math.cos(mid),
        y + d_px * math.sin(mid),
        wrap_angle(theta + d_theta_rad),
    )


def odometry_increments(
    d_px: float,
    d_theta_rad: float,
    noise_forward: float,
    noise_turn_rad: float,
    rng: np.random.Generator,
) -> tuple[float, float]:
    """Wheel-odometry reading of a true step: (d + N(0, (noise_forward·|d|)²), dθ + N(0, σ²)).

    Two normals are drawn every call, so the random stream has the same length whatever the
    motion. A robot that did not move at all (d = dθ = 0) reads exactly zero: its encoders did
    not tick (paper silent; this keeps a parked robot's dead reckoning from drifting).
    """
    z_forward, z_turn = rng.normal(0.0, 1.0, size=2)
    if d_px == 0.0 and d_theta_rad == 0.0:
        return 0.0, 0.0
    return (
        float(d_px + z_forward * noise_forward * abs(d_px)),
        float(d_theta_rad + z_turn * noise_turn_rad),
    )


def pursue_goal(
    pose: Pose, goal: tuple[float, float], cruise_px: float, limits: UnicycleLimits
) -> tuple[float, float]:
    """Straight pursuit: turn toward the goal within the turn limit at cruise speed.

    Stops (v = omega = 0) once the goal is within one cruise step, so the robot does not
    oscillate about it.
    """
    x, y, theta = pose
    dx, dy = goal[0] - x, goal[1] - y
    if math.hypot(dx, dy) <= cruise_px:
        return 0.0, 0.0
    error = wrap_angle(math.atan2(dy, dx) - theta)
    return clip_command(cruise_px, error, limits)
