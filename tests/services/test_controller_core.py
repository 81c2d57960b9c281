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


def _closest_approach_px(cmd_speed: float, cmd_omega: float, walker: ObstacleTrack,
                         samples: int) -> float:
    """Least centre distance between the robot holding (speed, omega) from START and the
    walker holding its velocity, over `samples` samples (the planner's midpoint rule)."""
    x, y, th = START.x, START.y, START.theta_rad
    least = math.inf
    for k in range(1, samples + 1):
        mid = th + cmd_omega / 2
        x, y, th = x + cmd_speed * math.cos(mid), y + cmd_speed * math.sin(mid), th + cmd_omega
        wx = walker.position[0] + k * walker.velocity[0]
        wy = walker.position[1] + k * walker.velocity[1]
        least = min(least, math.hypot(x - wx, y - wy))
    return least


def test_a_walker_heading_at_the_robot_makes_it_back_away() -> None:
    # Straight ahead, 22 px off and coming at 3 px/sample, beside the goal's line: every
    # forward command meets it within the horizon, backing off keeps the robot clear longest.
    walker = ObstacleTrack(position=(2.0, 22.0), velocity=(0.0, -3.0), dynamic=True)
    cmd = plan(START, (0.0, 100.0), [], [walker], CFG)
    assert cmd.speed < 0.0
    forward_only = ControllerConfig(reverse_steps=0, contact_depth_weight=0.0)
    old = plan(START, (0.0, 100.0), [], [walker], forward_only)
    assert old.speed >= 0.0
    assert (_closest_approach_px(cmd.speed, cmd.omega_rad, walker, CFG.horizon_samples)
            > _closest_approach_px(old.speed, old.omega_rad, walker, CFG.horizon_samples))


def test_among_commands_that_all_meet_a_walker_the_shallowest_contact_wins() -> None:
    # Forward only: every command predicts a contact, so without the depth cost the goal
    # terms pick the command (slow, straight on, 2.6 px from the walker's centre); with it
    # the robot turns away and passes ~10 px from it.
    walker = ObstacleTrack(position=(2.0, 22.0), velocity=(0.0, -3.0), dynamic=True)
    no_depth = plan(START, (0.0, 100.0), [], [walker],
                    ControllerConfig(reverse_steps=0, contact_depth_weight=0.0))
    depth = plan(START, (0.0, 100.0), [], [walker], ControllerConfig(reverse_steps=0))
    assert no_depth.reason.startswith("avoid") and depth.reason.startswith("avoid")
    h = CFG.horizon_samples
    assert (_closest_approach_px(depth.speed, depth.omega_rad, walker, h)
            > _closest_approach_px(no_depth.speed, no_depth.omega_rad, walker, h)
            + CFG.robot_radius_px)


def test_without_obstacles_the_window_never_reverses() -> None:
    for goal in ((0.0, 100.0), (0.0, -100.0), (80.0, 10.0)):
        assert plan(START, goal, [], [], CFG).speed >= 0.0


def test_config_checks_name_the_field() -> None:
    with pytest.raises(ValueError, match="cruise_speed"):
        ControllerConfig(cruise_speed=9.0)
    with pytest.raises(ValueError, match="reverse_speed_share"):
        ControllerConfig(reverse_speed_share=2.0)
    with pytest.raises(ValueError, match="reverse_steps"):
        ControllerConfig(reverse_steps=-1)
    with pytest.raises(ValueError, match="contact_depth_weight"):
        ControllerConfig(contact_depth_weight=-1.0)
