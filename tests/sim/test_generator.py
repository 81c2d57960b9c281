"""The procedural scenario generator: valid, deterministic, and in the paper's ranges."""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace
from functools import cache

import numpy as np
import pytest

from sim.generator import GeneratorConfig, nominal_path, random_scenario, random_suite
from sim.scenario import ObstacleSpec, Scenario, parse_scenario, scenario_to_toml
from sim.simulation import SimSample, Simulation

SUITE_SEED = 11
SUITE_COUNT = 24


@cache
def suite() -> tuple[Scenario, ...]:
    return tuple(random_suite(SUITE_COUNT, SUITE_SEED))


@cache
def run(index: int) -> tuple[SimSample, ...]:
    sim = Simulation(suite()[index])
    out = []
    while not sim.done:
        out.append(sim.step())
    return tuple(out)


def bounding_circle(obstacle: ObstacleSpec) -> tuple[np.ndarray, float]:
    if obstacle.circle is not None:
        x, y, r = obstacle.circle
        return np.array([x, y]), r
    poly = np.array(obstacle.polygon)
    centre = poly.mean(axis=0)
    return centre, float(np.hypot(*(poly - centre).T).max())


def test_same_seed_same_scenario_other_seed_or_index_other() -> None:
    assert random_scenario(5, 3) == random_scenario(5, 3)
    assert random_scenario(5, 3) != random_scenario(5, 4)
    assert random_scenario(5, 3) != random_scenario(6, 3)
    assert random_suite(3, SUITE_SEED) == list(suite()[:3])  # independent of count
    assert random_suite(0, 1) == []


def test_a_generator_is_drawn_from() -> None:
    a = random_scenario(np.random.default_rng(3), 0)
    b = random_scenario(np.random.default_rng(3), 0)
    assert a == b
    rng = np.random.default_rng(3)
    first, second = random_scenario(rng, 0), random_scenario(rng, 1)
    assert replace(second, name=first.name) != first


def test_scenarios_are_what_the_loader_accepts_and_round_trip() -> None:
    for sc in suite()[:6]:
        again = parse_scenario(tomllib.loads(scenario_to_toml(sc)), "<round trip>")
        assert again == sc


def test_counts_speeds_and_motion_in_the_paper_ranges() -> None:
    kinds = set()
    for sc in suite():
        statics = [o for o in sc.obstacles if not o.moving]
        dynamics = [o for o in sc.obstacles if o.moving]
        assert 3 <= len(statics) <= 8, sc.name
        assert 0 <= len(dynamics) <= 3, sc.name
        assert 2.0 <= sc.robot.speed <= 5.0  # §2.1
        for o in dynamics:
            assert o.velocity is not None
            assert 3.0 <= math.hypot(*o.velocity) <= 6.0  # §2.1
        if sc.robot.script is not None:
            kinds.add("script")
            turns = [abs(turn) for _, _, turn in sc.robot.script]
            assert max(turns) >= 3.0  # scripted robots do rotate
            assert all(speed == sc.robot.speed for _, speed, _ in sc.robot.script)
        else:
            kinds.add("goal")
    assert kinds == {"script", "goal"}
    assert {len([o for o in sc.obstacles if o.moving]) for sc in suite()} >= {0, 1, 2, 3}


def test_static_objects_clear_of_each_other_and_of_the_robots_path() -> None:
    for i, sc in enumerate(suite()):
        statics = [bounding_circle(o) for o in sc.obstacles if not o.moving]
        for j, (c1, r1) in enumerate(statics):
            for c2, r2 in statics[j + 1:]:
                assert np.hypot(*(c1 - c2)) >= r1 + r2, sc.name
        start = np.array(sc.robot.start[:2])
        assert all(np.hypot(*(c - start)) >= r + sc.robot.radius for c, r in statics)
        samples = run(i)
        assert samples[-1].collisions == 0, sc.name
        assert min(s.clearance_px for s in samples) > 0.0, sc.name


def test_every_dynamic_object_comes_within_sensor_range() -> None:
    for i, sc in enumerate(suite()):
        seen = {o for s in run(i) for o in s.beam_owner if o}
        for o in sc.obstacles:
            if o.moving:
                assert o.id in seen, (sc.name, o.id)


def test_nominal_path_is_the_simulators_motion() -> None:
    for i, sc in enumerate(suite()[:8]):
        x, y, heading_deg = sc.robot.start
        path = nominal_path(
            (x, y, math.radians(heading_deg)), sc.samples, sc.robot.speed, goal=sc.robot.goal,
            script=None if sc.robot.script is None else list(sc.robot.script),
        )
        truth = np.array([s.robot_pose for s in run(i)])
        np.testing.assert_allclose(path, truth, atol=1e-9)


def test_bad_inputs_name_the_field() -> None:
    with pytest.raises(ValueError, match="seed"):
        random_scenario(-1, 0)
    with pytest.raises(ValueError, match="index"):
        random_scenario(1, -1)
    with pytest.raises(ValueError, match="count"):
        random_suite(-1, 0)
    with pytest.raises(ValueError, match="robot_speed_px"):
        GeneratorConfig(robot_speed_px=(5.0, 2.0))
    with pytest.raises(ValueError, match="static_count"):
        GeneratorConfig(static_count=(4, 2))
    with pytest.raises(ValueError, match="encounter_px"):
        GeneratorConfig(encounter_px=(20.0, 150.0))
    with pytest.raises(ValueError, match="samples"):
        GeneratorConfig(samples=5)
    with pytest.raises(ValueError, match="goal"):
        nominal_path((0.0, 0.0, 0.0), 10, 3.0)


def test_config_changes_the_draws() -> None:
    cfg = GeneratorConfig(samples=30, static_count=(2, 2), dynamic_count=(1, 1),
                          scripted_probability=1.0)
    sc = random_scenario(4, 0, cfg)
    assert sc.samples == 30 and sc.robot.script is not None
    assert sum(not o.moving for o in sc.obstacles) == 2
    assert sum(o.moving for o in sc.obstacles) == 1
