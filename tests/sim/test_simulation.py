"""Kinematics, obstacle motion and the run loop (architecture.md SimSample)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from sim.kinematics import (
    UnicycleLimits,
    clip_command,
    integrate_pose,
    odometry_increments,
    pursue_goal,
    wrap_angle,
)
from sim.scenario import ObstacleSpec, RobotSpec, Scenario, SensorSpec
from sim.simulation import SimSample, Simulation
from sim.world import World

LIMITS = UnicycleLimits(max_speed_px=6.0, max_turn_rad=math.radians(30.0))


# ---- kinematics --------------------------------------------------------------------------


def test_clip_command_limits() -> None:
    assert clip_command(10.0, 2.0, LIMITS) == (6.0, pytest.approx(math.radians(30.0)))
    assert clip_command(-10.0, -2.0, LIMITS) == (-6.0, pytest.approx(-math.radians(30.0)))
    assert clip_command(3.0, 0.1, LIMITS) == (3.0, 0.1)
    with pytest.raises(ValueError, match="command"):
        clip_command(math.nan, 0.0, LIMITS)


def test_limits_checked() -> None:
    with pytest.raises(ValueError, match="max_speed_px"):
        UnicycleLimits(max_speed_px=0.0)
    with pytest.raises(ValueError, match="max_turn_rad"):
        UnicycleLimits(max_turn_rad=4.0)


def test_midpoint_integration() -> None:
    x, y, th = integrate_pose((1.0, 2.0, 0.0), 4.0, math.radians(20.0))
    assert (x, y) == pytest.approx((1 + 4 * math.cos(math.radians(10)),
                                    2 + 4 * math.sin(math.radians(10))))
    assert th == pytest.approx(math.radians(20.0))
    assert integrate_pose((0.0, 0.0, 3.0), 0.0, 0.5)[2] == pytest.approx(wrap_angle(3.5))
    assert -math.pi <= wrap_angle(3.5) < math.pi


def test_pursue_goal_turn_limit_and_stop() -> None:
    v, w = pursue_goal((0.0, 0.0, 0.0), (0.0, 100.0), 3.2, LIMITS)  # goal 90 deg left
    assert v == 3.2 and w == pytest.approx(math.radians(30.0))
    v, w = pursue_goal((0.0, 0.0, 0.0), (100.0, 1.0), 3.2, LIMITS)
    assert w == pytest.approx(math.atan2(1.0, 100.0))
    assert pursue_goal((0.0, 0.0, 0.0), (3.0, 0.0), 3.2, LIMITS) == (0.0, 0.0)


def test_odometry_noise() -> None:
    rng = np.random.default_rng(0)
    assert odometry_increments(0.0, 0.0, 0.01, 0.01, rng) == (0.0, 0.0)
    reads = np.array([odometry_increments(3.0, 0.1, 0.01, 0.002, rng) for _ in range(3000)])
    assert reads[:, 0].mean() == pytest.approx(3.0, abs=0.003)
    assert reads[:, 0].std() == pytest.approx(0.03, rel=0.08)
    assert reads[:, 1].std() == pytest.approx(0.002, rel=0.08)
    exact = odometry_increments(3.0, 0.1, 0.0, 0.0, rng)
    assert exact == (3.0, 0.1)


# ---- obstacle motion -----------------------------------------------------------------------


def positions(world: World, ts: range) -> list[tuple[float, float]]:
    out = []
    for t in ts:
        c = world.states(t)[0].circle
        assert c is not None
        out.append((c[0], c[1]))
    return out


def test_path_stops_at_the_end() -> None:
    w = World([ObstacleSpec(id="a", circle=(0.0, 0.0, 1.0), path=((0.0, 0.0), (10.0, 0.0)),
                            speed=4.0)])
    assert positions(w, range(6)) == [(0, 0), (4, 0), (8, 0), (10, 0), (10, 0), (10, 0)]
    assert [w.states(t)[0].dynamic for t in range(6)] == [False, True, True, True, False, False]
    assert w.states(3)[0].velocity == pytest.approx((2.0, 0.0))
    assert w.states(5)[0].velocity == (0.0, 0.0)


def test_path_loops_around_the_corners() -> None:
    # Square path of perimeter 40 at 3 px/sample, back at the start at t = 40/3.
    square = ((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0))
    w = World([ObstacleSpec(id="a", circle=(0.0, 0.0, 1.0), path=square, speed=3.0, loop=True)])
    pos = positions(w, range(0, 30))
    assert pos[4] == pytest.approx((10.0, 2.0))  # s = 12
    assert pos[13] == pytest.approx((0.0, 1.0))  # s = 39: on the closing edge
    assert pos[14] == pytest.approx((2.0, 0.0))  # s = 42 -> 2, round again
    assert pos[27] == pytest.approx((1.0, 0.0))  # s = 81 -> 1, third lap
    assert all(w.states(t)[0].dynamic for t in range(1, 30))


def test_polygon_path_moves_rigidly() -> None:
    box = ((0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0))
    w = World([ObstacleSpec(id="b", polygon=box, path=((1.0, 1.0), (1.0, 11.0)), speed=2.5)])
    poly = w.states(2)[0].polygon
    assert poly is not None
    assert np.allclose(poly, np.array(box) + [0.0, 5.0])
    assert not poly.flags.writeable


def test_constant_velocity_is_dynamic_from_sample_0() -> None:
    w = World([ObstacleSpec(id="v", circle=(0.0, 0.0, 1.0), velocity=(1.5, -0.5)),
               ObstacleSpec(id="s", circle=(9.0, 9.0, 1.0))])
    s0 = w.states(0)
    assert s0[0].dynamic and s0[0].velocity == (1.5, -0.5)
    assert not s0[1].dynamic and s0[1].velocity == (0.0, 0.0)
    assert w.states(4)[0].circle == pytest.approx((6.0, -2.0, 1.0))


# ---- the run loop --------------------------------------------------------------------------


def scenario(**changes: object) -> Scenario:
    base = Scenario(
        name="t",
        samples=20,
        seed=11,
        sensor=SensorSpec(noise_std=0.5, dropout=0.05),
        robot=RobotSpec(start=(0.0, 0.0, 0.0), speed=3.0, goal=(200.0, 0.0)),
        obstacles=(
            ObstacleSpec(id="box", polygon=((40.0, 20.0), (60.0, 20.0), (60.0, 40.0),
                                            (40.0, 40.0))),
            ObstacleSpec(id="walker", circle=(80.0, -40.0, 4.0), velocity=(0.0, 2.0)),
        ),
    )
    return replace(base, **changes)  # type: ignore[arg-type]


def run(s: Scenario, commands: list[tuple[float, float] | None] | None = None
        ) -> list[SimSample]:
    sim = Simulation(s)
    out = []
    i = 0
    while not sim.done:
        cmd = commands[i] if commands is not None and i < len(commands) else None
        out.append(sim.step(cmd))
        i += 1
    return out


def test_sample_zero_and_shapes() -> None:
    samples = run(scenario())
    assert [s.seq for s in samples] == list(range(20))
    s0 = samples[0]
    assert s0.robot_pose == (0.0, 0.0, 0.0) and s0.robot_velocity == (0.0, 0.0)
    assert s0.d_forward_px == 0.0 and s0.d_theta_rad == 0.0
    assert s0.ranges_px.shape == s0.bearings_rad.shape == (24,)
    assert len(s0.beam_owner) == 24 and s0.sensor_radius_px == 5.0
    assert s0.cone_rad == pytest.approx(math.radians(10.0)) and s0.max_range_px == 100.0
    assert [o.id for o in s0.objects] == ["box", "walker"]
    for s in samples:
        assert [o is None for o in s.beam_owner] == list(np.isinf(s.ranges_px))
        assert not s.ranges_px.flags.writeable
    # Goal pursuit: straight along +x at cruise speed, odometry close to it.
    s5 = samples[5]
    assert s5.robot_pose == pytest.approx((15.0, 0.0, 0.0))
    assert s5.robot_velocity == (3.0, 0.0)
    assert s5.d_forward_px == pytest.approx(3.0, abs=0.2) and s5.d_forward_px != 3.0
    assert {"box", "walker"} <= {o for s in samples for o in s.beam_owner if o}


def test_step_after_done_raises() -> None:
    sim = Simulation(scenario(samples=2))
    sim.step()
    sim.step()
    assert sim.done
    with pytest.raises(RuntimeError, match="done"):
        sim.step()


def test_same_seed_same_run_bit_for_bit() -> None:
    a, b = run(scenario()), run(scenario())
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x.ranges_px, y.ranges_px)  # inf == inf too
        assert x.beam_owner == y.beam_owner
        assert (x.d_forward_px, x.d_theta_rad) == (y.d_forward_px, y.d_theta_rad)
        assert x.robot_pose == y.robot_pose
        assert (x.collisions, x.clearance_px) == (y.collisions, y.clearance_px)
    c = run(scenario(seed=12))
    assert any(not np.array_equal(x.ranges_px, z.ranges_px) for x, z in zip(a, c, strict=True))


def test_command_is_clipped_and_overrides_the_goal() -> None:
    sim = Simulation(scenario())
    sim.step()
    s1 = sim.step((100.0, 1.0))
    assert s1.robot_velocity == (6.0, pytest.approx(math.radians(30.0)))
    x, y, th = s1.robot_pose
    assert (x, y) == pytest.approx((6 * math.cos(math.radians(15)), 6 * math.sin(math.radians(15))))
    assert th == pytest.approx(math.radians(30.0))
    # None falls back to pursuit: it turns back toward the goal on +x.
    s2 = sim.step(None)
    assert s2.robot_velocity[1] < 0.0


def test_script_rows_in_force() -> None:
    robot = RobotSpec(start=(0.0, 0.0, 0.0), script=((0, 2.0, 0.0), (3, 1.0, 10.0)))
    samples = run(scenario(robot=robot, samples=6))
    assert [s.robot_velocity[0] for s in samples] == [0.0, 2.0, 2.0, 2.0, 1.0, 1.0]
    assert samples[3].robot_pose == pytest.approx((6.0, 0.0, 0.0))
    assert samples[5].robot_pose[2] == pytest.approx(math.radians(20.0))


def test_collisions_counted_on_entry_and_clearance() -> None:
    # Drive straight through two posts on the x axis at 3 px/sample.
    posts = (
        ObstacleSpec(id="p1", circle=(30.0, 0.0, 2.0)),
        ObstacleSpec(id="p2", circle=(60.0, 0.0, 2.0)),
    )
    robot = RobotSpec(start=(0.0, 0.0, 0.0), script=((0, 3.0, 0.0),))
    samples = run(scenario(robot=robot, obstacles=posts, samples=30))
    counts = [s.collisions for s in samples]
    assert counts[0] == 0 and counts[-1] == 2
    assert counts == sorted(counts)
    # In contact with p1 (|x - 30| < 7) from x = 24 to 36, i.e. samples 8..12: counted once.
    assert counts[7] == 0 and counts[8:13] == [1] * 5
    assert samples[10].clearance_px == pytest.approx(-7.0)  # centre on the post
    assert samples[5].clearance_px == pytest.approx(15.0 - 2.0 - 5.0)


def test_contact_at_start_counts_and_staying_does_not() -> None:
    post = (ObstacleSpec(id="p", circle=(2.0, 0.0, 2.0)),)
    robot = RobotSpec(start=(0.0, 0.0, 0.0), script=((0, 0.0, 0.0),))
    samples = run(scenario(robot=robot, obstacles=post, samples=4))
    assert [s.collisions for s in samples] == [1, 1, 1, 1]
    assert samples[0].clearance_px == pytest.approx(-5.0)  # centre on the post's rim


def test_empty_world_has_infinite_clearance() -> None:
    samples = run(scenario(obstacles=(), samples=3))
    assert all(math.isinf(s.clearance_px) for s in samples)
    assert all(o is None for o in samples[-1].beam_owner)


def test_truth_dynamic_flags_follow_motion() -> None:
    samples = run(scenario(samples=3))
    walker = [s.objects[1] for s in samples]
    assert all(w.dynamic for w in walker) and walker[2].velocity == (0.0, 2.0)
    assert not any(s.objects[0].dynamic for s in samples)
