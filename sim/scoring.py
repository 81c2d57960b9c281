"""Score a run's reports against its ground truth (design §7), the same way for every method.

The input is one :class:`TruthFrame` per sample (what was really there, which objects some beam
echoed from, how fast the robot really turned) and, per method, the objects it reported at each
sample (:class:`ReportedPoint`: a centre and a label). The in-process runner and a recorder of
a Zenoh pipeline both fill these in, so both paths are scored by the same code.

Rules (design §7), per sample:

- a truth object is *observed* when at least one beam's echo came from it;
- the distance from a report to an object is from the report's centre to the object's region
  (0 inside, else to its boundary; docs/decisions/scoring-one-to-one.md says why not the
  object's centre); the gate is ``match_radius_px`` (15 px);
- the ``dynamic`` reports and the dynamic objects are assigned **one to one**
  (:func:`assign_dynamic`, ``scipy.optimize.linear_sum_assignment``): a report may take an
  object within the gate unless a static object is strictly nearer to it (then the report is
  on the static object); the assignment has as many pairs as possible and, among those, the
  least total distance;
- TP = an observed dynamic object assigned a ``dynamic`` report; FN = an observed dynamic
  object assigned none; FP = a ``dynamic`` report assigned no object: on a static object, a
  phantom (nothing within the gate), or a second report on an object another report took;
  TN = an observed static object that no unassigned ``dynamic`` report is nearest to (within
  the gate).

TP, FN and TN count objects; FP counts reports (two dynamic reports on one static box are two
false alarms; five on one walker are one TP and four FPs). ``static`` reports never count: a
method only claims motion through ``dynamic``.

Choices where design §7 and the paper (§3.2 compares the methods only qualitatively) are silent:

- A ``dynamic`` report assigned to a dynamic object that no beam echoed from this sample is
  neither TP nor FP: the object is there and moving, so the report is not a false alarm (a
  method with memory, e.g. a track, may legitimately carry it), but nothing was sensed, so it is
  no detection either. Such reports are counted in ``unsensed`` for diagnosis only. Unobserved
  dynamic objects take part in the assignment like observed ones (the geometry decides, not
  what scoring would prefer), so a second report on one is an FP too.
- A ``dynamic`` report on an *unobserved static* object is an FP: the claim "this moves" is
  wrong whether or not the object was echoed.
- A report at the same distance from a static and a dynamic object may take the dynamic one
  (only a *strictly* nearer static object excludes it). For TN, an unassigned report claims the
  object nearest to it, ties to the object listed first.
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

Reference rows (design §7), built from the feature extractor's segment centres of each sample
and scored by the same rule: :func:`all_dynamic_reports` (every segment ``dynamic``: the floor
a method must clear) and :func:`oracle_reports` (every segment labelled as the object it lies
on, within the gate, dynamic from that object's second observed sample: a per-segment oracle, not an
upper bound, since two segments on one object score a false positive).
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
    """The gate: a report takes an object only within this distance of its region (0 inside,
    else to its boundary); beyond it of every object it is a phantom (design §7)."""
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
    velocity: Point2 = (0.0, 0.0)
    """Its true velocity at this sample, px/sample (the displacement since the previous one);
    only the tracking metrics read it."""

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
    track: int | None = None
    """The id of the method's track this report comes from, if it tracks (tracking metrics)."""
    velocity: Point2 | None = None
    """The track's velocity estimate, px/sample, if it has one (tracking metrics)."""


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
    """The id of the object nearest each report within the gate, ``None`` for a phantom.

    Nearest by region distance (0 inside, else to the boundary), ties to the object listed
    first. Scoring uses it for what an unassigned report claims (TN) and for the oracle.
    """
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


def feasible_distances(
    frame: TruthFrame,
    movers: Sequence[TruthObject],
    reports: Sequence[ReportedPoint],
    match_radius_px: float = 15.0,
) -> np.ndarray:
    """The (movers, reports) matrix of distances px from each object's region to each
    report's centre, NaN where the pair may not match: farther than `match_radius_px`, or a
    static object of `frame` strictly nearer to the report (design §7; the rule of
    :func:`assign_dynamic` and of the tracking metrics, docs/decisions/scoring-one-to-one.md).
    """
    statics = [o for o in frame.objects if not o.dynamic]
    distance = np.array(
        [[o.distance_px(r.center) for r in reports] for o in movers], dtype=float
    ).reshape(len(movers), len(reports))
    nearest_static = np.array(
        [min((o.distance_px(r.center) for o in statics), default=math.inf) for r in reports],
        dtype=float,
    )
    feasible = (distance <= match_radius_px) & (distance <= nearest_static[None, :])
    return np.where(feasible, distance, np.nan)


