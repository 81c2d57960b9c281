"""The design §7 scoring rules on hand-made frames, one rule per test."""

from __future__ import annotations

import math

import pytest

from sim.scoring import (
    ReportedPoint,
    Score,
    ScoringConfig,
    SplitScore,
    TruthFrame,
    TruthObject,
    assign_dynamic,
    match_reports,
    pool,
    score_run,
)

BOX = TruthObject("box", dynamic=False, polygon=((0, 0), (20, 0), (20, 10), (0, 10)))
WALKER = TruthObject("walker", dynamic=True, circle=(100.0, 0.0, 5.0))
TURN = math.radians(3.0)  # above the 2 deg/sample threshold
CREEP = math.radians(1.0)  # below it


def frame(
    seq: int,
    observed: set[str],
    omega_rad: float = 0.0,
    objects: tuple[TruthObject, ...] = (BOX, WALKER),
) -> TruthFrame:
    return TruthFrame(seq=seq, objects=objects, observed=frozenset(observed), omega_rad=omega_rad)


def dyn(x: float, y: float) -> ReportedPoint:
    return ReportedPoint((x, y), "dynamic")


def sta(x: float, y: float) -> ReportedPoint:
    return ReportedPoint((x, y), "static")


# -- geometry and matching ------------------------------------------------------------------


def test_polygon_distance_outside_inside_and_corner() -> None:
    assert BOX.distance_px((25.0, 5.0)) == pytest.approx(5.0)
    assert BOX.distance_px((10.0, 5.0)) == 0.0
    assert BOX.distance_px((23.0, 14.0)) == pytest.approx(5.0)


def test_circle_distance_is_to_rim_and_zero_inside() -> None:
    assert WALKER.distance_px((110.0, 0.0)) == pytest.approx(5.0)
    assert WALKER.distance_px((101.0, 1.0)) == 0.0


def test_concave_polygon_notch_is_outside() -> None:
    u_shape = TruthObject(
        "u", dynamic=False, polygon=((0, 0), (30, 0), (30, 30), (20, 30), (20, 10), (10, 10),
                                     (10, 30), (0, 30))
    )
    assert u_shape.distance_px((15.0, 25.0)) == pytest.approx(5.0)
    assert u_shape.distance_px((5.0, 25.0)) == 0.0


def test_match_to_nearest_boundary_within_radius_else_phantom() -> None:
    f = frame(0, set())
    got = match_reports(f, [dyn(30.0, 5.0), dyn(60.0, 0.0), dyn(88.0, 0.0), dyn(21.0, 5.0)])
    # 10 px from the box; 40 from box and walker: phantom; 7 from the walker; 1 from the box
    assert got == ["box", None, "walker", "box"]


def test_match_radius_boundary_is_inclusive() -> None:
    f = frame(0, set())
    assert match_reports(f, [dyn(35.0, 5.0)], 15.0) == ["box"]
    assert match_reports(f, [dyn(35.0, 5.0)], 14.9) == [None]


def test_nearest_object_wins_not_first() -> None:
    near = TruthObject("near", dynamic=False, circle=(50.0, 0.0, 1.0))
    f = frame(0, set(), objects=(BOX, near))
    assert match_reports(f, [dyn(40.0, 0.0)]) == ["near"]


# -- per-sample counts ----------------------------------------------------------------------


def test_tp_observed_dynamic_with_dynamic_report() -> None:
    s = score_run([frame(0, {"walker"})], [[dyn(100.0, 6.0)]]).overall
    assert (s.tp, s.fp, s.fn, s.tn) == (1, 0, 0, 0)


def test_fn_observed_dynamic_without_dynamic_report() -> None:
    s = score_run([frame(0, {"walker"})], [[sta(100.0, 6.0)]]).overall
    assert (s.tp, s.fp, s.fn, s.tn) == (0, 0, 1, 0)


def test_fp_dynamic_report_on_static_object_counts_per_report() -> None:
    s = score_run([frame(0, {"box"})], [[dyn(10.0, 5.0), dyn(22.0, 5.0)]]).overall
    assert (s.tp, s.fp, s.fn, s.tn) == (0, 2, 0, 0)


def test_fp_dynamic_report_on_unobserved_static_object() -> None:
    s = score_run([frame(0, set())], [[dyn(10.0, 5.0)]]).overall
    assert (s.tp, s.fp, s.fn, s.tn) == (0, 1, 0, 0)


def test_fp_phantom_dynamic_report() -> None:
    s = score_run([frame(0, set())], [[dyn(300.0, 300.0)]]).overall
    assert (s.tp, s.fp, s.fn, s.tn) == (0, 1, 0, 0)


def test_static_reports_never_count() -> None:
    s = score_run([frame(0, {"box"})], [[sta(300.0, 300.0), sta(10.0, 5.0)]]).overall
    assert (s.tp, s.fp, s.fn, s.tn) == (0, 0, 0, 1)


