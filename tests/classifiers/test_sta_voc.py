"""Temporal order extractor (paper §2.1): VOC up to the first near, restart rules."""

from __future__ import annotations

import numpy as np
import pytest

from services.classifiers.sta.fuzzy import classify_ranges
from services.classifiers.sta.voc import TemporalOrderExtractor, VocConfig, VocStep


def feed(readings: list[float]) -> tuple[TemporalOrderExtractor, list[VocStep]]:
    ex = TemporalOrderExtractor(1)
    steps = []
    for r in readings:
        arr = np.array([r])
        steps.append(ex.update(arr, classify_ranges(arr)))
    return ex, steps


def completions(steps: list[VocStep]) -> list[tuple[int, tuple[int, int], bool]]:
    return [(i, (int(s.voc[0, 0]), int(s.voc[0, 1])), bool(s.sudden[0]))
            for i, s in enumerate(steps) if s.completed[0]]


INF = float("inf")


def test_voc_counts_far_and_medium_until_first_near() -> None:
    _, steps = feed([INF, 99, 90, 80, 70, 60, 50, 40, 30, 20])
    assert completions(steps) == [(7, (3, 3), False)]
    assert all(s.holding[0] for s in steps[8:])


def test_blank_then_near_is_sudden_0_0() -> None:
    _, steps = feed([INF, INF, 30, 25])
    assert completions(steps) == [(2, (0, 0), True)]


def test_blank_again_restarts_the_sequence() -> None:
    _, steps = feed([95, 85, 75, INF, 95, 65, 40])
    assert steps[3].restarted[0]
    assert completions(steps) == [(6, (1, 1), False)]


def test_object_lost_a_farther_reading_restarts() -> None:
    # medium, then a jump out to far (the object left the cone, a wall behind is seen)
    _, steps = feed([98, 80, 60, 55, 90, 85, 60, 40])
    assert steps[4].restarted[0]
    assert completions(steps) == [(7, (2, 1), False)]


def test_a_jump_inward_does_not_restart_and_is_sudden() -> None:
    # far background for seven samples, then an object crosses in front at near (Fig. 19)
    _, steps = feed([99, 98, 97.5, 97, 96.5, 96, 95.5, 30])
    assert not any(s.restarted[0] for s in steps)
    assert completions(steps) == [(7, (7, 0), True)]


def test_noise_flicker_at_a_band_edge_does_not_restart() -> None:
    _, steps = feed([99, 90, 80, 72, 71.0, 71.5, 68, 60, 50, 41])
    assert not any(s.restarted[0] for s in steps[1:])
    assert completions(steps)[0][1] == (5, 4)


def test_after_the_decision_leaving_near_starts_a_new_sequence() -> None:
    _, steps = feed([99, 80, 60, 40, 38, 50, 45, 41])
    assert steps[5].restarted[0]
    assert [c[0] for c in completions(steps)] == [3, 7]
    # the new sequence began at 50 px, well inside the range: it appeared, so it is sudden
    assert completions(steps)[1] == (7, (0, 2), True)


def test_receding_within_near_after_the_decision_holds() -> None:
    _, steps = feed([99, 80, 60, 40, 20, 30, 38])
    assert not any(s.restarted[0] for s in steps[4:])
    assert steps[-1].holding[0]


def test_sequences_under_way_at_the_first_sample_are_inherited() -> None:
    ex, steps = feed([50, 45, 40])
    assert steps[-1].completed[0] and steps[-1].inherited[0]
    ex.reset()
    arr = np.array([INF])
    step = ex.update(arr, classify_ranges(arr))
    assert not step.inherited[0]


def test_history_keeps_the_last_readings_oldest_first() -> None:
    ex, _ = feed([99, 90, 80, 70, 60])
    assert ex.history_px[0].tolist() == [90, 80, 70, 60]


def test_shape_mismatch_and_bad_config_are_errors() -> None:
    ex = TemporalOrderExtractor(3)
    with pytest.raises(ValueError, match="shape"):
        ex.update(np.zeros(2), np.zeros(2, dtype=np.int8))
    with pytest.raises(ValueError, match="lost_px"):
        VocConfig(lost_px=0)
    with pytest.raises(ValueError, match="history_samples"):
        VocConfig(history_samples=1)
