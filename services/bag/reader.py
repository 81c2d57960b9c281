"""Reading laser scans, odometry and ``/tf`` out of ROS recordings with ``rosbags`` (issue #11).

One reader for the three formats a robot leaves behind: a ROS 1 ``.bag``, a rosbag2 folder
(sqlite3 or MCAP storage) and a single ``.mcap`` file of ROS 2 messages. ``rosbags`` (PyPI,
pure Python) reads them without ROS; types not embedded in the file come from its ROS 1
Noetic (``.bag``) or ROS 2 Humble (the others) type stores.

Everything that can go wrong with the input is a :class:`BagError` whose message names the
file and the topic: a missing path, a truncated or garbage file, no ``sensor_msgs/LaserScan``
topic, a requested topic that is missing or of another type, several LaserScan topics and
none chosen, a LaserScan whose ranges and angles disagree. Callers print it and exit 2.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from services.types import ScanData

from .scan import DEFAULT_PX_PER_M, LaserGeometry, LaserScanError, laser_to_scan_data

__all__ = [
    "LASER_SCAN",
    "ODOMETRY",
    "BagError",
    "BagScan",
    "TopicInfo",
    "choose_scan_topic",
    "read_odometry",
    "read_scans",
    "read_tf",
    "topics",
]

LASER_SCAN = "sensor_msgs/msg/LaserScan"
ODOMETRY = "nav_msgs/msg/Odometry"
TF = "tf2_msgs/msg/TFMessage"
POSE_ARRAY = "geometry_msgs/msg/PoseArray"


class BagError(Exception):
    """Unusable input: ``FILE: topic TOPIC: reason`` (the topic part when one is involved)."""

    def __init__(self, path: Path | str, reason: str, topic: str | None = None) -> None:
        self.path = Path(path)
        self.topic = topic
        self.reason = reason
        where = f"{self.path}" + (f": topic {topic}" if topic else "")
        super().__init__(f"{where}: {reason}")


@dataclass(frozen=True)
class TopicInfo:
    topic: str
    msgtype: str
    count: int


@dataclass(frozen=True)
class BagScan:
    """One LaserScan of a bag: its index among the topic's scans (from 0), header stamp (s),
    frame and the scan in px."""

    index: int
    stamp_s: float
    frame_id: str
    scan: ScanData


def _stamp_s(header: Any) -> float:
    return float(header.stamp.sec) + float(header.stamp.nanosec) * 1e-9


@contextlib.contextmanager
def _reader(path: Path, topic: str | None = None) -> Iterator[Any]:
    """An open ``AnyReader`` on `path`; every failure to open or read becomes a BagError."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    if not path.exists():
        raise BagError(path, "no such file or folder", topic)
    store = Stores.ROS1_NOETIC if path.suffix == ".bag" else Stores.ROS2_HUMBLE
    try:
        reader = AnyReader([path], default_typestore=get_typestore(store))
        reader.open()
    except BagError:
        raise
    except Exception as exc:  # rosbags raises many types for a damaged file
        raise BagError(path, f"not a readable ROS bag ({type(exc).__name__}: {exc})",
                       topic) from None
    try:
        yield reader
    except BagError:
        raise
    except LaserScanError as exc:
        raise BagError(path, str(exc), topic) from None
    except Exception as exc:
        raise BagError(path, f"cannot read ({type(exc).__name__}: {exc}); truncated or "
                             "damaged?", topic) from None
    finally:
        with contextlib.suppress(Exception):
            reader.close()


def topics(path: Path, wanted: str | None = None) -> list[TopicInfo]:
    """Every topic of the recording with its type and message count, sorted by topic;
    `wanted` is the topic a BagError names when the file cannot be read."""
    with _reader(path, wanted) as r:
        seen: dict[str, TopicInfo] = {}
        for c in r.connections:
            old = seen.get(c.topic)
            count = int(c.msgcount) + (old.count if old else 0)
            seen[c.topic] = TopicInfo(c.topic, c.msgtype, count)
        return [seen[t] for t in sorted(seen)]


def choose_scan_topic(path: Path, requested: str | None = None) -> str:
    """The LaserScan topic to play: `requested` (which must exist and be a LaserScan), else
    the only LaserScan topic; BagError listing the LaserScan topics otherwise."""
    infos = topics(path, requested or "(any LaserScan)")
    lasers = [i.topic for i in infos if i.msgtype == LASER_SCAN]
    if requested is not None:
        match = [i for i in infos if i.topic == requested]
        if not match:
            raise BagError(path, "no such topic; LaserScan topics: "
                                 + (", ".join(lasers) or "none"), requested)
        if match[0].msgtype != LASER_SCAN:
            raise BagError(path, f"is a {match[0].msgtype}, not a {LASER_SCAN}; LaserScan "
                                 "topics: " + (", ".join(lasers) or "none"), requested)
        return requested
    if not lasers:
        listed = ", ".join(f"{i.topic} ({i.msgtype})" for i in infos) or "none"
        raise BagError(path, f"no {LASER_SCAN} topic (topics: {listed})", "(any LaserScan)")
    if len(lasers) > 1:
        raise BagError(path, "several LaserScan topics, choose one with --scan-topic: "
                             + ", ".join(lasers), "(any LaserScan)")
    return lasers[0]


def _geometry(msg: Any) -> LaserGeometry:
    return LaserGeometry(
        angle_min=float(msg.angle_min),
        angle_max=float(msg.angle_max),
        angle_increment=float(msg.angle_increment),
        range_min=float(msg.range_min),
        range_max=float(msg.range_max),
    )