def test_tn_observed_static_without_dynamic_report() -> None:
    s = score_run([frame(0, {"box", "walker"})], [[]]).overall
    assert (s.tp, s.fp, s.fn, s.tn) == (0, 0, 1, 1)


def test_unobserved_objects_are_neither_tn_nor_fn() -> None:
    s = score_run([frame(0, set())], [[]]).overall
    assert (s.tp, s.fp, s.fn, s.tn) == (0, 0, 0, 0)


def test_dynamic_report_on_unobserved_dynamic_object_is_neither_tp_nor_fp() -> None:
    s = score_run([frame(0, set())], [[dyn(100.0, 0.0)]]).overall
    assert (s.tp, s.fp, s.fn, s.tn, s.unsensed) == (0, 0, 0, 0, 1)
    assert s.missed == 0 and s.time_to_detect is None


def test_a_second_dynamic_report_on_one_dynamic_object_is_a_false_positive() -> None:
    s = score_run([frame(0, {"walker"})], [[dyn(100.0, 0.0), dyn(104.0, 3.0)]]).overall
    assert (s.tp, s.fp, s.fn) == (1, 1, 0)
    five = score_run([frame(0, {"walker"})], [[dyn(100.0 + k, 0.0) for k in range(5)]]).overall
    assert (five.tp, five.fp) == (1, 4)


def test_a_second_report_on_an_unobserved_dynamic_object_is_a_false_positive() -> None:
    s = score_run([frame(0, set())], [[dyn(100.0, 0.0), dyn(103.0, 0.0)]]).overall
    assert (s.tp, s.fp, s.unsensed) == (0, 1, 1)


A = TruthObject("a", dynamic=True, circle=(0.0, 0.0, 5.0))
B = TruthObject("b", dynamic=True, circle=(30.0, 0.0, 5.0))


def test_assignment_gives_each_object_its_own_report_when_both_are_nearest_one() -> None:
    # Both reports are nearest to A (boundary distances 0 and 8 px), but the second is also
    # within the gate of B (12 px): one to one, A takes the first and B the second, whereas a
    # nearest-object rule would give A two reports and B none.
    reports = [dyn(5.0, 0.0), dyn(13.0, 0.0)]
    f = frame(0, {"a", "b"}, objects=(A, B))
    assert assign_dynamic(f, reports) == {0: "a", 1: "b"}
    s = score_run([f], [reports]).overall
    assert (s.tp, s.fp, s.fn) == (2, 0, 0)


def test_assignment_picks_the_least_total_distance() -> None:
    # Both pairings are feasible: p at x=10 is 5 px from A's rim and 15 from B's, q at x=12 is
    # 7 and 13. {p: a, q: b} costs 18 px, {p: b, q: a} 22 px; the report order does not matter.
    f = frame(0, {"a", "b"}, objects=(A, B))
    p, q = dyn(10.0, 0.0), dyn(12.0, 0.0)
    assert assign_dynamic(f, [p, q]) == {0: "a", 1: "b"}
    assert assign_dynamic(f, [q, p]) == {0: "b", 1: "a"}
    # As many pairs as possible first: r (inside A) can only take A, so p takes B at 15 px
    # although A is 10 px nearer to it.
    r = dyn(4.0, 0.0)
    assert assign_dynamic(f, [p, r]) == {0: "b", 1: "a"}
    s = score_run([f], [[p, r]]).overall
    assert (s.tp, s.fp, s.fn) == (2, 0, 0)


def test_gate_edges_inclusive_at_the_radius_and_measured_to_the_boundary() -> None:
    f = frame(0, {"walker"})
    on_edge = score_run([f], [[dyn(120.0, 0.0)]]).overall  # 20 px from the centre, 15 from rim
    assert (on_edge.tp, on_edge.fp) == (1, 0)
    beyond = score_run([f], [[dyn(120.001, 0.0)]]).overall
    assert (beyond.tp, beyond.fp, beyond.fn) == (0, 1, 1)
    tight = ScoringConfig(match_radius_px=0.0)
    inside = score_run([f], [[dyn(102.0, 1.0)]], tight).overall  # inside: distance 0
    assert (inside.tp, inside.fp) == (1, 0)


