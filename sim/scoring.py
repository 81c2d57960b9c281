"""Score a run's reports against its ground truth (design §7), the same way for every method.

The input is one :class:`TruthFrame` per sample (what was really there, which objects some beam
echoed from, how fast the robot really turned) and, per method, the objects it reported at each
sample (:class:`ReportedPoint`: a centre and a label). The in-process runner and a recorder of
a Zenoh pipeline both fill these in, so both paths are scored by the same code.

Rules (design §7), per sample:

- a truth object is *observed* when at least one beam's echo came from it;
- each report is matched to the truth object whose boundary is nearest its centre if that
  distance is at most ``match_radius_px``, else it is a *phantom*;
- TP = an observed dynamic object matched by at least one ``dynamic`` report;
  FN = an observed dynamic object matched by none;
  FP = a ``dynamic`` report matched to a static object, or a phantom ``dynamic`` report;
  TN = an observed static object matched by no ``dynamic`` report.

TP, FN and TN count objects; FP counts reports (two dynamic reports on one static box are two
false alarms). ``static`` reports never count: a method only claims motion through ``dynamic``.

Choices where design §7 and the paper (§3.2 compares the methods only qualitatively) are silent:

- A ``dynamic`` report matched to a dynamic object that no beam echoed from this sample is
  neither TP nor FP: the object is there and moving, so the report is not a false alarm (a
  method with memory, e.g. a track, may legitimately carry it), but nothing was sensed, so it is
  no detection either. Such reports are counted in ``unsensed`` for diagnosis only.
- A ``dynamic`` report matched to an *unobserved static* object is an FP: the claim "this
  moves" is wrong whether or not the object was echoed.
- A report centre inside a polygon or circle is at distance 0 from it (outside, the distance to
  the region is the distance to its boundary), so a centre that lands inside an object still
  matches it even if the object is wider than twice the match radius. Ties go to the object
  listed first.
- Ratios whose denominator is 0 are 1.0: precision with no dynamic claims (nothing claimed,
  nothing wrong), recall with no observed dynamic objects (nothing to find), and F1, taken as
  2TP / (2TP + FP + FN), when all three are 0. F1 is then 0 exactly when TP is 0 but FP or FN
  is not.
- ``time_to_detect`` of an object is ``seq(first TP) - seq(first sample observed while
  dynamic)``, so 0 means detected at first sight. An object standing still at first (a walker
  waiting) starts its clock when it is first observed moving. The figure is the median over
  detected objects, ``None`` when no object was detected (JSON ``null``; an average of nothing
  has no value). Objects observed while dynamic but never detected count in ``missed``.
- The rotating/straight split (|true omega| > 2 deg/sample, design §7): counts split by the
  robot's state at each sample. An object's ``time_to_detect`` and ``missed`` go to one split,
  decided by the robot's state over the object's *detection interval* (first observation while
  dynamic through first TP, or through its last observation while dynamic if never detected):
  "rotating" when the robot rotated in at least half of those samples. So the splits partition
  every figure, and a detection that took long because the robot turned half the time is
  charged to rotation, the paper's concern (§2.2, §3.2.1).
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

Label = Literal["dynamic", "static"]
Point2 = tuple[float, float]


@dataclass(frozen=True)
class ScoringConfig:
    """Parameters of the scoring rules (design §7)."""

    match_radius_px: float = 15.0
    """A report farther than this from every object boundary is a phantom (design §7)."""
    rotating_omega_rad: float = math.radians(2.0)
    """The robot counts as rotating at a sample when |true omega| exceeds this, rad/sample
    (design §7: 2 deg/sample)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.match_radius_px) and self.match_radius_px >= 0.0):
            raise ValueError(
                f"match_radius_px: must be finite and >= 0, got {self.match_radius_px}"
            )
        if not (math.isfinite(self.rotating_omega_rad) and self.rotating_omega_rad >= 0.0):
            raise ValueError(
                f"rotating_omega_rad: must be finite and >= 0, got {self.rotating_omega_rad}"
            )


