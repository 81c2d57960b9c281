"""ROS 2 and Foxglove recordings (issue #15).

A real run of paper Fig. 3(b) (one walker head-on, so fusion has a dynamic track) is recorded
by ``dynobs record RUN.mcap --ros2 BAG``. Then:

- ``rosbags`` (its own reader, the message definitions taken from the bag) reads BAG back and
  every LaserScan, Odometry, MarkerArray and ObstacleArrayMsg agrees with the msgpack message
  of the same stamp in RUN.mcap after unit conversion (20 px per metre, 0.1 s per sample);
- the ``mcap`` reader sees a rosbag2 file: profile ``ros2``, ``ros2msg`` schemas, ``cdr``;
- RUN.mcap, read by the ``mcap`` reader, has Foxglove-schema channels beside the raw ones;
- ``dynobs export RUN.mcap --ros2 BAG2`` writes the same messages; bad input exits 2.
"""

from __future__ import annotations

import math
import signal
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from deploy import cli
from deploy.record import read_recording
from protocol import ObjectReport, Pose, Scan, Tracks, decode, keys
from tests.transport.helpers import endpoint, output, process, wait_until

PORT = 27704
SCENARIO = "sim/scenarios/paper/fig3b.toml"
SAMPLES = 17
PX_PER_M, PERIOD_S = 20.0, 0.1


def _try_client(port: int) -> Any:
    import zenoh

    from transport.config import profile, to_zenoh

    try:
        return zenoh.open(to_zenoh(profile("client", connect=[endpoint(port)])))
    except Exception:  # the run's router is not up yet
        return None


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, str]:
    folder = tmp_path_factory.mktemp("ros2")
    raw, bag = folder / "run.mcap", folder / "bag"
    with process(["-m", "deploy", "run", SCENARIO, "--methods", "sta,mba", "--no-score",
                  "--wait-for", "record", "--listen", endpoint(PORT)]) as run:
        probe = wait_until(lambda: _try_client(PORT), 60.0, 0.2)
        assert probe is not None, output(run, 1.0)
        probe.close()
        with process(["-m", "deploy", "record", str(raw), "--ros2", str(bag), "--connect",
                      endpoint(PORT), "--robot", "r1"]) as rec:
            run_log = output(run, 240.0)
            rec.send_signal(signal.SIGINT)
            rec_log = output(rec, 60.0)
    assert run.returncode == 0, run_log
    assert rec.returncode == 0, rec_log
    return raw, bag, rec_log


def _raw(raw: Path) -> dict[str, list[Any]]:
    out: dict[str, list[Any]] = defaultdict(list)
    for m in read_recording(raw):
        out[m.key].append(decode(m.payload))
    return out


def _bag(bag: Path) -> dict[str, list[tuple[int, Any]]]:
    out: dict[str, list[tuple[int, Any]]] = defaultdict(list)
    with AnyReader([bag]) as reader:  # definitions from the bag itself
        for conn, stamp, data in reader.messages():
            out[conn.topic].append((stamp, reader.deserialize(data, conn.msgtype)))
    return out


def _by_stamp(items: list[tuple[int, Any]]) -> dict[int, Any]:
    return {stamp: msg for stamp, msg in items}


def _ns(stamp_s: float) -> int:
    return round(stamp_s * 1e9)


