"""MbaClassifier (paper §2.2): the contract, synthetic observations, and the paper scenarios."""

from __future__ import annotations

import collections
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from services.classifiers import registry
from services.classifiers.mba import MbaClassifier, MbaConfig
from services.types import Observation, PoseEstimate, ScanData, Segment

# No beams: the synthetic edges below carry no scan evidence, so every end counts as the
# object's corner (the paper's view); the clip test is exercised in test_mba_ends.py and on
# the paper scenes at the end of this file.
SCAN = ScanData(
    ranges_px=np.zeros(0),
    bearings_rad=np.zeros(0),
    cone_rad=math.radians(10.0),
    max_range_px=100.0,
    sensor_radius_px=5.0,
)
PAPER = Path(__file__).resolve().parents[2] / "sim" / "scenarios" / "paper"


def edge(x0: float, y0: float, x1: float, y1: float, n_beams: int = 6) -> Segment:
    dx, dy = x1 - x0, y1 - y0
    slope = math.inf if abs(dx) < 1e-12 else dy / dx
    intercept = x0 if math.isinf(slope) else y0 - slope * x0
    return Segment(
        center=((x0 + x1) / 2, (y0 + y1) / 2),
        endpoints=((x0, y0), (x1, y1)),
        slope=slope,
        intercept=intercept,
        beams=tuple(range(n_beams)),
    )


def obs(seq: int, pose: tuple[float, float, float], segments: list[Segment]) -> Observation:
    return Observation(seq=seq, scan=SCAN, pose=PoseEstimate(*pose), segments=tuple(segments))


def test_contract() -> None:
    assert MbaClassifier.name == "mba"
    assert MbaClassifier.inputs == frozenset({"scan", "pose", "features"})
    assert registry.load("mba") is MbaClassifier
    with pytest.raises(ValueError, match="hold_samples"):
        MbaConfig(hold_samples=-1)
    with pytest.raises(ValueError, match="gap_factor"):
        MbaConfig(gap_factor=-1.0)
    with pytest.raises(ValueError, match="line_angle_tol_deg"):
        MbaConfig(line_angle_tol_deg=90.0)


def test_gliding_edge_is_dynamic_by_pemd_and_static_edges_stay_static() -> None:
    clf = MbaClassifier()
    labels: dict[int, list[str]] = collections.defaultdict(list)
    fired: set[str] = set()
    for seq in range(12):
        # Robot drives up at 3 px/sample turning 6°/sample; a dense fan sees a 10 px bar at
        # x = 40 glide up at 3.5 px/sample and a static 20 px wall at x = -40.
        pose = (0.0, 3.0 * seq, math.radians(90 + 6 * seq))
        bar = edge(40.0, 20 + 3.5 * seq, 40.0, 30 + 3.5 * seq)
        wall = edge(-40.0, 30.0, -40.0, 50.0, n_beams=12)
        dets = clf.classify(obs(seq, pose, [bar, wall]))
        for det, dec in zip(dets, clf.decisions, strict=True):
            assert det.track is not None and 0.0 <= det.confidence <= 1.0
            labels[det.track].append(det.label)
            if det.track == 1:
                fired.update(dec.fired_by)
    assert labels[1][-1] == "dynamic" and "pemd" in fired
    assert set(labels[2]) == {"static"}


def test_approaching_object_is_dynamic_by_pdmd_while_the_robot_turns() -> None:
    clf = MbaClassifier()
    last = None
    for seq in range(10):
        pose = (0.0, 0.0, math.radians(9.0 * seq))  # turning on the spot
        approaching = edge(-5.0, 60 - 2.0 * seq, 5.0, 60 - 2.0 * seq, n_beams=2)
        static = edge(50.0, -5.0, 50.0, 5.0, n_beams=2)
        dets = clf.classify(obs(seq, pose, [approaching, static]))
        last = {d.track: (d.label, dec) for d, dec in zip(dets, clf.decisions, strict=True)}
    assert last is not None
    assert last[1][0] == "dynamic" and last[1][1].first_fired_by == ("pdmd",)
    assert last[2][0] == "static"


def test_dynamic_verdict_is_held_then_released_and_seq_restart_resets() -> None:
    clf = MbaClassifier(MbaConfig(hold_samples=3))
    labels = []
    for seq in range(20):
        y = 60 - 2.5 * min(seq, 8)  # approaches, then stops at sample 8
        dets = clf.classify(obs(seq, (0.0, 0.0, 0.0), [edge(-5.0, y, 5.0, y, n_beams=2)]))
        labels.append(dets[0].label)
    assert "dynamic" in labels[:10]
    assert labels[-1] == "static"
    dets = clf.classify(obs(0, (0.0, 0.0, 0.0), [edge(-5.0, 60, 5.0, 60, n_beams=2)]))
    assert dets[0].track == 1 and dets[0].label == "static"


