"""STA post-processing (paper §2.1.1 Table I, rear-sensor rule; §2.2 extrapolation)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.classifiers.sta.fuzzy import FuzzyClass
from services.classifiers.sta.postprocess import (
    adjacent_table,
    centre_beam,
    closing_rate_px,
    extrapolate_voc,
    rear_mask,
    rear_rule,
    table_i,
)
from sim.sensor import beam_bearings_rad


@pytest.mark.parametrize(
    ("c_m", "c_n", "c", "y_n"),
    [(0, 0, 0, 0), (0, 0, 1, 0), (0, 1, 0, 1), (0, 1, 1, 0),
     (1, 0, 0, 0), (1, 0, 1, 0), (1, 1, 0, 1), (1, 1, 1, 1)],
)
def test_table_i_rows(c_m: int, c_n: int, c: int, y_n: int) -> None:
    assert table_i(c_m, c_n, c) == y_n


def test_table_i_rejects_non_binary() -> None:
    with pytest.raises(ValueError, match="0 or 1"):
        table_i(2, 0, 0)


def test_adjacent_sensor_on_the_paper_ring() -> None:
    ring = beam_bearings_rad(24, 360.0)
    assert centre_beam(ring) == 11
    m = adjacent_table(ring)
    assert [m[n] for n in (0, 5, 10)] == [1, 6, 11]  # n < 11: m = n + 1
    assert [m[n] for n in (11, 12, 13, 20, 23)] == [10, 11, 12, 19, 22]  # else m = n - 1


def test_adjacent_sensor_generalises_to_other_rings_and_fans() -> None:
    ring = beam_bearings_rad(360, 360.0)
    assert centre_beam(ring) == 360 // 2 - 1
    m = adjacent_table(ring)
    assert m[100] == 101 and m[250] == 249
    fan = beam_bearings_rad(181, 180.0)
    assert centre_beam(fan) == 90
    assert adjacent_table(fan)[0] == 1 and adjacent_table(fan)[180] == 179


def test_rear_sensors_of_the_ring() -> None:
    rear = rear_mask(beam_bearings_rad(24, 360.0))
    assert np.flatnonzero(rear).tolist() == [0, 1, 2, 3, 4, 18, 19, 20, 21, 22, 23]
    assert not rear_mask(beam_bearings_rad(90, 180.0)).any()


def test_rear_rule_needs_far_then_closer() -> None:
    voc = np.array([[3, 0], [3, 1], [0, 2], [2, 0]])
    classes = np.array([FuzzyClass.FAR, FuzzyClass.MEDIUM, FuzzyClass.MEDIUM, FuzzyClass.NEAR])
    assert rear_rule(voc, classes).tolist() == [False, True, False, True]


def test_rear_rule_with_history_needs_a_steady_average_decrease() -> None:
    voc = np.array([[3, 1]] * 4)
    classes = np.full(4, FuzzyClass.MEDIUM)
    history = np.array([
        [80.0, 76.0, 72.0, 68.0],  # steady 4 px/sample: fires
        [71.4, 70.8, 71.3, 70.9],  # noise flicker: no average decrease
        [np.nan, 84.2, 86.0, 64.2],  # a jump onto another object
        [np.nan, np.nan, 75.0, 69.0],  # too few readings to average
    ])
    assert rear_rule(voc, classes, history, 1.0, 8.0).tolist() == [True, False, False, False]
    assert rear_rule(voc, classes).tolist() == [True] * 4  # the bare rule of §2.1.1


def test_closing_rate_is_the_least_squares_fall_per_sample() -> None:
    h = np.array([[10.0, 8.0, 6.0, 4.0], [np.nan, np.nan, 5.0, 7.0], [np.nan] * 3 + [1.0]])
    rate = closing_rate_px(h)
    assert rate[0] == pytest.approx(2.0) and rate[1] == pytest.approx(-2.0)
    assert np.isnan(rate[2])


def test_extrapolation_completes_a_steady_approach() -> None:
    # a static object closing at 3.2 px/sample, rotation after 4 far + 2 medium readings
    history = np.array([74.4, 71.1, 67.9, 64.7])
    # predicted 61.5, 58.2, 55.0, 51.8, 48.5, 45.3 (medium), then 42.1 (near)
    assert extrapolate_voc(history, (4, 2)) == (4, 2 + 6)
    fast = np.array([95.0, 85.0, 75.0])
    y = extrapolate_voc(fast, (3, 0))
    assert y is not None and y[0] == 3 and 2 <= y[1] <= 3


def test_extrapolation_gives_up_when_not_closing_or_too_short() -> None:
    assert extrapolate_voc(np.array([60.0, 60.2, 59.9, 60.1]), (0, 4)) is None
    assert extrapolate_voc(np.array([np.nan, np.nan, np.nan, 80.0]), (1, 0)) is None
    assert extrapolate_voc(np.array([90.0, 89.5]), (2, 0), max_steps=10) is None


def test_rear_mask_threshold_is_configurable() -> None:
    ring = beam_bearings_rad(24, 360.0)
    assert np.flatnonzero(rear_mask(ring, math.radians(150))).tolist() == [0, 22, 23]
