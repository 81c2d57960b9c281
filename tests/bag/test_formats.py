"""The three recording formats (issue #11): a ROS 1 bag, a rosbag2 folder and a bare .mcap of
ROS 2 messages give the same scans (the slice of positive_1 converted with rosbags)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from services.bag.reader import choose_scan_topic, read_scans


def to_ros2(src: Path, dst: Path, storage: str, count: int = 5) -> Path:
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store2 = get_typestore(Stores.ROS2_HUMBLE)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with AnyReader([src], default_typestore=get_typestore(Stores.ROS1_NOETIC)) as r, \
            Writer(dst, version=8, storage_plugin=plugin) as w:
        conn = w.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=store2)
        for k, (c, t, raw) in enumerate(r.messages()):
            if k >= count:
                break
            msg = r.deserialize(raw, c.msgtype)
            w.write(conn, t, store2.serialize_cdr(msg, c.msgtype))
    return dst


def test_rosbag2_folder_and_mcap_read_like_the_ros1_bag(tmp_path: Path, positive_1: Path) -> None:
    ros1 = read_scans(positive_1, "right_scan", stop=5)
    folder = to_ros2(positive_1, tmp_path / "bag2", "sqlite3")
    mcap_dir = to_ros2(positive_1, tmp_path / "bag2mcap", "mcap")
    mcap_file = next(mcap_dir.glob("*.mcap"))
    for path in (folder, mcap_file):
        assert choose_scan_topic(path) == "/scan"
        got = read_scans(path, "/scan")
        assert [s.stamp_s for s in got] == [s.stamp_s for s in ros1]
        for a, b in zip(got, ros1, strict=True):
            np.testing.assert_array_equal(a.scan.ranges_px, b.scan.ranges_px)
