"""The free-space gate (services/free_space.py) and the background model that follows a
moving scanner (services/background.py), on plain arrays."""

from __future__ import annotations

import math

import numpy as np

from services.background import BackgroundConfig, BackgroundModel
from services.free_space import FreeSpaceConfig, FreeSpaceGrid
from services.types import PoseEstimate, ScanData

BEARINGS = np.radians(np.linspace(-90, 90, 361))


def wall_scan(x: float, wall_x: float = 100.0, fov_deg: float = 90.0) -> ScanData:
    """A laser at (x, 0) looking along +x at the wall x = `wall_x` px; beams beyond
    ±`fov_deg` see nothing."""
    r = (wall_x - x) / np.cos(BEARINGS)
    r[np.abs(BEARINGS) > math.radians(fov_deg) - 1e-9] = np.inf
    r[r > 400.0] = np.inf
    return ScanData(r, BEARINGS, 0.0, 400.0, 0.0)


def test_a_walker_enters_free_space_walls_seen_before_or_first_do_not() -> None:
    grid = FreeSpaceGrid(FreeSpaceConfig(enabled=True))
    for k in range(10):                      # the scanner drives towards the wall
        grid.add(wall_scan(2.0 * k, fov_deg=40.0), PoseEstimate(2.0 * k, 0.0, 0.0))
    walker = [60.0, 5.0]                     # in front of the wall, where rays passed
    on_wall = [100.0, 10.0]                  # seen in every scan
    wall_off_by_pose = [98.5, 20.0]          # the same wall 7 cm off (a pose error)
    first_seen = [100.0, 300.0]              # wall far to the side, never in view so far
    behind_wall = [130.0, 0.0]               # never crossed by a ray
    got = grid.entered_free_space(np.array([walker, on_wall, wall_off_by_pose, first_seen,
                                            behind_wall]))
    assert got.tolist() == [True, False, False, False, False]
    assert grid.entered_free_space(np.zeros((0, 2))).shape == (0,)


def test_background_follows_a_moving_scanner_and_marks_its_body() -> None:
    """A body echo at 10 px on the first beams stays put in the scanner's frame while the
    scanner drives; the wall ahead does not."""
    model = BackgroundModel(BackgroundConfig(enabled=True, follow_scanner=True))
    still = BackgroundModel(BackgroundConfig(enabled=True))
    for k in range(30):
        s = wall_scan(3.0 * k, wall_x=200.0)
        r = s.ranges_px.copy()
        r[:5] = 10.0
        s = ScanData(r, BEARINGS, 0.0, 400.0, 0.0)
        pose = PoseEstimate(3.0 * k, 0.0, 0.0)
        model.add(s, pose)
        still.add(s, pose)
    pose = PoseEstimate(87.0, 0.0, 0.0)
    body = [87.0, -10.0]                     # 10 px to the right of the scanner now
    wall = [200.0, 0.0]
    assert model.on_background(np.array([body, wall]), pose).tolist() == [True, False]
    assert still.moved and not still.on_background(np.array([body]), pose).any()


def _drive_away(grid: FreeSpaceGrid, keyframes: int) -> None:
    """`keyframes` scans that see nothing, each 7 px further down -y (a keyframe each)."""
    blind = ScanData(np.full(BEARINGS.shape, np.inf), BEARINGS, 0.0, 400.0, 0.0)
    for k in range(keyframes):
        grid.add(blind, PoseEstimate(0.0, -7.0 * (k + 1), 0.0))


def test_scans_older_than_the_window_are_forgotten() -> None:
    windowed = FreeSpaceGrid(FreeSpaceConfig(enabled=True))  # the default: 20 keyframes
    every = FreeSpaceGrid(FreeSpaceConfig(enabled=True, window_keyframes=0))
    for grid in (windowed, every):
        for _ in range(5):                    # parked: one keyframe
            grid.add(wall_scan(0.0, fov_deg=40.0), PoseEstimate(0.0, 0.0, 0.0))
    crossed = np.array([[60.0, 5.0]])
    assert windowed.entered_free_space(crossed).tolist() == [True]
    _drive_away(windowed, 19)                 # 20 keyframes: the parked scans still count
    assert windowed.entered_free_space(crossed).tolist() == [True]
    _drive_away(windowed, 1)
    _drive_away(every, 20)
    assert windowed.entered_free_space(crossed).tolist() == [False]
    assert every.entered_free_space(crossed).tolist() == [True]
    # Forgetting takes back exactly what was counted: the grid is empty again.
    assert not windowed._free.any() and not windowed._hits.any()


def test_a_wall_seen_again_after_a_drift_is_no_mover() -> None:
    """The scanner drives off and comes back with its pose 5 px off: the wall it saw at
    x = 100 now lies at x = 95 in its world frame, in cells the old rays crossed and more
    than ``structure_radius_px`` from their echoes. Only the window keeps it static."""
    windowed = FreeSpaceGrid(FreeSpaceConfig(enabled=True))
    every = FreeSpaceGrid(FreeSpaceConfig(enabled=True, window_keyframes=0))
    on_the_wall = np.array([[95.0, 10.0]])
    for grid in (windowed, every):
        for k in range(10):
            grid.add(wall_scan(2.0 * k, fov_deg=40.0), PoseEstimate(2.0 * k, 0.0, 0.0))
        _drive_away(grid, 25)
    assert every.entered_free_space(on_the_wall).tolist() == [True]       # a false alarm
    assert windowed.entered_free_space(on_the_wall).tolist() == [False]
    back = wall_scan(18.0, wall_x=95.0, fov_deg=40.0)
    for grid in (windowed, every):
        grid.add(back, PoseEstimate(18.0, 0.0, 0.0))
    assert windowed.entered_free_space(on_the_wall).tolist() == [False]
