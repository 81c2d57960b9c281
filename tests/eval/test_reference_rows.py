"""design §7 reference rows: ``all-dynamic`` (the floor) and ``oracle`` (per segment), on
hand-built frames and on a small scene through the in-process runner, and the recorder's
segment bookkeeping that gives the pipeline path the same rows."""

from __future__ import annotations

import pytest

from deploy.inprocess import run_scenario
from deploy.recorder import FEATURES, RunAccumulator
from deploy.results import ALL_DYNAMIC, ORACLE, RunResult, eval_json, format_table
from protocol import Feature, Features
from sim.scoring import (
    TruthFrame,
    TruthObject,
    all_dynamic_reports,
    oracle_reports,
    score_run,
)
from tests.eval.test_inprocess import SAMPLES, tiny_scenario

BOX = TruthObject("box", dynamic=False, polygon=((0, 0), (20, 0), (20, 10), (0, 10)))
WALKER = TruthObject("walker", dynamic=True, circle=(100.0, 0.0, 5.0))
ON_BOX = [(10.0, 10.0), (20.0, 5.0)]  # two visible faces of the box
ON_WALKER = (95.0, 0.0)
PHANTOM = (300.0, 300.0)


def frames(n: int, observed: set[str]) -> list[TruthFrame]:
    return [TruthFrame(s, (BOX, WALKER), frozenset(observed), 0.0) for s in range(n)]


def test_all_dynamic_labels_every_segment_dynamic() -> None:
    centers = [[*ON_BOX, ON_WALKER, PHANTOM]] * 3
    reports = all_dynamic_reports(centers)
    assert all(r.label == "dynamic" for sample in reports for r in sample)
    s = score_run(frames(3, {"box", "walker"}), reports).overall
    # Per sample: the walker is a TP, both box faces and the phantom are FPs, no TN.
    assert (s.tp, s.fp, s.fn, s.tn) == (3, 9, 0, 0)
    assert s.time_to_detect == 0.0


def test_oracle_is_dynamic_from_the_second_observed_sample() -> None:
    centers = [[*ON_BOX, ON_WALKER, PHANTOM]] * 4
    f = frames(4, {"box", "walker"})
    labels = [[r.label for r in sample] for sample in oracle_reports(f, centers)]
    assert labels[0] == ["static"] * 4  # one sight shows no motion
    assert labels[1:] == [["static", "static", "dynamic", "static"]] * 3  # phantom: static
    s = score_run(f, oracle_reports(f, centers)).overall
    assert (s.tp, s.fp, s.fn, s.tn) == (3, 0, 1, 4)
    assert s.time_to_detect == 1.0


def test_oracle_counts_observations_not_samples_and_a_second_segment_is_an_fp() -> None:
    # The walker is not seen at samples 0-1; its first sight is sample 2, so the oracle calls
    # it dynamic from sample 3. At sample 3 it gives two segments: one TP, one FP.
    f = [TruthFrame(s, (BOX, WALKER), frozenset({"box"} | ({"walker"} if s >= 2 else set())),
                    0.0) for s in range(4)]
    centers = [[ON_BOX[0]], [ON_BOX[0]], [ON_BOX[0], ON_WALKER], [ON_WALKER, (105.0, 0.0)]]
    labels = [[r.label for r in sample] for sample in oracle_reports(f, centers)]
    assert labels == [["static"], ["static"], ["static", "static"], ["dynamic", "dynamic"]]
    s = score_run(f, oracle_reports(f, centers)).overall
    assert (s.tp, s.fp, s.fn, s.tn) == (1, 1, 1, 4)


def test_oracle_needs_one_segment_list_per_frame() -> None:
    with pytest.raises(ValueError, match="centers"):
        oracle_reports(frames(2, set()), [[]])


def test_the_small_scene_in_process() -> None:
    """The runner's tiny scene: a box on the right, a walker on the left, both seen all run.

    The feature extractor gives the walker two segments at sample 0, then one, and the box one
    segment each sample: all-dynamic is 12 TP and 13 FP; the oracle misses only the walker's
    first sample and keeps every TN.
    """
    r = run_scenario(tiny_scenario(), [])
    assert r.segment_centers is not None
    assert [len(c) for c in r.segment_centers] == [3] + [2] * (SAMPLES - 1)
    scores = r.score()
    assert set(scores) == {ALL_DYNAMIC, ORACLE}
    floor, ceiling = scores[ALL_DYNAMIC].overall, scores[ORACLE].overall
    assert (floor.tp, floor.fp, floor.fn, floor.tn) == (SAMPLES, SAMPLES + 1, 0, 0)
    assert (ceiling.tp, ceiling.fp, ceiling.fn, ceiling.tn) == (SAMPLES - 1, 0, 1, SAMPLES)
    assert ceiling.time_to_detect == 1.0

    doc = eval_json([r], [])
    assert doc["references"] == [ALL_DYNAMIC, ORACLE]
    assert doc["summary"][ORACLE]["tp"] == SAMPLES - 1
    assert doc["scenarios"][0]["metrics"][ALL_DYNAMIC]["fp"] == SAMPLES + 1
    table = format_table(doc, [r]).splitlines()
    assert table[2].split()[:3] == [ALL_DYNAMIC, str(SAMPLES), str(SAMPLES + 1)]
    assert table[3].split()[0] == ORACLE and table[3].split()[-1] == "-"  # no compute time


def test_a_run_without_segments_has_no_reference_rows() -> None:
    r = run_scenario(tiny_scenario(), [])
    bare = RunResult(r.scenario, r.methods, r.frames, r.detections, r.compute_ms,
                     r.collisions, r.min_clearance_px)
    assert bare.references == () and bare.score() == {}
    assert eval_json([bare, r], [])["references"] == []  # only rows every run can give


def _features(seq: int, *xs: float) -> Features:
    return Features(robot="r1", seq=seq, stamp=0.0, objects=tuple(
        Feature(center=(x, 1.0), endpoints=((x - 1, 1.0), (x + 1, 1.0)), slope=0.0,
                intercept=1.0, beams=(0, 1)) for x in xs))


def test_the_recorder_keeps_segment_centres_per_seq_and_names_missing_ones() -> None:
    r = run_scenario(tiny_scenario(), [])
    acc = RunAccumulator("tiny", 3, (), robot_radius_px=5.0, features=True)
    from services.convert import sample_to_truth
    from sim.simulation import Simulation

    sim = Simulation(tiny_scenario())
    for _ in range(3):
        acc.add_truth(sample_to_truth(sim.step(), "r1", 0.0))
    acc.add_features(_features(2, 5.0))
    acc.add_features(_features(0, 1.0, 2.0))
    acc.add_features(_features(0, 9.0))  # a duplicate: the first copy is kept
    assert acc.duplicates == 1
    assert acc.missing() == {FEATURES: [1]}
    got = acc.result()
    assert got.segment_centers == (((1.0, 1.0), (2.0, 1.0)), (), ((5.0, 1.0),))
    assert got.frames == r.frames[:3]
    # Not expected: counted as unexpected, and the result has no segments.
    plain = RunAccumulator("tiny", 3, (), robot_radius_px=5.0)
    plain.add_features(_features(0, 1.0))
    assert plain.unexpected == 1 and plain.result().segment_centers is None
