"""The MBA object tracker (paper §2.2.1, Fig. 12) on hand-made edges."""

from __future__ import annotations

import math

import pytest

from services.classifiers.mba.tracker import ObjectTracker, TrackerConfig
from services.types import Segment

ROBOT = (0.0, 0.0)


def edge(x0: float, y0: float, x1: float, y1: float, beams: tuple[int, ...] = (0, 1)) -> Segment:
    dx, dy = x1 - x0, y1 - y0
    if abs(dx) < 1e-12:
        slope, intercept = math.inf, x0
    else:
        slope = dy / dx
        intercept = y0 - slope * x0
    return Segment(
        center=((x0 + x1) / 2, (y0 + y1) / 2),
        endpoints=((x0, y0), (x1, y1)),
        slope=slope,
        intercept=intercept,
        beams=beams,
    )


def test_ids_persist_while_objects_move_and_new_objects_get_new_ids() -> None:
    tracker = ObjectTracker()
    a = [t.id for t in tracker.update(0, [edge(20, 0, 20, 10), edge(-30, 40, -20, 40)], ROBOT)]
    assert a == [1, 2]
    ids = []
    for seq in range(1, 6):
        segs = [edge(-30 + 3 * seq, 40, -20 + 3 * seq, 40), edge(20, 3 * seq, 20, 10 + 3 * seq)]
        ids.append([t.id for t in tracker.update(seq, segs, ROBOT)])
    assert all(row == [2, 1] for row in ids)
    out = tracker.update(6, [edge(20, 18, 20, 28), edge(60, 60, 70, 60)], ROBOT)
    assert [t.id for t in out] == [1, 3]


def test_nearest_neighbour_is_one_to_one() -> None:
    tracker = ObjectTracker()
    tracker.update(0, [edge(10, 0, 10, 4), edge(10, 8, 10, 12)], ROBOT)
    # Both new centres are nearest to track 1's old centre; the assignment still splits them.
    out = tracker.update(1, [edge(10, 1, 10, 5), edge(10, 5, 10, 9)], ROBOT)
    assert sorted(t.id for t in out) == [1, 2]
    assert out[0].id == 1


def test_a_jump_beyond_the_gate_on_another_line_starts_a_new_track() -> None:
    tracker = ObjectTracker(TrackerConfig(gate_px=10.0))
    tracker.update(0, [edge(40, 0, 40, 10)], ROBOT)
    out = tracker.update(1, [edge(60, 20, 70, 20)], ROBOT)
    assert out[0].id == 2


def test_fig12_partly_occluded_edge_keeps_its_track_and_restarts_its_history() -> None:
    tracker = ObjectTracker(TrackerConfig(gate_px=8.0))
    for seq in range(3):
        tracker.update(seq, [edge(40, -20, 40, 20)], ROBOT)
    # The lower 30 px get hidden: the centre jumps 15 px along the same line.
    out = tracker.update(3, [edge(40.5, 10, 40.5, 20)], ROBOT)
    track = out[0]
    assert track.id == 1
    assert track.last.reacquired
    assert len(track.history) == 1
    # An edge at the same jump on a crossing line is a different object.
    tracker2 = ObjectTracker(TrackerConfig(gate_px=8.0))
    tracker2.update(0, [edge(40, -20, 40, 20)], ROBOT)
    assert tracker2.update(1, [edge(35, 15, 45, 17)], ROBOT)[0].id == 2


def test_lost_tracks_are_kept_then_retired() -> None:
    cfg = TrackerConfig(max_missed_samples=2)
    tracker = ObjectTracker(cfg)
    tracker.update(0, [edge(30, 0, 30, 8)], ROBOT)
    tracker.update(1, [], ROBOT)
    tracker.update(2, [], ROBOT)
    assert [t.state for t in tracker.tracks] == ["lost"]
    assert tracker.update(3, [edge(30, 1, 30, 9)], ROBOT)[0].id == 1
    for seq in range(4, 7):
        tracker.update(seq, [], ROBOT)
    assert tracker.tracks == []
    assert tracker.update(7, [edge(30, 1, 30, 9)], ROBOT)[0].id == 2


def test_ends_are_ordered_clockwise_first_as_seen_from_the_robot() -> None:
    tracker = ObjectTracker()
    # Behind the robot (the ring's wrap): given in either order, row 0 is the clockwise end.
    for order in ((-30.0, 5.0, -30.0, -5.0), (-30.0, -5.0, -30.0, 5.0)):
        tracker.reset()
        ends = tracker.update(0, [edge(*order)], ROBOT)[0].last.ends
        assert tuple(ends[0]) == (-30.0, 5.0)
        assert tuple(ends[1]) == (-30.0, -5.0)


def test_history_is_bounded_and_recent_selects_by_sample() -> None:
    tracker = ObjectTracker(TrackerConfig(history_samples=4))
    for seq in (0, 1, 2, 4, 5, 6):
        tracker.update(seq, [edge(30, 0, 30, 8)], ROBOT)
    track = tracker.tracks[0]
    assert [p.seq for p in track.history] == [2, 4, 5, 6]
    assert [p.seq for p in track.recent(3)] == [4, 5, 6]


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"gate_px": 0.0}, "gate_px"),
        ({"occlusion_angle_deg": 95.0}, "occlusion_angle_deg"),
        ({"occlusion_offset_px": -1.0}, "occlusion_offset_px"),
        ({"max_missed_samples": -1}, "max_missed_samples"),
        ({"history_samples": 1}, "history_samples"),
    ],
)
def test_config_checks_name_the_field(kwargs: dict[str, float], name: str) -> None:
    with pytest.raises(ValueError, match=name):
        TrackerConfig(**kwargs)  # type: ignore[arg-type]
