"""The service graph's cores wired in one process, in the graph's order (design §1, §2).

Per sample, exactly what the nodes do over Zenoh:

1. the simulator steps (``Simulation.step``) and publishes scan, odometry and ground truth;
2. the odometry/map builder integrates the odometry and projects the scan
   (``MapBuilder.update``) into a pose and the point window of the last W samples;
3. the feature extractor runs on the window rows of *this* sample (``t == seq``), placed back
   on their beams as the ``(B, 2)`` array ``extract_features`` expects (NaN = no echo); the
   segments' centres are kept for the reference rows of scoring (``all-dynamic``, ``oracle``,
   design §7), as the recorder keeps those of ``features/objects``;
4. every classifier gets ``classify(Observation(...))`` and its time is measured;
5. fusion (optional) votes across this sample's reports and tracks them, fed the estimated
   turn rate (``pose.omega_rad``; fusion never sees ground truth). Its tracks are recorded as
   method ``"fused"``: each published track (tentative, confirmed or coasting alike, as the
   ``perception/fused/tracks`` message carries them all) becomes a Detection at its position
   with its label and ``track`` id, so it is scored exactly like a classifier's report.

6. the avoidance controller (optional: the closed loop) plans the next step's command from this
   sample's pose, segments and fused tracks, as the controller node does with the same seq's
   ``map/pose``, ``features/objects`` and ``perception/fused/tracks``; the simulator applies it
   on its next step. Without a controller the scenario's own motion (script or straight
   pursuit) moves the robot: the open loop.

Every conversion on the way is the nodes' own, from :mod:`services.convert`: the scan of a
sample (``sample_to_scan_data``, what the simulator node publishes), this sample's points
(``window_points_xy``, as the feature node), the observation (``observation``, as the
classifier node), the truth frame (``truth_frame``) and the fused tracks as reports
(``track_to_detection``, as the recorder); so the two paths are equal by construction, up to
the codec's float64 round trip.

:func:`avoidance_controller` builds the controller of a goal-driven scenario.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from deploy.results import FUSED, RunResult
from services.classifiers.base import Classifier, classify_within_budget
from services.controller.core import DynamicHold, config_for_robot, plan
from services.convert import (
    observation,
    sample_to_scan_data,
    scenario_start_pose,
    segments_centers,
    track_to_detection,
    truth_frame,
    window_points_xy,
)
from services.features.core import extract_features
from services.fusion.core import FusedTrack, Fusion
from services.odometry.core import MapBuilder, MapBuilderConfig
from services.types import Detection, PoseEstimate, Segment
from sim.scenario import Scenario
from sim.scoring import TruthFrame
from sim.simulation import Simulation

Command = tuple[float, float]
"""(v px/sample, omega rad/sample) for the next simulation step."""

Controller = Callable[[PoseEstimate, Sequence[Segment], Sequence[FusedTrack]], Command | None]
"""The closed loop's seam: this sample's estimated pose, feature segments and fused tracks (no
ground truth) -> the command for the next step, or None for the scenario's own motion."""


def avoidance_controller(
    scenario: Scenario, *, treat_all_static: bool = False,
    overrides: Mapping[str, Any] | None = None,
) -> Controller:
    """The avoidance controller of a goal-driven `scenario` (ValueError for a scripted one);
    `overrides` replace fields of its ``ControllerConfig`` (``dynobs fit controller-settings``)."""
    goal = scenario.robot.goal
    if goal is None:
        raise ValueError(f"scenario {scenario.name!r} is scripted: there is no goal to drive to")
    config = config_for_robot(scenario.robot, treat_all_static=treat_all_static)
    if overrides:
        config = dataclasses.replace(config, **overrides)
    target = (float(goal[0]), float(goal[1]))
    hold = DynamicHold(config.dynamic_hold_samples)
    samples = itertools.count()

    def control(
        pose: PoseEstimate, segments: Sequence[Segment], tracks: Sequence[FusedTrack]
    ) -> Command:
        cmd = plan(pose, target, segments, hold.obstacles(next(samples), tracks), config)
        return (cmd.speed, cmd.omega_rad)

    return control


