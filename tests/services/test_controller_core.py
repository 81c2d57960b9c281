"""Controller core on hand-made scenes."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import pytest

from services.controller.core import ControllerConfig, DynamicHold, ObstacleTrack, plan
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
    with pytest.raises(ValueError, match="dynamic_hold_samples"):
        ControllerConfig(dynamic_hold_samples=-1)
    with pytest.raises(ValueError, match="hold_samples"):
        DynamicHold(-1)


@dataclass(frozen=True)
class _Track:
    id: int
    label: str
    position: tuple[float, float] = (2.0, 22.0)
    velocity: tuple[float, float] = (0.0, -3.0)
    covariance: tuple[tuple[float, ...], ...] = (
        (9.0, 0, 0, 0), (0, 9.0, 0, 0), (0, 0, 1.0, 0), (0, 0, 0, 4.0))


def _moving(hold: DynamicHold, seq: int, *tracks: _Track) -> list[bool]:
    return [o.dynamic for o in hold.obstacles(seq, tracks)]


def test_a_track_called_static_is_still_predicted_moving_for_the_hold() -> None:
    hold = DynamicHold(3)
    assert _moving(hold, 10, _Track(1, "dynamic"), _Track(2, "static")) == [True, False]
    # Track 1 turns static: predicted by its velocity through seq 13, by its label after.
    assert [_moving(hold, s, _Track(1, "static"))[0] for s in (11, 12, 13, 14, 15)] == [
        True, True, True, False, False]
    # Without a hold the label of the sample is all there is.
    label_only = DynamicHold(0)
    assert _moving(label_only, 10, _Track(1, "dynamic")) == [True]
    assert _moving(label_only, 11, _Track(1, "static")) == [False]
    # Position and velocity pass through as they are.
    (o,) = hold.obstacles(16, [_Track(3, "dynamic", (1.0, 2.0), (3.0, 4.0))])
    assert (o.position, o.velocity, o.dynamic) == ((1.0, 2.0), (3.0, 4.0), True)


def test_the_hold_forgets_on_a_new_run_and_never_holds_another_id() -> None:
    hold = DynamicHold(5)
    assert _moving(hold, 40, _Track(1, "dynamic")) == [True]
    assert _moving(hold, 41, _Track(2, "static")) == [False]
    # The seq went back: a new run, in which track 1 is somebody else.
    assert _moving(hold, 0, _Track(1, "static")) == [False]


def test_a_held_walker_heading_at_the_robot_is_avoided_as_a_moving_one() -> None:
    # Fusion called the walker static for a sample: the held planner still backs away.
    hold = DynamicHold(3)
    hold.obstacles(0, [_Track(7, "dynamic")])
    held = plan(START, (0.0, 100.0), [], hold.obstacles(1, [_Track(7, "static")]), CFG)
    moving = plan(START, (0.0, 100.0), [],
                  [ObstacleTrack(position=(2.0, 22.0), velocity=(0.0, -3.0), dynamic=True)], CFG)
    assert (held.speed, held.omega_rad) == (moving.speed, moving.omega_rad)
    assert held.speed < 0.0


def test_the_speed_std_comes_from_the_velocity_block_of_the_covariance() -> None:
    (o,) = DynamicHold(3).obstacles(0, [_Track(1, "dynamic")])
    assert o.speed_std == pytest.approx(math.sqrt((1.0 + 4.0) / 2))


def test_an_uncertain_velocity_widens_a_moving_track_only_with_the_gain() -> None:
    # A walker crossing from the left, far enough ahead that its mean path leaves the robot's
    # straight line clear; an uncertain velocity makes the robot turn.
    sure = ObstacleTrack(position=(-45.0, 35.0), velocity=(3.0, 0.0), dynamic=True)
    unsure = dataclasses.replace(sure, speed_std=1.0)
    gain = ControllerConfig(velocity_std_gain=1.0)
    straight = plan(START, (0.0, 100.0), [], [sure], gain)
    assert straight.omega_rad == 0.0
    assert plan(START, (0.0, 100.0), [], [unsure], CFG) == plan(
        START, (0.0, 100.0), [], [sure], CFG)
    assert plan(START, (0.0, 100.0), [], [unsure], gain).omega_rad != 0.0
    # A static track stands still whatever its covariance says.
    standing = dataclasses.replace(unsure, dynamic=False)
    assert plan(START, (0.0, 100.0), [], [standing], gain) == plan(
        START, (0.0, 100.0), [], [dataclasses.replace(standing, speed_std=0.0)], gain)
