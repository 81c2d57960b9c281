"""Controller core on hand-made scenes."""

from __future__ import annotations

import math

import pytest

from services.controller.core import ControllerConfig, ObstacleTrack, plan
from services.types import PoseEstimate, Segment

CFG = ControllerConfig()
START = PoseEstimate(x=0.0, y=0.0, theta_rad=math.pi / 2)


def wall(x0: float, y0: float, x1: float, y1: float) -> Segment:
    return Segment(
        center=((x0 + x1) / 2, (y0 + y1) / 2),
        endpoints=((x0, y0), (x1, y1)),
        slope=0.0,
        intercept=y0,
        beams=(),
    )


def test_free_space_drives_straight_at_goal() -> None:
    cmd = plan(START, (0.0, 100.0), [], [], CFG)
    assert cmd.speed > 2.0
    assert abs(cmd.omega_rad) < math.radians(5)
    assert cmd.reason == "goal"


def test_goal_reached_stops() -> None:
    cmd = plan(START, (0.0, 3.0), [], [], CFG)
    assert (cmd.speed, cmd.omega_rad, cmd.reason) == (0.0, 0.0, "goal reached")


def test_wall_ahead_makes_it_turn_or_slow() -> None:
    free = plan(START, (0.0, 100.0), [], [], CFG)
    blocked = plan(START, (0.0, 100.0), [wall(-15, 12, 15, 12)], [], CFG)
    assert abs(blocked.omega_rad) > abs(free.omega_rad) or blocked.speed < free.speed


def test_robot_never_plans_into_a_wall_it_would_touch_next_sample() -> None:
    cmd = plan(START, (0.0, 100.0), [wall(-30, 9, 30, 9)], [], CFG)
    y_next = cmd.speed * math.sin(START.theta_rad + cmd.omega_rad / 2)
    assert y_next + CFG.robot_radius_px < 9.0


def test_prediction_of_a_crossing_walker_changes_the_command() -> None:
    # A walker coming from the left that will cross the robot's path in ~5 samples.
    walker = ObstacleTrack(position=(-20.0, 18.0), velocity=(4.0, 0.0), dynamic=True)
    aware = plan(START, (0.0, 100.0), [], [walker], CFG)
    blind = plan(START, (0.0, 100.0), [], [walker], ControllerConfig(treat_all_static=True))
    assert (aware.speed, aware.omega_rad) != pytest.approx((blind.speed, blind.omega_rad))


def test_config_checks_name_the_field() -> None:
    with pytest.raises(ValueError, match="cruise_speed"):
        ControllerConfig(cruise_speed=9.0)