def _classify_and_fuse(
    seq: int,
    values: Mapping[str, Any],
    methods: Sequence[Classifier],
    fusion: Fusion | None,
    detections: dict[str, list[tuple[Detection, ...]]],
    compute_ms: dict[str, list[float]],
) -> list[FusedTrack]:
    """One sample of :func:`run_scenario`: every method classifies its observation of
    `values`, then `fusion` (if any) fuses their reports; each one's detections and compute
    time are appended to `detections` / `compute_ms`. Returns the fused tracks."""
    this_sample: dict[str, tuple[Detection, ...]] = {}
    for method in methods:
        obs = observation(seq, method.inputs, values)
        started = time.perf_counter()
        found = tuple(classify_within_budget(method, obs) or ())  # None: over budget
        compute_ms[method.name].append((time.perf_counter() - started) * 1000.0)
        detections[method.name].append(found)
        this_sample[method.name] = found
    if fusion is None:
        return []
    started = time.perf_counter()
    tracks = fusion.update(this_sample, values["pose"].omega_rad, scan=values["scan"],
                           pose=values["pose"])
    compute_ms[FUSED].append((time.perf_counter() - started) * 1000.0)
    detections[FUSED].append(tuple(track_to_detection(t) for t in tracks))
    return tracks


def run_scenario(
    scenario: Scenario,
    methods: Sequence[Classifier],
    *,
    progress: Callable[[int, int], None] | None = None,
    controller: Controller | None = None,
    map_config: MapBuilderConfig | None = None,
    fusion: Fusion | None = None,
) -> RunResult:
    """Run `scenario` through simulator, map builder, feature extractor and `methods`.

    `methods` are fresh or reusable classifier instances (each is ``reset()`` first); their
    ``name`` keys the result, so names must be unique. `progress(done, total)` is called after
    every sample. `map_config` defaults to the map builder's paper defaults with the scenario's
    start pose. With `fusion` (reset first), its tracks are recorded as method ``"fused"``
    after the classifiers.
    """
    classifier_names = [m.name for m in methods]
    names = [*classifier_names, FUSED] if fusion is not None else classifier_names
    if len(set(names)) != len(names):
        raise ValueError(f"methods: names must be unique, got {names}")
    for m in methods:
        m.reset()
    if fusion is not None:
        fusion.reset()
    sim = Simulation(scenario)
    if map_config is None:
        map_config = MapBuilderConfig(start_pose=scenario_start_pose(scenario))
    mapper = MapBuilder(map_config)

    frames: list[TruthFrame] = []
    segment_centers: list[tuple[tuple[float, float], ...]] = []
    detections: dict[str, list[tuple[Detection, ...]]] = {n: [] for n in names}
    compute_ms: dict[str, list[float]] = {n: [] for n in names}
    collisions = 0
    min_clearance_px = math.inf
    command: Command | None = None
    while not sim.done:
        sample = sim.step(command)
        frames.append(truth_frame(sample))
        collisions = int(sample.collisions)
        min_clearance_px = min(min_clearance_px, float(sample.clearance_px))

        scan = sample_to_scan_data(sample)
        pose, window = mapper.update(sample.seq, sample.d_forward_px, sample.d_theta_rad, scan)
        points_xy = window_points_xy(window, sample.seq, scan.ranges_px.shape[0])
        segments = extract_features(scan, points_xy)
        segment_centers.append(segments_centers(segments))

        values = {"scan": scan, "pose": pose, "points": window, "features": segments}
        tracks = _classify_and_fuse(sample.seq, values, methods, fusion, detections, compute_ms)
        command = controller(pose, segments, tracks) if controller is not None else None
        if progress is not None:
            progress(sim.sample, scenario.samples)

    return RunResult(
        scenario=scenario.name,
        methods=tuple(names),
        frames=tuple(frames),
        detections={n: tuple(v) for n, v in detections.items()},
        compute_ms={n: tuple(v) for n, v in compute_ms.items()},
        collisions=collisions,
        min_clearance_px=min_clearance_px,
        segment_centers=tuple(segment_centers),
    )
