"""CBA-I_CLAS, time-based PEMD, decoupling, noise rule and the two classifiers on a
Fig. 23-like synthetic window (§2.3.2, §2.3.3, §3.1, Table II)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from services.classifiers.cba import (
    Cba1Classifier,
    Cba1Config,
    Cba2Classifier,
    Cba2Config,
    ClassifyConfig,
    cba1_analyse,
    cba2_analyse,
    classify_cluster,
    decouple,
    pemd_time,
)
from services.classifiers.cba.classifier import cba1_stages, cba2_stages
from services.classifiers.cba.classify import (
    centroid_motion,
    line_scatter_px,
    sample_components,
    subdivides,
)
from services.classifiers.cba.stats import cluster_stats
from services.types import Observation, PoseEstimate, ScanData

from .cba_scenes import fig23_like, scanned

POSE = PoseEstimate(200.0, 60.0, np.pi / 2, v=0.0)


def _owner_of(report_indices: np.ndarray, owner: np.ndarray) -> int:
    vals, counts = np.unique(owner[report_indices], return_counts=True)
    return int(vals[np.argmax(counts)])


@pytest.mark.parametrize("analyse,max_reports", [(cba1_analyse, 4), (cba2_analyse, 5)])
def test_fig23_like_scene_is_classified_as_table_ii(analyse, max_reports) -> None:  # type: ignore[no-untyped-def]
    rows, owner = fig23_like()
    reports = analyse(rows, POSE)
    # CBA-I: one cluster per object after CCM and the outlier (5) dropped. CBA-II: GK hands
    # the outlier to the right wall's lower piece, whose tilted axis then fails the split
    # test, so that wall may come out in two static pieces (the "grabbing" of §3.2.4).
    assert len(reports) <= max_reports
    assert all(_owner_of(r.stats.indices, owner) != 5 for r in reports)
    by_obj: dict[int, list] = {}  # type: ignore[type-arg]
    for r in reports:
        by_obj.setdefault(_owner_of(r.stats.indices, owner), []).append(r)
    assert sorted(by_obj) == [0, 1, 2, 3]
    for wall in (0, 1, 2):
        for r in by_obj[wall]:
            assert r.stats.std_ratio < 0.3 and r.label == "static"
    (moving,) = by_obj[3]  # the parallel pieces of the moving edge merged into one
    assert moving.stats.n == int(np.sum(owner == 3))
    assert moving.stats.std_ratio > 0.3
    assert moving.label == "dynamic" and moving.rule == "eigen"
    assert all(0.5 <= r.confidence <= 1.0 for r in reports)


def _doubled_fig23() -> tuple[np.ndarray, np.ndarray]:
    """fig23's window and one twice as dense: every beam b becomes beams 2b (the same echo)
    and 2b + 1 (an echo 0.3 px away)."""
    rows, _ = fig23_like()
    dense = np.repeat(rows, 2, axis=0)
    dense[0::2, 3] = 2 * rows[:, 3]
    dense[1::2, 3] = 2 * rows[:, 3] + 1
    dense[1::2, 0] += 0.3
    return rows, dense


@pytest.mark.parametrize("stages", [cba1_stages, cba2_stages])
def test_a_beam_stride_clusters_only_the_kept_beams_and_names_the_windows_beams(
    stages: Any,
) -> None:
    # A window twice as dense as fig23's (_doubled_fig23). Stride 2 keeps exactly the first
    # echo of each beam pair, so it must give fig23's own result, with every beam number
    # doubled back to the dense window's.
    rows, dense = _doubled_fig23()
    config = (Cba1Config if stages is cba1_stages else Cba2Config)
    sparse = stages(rows, POSE)
    strided = stages(dense, POSE, config(beam_stride=2))
    assert len(strided.points) == len(rows)
    np.testing.assert_array_equal(strided.points[:, :3], rows[:, :3])
    np.testing.assert_array_equal(strided.points[:, 3], 2 * rows[:, 3])
    assert [r.label for r in strided.reports] == [r.label for r in sparse.reports]
    assert [r.beams for r in strided.reports] == [
        tuple(2 * b for b in r.beams) for r in sparse.reports]
    assert [r.stats.center.tolist() for r in strided.reports] == [
        r.stats.center.tolist() for r in sparse.reports]
    # Every beam: the dense window clusters both echoes of each beam.
    assert len(stages(dense, POSE).points) == len(dense)


@pytest.mark.parametrize("stages", [cba1_stages, cba2_stages])
def test_a_beam_stride_bounds_the_kept_rows_by_max_points_and_the_window_by_k_times(
    stages: Any,
) -> None:
    # fig23's window twice as dense (beams 2b and 2b + 1) holds 2n rows, n of them on the
    # kept beams. With max_points = n: every beam is over budget; stride 2 clusters the n.
    from services.classifiers.base import InputOverBudget

    rows, dense = _doubled_fig23()
    n = len(rows)
    config = Cba1Config if stages is cba1_stages else Cba2Config
    with pytest.raises(InputOverBudget, match="budget"):
        stages(dense, POSE, config(max_points=n))
    assert len(stages(dense, POSE, config(max_points=n, beam_stride=2)).points) == n
    # The kept rows themselves are held to max_points ...
    with pytest.raises(InputOverBudget, match="budget"):
        stages(dense, POSE, config(max_points=n - 1, beam_stride=2))
    # ... and the node takes a window of up to max_points x k rows before joining it.
    clf = (Cba1Classifier if stages is cba1_stages else Cba2Classifier)(
        config(max_points=n, beam_stride=2))
    assert clf.points_budget() == 2 * n


@pytest.mark.parametrize("bad", [0, -1, 1.5, True])
def test_a_beam_stride_must_be_a_whole_number_of_beams(bad: Any) -> None:
    for config in (Cba1Config, Cba2Config):
        with pytest.raises(ValueError, match="beam_stride"):
            config(beam_stride=bad)


def test_detections_carry_centre_endpoints_and_beams() -> None:
    rows, _ = fig23_like()
    scan = ScanData(np.full(24, np.inf), np.zeros(24), 0.17, 100.0, 5.0)
    for clf in (Cba1Classifier(), Cba2Classifier()):
        dets = clf.classify(Observation(5, scan, POSE, rows))
        assert 4 <= len(dets) <= 5
        assert sum(d.label == "dynamic" for d in dets) == 1
        for d in dets:
            assert d.endpoints is not None and d.beams
            (x0, y0), (x1, y1) = d.endpoints
            mid = ((x0 + x1) / 2, (y0 + y1) / 2)
            assert np.hypot(mid[0] - d.center[0], mid[1] - d.center[1]) < 25.0
    assert Cba1Classifier.name == "cba1" and Cba2Classifier.name == "cba2"
    assert Cba1Classifier.inputs == frozenset({"points", "pose"})


def test_noise_rule_drops_small_clusters() -> None:
    rows = np.array([[0.0, 0.0, 0.0, 0.0], [50.0, 50.0, 1.0, 1.0], [51.0, 50.0, 2.0, 2.0]])
    assert cba1_analyse(rows, POSE) == []


def test_pemd_catches_an_edge_sliding_along_itself() -> None:
    rng = np.random.default_rng(7)
    # A 12 px edge sliding down its own line at 3 px/sample, robot at rest: line-like.
    rows = scanned((170.0, 130.0), (170.0, 142.0), (0.0, -3.0), rng, spacing_px=2.0)
    st = cluster_stats(rows[:, :2], np.arange(len(rows)))
    assert st.std_ratio < 0.3
    assert pemd_time(rows[:, :2], rows[:, 2], st, POSE) is not None
    still = scanned((170.0, 130.0), (170.0, 142.0), (0.0, 0.0), rng, spacing_px=2.0)
    st2 = cluster_stats(still[:, :2], np.arange(len(still)))
    assert pemd_time(still[:, :2], still[:, 2], st2, POSE) is None


def test_pemd_ignores_a_static_wall_sliding_with_the_beams() -> None:
    # The robot drives up past a long wall at 2.5 px/sample; each sample's echoes lie 2.5 px
    # further up (beam-limited ends), exactly as a static wall looks on the ring.
    rng = np.random.default_rng(8)
    rows = scanned((155.0, 60.0), (155.0, 80.0), (0.0, 2.5), rng)
    pose = PoseEstimate(200.0, 70.0, np.pi / 2, v=2.5)
    st = cluster_stats(rows[:, :2], np.arange(len(rows)))
    assert pemd_time(rows[:, :2], rows[:, 2], st, pose) is None
    # Without knowing the robot moves, the same window would pass as sliding.
    assert pemd_time(rows[:, :2], rows[:, 2], st, POSE) is not None


def _crossing() -> tuple[np.ndarray, np.ndarray]:
    rows, owner = [], []
    for t in range(5):
        for k, (x, y) in enumerate(((96.0 + 12 * t, 100.0), (124.0, 76.0 + 12 * t))):
            for dx in (-1.0, 0.0, 1.0):
                rows.append([x + dx, y + 0.3 * dx, float(t), 0.0])
                owner.append(k)
    return np.array(rows), np.array(owner)


def test_decoupling_separates_two_crisscrossing_objects() -> None:
    rows, owner = _crossing()
    groups = decouple(rows[:, :2], rows[:, 2], np.arange(len(rows)))
    assert len(groups) == 2
    assert sorted(sorted(set(owner[g].tolist())) for g in groups) == [[0], [1]]


def test_decoupling_leaves_one_object_alone() -> None:
    rng = np.random.default_rng(9)
    rows = scanned((50.0, 0.0), (50.0, 25.0), (-4.0, 0.0), rng)
    groups = decouple(rows[:, :2], rows[:, 2], np.arange(len(rows)))
    assert len(groups) == 1


@pytest.mark.parametrize("field,value", [("kappa", 0.0), ("min_points", 0),
                                         ("decouple_link_px", 0.0), ("pemd_min_shift_px", 0.0),
                                         ("pemd_grazing_sin", 1.0),
                                         ("min_speed_px_per_sample", -1.0),
                                         ("still_max_scatter_px", 0.0)])
def test_config_rejects_bad_values_naming_the_field(field: str, value: Any) -> None:
    with pytest.raises(ValueError, match=field):
        ClassifyConfig(**{field: value})


def test_blob_within_the_noise_is_static_whatever_its_ratio() -> None:
    rng = np.random.default_rng(7)
    rows = np.column_stack([
        150.0 + rng.normal(0.0, 0.8, 5), 90.0 + rng.normal(0.0, 0.8, 5),
        np.arange(5.0), np.full(5, 14.0),
    ])
    st = cluster_stats(rows[:, :2], np.arange(5))
    assert st.std_ratio > 0.3  # a round blob: CBA-I_CLAS alone would call it dynamic
    reports = cba1_analyse(rows, POSE)
    assert [r.label for r in reports] == ["static"]


def test_decoupling_splits_two_objects_on_non_neighbouring_beams_within_the_link() -> None:
    # Two walkers 12 px apart at every instant (under the 15 px link) but seen by beams two
    # apart: distinct at each timestamp, so decoupled; on neighbouring beams they would not be.
    rows = []
    for t in range(5):
        rows.append([100.0 + 4 * t, 50.0, t, 8.0])
        rows.append([100.0 + 4 * t, 62.0, t, 10.0])
    arr = np.array(rows)
    idx = np.arange(len(arr))
    assert len(decouple(arr[:, :2], arr[:, 2], idx, beams=arr[:, 3])) == 2
    beams_adjacent = np.where(arr[:, 3] == 10.0, 9.0, 8.0)
    assert len(decouple(arr[:, :2], arr[:, 2], idx, beams=beams_adjacent)) == 1


def test_pemd_needs_more_than_the_cone_jitter_far_away() -> None:
    # One echo in each of two samples, 6 px apart along a line: beyond the 4 px floor at
    # 20 px range, but not at 90 px, where the §3.3 cone correction can move an echo by
    # r tan(5 deg) ~ 7.9 px with no motion at all.
    rows = np.array([[0.0, 0.0, 0.0, 0.0], [0.0, 6.0, 1.0, 0.0]])
    st = cluster_stats(rows[:, :2], np.arange(2))
    cfg = ClassifyConfig()
    near = PoseEstimate(20.0, 3.0, np.pi, v=0.0)
    far = PoseEstimate(90.0, 3.0, np.pi, v=0.0)
    assert pemd_time(rows[:, :2], rows[:, 2], st, near, cfg) is not None
    assert pemd_time(rows[:, :2], rows[:, 2], st, far, cfg) is None


def _corner(velocity: tuple[float, float], rng: np.random.Generator) -> np.ndarray:
    # A box corner seen over five samples: two perpendicular faces, an L whose
    # sqrt(lambda_2)/sqrt(lambda_1) is far above kappa.
    a = scanned((150.0, 100.0), (150.0, 120.0), velocity, rng)
    b = scanned((150.0, 100.0), (170.0, 100.0), velocity, rng)
    b[:, 3] = -1.0 - b[:, 3]  # the beams go on round the corner: one surface per sample
    return np.vstack([a, b])


def _classify_whole(rows: np.ndarray, config: ClassifyConfig | None = None) -> Any:
    return classify_cluster(rows[:, :2], rows[:, 2], rows[:, 3], np.arange(len(rows)), POSE,
                            config or ClassifyConfig())


def test_a_standing_corner_is_static_whatever_its_shape() -> None:
    rows = _corner((0.0, 0.0), np.random.default_rng(11))
    report = _classify_whole(rows)
    assert report.stats.std_ratio > 0.3
    assert report.label == "static" and report.rule == "still"
    # Without the standing-cluster test the same cluster passes CBA-I_CLAS as dynamic.
    off = _classify_whole(rows, ClassifyConfig(min_speed_px_per_sample=0.0))
    assert off.label == "dynamic" and off.rule == "eigen"


def test_a_moving_corner_stays_dynamic() -> None:
    rows = _corner((-3.0, 0.0), np.random.default_rng(12))  # the slowest speed of §2.1
    report = _classify_whole(rows)
    assert report.label == "dynamic" and report.rule == "eigen"


def test_centroid_motion_speed_and_scatter() -> None:
    t = np.repeat(np.arange(5.0), 2)
    xy = np.column_stack([2.0 * t + np.tile([0.0, 1.0], 5), np.zeros(10)])
    speed, scatter = centroid_motion(xy, t)
    assert speed == pytest.approx(2.0) and scatter == pytest.approx(0.0, abs=1e-9)
    # Out and back (one walker's early samples, another's late ones): slow but scattered.
    back = np.column_stack([np.array([0.0, 6.0, 12.0, 6.0, 0.0]), np.zeros(5)])
    speed, scatter = centroid_motion(back, np.arange(5.0))
    assert speed < 1.5 and scatter > ClassifyConfig().still_max_scatter_px
    assert centroid_motion(xy[:2], np.zeros(2)) == (0.0, 0.0)


def test_a_cluster_holding_two_objects_in_one_sample_subdivides() -> None:
    rows = np.array([[0.0, 0.0, 0.0, 3.0], [40.0, 0.0, 0.0, 9.0], [1.0, 0.0, 1.0, 3.0]])
    assert subdivides(rows[:, :2], rows[:, 2], rows[:, 3], 15.0)
    assert not subdivides(rows[[0, 2], :2], rows[[0, 2], 2], rows[[0, 2], 3], 15.0)


def _arc(radius_px: float, beams: int, samples: int, step_deg: float = 15.0) -> np.ndarray:
    """Rows [x, y, t, beam]: one echo per beam per sample on a circle round the origin, the
    beams ``step_deg`` apart (the ring's spacing): a surface facing the robot."""
    rows = []
    for t in range(samples):
        for b in range(beams):
            a = np.deg2rad(step_deg * b)
            rows.append([radius_px * np.cos(a), radius_px * np.sin(a), float(t), float(b)])
    return np.array(rows)


@pytest.mark.parametrize("beams,samples", [(4, 3), (14, 5)])  # 12 and 70 rows: both paths
def test_a_far_wall_is_one_component_per_sample_with_the_range_scaled_link(
    beams: int, samples: int
) -> None:
    rows = _arc(75.0, beams, samples)  # neighbouring echoes 19.6 px apart, over the 15 px link
    origin = np.zeros(2)
    cfg = ClassifyConfig()
    comp = sample_components(rows[:, :2], rows[:, 2], rows[:, 3], cfg.decouple_link_px,
                             origin, cfg.decouple_link_rad)
    assert len(np.unique(comp)) == samples
    for t in range(samples):
        assert len(np.unique(comp[rows[:, 2] == t])) == 1
    # A fixed distance splits the wall into single beams.
    fixed = sample_components(rows[:, :2], rows[:, 2], rows[:, 3], cfg.decouple_link_px)
    assert len(np.unique(fixed)) == len(rows)


@pytest.mark.parametrize("seed", range(24))
def test_the_components_equal_a_graph_search_over_every_pair(seed: int) -> None:
    # With a sensor origin the components are the runs of (t, beam) order between unlinked
    # neighbours. A graph search (scipy's connected_components) over every pair that the
    # rule links (same sample, same or neighbouring beam, within the range-scaled link) must
    # give the same labels, numbered alike: windows of 2-400 echoes, one per beam and
    # sample, with gaps in the beams and the rows shuffled.
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    rng = np.random.default_rng(seed)
    n_beams = int(rng.integers(2, 12)) if seed % 2 else int(rng.integers(20, 120))
    rows = []
    for t in range(int(rng.integers(1, 6))):
        for b in np.flatnonzero(rng.random(n_beams) < 0.8):
            r = 40.0 + 30.0 * np.sin(b / 7.0) + rng.normal(0.0, 3.0)
            a = np.deg2rad((15.0 if seed % 2 else 0.36) * b)
            rows.append([r * np.cos(a), r * np.sin(a), float(t), float(b)])
    if len(rows) < 2:
        rows += [[40.0, 0.0, 9.0, 0.0], [40.0, 5.0, 9.0, 1.0]]
    pts = np.array(rows)[rng.permutation(len(rows))]
    xy, t, beams = pts[:, :2], pts[:, 2], pts[:, 3]
    cfg = ClassifyConfig()
    comp = sample_components(xy, t, beams, cfg.decouple_link_px, np.zeros(2),
                             cfg.decouple_link_rad)

    n = len(pts)
    i, j = np.triu_indices(n, 1)
    rng_px = np.hypot(xy[:, 0], xy[:, 1])
    reach = np.maximum(cfg.decouple_link_px, cfg.decouple_link_rad * 0.5 * (rng_px[i] + rng_px[j]))
    keep = (np.sum((xy[i] - xy[j]) ** 2, axis=1) <= reach * reach) & (t[i] == t[j]) & (
        np.abs(beams[i] - beams[j]) <= 1)
    graph = csr_matrix((np.ones(int(keep.sum())), (i[keep], j[keep])), shape=(n, n))
    _, expected = connected_components(graph, directed=False)
    np.testing.assert_array_equal(comp, expected)


def test_two_echoes_of_one_beam_and_sample_still_link_pairwise() -> None:
    # Two echoes of beam 0 in one sample (not a window the map builder makes) take the
    # pairwise path: the near one links with beam 1's echo 8 px away, the far one stays alone.
    # (Runs of (t, beam) order would put the far one between them and link nothing.)
    rows = np.array([[40.0, 0.0, 0.0, 0.0], [40.0, 30.0, 0.0, 0.0], [40.0, 8.0, 0.0, 1.0]])
    cfg = ClassifyConfig()
    comp = sample_components(rows[:, :2], rows[:, 2], rows[:, 3], cfg.decouple_link_px,
                             np.zeros(2), cfg.decouple_link_rad)
    assert comp.tolist() == [0, 1, 0]


def test_two_near_objects_on_neighbouring_beams_stay_apart() -> None:
    # The same 15 deg beam step at 40 px: neighbouring echoes ~10 px apart on one surface;
    # two echoes 19 px apart there are two objects (Fig. 24), however the link scales.
    rows = np.array([[40.0, 0.0, 0.0, 0.0], [40.0, 19.0, 0.0, 1.0]])
    cfg = ClassifyConfig()
    comp = sample_components(rows[:, :2], rows[:, 2], rows[:, 3], cfg.decouple_link_px,
                             np.zeros(2), cfg.decouple_link_rad)
    assert comp[0] != comp[1]


def test_line_scatter_corrects_for_the_fitted_line() -> None:
    assert line_scatter_px(1.0, np.arange(5.0)) == pytest.approx(np.sqrt(5 / 3))
    assert line_scatter_px(1.0, np.repeat(np.arange(3.0), 2)) == pytest.approx(np.sqrt(3))
    assert line_scatter_px(0.0, np.arange(2.0)) == np.inf


def _wall_hits(offsets: list[float]) -> np.ndarray:
    """Three beams on a static-looking wall along x at y = 110 (50 px ahead of POSE), their
    hits shifted along it by ``offsets[t]`` in sample t."""
    rows = [
        [200.0 + s + off, 110.0, float(t), float(5 + k)]
        for t, off in enumerate(offsets) for k, s in enumerate((-10.0, 0.0, 10.0))
    ]
    return np.array(rows)


def test_pemd_on_ends_that_jump_once_is_overruled_by_the_unsteady_centroid() -> None:
    # Fig. 25's slanted wall 3: for two samples every beam's hit lands a beam spacing along
    # the wall and stays there. Both ends pass what PEMD needs in one step, but the echoes as
    # a whole did not travel: the centroid jumps once instead of moving steadily.
    jump = _wall_hits([0.0, 0.0, 0.0, 12.0, 12.0])
    st = cluster_stats(jump[:, :2], np.arange(len(jump)))
    assert st.std_ratio < 0.3
    assert pemd_time(jump[:, :2], jump[:, 2], st, POSE) is not None
    report = _classify_whole(jump)
    assert report.label == "static" and report.rule == "unsteady"
    # The same edge carried steadily at 4 px/sample along itself: PEMD stands.
    steady = _classify_whole(_wall_hits([0.0, 4.0, 8.0, 12.0, 16.0]))
    assert steady.label == "dynamic" and steady.rule == "pemd"
    # And with the requirement off, the jump is called dynamic, as PEMD alone would.
    off = _classify_whole(jump, ClassifyConfig(pemd_min_speed_px_per_sample=0.0,
                                               pemd_max_scatter_ratio=1e9))
    assert off.label == "dynamic" and off.rule == "pemd"
