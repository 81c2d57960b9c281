"""Following a perceived dynamic object from cone to cone (STA post-processing, paper §2.1.1)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.classifiers.sta.carry import CarryConfig, DynamicCarrier

INF = math.inf
B = 8


def step(c: DynamicCarrier, ranges: dict[int, float],
         decided: frozenset[int] | set[int] = frozenset(),
         ages: dict[int, int] | None = None,
         static: frozenset[int] | set[int] = frozenset(),
         rate: float = math.nan) -> set[int]:
    r = np.full(B, INF)
    for k, v in ranges.items():
        r[k] = v
    d = np.zeros(B, dtype=bool)
    d[list(decided)] = True
    s = np.zeros(B, dtype=bool)
    s[list(static)] = True
    age = np.full(B, 100)
    for k, v in (ages or {}).items():
        age[k] = v
    out = c.update(r, d, np.full(B, rate), np.full(B, 0.8), age, s)
    return {int(k) for k in np.flatnonzero(out)}


def test_a_decided_sensor_keeps_the_object_while_its_readings_follow_it() -> None:
    c = DynamicCarrier(B)
    assert step(c, {3: 40.0}, decided={3}, rate=-4.0) == {3}
    # no longer decided (the reading left near), still following at -4 px/sample
    assert step(c, {3: 36.2}) == {3}
    assert step(c, {3: 32.0}) == {3}
    assert c.confidence[3] == pytest.approx(0.8)
    # a jump to what is behind the object ends it
    assert step(c, {3: 70.0}) == set()


def test_blank_ends_it_and_a_neighbour_picking_the_object_up_takes_it_over() -> None:
    c = DynamicCarrier(B)
    step(c, {3: 30.0}, decided={3}, rate=0.0)
    assert step(c, {}) == set()  # the object is in the blind gap between cones
    # a young sequence on sensor 4 at a comparable range: handed over
    assert step(c, {4: 33.0}, ages={4: 1}) == {4}
    assert step(c, {4: 33.5}) == {4}


def test_no_hand_over_to_an_old_sequence_a_far_reading_or_a_static_decision() -> None:
    for ranges, ages, static in (
        ({4: 31.0}, {4: 10}, set()),  # sensor 4 has been watching its own object
        ({4: 60.0}, {4: 1}, set()),  # not the same object: 30 px away
        ({4: 31.0}, {4: 1}, {4}),  # its own experience says static
    ):
        c = DynamicCarrier(B)
        step(c, {3: 30.0}, decided={3}, rate=0.0)
        assert step(c, {3: 30.0, **ranges}, ages=ages, static=static) == {3}


def test_hand_over_only_within_the_window() -> None:
    c = DynamicCarrier(B, CarryConfig(window_samples=2))
    step(c, {3: 30.0}, decided={3}, rate=0.0)
    step(c, {})
    step(c, {})
    assert step(c, {4: 30.0}, ages={4: 1}) == set()


def test_rates_are_clipped_so_a_prediction_never_runs_away() -> None:
    c = DynamicCarrier(B)
    step(c, {2: 50.0}, decided={2}, rate=-40.0)
    assert c.rate_px[2] == pytest.approx(-CarryConfig().max_rate_px)


def test_reset_and_config_checks() -> None:
    c = DynamicCarrier(B)
    step(c, {3: 30.0}, decided={3})
    c.reset()
    assert not c.carrying.any()
    for kwargs, name in (({"follow_px": 0.0}, "follow_px"), ({"handoff_px": -1.0}, "handoff_px"),
                         ({"window_samples": 0}, "window_samples"),
                         ({"max_rate_px": 0.0}, "max_rate_px")):
        with pytest.raises(ValueError, match=name):
            CarryConfig(**kwargs)
    with pytest.raises(ValueError, match="n_sensors"):
        DynamicCarrier(0)
