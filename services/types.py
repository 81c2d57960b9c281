"""The in-memory shapes the pure cores hand each other (numpy, no transport).

Nodes convert between these and the wire messages of :mod:`protocol`; the in-process runner
passes them straight through. World frame, px, samples, radians (design §3).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

Label = Literal["dynamic", "static"]
Point2 = tuple[float, float]


@dataclass(frozen=True)
class PoseEstimate:
    """Robot pose from odometry and its average velocity over a short window."""

    x: float
    y: float
    theta_rad: float
    v: float = 0.0
    """px/sample, averaged over the map builder's velocity window."""
    omega_rad: float = 0.0
    """rad/sample, averaged over the same window."""


@dataclass(frozen=True)
class Segment:
    """One visible edge from the feature extractor (paper §2.1.1), world frame.

    ``slope`` is dy/dx, ``intercept`` the y-intercept; a vertical edge has ``slope = inf`` and
    ``intercept`` is then its x-intercept. ``endpoints`` are ordered by beam index, so the first
    is the clockwise-most end as seen from the robot.
    """

    center: Point2
    endpoints: tuple[Point2, Point2]
    slope: float
    intercept: float
    beams: tuple[int, ...]

    @property
    def length_px(self) -> float:
        (x0, y0), (x1, y1) = self.endpoints
        return float(np.hypot(x1 - x0, y1 - y0))


@dataclass(frozen=True)
class ScanData:
    """One range sweep in the robot frame."""

    ranges_px: np.ndarray
    """(B,) px from each sensor on the rim; ``inf`` = no echo."""
    bearings_rad: np.ndarray
    """(B,) counter-clockwise from the heading; sensor k of the ring is (k - 11) * 15 deg."""
    cone_rad: float
    max_range_px: float
    sensor_radius_px: float


@dataclass(frozen=True)
class Observation:
    """Everything a classifier may look at for sample ``seq``; each uses what it needs."""

    seq: int
    scan: ScanData
    pose: PoseEstimate
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    """(N, 4) rows ``[x, y, t, beam]``: the map builder's window of the last W samples."""
    segments: tuple[Segment, ...] = ()
    """The feature extractor's edges of this sample."""


@dataclass(frozen=True)
class Detection:
    """One object as a classifier reports it; ``confidence`` in 0..1 belongs to ``label``."""

    center: Point2
    label: Label
    confidence: float
    endpoints: tuple[Point2, Point2] | None = None
    beams: tuple[int, ...] | None = None
    track: int | None = None
    """The id of the method's own track this object belongs to, if it tracks."""
    velocity: Point2 | None = None
    """That track's velocity estimate, px/sample, world frame, if it has one."""
