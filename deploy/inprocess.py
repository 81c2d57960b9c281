"""The service graph's cores wired in one process, in the graph's order (DESIGN §1, §2).

Per sample, exactly what the nodes do over Zenoh:

1. the simulator steps (``Simulation.step``) and publishes scan, odometry and ground truth;
2. the odometry/map builder integrates the odometry and projects the scan
   (``MapBuilder.update``) into a pose and the point window of the last W samples;
3. the feature extractor runs on the window rows of *this* sample (``t == seq``), placed back
   on their beams as the ``(B, 2)`` array ``extract_features`` expects (NaN = no echo);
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

:func:`avoidance_controller` builds the controller of a goal-driven scenario.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence

import numpy as np

from deploy.results import FUSED, RunResult
from services.classifiers.base import Classifier
from services.controller.core import ObstacleTrack, config_for_robot, plan
from services.convert import EMPTY_SCAN, NO_POSE
from services.features.core import extract_features
from services.fusion.core import FusedTrack, Fusion
from services.odometry.core import MapBuilder, MapBuilderConfig
from services.types import Detection, Observation, PoseEstimate, ScanData, Segment
from sim.scenario import Scenario
from sim.scoring import TruthFrame, TruthObject
from sim.simulation import SimSample, Simulation

Command = tuple[float, float]
"""(v px/sample, omega rad/sample) for the next simulation step."""

Controller = Callable[[PoseEstimate, Sequence[Segment], Sequence[FusedTrack]], Command | None]
"""The closed loop's seam: this sample's estimated pose, feature segments and fused tracks (no
ground truth) -> the command for the next step, or None for the scenario's own motion."""


def avoidance_controller(scenario: Scenario, *, treat_all_static: bool = False) -> Controller:
    """The avoidance controller of a goal-driven `scenario` (ValueError for a scripted one)."""
    goal = scenario.robot.goal
    if goal is None:
        raise ValueError(f"scenario {scenario.name!r} is scripted: there is no goal to drive to")
    config = config_for_robot(scenario.robot, treat_all_static=treat_all_static)
    target = (float(goal[0]), float(goal[1]))

    def control(
        pose: PoseEstimate, segments: Sequence[Segment], tracks: Sequence[FusedTrack]
    ) -> Command:
        obstacles = [
            ObstacleTrack(position=t.position, velocity=t.velocity, dynamic=t.label == "dynamic")
            for t in tracks
        ]
        cmd = plan(pose, target, segments, obstacles, config)
        return (cmd.speed, cmd.omega_rad)

    return control


def scan_data(sample: SimSample) -> ScanData:
    """The scan part of a simulator sample, as the cores take it."""
    return ScanData(
        ranges_px=np.asarray(sample.ranges_px, dtype=float),
        bearings_rad=np.asarray(sample.bearings_rad, dtype=float),
        cone_rad=float(sample.cone_rad),
        max_range_px=float(sample.max_range_px),
        sensor_radius_px=float(sample.sensor_radius_px),
    )


def truth_frame(sample: SimSample) -> TruthFrame:
    """The ground truth of a simulator sample in scoring's terms (true omega, not odometry)."""
    objects = []
    for state in sample.objects:
        polygon = None
        if state.polygon is not None:
            polygon = tuple((float(x), float(y)) for x, y in state.polygon)
        circle = None
        if state.circle is not None:
            cx, cy, r = state.circle
            circle = (float(cx), float(cy), float(r))
        objects.append(
            TruthObject(id=state.id, dynamic=bool(state.dynamic), polygon=polygon, circle=circle)
        )
    return TruthFrame.from_beam_owner(
        sample.seq, objects, sample.beam_owner, float(sample.robot_velocity[1])
    )


def points_of_sample(window: np.ndarray, seq: int, beam_count: int) -> np.ndarray:
    """The ``(B, 2)`` world points of sample `seq` from the window rows ``[x, y, t, beam]``.

    Beams without an echo this sample are NaN rows: exactly what ``project_scan`` would give,
    rebuilt from what the map builder publishes, as the feature extractor node must do.
    """
    points_xy = np.full((beam_count, 2), np.nan)
    rows = window[window[:, 2] == seq] if window.size else window.reshape(0, 4)
    beams = rows[:, 3].astype(int)
    if np.any((beams < 0) | (beams >= beam_count)):
        raise ValueError(f"window: beam index outside 0..{beam_count - 1} at sample {seq}")
    points_xy[beams] = rows[:, :2]
    return points_xy


def observation_for(
    classifier: Classifier,
    seq: int,
    scan: ScanData,
    pose: PoseEstimate,
    window: np.ndarray,
    segments: Sequence[Segment],
) -> Observation:
    """The observation the classifier node assembles: only the inputs the method subscribes to.

    An input not in ``classifier.inputs`` is left as the node leaves it (``EMPTY_SCAN``,
    ``NO_POSE``, no points, no segments), so a method that reads an input it did not declare
    behaves here as it would over Zenoh instead of silently working in-process only.
    """
    return Observation(
        seq=seq,
        scan=scan if "scan" in classifier.inputs else EMPTY_SCAN,
        pose=pose if "pose" in classifier.inputs else NO_POSE,
        points=window if "points" in classifier.inputs else np.zeros((0, 4)),
        segments=tuple(segments) if "features" in classifier.inputs else (),
    )


def track_detection(track: FusedTrack) -> Detection:
    """A fused track as a report: its position, label, confidence and id."""
    return Detection(
        center=(float(track.position[0]), float(track.position[1])),
        label=track.label,
        confidence=float(track.confidence),
        track=int(track.id),
    )


def start_pose(scenario: Scenario) -> tuple[float, float, float]:
    """The scenario's start pose as (x px, y px, theta_rad); the map builder starts there."""
    x, y, heading_deg = scenario.robot.start
    return (float(x), float(y), math.radians(heading_deg))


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
        map_config = MapBuilderConfig(start_pose=start_pose(scenario))
    mapper = MapBuilder(map_config)

    frames: list[TruthFrame] = []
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

        scan = scan_data(sample)
        pose, window = mapper.update(sample.seq, sample.d_forward_px, sample.d_theta_rad, scan)
        points_xy = points_of_sample(window, sample.seq, scan.ranges_px.shape[0])
        segments = extract_features(scan, points_xy)

        this_sample: dict[str, tuple[Detection, ...]] = {}
        for method in methods:
            obs = observation_for(method, sample.seq, scan, pose, window, segments)
            started = time.perf_counter()
            found = tuple(method.classify(obs))
            compute_ms[method.name].append((time.perf_counter() - started) * 1000.0)
            detections[method.name].append(found)
            this_sample[method.name] = found
        tracks: list[FusedTrack] = []
        if fusion is not None:
            started = time.perf_counter()
            tracks = fusion.update(dict(this_sample), pose.omega_rad)
            compute_ms[FUSED].append((time.perf_counter() - started) * 1000.0)
            fused = tuple(track_detection(t) for t in tracks)
            detections[FUSED].append(fused)
            this_sample[FUSED] = fused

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
    )
