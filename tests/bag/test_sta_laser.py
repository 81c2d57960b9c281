"""STA's reading of a laser (services/classifiers/sta/laser.py)."""

from __future__ import annotations

import math

import numpy as np

from services.classifiers.sta.laser import LaserConfig, adapt_observation, virtual_sonars
from services.types import Observation, PoseEstimate, ScanData

BEARINGS = -2.356194496154785 + np.arange(768) * 0.006135923322290182   # positive_1's


def test_virtual_sonars_are_ring_sectors_reading_the_minimum() -> None:
    ranges = np.full(768, 100.0)
    ranges[384] = 30.0                                    # straight ahead
    scan = virtual_sonars(ScanData(ranges, BEARINGS, 0.0, 220.0, 0.0))
    deg = np.degrees(scan.bearings_rad)
    # 270° fan to angle_max 134.65°: the sector at 135° is under half covered, left out
    np.testing.assert_allclose(deg, [15.0 * k for k in range(-9, 9)])
    assert scan.ranges_px[int(np.argmin(np.abs(deg)))] == 30.0
    assert scan.cone_rad == math.radians(15.0)


def test_beams_mode_and_sonar_rings_pass_through() -> None:
    obs = Observation(0, ScanData(np.ones(768), BEARINGS, 0.0, 220.0, 0.0),
                      PoseEstimate(0.0, 0.0, 0.0))
    assert adapt_observation(obs) is obs                          # default: every beam
    ring = Observation(0, ScanData(np.ones(24), np.radians(np.arange(24) * 15.0 - 165.0),
                                   math.radians(10), 100.0, 5.0), PoseEstimate(0.0, 0.0, 0.0))
    assert adapt_observation(ring, LaserConfig(mode="virtual-sonars")) is ring
    assert adapt_observation(obs, LaserConfig(mode="virtual-sonars")).scan.ranges_px.shape == (18,)
