"""protocol messages <-> services.types: the only module that knows both shapes.

Floats cross msgpack as float64 and arrays are copied as float64, so a core fed through
these conversions sees the same numbers as the in-process runner (architecture.md).
"""

from __future__ import annotations

import math
from collections.abc import Collection, Iterable, Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from protocol import (
    Feature,
    Features,
    GroundTruth,
    Message,
    ObjectReport,
    Odometry,
    Pose,
    ReportedObject,
    Scan,
    Track,
    TruthObject,
)
from services.types import Detection, Observation, PoseEstimate, ScanData, Segment
from sim import scoring

if TYPE_CHECKING:
    from services.fusion.core import FusedTrack
    from sim.scenario import Scenario
    from sim.simulation import SimSample


def _p2(p: Any) -> tuple[float, float]:
    return (float(p[0]), float(p[1]))


# ---------------------------------------------------------------------------- scan


def scan_to_data(msg: Scan) -> ScanData:
    return ScanData(
        ranges_px=np.asarray(msg.ranges, dtype=np.float64),
        bearings_rad=np.asarray(msg.bearings_rad, dtype=np.float64),
        cone_rad=float(msg.cone_rad),
        max_range_px=float(msg.max_range),
        sensor_radius_px=float(msg.sensor_radius),
    )


def data_to_scan(scan: ScanData, robot: str, seq: int, stamp: float) -> Scan:
    return Scan(
        robot=robot,
        seq=seq,
        stamp=stamp,
        ranges=np.asarray(scan.ranges_px, dtype=np.float64),
        bearings_rad=np.asarray(scan.bearings_rad, dtype=np.float64),
        cone_rad=float(scan.cone_rad),
        max_range=float(scan.max_range_px),
        sensor_radius=float(scan.sensor_radius_px),
    )


EMPTY_SCAN = ScanData(
    ranges_px=np.zeros(0),
    bearings_rad=np.zeros(0),
    cone_rad=0.0,
    max_range_px=0.0,
    sensor_radius_px=0.0,
)
"""A scan with no beams, for an Observation of a classifier that does not read the scan."""

NO_POSE = PoseEstimate(x=math.nan, y=math.nan, theta_rad=math.nan, v=math.nan, omega_rad=math.nan)
"""The pose of an Observation for a classifier that does not read it: NaN, so it fails loudly."""


# ---------------------------------------------------------------------------- pose


def pose_to_estimate(msg: Pose) -> PoseEstimate:
    return PoseEstimate(
        x=msg.x, y=msg.y, theta_rad=msg.theta_rad, v=msg.speed, omega_rad=msg.omega_rad
    )


def estimate_to_pose(pose: PoseEstimate, robot: str, seq: int, stamp: float) -> Pose:
    return Pose(
        robot=robot,
        seq=seq,
        stamp=stamp,
        x=float(pose.x),
        y=float(pose.y),
        theta_rad=float(pose.theta_rad),
        speed=float(pose.v),
        omega_rad=float(pose.omega_rad),
    )


# ---------------------------------------------------------------------------- points


def window_points_xy(window: np.ndarray, seq: int, beam_count: int) -> np.ndarray:
    """This sample's (B, 2) world points from the window rows ``[x, y, t, beam]`` with
    ``t == seq``; NaN rows for beams without an echo (the layout project_scan returns)."""
    out = np.full((beam_count, 2), np.nan)
    rows = np.asarray(window, dtype=np.float64).reshape(-1, 4)
    rows = rows[rows[:, 2] == seq]
    if rows.size:
        beams = rows[:, 3].astype(np.int64)
        if beams.min() < 0 or beams.max() >= beam_count:
            raise ValueError(
                f"window: beam index out of range 0..{beam_count - 1} at t={seq}"
            )
        out[beams] = rows[:, :2]
    return out


# ---------------------------------------------------------------------------- features


def feature_to_segment(f: Feature) -> Segment:
    return Segment(
        center=_p2(f.center),
        endpoints=(_p2(f.endpoints[0]), _p2(f.endpoints[1])),
        slope=float(f.slope),
        intercept=float(f.intercept),
        beams=tuple(int(b) for b in f.beams),
    )


