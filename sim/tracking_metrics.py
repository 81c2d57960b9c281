"""Tracking metrics of a tracker's dynamic tracks (design §7): CLEAR-MOT and velocity error.

For a method whose reports carry track ids (``fused``, ``kf``), per run:

- **CLEAR-MOT** (Bernardin & Stiefelhagen 2008) computed by ``motmetrics`` (py-motmetrics):
  per sample the ground truth is the *observed dynamic* objects and the hypotheses are the
  method's ``dynamic`` reports, each under its track id, except those scoring assigned to a
  dynamic object no beam saw (``unsensed``, neither TP nor FP in :mod:`sim.scoring`: they
  are no false alarm, so they are no hypothesis here either). A pair may match when it is
  feasible for scoring (:func:`sim.scoring.feasible_distances`: within the 15 px gate of the
  object's region, no static object strictly nearer); its distance is the report centre's
  distance to the object's region, px, 0 inside. motmetrics does the CLEAR-MOT matching
  itself (it keeps last sample's pairs that are still feasible, then assigns the rest by
  least distance), so a switch is counted when an object's matched track id changes. MOTA =
  1 - (misses + false positives + switches) / objects; MOTP = mean distance of the matched
  pairs (px, lower is better).
- **Velocity RMSE**, px/sample: over the samples' TP pairs of :func:`sim.scoring.assign_dynamic`
  (the same one-to-one pairs that score the detection), the root mean square of
  ``|v_track - v_true|``, for reports that carry a velocity estimate.

Counts are kept raw (:class:`TrackingScore`) so that scores of several runs pool exactly:
the ratios are recomputed from the sums, as :func:`sim.scoring.pool` does.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from sim.scoring import (
    ReportedPoint,
    ScoringConfig,
    TruthFrame,
    assign_dynamic,
    feasible_distances,
)


@dataclass(frozen=True)
class TrackingScore:
    """Raw CLEAR-MOT counts and velocity-error sums of one run (or pooled runs)."""

    objects: int = 0
    """Ground-truth object-samples (observed dynamic objects summed over samples)."""
    matches: int = 0
    """Matched pairs, switches included (motmetrics' ``num_detections``)."""
    misses: int = 0
    false_positives: int = 0
    id_switches: int = 0
    distance_sum_px: float = 0.0
    """Sum of the matched pairs' distances (MOTP's numerator)."""
    velocity_sq_sum: float = 0.0
    """Sum of ``|v_track - v_true|^2`` over TP pairs with a velocity, (px/sample)^2."""
    velocity_pairs: int = 0

    @property
    def mota(self) -> float | None:
        """1 - (misses + FP + switches) / objects; None with no objects (undefined)."""
        if self.objects == 0:
            return None
        return 1.0 - (self.misses + self.false_positives + self.id_switches) / self.objects

    @property
    def motp_px(self) -> float | None:
        """Mean distance of matched pairs, px; None when nothing matched."""
        return self.distance_sum_px / self.matches if self.matches else None

    @property
    def velocity_rmse_px_per_sample(self) -> float | None:
        """RMS velocity error of TP tracks, px/sample; None without any such pair."""
        if self.velocity_pairs == 0:
            return None
        return math.sqrt(self.velocity_sq_sum / self.velocity_pairs)

    def __add__(self, other: TrackingScore) -> TrackingScore:
        return TrackingScore(
            objects=self.objects + other.objects,
            matches=self.matches + other.matches,
            misses=self.misses + other.misses,
            false_positives=self.false_positives + other.false_positives,
            id_switches=self.id_switches + other.id_switches,
            distance_sum_px=self.distance_sum_px + other.distance_sum_px,
            velocity_sq_sum=self.velocity_sq_sum + other.velocity_sq_sum,
            velocity_pairs=self.velocity_pairs + other.velocity_pairs,
        )

    def as_dict(self) -> dict[str, Any]:
        """The ``tracking`` keys of the eval JSON (design §8)."""
        return {
            "mota": self.mota,
            "motp_px": self.motp_px,
            "id_switches": self.id_switches,
            "objects": self.objects,
            "matches": self.matches,
            "misses": self.misses,
            "false_positives": self.false_positives,
            "velocity_rmse_px_per_sample": self.velocity_rmse_px_per_sample,
            "velocity_pairs": self.velocity_pairs,
        }


def pool_tracking(scores: Iterable[TrackingScore]) -> TrackingScore:
    """Pool runs: every count and sum adds up; the ratios follow from the sums."""
    total = TrackingScore()
    for s in scores:
        total = total + s
    return total


def track_run(
    frames: Sequence[TruthFrame],
    reports: Sequence[Sequence[ReportedPoint]],
    config: ScoringConfig | None = None,
) -> TrackingScore:
    """CLEAR-MOT and velocity RMSE of one method's per-sample `reports` (see module doc).

    Every ``dynamic`` report must carry a ``track`` id, unique within its sample
    (ValueError otherwise: the method does not track, or its ids are broken).
    """
    import motmetrics as mm

    config = config if config is not None else ScoringConfig()
    if len(frames) != len(reports):
        raise ValueError(f"reports: {len(reports)} samples of reports for {len(frames)} frames")
    acc = mm.MOTAccumulator(auto_id=False)
    object_index: dict[str, int] = {}
    velocity_sq_sum, velocity_pairs = 0.0, 0
    for frame, sample in zip(frames, reports, strict=True):
        assigned = assign_dynamic(frame, sample, config.match_radius_px)
        by_id = {o.id: o for o in frame.objects}
        hypotheses: list[ReportedPoint] = []
        for i, r in enumerate(sample):
            if r.label != "dynamic":
                continue
            if r.track is None:
                raise ValueError(f"seq {frame.seq}: a dynamic report without a track id")
            oid = assigned.get(i)
            if oid is not None and oid not in frame.observed:
                continue  # unsensed: neither TP nor FP in scoring, no hypothesis here
            hypotheses.append(r)
            if oid is not None and r.velocity is not None:
                true_v = by_id[oid].velocity
                velocity_sq_sum += (r.velocity[0] - true_v[0]) ** 2 + (
                    r.velocity[1] - true_v[1]
                ) ** 2
                velocity_pairs += 1
        ids = [r.track for r in hypotheses]
        if len(set(ids)) != len(ids):
            raise ValueError(f"seq {frame.seq}: track ids must be unique, got {ids}")
        movers = [o for o in frame.objects if o.dynamic and o.id in frame.observed]
        gt = [object_index.setdefault(o.id, len(object_index)) for o in movers]
        distances = feasible_distances(frame, movers, hypotheses, config.match_radius_px)
        acc.update(gt, ids, distances, frameid=frame.seq)
    names = ["num_objects", "num_detections", "num_misses", "num_false_positives",
             "num_switches", "motp"]
    with warnings.catch_warnings():  # motmetrics' pandas calls warn of future deprecations
        warnings.simplefilter("ignore")
        summary = mm.metrics.create().compute(acc, metrics=names, name="run")
    row = {k: summary[k].iloc[0] for k in names}
    matches = int(row["num_detections"])
    motp = float(row["motp"])
    return TrackingScore(
        objects=int(row["num_objects"]),
        matches=matches,
        misses=int(row["num_misses"]),
        false_positives=int(row["num_false_positives"]),
        id_switches=int(row["num_switches"]),
        distance_sum_px=motp * matches if matches else 0.0,
        velocity_sq_sum=velocity_sq_sum,
        velocity_pairs=velocity_pairs,
    )
