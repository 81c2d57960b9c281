"""LaserScan -> Scan in px (services/bag/scan.py), plain arrays."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.bag.scan import LaserGeometry, LaserScanError, laser_to_scan_data

GEOM = LaserGeometry(angle_min=-math.pi / 2, angle_max=math.pi / 2,
                     angle_increment=math.pi / 4, range_min=0.1, range_max=5.0)


def test_ranges_scale_to_px_and_bad_echoes_become_inf() -> None:
    scan = laser_to_scan_data([1.0, float("nan"), 0.0, 0.05, 6.0], GEOM, px_per_m=20)
    assert scan.ranges_px[0] == 20.0
    assert np.all(np.isinf(scan.ranges_px[1:]))
    assert scan.max_range_px == 100.0
    assert scan.cone_rad == 0.0 and scan.sensor_radius_px == 0.0


def test_bearings_from_angle_min_and_increment() -> None:
    scan = laser_to_scan_data([1.0] * 5, GEOM)
    np.testing.assert_allclose(scan.bearings_rad, -math.pi / 2 + np.arange(5) * math.pi / 4)


def test_negative_increment_is_turned_counter_clockwise() -> None:
    g = LaserGeometry(math.pi / 2, -math.pi / 2, -math.pi / 4, 0.1, 5.0)
    scan = laser_to_scan_data([1.0, 2.0, 3.0, 4.0, 4.5], g)
    assert np.all(np.diff(scan.bearings_rad) > 0)
    assert scan.ranges_px[0] == 4.5 * 20 and scan.bearings_rad[0] == pytest.approx(-math.pi / 2)


def test_ranges_and_angles_that_disagree_are_refused() -> None:
    with pytest.raises(LaserScanError, match="ranges and angles disagree: 9 ranges"):
        laser_to_scan_data([1.0] * 9, GEOM)


@pytest.mark.parametrize("field,value", [("angle_increment", 0.0), ("range_max", float("nan"))])
def test_geometry_without_meaning_is_refused(field: str, value: float) -> None:
    from dataclasses import replace

    with pytest.raises(LaserScanError, match=field):
        laser_to_scan_data([1.0] * 5, replace(GEOM, **{field: value}))


def test_px_per_m_must_be_positive() -> None:
    with pytest.raises(ValueError, match="px_per_m"):
        laser_to_scan_data([1.0] * 5, GEOM, px_per_m=0)
