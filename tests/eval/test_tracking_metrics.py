"""design §7 tracking metrics (sim/tracking_metrics.py): CLEAR-MOT by motmetrics and the
velocity RMSE, on a hand-built case whose MOTA, MOTP and ID switches are known."""

from __future__ import annotations

import math

import pytest

from deploy.results import FUSED, RunResult, common_methods, eval_json, format_table
from services.types import Detection
from sim.scoring import ReportedPoint, TruthFrame, TruthObject
from sim.tracking_metrics import TrackingScore, pool_tracking, track_run

VA, VB = (3.0, 0.0), (0.0, -3.0)


def objects(seq: int) -> tuple[TruthObject, ...]:
    return (
        TruthObject("a", True, circle=(100.0 + 3.0 * seq, 0.0, 5.0), velocity=VA),
        TruthObject("b", True, circle=(0.0, 100.0 - 3.0 * seq, 5.0), velocity=VB),
        TruthObject("wall", False, polygon=((50, 50), (60, 50), (60, 60), (50, 60))),
    )


def on_a(seq: int, track: int, off_px: float = 0.0, v: tuple[float, float] = VA) -> ReportedPoint:
    return ReportedPoint((95.0 + 3.0 * seq - off_px, 0.0), "dynamic", track, v)


def on_b(seq: int, track: int, v: tuple[float, float] = VB) -> ReportedPoint:
    return ReportedPoint((5.0, 100.0 - 3.0 * seq), "dynamic", track, v)


def case() -> tuple[list[TruthFrame], list[list[ReportedPoint]]]:
    """Five samples, walkers a and b.

    0, 1: track 1 on a (2 px off its rim at sample 1), track 2 on b; a static track on the
       wall (static reports are no hypotheses).
    2: track 3 takes over a (an ID switch), b is missed.
    3: tracks 3 and 2 again, and a dynamic track 9 on the wall (a false positive); track 2's
       velocity is off by (3, 4) px/sample.
    4: b is not observed but track 2 still reports it: unsensed, no hypothesis, no FP.
    Objects: 2 + 2 + 2 + 2 + 1 = 9; misses 1, FPs 1, switches 1: MOTA = 1 - 3/9.
    Matches: 8, distances all 0 but 2 px once: MOTP = 2/8 px.
    """
    all_seen = frozenset({"a", "b", "wall"})
    frames = [TruthFrame(s, objects(s), all_seen if s < 4 else frozenset({"a", "wall"}), 0.0)
              for s in range(5)]
    wall = ReportedPoint((55.0, 55.0), "static", 7, (0.0, 0.0))
    reports = [
        [on_a(0, 1), on_b(0, 2), wall],
        [on_a(1, 1, off_px=2.0), on_b(1, 2), wall],
        [on_a(2, 3)],
        [on_a(3, 3), on_b(3, 2, v=(3.0, 1.0)), ReportedPoint((55.0, 55.0), "dynamic", 9)],
        [on_a(4, 3), on_b(4, 2)],
    ]
    return frames, reports


def test_clear_mot_of_the_hand_built_case() -> None:
    frames, reports = case()
    t = track_run(frames, reports)
    assert (t.objects, t.matches, t.misses, t.false_positives, t.id_switches) == (9, 8, 1, 1, 1)
    assert t.mota == pytest.approx(1.0 - 3.0 / 9.0)
    assert t.motp_px == pytest.approx(2.0 / 8.0)


def test_velocity_rmse_px_per_sample_over_the_tp_pairs() -> None:
    frames, reports = case()
    t = track_run(frames, reports)
    # TP pairs: 2 + 2 + 1 + 2 + 1 (sample 4: a only; b's report is unsensed) = 8, one of them
    # off by |(3, 4)| = 5 px/sample.
    assert t.velocity_pairs == 8
    assert t.velocity_rmse_px_per_sample == pytest.approx(math.sqrt(25.0 / 8.0))


