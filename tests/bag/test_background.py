"""The background model (services/background.py) on plain arrays."""

from __future__ import annotations

import numpy as np

from services.background import BackgroundConfig, BackgroundModel
from services.types import PoseEstimate, ScanData

BEARINGS = np.radians(np.linspace(-90, 90, 181))


def scan(ranges: np.ndarray) -> ScanData:
    return ScanData(ranges, BEARINGS, 0.0, 200.0, 0.0)


def test_wall_is_background_walker_is_not() -> None:
    model = BackgroundModel(BackgroundConfig(enabled=True, min_count=5, min_fraction=0.2))
    wall = np.full(181, 100.0)
    for k in range(40):
        r = wall.copy()
        r[10 + k] = 40.0                      # a walker crossing, one beam per scan
        model.add(scan(r))
    on_wall = [100.0 * np.cos(0.0), 0.0]
    walker = [40.0 * np.cos(BEARINGS[30]), 40.0 * np.sin(BEARINGS[30])]
    assert model.on_background(np.array([on_wall, walker])).tolist() == [True, False]


def test_nothing_is_background_before_min_count_or_after_moving() -> None:
    model = BackgroundModel(BackgroundConfig(enabled=True, min_count=5))
    for _ in range(4):
        model.add(scan(np.full(181, 100.0)), PoseEstimate(0.0, 0.0, 0.0))
    assert not model.on_background(np.array([[100.0, 0.0]])).any()
    model.add(scan(np.full(181, 100.0)), PoseEstimate(0.0, 0.0, 0.0))
    assert model.on_background(np.array([[100.0, 0.0]])).all()
    model.add(scan(np.full(181, 100.0)), PoseEstimate(5.0, 0.0, 0.0))
    assert model.moved and not model.on_background(np.array([[100.0, 0.0]])).any()
