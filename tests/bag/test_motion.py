"""Odometry increments and scan matching (services/bag/motion.py)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from services.bag.motion import (
    ScanMatchConfig,
    ScanMatcher,
    increments_from_poses,
    interpolate_poses,
    self_echo_beams,
)
from services.types import ScanData


def test_increments_follow_design_kinematics() -> None:
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, math.pi / 2]])
    inc = increments_from_poses(poses, px_per_m=20)
    np.testing.assert_allclose(inc, [[0, 0, 0], [20, 0, 0], [0, math.pi / 2, 0]], atol=1e-12)


def test_increments_keep_the_sideways_step_so_the_poses_come_back() -> None:
    """A laser off the turning centre moves sideways while the robot turns: with the sideways
    step the map builder's integrated pose is the measured pose at every scan."""
    from services.odometry.core import MapBuilder

    k = np.arange(40)
    yaw = np.radians(4.0) * k                     # the robot turns 4 deg a scan
    poses = np.column_stack([0.03 * k + 0.4 * np.sin(yaw), 0.4 * (1 - np.cos(yaw)), yaw])
    inc = increments_from_poses(poses, px_per_m=20)
    assert np.abs(inc[1:, 2]).max() > 0.5         # px: a real sideways component
    mapper = MapBuilder()
    scan = ScanData(np.full(3, np.inf), np.array([-0.1, 0.0, 0.1]), 0.0, 100.0, 0.0)
    for seq, (d, w, s) in enumerate(inc):
        pose, _ = mapper.update(seq, float(d), float(w), scan, float(s))
        assert math.hypot(pose.x / 20 - poses[seq, 0], pose.y / 20 - poses[seq, 1]) < 1e-9
        assert abs(pose.theta_rad - poses[seq, 2]) < 1e-9


def test_interpolation_at_scan_stamps() -> None:
    table = np.array([[0.0, 0.0, 0.0, 0.0], [1.0, 2.0, 0.0, 0.2]])
    np.testing.assert_allclose(interpolate_poses(table, [0.5, 2.0]),
                               [[1.0, 0.0, 0.1], [2.0, 0.0, 0.2]])


def room_scan(x: float, y: float, yaw: float) -> ScanData:
    """A laser at (x, y, yaw) m in a 6 x 4 m room with a pillar, 20 px/m."""
    b = np.radians(np.arange(-135.0, 135.0, 0.5))
    walls = [((-2, -2), (4, -2)), ((4, -2), (4, 2)), ((4, 2), (-2, 2)), ((-2, 2), (-2, -2)),
             ((1, 0.5), (1.5, 0.5)), ((1.5, 0.5), (1.5, 1.0))]
    ranges = np.full(b.shape, np.inf)
    for k, a in enumerate(b + yaw):
        d = np.array([math.cos(a), math.sin(a)])
        for (x0, y0), (x1, y1) in walls:
            e = np.array([x1 - x0, y1 - y0])
            m = np.array([[d[0], -e[0]], [d[1], -e[1]]])
            if abs(np.linalg.det(m)) < 1e-12:
                continue
            t, u = np.linalg.solve(m, [x0 - x, y0 - y])
            if t > 0 and 0 <= u <= 1:
                ranges[k] = min(ranges[k], t * 20)
    return ScanData(ranges, b, 0.0, 200.0, 0.0)


def test_scan_matching_recovers_the_motion() -> None:
    truth = [(0.05 * k, 0.01 * k, math.radians(1.0) * k) for k in range(8)]
    poses = ScanMatcher().poses([room_scan(*p) for p in truth], px_per_m=20)
    np.testing.assert_allclose(poses, np.array(truth), atol=0.02)


def _relative(poses: np.ndarray) -> np.ndarray:
    """(N, 3) poses in the frame of the first (as ScanMatcher.poses gives them)."""
    x0, y0, yaw0 = poses[0]
    c, s = math.cos(yaw0), math.sin(yaw0)
    dx, dy = poses[:, 0] - x0, poses[:, 1] - y0
    return np.column_stack([c * dx + s * dy, -s * dx + c * dy, poses[:, 2] - yaw0])