def assign_dynamic(
    frame: TruthFrame, reports: Sequence[ReportedPoint], match_radius_px: float = 15.0
) -> dict[int, str]:
    """One-to-one assignment of `reports`' ``dynamic`` entries to `frame`'s dynamic objects.

    Returns ``{index into reports: object id}``. A pair is feasible when the report is within
    `match_radius_px` of the object's region and no static object is strictly nearer to the
    report. Among feasible pairs, ``scipy.optimize.linear_sum_assignment`` picks as many pairs
    as possible and, among those, the least total distance: an infeasible pair costs more than
    any sum of feasible ones, so trading one for another never pays, and infeasible pairs the
    solver had to fill a square with are dropped. Design §7; choices in
    docs/decisions/scoring-one-to-one.md.
    """
    indices = [i for i, r in enumerate(reports) if r.label == "dynamic"]
    movers = [o for o in frame.objects if o.dynamic]
    if not indices or not movers:
        return {}
    distance = feasible_distances(
        frame, movers, [reports[i] for i in indices], match_radius_px).T
    feasible = ~np.isnan(distance)
    if not feasible.any():
        return {}
    # Imported here: scipy.optimize costs every process that imports this module (each
    # service does, through services.convert) about 40 MB and 0.7 s; only scoring needs it.
    from scipy.optimize import linear_sum_assignment

    pairs = min(len(indices), len(movers))
    infeasible_cost = match_radius_px * (pairs + 1) + 1.0
    rows, cols = linear_sum_assignment(np.where(feasible, distance, infeasible_cost))
    return {
        indices[r]: movers[c].id
        for r, c in zip(rows.tolist(), cols.tolist(), strict=True)
        if feasible[r, c]
    }


def all_dynamic_reports(centers: Sequence[Sequence[Point2]]) -> list[list[ReportedPoint]]:
    """The ``all-dynamic`` reference: every segment centre of every sample reported dynamic.

    The floor of design §7: a method that does not beat it has learnt nothing about motion.
    """
    return [[ReportedPoint(_point(c), "dynamic") for c in sample] for sample in centers]


def oracle_reports(
    frames: Sequence[TruthFrame],
    centers: Sequence[Sequence[Point2]],
    match_radius_px: float = 15.0,
) -> list[list[ReportedPoint]]:
    """The ``oracle`` reference: each segment labelled as the true object it lies on.

    A segment centre takes the label of its nearest object within the gate
    (:func:`match_reports`); it is ``dynamic`` when that object is dynamic at this sample and
    was observed at an earlier sample (so from its second observed sample on: one sight shows
    no motion), else ``static`` (also with no object within the gate: a phantom segment is no
    claim). Design §7's per-segment oracle: what labelling each of the feature extractor's
    segments right scores (not an upper bound: a method merging split segments can beat it).
    """
    if len(frames) != len(centers):
        raise ValueError(f"centers: {len(centers)} samples of segments for {len(frames)} frames")
    seen_before: set[str] = set()
    out: list[list[ReportedPoint]] = []
    for frame, sample in zip(frames, centers, strict=True):
        points = [ReportedPoint(_point(c), "static") for c in sample]
        dynamic = {o.id for o in frame.objects if o.dynamic} & seen_before
        matches = match_reports(frame, points, match_radius_px)
        out.append([
            ReportedPoint(p.center, "dynamic" if m in dynamic else "static")
            for p, m in zip(points, matches, strict=True)
        ])
        seen_before |= frame.observed
    return out


def _point(c: Sequence[float]) -> Point2:
    return (float(c[0]), float(c[1]))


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
        assigned = assign_dynamic(frame, frame_reports, config.match_radius_px)
        unassigned = [
            r for i, r in enumerate(frame_reports) if r.label == "dynamic" and i not in assigned
        ]
        c.fp += len(unassigned)
        c.unsensed += sum(1 for oid in assigned.values() if oid not in frame.observed)
        detected = set(assigned.values())
        claimed = set(match_reports(frame, unassigned, config.match_radius_px))
        for obj in frame.objects:
            if obj.id not in frame.observed:
                continue
            hit = obj.id in (detected if obj.dynamic else claimed)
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
