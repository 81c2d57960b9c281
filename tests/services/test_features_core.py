"""Tests of the feature-extractor core (paper §2.1.1 Figs. 7, 8a, 8b and the RLS fit; §2.2.1).

Scans are built with the analytic cone-sensor helpers of ``test_odometry_core`` (the nearest
obstacle point inside each sonar cone), projected with the map builder's ``project_scan``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from services.features.core import (
    FeatureConfig,
    demarcate_objects,
    extract_features,
    rls_fit_edges,
)
from services.odometry.core import MapBuilder, MapBuilderConfig, project_scan
from services.types import PoseEstimate, ScanData, Segment
from tests.services.test_odometry_core import cone_scan, ring_scan

AHEAD = (0.0, 0.0, math.pi / 2)  # sensor 11 looks along +y, 0-10 to the right


def features_of(segments=(), circles=(), pose=AHEAD, beams=None, config=None):
    ranges, _ = cone_scan(pose, segments, circles)
    scan = ring_scan(ranges)
    points = project_scan(scan, PoseEstimate(*pose))
    return ranges, extract_features(scan, points, config or FeatureConfig(), beams)


def beam_sets(segments: list[Segment]) -> list[tuple[int, ...]]:
    return [s.beams for s in segments]


# Fig. 7: wall A on the front-right, wall B on the front-left, free space on sensor 11.
FIG7 = [((38.0, 20.0), (6.0, 38.0)), ((-6.0, 38.0), (-35.0, 30.0))]


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("jump_px", -1.0),
        ("jump_incidence_deg", 0.0),
        ("pattern_tol_px", math.inf),
        ("rls_split_px", math.nan),
        ("min_beams", 0),
    ],
)
def test_config_rejects_bad_values_naming_the_field(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field):
        FeatureConfig(**{field: value})  # type: ignore[arg-type]


def test_fig7_free_space_on_sensor_11_separates_two_objects() -> None:
    ranges, segs = features_of(FIG7)
    assert np.isinf(ranges[11])
    assert beam_sets(segs) == [(7, 8, 9, 10), (12, 13, 14)]
    a, b = segs
    # Each edge lies on its wall: slope and endpoints of the fitted line.
    assert a.slope == pytest.approx((38.0 - 20.0) / (6.0 - 38.0), abs=0.05)
    assert b.slope == pytest.approx((30.0 - 38.0) / (-35.0 + 6.0), abs=0.05)
    for seg, ((x0, y0), (x1, y1)) in zip(segs, FIG7, strict=True):
        for px, py in seg.endpoints:
            dist = abs((x1 - x0) * (py - y0) - (y1 - y0) * (px - x0)) / math.hypot(x1 - x0, y1 - y0)
            assert dist < 0.5
        assert seg.center == pytest.approx(np.mean(seg.endpoints, axis=0).tolist())
    # Endpoints in scan order: A's first end is the clockwise-most (lower right).
    assert a.endpoints[0][0] > a.endpoints[1][0]


def test_fig8a_jump_between_sensors_11_and_12_separates_occluded_objects() -> None:
    far_a = ((40.0, 60.0), (-12.0, 60.0))
    near_b = ((-8.0, 30.0), (-30.0, 22.0))
    ranges, segs = features_of([far_a, near_b])
    assert np.isfinite(ranges[9:15]).all()  # one contiguous run, no free space
    assert beam_sets(segs) == [(9, 10, 11), (12, 13, 14)]
    assert segs[0].slope == pytest.approx(0.0, abs=0.02)
    assert segs[0].intercept == pytest.approx(60.0, abs=0.2)


def test_fig8b_increase_then_decrease_separates_a_v() -> None:
    a = ((35.0, 30.0), (3.0, 68.0))
    b = ((3.0, 68.0), (-20.0, 30.0))
    ranges, segs = features_of([a, b])
    r = ranges[8:14]
    assert (np.diff(r[:4]) > 0).all() and (np.diff(r[3:]) < 0).all()  # rise, then fall
    # Sensor 11's nearest in-cone point lies on B (its left cone edge), so the peak joins B.
    assert beam_sets(segs) == [(8, 9, 10), (11, 12, 13)]
    assert segs[0].slope < 0 < segs[1].slope


def test_fig8b_peak_without_points_joins_the_side_of_the_smaller_step() -> None:
    r = np.full(24, np.inf)
    r[8:14] = [30.0, 33.0, 36.0, 44.0, 41.0, 38.0]  # rise 8, fall 3: the peak is the far object's
    objects = demarcate_objects(r, ring_scan(r).bearings_rad)
    assert [o.tolist() for o in objects] == [[8, 9, 10], [11, 12, 13]]
    # Noise-sized wiggles below pattern_tol_px do not split.
    r[8:14] = [30.0, 30.5, 31.2, 30.9, 31.0, 30.4]
    assert [o.tolist() for o in demarcate_objects(r, ring_scan(r).bearings_rad)] == [
        list(range(8, 14))
    ]


def test_rls_splits_an_l_shaped_corner() -> None:
    corner = [((45.0, 45.0), (0.0, 25.0)), ((0.0, 25.0), (-40.0, 50.0))]
    ranges, segs = features_of(corner)
    assert np.isfinite(ranges[9:14]).all()
    assert np.abs(np.diff(ranges[9:14])).max() < 12.0  # no jump, and a valley: no 8b pattern
    assert beam_sets(segs)[-2:] == [(9, 10, 11), (12, 13)]
    # On a laser fan (many points per edge) the corner is found to within the split threshold:
    # a sequential fit takes second-edge points into the first until one is rls_split_px off.
    fan = np.deg2rad(np.linspace(-60.0, 60.0, 121))
    fr, _ = cone_scan(AHEAD, corner, bearings=fan, cone_rad=0.0, rim_px=0.0)
    scan = ScanData(fr, fan, 0.0, 100.0, 0.0)
    fsegs = extract_features(scan, project_scan(scan, PoseEstimate(*AHEAD)))
    assert len(fsegs) == 2
    right, left = fsegs
    assert right.slope == pytest.approx(20.0 / 45.0, abs=0.03)
    assert left.slope == pytest.approx(-25.0 / 40.0, abs=0.01)
    assert right.endpoints[1] == pytest.approx((0.0, 25.0), abs=3.0)
    assert left.endpoints[0] == pytest.approx((0.0, 25.0), abs=5.0)


def test_rls_recursion_equals_the_batch_least_squares_fit() -> None:
    rng = np.random.default_rng(3)
    s = np.linspace(0.0, 40.0, 15)
    xs = (10.0 + 0.6 * s).tolist()
    ys = (5.0 + 0.8 * s + rng.normal(0.0, 0.3, s.size)).tolist()
    (edge,) = rls_fit_edges(xs, ys, split_px=3.0)
    assert (edge.start, edge.stop) == (0, 15)
    # Batch fit h = a·s + b in the frame of the first two points.
    o = np.array([xs[0], ys[0]])
    u = np.array([xs[1], ys[1]]) - o
    u /= np.linalg.norm(u)
    nrm = np.array([-u[1], u[0]])
    w = np.stack([xs, ys], axis=1) - o
    a, b = np.polyfit(w @ u, w @ nrm, 1)
    d = u + a * nrm
    d /= np.linalg.norm(d)
    assert edge.direction == pytest.approx(tuple(d), abs=1e-9)
    q = np.array(edge.point) - (o + b * nrm)
    assert abs(q @ nrm) < 1e-9


def test_rls_residual_threshold_starts_a_new_edge() -> None:
    xs = [0.0, 1.0, 2.0, 3.0, 4.0, 4.0, 4.0]
    ys = [0.0, 0.0, 0.0, 0.0, 0.0, 2.0, 4.0]
    edges = rls_fit_edges(xs, ys, split_px=2.5)  # (4, 2) is 2 px off: joins, (4, 4) does not
    assert [(e.start, e.stop) for e in edges] == [(0, 6), (6, 7)]
    edges = rls_fit_edges(xs, ys, split_px=1.0)
    assert [(e.start, e.stop) for e in edges] == [(0, 5), (5, 7)]
    assert edges[1].direction == pytest.approx((0.0, 1.0))
    single = rls_fit_edges([3.0], [4.0], 1.0)
    assert single[0].point == (3.0, 4.0) and single[0].direction == (1.0, 0.0)


def test_vertical_edge_has_infinite_slope_and_x_intercept() -> None:
    _, segs = features_of([((25.0, -40.0), (25.0, 40.0))], pose=(0.0, 0.0, 0.0))
    assert beam_sets(segs) == [tuple(range(7, 16))]
    (seg,) = segs
    assert seg.slope == math.inf
    assert seg.intercept == pytest.approx(25.0)
    assert seg.endpoints[0][1] < 0 < seg.endpoints[1][1]  # clockwise-most end first


def test_an_object_behind_the_robot_wraps_from_beam_23_to_beam_0() -> None:
    ranges, segs = features_of([((-20.0, -40.0), (-20.0, 40.0))], pose=(0.0, 0.0, 0.0))
    assert np.isfinite(ranges[[22, 23, 0, 1]]).all()
    assert beam_sets(segs) == [(19, 20, 21, 22, 23, 0, 1, 2, 3)]
    assert segs[0].endpoints[0][1] > 0 > segs[0].endpoints[1][1]  # from the left side round


def test_a_fan_does_not_wrap() -> None:
    fan = np.deg2rad(np.linspace(-170.0, 170.0, 35))  # 10° apart, 20° gap behind
    r = np.full(35, np.inf)
    r[[0, 34]] = 20.0
    scan = ScanData(r, fan, 0.0, 100.0, 0.0)
    segs = extract_features(scan, project_scan(scan, PoseEstimate(0.0, 0.0, 0.0)))
    assert beam_sets(segs) == [(0,), (34,)]
    ring = ScanData(r[:-1], np.deg2rad(np.arange(34) * 360.0 / 34), 0.0, 100.0, 0.0)
    r2 = ring.ranges_px.copy()
    r2[[0, 33]] = 20.0
    ring = ScanData(r2, ring.bearings_rad, 0.0, 100.0, 0.0)
    segs = extract_features(ring, project_scan(ring, PoseEstimate(0.0, 0.0, 0.0)))
    assert beam_sets(segs) == [(33, 0)]


def test_single_beam_segment() -> None:
    _, segs = features_of(circles=[(0.0, 40.0, 3.0)])
    (seg,) = segs
    assert seg.beams == (11,)
    assert seg.endpoints[0] == seg.endpoints[1] == seg.center
    assert seg.center == pytest.approx((0.0, 37.0))
    assert seg.slope == 0.0 and seg.intercept == pytest.approx(37.0)
    assert features_of(circles=[(0.0, 40.0, 3.0)], config=FeatureConfig(min_beams=2))[1] == []


def test_beams_filter_keeps_only_the_objects_around_those_sensors() -> None:
    _, all_segs = features_of(FIG7)
    _, only_b = features_of(FIG7, beams=[13])
    assert only_b == [all_segs[1]]
    assert features_of(FIG7, beams={11})[1] == []  # free space: no object
    assert features_of(FIG7, beams=(7, 14))[1] == all_segs


def test_empty_scan_and_shape_check() -> None:
    scan = ring_scan(np.full(24, np.inf))
    assert extract_features(scan, np.full((24, 2), np.nan)) == []
    with pytest.raises(ValueError, match="points_xy"):
        extract_features(scan, np.zeros((23, 2)))


# --- the paper's scenarios through the simulator ----------------------------------------------

PAPER = Path(__file__).resolve().parents[2] / "sim" / "scenarios" / "paper"


def run_scenario(name: str) -> list[tuple[tuple[str | None, ...], list[Segment]]]:
    """(beam owners, segments) per sample: sim -> MapBuilder -> extract_features on the window
    rows of this sample, as the in-process runner does (docs/architecture.md)."""
    from sim.scenario import load_scenario
    from sim.simulation import Simulation

    sim = Simulation(load_scenario(PAPER / f"{name}.toml"))
    builder = MapBuilder(MapBuilderConfig(start_pose=sim.pose))
    out = []
    while not sim.done:
        s = sim.step()
        scan = ScanData(s.ranges_px, s.bearings_rad, s.cone_rad, s.max_range_px, s.sensor_radius_px)
        _, rows = builder.update(s.seq, s.d_forward_px, s.d_theta_rad, scan)
        now = rows[rows[:, 2] == s.seq]
        xy = np.full((len(s.ranges_px), 2), np.nan)
        xy[now[:, 3].astype(int)] = now[:, :2]
        out.append((s.beam_owner, extract_features(scan, xy)))
    return out


@pytest.mark.parametrize(
    ("name", "sensors"),
    [
        ("fig7", {"A": range(7, 11), "B": range(12, 15)}),
        ("fig8a", {"A": range(9, 12), "B": range(12, 14)}),
        ("fig8b", {"A": range(9, 12), "B": range(12, 14)}),
    ],
)
def test_paper_scenario_objects_are_demarcated(name: str, sensors: dict[str, range]) -> None:
    if not (PAPER / f"{name}.toml").exists():
        pytest.skip(f"sim/scenarios/paper/{name}.toml not present")
    samples = run_scenario(name)
    whole = 0
    for owners, segs in samples:
        for seg in segs:
            # No edge ever mixes the two objects.
            assert len({owners[b] for b in seg.beams}) == 1, (name, seg.beams, owners)
        seen = [tuple(k for k in range(len(owners)) if owners[k] == o) for o in ("A", "B")]
        if all(beams in [s.beams for s in segs] for beams in seen):
            whole += 1
    # The first sample shows the figure's layout; nearly every later one is also two whole
    # edges (noise occasionally lets the RLS cut one in two).
    assert [s.beams for s in samples[0][1]] == [tuple(sensors["A"]), tuple(sensors["B"])]
    assert whole >= 0.85 * len(samples)
