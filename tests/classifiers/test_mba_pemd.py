"""Procedure MBA-PEMD (paper §2.2.2, Fig. 13) on plain endpoint arrays."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.classifiers.mba.pemd import (
    PemdConfig,
    crossing_ratio,
    n_th_samples,
    pemd_over_history,
)

CFG = PemdConfig()


def glide(
    direction_deg: float, length_px: float, speed_px: float, samples: int, noise_px: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An edge from (100, 100) pointing at direction_deg that slides along itself."""
    rng = np.random.default_rng(3)
    u = np.array([math.cos(math.radians(direction_deg)), math.sin(math.radians(direction_deg))])
    t = np.arange(samples)
    rear = np.array([100.0, 100.0]) + (speed_px * t)[:, None] * u
    front = rear + length_px * u
    rear = rear + rng.normal(0.0, noise_px, rear.shape)
    front = front + rng.normal(0.0, noise_px, front.shape)
    return t, rear, front


def test_fig13b_relation_full_length_then_constant_distance_then_floor() -> None:
    assert crossing_ratio(4.0) == 1.0
    assert crossing_ratio(CFG.crossing_px) == 1.0
    # In the middle band the distance to cross stays crossing_px.
    for length in (15.0, 20.0, 35.0):
        assert length * crossing_ratio(length) == pytest.approx(CFG.crossing_px)
    long_px = 4 * CFG.crossing_px / CFG.min_ratio
    assert crossing_ratio(long_px) == CFG.min_ratio
    ratios = [crossing_ratio(x) for x in np.linspace(1, 200, 50)]
    assert all(a >= b for a, b in zip(ratios, ratios[1:], strict=False))


def test_n_th_from_length_is_bounded_and_non_decreasing() -> None:
    values = [n_th_samples(x) for x in np.linspace(0.5, 300, 80)]
    assert all(CFG.n_th_min <= v <= CFG.n_th_max for v in values)
    assert all(a <= b for a, b in zip(values, values[1:], strict=False))
    # 10 px at 2 px/sample: 5 samples to cross, so ε = 5 must still count (Fig. 13a).
    assert n_th_samples(10.0) == 6


@pytest.mark.parametrize("direction_deg", [30.0, 150.0, 210.0, 330.0, 0.0, 90.0, 180.0, 270.0])
@pytest.mark.parametrize("reverse", [False, True])
def test_rear_passing_the_old_front_within_n_th_is_dynamic(
    direction_deg: float, reverse: bool
) -> None:
    # Four orderings of (x_f ≷ x_r, y_f ≷ y_r), the axis-aligned cases, both motion directions.
    t, rear, front = glide(direction_deg, 8.0, 3.0, 5, noise_px=0.3)
    if reverse:
        rear, front = front, rear
    result = pemd_over_history(t, rear, front)
    assert result.dynamic
    assert result.direction == ("front_to_rear" if reverse else "rear_to_front")
    assert result.t_to is not None and result.t_from is not None
    assert result.t_to - result.t_from < result.n_th
    assert 0.0 <= result.margin <= 1.0


def test_same_crossing_slower_than_n_th_is_static() -> None:
    # 8 px at 1 px/sample: crossing needs 9 samples, n_th(8 px) is 5.
    t, rear, front = glide(45.0, 8.0, 1.0, 12)
    result = pemd_over_history(t, rear, front)
    assert not result.dynamic
    assert result.progress < 1.0


def test_gap_in_samples_counts_as_elapsed_time() -> None:
    t, rear, front = glide(45.0, 8.0, 3.0, 4)
    fast = pemd_over_history(t, rear, front)
    slow = pemd_over_history(t * 3, rear, front)  # same positions, three times the samples
    assert fast.dynamic
    assert not slow.dynamic