def test_a_perfect_tracker_scores_mota_one_and_no_error() -> None:
    frames, _ = case()
    perfect = [[on_a(s, 1), on_b(s, 2)] if s < 4 else [on_a(s, 1)] for s in range(5)]
    t = track_run(frames, perfect)
    assert (t.mota, t.motp_px, t.id_switches, t.velocity_rmse_px_per_sample) == (1.0, 0.0, 0, 0.0)


def test_pooling_adds_counts_and_recomputes_ratios() -> None:
    frames, reports = case()
    one = track_run(frames, reports)
    two = pool_tracking([one, one])
    assert (two.objects, two.id_switches, two.velocity_pairs) == (18, 2, 16)
    assert two.mota == pytest.approx(one.mota)
    assert two.velocity_rmse_px_per_sample == pytest.approx(one.velocity_rmse_px_per_sample)
    empty = TrackingScore()
    assert (empty.mota, empty.motp_px, empty.velocity_rmse_px_per_sample) == (None, None, None)
    assert empty.as_dict()["mota"] is None


def test_reports_must_carry_unique_track_ids() -> None:
    frames, _ = case()
    with pytest.raises(ValueError, match="track id"):
        track_run(frames[:1], [[ReportedPoint((95.0, 0.0), "dynamic")]])
    with pytest.raises(ValueError, match="unique"):
        track_run(frames[:1], [[on_a(0, 1), on_b(0, 1)]])
    with pytest.raises(ValueError, match="reports"):
        track_run(frames, [])


def test_eval_json_and_table_carry_tracking_for_fused() -> None:
    frames, reports = case()
    detections = tuple(
        tuple(Detection(r.center, r.label, 0.9, track=r.track, velocity=r.velocity) for r in s)
        for s in reports
    )
    run = RunResult("hand", (FUSED,), tuple(frames), {FUSED: detections},
                    {FUSED: (1.0,) * 5}, 0, 10.0)
    doc = eval_json([run, run], [FUSED])
    assert doc["scenarios"][0]["tracking"][FUSED]["id_switches"] == 1
    pooled = doc["tracking"][FUSED]
    assert (pooled["objects"], pooled["id_switches"]) == (18, 2)
    assert pooled["mota"] == pytest.approx(1.0 - 3.0 / 9.0, abs=1e-6)
    assert pooled["motp_px"] == pytest.approx(2.0 / 8.0, abs=1e-6)
    assert pooled["velocity_rmse_px_per_sample"] == pytest.approx(math.sqrt(25 / 8), abs=1e-6)
    lines = format_table(doc, [run, run]).splitlines()
    header = next(i for i, line in enumerate(lines) if line.startswith("tracking"))
    assert lines[header + 2].split()[:4] == [FUSED, "0.67", "0.25", "2"]


def test_eval_json_pools_runs_with_and_without_fused() -> None:
    frames, reports = case()
    detections = tuple(
        tuple(Detection(r.center, r.label, 0.9, track=r.track, velocity=r.velocity) for r in s)
        for s in reports
    )
    both = RunResult("both", ("kf", FUSED), tuple(frames), {"kf": detections, FUSED: detections},
                     {"kf": (1.0,) * 5, FUSED: (1.0,) * 5}, 0, 10.0)
    kf_only = RunResult("kf-only", ("kf",), tuple(frames), {"kf": detections},
                        {"kf": (1.0,) * 5}, 0, 10.0)
    assert common_methods([both, kf_only]) == ["kf"]
    doc = eval_json([both, kf_only], common_methods([both, kf_only]))
    assert list(doc["tracking"]) == ["kf"]
    assert [list(s["tracking"]) for s in doc["scenarios"]] == [["kf"], ["kf"]]
    assert doc["tracking"]["kf"]["objects"] == 18
    with pytest.raises(ValueError, match=r"kf-only: no results for \['fused'\]"):
        eval_json([both, kf_only], ["kf", FUSED])


def test_trackers_are_fused_and_the_classifiers_that_say_so() -> None:
    from deploy.results import is_tracker
    from services.classifiers import registry

    assert is_tracker(FUSED) and is_tracker("kf")
    assert not any(is_tracker(m) for m in ("sta", "mba", "cba1", "cba2", "madeup"))
    assert all(is_tracker(m) == registry.load(m).tracks for m in registry.available())
