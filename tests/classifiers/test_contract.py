"""One contract every registered classifier keeps, whatever its method (design §9.7)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from services.classifiers import registry
from services.classifiers.base import Classifier
from services.types import Detection, Observation, PoseEstimate, ScanData

ROOT = Path(__file__).resolve().parents[2]
VALID_INPUTS = {"scan", "pose", "points", "features"}


def _observations(samples: int = 25) -> list[Observation]:
    """A real run: the simulator on a paper scene through the map builder and the extractor."""
    from services.features.core import extract_features
    from services.odometry.core import MapBuilder, MapBuilderConfig
    from sim.scenario import load_scenario
    from sim.simulation import Simulation

    scenario = load_scenario(ROOT / "sim" / "scenarios" / "paper" / "fig18.toml")
    sim = Simulation(scenario)
    x, y, heading_deg = scenario.robot.start
    builder = MapBuilder(MapBuilderConfig(start_pose=(x, y, math.radians(heading_deg))))
    out = []
    while not sim.done and len(out) < samples:
        s = sim.step()
        scan = ScanData(s.ranges_px, s.bearings_rad, s.cone_rad, s.max_range_px, s.sensor_radius_px)
        pose, points = builder.update(s.seq, s.d_forward_px, s.d_theta_rad, scan)
        now = points[points[:, 2] == s.seq]
        xy = np.full((len(scan.ranges_px), 2), np.nan)
        xy[now[:, 3].astype(int)] = now[:, :2]
        segments = tuple(extract_features(scan, xy))
        out.append(Observation(s.seq, scan, pose, points, segments))
    return out


@pytest.fixture(scope="module")
def observations() -> list[Observation]:
    return _observations()


def _empty(seq: int) -> Observation:
    scan = ScanData(
        np.full(24, np.inf),
        np.radians((np.arange(24) - 11) * 15.0),
        math.radians(10),
        100.0,
        5.0,
    )
    return Observation(seq, scan, PoseEstimate(0.0, 0.0, 0.0))


@pytest.mark.parametrize("name", registry.available())
def test_classifier_contract(name: str, observations: list[Observation]) -> None:
    cls = registry.load(name)
    assert cls.name == name
    assert cls.inputs and set(cls.inputs) <= VALID_INPUTS
    a, b = registry.create(name), registry.create(name)
    assert isinstance(a, Classifier)
    runs: list[list[list[Detection]]] = [[], []]
    for obs in observations:
        for clf, run in zip((a, b), runs, strict=True):
            dets = clf.classify(obs)
            assert isinstance(dets, list)
            for d in dets:
                assert isinstance(d, Detection)
                assert d.label in ("dynamic", "static")
                assert 0.0 <= d.confidence <= 1.0
                assert all(math.isfinite(c) for c in d.center)
                if not cls.reports_static:
                    assert d.label == "dynamic"
            run.append(dets)
    assert runs[0] == runs[1], "same input, same output"
    a.reset()
    assert a.classify(observations[0]) == registry.create(name).classify(observations[0])


@pytest.mark.parametrize("name", registry.available())
def test_classifier_survives_an_empty_scan(name: str) -> None:
    clf = registry.create(name)
    for t in range(3):
        assert clf.classify(_empty(t)) == []
