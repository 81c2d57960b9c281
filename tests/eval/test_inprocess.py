"""The in-process runner on a tiny hand-built scenario, with rule-based test classifiers."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import ClassVar

import numpy as np
import pytest

from deploy.inprocess import avoidance_controller, run_scenario
from services.classifiers.base import Classifier, Input
from services.convert import window_points_xy
from services.fusion.core import FusedTrack
from services.types import Detection, Observation, PoseEstimate, Segment
from sim.scenario import Scenario, parse_scenario

X0, Y0 = 200.0, 200.0
SAMPLES = 12
TURN_FROM = 5  # the step 5 -> 6 is the first turn, so samples 6.. are rotating


def tiny_scenario(turn_deg: float = 3.0) -> Scenario:
    """A robot standing still (then turning in place) between a box and a walker.

    The box is on the robot's right (world x > X0), the walker on its left (x < X0), walking
    slowly along +y so it stays on the left and within range all run long.
    """
    return parse_scenario(
        {
            "name": "tiny",
            "samples": SAMPLES,
            "seed": 1,
            "robot": {
                "start": [X0, Y0, 90.0],
                "script": [[0, 0.0, 0.0], [TURN_FROM, 0.0, turn_deg]],
            },
            "obstacle": [
                {"id": "box", "polygon": [[X0 + 25, Y0 - 15], [X0 + 35, Y0 - 15],
                                          [X0 + 35, Y0 + 15], [X0 + 25, Y0 + 15]]},
                {"id": "walker", "circle": [X0 - 30, Y0, 6.0], "velocity": [0.0, 0.5]},
            ],
        },
        "test_inprocess",
    )


class LeftIsMoving(Classifier):
    """Reports the echo points of this sample: those left of the robot (world x below the
    robot's estimated x) as one dynamic object at their mean (one report per object, as
    design §7 scores one to one), every other point as static. Silent on its first sample,
    like a windowed method."""

    name: ClassVar[str] = "left"
    inputs: ClassVar[frozenset[Input]] = frozenset({"pose", "points"})

    def __init__(self) -> None:
        self.seen = 0
        self.segments_seen: list[int] = []

    def reset(self) -> None:
        self.seen = 0
        self.segments_seen = []

    def classify(self, obs: Observation) -> list[Detection]:
        self.seen += 1
        self.segments_seen.append(len(obs.segments))
        if self.seen == 1:
            return []
        rows = obs.points[obs.points[:, 2] == obs.seq][:, :2]
        left = rows[rows[:, 0] < obs.pose.x]
        out = [
            Detection(center=(float(x), float(y)), label="static", confidence=1.0)
            for x, y in rows[rows[:, 0] >= obs.pose.x]
        ]
        if len(left):
            mean = left.mean(axis=0)
            out.append(Detection((float(mean[0]), float(mean[1])), "dynamic", 1.0))
        return out


class SegmentsAreStatic(Classifier):
    """Reports every feature-extractor segment as static (never scores, checks the wiring)."""

    name: ClassVar[str] = "segs"
    inputs: ClassVar[frozenset[Input]] = frozenset({"features"})

    def __init__(self) -> None:
        self.points_seen: list[int] = []

    def classify(self, obs: Observation) -> list[Detection]:
        self.points_seen.append(obs.points.shape[0])
        return [Detection(center=s.center, label="static", confidence=0.5) for s in obs.segments]


def test_window_points_xy_places_rows_on_their_beams() -> None:
    window = np.array([[1.0, 2.0, 3, 0], [5.0, 6.0, 4, 2], [7.0, 8.0, 4, 0]])
    xy = window_points_xy(window, 4, 3)
    assert np.array_equal(xy[0], [7.0, 8.0]) and np.array_equal(xy[2], [5.0, 6.0])
    assert np.isnan(xy[1]).all()
    assert np.isnan(window_points_xy(np.zeros((0, 4)), 0, 2)).all()


def test_window_points_xy_rejects_bad_beam() -> None:
    with pytest.raises(ValueError, match="beam"):
        window_points_xy(np.array([[0.0, 0.0, 1, 5]]), 1, 3)


def test_runner_exact_counts_and_rotation_split() -> None:
    left, segs = LeftIsMoving(), SegmentsAreStatic()
    calls: list[tuple[int, int]] = []
    result = run_scenario(tiny_scenario(), [left, segs], progress=lambda d, n: calls.append((d, n)))

    # premises of the expected counts: both objects echo at every sample, and the robot
    # turns (true omega 3 deg/sample) exactly from sample TURN_FROM + 1 on
    assert [f.seq for f in result.frames] == list(range(SAMPLES))
    assert all(f.observed == {"box", "walker"} for f in result.frames)
    rotating = [abs(f.omega_rad) > math.radians(2.0) for f in result.frames]
    assert rotating == [t > TURN_FROM for t in range(SAMPLES)]

    score = result.score()["left"]
    o, st, rot = score.overall, score.straight, score.rotating
    # sample 0: walker (already moving: constant velocity) missed -> FN; then TP every sample;
    # the box is observed and never called dynamic -> TN every sample
    assert (o.tp, o.fp, o.fn, o.tn) == (SAMPLES - 1, 0, 1, SAMPLES)
    assert (st.tp, st.fp, st.fn, st.tn) == (TURN_FROM, 0, 1, TURN_FROM + 1)
    assert (rot.tp, rot.fp, rot.fn, rot.tn) == (SAMPLES - TURN_FROM - 1, 0, 0,
                                                 SAMPLES - TURN_FROM - 1)
    assert o.time_to_detect == 1.0 and st.delays_samples == (1,) and o.missed == 0

    # the segments-only method reports statics: all TN for the box, FN for the walker
    seg_score = result.score()["segs"].overall
    assert (seg_score.tp, seg_score.fp, seg_score.fn, seg_score.tn) == (0, 0, SAMPLES, SAMPLES)

    # each method got exactly the inputs it declared
    assert left.segments_seen == [0] * SAMPLES
    assert segs.points_seen == [0] * SAMPLES
    assert sum(len(d) for d in result.detections["segs"]) > 0

    assert result.methods == ("left", "segs")
    assert all(len(result.compute_ms[m]) == SAMPLES for m in result.methods)
    assert all(t >= 0.0 for m in result.methods for t in result.compute_ms[m])
    assert calls == [(t + 1, SAMPLES) for t in range(SAMPLES)]
    assert result.collisions == 0
    # the walker's rim is nearest at sample 0: 30 - 6 - 5 px
    assert result.min_clearance_px == pytest.approx(19.0)


def test_runner_is_deterministic_and_resets_classifiers() -> None:
    left = LeftIsMoving()
    first = run_scenario(tiny_scenario(), [left])
    second = run_scenario(tiny_scenario(), [left])
    assert first.frames == second.frames
    assert first.detections == second.detections


def test_controller_seam_drives_the_robot() -> None:
    poses: list[PoseEstimate] = []

    def spin(
        pose: PoseEstimate, segments: Sequence[Segment], tracks: Sequence[FusedTrack]
    ) -> tuple[float, float]:
        poses.append(pose)
        return (0.0, math.radians(10.0))

    result = run_scenario(tiny_scenario(turn_deg=0.0), [LeftIsMoving()], controller=spin)
    assert len(poses) == SAMPLES
    # sample 0 never moves; every later step follows the controller, not the script
    assert [round(math.degrees(f.omega_rad)) for f in result.frames] == [0] + [10] * (SAMPLES - 1)


def test_duplicate_method_names_are_rejected() -> None:
    with pytest.raises(ValueError, match="unique"):
        run_scenario(tiny_scenario(), [LeftIsMoving(), LeftIsMoving()])


def test_fusion_is_recorded_as_fused() -> None:
    fusion_core = pytest.importorskip("services.fusion.core")
    # The majority rule follows a lone method; the default track rule weighs an unknown
    # plugin's vote moderately against its prior and a 0.5 px/sample walker's slow motion,
    # and would (rightly) not: this test is about how fusion's output is recorded.
    fusion = fusion_core.Fusion(fusion_core.FusionConfig(vote_rule="majority"))
    result = run_scenario(tiny_scenario(), [LeftIsMoving()], fusion=fusion)
    assert result.methods == ("left", "fused")
    assert len(result.detections["fused"]) == SAMPLES
    fused = result.score()["fused"].overall
    # one method voting dynamic on the walker: fusion follows it (after track confirmation)
    assert fused.tp > 0 and fused.fp == 0



def test_closed_loop_avoids_what_the_open_loop_hits() -> None:
    """fig27 straight at its goal hits both walkers; with the avoidance controller it does not."""
    from pathlib import Path

    from services.classifiers import registry
    from services.fusion.core import Fusion
    from sim.scenario import load_scenario

    scenario = load_scenario(
        Path(__file__).resolve().parents[2] / "sim" / "scenarios" / "paper" / "fig27.toml"
    )
    open_loop = run_scenario(scenario, [registry.create("kf")], fusion=Fusion())
    closed = run_scenario(
        scenario,
        [registry.create("kf")],
        fusion=Fusion(),
        controller=avoidance_controller(scenario),
    )
    assert open_loop.collisions > 0
    assert closed.collisions == 0
    assert closed.min_clearance_px > 0
    with pytest.raises(ValueError, match="scripted"):
        avoidance_controller(tiny_scenario())
