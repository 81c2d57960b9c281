"""Clipped ends (§3.2 limitation 2) and what PEMD, PDMD and the tracker do with them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.classifiers.mba import ObjectTracker, pemd_over_history
from services.classifiers.mba.ends import NO_EVIDENCE, EndConfig, examine_ends
from services.classifiers.mba.pdmd import pdmd_line_rates, pdmd_rates
from services.types import PoseEstimate, ScanData, Segment

RING_BEARINGS = np.radians((np.arange(24) - 11) * 15.0)
POSE = PoseEstimate(0.0, 0.0, 0.0)  # robot at the origin looking along +x: beam 11
WALL_X = 40.0


def wall_scan(
    y_lo: float, y_hi: float, max_range: float = 100.0, bearings: np.ndarray = RING_BEARINGS
) -> tuple[ScanData, tuple[int, ...]]:
    """Single-ray beams from the rim (radius 5) against the face x = WALL_X, y in [y_lo, y_hi];
    returns the scan and the beams that hit it."""
    ranges = np.full(len(bearings), np.inf)
    hit = []
    for k, b in enumerate(bearings):
        if math.cos(b) <= 1e-9:
            continue
        r = (WALL_X - 5.0 * math.cos(b)) / math.cos(b)
        y = WALL_X * math.tan(b)
        if y_lo <= y <= y_hi and r <= max_range:
            ranges[k] = r
            hit.append(k)
    scan = ScanData(ranges, bearings.copy(), 0.0, max_range, 5.0)
    return scan, tuple(hit)


def wall_segment(beams: tuple[int, ...], bearings: np.ndarray = RING_BEARINGS) -> Segment:
    ys = [WALL_X * math.tan(bearings[k]) for k in beams]
    return Segment(
        center=(WALL_X, (ys[0] + ys[-1]) / 2),
        endpoints=((WALL_X, ys[0]), (WALL_X, ys[-1])),
        slope=math.inf,
        intercept=WALL_X,
        beams=beams,
    )


def test_a_bar_that_ends_between_beams_has_true_ends_known_to_the_next_beam() -> None:
    scan, beams = wall_scan(-15.0, 15.0)
    assert beams == (10, 11, 12)
    info = examine_ends(wall_segment(beams), scan, POSE)
    assert info.clipped == (False, False)
    # The corner lies between the end (beam 10 at 40·tan 15°) and beam 9's hit (40·tan 30°).
    expected = WALL_X * (math.tan(math.radians(30)) - math.tan(math.radians(15)))
    assert info.quantum_px == pytest.approx((expected, expected), abs=1e-6)


def test_a_wall_that_runs_out_of_range_has_clipped_ends() -> None:
    scan, beams = wall_scan(-500.0, 500.0, max_range=60.0)
    assert beams == (8, 9, 10, 11, 12, 13, 14)
    info = examine_ends(wall_segment(beams), scan, POSE)
    assert info.clipped == (True, True)
    assert info.quantum_px == (math.inf, math.inf)
    # With a longer range the same wall is seen out to beams 7 and 15 (60°), and beam 6 (75°)
    # would meet it at 150 px: still beyond the range, still clipped.
    scan, beams = wall_scan(-500.0, 500.0, max_range=100.0)
    assert examine_ends(wall_segment(beams), scan, POSE).clipped == (True, True)


def test_an_occluder_or_the_same_face_running_on_clips_that_end_only() -> None:
    scan, beams = wall_scan(-15.0, 15.0)
    segment = wall_segment(beams)
    occluded = scan.ranges_px.copy()
    occluded[9] = 20.0  # something in front, on beam 9
    assert examine_ends(segment, ScanData(occluded, scan.bearings_rad, 0.0, 100.0, 5.0),
                        POSE).clipped == (True, False)
    running_on = scan.ranges_px.copy()
    b = RING_BEARINGS[13]
    running_on[13] = (WALL_X - 5.0 * math.cos(b)) / math.cos(b)  # beam 13 on the same line
    assert examine_ends(segment, ScanData(running_on, scan.bearings_rad, 0.0, 100.0, 5.0),
                        POSE).clipped == (False, True)
    behind = scan.ranges_px.copy()
    behind[9] = 80.0  # beam 9 passes the bar's corner and echoes from far behind it
    assert examine_ends(segment, ScanData(behind, scan.bearings_rad, 0.0, 100.0, 5.0),
                        POSE).clipped == (False, False)


def test_the_edge_of_a_fan_clips_and_no_scan_means_no_evidence() -> None:
    fan = np.radians(np.linspace(-30.0, 30.0, 7))
    scan, beams = wall_scan(-500.0, 500.0, bearings=fan)
    assert beams == tuple(range(7))
    assert examine_ends(wall_segment(beams, fan), scan, POSE).clipped == (True, True)
    empty = ScanData(np.zeros(0), np.zeros(0), 0.0, 100.0, 5.0)
    assert examine_ends(wall_segment((10, 11, 12)), empty, POSE) == NO_EVIDENCE
    with pytest.raises(ValueError, match="beyond_margin_px"):
        EndConfig(beyond_margin_px=-1.0)


def test_pemd_ignores_a_direction_whose_moving_end_is_clipped() -> None:
    t = np.arange(5)
    rear = np.c_[np.zeros(5), 3.0 * t]  # a 10 px edge gliding up at 3 px/sample
    front = rear + [0.0, 10.0]
    assert pemd_over_history(t, rear, front).direction == "rear_to_front"
    # The rear end leads the crossing; a clipped rear end is no evidence, a clipped front is.
    assert not pemd_over_history(t, rear, front, rear_valid=[False] * 5).dynamic
    assert pemd_over_history(t, rear, front, front_valid=[False] * 5).dynamic
    one_gap = [True, True, False, True, True]
    assert pemd_over_history(t, rear, front, rear_valid=one_gap).dynamic  # pairs around it
    with pytest.raises(ValueError, match="rear_valid"):
        pemd_over_history(t, rear, front, rear_valid=[True])


def test_pdmd_to_a_line_is_exact_for_a_static_wall_on_an_arc_and_sees_an_approach() -> None:
    t = np.arange(6)
    heading = np.radians(8.0) * t  # an arc of radius ~21 px at 3 px/sample
    robot = np.c_[np.cumsum(3.0 * np.cos(heading)), np.cumsum(3.0 * np.sin(heading))]
    point = np.c_[np.full(6, 80.0), np.zeros(6)]
    direction = np.tile([0.0, 1.0], (6, 1))
    s_bar, s_hat = pdmd_line_rates(t, point, direction, robot)
    assert s_bar == pytest.approx(s_hat, abs=1e-9) and s_bar > 1.0
    # A point that slides along the wall with the robot (the centre of an edge clipped at both
    # ends, while the robot drives along it) keeps its distance, where a static point would
    # recede: to Eq. (1)'s point model that is an approach. The line does not slide.
    along = np.c_[np.full(6, 80.0), np.zeros(6)]
    drive = np.c_[np.zeros(6), 3.0 * t]
    s_bar_pt, s_hat_pt = pdmd_rates(t, along + drive - [0.0, 30.0], drive)  # behind
    assert s_bar_pt - s_hat_pt > 1.0
    s_bar, s_hat = pdmd_line_rates(t, along, direction, drive)
    assert s_bar == pytest.approx(s_hat, abs=1e-9)
    approaching = point - np.c_[2.0 * t, np.zeros(6)]
    s_bar, s_hat = pdmd_line_rates(t, approaching, direction, robot)
    assert s_bar - s_hat == pytest.approx(2.0, abs=1e-9)
    with pytest.raises(ValueError, match="non-zero"):
        pdmd_line_rates(t, point, np.zeros((6, 2)), robot)


def seg(x0: float, y0: float, x1: float, y1: float, beams: tuple[int, ...]) -> Segment:
    slope = (y1 - y0) / (x1 - x0) if x1 != x0 else math.inf
    return Segment(((x0 + x1) / 2, (y0 + y1) / 2), ((x0, y0), (x1, y1)), slope,
                   x0 if math.isinf(slope) else y0 - slope * x0, beams)


def test_tracker_keeps_end_flags_with_their_ends_and_marks_contested_merges() -> None:
    tracker = ObjectTracker()
    # Endpoints listed counter-clockwise first: the tracker reorders ends and flags together.
    wall = seg(40.0, 10.0, 40.0, -10.0, (12, 11, 10))
    (track,) = tracker.update(0, [wall], (0.0, 0.0), 0.0, [(True, False)], [(math.inf, 4.0)])
    assert track.last.ends[0][1] == -10.0
    assert track.last.end_clipped == (False, True)
    assert track.last.end_quantum_px == (4.0, math.inf)
    with pytest.raises(ValueError, match="end_clipped"):
        tracker.update(1, [wall], (0.0, 0.0), 0.0, [])

    tracker = ObjectTracker()
    a, b = seg(40.0, -2.0, 40.0, 2.0, (11,)), seg(40.0, 14.0, 40.0, 18.0, (12,))
    ta, tb = tracker.update(0, [a, b], (0.0, 0.0))
    tracker.update(1, [a, b], (0.0, 0.0))
    (winner,) = tracker.update(2, [seg(40.0, 5.0, 40.0, 11.0, (11, 12))], (0.0, 0.0))
    loser = tb if winner is ta else ta
    assert winner.last.contested_by == (loser.id,)
    assert len(winner.history) == 3
    tracker.restart(winner.id)
    assert len(winner.history) == 1 and winner.last.seq == 2
