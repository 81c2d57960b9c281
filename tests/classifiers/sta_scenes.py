"""Run a paper scenario through the simulator, map builder and STA (helpers for STA tests)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.classifiers.sta import StaClassifier
from services.odometry.core import MapBuilder, MapBuilderConfig
from services.types import Detection, Observation, ScanData
from sim.scenario import Scenario, load_scenario
from sim.simulation import SimSample, Simulation

PAPER = Path(__file__).resolve().parents[2] / "sim" / "scenarios" / "paper"


@dataclass
class Frame:
    sample: SimSample
    detections: list[Detection]
    dynamic_sensors: np.ndarray


def run_scenario(scenario: Scenario | str, classifier: StaClassifier | None = None) -> list[Frame]:
    sc = load_scenario(PAPER / f"{scenario}.toml") if isinstance(scenario, str) else scenario
    sim = Simulation(sc)
    x, y, heading = sc.robot.start
    builder = MapBuilder(MapBuilderConfig(start_pose=(x, y, math.radians(heading))))
    sta = classifier or StaClassifier()
    frames = []
    while not sim.done:
        s = sim.step()
        scan = ScanData(s.ranges_px, s.bearings_rad, s.cone_rad, s.max_range_px,
                        s.sensor_radius_px)
        pose, points = builder.update(s.seq, s.d_forward_px, s.d_theta_rad, scan)
        dets = sta.classify(Observation(seq=s.seq, scan=scan, pose=pose, points=points))
        frames.append(Frame(s, dets, np.flatnonzero(sta.last_dynamic)))
    return frames
