"""Bad input exits 2 with a message naming the file and the topic, no traceback (issue #11):
a missing or non-LaserScan topic, a bag with no LaserScan, a truncated or garbage file, a
LaserScan whose ranges and angles disagree; for ``dynobs eval --bag`` and ``dynobs run --bag``.
"""

from __future__ import annotations

import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from services.bag.reader import BagError, choose_scan_topic, read_scans


def write_bag(path: Path, *, scan_ranges: int | None = None, text: bool = False) -> Path:
    """A ROS 1 bag with one LaserScan (`scan_ranges` ranges over 768 beams' angles) and/or one
    std_msgs/String."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    Header, Time = store.types["std_msgs/msg/Header"], store.types["builtin_interfaces/msg/Time"]
    with Writer(path) as w:
        if scan_ranges is not None:
            conn = w.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=store)
            msg = store.types["sensor_msgs/msg/LaserScan"](
                header=Header(seq=0, stamp=Time(sec=1, nanosec=0), frame_id="laser"),
                angle_min=-2.356194496154785, angle_max=2.3500585556030273,
                angle_increment=0.006135923322290182, time_increment=0.0, scan_time=0.1,
                range_min=0.03, range_max=11.0,
                ranges=np.ones(scan_ranges, dtype=np.float32),
                intensities=np.zeros(0, dtype=np.float32))
            w.write(conn, 1_000_000_000, store.serialize_ros1(msg, conn.msgtype))
        if text:
            conn = w.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
            w.write(conn, 1_000_000_000, store.serialize_ros1(
                store.types["std_msgs/msg/String"](data="hi"), conn.msgtype))
    return path


def dynobs(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "deploy", *args], capture_output=True,
                          text=True, timeout=120)


def bad_inputs(tmp: Path, positive_1: Path) -> list[tuple[list[str], Path, str]]:
    """(extra arguments, file, topic expected in the message)"""
    garbage = tmp / "garbage.bag"
    garbage.write_bytes(b"#ROSBAG V2.0\n" + bytes(range(256)) * 40)
    truncated = tmp / "truncated.bag"
    truncated.write_bytes(positive_1.read_bytes()[:300_000])
    return [
        (["--scan-topic", "/nope"], positive_1, "/nope"),
        (["--scan-topic", "/chatter"], write_bag(tmp / "text.bag", scan_ranges=768, text=True),
         "/chatter"),
        ([], write_bag(tmp / "no_scan.bag", text=True), "LaserScan"),
        ([], garbage, "LaserScan"),
        ([], truncated, "LaserScan"),   # a ROS 1 bag's index is at its end
        ([], write_bag(tmp / "disagree.bag", scan_ranges=100), "/scan"),
    ]


def test_eval_and_run_exit_2_naming_file_and_topic(tmp_path: Path, positive_1: Path) -> None:
    cases = []
    for k, (extra, path, topic) in enumerate(bad_inputs(tmp_path, positive_1)):
        # dynobs run shares the reading (services.bag.source.load_bag) with eval: two cases.
        commands = [["eval", "--methods", "kf"]] + (
            [["run", "--methods", "kf", "--no-score"]] if k in (1, 5) else [])
        cases += [([*command, "--bag", str(path), *extra], path, topic) for command in commands]
    # In parallel: each process pays for importing every subcommand's module; none of them
    # opens a port (each exits before any network).
    with ThreadPoolExecutor(max_workers=len(cases)) as pool:
        results = list(pool.map(lambda case: dynobs(*case[0]), cases))
    assert len(results) == 8
    for (argv, path, topic), got in zip(cases, results, strict=True):
        assert got.returncode == 2, (argv, path, got.stderr)
        assert str(path) in got.stderr and topic in got.stderr, got.stderr
        assert "Traceback" not in got.stderr + got.stdout


def test_several_laser_topics_must_be_chosen(negative_2: Path) -> None:
    with pytest.raises(BagError, match="/left_scan, /rear_scan, /right_scan"):
        choose_scan_topic(negative_2)
    assert choose_scan_topic(negative_2, "/right_scan") == "/right_scan"


def test_disagreeing_scan_names_its_index(tmp_path: Path) -> None:
    path = write_bag(tmp_path / "d.bag", scan_ranges=100)
    with pytest.raises(BagError, match=r"topic /scan: scan 0: ranges and angles disagree: 100"):
        read_scans(path, "/scan")
