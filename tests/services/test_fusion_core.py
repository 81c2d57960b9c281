"""Fusion core on plain detections: voting rules, association, tracking lifecycle, hysteresis."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from services.fusion.core import (
    BASELINE_SAMPLES,
    SPEED_CAP_PX,
    TRACK_FEATURES,
    Fusion,
    FusionConfig,
    TrackModel,
    _Decision,
    associate,
    log_odds,
    vote,
)
from services.types import Detection, Label

HAND_TABLE = {"sta": (2.0, 0.0), "mba": (1.5, -0.4), "cba1": (0.2, -0.8), "cba2": (0.0, -1.0),
              "kf": (2.0, -1.0)}
"""A fixed table for the tests of the evidence rule's mechanics (the first, hand-made one):
the shipped table is fitted on dev (services/fusion/evidence.toml) and may change."""
EVIDENCE = FusionConfig(vote_rule="evidence", evidence=HAND_TABLE, evidence_bias=-0.5)


def det(x: float, y: float, label: str = "dynamic") -> Detection:
    return Detection(center=(x, y), label=label, confidence=0.9)  # type: ignore[arg-type]


def test_majority_with_four_three_and_two_methods() -> None:
    w = {m: 1.0 for m in ("sta", "mba", "cba1", "cba2")}
    four: dict[str, Label] = {
        "sta": "dynamic", "mba": "dynamic", "cba1": "dynamic", "cba2": "static"
    }
    assert vote(four, "majority", w)[0] == "dynamic"
    assert vote({"mba": "dynamic", "cba1": "static", "cba2": "dynamic"}, "majority", w)[0] == (
        "dynamic"
    )
    assert vote({"mba": "dynamic", "cba1": "static", "cba2": "static"}, "majority", w)[0] == (
        "static"
    )
    # Two methods split: not a majority.
    assert vote({"mba": "dynamic", "cba1": "static"}, "majority", w)[0] == "static"
    assert vote({"mba": "dynamic", "cba1": "dynamic"}, "majority", w)[0] == "dynamic"


def test_any_and_unanimous() -> None:
    w = {"a": 1.0, "b": 1.0}
    split: dict[str, Label] = {"a": "dynamic", "b": "static"}
    assert vote(split, "any", w)[0] == "dynamic"
    assert vote(split, "unanimous", w)[0] == "static"
    assert vote({"a": "dynamic", "b": "dynamic"}, "unanimous", w) == ("dynamic", 1.0)


def test_weighted_lowers_sta_while_rotating() -> None:
    reports = {"sta": [det(10, 10)], "mba": [det(10, 11, "static")]}
    cfg = FusionConfig(vote_rule="weighted", weights={"sta": 1.0, "mba": 0.8})
    straight = Fusion(cfg).update(reports, omega_rad=0.0)
    turning = Fusion(cfg).update(reports, omega_rad=math.radians(10))
    assert straight[0].label == "dynamic"
    assert turning[0].label == "static"


def test_association_groups_methods_within_gate() -> None:
    groups = associate(
        {"mba": [det(0, 0), det(100, 0)], "cba1": [det(3, 0), det(200, 0)]}, gate_px=15
    )
    members = sorted(sorted(m) for _, m in groups)
    assert members == [["cba1"], ["cba1", "mba"], ["mba"]]


def test_silence_of_a_dynamic_only_method_is_a_static_vote() -> None:
    tracks = Fusion().update({"sta": [], "mba": [det(0, 0)], "cba1": [det(1, 0)]})
    assert tracks[0].votes == {"sta": "static", "mba": "dynamic", "cba1": "dynamic"}
    assert tracks[0].label == "dynamic"


def test_tracks_estimate_velocity_and_confirm() -> None:
    fusion = Fusion()
    out = []
    for t in range(8):
        out = fusion.update({"mba": [det(10 + 3.0 * t, 50)], "cba1": [det(10 + 3.0 * t, 51)]})
    assert len(out) == 1
    assert out[0].state == "confirmed"
    assert out[0].id == 1
    assert out[0].velocity[0] == pytest.approx(3.0, abs=0.5)
    assert out[0].covariance.shape == (4, 4)


def test_lifecycle_coasting_then_deleted() -> None:
    cfg = FusionConfig(max_coast_samples=2)
    fusion = Fusion(cfg)
    for t in range(4):
        fusion.update({"mba": [det(10 + t, 50)]})
    states = [[tr.state for tr in fusion.update({"mba": []})] for _ in range(3)]
    assert states == [["coasting"], ["coasting"], []]
    # A tentative track is dropped at its first miss.
    fusion.update({"mba": [det(300, 300)]})
    assert fusion.update({"mba": []}) == []


def test_a_dynamic_track_is_published_static_once_it_has_coasted_long() -> None:
    # The majority rule, so that the label is the votes' and not the shipped model's.
    fusion = Fusion(FusionConfig(vote_rule="majority", coast_static_after=2))
    walker = [{"mba": [det(10 + 3.0 * t, 50)], "cba1": [det(10 + 3.0 * t, 50)]}
              for t in range(8)]
    assert [fusion.update(sample)[0].label for sample in walker[:5]][-1] == "dynamic"
    coasting = [fusion.update({"mba": [], "cba1": []})[0] for _ in range(2)]
    assert [(t.state, t.label) for t in coasting] == [("coasting", "dynamic"),
                                                      ("coasting", "static")]
    assert coasting[1].confidence == 0.5
    # Measured again, it is its own (dynamic) self, under the same id.
    back = fusion.update(walker[7])
    assert [(t.id, t.state, t.label) for t in back] == [(coasting[0].id, "confirmed", "dynamic")]
    with pytest.raises(ValueError, match="coast_static_after"):
        FusionConfig(coast_static_after=0)


def test_hysteresis_keeps_a_confirmed_dynamic_track_on_one_dissent() -> None:
    # label_hysteresis governs the per-sample rules; the evidence rule is tested below.
    fusion = Fusion(FusionConfig(vote_rule="majority", label_hysteresis=2))
    for t in range(5):
        fusion.update({"mba": [det(10 + 3 * t, 50)], "cba1": [det(10 + 3 * t, 50)]})
    dissent = {"mba": [det(25, 50, "static")], "cba1": [det(25, 50, "static")]}
    assert fusion.update(dissent)[0].label == "dynamic"
    again = {"mba": [det(28, 50, "static")], "cba1": [det(28, 50, "static")]}
    assert fusion.update(again)[0].label == "static"


def test_rule_changes_at_runtime_and_bad_rule_is_rejected() -> None:
    fusion = Fusion()
    fusion.set_rule("any")
    assert fusion.config.vote_rule == "any"
    with pytest.raises(ValueError, match="vote rule 'most'"):
        fusion.set_rule("most")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="vote_rule"):
        FusionConfig(vote_rule="most")  # type: ignore[arg-type]


def test_two_objects_keep_their_ids() -> None:
    fusion = Fusion()
    for t in range(5):
        out = fusion.update({"mba": [det(3.0 * t, 0), det(100, 3.0 * t)]})
    ids = {tr.id: tr.position for tr in out}
    assert len(ids) == 2
    assert np.allclose(sorted(ids), [1, 2])


def test_evidence_one_dissent_does_not_flip_a_dynamic_track() -> None:
    fusion = Fusion(EVIDENCE)
    for t in range(6):
        out = fusion.update({"mba": [det(10 + 3 * t, 50)], "cba1": [det(10 + 3 * t, 50)]})
    assert out[0].label == "dynamic" and out[0].state == "confirmed"
    dissent = {"mba": [det(28, 50, "static")], "cba1": [det(28, 50, "static")]}
    assert fusion.update(dissent)[0].label == "dynamic"
    labels = [fusion.update(dissent)[0].label for _ in range(2)]
    assert labels[-1] == "static"


def test_evidence_silence_of_sta_adds_nothing_and_cba_agreement_alone_is_not_motion() -> None:
    cfg = EVIDENCE
    assert log_odds({"sta": "static"}, cfg.evidence, cfg.evidence_bias) == cfg.evidence_bias
    # Both CBA methods claim motion, kf and MBA see a static object: the measured FP pattern.
    votes: dict[str, Label] = {
        "cba1": "dynamic", "cba2": "dynamic", "kf": "static", "mba": "static", "sta": "static"
    }
    assert vote(votes, "evidence", {}, evidence=cfg.evidence, bias=cfg.evidence_bias)[0] == (
        "static"
    )
    three: dict[str, Label] = {
        "cba1": "dynamic", "cba2": "dynamic", "kf": "dynamic", "mba": "static"
    }
    label, conf = vote(three, "evidence", {}, evidence=cfg.evidence, bias=cfg.evidence_bias)
    assert label == "dynamic" and 0.5 < conf < 1.0
    # kf alone (others silent) is enough: its dynamic vote is the strongest measured.
    assert vote({"kf": "dynamic"}, "evidence", {}, evidence=cfg.evidence, bias=-0.5)[0] == (
        "dynamic"
    )


def test_evidence_rule_beats_majority_on_sta_silence() -> None:
    reports = {"sta": [], "mba": [det(0, 0, "static")], "kf": [det(1, 0)]}
    assert Fusion(EVIDENCE).update(reports)[0].label == "dynamic"
    # Majority counts STA's silence as a static vote: two static against one dynamic.
    assert Fusion(FusionConfig(vote_rule="majority")).update(reports)[0].label == "static"


def test_evidence_of_sta_drops_while_rotating() -> None:
    reports = {"sta": [det(10, 10)], "mba": [det(10, 11, "static")]}
    assert Fusion(EVIDENCE).update(reports, omega_rad=0.0)[0].label == "dynamic"
    assert Fusion(EVIDENCE).update(reports, omega_rad=math.radians(10))[0].label == "static"


def test_evidence_accumulates_over_a_track() -> None:
    # One weak dynamic vote per sample (CBA-I: 0.2 against the -0.5 prior) never makes it
    # dynamic; a strong one (kf) does at once, and the log-odds stays within the cap.
    weak = Fusion(EVIDENCE)
    strong = Fusion(EVIDENCE)
    for t in range(6):
        w = weak.update({"cba1": [det(3.0 * t, 0)]})
        s = strong.update({"kf": [det(3.0 * t, 0)]})
        assert w[0].label == "static"
        assert s[0].label == "dynamic"
    # 1.5 per sample with decay 0.7 would settle at 5; the cap holds it at 4.
    cap = EVIDENCE.evidence_cap
    assert s[0].confidence == pytest.approx(1 / (1 + math.exp(-cap)))


def test_runtime_switch_to_evidence_and_back() -> None:
    reports = {"sta": [], "mba": [det(0, 0, "static")], "kf": [det(1, 0)]}
    fusion = Fusion(FusionConfig(vote_rule="majority"))
    assert fusion.update(reports)[0].label == "static"
    fusion.set_rule("evidence")
    # The track's evidence was kept under majority, so the switch takes effect at once.
    assert fusion.update(reports)[0].label == "dynamic"


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"evidence": {"kf": (-1.0, -1.0)}}, "evidence"),
        ({"default_evidence": (1.0, 0.5)}, "evidence"),
        ({"evidence_decay": 1.5}, "evidence_decay"),
        ({"evidence_cap": 0.0}, "evidence_cap"),
        ({"evidence_bias": float("nan")}, "evidence_bias"),
    ],
)
def test_evidence_config_is_checked(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(ValueError, match=field):
        FusionConfig(**kwargs)  # type: ignore[arg-type]


def test_the_evidence_rule_never_falls_back_to_the_default_table() -> None:
    # Fusion passes its own (context-weighted) table; a call without one is a bug, not a
    # silent vote with FusionConfig()'s defaults.
    with pytest.raises(ValueError, match="evidence table"):
        vote({"mba": "dynamic"}, "evidence", {})
    table = {"mba": (3.0, -3.0)}
    assert vote({"mba": "dynamic"}, "evidence", {}, evidence=table, bias=-2.0)[0] == "dynamic"
    assert vote({"mba": "dynamic"}, "evidence", {}, evidence=table, bias=-4.0)[0] == "static"


def stump(feature: str, threshold: float, below: float, above: float) -> TrackModel:
    """A one-split track model: log-odds `below` when `feature` <= `threshold`, else `above`."""
    i = TRACK_FEATURES.index(feature)
    return TrackModel(TRACK_FEATURES, 0.0, feature=np.array([[i, 0, 0]]),
                      threshold=np.array([[threshold, 0.0, 0.0]]), left=np.array([[1, 1, 2]]),
                      right=np.array([[2, 1, 2]]), value=np.array([[0.0, below, above]]))


MOTION = stump("baseline_speed_px", 1.5, -3.0, 3.0)
"""A hand-made track model: a track that moved more than 1.5 px/sample is dynamic."""
TRACK = FusionConfig(vote_rule="track", evidence=HAND_TABLE, evidence_bias=-0.5,
                     track_model=MOTION)


def test_the_default_rule_is_the_track_rule_with_the_shipped_model() -> None:
    cfg = Fusion().config
    assert cfg.vote_rule == "track" and cfg.suppress_duplicates
    assert cfg.track_model.features == TRACK_FEATURES and len(cfg.track_model.feature) > 1


def test_the_track_rule_calls_a_steady_mover_dynamic_that_the_votes_call_static() -> None:
    """CBA-II alone says static (HAND_TABLE: -1) about two objects; the one moving 3 px per
    sample becomes dynamic from its motion, the one standing still stays static."""
    fusion = Fusion(TRACK)
    labels = []
    for t in range(8):
        out = fusion.update({"cba2": [det(10 + 3.0 * t, 50, "static"), det(200, 200, "static")]})
        labels.append({round(tr.position[1]): tr.label for tr in out})
    assert labels[0] == {50: "static", 200: "static"}  # a new track: its votes decide
    assert labels[-1] == {50: "dynamic", 200: "static"}
    # Under the evidence rule the same votes never make the mover dynamic.
    evidence = Fusion(EVIDENCE)
    for t in range(8):
        out = evidence.update({"cba2": [det(10 + 3.0 * t, 50, "static")]})
    assert out[0].label == "static"


def test_the_track_model_reads_motion_through_its_features() -> None:
    fusion = Fusion(TRACK)
    for t in range(BASELINE_SAMPLES + 3):
        fusion.update({"kf": [Detection(center=(4.0 * t, 0.0), label="static", confidence=1.0,
                                        velocity=(40.0, 0.0))]})
    from services.fusion.core import track_features

    (track,) = fusion._tracks
    d = _Decision(center=track.centers[-1], votes={"kf": "static", "mba": "dynamic"},
                  label="static", confidence=1.0, score=0.0, reported_speed=40.0,
                  ends=np.array([[0.0, 0.0], [12.0, 0.0]]))
    f = dict(zip(TRACK_FEATURES, track_features(track, d, -0.1), strict=True))
    updates = BASELINE_SAMPLES + 3
    assert f["baseline_speed_px"] == pytest.approx(4.0)  # 4 px/sample over the last updates
    assert f["life_speed_px"] == pytest.approx(4.0)
    assert f["reported_speed_px"] == SPEED_CAP_PX  # capped
    assert f["updates"] == updates and f["coast_share"] == 0.0
    assert 0 < f["speed_significance"] <= SPEED_CAP_PX and f["speed_px"] > 0
    assert f["vote_evidence"] < 0  # kf said static every time
    assert (f["turn_rad"], f["extent_px"], f["voters"]) == (0.1, 12.0, 2)
    assert (f["vote_kf"], f["vote_mba"], f["vote_sta"]) == (-1.0, 1.0, 0.0)  # this update's
    assert f["recent_vote_kf"] == pytest.approx(-sum(0.6 ** k for k in range(updates)))
    assert f["dynamic_share_kf"] == 0.0 and f["recent_vote_mba"] == 0.0
    assert (f["ends_step_px"], f["ends_shear_px"]) == (0.0, 0.0)  # no member had endpoints


def test_a_second_dynamic_track_on_one_object_is_published_static() -> None:
    """Two candidates 20 px apart (beyond the association gate) become two tracks; when
    they drift within the gate, only the one with more updates carries the dynamic claim."""
    def run(suppress: bool) -> list[list[str]]:
        fusion = Fusion(FusionConfig(vote_rule="majority", suppress_duplicates=suppress))
        fusion.update({"kf": [det(0, 0)]})
        fusion.update({"kf": [det(3, 0)]})
        out = []
        for t in range(2, 6):
            tracks = fusion.update({"kf": [det(3.0 * t, 0), det(3.0 * t + 10, 0)]})
            out.append([tr.label for tr in sorted(tracks, key=lambda tr: tr.id)])
        return out

    assert run(False)[-1] == ["dynamic", "dynamic"]
    assert run(True)[-1] == ["dynamic", "static"]


def test_a_dynamic_track_along_a_stronger_one_s_segment_is_published_static() -> None:
    """A 60 px bar moving sideways, and a second candidate near one of its ends: 28 px from
    the bar's centre (beyond the gate), 3 px from its segment. With
    ``suppress_along_segment`` only the bar carries the dynamic claim; without it, both."""
    def run(along: bool) -> list[str]:
        fusion = Fusion(FusionConfig(vote_rule="majority", suppress_along_segment=along))
        tracks = []
        for t in range(6):
            y = 3.0 * t
            bar = Detection((30.0, y), "dynamic", 0.9, endpoints=((0.0, y), (60.0, y)))
            near_end = [det(58.0, y + 3.0)] if t >= 1 else []  # younger: the weaker one
            tracks = fusion.update({"kf": [bar, *near_end]})
        return [tr.label for tr in sorted(tracks, key=lambda tr: tr.id)]

    assert run(False) == ["dynamic", "dynamic"]
    assert run(True) == ["dynamic", "static"]


def test_ends_step_tells_a_rigid_mover_from_an_end_that_moved_alone() -> None:
    from services.fusion.core import ends_step

    wall = np.array([[0.0, 0.0], [40.0, 0.0]])
    assert ends_step(wall, wall) == (0.0, 0.0)
    assert ends_step(None, wall) == (0.0, 0.0)
    step, shear = ends_step(wall, wall + [3.0, 0.0])  # slides along its own long edge
    assert step == pytest.approx(3.0) and shear == pytest.approx(0.0)
    step, shear = ends_step(wall, np.array([[0.0, 0.0], [45.0, 0.0]]))  # one end revealed
    assert step == 0.0 and shear == pytest.approx(5.0)
    step, shear = ends_step(wall, (wall + [3.0, 0.0])[::-1])  # the ends listed the other way
    assert step == pytest.approx(3.0) and shear == pytest.approx(0.0)


def test_the_track_model_walks_its_trees_as_scikit_learn_does() -> None:
    """Left when the feature is <= the threshold; base plus one leaf per tree."""
    model = stump("speed_px", 2.0, -1.0, 4.0)
    x = np.zeros(len(TRACK_FEATURES))
    i = TRACK_FEATURES.index("speed_px")
    for speed, want in ((1.0, -1.0), (2.0, -1.0), (2.5, 4.0)):
        x[i] = speed
        assert model.log_odds(x) == want
    two = TrackModel(TRACK_FEATURES, 0.5, *(np.vstack([getattr(model, k)] * 2) for k in
                                            ("feature", "threshold", "left", "right", "value")))
    assert two.log_odds(x) == 0.5 + 2 * 4.0 and two.depth == 1
    assert TrackModel.constant(TRACK_FEATURES, -2.0).log_odds(x) == -2.0


def test_walking_many_tracks_at_once_gives_each_its_own_log_odds() -> None:
    """``log_odds_rows`` (fusion's walk of a sample's updated tracks) sums each row exactly
    as ``log_odds`` does, so labels do not depend on how many tracks a sample updates."""
    model = Fusion().config.track_model
    rng = np.random.default_rng(3)
    rows = rng.normal(size=(300, len(TRACK_FEATURES))) * 3.0
    rows[:, TRACK_FEATURES.index("updates")] = rng.integers(1, 40, len(rows))
    one_by_one = np.array([model.log_odds(r) for r in rows])
    assert np.array_equal(model.log_odds_rows(rows), one_by_one)
    assert np.array_equal(model.log_odds_rows(rows[:1]), one_by_one[:1])


def test_a_broken_track_model_is_refused() -> None:
    one = np.zeros((1, 1))
    with pytest.raises(ValueError, match="one shape"):
        TrackModel(TRACK_FEATURES, 0.0, one, one, one, one, np.zeros((1, 2)))
    with pytest.raises(ValueError, match="numbers"):
        TrackModel(TRACK_FEATURES, float("nan"), one, one, one, one, one)
    with pytest.raises(ValueError, match="out of range"):
        TrackModel(TRACK_FEATURES, 0.0, one + len(TRACK_FEATURES), one, one, one, one)
    with pytest.raises(ValueError, match="cycle"):  # a node whose child is its parent
        TrackModel(TRACK_FEATURES, 0.0, np.zeros((1, 2)), np.zeros((1, 2)),
                   np.array([[1, 0]]), np.array([[1, 1]]), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="track_decay"):
        FusionConfig(track_decay=2.0)


def test_the_track_model_reads_where_earlier_rays_saw_free_space() -> None:
    """A candidate in front of a wall, where every earlier scan's rays passed, has
    ``free_scans`` counted (capped) and no structure near; one on the wall has structure near;
    without scans both are 0 (decisions/fusion-free-space-features.md)."""
    from services.fusion.core import FREE_SCANS_CAP, TRACK_FEATURES
    from services.fusion.fit import _FeatureRecorder
    from services.types import PoseEstimate, ScanData

    bearings = np.radians(np.linspace(-40, 40, 161))
    wall = ScanData(100.0 / np.cos(bearings), bearings, 0.0, 400.0, 0.0)
    pose = PoseEstimate(0.0, 0.0, 0.0)
    free_at, near_at = TRACK_FEATURES.index("free_scans"), TRACK_FEATURES.index("structure_near")

    def last_features(scan: ScanData | None, center: tuple[float, float],
                      config: FusionConfig = TRACK) -> np.ndarray:
        fusion = _FeatureRecorder(config)
        for _ in range(8):
            fusion.rows.clear()
            fusion.update({"kf": [Detection(center=center, label="dynamic", confidence=1.0)]},
                          scan=scan, pose=pose)
        return fusion.rows[-1][1]

    in_front = last_features(wall, (60.0, 5.0))
    assert in_front[free_at] == FREE_SCANS_CAP and in_front[near_at] == 0.0
    on_wall = last_features(wall, (100.0, 5.0))
    assert on_wall[free_at] == 0.0 and on_wall[near_at] == 1.0
    blind = last_features(None, (60.0, 5.0))
    assert blind[free_at] == 0.0 and blind[near_at] == 0.0
    # A rule that does not read the grid (the evidence rule, gate off) traces no rays.
    unread = last_features(wall, (60.0, 5.0), replace(TRACK, vote_rule="evidence"))
    assert unread[free_at] == 0.0 and unread[near_at] == 0.0