def read_scans(
    path: Path,
    topic: str,
    px_per_m: float = DEFAULT_PX_PER_M,
    start: int = 0,
    stop: int | None = None,
) -> list[BagScan]:
    """The LaserScans of `topic` with index ``start <= i < stop`` (all by default), in the
    order they were recorded, converted to px (:func:`~.scan.laser_to_scan_data`). BagError
    naming the file, the topic and the scan index for a scan that does not convert; an empty
    selection is an error too (nothing to run)."""
    path = Path(path)
    out: list[BagScan] = []
    with _reader(path, topic) as r:
        conns = [c for c in r.connections if c.topic == topic]
        if not conns or any(c.msgtype != LASER_SCAN for c in conns):
            raise BagError(path, f"not a {LASER_SCAN} topic of this file", topic)
        index = -1
        for conn, _t, raw in r.messages(connections=conns):
            index += 1
            if index < start:
                continue
            if stop is not None and index >= stop:
                break
            msg = r.deserialize(raw, conn.msgtype)
            try:
                scan = laser_to_scan_data(msg.ranges, _geometry(msg), px_per_m)
            except LaserScanError as exc:
                raise BagError(path, f"scan {index}: {exc}", topic) from None
            out.append(BagScan(index, _stamp_s(msg.header), str(msg.header.frame_id), scan))
    if not out:
        raise BagError(path, f"no LaserScan messages with index {start}..{stop}", topic)
    return out


def _yaw(q: Any) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def read_odometry(path: Path, topic: str) -> np.ndarray:
    """(N, 4) rows ``[stamp s, x m, y m, yaw rad]`` of a ``nav_msgs/Odometry`` topic (the
    pose of its child frame in its parent frame), in stamp order."""
    path = Path(path)
    rows = []
    with _reader(path, topic) as r:
        conns = [c for c in r.connections if c.topic == topic]
        if not conns:
            raise BagError(path, "no such topic", topic)
        if any(c.msgtype != ODOMETRY for c in conns):
            raise BagError(path, f"is a {conns[0].msgtype}, not a {ODOMETRY}", topic)
        for conn, _t, raw in r.messages(connections=conns):
            msg = r.deserialize(raw, conn.msgtype)
            p = msg.pose.pose
            rows.append((_stamp_s(msg.header), p.position.x, p.position.y, _yaw(p.orientation)))
    if not rows:
        raise BagError(path, "no Odometry messages", topic)
    out = np.array(rows, dtype=np.float64)
    return out[np.argsort(out[:, 0], kind="stable")]


def read_tf(path: Path, parent: str, child: str) -> np.ndarray | None:
    """(N, 4) rows ``[stamp s, x m, y m, yaw rad]`` of the ``/tf`` transform `parent` ->
    `child` (leading slashes ignored), or None when the recording has no such transform."""
    path = Path(path)
    want = (parent.lstrip("/"), child.lstrip("/"))
    rows = []
    with _reader(path, "/tf") as r:
        conns = [c for c in r.connections if c.topic in ("/tf", "tf") and c.msgtype == TF]
        if not conns:
            return None
        for conn, _t, raw in r.messages(connections=conns):
            msg = r.deserialize(raw, conn.msgtype)
            for tf in msg.transforms:
                if (tf.header.frame_id.lstrip("/"), tf.child_frame_id.lstrip("/")) != want:
                    continue
                t = tf.transform
                rows.append((_stamp_s(tf.header), t.translation.x, t.translation.y,
                             _yaw(t.rotation)))
    if not rows:
        return None
    out = np.array(rows, dtype=np.float64)
    return out[np.argsort(out[:, 0], kind="stable")]


def odometry_topics(path: Path) -> list[str]:
    """The ``nav_msgs/Odometry`` topics of the recording."""
    return [i.topic for i in topics(path) if i.msgtype == ODOMETRY]


def read_pose_arrays(path: Path, pose_topic: str, scan_topic: str
                     ) -> list[tuple[float, np.ndarray]]:
    """leg_tracker-style labels: each ``geometry_msgs/PoseArray`` of `pose_topic` paired with
    a LaserScan of `scan_topic`, as (that scan's header stamp s, (K, 2) x, y in metres).

    A PoseArray whose own header stamp is set keeps it; one with stamp 0 (leg_tracker's
    labels) takes the stamp of the LaserScan recorded nearest to it in the bag (they are
    written together, microseconds apart)."""
    path = Path(path)
    poses: list[tuple[int, float, np.ndarray]] = []
    scans: list[tuple[int, float]] = []
    with _reader(path, pose_topic) as r:
        conns = [c for c in r.connections if c.topic in (pose_topic, scan_topic)]
        kinds = {c.topic: c.msgtype for c in conns}
        if kinds.get(pose_topic) != POSE_ARRAY:
            raise BagError(path, f"need a {POSE_ARRAY} topic (found "
                                 f"{kinds.get(pose_topic, 'none')})", pose_topic)
        for conn, t, raw in r.messages(connections=conns):
            msg = r.deserialize(raw, conn.msgtype)
            if conn.topic == pose_topic:
                xy = np.array([[p.position.x, p.position.y] for p in msg.poses],
                              dtype=np.float64).reshape(-1, 2)
                poses.append((int(t), _stamp_s(msg.header), xy))
            elif conn.msgtype == LASER_SCAN:
                scans.append((int(t), _stamp_s(msg.header)))
    out = []
    times = np.array([t for t, _ in scans], dtype=np.int64)
    for t, stamp, xy in poses:
        if stamp == 0.0:
            if times.size == 0:
                raise BagError(path, "PoseArrays without stamps and no LaserScan to pair "
                                     "them with", scan_topic)
            stamp = scans[int(np.argmin(np.abs(times - t)))][1]
        out.append((stamp, xy))
    return out
