"""The sonar ring / laser fan as a cone model (paper §2.1 Fig. 1, §3; design §3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.scenario import ObstacleSpec, SensorSpec
from sim.sensor import RangeSensor, beam_bearings_rad, wedge_ranges
from sim.world import World

RING = SensorSpec(noise_std=0.0)  # the paper's ring, noise-free
HEADING_0 = (0.0, 0.0, 0.0)


def wall(x: float, y0: float = -500.0, y1: float = 500.0, thick: float = 10.0) -> ObstacleSpec:
    return ObstacleSpec(id="wall", polygon=((x, y0), (x + thick, y0), (x + thick, y1), (x, y1)))


def ring(spec: SensorSpec = RING) -> RangeSensor:
    return RangeSensor(spec, sensor_radius_px=5.0)


def test_ring_numbering() -> None:
    b = np.rad2deg(beam_bearings_rad(24, 360.0))
    assert b[11] == 0.0
    assert b[[12, 22, 23, 10, 0]] == pytest.approx([15.0, 165.0, 180.0, -15.0, -165.0])
    assert np.all(np.diff(b) > 0)  # increasing index = counter-clockwise


def test_fan_numbering() -> None:
    b = np.rad2deg(beam_bearings_rad(181, 180.0))
    assert b[[0, 90, 180]] == pytest.approx([-90.0, 0.0, 90.0])
    assert beam_bearings_rad(1, 90.0).tolist() == [0.0]


def test_wall_straight_ahead_on_sensor_11() -> None:
    # Sensor 11 sits on the rim at (5, 0); the wall face is at x = 50.
    ranges, owner = ring().true_ranges(HEADING_0, World([wall(50.0)]).scene(0))
    assert ranges[11] == pytest.approx(45.0)
    assert owner[11] == 0
    # Sensor 12 (15 deg left) sees the wall first at the right edge of its cone (10 deg).
    origin = 5.0 * np.array([math.cos(math.radians(15)), math.sin(math.radians(15))])
    assert ranges[12] == pytest.approx((50.0 - origin[0]) / math.cos(math.radians(10.0)))
    # Rear sensors see nothing.
    assert np.isinf(ranges[23])


def test_rotated_robot_sees_the_same() -> None:
    spec = [ObstacleSpec(id="w", polygon=((-500.0, 60.0), (500.0, 60.0), (500.0, 70.0),
                                          (-500.0, 70.0)))]
    ranges, _ = ring().true_ranges((0.0, 10.0, math.pi / 2), World(spec).scene(0))
    assert ranges[11] == pytest.approx(45.0)


@pytest.mark.parametrize(("angle_deg", "seen"), [(4.8, True), (5.2, False), (-4.8, True),
                                                 (-5.2, False)])
def test_cone_edge(angle_deg: float, seen: bool) -> None:
    # A tiny object 40 px from sensor 11 just inside / outside its 10 deg cone (half 5 deg).
    a = math.radians(angle_deg)
    obj = ObstacleSpec(id="dot", circle=(5.0 + 40.0 * math.cos(a), 40.0 * math.sin(a), 0.05))
    ranges, owner = ring().true_ranges(HEADING_0, World([obj]).scene(0))
    if seen:
        assert ranges[11] == pytest.approx(39.95)
        assert owner[11] == 0
    else:
        assert np.all(np.isinf(ranges)) and np.all(owner == -1)


def test_polygon_edge_endpoint_and_boundary_ray() -> None:
    sensor = ring()
    # A vertical edge at x = 45 starting at y = 3 (inside the +5 deg ray, which is at y = 3.5
    # there): the nearest point in the wedge is that corner.
    ranges, _ = sensor.true_ranges(HEADING_0, World([wall(45.0, 3.0, 20.0)]).scene(0))
    assert ranges[11] == pytest.approx(math.hypot(40.0, 3.0))
    # A thick wall starting at y = 4: the +5 deg ray now meets its bottom face at y = 4.
    ranges, _ = sensor.true_ranges(HEADING_0, World([wall(45.0, 4.0, 20.0)]).scene(0))
    assert ranges[11] == pytest.approx(4.0 / math.sin(math.radians(5.0)))
    # Starting at y = 4 the (1 px thin) edge is outside sensor 11's wedge; sensor 12's nearest
    # point is where its right boundary ray (10 deg) meets the face.
    thin = wall(45.0, 4.0, 200.0, thick=1.0)
    ranges, _ = sensor.true_ranges(HEADING_0, World([thin]).scene(0))
    assert np.isinf(ranges[11])
    o12 = 5.0 * np.array([math.cos(math.radians(15)), math.sin(math.radians(15))])
    assert ranges[12] == pytest.approx((45.0 - o12[0]) / math.cos(math.radians(10.0)))


def test_beyond_max_range_is_inf() -> None:
    sensor = ring(SensorSpec(noise_std=0.0, max_range=100.0))
    ranges, owner = sensor.true_ranges(HEADING_0, World([wall(150.0)]).scene(0))
    assert np.all(np.isinf(ranges)) and np.all(owner == -1)
    ranges, _ = sensor.true_ranges(HEADING_0, World([wall(100.0)]).scene(0))
    assert ranges[11] == pytest.approx(95.0)


def test_occlusion_nearer_object_wins() -> None:
    near = ObstacleSpec(id="near", circle=(30.0, 0.0, 3.0))
    far = ObstacleSpec(id="far", circle=(60.0, 0.0, 10.0))
    ranges, owner = ring().true_ranges(HEADING_0, World([far, near]).scene(0))
    assert owner[11] == 1 and ranges[11] == pytest.approx(22.0)
    ranges, owner = ring().true_ranges(HEADING_0, World([far]).scene(0))
    assert owner[11] == 0 and ranges[11] == pytest.approx(45.0)


def test_owner_ids_per_side() -> None:
    left = ObstacleSpec(id="left", circle=(0.0, 30.0, 4.0))
    right = ObstacleSpec(id="right", circle=(0.0, -30.0, 4.0))
    ranges, owner = ring().true_ranges(HEADING_0, World([left, right]).scene(0))
    # Sensor 17 looks at +90 deg, sensor 5 at -90 deg.
    assert owner[17] == 0 and owner[5] == 1
    assert ranges[17] == pytest.approx(21.0) and ranges[5] == pytest.approx(21.0)
    assert set(np.flatnonzero(owner == -1)) >= {11, 23}


def test_laser_fan_single_rays() -> None:
    spec = SensorSpec(count=181, fov_deg=180.0, cone_deg=0.0, max_range=1000.0, noise_std=0.0)
    sensor = RangeSensor(spec, 5.0)
    ranges, owner = sensor.true_ranges(HEADING_0, World([wall(50.0)]).scene(0))
    b = sensor.bearings_rad
    front = np.abs(b) < math.radians(80.0)
    expected = (50.0 - 5.0 * np.cos(b)) / np.cos(b)
    assert np.allclose(ranges[front], expected[front])
    assert np.all(owner[front] == 0)
    # A single ray misses a dot 0.5 deg off it, which a 10 deg cone would see.
    a = math.radians(0.5)
    dot = ObstacleSpec(id="dot", circle=(5 + 40 * math.cos(a), 40 * math.sin(a), 0.05))
    one = RangeSensor(SensorSpec(count=1, fov_deg=1.0, cone_deg=0.0, noise_std=0.0), 5.0)
    assert math.isinf(one.true_ranges(HEADING_0, World([dot]).scene(0))[0][0])


def test_sensor_inside_obstacle_reads_zero() -> None:
    blob = ObstacleSpec(id="blob", circle=(5.0, 0.0, 2.0))
    box = ObstacleSpec(id="box", polygon=((-7.0, -1.0), (-3.0, -1.0), (-3.0, 1.0), (-7.0, 1.0)))
    ranges, owner = ring().true_ranges(HEADING_0, World([blob, box]).scene(0))
    assert ranges[11] == 0.0 and owner[11] == 0
    assert ranges[23] == 0.0 and owner[23] == 1


def _brute_force(origin: np.ndarray, centre: float, half: float, world: World
                 ) -> tuple[float, int]:
    """Nearest of densely sampled boundary points inside the wedge."""
    pts, own = [], []
    for i, o in enumerate(world._specs):
        if o.polygon is not None:
            p = np.asarray(o.polygon)
            q = np.roll(p, -1, axis=0)
            s = np.linspace(0.0, 1.0, 3001)[:, None]
            for a, b in zip(p, q, strict=True):
                pts.append(a + s * (b - a))
                own += [i] * len(s)
        else:
            assert o.circle is not None
            x, y, r = o.circle
            t = np.linspace(0.0, 2 * np.pi, 6001)
            pts.append(np.c_[x + r * np.cos(t), y + r * np.sin(t)])
            own += [i] * len(t)
    p = np.vstack(pts) - origin
    ang = (np.arctan2(p[:, 1], p[:, 0]) - centre + np.pi) % (2 * np.pi) - np.pi
    inside = np.abs(ang) <= half
    if not inside.any():
        return math.inf, -1
    d = np.hypot(p[:, 0], p[:, 1])
    d[~inside] = np.inf
    k = int(np.argmin(d))
    return float(d[k]), own[k]


def test_matches_brute_force_on_random_scenes() -> None:
    rng = np.random.default_rng(5)
    obstacles = []
    for i in range(12):
        cx, cy = rng.uniform(-60.0, 60.0, 2)
        if np.hypot(cx, cy) < 20.0:
            continue
        if i % 2:
            k = int(rng.integers(3, 7))
            ang = np.sort(rng.uniform(0.0, 2 * np.pi, k))
            r = rng.uniform(3.0, 12.0)
            poly = tuple((float(cx + r * np.cos(a)), float(cy + r * np.sin(a))) for a in ang)
            obstacles.append(ObstacleSpec(id=f"p{i}", polygon=poly))
        else:
            obstacles.append(ObstacleSpec(id=f"c{i}", circle=(float(cx), float(cy),
                                                              float(rng.uniform(2.0, 8.0)))))
    world = World(obstacles)
    sensor = RangeSensor(SensorSpec(noise_std=0.0, max_range=1e6), 5.0)
    pose = (0.0, 0.0, 0.4)
    ranges, owner = sensor.true_ranges(pose, world.scene(0))
    origins, centres = sensor.origins(pose)
    assert np.isfinite(ranges).sum() >= 6  # the scene actually exercises the model
    for k in range(24):
        d, o = _brute_force(origins[k], centres[k], sensor.cone_rad / 2, world)
        if math.isinf(d):
            assert math.isinf(ranges[k])
        else:
            assert ranges[k] == pytest.approx(d, abs=0.03)
            assert owner[k] == o


def test_noise_statistics() -> None:
    spec = SensorSpec(noise_std=0.5)
    sensor = RangeSensor(spec, 5.0)
    scene = World([wall(50.0)]).scene(0)
    rng = np.random.default_rng(1)
    readings = np.array([sensor.measure(HEADING_0, scene, rng)[0][11] for _ in range(2000)])
    assert readings.mean() == pytest.approx(45.0, abs=0.05)
    assert readings.std() == pytest.approx(0.5, rel=0.08)


def test_noise_never_negative() -> None:
    sensor = RangeSensor(SensorSpec(noise_std=2.0), 5.0)
    scene = World([wall(5.5)]).scene(0)
    rng = np.random.default_rng(2)
    r = np.concatenate([sensor.measure(HEADING_0, scene, rng)[0] for _ in range(200)])
    finite = r[np.isfinite(r)]
    assert finite.min() == 0.0 and (finite == 0.0).sum() > 10


def test_dropout_rate_and_owner() -> None:
    sensor = RangeSensor(SensorSpec(noise_std=0.0, dropout=0.3), 5.0)
    scene = World([wall(50.0)]).scene(0)
    rng = np.random.default_rng(3)
    lost = 0
    for _ in range(1000):
        r, o = sensor.measure(HEADING_0, scene, rng)
        assert math.isinf(r[11]) == (o[11] == -1)
        lost += math.isinf(r[11])
    assert lost / 1000 == pytest.approx(0.3, abs=0.045)


def test_empty_world() -> None:
    ranges, owner = wedge_ranges(np.zeros((3, 2)), np.zeros(3), 0.1,
                                 World([]).scene(0))
    assert np.all(np.isinf(ranges)) and np.all(owner == -1)
