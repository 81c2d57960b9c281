"""StaClassifier end to end: the paper's STA scenes (Figs. 3c, 18-20), Table I in context,
the rear-sensor rule, the rotation freeze and extrapolation, other beam counts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.classifiers.registry import create
from services.classifiers.sta import StaClassifier, StaConfig
from services.types import Observation, PoseEstimate, ScanData
from sim.scenario import parse_scenario
from sim.sensor import beam_bearings_rad

from .sta_scenes import Frame, run_scenario

RING = beam_bearings_rad(24, 360.0)
INF = math.inf


def obs(seq: int, ranges: dict[int, float], v: float = 3.2, omega: float = 0.0,
        n: int = 24) -> Observation:
    r = np.full(n, INF)
    for k, value in ranges.items():
        r[k] = value
    scan = ScanData(r, beam_bearings_rad(n, 360.0), math.radians(10.0), 100.0, 5.0)
    return Observation(seq=seq, scan=scan, pose=PoseEstimate(0.0, 3.2 * seq, math.pi / 2, v,
                                                             omega))


def first_near(frames: list[Frame], owner: str, sensors: set[int]) -> int:
    for f in frames:
        for k in sensors:
            if f.sample.beam_owner[k] == owner and f.sample.ranges_px[k] < 42.4:
                return f.sample.seq
    raise AssertionError(f"{owner} never near on {sensors}")


def assert_no_static_reported(frames: list[Frame]) -> None:
    for f in frames:
        dynamic_ids = {o.id for o in f.sample.objects if o.dynamic}
        for k in f.dynamic_sensors:
            assert f.sample.beam_owner[k] in dynamic_ids, (f.sample.seq, int(k),
                                                           f.sample.beam_owner[k])


def first_detection(frames: list[Frame], owner: str) -> tuple[int, set[int], Frame]:
    for f in frames:
        mine = {int(k) for k in f.dynamic_sensors if f.sample.beam_owner[k] == owner}
        if mine:
            return f.sample.seq, mine, f
    raise AssertionError(f"{owner} never reported")


def near_truth(frame: Frame, owner: str, radius_px: float = 15.0) -> bool:
    obj = next(o for o in frame.sample.objects if o.id == owner)
    assert obj.circle is not None
    cx, cy, r = obj.circle
    return any(math.hypot(d.center[0] - cx, d.center[1] - cy) - r <= radius_px
               for d in frame.detections)


def test_registered_and_declared() -> None:
    sta = create("sta")
    assert isinstance(sta, StaClassifier)
    assert sta.inputs == frozenset({"scan", "pose"}) and sta.reports_static is False


def test_fig3c_static_wall_head_on_is_never_dynamic() -> None:
    frames = run_scenario("fig3c")
    assert all(not f.detections for f in frames)


@pytest.mark.parametrize(
    ("scene", "walker", "caption"),
    [("fig18", "walker", {13, 14}),
     ("fig19", "walker-right", {10}),
     ("fig19", "walker-left", {12}),
     ("fig20", "walker", {5})],
)
def test_paper_scene_dynamic_object_reported_on_time_by_the_captioned_sensors(
        scene: str, walker: str, caption: set[int]) -> None:
    frames = run_scenario(scene)
    front = {k + d for k in caption for d in (-1, 0, 1)} & set(range(5, 18))
    seq, sensors, frame = first_detection(frames, walker)
    assert sensors & front, sensors
    assert seq == first_near(frames, walker, front)
    assert near_truth(frame, walker)
    assert all(d.label == "dynamic" and 0.5 <= d.confidence <= 1 for d in frame.detections)
    assert_no_static_reported(frames)


def test_table_i_inherits_the_static_decision_of_the_centreward_sensor() -> None:
    sta = StaClassifier()
    # sensor 11 watches a static object close at 3.2 px/sample: [9, 9], static at near
    r = 103.0
    seq = 0
    while r >= 42.4:
        sta.classify(obs(seq, {11: r}))
        r -= 3.2
        seq += 1
    assert not sta.classify(obs(seq, {11: r}))
    # sensor 12 now suddenly reads near, comparable with 11: Table I row (0, 1, 1) -> 0
    assert not sta.classify(obs(seq + 1, {11: r - 3.2, 12: 38.0}))
    assert not sta.last_dynamic[12]


def test_sudden_near_next_to_free_space_is_dynamic() -> None:
    sta = StaClassifier()
    sta.classify(obs(0, {}))
    sta.classify(obs(1, {}))
    dets = sta.classify(obs(2, {5: 25.0}))  # Fig. 20: sensor 5, sensor 6 sees nothing
    assert dets and dets[0].beams is not None and 5 in dets[0].beams
    assert sta.last_dynamic[5]
    # the decision holds while the sensor stays near, and ends when it reads free space
    assert sta.classify(obs(3, {5: 24.0}))
    assert not sta.classify(obs(4, {}))


def test_first_sample_readings_have_no_past_and_are_not_decided() -> None:
    sta = StaClassifier()
    assert not sta.classify(obs(0, {11: 30.0}))
    assert not sta.classify(obs(1, {11: 27.0}))


def test_rear_sensor_rule_fires_on_far_to_medium() -> None:
    sta = StaClassifier()
    sta.classify(obs(0, {}))
    # an overtaker closing at 4 px/sample (object 6, robot 2 px/sample: §2.1's extremes)
    readings = [96.0, 92.0, 88.0, 84.0, 80.0, 76.0, 72.0]
    for i, r in enumerate(readings):
        assert not sta.classify(obs(1 + i, {23: r}))
    dets = sta.classify(obs(1 + len(readings), {23: 68.0}))
    assert dets and sta.last_dynamic[23]
    assert dets[0].confidence == pytest.approx(StaConfig().rear_confidence)
    # a rear object receding (the robot outrunning it) never fires
    sta = StaClassifier()
    sta.classify(obs(0, {}))
    for i, r in enumerate([60.0, 66.0, 75.0, 85.0]):
        assert not sta.classify(obs(1 + i, {22: r}))


@pytest.mark.parametrize("readings", [
    [71.6, 71.0, 71.5, 70.9, 71.4, 70.8],  # static object flickering across far|medium
    [80.1, 82.1, 59.3],  # receding, then the cone swept onto a nearer static object
])
def test_rear_rule_needs_an_average_decrease_not_flicker_or_a_jump(
        readings: list[float]) -> None:
    sta = StaClassifier()
    sta.classify(obs(0, {}))
    for i, r in enumerate(readings):
        # sensor 1's centre-ward neighbour 2 watches the same range, so no sudden near
        assert not sta.classify(obs(1 + i, {1: r})), (i, r)


def test_rear_sensor_sudden_near_is_checked_by_table_i() -> None:
    # an object crossing behind the robot: suddenly near in rear sensor 21, nothing next to it
    sta = StaClassifier()
    sta.classify(obs(0, {}))
    sta.classify(obs(1, {}))
    assert sta.classify(obs(2, {21: 30.0})) and sta.last_dynamic[21]
    # an overtaker moving forward from rear sensor 21 into 20 (its outward neighbour, seen
    # since the first sample) is left to the rear rule
    sta = StaClassifier()
    sta.classify(obs(0, {21: 36.0}))
    assert not sta.classify(obs(1, {21: 35.0, 20: 34.0}))
    # a static object drifting back into rear sensor 18 from sensor 17, which watched it
    # close in at the robot's speed ([9, 9], static), inherits that decision
    sta = StaClassifier()
    r, seq = 103.0, 0
    while r >= 42.4:
        sta.classify(obs(seq, {17: r}))
        r -= 3.2
        seq += 1
    assert not sta.classify(obs(seq, {17: r}))
    assert not sta.classify(obs(seq + 1, {17: r - 3.2, 18: 38.0}))
    assert not sta.last_dynamic[18]


def test_table_i_looks_back_over_the_blind_gap_between_cones() -> None:
    sta = StaClassifier()
    r = 103.0
    seq = 0
    while r >= 42.4:  # [9, 9] on sensor 11: static
        sta.classify(obs(seq, {11: r}))
        r -= 3.2
        seq += 1
    sta.classify(obs(seq, {11: r}))
    # the object's edge is in the gap: sensor 11 reads nothing when 12 picks it up
    sta.classify(obs(seq + 1, {}))
    assert not sta.classify(obs(seq + 2, {12: 33.0}))
    # beyond the window the neighbour's reading no longer counts: sudden near is dynamic
    window = StaConfig().neighbour_window_samples
    sta.classify(obs(seq + 3, {}))
    for i in range(window + 1):
        sta.classify(obs(seq + 4 + i, {}))
    assert sta.classify(obs(seq + 5 + window, {13: 30.0}))


def test_a_perceived_object_stays_reported_while_it_is_followed() -> None:
    sta = StaClassifier()
    sta.classify(obs(0, {}))
    sta.classify(obs(1, {}))
    assert sta.classify(obs(2, {5: 40.0}))  # Fig. 20: sudden near on sensor 5, dynamic
    # it recedes into medium (the sensor's decision is over) and is still reported ...
    assert sta.classify(obs(3, {5: 44.0}))
    assert sta.classify(obs(4, {5: 48.0}))
    # ... moves on into sensor 4's cone, which takes it over ...
    assert sta.classify(obs(5, {4: 51.0}))
    assert sta.last_dynamic[4] and not sta.last_dynamic[5]
    # ... and is dropped when the sensor jumps to something else
    assert not sta.classify(obs(6, {4: 90.0}))


def test_rotation_freezes_and_extrapolates_the_unfinished_voc() -> None:
    sta = StaClassifier()
    sta.classify(obs(0, {}))
    # a head-on object closing at 10 px/sample: [3, 0] so far, then the robot turns
    for i, r in enumerate([96.0, 86.0, 76.0]):
        assert not sta.classify(obs(1 + i, {11: r}))
    turn = math.radians(10.0)
    dets = sta.classify(obs(4, {11: 40.0}, omega=turn))  # reading while turning is ignored
    assert dets and dets[0].beams is not None and 11 in dets[0].beams
    assert tuple(sta.vocs[11]) == (3, 3)  # 66, 56, 46 medium, then 36 near, extrapolated
    # reported once; readings while turning are frozen out
    assert not sta.classify(obs(5, {11: 20.0}, omega=turn))
    # after the turn everything starts afresh: the near reading is inherited, not a decision
    assert not sta.classify(obs(6, {11: 30.0}))
    assert not sta.classify(obs(7, {11: 27.0}))


def test_rotation_does_not_invent_a_static_approach() -> None:
    sta = StaClassifier()
    sta.classify(obs(0, {}))
    r = 99.0
    for i in range(6):
        sta.classify(obs(1 + i, {11: r}))
        r -= 3.2
    assert not sta.classify(obs(7, {}, omega=math.radians(10.0)))


def test_other_beam_counts_work_and_reset_forgets() -> None:
    sta = StaClassifier()
    sta.classify(obs(0, {}, n=360))
    dets = sta.classify(obs(1, {100: 30.0, 101: 30.5}, n=360))
    assert dets and sta.last_dynamic[100]
    sta.classify(obs(2, {}))  # back to the 24-ring: state follows the beam count
    assert len(sta.last_dynamic) == 24
    sta.reset()
    assert not sta.classify(obs(3, {11: 30.0}))


def test_rotating_scenario_runs_without_reports_while_turning() -> None:
    sc = parse_scenario({
        "name": "sta-turn", "samples": 30, "seed": 1,
        "robot": {"start": [200.0, 40.0, 90.0], "script": [[0, 3.0, 0.0], [12, 2.0, 8.0]]},
        "obstacle": [{"id": "box", "polygon": [[150, 150], [250, 150], [250, 156],
                                                [150, 156]]}],
    })
    frames = run_scenario(sc)
    assert_no_static_reported(frames)


def test_config_checks() -> None:
    with pytest.raises(ValueError, match="decision_threshold"):
        StaConfig(decision_threshold=1.0)
    with pytest.raises(ValueError, match="rotation_threshold_rad"):
        StaConfig(rotation_threshold_rad=0.0)
    with pytest.raises(ValueError, match="rear_confidence"):
        StaConfig(rear_confidence=0.0)
    with pytest.raises(ValueError, match="rear_min_closing_px"):
        StaConfig(rear_min_closing_px=-1.0)
    with pytest.raises(ValueError, match="rear_max_step_px"):
        StaConfig(rear_max_step_px=0.0)
    with pytest.raises(ValueError, match="neighbour_window_samples"):
        StaConfig(neighbour_window_samples=-1)