@dataclass(frozen=True)
class TruthObject:
    """One obstacle at one sample; exactly one of ``polygon`` / ``circle`` is set."""

    id: str
    dynamic: bool
    """True when it moved between the previous sample and this one (design §6)."""
    polygon: tuple[Point2, ...] | None = None
    """Vertices in px, world frame, in order (either winding)."""
    circle: tuple[float, float, float] | None = None
    """Centre x, y and radius, px."""

    def __post_init__(self) -> None:
        if (self.polygon is None) == (self.circle is None):
            raise ValueError(f"TruthObject {self.id!r}: polygon/circle: exactly one must be set")
        if self.polygon is not None and len(self.polygon) < 3:
            raise ValueError(
                f"TruthObject {self.id!r}: polygon: needs >= 3 vertices, got {len(self.polygon)}"
            )
        if self.circle is not None and not self.circle[2] >= 0.0:
            raise ValueError(f"TruthObject {self.id!r}: circle: radius must be >= 0")

    def distance_px(self, point: Point2) -> float:
        """Distance from `point` to this object's region: 0 inside, else to its boundary."""
        px, py = float(point[0]), float(point[1])
        if self.circle is not None:
            cx, cy, r = self.circle
            return max(0.0, math.hypot(px - cx, py - cy) - r)
        assert self.polygon is not None
        return _polygon_distance(np.asarray(self.polygon, dtype=float), px, py)