def test_a_local_map_of_keyframes_drifts_less_than_the_last_keyframe_alone() -> None:
    # 100 scans 3 cm apart along a gentle S in the room, ranges with 1 cm of noise: each
    # keyframe's own error carries into every later match against it alone; against the
    # last 20 keyframes (the default) it is averaged away.
    rng = np.random.default_rng(7)
    k = np.arange(100)
    yaw = 0.5 * np.sin(k / 25.0)
    truth = np.column_stack([np.cumsum(0.03 * np.cos(yaw)) - 1.5,
                             np.cumsum(0.03 * np.sin(yaw)) - 0.5, yaw])
    scans = []
    for p in truth:
        scan = room_scan(*p)
        noisy = scan.ranges_px + rng.normal(0.0, 0.01 * 20, scan.ranges_px.shape)
        scans.append(replace(scan, ranges_px=noisy))
    want = _relative(truth)
    alone = ScanMatcher(ScanMatchConfig(map_keyframes=1)).poses(scans, px_per_m=20)
    local = ScanMatcher().poses(scans, px_per_m=20)
    assert ScanMatchConfig().map_keyframes == 20
    drift_alone = math.hypot(*(alone[-1, :2] - want[-1, :2]))
    drift_local = math.hypot(*(local[-1, :2] - want[-1, :2]))
    assert drift_local < 0.03 and drift_local < drift_alone / 3, (drift_local, drift_alone)
    with pytest.raises(ValueError, match="map_keyframes"):
        ScanMatchConfig(map_keyframes=0)


def _with_body(scan: ScanData, beams: slice, range_m: float) -> ScanData:
    ranges = scan.ranges_px.copy()
    ranges[beams] = range_m * 20  # the robot's own mast: the same echo in every scan
    return replace(scan, ranges_px=ranges)


def test_scan_matching_leaves_the_robots_own_echoes_out() -> None:
    # The room of the test above seen past a mast 0.4 m behind-right of the laser (beams
    # 0-29, the first 15 deg): those echoes move with the scanner. Matched with them, the
    # travel comes out short (pulled towards no motion); left out, it comes back.
    truth = np.array([(0.05 * k, 0.0, math.radians(1.5) * k) for k in range(10)])
    scans = [_with_body(room_scan(*p), slice(0, 30), 0.4) for p in truth]
    body = self_echo_beams(scans, px_per_m=20)
    assert np.flatnonzero(body).tolist() == list(range(30))
    # Against the last keyframe alone (the matcher this was first measured with; the local
    # map of the default pulls a little less, 0.96 cm here).
    alone = ScanMatchConfig(map_keyframes=1)
    matcher = ScanMatcher(alone)
    masked = matcher.poses(scans, px_per_m=20)
    assert matcher.self_echoes == 30
    np.testing.assert_allclose(masked, truth, atol=0.015)
    unmasked = ScanMatcher(replace(alone, self_echo_range_m=0.1)).poses(scans, px_per_m=20)
    assert unmasked[-1, 0] - truth[-1, 0] < -0.01
    assert abs(masked[-1, 0] - truth[-1, 0]) < 0.005
    default = ScanMatcher().poses(scans, px_per_m=20)  # the local map, masked
    assert abs(default[-1, 0] - truth[-1, 0]) < 0.005
    # Without a mast nothing is within a metre of the laser: no beam is left out.
    assert not self_echo_beams([room_scan(*p) for p in truth], px_per_m=20).any()


def test_near_echoes_that_move_or_come_and_go_are_the_world() -> None:
    truth = [(0.05 * k, 0.0, math.radians(1.5) * k) for k in range(20)]
    scans = [room_scan(*p) for p in truth]
    # A near wall the scanner drives towards: 0.6 m closing 2 cm a scan (beams 30-59).
    near = [_with_body(s, slice(30, 60), 0.6 - 0.02 * k) for k, s in enumerate(scans)]
    assert not self_echo_beams(near, px_per_m=20).any()
    # A still echo 0.4 m away in 17 of 20 scans and no echo at all in the other 3 (85 %,
    # below the 90 % a body needs).
    flicker = [_with_body(s, slice(30, 60), 0.4 if k % 7 else math.inf)
               for k, s in enumerate(scans)]
    assert not self_echo_beams(flicker, px_per_m=20).any()
    # In 19 of 20 (95 %) it is the robot's own.
    mostly = [_with_body(s, slice(30, 60), 0.4 if k != 5 else math.inf)
              for k, s in enumerate(scans)]
    assert np.flatnonzero(self_echo_beams(mostly, px_per_m=20)).tolist() == list(range(30, 60))


def test_travel_direction_of_a_sideways_laser() -> None:
    from services.bag.motion import travel_direction

    # The laser looks right of the robot: the robot's forward drive is the laser's +y.
    poses = np.array([[0.0, 0.1 * k, 0.0] for k in range(5)])
    assert travel_direction(poses) == pytest.approx(math.pi / 2)
    assert travel_direction(np.zeros((5, 3))) == 0.0