def segment_to_feature(s: Segment) -> Feature:
    slope = float(s.slope)
    # Receivers reject NaN; failing here names the producer instead of every consumer.
    if math.isnan(slope):
        raise ValueError("segment slope is NaN")
    return Feature(
        center=_p2(s.center),
        endpoints=(_p2(s.endpoints[0]), _p2(s.endpoints[1])),
        slope=slope,
        intercept=float(s.intercept),
        beams=tuple(int(b) for b in s.beams),
    )


def segments_to_features(
    segments: Iterable[Segment], robot: str, seq: int, stamp: float
) -> Features:
    return Features(
        robot=robot,
        seq=seq,
        stamp=stamp,
        objects=tuple(segment_to_feature(s) for s in segments),
    )


def features_to_segments(msg: Features) -> tuple[Segment, ...]:
    return tuple(feature_to_segment(f) for f in msg.objects)


def segments_centers(segments: Iterable[Segment | Feature]) -> tuple[tuple[float, float], ...]:
    """The centres of a sample's segments (or of a ``Features`` message's objects), as
    float pairs: what scoring's reference rows read (design §7), the same on both paths."""
    return tuple(_p2(s.center) for s in segments)


# ---------------------------------------------------------------------------- detections


def detection_to_reported(d: Detection) -> ReportedObject:
    return ReportedObject(
        center=_p2(d.center),
        label=d.label,
        confidence=float(d.confidence),
        endpoints=(_p2(d.endpoints[0]), _p2(d.endpoints[1])) if d.endpoints else None,
        beams=tuple(int(b) for b in d.beams) if d.beams is not None else None,
        track=int(d.track) if d.track is not None else None,
        velocity=_p2(d.velocity) if d.velocity is not None else None,
    )


def reported_to_detection(o: ReportedObject) -> Detection:
    return Detection(
        center=_p2(o.center),
        label=o.label,
        confidence=float(o.confidence),
        endpoints=(_p2(o.endpoints[0]), _p2(o.endpoints[1])) if o.endpoints else None,
        beams=tuple(o.beams) if o.beams is not None else None,
        track=o.track,
        velocity=_p2(o.velocity) if o.velocity is not None else None,
    )


def detections_to_report(
    detections: Iterable[Detection],
    method: str,
    robot: str,
    seq: int,
    stamp: float,
    compute_ms: float,
) -> ObjectReport:
    return ObjectReport(
        robot=robot,
        seq=seq,
        stamp=stamp,
        method=method,
        objects=tuple(detection_to_reported(d) for d in detections),
        compute_ms=float(compute_ms),
    )


def track_to_detection(track: Track | FusedTrack) -> Detection:
    """A fused track as a report: its position, label, confidence, id and velocity (every
    track, whatever its state). The same for a ``protocol.Track`` off the wire and fusion's own
    ``FusedTrack``, so the recorder and the in-process runner score fusion alike."""
    return Detection(
        center=_p2(track.position),
        label=track.label,
        confidence=float(track.confidence),
        track=int(track.id),
        velocity=_p2(track.velocity),
    )


# ---------------------------------------------------------------------------- observations


_INPUT_OF_MESSAGE: dict[str, Any] = {
    "scan": scan_to_data,
    "pose": pose_to_estimate,
    "points": lambda msg: msg.points,
    "features": features_to_segments,
}
"""Classifier input name -> its core value from the decoded message of its key."""


def input_values(parts: Mapping[str, Message]) -> dict[str, Any]:
    """The core values of a classifier's decoded input messages, by input name (``scan``,
    ``pose``, ``points``, ``features``), as :func:`observation` takes them."""
    return {name: _INPUT_OF_MESSAGE[name](msg) for name, msg in parts.items()}