def test_a_report_nearer_a_static_object_never_takes_a_dynamic_one() -> None:
    # 4 px from the box's right edge, 11 px from the walker's rim: on the box, an FP, and the
    # walker (observed) is missed; the box loses its TN.
    walker = TruthObject("walker", dynamic=True, circle=(40.0, 5.0, 5.0))
    f = frame(0, {"box", "walker"}, objects=(BOX, walker))
    assert assign_dynamic(f, [dyn(24.0, 5.0)]) == {}
    s = score_run([f], [[dyn(24.0, 5.0)]]).overall
    assert (s.tp, s.fp, s.fn, s.tn) == (0, 1, 1, 0)
    # At equal distance (the walker's rim touches the box) the walker may take it.
    touching = TruthObject("walker", dynamic=True, circle=(33.0, 5.0, 5.0))
    g = frame(0, {"box", "walker"}, objects=(BOX, touching))
    assert assign_dynamic(g, [dyn(24.0, 5.0)]) == {0: "walker"}
    s = score_run([g], [[dyn(24.0, 5.0)]]).overall
    assert (s.tp, s.fp, s.fn, s.tn) == (1, 0, 0, 1)


def test_static_reports_and_no_dynamic_objects_assign_nothing() -> None:
    assert assign_dynamic(frame(0, {"walker"}), [sta(100.0, 0.0)]) == {}
    assert assign_dynamic(frame(0, {"box"}, objects=(BOX,)), [dyn(5.0, 5.0)]) == {}


def test_ratios() -> None:
    s = SplitScore(tp=3, fp=1, fn=2, tn=9)
    assert s.precision == pytest.approx(0.75)
    assert s.recall == pytest.approx(0.6)
    assert s.f1 == pytest.approx(2 * 0.75 * 0.6 / (0.75 + 0.6))


def test_ratios_with_zero_denominator_are_one() -> None:
    s = SplitScore(tn=4)
    assert (s.precision, s.recall, s.f1) == (1.0, 1.0, 1.0)
    only_fp = SplitScore(fp=2)
    assert (only_fp.precision, only_fp.recall, only_fp.f1) == (0.0, 1.0, 0.0)
    only_fn = SplitScore(fn=2)
    assert (only_fn.precision, only_fn.recall, only_fn.f1) == (1.0, 0.0, 0.0)


# -- time to detect and missed --------------------------------------------------------------


def test_time_to_detect_from_first_observation_to_first_tp() -> None:
    frames = [frame(t, set() if t < 2 else {"walker"}) for t in range(8)]
    reports = [[dyn(100.0, 0.0)] if t >= 5 else [] for t in range(8)]
    s = score_run(frames, reports).overall
    assert s.delays_samples == (3,)
    assert s.time_to_detect == 3.0
    assert (s.tp, s.fn, s.missed) == (3, 3, 0)


def test_detected_at_first_sight_is_zero() -> None:
    s = score_run([frame(0, {"walker"})], [[dyn(100.0, 0.0)]]).overall
    assert s.time_to_detect == 0.0


def test_time_to_detect_is_median_over_objects() -> None:
    w2 = TruthObject("w2", dynamic=True, circle=(0.0, 200.0, 5.0))
    w3 = TruthObject("w3", dynamic=True, circle=(200.0, 200.0, 5.0))
    objects = (WALKER, w2, w3)
    frames = [frame(t, {"walker", "w2", "w3"}, objects=objects) for t in range(10)]
    first_tp = {"walker": 1, "w2": 2, "w3": 9}
    centers = {"walker": (100.0, 0.0), "w2": (0.0, 200.0), "w3": (200.0, 200.0)}
    reports = [[dyn(*centers[k]) for k, t0 in first_tp.items() if t >= t0] for t in range(10)]
    s = score_run(frames, reports).overall
    assert sorted(s.delays_samples) == [1, 2, 9]
    assert s.time_to_detect == 2.0


def test_clock_starts_when_object_first_observed_moving() -> None:
    standing = TruthObject("walker", dynamic=False, circle=(100.0, 0.0, 5.0))
    frames = [
        frame(t, {"walker"}, objects=(BOX, standing if t < 3 else WALKER)) for t in range(6)
    ]
    reports = [[dyn(100.0, 0.0)] if t == 5 else [] for t in range(6)]
    s = score_run(frames, reports).overall
    assert s.delays_samples == (2,)
    assert s.tn == 3  # the standing walker, observed and not called dynamic


def test_missed_counts_observed_never_detected_dynamic_objects() -> None:
    frames = [frame(t, {"walker"}) for t in range(4)]
    s = score_run(frames, [[] for _ in range(4)]).overall
    assert (s.missed, s.fn, s.time_to_detect) == (1, 4, None)


def test_never_observed_dynamic_object_is_not_missed() -> None:
    s = score_run([frame(t, set()) for t in range(4)], [[] for _ in range(4)]).overall
    assert s.missed == 0


# -- rotating / straight split --------------------------------------------------------------