def test_static_edge_seen_from_moving_robot_is_static() -> None:
    # The ends of a static 20 px edge wander by beam sampling (up to 4 px along the edge, as
    # the hits of a moving robot's beams slide) and by range noise: never past 1/n of it.
    rng = np.random.default_rng(11)
    t = np.arange(30)
    u = np.array([math.cos(0.4), math.sin(0.4)])
    n = np.array([-u[1], u[0]])
    slide_r = rng.uniform(0.0, 4.0, t.size)
    slide_f = rng.uniform(-4.0, 0.0, t.size)
    rear = np.array([50.0, 60.0]) + slide_r[:, None] * u + rng.normal(0, 0.5, t.size)[:, None] * n
    front = (
        np.array([50.0, 60.0])
        + (20.0 + slide_f)[:, None] * u
        + rng.normal(0, 0.5, t.size)[:, None] * n
    )
    assert not pemd_over_history(t, rear, front).dynamic


def test_motion_perpendicular_to_the_edge_is_not_pemd() -> None:
    t = np.arange(6)
    rear = np.stack([100.0 + 0 * t, 100.0 + 3.0 * t], axis=1)
    front = rear + np.array([10.0, 0.0])
    assert not pemd_over_history(t, rear, front).dynamic
    # Diagonal edge moving across itself: x and y change with opposite signs.
    rear = np.stack([100.0 + 3.0 * t, 100.0 - 3.0 * t], axis=1)
    front = rear + np.array([7.0, 7.0])
    assert not pemd_over_history(t, rear, front).dynamic


def test_long_edge_clipped_by_the_sensors_stays_static() -> None:
    # §3.2 limitation: a moving edge longer than the sensed region shows fixed visible ends.
    t = np.arange(8)
    rear = np.tile([100.0, 50.0], (8, 1))
    front = np.tile([100.0, 130.0], (8, 1))
    assert not pemd_over_history(t, rear, front).dynamic


def test_short_edges_are_not_judged() -> None:
    t = np.arange(4)
    rear = np.stack([10.0 + 5.0 * t, 0 * t], axis=1)
    front = rear + np.array([CFG.min_length_px / 2, 0.0])
    result = pemd_over_history(t, rear, front)
    assert not result.dynamic and result.progress == 0.0


def test_latest_only_judges_only_pairs_ending_at_the_last_row() -> None:
    t, rear, front = glide(60.0, 6.0, 3.5, 4)
    assert pemd_over_history(t, rear, front).dynamic
    # Append a far later sample: the old crossing is out of reach of it.
    t2 = np.append(t, 40)
    rear2 = np.vstack([rear, rear[-1]])
    front2 = np.vstack([front, front[-1]])
    assert pemd_over_history(t2, rear2, front2).dynamic
    assert not pemd_over_history(t2, rear2, front2, latest_only=True).dynamic


def test_bad_inputs_and_config_name_the_problem() -> None:
    with pytest.raises(ValueError, match="equal lengths"):
        pemd_over_history([0, 1], np.zeros((2, 2)), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="increasing"):
        pemd_over_history([1, 1], np.zeros((2, 2)), np.ones((2, 2)))
    for kwargs, name in (
        ({"crossing_px": 0.0}, "crossing_px"),
        ({"min_ratio": 1.5}, "min_ratio"),
        ({"ref_speed_px": -1.0}, "ref_speed_px"),
        ({"n_th_min": 1}, "n_th_min"),
        ({"n_th_min": 5, "n_th_max": 4}, "n_th_max"),
        ({"axis_tol_deg": 50.0}, "axis_tol_deg"),
        ({"min_length_px": -1.0}, "min_length_px"),
        ({"length_change_max": 0.0}, "length_change_max"),
    ):
        with pytest.raises(ValueError, match=name):
            PemdConfig(**kwargs)  # type: ignore[arg-type]