def observation(seq: int, inputs: Collection[str], values: Mapping[str, Any]) -> Observation:
    """The Observation a classifier reading `inputs` gets at sample `seq`.

    `values` maps input names to core values: ``scan`` a ScanData, ``pose`` a PoseEstimate,
    ``points`` the ``(N, 4)`` window, ``features`` the segments. An input not in `inputs` is
    left out even when `values` has it (``EMPTY_SCAN``, ``NO_POSE``, no points, no segments),
    so a method reading what it did not declare fails the same way everywhere. The classifier
    node and the in-process runner both build their observations here.
    """
    return Observation(
        seq=seq,
        scan=values["scan"] if "scan" in inputs else EMPTY_SCAN,
        pose=values["pose"] if "pose" in inputs else NO_POSE,
        points=values["points"] if "points" in inputs else np.zeros((0, 4)),
        segments=tuple(values["features"]) if "features" in inputs else (),
    )


# ---------------------------------------------------------------------------- simulator


def sample_to_scan_data(sample: SimSample) -> ScanData:
    """The scan part of a simulator sample, as the cores take it (and as the simulator node
    publishes it: :func:`sample_to_scan` goes through this)."""
    return ScanData(
        ranges_px=np.asarray(sample.ranges_px, dtype=np.float64),
        bearings_rad=np.asarray(sample.bearings_rad, dtype=np.float64),
        cone_rad=float(sample.cone_rad),
        max_range_px=float(sample.max_range_px),
        sensor_radius_px=float(sample.sensor_radius_px),
    )


def sample_to_scan(sample: SimSample, robot: str, stamp: float) -> Scan:
    return data_to_scan(sample_to_scan_data(sample), robot, int(sample.seq), stamp)


def scenario_start_pose(scenario: Scenario) -> tuple[float, float, float]:
    """The scenario's ``[robot] start`` as (x px, y px, theta_rad): the map builder starts
    there (degrees in the file)."""
    x, y, heading_deg = scenario.robot.start
    return (float(x), float(y), math.radians(float(heading_deg)))


def sample_to_odometry(sample: SimSample, robot: str, stamp: float) -> Odometry:
    return Odometry(
        robot=robot,
        seq=int(sample.seq),
        stamp=stamp,
        d_forward=float(sample.d_forward_px),
        d_theta_rad=float(sample.d_theta_rad),
    )


def _truth_object(obj: Any) -> TruthObject:
    polygon = getattr(obj, "polygon", None)
    circle = getattr(obj, "circle", None)
    return TruthObject(
        id=str(obj.id),
        dynamic=bool(obj.dynamic),
        velocity=_p2(obj.velocity),
        polygon=tuple(_p2(p) for p in polygon) if polygon is not None else None,
        circle=(float(circle[0]), float(circle[1]), float(circle[2]))
        if circle is not None
        else None,
    )


def sample_to_truth(sample: SimSample, robot: str, stamp: float) -> GroundTruth:
    x, y, th = sample.robot_pose
    return GroundTruth(
        robot=robot,
        seq=int(sample.seq),
        stamp=stamp,
        objects=tuple(_truth_object(o) for o in sample.objects),
        beam_owner=tuple(None if o is None else str(o) for o in sample.beam_owner),
        robot_pose=(float(x), float(y), float(th)),
        robot_velocity=(float(sample.robot_velocity[0]), float(sample.robot_velocity[1])),
    )


# ---------------------------------------------------------------------------- scoring


def truth_frame(truth: GroundTruth | SimSample) -> scoring.TruthFrame:
    """Ground truth in scoring's terms, with the true turn rate (not odometry).

    The same for a ``GroundTruth`` message off the wire and the simulator's own sample (both
    have ``seq``, ``objects``, ``beam_owner`` and ``robot_velocity``), so the recorder and the
    in-process runner score against identical frames.
    """
    objects = [
        scoring.TruthObject(
            id=o.id,
            dynamic=bool(o.dynamic),
            polygon=tuple(_p2(p) for p in o.polygon) if o.polygon is not None else None,
            circle=(float(o.circle[0]), float(o.circle[1]), float(o.circle[2]))
            if o.circle is not None
            else None,
            velocity=_p2(o.velocity),
        )
        for o in truth.objects
    ]
    return scoring.TruthFrame.from_beam_owner(
        truth.seq, objects, truth.beam_owner, float(truth.robot_velocity[1])
    )