def test_merge_with_a_static_object_hands_over_no_dynamic_verdict() -> None:
    """Tracker merges: an approaching object (dynamic by PDMD) runs into a static post and the
    two become one edge, nearer the object's track; that track wins the edge by nearest
    neighbour but must not carry its held dynamic verdict onto what is now mostly the post."""
    clf = MbaClassifier()
    post = edge(40.0, -1.0, 40.0, 1.0, n_beams=2)
    merged = edge(35.0, 9.0, 45.0, 9.0, n_beams=3)
    merged_labels: list[str] = []
    object_track = None
    for seq in range(18):
        y = 60.0 - 4.0 * seq
        if y > 12.0:
            dets = clf.classify(obs(seq, (0.0, 0.0, 0.0), [post, edge(35.0, y, 45.0, y, 2)]))
            object_track = dets[1].track
            assert seq < 9 or dets[1].label == "dynamic", seq
        else:
            dets = clf.classify(obs(seq, (0.0, 0.0, 0.0), [merged]))
            assert clf.decisions[0].track == object_track  # the nearer track took the edge
            merged_labels.append(dets[0].label)
    assert merged_labels and set(merged_labels) == {"static"}


# --------------------------------------------------------------------------------------------
# The paper scenarios through sim -> MapBuilder -> extract_features -> MbaClassifier.


def run_scenario(name: str, beams: int | None = None) -> dict[str, dict[str, object]]:
    """Per truth object (the owner of most of an edge's beams): how many samples it was
    labelled dynamic and static, whether each scheme ever fired on it, and the schemes of the
    first sample that fired. ``beams``: re-sensed with a full-circle laser fan of that many."""
    features = pytest.importorskip("services.features.core")
    odometry = pytest.importorskip("services.odometry.core")
    from sim.scenario import SensorSpec, load_scenario
    from sim.simulation import Simulation

    scenario = load_scenario(PAPER / f"{name}.toml")
    if beams is not None:
        scenario = dataclasses.replace(
            scenario, sensor=SensorSpec(count=beams, cone_deg=0.0, fov_deg=360.0)
        )
    sim = Simulation(scenario)
    x, y, heading_deg = scenario.robot.start
    builder = odometry.MapBuilder(
        odometry.MapBuilderConfig(start_pose=(x, y, math.radians(heading_deg)))
    )
    clf = MbaClassifier()
    seen: dict[str, dict[str, object]] = collections.defaultdict(
        lambda: {"dynamic": 0, "static": 0, "first": None, "pemd": False, "pdmd": False}
    )
    while not sim.done:
        s = sim.step()
        scan = ScanData(s.ranges_px, s.bearings_rad, s.cone_rad, s.max_range_px,
                        s.sensor_radius_px)
        pose, points = builder.update(s.seq, s.d_forward_px, s.d_theta_rad, scan)
        xy = np.full((len(s.ranges_px), 2), np.nan)
        now = points[points[:, 2] == s.seq]
        xy[now[:, 3].astype(int)] = now[:, :2]
        segments = features.extract_features(scan, xy)
        dets = clf.classify(Observation(s.seq, scan, pose, points, tuple(segments)))
        for seg, det, dec in zip(segments, dets, clf.decisions, strict=True):
            owner = collections.Counter(s.beam_owner[b] for b in seg.beams).most_common(1)[0][0]
            if owner is None:
                continue
            rec = seen[owner]
            rec[det.label] = int(rec[det.label]) + 1  # type: ignore[call-overload]
            for scheme in dec.fired_by:
                rec[scheme] = True
            if rec["first"] is None and dec.fired_by:
                rec["first"] = dec.fired_by
    return dict(seen)


def dynamic(rec: dict[str, object]) -> int:
    return int(rec["dynamic"])  # type: ignore[call-overload]


def test_fig21_rear_walker_is_dynamic_while_the_robot_turns_and_statics_stay_static() -> None:
    seen = run_scenario("fig21")
    walker = seen["walker"]
    assert dynamic(walker) >= 24 and walker["first"] == ("pdmd",)  # 25 of 32 measured
    # Without the clipped-end test (MbaConfig(clip_aware=False)) the wall ahead was dynamic in
    # 15 of 41 samples and box-right in 5 of 36 while the robot turned (§3.2 limitation 2).
    for static in ("wall-ahead", "box-right", "post-west"):
        assert dynamic(seen[static]) == 0, static


def test_fig22_objects_1_2_by_pemd_3_by_pdmd_and_the_static_ones_stay_static() -> None:
    seen = run_scenario("fig22")
    for moving in ("1", "2", "3"):
        assert dynamic(seen[moving]) > 0, moving
    # The caption: 1 and 2 identified through MBA-PEMD, 3 through MBA-PDMD; and PDMD never
    # fires on the two that glide along their edges at a constant distance from the path.
    assert seen["1"]["first"] == ("pemd",) and not seen["1"]["pdmd"]
    assert seen["2"]["first"] == ("pemd",) and not seen["2"]["pdmd"]
    assert seen["3"]["first"] == ("pdmd",)
    assert dynamic(seen["box-4"]) == 0
    assert dynamic(seen["post-5"]) == 0


def test_fig28_bar_b_is_lost_in_a_on_the_ring_but_found_with_a_dense_fan() -> None:
    """§3.2.2: with A and B on one line the ring's MBA cannot tell B from A; a 360-beam fan
    separates them and PEMD sees B glide (measured: 0/30 on the ring, 26/30 on the fan)."""
    ring = run_scenario("fig28")
    assert all(dynamic(rec) == 0 for rec in ring.values())
    fan = run_scenario("fig28", beams=360)
    assert dynamic(fan["B"]) >= 20 and dynamic(fan["A"]) == 0
