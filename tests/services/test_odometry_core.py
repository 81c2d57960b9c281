"""Tests of the odometry/map-builder core (paper §2.2, §2.3, §3.3 cone-ray correction).

The geometry helpers here compute, analytically, the nearest obstacle point inside each sonar
cone (what a true cone sensor reports); the feature-extractor tests reuse them.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from services.odometry.core import (
    MapBuilder,
    MapBuilderConfig,
    cone_edge_sides,
    is_full_ring,
    project_scan,
)
from services.types import PoseEstimate, ScanData

RING_BEARINGS_RAD = np.deg2rad((np.arange(24) - 11) * 15.0)
CONE_RAD = math.radians(10.0)
RIM_PX = 5.0


def _in_wedge(w: np.ndarray, centre_rad: float, half_rad: float) -> bool:
    norm = math.hypot(w[0], w[1])
    if norm < 1e-12:
        return True
    ang = math.atan2(w[1], w[0]) - centre_rad
    return abs(math.remainder(ang, 2 * math.pi)) <= half_rad + 1e-12


def _ray_segment(o, ang, a, b):
    u = np.array([math.cos(ang), math.sin(ang)])
    e = b - a
    den = u[0] * (-e[1]) - u[1] * (-e[0])
    if abs(den) < 1e-15:
        return None
    w = a - o
    t = (w[0] * (-e[1]) - w[1] * (-e[0])) / den
    s = (u[0] * w[1] - u[1] * w[0]) / den
    if t >= 0 and 0 <= s <= 1:
        return o + t * u
    return None


def wedge_nearest(o, centre_rad, half_rad, segments=(), circles=()):
    """Nearest obstacle point to sensor ``o`` inside its wedge, analytically, or None.

    Segment: the distance is convex along it, so the minimum over the part inside the wedge is
    an endpoint inside, the perpendicular foot if inside, or a boundary-ray intersection.
    Circle: the centre direction inside the wedge gives the point towards the centre; else the
    first hit of the boundary ray nearest the centre direction (first-hit distance grows with
    the angle off the centre direction).
    """
    o = np.asarray(o, dtype=float)
    cands = []
    for a, b in segments:
        a, b = np.asarray(a, float), np.asarray(b, float)
        for p in (a, b):
            if _in_wedge(p - o, centre_rad, half_rad):
                cands.append(p)
        e = b - a
        s = float(np.dot(o - a, e) / np.dot(e, e))
        if 0 < s < 1:
            f = a + s * e
            if _in_wedge(f - o, centre_rad, half_rad):
                cands.append(f)
        for ang in (centre_rad - half_rad, centre_rad + half_rad):
            p = _ray_segment(o, ang, a, b)
            if p is not None:
                cands.append(p)
    for cx, cy, rho in circles:
        c = np.array([cx, cy])
        w = c - o
        d = math.hypot(*w)
        psi = math.atan2(w[1], w[0])
        if _in_wedge(w, centre_rad, half_rad):
            cands.append(c - rho * w / d)
            continue
        off = [math.remainder(centre_rad + s * half_rad - psi, 2 * math.pi) for s in (-1, 1)]
        delta = min(off, key=abs)
        if math.cos(delta) > 0 and d * abs(math.sin(delta)) <= rho:
            t = d * math.cos(delta) - math.sqrt(rho * rho - (d * math.sin(delta)) ** 2)
            ang = psi + delta
            cands.append(o + t * np.array([math.cos(ang), math.sin(ang)]))
    if not cands:
        return None
    return min(cands, key=lambda p: float(np.hypot(*(p - o))))


def cone_scan(
    pose,
    segments=(),
    circles=(),
    bearings=RING_BEARINGS_RAD,
    cone_rad=CONE_RAD,
    rim_px=RIM_PX,
    max_range_px=100.0,
):
    """Noise-free (ranges (B,), true nearest points (B, 2) NaN for none) of a sonar scan."""
    x, y, th = pose
    n = len(bearings)
    ranges = np.full(n, np.inf)
    near = np.full((n, 2), np.nan)
    for k, b in enumerate(bearings):
        ang = th + b
        o = np.array([x + rim_px * math.cos(ang), y + rim_px * math.sin(ang)])
        p = wedge_nearest(o, ang, cone_rad / 2, segments, circles)
        if p is None:
            continue
        r = float(np.hypot(*(p - o)))
        if r <= max_range_px:
            ranges[k] = r
            near[k] = p
    return ranges, near


def ring_scan(ranges: np.ndarray, cone_rad: float = CONE_RAD) -> ScanData:
    return ScanData(np.asarray(ranges, dtype=float), RING_BEARINGS_RAD, cone_rad, 100.0, RIM_PX)


def projection_errors(pose, segments=(), circles=()) -> tuple[np.ndarray, np.ndarray]:
    """Distances of the centre-ray and the corrected projections from the true nearest points."""
    ranges, near = cone_scan(pose, segments, circles)
    scan = ring_scan(ranges)
    est = PoseEstimate(*pose)
    hit = np.isfinite(ranges)
    centre = np.hypot(*(project_scan(scan, est, correct_cone=False) - near).T)[hit]
    corrected = np.hypot(*(project_scan(scan, est, correct_cone=True) - near).T)[hit]
    return centre, corrected


# --- config ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("window_samples", 0),
        ("velocity_window_samples", 0),
        ("start_pose", (0.0, math.nan, 0.0)),
        ("jump_px", -1.0),
        ("jump_incidence_deg", 90.0),
    ],
)
def test_config_rejects_bad_values_naming_the_field(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field):
        MapBuilderConfig(**{field: value})  # type: ignore[arg-type]


def test_config_defaults_follow_the_paper() -> None:
    cfg = MapBuilderConfig()
    assert cfg.window_samples == 5 and cfg.velocity_window_samples == 5 and cfg.cone_correction


# --- ring detection and the cone-edge pattern -------------------------------------------------


def test_full_ring_and_fan_are_told_apart_from_the_bearings() -> None:
    assert is_full_ring(RING_BEARINGS_RAD)
    assert is_full_ring(np.deg2rad((np.arange(360) - 179) * 1.0))
    assert not is_full_ring(np.deg2rad(np.linspace(-90.0, 90.0, 181)))
    assert not is_full_ring(np.deg2rad(np.linspace(-170.0, 170.0, 24)))
    assert not is_full_ring(np.zeros(1))


def test_cone_sides_follow_the_three_patterns_of_fig29() -> None:
    r = np.full(24, np.inf)
    r[7:11] = [10.0, 12.0, 14.0, 16.0]  # increasing: closest to 7
    r[12:15] = [30.0, 28.0, 26.0]  # decreasing: closest to 14
    r[16:21] = [30.0, 28.0, 27.0, 28.0, 30.0]  # decrease-increase: closest to 18
    sides = cone_edge_sides(r, RING_BEARINGS_RAD)
    assert sides[7:11].tolist() == [0, -1, -1, -1]
    assert sides[12:15].tolist() == [1, 1, 0]
    assert sides[16:21].tolist() == [1, 1, 0, -1, -1]
    assert not sides[~np.isfinite(r)].any()


def test_cone_sides_cut_increase_decrease_and_jumps_into_separate_objects() -> None:
    r = np.full(24, np.inf)
    r[3:8] = [10.0, 12.0, 15.0, 13.0, 11.0]  # rise then fall: two objects, peak at 5
    r[9] = 20.0  # single beam
    r[11:15] = [20.0, 18.0, 40.0, 42.0]  # jump 18 -> 40 (> 0.52 * 18): two objects
    sides = cone_edge_sides(r, RING_BEARINGS_RAD)
    assert sides[3:8].tolist() == [0, -1, 0, 1, 0]
    assert sides[9] == 0
    assert sides[11:15].tolist() == [1, 0, 0, -1]


def test_cone_sides_wrap_around_the_ring_but_not_a_fan() -> None:
    r = np.full(24, np.inf)
    r[[22, 23, 0, 1]] = [10.0, 11.0, 12.0, 13.0]
    assert cone_edge_sides(r, RING_BEARINGS_RAD)[[22, 23, 0, 1]].tolist() == [0, -1, -1, -1]
    fan = np.deg2rad(np.linspace(-90.0, 90.0, 13))
    rf = np.full(13, np.inf)
    rf[[0, 1, 12]] = [12.0, 13.0, 10.0]
    # On a ring 12 would neighbour 0 and be the minimum of one run; on a fan 0 is its own min.
    assert cone_edge_sides(rf, fan)[[0, 1, 12]].tolist() == [0, -1, 0]


def test_cone_sides_of_a_ring_that_echoes_everywhere() -> None:
    r = 20.0 + 5.0 * np.cos(RING_BEARINGS_RAD - RING_BEARINGS_RAD[4])  # farthest at 4, near 16
    sides = cone_edge_sides(r, RING_BEARINGS_RAD)
    assert sides[4] == 0 and sides[16] == 0
    assert (sides[5:16] == 1).all() and (sides[17:] == -1).all() and (sides[:4] == -1).all()


# --- projection -------------------------------------------------------------------------------


def test_centre_ray_projection_and_no_echo_rows() -> None:
    r = np.full(24, np.inf)
    r[11], r[17] = 30.0, 12.0
    pose = PoseEstimate(100.0, 50.0, math.radians(90.0))
    pts = project_scan(ring_scan(r), pose, correct_cone=False)
    assert pts.shape == (24, 2)
    np.testing.assert_allclose(pts[11], [100.0, 50.0 + 35.0], atol=1e-9)  # straight ahead
    np.testing.assert_allclose(pts[17], [100.0 - 17.0, 50.0], atol=1e-9)  # sensor 17: left
    assert np.isnan(pts[np.isinf(r)]).all()
    # Single beams read through their centre ray, corrected or not.
    np.testing.assert_allclose(project_scan(ring_scan(r), pose), pts, equal_nan=True)


def test_laser_fan_is_unaffected_by_the_correction() -> None:
    fan = np.deg2rad(np.linspace(-90.0, 90.0, 181))
    ranges, _ = cone_scan(
        (0.0, 0.0, 0.0), [((30.0, -200.0), (30.0, 200.0))], bearings=fan, cone_rad=0.0, rim_px=0.0
    )
    scan = ScanData(ranges, fan, 0.0, 100.0, 0.0)
    pose = PoseEstimate(0.0, 0.0, 0.0)
    a = project_scan(scan, pose, correct_cone=True)
    np.testing.assert_array_equal(a, project_scan(scan, pose, correct_cone=False))
    hit = np.isfinite(ranges)
    np.testing.assert_allclose(a[hit, 0], 30.0, atol=1e-9)  # a single ray hits the wall exactly


def test_cone_correction_on_a_long_wall_beside_the_robot() -> None:
    wall = [((-300.0, 20.0), (300.0, 20.0))]
    centre, corrected = projection_errors((0.0, 0.0, 0.0), wall)
    # Robot parallel to the wall: every reading lands on its true point but the two grazing
    # ones at the ends, which a range jump leaves alone on their centre ray.
    assert corrected[1:-1].max() < 1e-6
    assert (centre > 1.0).sum() == centre.size - 1  # only the perpendicular reading is exact
    assert corrected[[0, -1]] == pytest.approx(centre[[0, -1]])
    centre_all, corrected_all = [], []
    for theta in np.deg2rad(np.arange(0.0, 360.0, 7.0)):
        c, k = projection_errors((0.0, 0.0, float(theta)), wall)
        centre_all.append(c)
        corrected_all.append(k)
    c_mean = float(np.mean(np.concatenate(centre_all)))
    k_mean = float(np.mean(np.concatenate(corrected_all)))
    # Measured: 2.42 px centre ray -> 1.16 px corrected over 52 headings (579 readings).
    assert k_mean < 0.6 * c_mean


def test_cone_correction_on_a_circle() -> None:
    centre_all, corrected_all = [], []
    for theta in np.deg2rad(np.arange(0.0, 360.0, 7.0)):
        c, k = projection_errors((0.0, 0.0, float(theta)), circles=[(25.0, 30.0, 10.0)])
        centre_all.append(c)
        corrected_all.append(k)
    c_mean = float(np.mean(np.concatenate(centre_all)))
    k_mean = float(np.mean(np.concatenate(corrected_all)))
    # Measured: 1.96 px centre ray -> 0.59 px corrected (131 readings).
    assert k_mean < 0.5 * c_mean


# --- map builder ------------------------------------------------------------------------------


def test_odometry_follows_a_known_arc_with_average_velocity() -> None:
    d, dth = 3.0, math.radians(4.0)
    builder = MapBuilder(MapBuilderConfig(start_pose=(10.0, 20.0, 0.0)))
    empty = ring_scan(np.full(24, np.inf))
    pose, _ = builder.update(0, 0.0, 0.0, empty)
    assert (pose.x, pose.y, pose.theta_rad, pose.v) == (10.0, 20.0, 0.0, 0.0)
    radius = d / (2.0 * math.sin(dth / 2.0))  # midpoint steps are chords of this circle
    for seq in range(1, 31):
        pose, _ = builder.update(seq, d, dth, empty)
        if seq == 2:
            assert pose.v == pytest.approx(2.0 * d / 3.0)  # sample 0 at rest is in the window
    a = 30 * dth
    assert pose.x == pytest.approx(10.0 + radius * math.sin(a), abs=1e-9)
    assert pose.y == pytest.approx(20.0 + radius * (1.0 - math.cos(a)), abs=1e-9)
    assert pose.theta_rad == pytest.approx(a)
    assert pose.v == pytest.approx(d) and pose.omega_rad == pytest.approx(dth)
    assert builder.pose == pose


def test_window_holds_the_last_w_samples_oldest_first() -> None:
    builder = MapBuilder(MapBuilderConfig(window_samples=3))
    wall = [((-300.0, 20.0), (300.0, 20.0))]
    scans = {}
    for seq in range(6):
        # The pose after this sample's step is known in advance: straight along +x.
        ranges, _ = cone_scan((float(seq), 0.0, 0.0), wall)
        if seq % 2:
            ranges[13] = np.inf  # a no-echo beam leaves no row
        scans[seq] = ranges
        pose, points = builder.update(seq, 1.0 if seq else 0.0, 0.0, ring_scan(ranges))
        assert (pose.x, pose.y, pose.theta_rad) == (float(seq), 0.0, 0.0)
    assert points.shape[1] == 4
    t = points[:, 2]
    assert np.unique(t).tolist() == [3.0, 4.0, 5.0] and (np.diff(t) >= 0).all()
    for seq in (3, 4, 5):
        rows = points[t == seq]
        hit = np.flatnonzero(np.isfinite(scans[seq]))
        assert rows[:, 3].tolist() == hit.tolist()
        expected = project_scan(ring_scan(scans[seq]), PoseEstimate(float(seq), 0.0, 0.0))
        np.testing.assert_allclose(rows[:, :2], expected[hit])
    assert not np.isnan(points).any()
    assert 13 not in points[t == 5, 3] and 13 in points[t == 4, 3]


def test_update_rejects_replayed_samples_and_reset_starts_over() -> None:
    builder = MapBuilder()
    scan = ring_scan(np.full(24, np.inf))
    builder.update(0, 0.0, 0.0, scan)
    builder.update(1, 2.0, 0.0, scan)
    with pytest.raises(ValueError, match="seq"):
        builder.update(1, 2.0, 0.0, scan)
    with pytest.raises(ValueError, match="d_forward_px"):
        builder.update(2, math.nan, 0.0, scan)
    builder.reset()
    pose, points = builder.update(0, 0.0, 0.0, scan)
    assert (pose.x, pose.y) == (0.0, 0.0) and points.shape == (0, 4)


# --- a paper scenario through the simulator ---------------------------------------------------

FIG18 = Path(__file__).resolve().parents[2] / "sim" / "scenarios" / "paper" / "fig18.toml"


@pytest.mark.skipif(not FIG18.exists(), reason="sim/scenarios/paper/fig18.toml not present")
def test_fig18_projection_error_is_lower_with_the_cone_correction() -> None:
    from sim.scenario import load_scenario
    from sim.simulation import Simulation

    scenario = load_scenario(FIG18)
    scenario = dataclasses.replace(
        scenario,
        sensor=dataclasses.replace(scenario.sensor, noise_std=0.0, dropout=0.0),
        robot=dataclasses.replace(scenario.robot, odom_noise_forward=0.0, odom_noise_turn_deg=0.0),
    )
    sim = Simulation(scenario)
    builder = MapBuilder(MapBuilderConfig(start_pose=sim.pose))
    plain = MapBuilder(MapBuilderConfig(start_pose=sim.pose, cone_correction=False))
    err_corrected: list[float] = []
    err_centre: list[float] = []
    while not sim.done:
        s = sim.step()
        scan = ScanData(s.ranges_px, s.bearings_rad, s.cone_rad, s.max_range_px, s.sensor_radius_px)
        pose, points = builder.update(s.seq, s.d_forward_px, s.d_theta_rad, scan)
        _, points_centre = plain.update(s.seq, s.d_forward_px, s.d_theta_rad, scan)
        # Noise-free odometry integrates exactly the simulator's kinematics.
        np.testing.assert_allclose((pose.x, pose.y, pose.theta_rad), s.robot_pose, atol=1e-9)
        scene = sim.world.scene(s.seq)
        segments = list(zip(scene.edge_a, scene.edge_b, strict=True))
        circles = [tuple(c) for c in scene.circles]
        _, truth = cone_scan(
            s.robot_pose,
            segments,
            circles,
            bearings=s.bearings_rad,
            cone_rad=s.cone_rad,
            rim_px=s.sensor_radius_px,
            max_range_px=s.max_range_px,
        )
        for rows, errs in ((points, err_corrected), (points_centre, err_centre)):
            now = rows[rows[:, 2] == s.seq]
            beams = now[:, 3].astype(int)
            assert not np.isnan(truth[beams]).any()
            errs.extend(np.hypot(*(now[:, :2] - truth[beams]).T).tolist())
    # Measured: 3.73 px centre ray -> 2.05 px corrected over 229 readings.
    assert len(err_corrected) == len(err_centre) > 100
    assert np.mean(err_corrected) < 0.7 * np.mean(err_centre)
