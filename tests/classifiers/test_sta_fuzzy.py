"""Fuzzy spatial classifier (paper §2.1, Fig. 5) and its calibration on Fig. 3c."""

from __future__ import annotations

import numpy as np
import pytest

from services.classifiers.sta.fuzzy import (
    FuzzyClass,
    FuzzyConfig,
    classify_ranges,
    comparable,
    memberships,
)
from services.classifiers.sta.voc import TemporalOrderExtractor
from sim.scenario import load_scenario
from sim.simulation import Simulation

from .sta_scenes import PAPER


def test_bands_are_the_documented_breakpoints() -> None:
    r = np.array([0.0, 14.9, 15.0, 42.3, 42.4, 71.1, 71.2, 99.9, 100.0, np.inf])
    assert classify_ranges(r).tolist() == [
        FuzzyClass.VERY_NEAR, FuzzyClass.VERY_NEAR, FuzzyClass.NEAR, FuzzyClass.NEAR,
        FuzzyClass.MEDIUM, FuzzyClass.MEDIUM, FuzzyClass.FAR, FuzzyClass.FAR,
        FuzzyClass.BLANK, FuzzyClass.BLANK,
    ]


def test_memberships_are_a_partition_whose_argmax_is_the_class() -> None:
    r = np.linspace(0.0, 99.9, 2000)
    mu = memberships(r)
    assert np.allclose(mu.sum(axis=1), 1.0)
    assert np.all((mu >= 0) & (mu <= 1))
    # columns far, medium, near, very near -> classes 1..4; ties only exactly on a boundary
    off_boundary = np.min(np.abs(r[:, None] - FuzzyConfig().boundaries_px[None, :]), axis=1) > 1e-9
    argmax_class = 1 + np.argmax(mu, axis=1)
    assert np.array_equal(argmax_class[off_boundary], classify_ranges(r)[off_boundary])
    assert np.all(memberships(np.array([np.inf, 100.0])) == 0)


def test_head_on_static_approach_at_3_2_gives_9_9_whatever_the_phase() -> None:
    for start in np.linspace(100.0, 103.2, 9, endpoint=False):
        r = start - 3.2 * np.arange(40)
        c = classify_ranges(np.where(r > 0, r, 0.0))
        assert np.count_nonzero(c == FuzzyClass.FAR) == 9
        assert np.count_nonzero(c == FuzzyClass.MEDIUM) == 9


def test_fig3c_scenario_gives_voc_9_9_on_sensor_11() -> None:
    sc = load_scenario(PAPER / "fig3c.toml")
    sim = Simulation(sc)
    extractor = TemporalOrderExtractor(sc.sensor.count)
    completed = None
    while not sim.done:
        s = sim.step()
        step = extractor.update(s.ranges_px, classify_ranges(s.ranges_px))
        if step.completed[11]:
            completed = tuple(int(v) for v in step.voc[11])
            assert s.beam_owner[11] == "wall"
            break
    assert completed == (9, 9)


def test_comparator_same_or_adjacent() -> None:
    assert comparable(FuzzyClass.NEAR, FuzzyClass.MEDIUM)
    assert comparable(FuzzyClass.NEAR, FuzzyClass.NEAR)
    assert not comparable(FuzzyClass.NEAR, FuzzyClass.FAR)
    assert not comparable(FuzzyClass.VERY_NEAR, FuzzyClass.MEDIUM)
    assert not comparable(FuzzyClass.NEAR, FuzzyClass.BLANK)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"very_near_below_px": 0.0}, "very_near_below_px"),
        ({"near_below_px": 10.0}, "near_below_px"),
        ({"medium_below_px": 40.0}, "medium_below_px"),
        ({"max_range_px": 70.0}, "max_range_px"),
        ({"overlap_px": 50.0}, "overlap_px"),
    ],
)
def test_config_rejects_bad_values_naming_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        FuzzyConfig(**kwargs)
