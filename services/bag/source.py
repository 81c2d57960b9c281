"""A recording made ready to play: its scans in px, one odometry increment per scan, the
sample period (issue #11). The bag source node and the in-process runner
(``deploy/bag_eval.py``) both start here, so both see the same numbers.

``seq`` of a played scan is its index among the played scans, from 0 (with ``start``, the
first played scan is seq 0); ``stamp`` is its header stamp in seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .motion import (
    ODOM_SOURCES,
    OdomSource,
    ScanMatchConfig,
    ScanMatcher,
    increments_from_poses,
    interpolate_poses,
    travel_direction,
)
from .reader import (
    BagError,
    BagScan,
    choose_scan_topic,
    odometry_topics,
    read_odometry,
    read_scans,
    read_tf,
)
from .scan import DEFAULT_PX_PER_M, check_px_per_m

__all__ = ["BagConfig", "BagPlayback", "load_bag"]


@dataclass(frozen=True)
class BagConfig:
    """What to play out of a recording and how (``dynobs run --bag`` and friends)."""

    path: Path = Path("")
    """A ROS 1 ``.bag``, a rosbag2 folder or a ``.mcap`` file of ROS 2 messages."""
    scan_topic: str | None = None
    """The ``sensor_msgs/LaserScan`` topic; None = the only one in the file."""
    odom: OdomSource = "auto"
    """Where the motion comes from (:mod:`.motion`); ``auto``: `odom_topic`, else the file's
    only ``nav_msgs/Odometry`` topic, else ``/tf`` `tf_parent` -> `tf_child`, else
    ``stationary``. ``scan-matching`` is used only when asked for."""
    odom_topic: str | None = None
    """A ``nav_msgs/Odometry`` topic (implies ``odom = topic`` under ``auto``)."""
    tf_parent: str = "odom"
    tf_child: str = "base_link"
    px_per_m: float = DEFAULT_PX_PER_M
    """px per metre, the per-robot scale (design §3; default 20, 1 px = 5 cm)."""
    start: int = 0
    """Index of the first scan to play."""
    stop: int | None = None
    """Index one past the last scan to play; None = to the end."""
    scan_matching: ScanMatchConfig = field(default_factory=ScanMatchConfig)

    def __post_init__(self) -> None:
        check_px_per_m(self.px_per_m)
        if self.odom not in ODOM_SOURCES:
            raise ValueError(f"odom: one of {list(ODOM_SOURCES)}, got {self.odom!r}")
        if self.start < 0 or (self.stop is not None and self.stop <= self.start):
            raise ValueError(f"scans {self.start}:{self.stop}: need 0 <= start < stop")


@dataclass(frozen=True)
class BagPlayback:
    """A loaded recording: what the source publishes, scan by scan."""

    path: Path
    topic: str
    scans: tuple[BagScan, ...]
    increments: np.ndarray
    """(N, 3) ``[d_forward px, d_theta rad, d_lateral px]`` per played scan (row 0 zeros)."""
    odometry: str
    """Where the motion came from: ``topic /odom``, ``tf odom->base_link``,
    ``scan-matching``, or ``stationary (no odometry in the bag)``."""
    stationary: bool
    sample_period_s: float
    """Median spacing of the header stamps."""
    px_per_m: float

    @property
    def stamps_s(self) -> np.ndarray:
        return np.array([s.stamp_s for s in self.scans])

    def describe(self) -> dict[str, object]:
        """The run header's facts (status, eval JSON, the first line of ``dynobs run``)."""
        n = len(self.scans)
        return {
            "bag": str(self.path), "scan_topic": self.topic, "scans": n,
            "first_index": self.scans[0].index if n else 0, "odometry": self.odometry,
            "stationary": self.stationary, "sample_period_s": round(self.sample_period_s, 6),
            "px_per_m": self.px_per_m, "beams": int(self.scans[0].scan.ranges_px.shape[0]),
            "frame_id": self.scans[0].frame_id,
        }