def test_counts_split_by_robot_rotation_at_each_sample() -> None:
    frames = [
        frame(0, {"walker", "box"}, omega_rad=0.0),
        frame(1, {"walker", "box"}, omega_rad=TURN),
        frame(2, {"walker", "box"}, omega_rad=-TURN),
        frame(3, {"walker", "box"}, omega_rad=CREEP),
    ]
    reports = [[dyn(100.0, 0.0)], [], [dyn(10.0, 5.0)], [dyn(100.0, 0.0)]]
    score = score_run(frames, reports)
    r, st = score.rotating, score.straight
    assert (r.tp, r.fp, r.fn, r.tn) == (0, 1, 2, 1)
    assert (st.tp, st.fp, st.fn, st.tn) == (2, 0, 0, 2)
    o = score.overall
    assert (o.tp, o.fp, o.fn, o.tn) == (2, 1, 2, 3)


def test_threshold_is_strictly_greater_than_two_degrees() -> None:
    exactly = math.radians(2.0)
    score = score_run([frame(0, {"box"}, omega_rad=exactly)], [[]])
    assert (score.rotating.tn, score.straight.tn) == (0, 1)


def test_delay_goes_to_rotating_when_robot_turned_at_least_half_the_interval() -> None:
    # interval samples 0..3: rotating at 2 and 3 -> half -> rotating
    frames = [frame(t, {"walker"}, omega_rad=TURN if t >= 2 else 0.0) for t in range(4)]
    reports = [[dyn(100.0, 0.0)] if t == 3 else [] for t in range(4)]
    score = score_run(frames, reports)
    assert score.rotating.delays_samples == (3,)
    assert score.straight.delays_samples == ()
    assert score.overall.time_to_detect == 3.0


def test_delay_goes_to_straight_when_robot_turned_less_than_half() -> None:
    frames = [frame(t, {"walker"}, omega_rad=TURN if t == 3 else 0.0) for t in range(4)]
    reports = [[dyn(100.0, 0.0)] if t == 3 else [] for t in range(4)]
    score = score_run(frames, reports)
    assert score.straight.delays_samples == (3,)
    assert score.rotating.time_to_detect is None


def test_missed_split_by_rotation_over_observed_interval() -> None:
    frames = [frame(t, {"walker"}, omega_rad=TURN) for t in range(3)]
    score = score_run(frames, [[] for _ in range(3)])
    assert (score.rotating.missed, score.straight.missed, score.overall.missed) == (1, 0, 1)


def test_as_dict_has_design_keys_and_same_keys_in_splits() -> None:
    keys = {"tp", "fp", "fn", "tn", "precision", "recall", "f1", "time_to_detect", "missed"}
    d = score_run([frame(0, {"walker"})], [[dyn(100.0, 0.0)]]).as_dict()
    assert set(d) == keys | {"rotating", "straight"}
    assert set(d["rotating"]) == keys and set(d["straight"]) == keys


# -- pooling --------------------------------------------------------------------------------


def test_pool_sums_counts_recomputes_ratios_and_pools_delays() -> None:
    a = Score(overall=SplitScore(tp=1, fp=1, delays_samples=(1,)),
              straight=SplitScore(tp=1, fp=1, delays_samples=(1,)))
    b = Score(overall=SplitScore(tp=3, fn=1, missed=1, delays_samples=(5, 7)),
              rotating=SplitScore(tp=3, fn=1, missed=1, delays_samples=(5, 7)))
    p = pool([a, b])
    assert (p.overall.tp, p.overall.fp, p.overall.fn, p.overall.missed) == (4, 1, 1, 1)
    assert p.overall.precision == pytest.approx(0.8)
    assert p.overall.time_to_detect == 5.0  # median of 1, 5, 7 — not the mean of medians
    assert p.rotating.delays_samples == (5, 7) and p.straight.tp == 1


def test_pool_of_nothing_is_empty_score() -> None:
    assert pool([]) == Score()


# -- inputs ---------------------------------------------------------------------------------


def test_from_beam_owner_collects_observed_ids() -> None:
    f = TruthFrame.from_beam_owner(4, (BOX, WALKER), [None, "box", "box", None], 0.1)
    assert f.observed == frozenset({"box"}) and f.seq == 4 and f.omega_rad == 0.1


def test_misaligned_reports_are_rejected() -> None:
    with pytest.raises(ValueError, match="reports"):
        score_run([frame(0, set())], [])


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [({"match_radius_px": -1.0}, "match_radius_px"),
     ({"rotating_omega_rad": math.nan}, "rotating_omega_rad")],
)
def test_config_checks_name_the_field(kwargs: dict[str, float], name: str) -> None:
    with pytest.raises(ValueError, match=name):
        ScoringConfig(**kwargs)


def test_truth_object_needs_exactly_one_shape() -> None:
    with pytest.raises(ValueError, match="polygon/circle"):
        TruthObject("x", dynamic=False)
    with pytest.raises(ValueError, match="polygon/circle"):
        TruthObject("x", dynamic=False, polygon=((0, 0), (1, 0), (0, 1)), circle=(0, 0, 1))
