"""The failure-class families (sim/families.py): each scene really holds its situation.

Checked on the scenes the report uses (``FAMILY_SEED``) and on dev seeds, from the scenario
files' own numbers and from what the simulator's beams actually echo.
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest

from sim.families import FAMILIES, FamilyConfig, family_scenario, family_suite
from sim.scenario import ObstacleSpec, Scenario
from sim.simulation import SimSample, Simulation
from sim.suites import FAMILY_COUNT, FAMILY_SEED, get_suite, is_dev

COUNT = 12
SEEDS = (FAMILY_SEED, 1000)
ROTATING_RAD = math.radians(2.0)


@cache
def scenes(family: str, seed: int) -> tuple[Scenario, ...]:
    return tuple(family_suite(family, COUNT, seed))


@cache
def run(family: str, seed: int, index: int) -> tuple[SimSample, ...]:
    sim = Simulation(scenes(family, seed)[index])
    out = []
    while not sim.done:
        out.append(sim.step())
    return tuple(out)


def movers(sc: Scenario) -> list[ObstacleSpec]:
    return [o for o in sc.obstacles if o.moving]


def observed_samples(samples: tuple[SimSample, ...], obj_id: str) -> list[int]:
    return [s.seq for s in samples if obj_id in s.beam_owner]


def test_deterministic_independent_of_count_and_distinct_per_family() -> None:
    for family in FAMILIES:
        assert family_scenario(family, 5, 3) == family_scenario(family, 5, 3)
        assert family_suite(family, 2, 5) == [family_scenario(family, 5, i) for i in range(2)]
        assert family_scenario(family, 5, 3) != family_scenario(family, 6, 3)
    a, b = (family_scenario(f, 5, 0) for f in ("crossing", "turning"))
    assert a.obstacles != b.obstacles
    with pytest.raises(ValueError, match="family"):
        family_scenario("nope", 1)
    with pytest.raises(ValueError, match="seed"):
        family_scenario("crossing", -1)


def test_suites_offer_the_families_with_test_and_dev_seeds() -> None:
    for family in FAMILIES:
        assert len(get_suite(family)) == FAMILY_COUNT
        assert get_suite(f"{family}:2:1000") == family_suite(family, 2, 1000)
        assert not is_dev(family) and is_dev(family, seed=1000)


@pytest.mark.parametrize("seed", SEEDS)
def test_crossing_walkers_cross_within_a_few_samples_and_pass_close(seed: int) -> None:
    cfg = FamilyConfig()
    for index, sc in enumerate(scenes("crossing", seed)):
        a, b = movers(sc)
        assert a.circle is not None and b.circle is not None
        pa, pb = np.array(a.circle[:2]), np.array(b.circle[:2])
        va, vb = np.array(a.velocity), np.array(b.velocity)
        # Where the two courses cross, and when each walker is there.
        ta, tb = np.linalg.solve(np.column_stack([va, -vb]), pb - pa)
        angle = math.degrees(math.acos(np.dot(va, vb) / np.linalg.norm(va) / np.linalg.norm(vb)))
        assert 40.0 - 0.5 <= angle <= 140.0 + 0.5, (sc.name, angle)
        assert 1.0 - 0.05 <= tb - ta <= 4.0 + 0.05, (sc.name, ta, tb)
        assert 0 < ta < sc.samples - 1
        t = np.arange(sc.samples)[:, None]
        rim = np.hypot(*((pa + va * t) - (pb + vb * t)).T) - a.circle[2] - b.circle[2]
        assert 1.0 - 0.05 <= rim.min() <= cfg.crossing_clearance_px + 0.05, sc.name
        # The sensor sees both around the crossing (the robot drives its nominal path here).
        samples = run("crossing", seed, index)
        near = range(int(ta) - 3, int(tb) + 4)
        for obj in (a, b):
            assert set(observed_samples(samples, obj.id)) & set(near), (sc.name, obj.id)


def _long_edge(polygon: np.ndarray) -> tuple[np.ndarray, float, float]:
    edges = np.roll(polygon, -1, axis=0) - polygon
    lengths = np.hypot(*edges.T)
    return edges[int(np.argmax(lengths))], float(lengths.max()), float(lengths.min())


@pytest.mark.parametrize("seed", SEEDS)
def test_long_edge_bars_move_along_their_own_long_edge(seed: int) -> None:
    for index, sc in enumerate(scenes("long-edge", seed)):
        bars = movers(sc)
        assert 1 <= len(bars) <= 2
        samples = run("long-edge", seed, index)
        for bar in bars:
            assert bar.polygon is not None and bar.velocity is not None
            edge, long_px, short_px = _long_edge(np.array(bar.polygon))
            assert long_px >= 6.0 * short_px
            v = np.array(bar.velocity)
            assert 3.0 - 0.01 <= np.linalg.norm(v) <= 6.0 + 0.01
            sin = abs(edge[0] * v[1] - edge[1] * v[0]) / long_px / np.linalg.norm(v)
            assert sin < 0.01, (sc.name, bar.id, sin)  # parallel within 0.6 deg
            assert len(observed_samples(samples, bar.id)) >= 5, (sc.name, bar.id)


@pytest.mark.parametrize("seed", SEEDS)
def test_turning_walkers_are_first_met_while_the_robot_turns(seed: int) -> None:
    for index, sc in enumerate(scenes("turning", seed)):
        samples = run("turning", seed, index)
        walkers = movers(sc)
        assert 1 <= len(walkers) <= 3
        for w in walkers:
            seen = observed_samples(samples, w.id)
            assert seen, (sc.name, w.id)
            omega = samples[seen[0]].robot_velocity[1]
            assert abs(omega) > ROTATING_RAD, (sc.name, w.id, seen[0], math.degrees(omega))
        rotating = sum(abs(s.robot_velocity[1]) > ROTATING_RAD for s in samples)
        assert rotating == sc.samples - 1  # every step turns


def test_family_scenes_are_collision_free_open_loop() -> None:
    for family in FAMILIES:
        for index in range(COUNT):
            assert run(family, FAMILY_SEED, index)[-1].collisions == 0, (family, index)