def _yaw(q: Any) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def test_the_ros2_bag_is_rosbag2_mcap(recorded: tuple[Path, Path, str]) -> None:
    _raw_path, bag, log = recorded
    files = sorted(p.name for p in bag.iterdir())
    assert files == ["bag.mcap", "metadata.yaml"]
    with (bag / "bag.mcap").open("rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary is not None
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
        types = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert types == {
        "/scan": "sensor_msgs/msg/LaserScan", "/tf": "tf2_msgs/msg/TFMessage",
        "/dynobs/odom": "nav_msgs/msg/Odometry",
        "/dynobs/sta/markers": "visualization_msgs/msg/MarkerArray",
        "/dynobs/mba/markers": "visualization_msgs/msg/MarkerArray",
        "/dynobs/tracks/markers": "visualization_msgs/msg/MarkerArray",
        "/dynobs/obstacles": "costmap_converter_msgs/msg/ObstacleArrayMsg",
    }
    assert "ROS 2 bag:" in log and f"written to {bag}" in log


def test_rosbags_reads_back_what_the_msgpack_recording_says(
        recorded: tuple[Path, Path, str]) -> None:
    raw_path, bag_path, _log = recorded
    raw, bag = _raw(raw_path), _bag(bag_path)
    scans = _by_stamp(bag["/scan"])
    raw_scans: list[Scan] = raw[keys.scan()]
    assert len(raw_scans) == len(scans) == SAMPLES
    for s in raw_scans:
        ls = scans[_ns(s.stamp)]
        assert ls.header.frame_id == "base_link"
        assert ls.angle_min == pytest.approx(s.bearings_rad[0])
        assert ls.angle_max == pytest.approx(s.bearings_rad[-1])
        assert ls.angle_increment == pytest.approx(math.radians(15.0))
        assert ls.range_min == pytest.approx(s.sensor_radius / PX_PER_M)
        assert ls.range_max == pytest.approx((s.max_range + s.sensor_radius) / PX_PER_M)
        expected = (np.asarray(s.ranges) + s.sensor_radius) / PX_PER_M
        assert np.array_equal(np.isinf(ls.ranges), np.isinf(expected))
        echo = np.isfinite(expected)
        assert np.allclose(ls.ranges[echo], expected[echo], rtol=1e-6)
    odoms, tfs = _by_stamp(bag["/dynobs/odom"]), _by_stamp(bag["/tf"])
    raw_poses: list[Pose] = raw[keys.pose()]
    assert len(raw_poses) == len(odoms) == len(tfs) == SAMPLES
    for p in raw_poses:
        o = odoms[_ns(p.stamp)]
        assert (o.header.frame_id, o.child_frame_id) == ("odom", "base_link")
        assert o.pose.pose.position.x == pytest.approx(p.x / PX_PER_M)
        assert o.pose.pose.position.y == pytest.approx(p.y / PX_PER_M)
        assert _yaw(o.pose.pose.orientation) == pytest.approx(
            math.atan2(math.sin(p.theta_rad), math.cos(p.theta_rad)))
        assert o.twist.twist.linear.x == pytest.approx(p.speed / PX_PER_M / PERIOD_S)
        assert o.twist.twist.angular.z == pytest.approx(p.omega_rad / PERIOD_S)
        t = tfs[_ns(p.stamp)].transforms[0]
        assert t.transform.translation.x == pytest.approx(p.x / PX_PER_M)
    for method in ("sta", "mba"):
        markers = _by_stamp(bag[f"/dynobs/{method}/markers"])
        reports: list[ObjectReport] = raw[keys.perception(method)]
        assert len(reports) == len(markers) == SAMPLES
        for r in reports:
            arr = markers[_ns(r.stamp)].markers
            assert arr[0].action == 3 and arr[0].ns == f"dynobs/{method}"  # DELETEALL first
            shapes = [m for m in arr[1:] if m.type != 4]  # not the edges' line strips
            assert len(shapes) == len(r.objects)
            for m, obj in zip(shapes, r.objects, strict=True):
                assert m.pose.position.x == pytest.approx(obj.center[0] / PX_PER_M)
                assert m.pose.position.y == pytest.approx(obj.center[1] / PX_PER_M)
                assert (m.color.r > m.color.b) == (obj.label == "dynamic")


def test_obstacles_and_track_markers_carry_the_tracks_velocities(
        recorded: tuple[Path, Path, str]) -> None:
    raw_path, bag_path, _log = recorded
    raw, bag = _raw(raw_path), _bag(bag_path)
    obstacles = _by_stamp(bag["/dynobs/obstacles"])
    track_markers = _by_stamp(bag["/dynobs/tracks/markers"])
    all_tracks: list[Tracks] = raw[keys.tracks()]
    assert len(all_tracks) == len(obstacles) == SAMPLES
    dynamic_seen = 0
    for tr in all_tracks:
        arr = obstacles[_ns(tr.stamp)]
        assert arr.header.frame_id == "odom"
        assert [o.id for o in arr.obstacles] == [t.id for t in tr.tracks]
        arrows = [m for m in track_markers[_ns(tr.stamp)].markers if m.type == 0 and m.action == 0]
        for ob, t in zip(arr.obstacles, tr.tracks, strict=True):
            assert len(ob.polygon.points) == 1
            assert ob.polygon.points[0].x == pytest.approx(t.position[0] / PX_PER_M, abs=1e-5)
            assert ob.polygon.points[0].y == pytest.approx(t.position[1] / PX_PER_M, abs=1e-5)
            assert ob.radius == pytest.approx(5.0 / PX_PER_M)
            v = ob.velocities.twist.linear
            if t.label == "dynamic":
                dynamic_seen += 1
                assert v.x == pytest.approx(t.velocity[0] / PX_PER_M / PERIOD_S)
                assert v.y == pytest.approx(t.velocity[1] / PX_PER_M / PERIOD_S)
                cov = np.asarray(ob.velocities.covariance).reshape(6, 6)
                assert cov[0, 0] == pytest.approx(
                    t.covariance[2][2] / (PX_PER_M * PERIOD_S) ** 2)
            else:  # a static track is not predicted to move
                assert (v.x, v.y) == (0.0, 0.0)
        moving = [t for t in tr.tracks if t.label == "dynamic" and math.hypot(*t.velocity) > 0]
        assert len(arrows) == len(moving)
        for a, t in zip(arrows, moving, strict=True):  # to where it is in 1 s
            assert a.points[1].x - a.points[0].x == pytest.approx(
                t.velocity[0] / PX_PER_M / PERIOD_S)
    assert dynamic_seen > 0


def test_the_recording_has_foxglove_channels_beside_the_raw_ones(
        recorded: tuple[Path, Path, str]) -> None:
    raw_path, _bag_path, _log = recorded
    with raw_path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    by_topic = {c.topic: c for c in summary.channels.values()}
    raw = {t for t, c in by_topic.items() if c.message_encoding == "msgpack"}
    foxglove = {t: summary.schemas[c.schema_id] for t, c in by_topic.items()
                if c.message_encoding == "protobuf"}
    assert {keys.scan(), keys.pose(), keys.points(), keys.tracks(), keys.truth()} <= raw
    assert {s.encoding for s in foxglove.values()} == {"protobuf"}
    names = {t: s.name for t, s in foxglove.items()}
    assert names["/dynobs/r1/sim/scan"] == "foxglove.LaserScan"
    assert names["/dynobs/r1/tf"] == "foxglove.FrameTransforms"
    for key in (keys.points(), keys.pose(), keys.truth(), keys.features(), keys.tracks(),
                keys.perception("mba"), keys.perception("sta")):
        assert names["/" + key] == "foxglove.SceneUpdate", key
    counts = {c.topic: n for c_id, n in summary.statistics.channel_message_counts.items()
              for c in [summary.channels[c_id]]}
    assert counts["/dynobs/r1/sim/scan"] == counts[keys.scan()] == SAMPLES
    assert counts["/dynobs/r1/perception/fused/tracks"] == SAMPLES
    # read_recording gives back exactly the raw messages (replay and render stay unchanged).
    assert {m.key for m in read_recording(raw_path)} == raw


def test_export_writes_the_same_bag_and_refuses_bad_input(
        recorded: tuple[Path, Path, str], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    raw_path, bag_path, _log = recorded
    out = tmp_path / "exported"
    assert cli.main(["export", str(raw_path), "--ros2", str(out)]) == 0
    assert "ROS 2 bag: " in capsys.readouterr().err
    live, exported = _bag(bag_path), _bag(out)
    assert {t: len(v) for t, v in live.items()} == {t: len(v) for t, v in exported.items()}
    for topic in live:
        assert [s for s, _ in live[topic]] == [s for s, _ in exported[topic]], topic
    cases = [
        (["export", str(raw_path), "--ros2", str(out)], f"{out} exists already"),
        (["export", str(tmp_path / "nope.mcap"), "--ros2", str(tmp_path / "b")],
         "nope.mcap: cannot open"),
        (["export", str(raw_path), "--ros2", str(tmp_path / "no" / "dir" / "b")],
         "does not exist"),
        (["export", str(raw_path), "--ros2", str(tmp_path / "c"), "--px-per-m", "0"],
         "px_per_m: must be a finite number > 0"),
    ]
    (tmp_path / "garbage.mcap").write_bytes(b"not an mcap" * 10)
    cases.append((["export", str(tmp_path / "garbage.mcap"), "--ros2", str(tmp_path / "d")],
                  "not an MCAP file"))
    for argv, message in cases:
        assert cli.main(argv) == 2, argv
        assert message in capsys.readouterr().err, argv
    assert not (tmp_path / "b").exists() and not (tmp_path / "c").exists()
    assert cli.main(["record", str(tmp_path / "r.mcap"), "--ros2", str(out)]) == 2
    assert f"--ros2: {out} exists already" in capsys.readouterr().err
