"""Per-sample cost of the spine's cores: the map builder's update and the feature extractor.

The same scenes as the method figures (``bench.compute``), re-sensed for the laser fan; each
sample's ``MapBuilder.update`` and ``extract_features`` are timed with ``perf_counter``, in
exactly the order the in-process runner calls them.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from typing import Any

from bench.compute import percentiles, with_sensor
from services.convert import sample_to_scan_data, scenario_start_pose, window_points_xy
from services.features.core import extract_features
from services.odometry.core import MapBuilder, MapBuilderConfig
from sim.scenario import Scenario
from sim.simulation import Simulation


def spine_timings(
    scenes: Sequence[Scenario], beams: int | None, max_samples: int | None = None
) -> dict[str, list[float]]:
    """Every sample's ``map_builder`` and ``features`` time in ms over `scenes`."""
    out: dict[str, list[float]] = {"map_builder": [], "features": []}
    for scene in scenes:
        scene = with_sensor(scene, beams)
        if max_samples is not None and scene.samples > max_samples:
            scene = dataclasses.replace(scene, samples=max_samples)
        sim = Simulation(scene)
        mapper = MapBuilder(MapBuilderConfig(start_pose=scenario_start_pose(scene)))
        while not sim.done:
            sample = sim.step()
            scan = sample_to_scan_data(sample)
            t0 = time.perf_counter()
            _pose, window = mapper.update(sample.seq, sample.d_forward_px, sample.d_theta_rad, scan)
            t1 = time.perf_counter()
            extract_features(scan, window_points_xy(window, sample.seq, len(scan.ranges_px)))
            t2 = time.perf_counter()
            out["map_builder"].append((t1 - t0) * 1000.0)
            out["features"].append((t2 - t1) * 1000.0)
    return out


def spine_section(
    scenes: Sequence[Scenario], *, max_samples: int | None = None
) -> dict[str, Any]:
    """The ``spine`` part of ``dynobs bench``: map builder and feature extractor percentiles."""
    section: dict[str, Any] = {}
    for label, beams in (("sonar24", None), ("laser360", 360)):
        timings = spine_timings(scenes, beams, max_samples)
        section[label] = {stage: percentiles(t) for stage, t in timings.items()}
    return section
