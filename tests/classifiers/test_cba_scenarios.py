"""CBA-I and CBA-II on the paper scenes: sim -> MapBuilder -> classifier (§3.1, Figs. 23-25).

Per object, the share of samples (from sample 5, when the window is full) in which the
clusters it owns are labelled correctly. The floors are what the current defaults reach on
the 24-sonar ring (see the report for the full table); they guard against regressions.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from services.classifiers.cba import ClusterReport, cba1_analyse, cba2_analyse
from services.types import PoseEstimate

ROOT = Path(__file__).resolve().parents[2]
Analyse = Callable[[np.ndarray, PoseEstimate | None], list[ClusterReport]]


def _accuracy(name: str, analyse: Analyse) -> dict[str, float]:
    from services.odometry.core import MapBuilder, MapBuilderConfig
    from services.types import ScanData
    from sim.scenario import load_scenario
    from sim.simulation import Simulation

    scenario = load_scenario(ROOT / "sim" / "scenarios" / "paper" / f"{name}.toml")
    sim = Simulation(scenario)
    x, y, heading_deg = scenario.robot.start
    builder = MapBuilder(MapBuilderConfig(start_pose=(x, y, math.radians(heading_deg))))
    owners: dict[int, tuple[str | None, ...]] = {}
    hits: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    while not sim.done:
        s = sim.step()
        owners[s.seq] = s.beam_owner
        scan = ScanData(s.ranges_px, s.bearings_rad, s.cone_rad, s.max_range_px,
                        s.sensor_radius_px)
        pose, points = builder.update(s.seq, s.d_forward_px, s.d_theta_rad, scan)
        if s.seq < 5:
            continue
        dynamic = {o.id: o.dynamic for o in s.objects}
        for r in analyse(points, pose):
            ids = [str(owners[int(points[i, 2])][int(points[i, 3])]) for i in r.stats.indices]
            owner = max(set(ids), key=ids.count)
            hits[owner][0] += (r.label == "dynamic") == dynamic.get(owner, False)
            hits[owner][1] += 1
    return {k: v[0] / v[1] for k, v in hits.items()}


@pytest.fixture(scope="module")
def results() -> dict[tuple[str, str], dict[str, float]]:
    out = {}
    for name in ("fig23", "fig25"):
        for method, fn in (("cba1", cba1_analyse), ("cba2", cba2_analyse)):
            out[(name, method)] = _accuracy(name, fn)
    return out


@pytest.mark.parametrize("method", ["cba1", "cba2"])
def test_fig23_walls_static_and_the_edge_moving_across_itself_dynamic(
    results: dict[tuple[str, str], dict[str, float]], method: str
) -> None:
    acc = results[("fig23", method)]
    assert acc["5"] >= 0.9  # right wall (Table II: 0.10)
    assert acc["1"] >= 0.8  # left wall (Table II: 0.18)
    assert acc["4"] >= 0.7  # moving across its edge (Table II: 0.39)


@pytest.mark.parametrize("method", ["cba1", "cba2"])
def test_fig25_dynamic_objects_found(
    results: dict[tuple[str, str], dict[str, float]], method: str
) -> None:
    acc = results[("fig25", method)]
    assert acc["2"] >= 0.85  # box moving away ahead
    assert acc["4"] >= 0.7  # bar on the right moving left
    assert acc["3"] >= 0.75  # long slanted static wall
