"""``kf``: the modern baseline — segments, gated Hungarian association, a CV Kalman filter each.

This is how today's 2D-laser stacks decide what moves (e.g. tysik/obstacle_detector,
robotics-upo/dynamic_obstacle_detector), not a method of the paper. Every sample:

1. the feature extractor's segments (world frame) are the measurements, one centre each;
2. tracks predict one sample ahead and take their segments by gated Hungarian assignment on
   the Mahalanobis distance (chi-square gate, 2 dof);
3. an object is *dynamic* when the lower confidence bound of its filtered speed,
   ``|v| - z * sigma_|v|``, exceeds ``speed_threshold`` px/sample, after at least
   ``min_hits`` updates (a new track's velocity is unknown).

Unmatched segments start tracks; tracks unseen for ``max_misses`` samples are dropped. Each
report carries its track's id and filtered velocity (px/sample), which the tracking metrics
score (design §7).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from services import scipy_parts, tracking
from services.classifiers.base import Classifier, Input
from services.types import Detection, Label, Observation


@dataclass(frozen=True)
class KfConfig:
    """Baseline parameters (not from the paper: typical values of laser obstacle trackers)."""

    speed_threshold: float = 1.0
    """px/sample; the paper's slowest dynamic objects move 3 px/sample (§2.1)."""
    confidence_z: float = 2.0
    """Standard deviations below the speed estimate for its lower bound (~97.7 %)."""
    accel_std: float = 0.5
    """Process noise, px/sample²."""
    measurement_std_px: float = 2.0
    """Std of a segment centre."""
    initial_speed_std: float = 5.0
    gate_chi2: float = 13.8
    """99.9 % gate for 2 dof."""
    min_hits: int = 3
    max_misses: int = 2

    def __post_init__(self) -> None:
        for name in ("speed_threshold", "measurement_std_px", "initial_speed_std", "gate_chi2"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0")
        if self.confidence_z < 0 or self.accel_std < 0:
            raise ValueError("confidence_z and accel_std: must be >= 0")
        if self.min_hits < 1 or self.max_misses < 0:
            raise ValueError("min_hits: must be >= 1; max_misses: must be >= 0")


@dataclass
class _Track:
    id: int
    x: np.ndarray
    P: np.ndarray
    hits: int = 1
    misses: int = 0


def speed_lower_bound(x: np.ndarray, P: np.ndarray, z: float) -> float:
    """``|v| - z * sigma`` with sigma the std of |v| by first-order propagation."""
    v = x[2:]
    speed = float(np.hypot(*v))
    if speed < 1e-9:
        return -z * float(np.sqrt(max(P[2, 2], P[3, 3])))
    u = v / speed
    sigma = float(np.sqrt(max(u @ P[2:, 2:] @ u, 0.0)))
    return speed - z * sigma


class KfClassifier(Classifier):
    """Kalman-filter baseline over feature-extractor segments."""

    name = "kf"
    inputs: ClassVar[frozenset[Input]] = frozenset({"features"})
    tracks: ClassVar[bool] = True

    def __init__(self, config: KfConfig | None = None) -> None:
        self.config = config or KfConfig()
        self.reset()

    def warm_up(self) -> None:
        scipy_parts.warm_up("linear_sum_assignment")

    def reset(self) -> None:
        self._tracks: list[_Track] = []
        self._next_id = 1

    def classify(self, obs: Observation) -> list[Detection]:
        cfg = self.config
        segs = list(obs.segments)
        centers = np.array([s.center for s in segs], dtype=float).reshape(-1, 2)
        for t in self._tracks:
            t.x, t.P = tracking.predict(t.x, t.P, cfg.accel_std)
        cost = np.array(
            [tracking.mahalanobis2(t.x, t.P, centers, cfg.measurement_std_px) for t in self._tracks]
        ).reshape(len(self._tracks), len(segs))
        pairs = tracking.gated_assignment(cost, cfg.gate_chi2)
        track_of_segment: dict[int, _Track] = {}
        for ti, t in enumerate(self._tracks):
            if ti in pairs:
                j = pairs[ti]
                t.x, t.P = tracking.correct(t.x, t.P, centers[j], cfg.measurement_std_px)
                t.hits += 1
                t.misses = 0
                track_of_segment[j] = t
            else:
                t.misses += 1
        self._tracks = [t for t in self._tracks if t.misses <= cfg.max_misses]
        for j in range(len(segs)):
            if j not in track_of_segment:
                x, P = tracking.initial_state(
                    centers[j], cfg.measurement_std_px, cfg.initial_speed_std
                )
                track_of_segment[j] = _Track(self._next_id, x, P)
                self._tracks.append(track_of_segment[j])
                self._next_id += 1

        out: list[Detection] = []
        for j, seg in enumerate(segs):
            track = track_of_segment[j]
            label: Label = "static"
            confidence = 0.5
            if track.hits >= cfg.min_hits:
                lcb = speed_lower_bound(track.x, track.P, cfg.confidence_z)
                margin = (lcb - cfg.speed_threshold) / cfg.speed_threshold
                label = "dynamic" if margin > 0 else "static"
                confidence = 0.5 + 0.5 * float(np.tanh(abs(margin)))
            velocity = (float(track.x[2]), float(track.x[3]))
            out.append(
                Detection(seg.center, label, confidence, seg.endpoints, seg.beams, track.id,
                          velocity)
            )
        return out