def _polygon_distance(vertices: np.ndarray, px: float, py: float) -> float:
    a = vertices
    b = np.roll(vertices, -1, axis=0)
    ab = b - a
    ap = np.array([px, py]) - a
    length_sq = np.einsum("ij,ij->i", ab, ab)
    # A degenerate (repeated) vertex gives a zero-length edge: its distance is to the vertex.
    t = np.clip(np.einsum("ij,ij->i", ap, ab) / np.where(length_sq > 0, length_sq, 1.0), 0, 1)
    nearest = a + t[:, None] * ab
    edge_distance = float(np.min(np.hypot(nearest[:, 0] - px, nearest[:, 1] - py)))
    # Even-odd ray cast to +x: an edge counts when it straddles the point's y.
    straddles = (a[:, 1] > py) != (b[:, 1] > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = a[:, 0] + (py - a[:, 1]) * ab[:, 0] / ab[:, 1]
    inside = int(np.count_nonzero(straddles & (x_cross > px))) % 2 == 1
    return 0.0 if inside else edge_distance


@dataclass(frozen=True)
class TruthFrame:
    """Ground truth of one sample, as scoring needs it."""

    seq: int
    objects: tuple[TruthObject, ...]
    observed: frozenset[str]
    """Ids of the objects at least one beam's echo came from this sample."""
    omega_rad: float
    """The robot's true turn this sample, rad/sample (not the odometry estimate)."""

    @staticmethod
    def from_beam_owner(
        seq: int,
        objects: Iterable[TruthObject],
        beam_owner: Iterable[str | None],
        omega_rad: float,
    ) -> TruthFrame:
        """Build a frame from the simulator's per-beam echo owners (``None`` = no echo)."""
        return TruthFrame(
            seq=seq,
            objects=tuple(objects),
            observed=frozenset(owner for owner in beam_owner if owner is not None),
            omega_rad=float(omega_rad),
        )


@dataclass(frozen=True)
class ReportedPoint:
    """One object a method reported at one sample: where and what it claims."""

    center: Point2
    label: Label


@dataclass(frozen=True)
class SplitScore:
    """Counts and delays over a set of samples; the ratios are derived from them."""

    tp: int = 0
    fp: int = 0
    fn: int = 0
    tn: int = 0
    missed: int = 0
    """Dynamic objects observed while dynamic but never matched by a dynamic report."""
    delays_samples: tuple[int, ...] = ()
    """One time-to-detect per detected object; kept so that scores can be pooled exactly."""
    unsensed: int = 0
    """Dynamic reports on dynamic objects no beam echoed from (neither TP nor FP)."""

    @property
    def precision(self) -> float:
        return _ratio(self.tp, self.tp + self.fp)

    @property
    def recall(self) -> float:
        return _ratio(self.tp, self.tp + self.fn)

    @property
    def f1(self) -> float:
        return _ratio(2 * self.tp, 2 * self.tp + self.fp + self.fn)

    @property
    def time_to_detect(self) -> float | None:
        """Median samples from first observation to first TP; None if nothing was detected."""
        return float(statistics.median(self.delays_samples)) if self.delays_samples else None

    def __add__(self, other: SplitScore) -> SplitScore:
        return SplitScore(
            tp=self.tp + other.tp,
            fp=self.fp + other.fp,
            fn=self.fn + other.fn,
            tn=self.tn + other.tn,
            missed=self.missed + other.missed,
            delays_samples=self.delays_samples + other.delays_samples,
            unsensed=self.unsensed + other.unsensed,
        )

    def as_dict(self) -> dict[str, Any]:
        """The per-method keys of the design §8 JSON (without the splits)."""
        return {
            "tp": self.tp,
            "fp": self.fp,
            "fn": self.fn,
            "tn": self.tn,
            "precision": self.precision,
            "recall": self.recall,
            "f1": self.f1,
            "time_to_detect": self.time_to_detect,
            "missed": self.missed,
        }


def _ratio(numerator: int, denominator: int) -> float:
    return 1.0 if denominator == 0 else numerator / denominator


@dataclass(frozen=True)
class Score:
    """One method's score over one run (or pooled runs): overall and split by rotation."""

    overall: SplitScore = field(default_factory=SplitScore)
    rotating: SplitScore = field(default_factory=SplitScore)
    straight: SplitScore = field(default_factory=SplitScore)

    def as_dict(self) -> dict[str, Any]:
        """design §8: the overall keys plus ``rotating`` and ``straight`` with the same keys."""
        out = self.overall.as_dict()
        out["rotating"] = self.rotating.as_dict()
        out["straight"] = self.straight.as_dict()
        return out


def match_reports(
    frame: TruthFrame, reports: Sequence[ReportedPoint], match_radius_px: float = 15.0
) -> list[str | None]:
    """The id of the truth object each report matches, ``None`` for a phantom (design §7)."""
    matches: list[str | None] = []
    for report in reports:
        best_id: str | None = None
        best_distance = math.inf
        for obj in frame.objects:
            distance = obj.distance_px(report.center)
            if distance < best_distance:
                best_id, best_distance = obj.id, distance
        matches.append(best_id if best_distance <= match_radius_px else None)
    return matches


@dataclass
class _Track:
    """Bookkeeping of one dynamic object's detection interval."""

    first_seen: int
    last_seen: int
    first_tp: int | None = None


def score_run(
    frames: Sequence[TruthFrame],
    reports: Sequence[Sequence[ReportedPoint]],
    config: ScoringConfig = ScoringConfig(),
) -> Score:
    """Score one method's per-sample `reports` (aligned with `frames`) by design §7."""
    if len(frames) != len(reports):
        raise ValueError(f"reports: {len(reports)} samples of reports for {len(frames)} frames")
    counts = {True: _Counts(), False: _Counts()}
    rotating_at: dict[int, bool] = {}
    tracks: dict[str, _Track] = {}
    for frame, frame_reports in zip(frames, reports, strict=True):
        rotating = abs(frame.omega_rad) > config.rotating_omega_rad
        rotating_at[frame.seq] = rotating
        c = counts[rotating]
        by_id = {obj.id: obj for obj in frame.objects}
        dynamic_reports = [r for r in frame_reports if r.label == "dynamic"]
        claimed: set[str] = set()
        for matched in match_reports(frame, dynamic_reports, config.match_radius_px):
            if matched is None:
                c.fp += 1
                continue
            claimed.add(matched)
            if not by_id[matched].dynamic:
                c.fp += 1
            elif matched not in frame.observed:
                c.unsensed += 1
        for obj in frame.objects:
            if obj.id not in frame.observed:
                continue
            hit = obj.id in claimed
            if obj.dynamic:
                track = tracks.setdefault(obj.id, _Track(frame.seq, frame.seq))
                track.last_seen = frame.seq
                if hit:
                    c.tp += 1
                    if track.first_tp is None:
                        track.first_tp = frame.seq
                else:
                    c.fn += 1
            elif not hit:
                c.tn += 1

    delays: dict[bool, list[int]] = {True: [], False: []}
    missed = {True: 0, False: 0}
    for track in tracks.values():
        end = track.first_tp if track.first_tp is not None else track.last_seen
        interval = [rotating_at[s] for s in rotating_at if track.first_seen <= s <= end]
        split = 2 * sum(interval) >= len(interval)
        if track.first_tp is None:
            missed[split] += 1
        else:
            delays[split].append(track.first_tp - track.first_seen)
    parts = {
        split: SplitScore(
            tp=c.tp,
            fp=c.fp,
            fn=c.fn,
            tn=c.tn,
            missed=missed[split],
            delays_samples=tuple(delays[split]),
            unsensed=c.unsensed,
        )
        for split, c in counts.items()
    }
    return Score(overall=parts[True] + parts[False], rotating=parts[True], straight=parts[False])


@dataclass
class _Counts:
    tp: int = 0
    fp: int = 0
    fn: int = 0
    tn: int = 0
    unsensed: int = 0


def pool(scores: Iterable[Score]) -> Score:
    """Pool scores of several runs: counts and missed add up, delays are concatenated, and
    the ratios and the median time-to-detect are recomputed from the pooled figures."""
    total = Score()
    for s in scores:
        total = Score(
            overall=total.overall + s.overall,
            rotating=total.rotating + s.rotating,
            straight=total.straight + s.straight,
        )
    return total
