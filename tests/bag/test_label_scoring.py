"""The label rule (sim/label_scoring.py) on plain arrays."""

from __future__ import annotations

import numpy as np

from sim.label_scoring import LabelRule, frame_outcome, score_labelled, scored_frames


def test_first_three_of_each_run_are_skipped() -> None:
    assert scored_frames([0, 1, 2, 3, 4, 10, 11, 12, 13, 20]) == [3, 4, 13]


def test_hit_near_person_or_leg_and_false_alarm_only_far_from_all() -> None:
    legs = np.array([[2.0, 0.2], [2.0, -0.2]])          # person at (2, 0)
    outputs = np.array([
        [2.5, 0.0],    # 0.5 m from the person: hit
        [3.0, 0.0],    # 1.0 m: neither
        [4.0, 0.0],    # 2.0 m from the person, 2.01 from the legs: false alarm
    ])
    assert frame_outcome(outputs, legs) == (True, 1)
    assert frame_outcome(np.array([[2.0, 0.5]]), legs[:1]) == (True, 0)   # 0.3 m from a leg
    assert frame_outcome(np.zeros((0, 2)), legs) == (False, 0)


def test_score_counts_frames_and_outputs() -> None:
    legs = {i: np.array([[1.0, 0.0]]) for i in range(10)}          # scored: 3..9 (7 frames)
    outputs = {i: np.array([[1.1, 0.0]]) for i in range(3, 8)}     # 5 hits
    outputs[9] = np.array([[5.0, 5.0]])                            # 1 false alarm, 1 miss
    s = score_labelled(outputs, legs, LabelRule())
    assert (s.frames, s.tp, s.fn, s.fa) == (7, 5, 2, 1)
    assert s.recall == 5 / 7 and s.fa_per_frame == 1 / 7
    assert s.precision == 5 / 6 and s.f1 == 10 / 13