def test_an_end_jumping_by_one_beam_gap_is_not_motion() -> None:
    # A 2-echo static edge whose echoes shift by one beam gap (the object moved on by one beam
    # of a passing robot's ring): the ends swap places, which the bare test calls a crossing.
    t = np.arange(3)
    rear = np.array([[0.0, 0.0], [0.3, 10.0], [0.1, 10.2]])
    front = np.array([[0.0, 10.0], [0.2, 20.0], [0.3, 20.1]])
    assert pemd_over_history(t, rear, front).dynamic
    gap = np.hypot(*(front - rear).T)  # one gap per 2-echo edge
    assert not pemd_over_history(t, rear, front, min_crossing_px=1.5 * gap).dynamic
    with pytest.raises(ValueError, match="min_crossing_px"):
        pemd_over_history(t, rear, front, min_crossing_px=[1.0])


def test_an_edge_that_split_is_not_judged() -> None:
    # The far half of a 40 px edge vanishes (split off): its rear "moves" 20 px at once.
    t = np.arange(2)
    rear = np.array([[0.0, 0.0], [0.0, 22.0]])
    front = np.array([[0.0, 40.0], [0.0, 40.0]])
    assert not pemd_over_history(t, rear, front).dynamic
    assert pemd_over_history(t, rear, front, PemdConfig(length_change_max=1.0)).dynamic


def test_best_pair_on_prepared_rows_equals_pemd_over_history() -> None:
    """PEMD's loop on already checked plain-float rows must return exactly what the checked
    entry point returns (the MBA's one-pass form is held to this loop below)."""
    from services.classifiers.mba.pemd import best_pair

    rng = np.random.default_rng(5)
    config = PemdConfig()
    for _ in range(200):
        n = int(rng.integers(2, 9))
        t = np.cumsum(rng.integers(1, 3, n)).astype(float)
        rear = rng.normal(0.0, 10.0, (n, 2)).cumsum(axis=0)
        front = rear + rng.normal(0.0, 12.0, (n, 2))
        floor = rng.uniform(0.0, 8.0, n)
        rear_ok = rng.random(n) > 0.2
        front_ok = rng.random(n) > 0.2
        for latest_only in (False, True):
            expected = pemd_over_history(t, rear, front, config, latest_only, floor,
                                         rear_ok, front_ok)
            span = front - rear
            got = best_pair(t.tolist(), rear.tolist(), front.tolist(), span.tolist(),
                            np.hypot(span[:, 0], span[:, 1]).tolist(), floor.tolist(),
                            rear_ok.tolist(), front_ok.tolist(), config, latest_only)
            assert got == expected


def test_latest_pairs_equals_best_pair_for_each_end() -> None:
    """The MBA judges both ends in one pass over rows prepared once per track point
    (:func:`latest_pairs`); per end that must be exactly :func:`best_pair` with only that end
    valid, its own distance floor and ``latest_only``."""
    from services.classifiers.mba.pemd import PemdRow, best_pair, latest_pairs

    rng = np.random.default_rng(11)
    config = PemdConfig()
    judged = 0
    for _ in range(400):
        n = int(rng.integers(2, 9))
        t = np.cumsum(rng.integers(1, 3, n)).astype(float)
        rear = rng.normal(0.0, 10.0, (n, 2)).cumsum(axis=0)
        front = rear + rng.normal(0.0, 12.0, (n, 2))
        span = front - rear
        length = np.hypot(span[:, 0], span[:, 1])
        valid = rng.random((n, 2)) > 0.2
        floor = rng.uniform(0.0, 8.0, (n, 2))
        rows = [
            PemdRow(float(t[i]), rear[i].tolist(), front[i].tolist(), span[i].tolist(),
                    float(length[i]), (bool(valid[i, 0]), bool(valid[i, 1])),
                    (float(floor[i, 0]), float(floor[i, 1])), config)
            for i in range(n)
        ]
        got = latest_pairs(rows, config)
        for d in (0, 1):
            ok = valid[:, d].tolist()
            none = [False] * n
            expected = best_pair(
                t.tolist(), rear.tolist(), front.tolist(), span.tolist(), length.tolist(),
                floor[:, d].tolist(), ok if d == 0 else none, none if d == 0 else ok,
                config, True,
            )
            assert got[d] == expected, (d, got[d], expected)
            judged += expected.progress > 0.0
    assert judged > 100