def _period(stamps: np.ndarray) -> float:
    d = np.diff(stamps)
    d = d[np.isfinite(d) & (d > 0)]
    return float(np.median(d)) if d.size else 0.1


def _face_travel(scans: list[BagScan], poses: np.ndarray
                 ) -> tuple[list[BagScan], np.ndarray, float]:
    """Scans and poses in a robot frame whose x axis points where the scanner travels
    (:func:`.motion.travel_direction` β): bearings − β, positions turned by −β, headings as
    they are. The (forward, turn)
    increments then carry the motion of a laser mounted at any yaw; the world frame is that
    robot frame at scan 0."""
    beta = travel_direction(poses)
    if abs(beta) < math.radians(1.0):
        return scans, poses, 0.0
    turned = [replace(s, scan=replace(s.scan, bearings_rad=s.scan.bearings_rad - beta))
              for s in scans]
    c, s = math.cos(beta), math.sin(beta)
    out = poses.copy()
    # The robot frame at scan 0 is the laser frame turned by beta: positions rotate by -beta.
    out[:, 0], out[:, 1] = c * poses[:, 0] + s * poses[:, 1], -s * poses[:, 0] + c * poses[:, 1]
    return turned, out, beta


def scan_matched(scans: list[BagScan], px_per_m: float, config: ScanMatchConfig
                 ) -> tuple[list[BagScan], np.ndarray, str, float]:
    """The motion of a recording without odometry from its scans (:class:`.motion.ScanMatcher`):
    the scans and poses turned to face the travel (:func:`_face_travel`), how the run header
    describes it, and the travel's direction in the laser frame (rad)."""
    matcher = ScanMatcher(config)
    poses = matcher.poses([s.scan for s in scans], px_per_m)
    scans, poses, mount = _face_travel(scans, poses)
    described = (f"scan-matching (travel at {math.degrees(mount):.0f} deg in the laser "
                 f"frame; {matcher.self_echoes} self-echo beams left out)")
    return scans, poses, described, mount


def load_bag(config: BagConfig) -> BagPlayback:
    """Read `config`'s scans and motion; BagError (file, topic, reason) for unusable input."""
    path = Path(config.path)
    topic = choose_scan_topic(path, config.scan_topic)
    scans = read_scans(path, topic, config.px_per_m, config.start, config.stop)
    stamps = np.array([s.stamp_s for s in scans])
    odom, odom_topic = config.odom, config.odom_topic
    tf_table = None
    if odom == "auto":
        if odom_topic is None:
            found = odometry_topics(path)
            odom_topic = found[0] if len(found) == 1 else None
        if odom_topic is not None:
            odom = "topic"
        else:
            tf_table = read_tf(path, config.tf_parent, config.tf_child)
            odom = "tf" if tf_table is not None else "stationary"
    poses: np.ndarray | None = None
    if odom == "topic":
        if odom_topic is None:
            raise BagError(path, "odom = topic needs --odom-topic", "(odometry)")
        poses = interpolate_poses(read_odometry(path, odom_topic), stamps)
        described = f"topic {odom_topic}"
    elif odom == "tf":
        if tf_table is None:
            tf_table = read_tf(path, config.tf_parent, config.tf_child)
        if tf_table is None:
            raise BagError(path, f"no /tf transform {config.tf_parent} -> {config.tf_child}",
                           "/tf")
        poses = interpolate_poses(tf_table, stamps)
        described = f"tf {config.tf_parent}->{config.tf_child}"
    elif odom == "scan-matching":
        scans, poses, described, _ = scan_matched(scans, config.px_per_m, config.scan_matching)
    else:
        described = "stationary (no odometry in the bag)" if config.odom == "auto" \
            else "stationary"
    increments = (np.zeros((len(scans), 3)) if poses is None
                  else increments_from_poses(poses, config.px_per_m))
    return BagPlayback(
        path=path, topic=topic, scans=tuple(scans), increments=increments,
        odometry=described, stationary=poses is None, sample_period_s=_period(stamps),
        px_per_m=float(config.px_per_m),
    )
