"""What one run produced and how it is scored and printed (design §7, §8).

The one module of run results: the in-process runner (:mod:`deploy.inprocess`), the Zenoh
recorder (:mod:`deploy.recorder`), ``dynobs eval`` and ``dynobs run`` all build or read a
:class:`RunResult` and turn it into the eval JSON document and the score table with the
functions here. It imports nothing else from ``deploy``, so every one of them can use it.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from services.classifiers import registry
from services.types import Detection
from sim.scoring import (
    ReportedPoint,
    Score,
    ScoringConfig,
    TruthFrame,
    all_dynamic_reports,
    oracle_reports,
    pool,
    score_run,
)
from sim.tracking_metrics import TrackingScore, pool_tracking, track_run

FUSED = "fused"
"""The method name under which fusion's tracks are recorded and scored (design §8)."""
ALL_DYNAMIC = "all-dynamic"
"""Reference row: every feature-extractor segment reported dynamic, the floor (design §7)."""
ORACLE = "oracle"
"""Reference row: every segment labelled as its true object, a per-segment oracle and not an
upper bound (split segments are FPs under the one-to-one rule; design §7)."""
REFERENCES = (ALL_DYNAMIC, ORACLE)


def is_tracker(method: str) -> bool:
    """Whether `method`'s reports are tracks (ids, velocities), so it gets tracking metrics
    (design §7): ``fused``, and a registered classifier whose class sets ``tracks = True``
    (kf, or a plugin tracker). A name no classifier is registered under is no tracker."""
    if method == FUSED:
        return True
    return method in registry.available() and registry.load(method).tracks

PAPER_ORDER = ("sta", "mba", "cba1", "cba2")
"""Built-ins in the paper's order (§2.1-2.4); plugins follow, sorted by name."""


def default_order() -> list[str]:
    """Every registered classifier: the paper's four in its order, then plugins by name."""
    known = registry.available()
    return [m for m in PAPER_ORDER if m in known] + [m for m in known if m not in PAPER_ORDER]



@dataclass(frozen=True)
class RunResult:
    """Everything one in-process run produced, aligned by sample index."""

    scenario: str
    """The scenario's name."""
    methods: tuple[str, ...]
    """Classifier names in the order they ran."""
    frames: tuple[TruthFrame, ...]
    """Ground truth per sample, as scoring needs it."""
    detections: Mapping[str, tuple[tuple[Detection, ...], ...]]
    """Per method, per sample, the objects it reported."""
    compute_ms: Mapping[str, tuple[float, ...]]
    """Per method, per sample, wall time of ``classify`` in milliseconds."""
    collisions: int
    """Collisions counted by the simulator over the whole run."""
    min_clearance_px: float
    """Smallest robot-rim-to-obstacle distance over the run (``inf`` with no obstacles)."""
    segment_centers: tuple[tuple[tuple[float, float], ...], ...] | None = None
    """Per sample, the centres of the feature extractor's segments (the reference rows are
    built from them); None when the run had no feature extractor."""

    def reports(self, method: str) -> list[list[ReportedPoint]]:
        """Method `method`'s detections reduced to what scoring reads (centre, label, and the
        track id and velocity the tracking metrics read)."""
        return [
            [
                ReportedPoint(
                    (float(d.center[0]), float(d.center[1])),
                    d.label,
                    d.track,
                    (float(d.velocity[0]), float(d.velocity[1]))
                    if d.velocity is not None
                    else None,
                )
                for d in sample
            ]
            for sample in self.detections[method]
        ]

    @property
    def references(self) -> tuple[str, ...]:
        """The reference rows this run can score: both with segments, none without."""
        return REFERENCES if self.segment_centers is not None else ()

    def reference_reports(self, name: str, config: ScoringConfig) -> list[list[ReportedPoint]]:
        """The per-sample reports of reference row `name` (``all-dynamic`` or ``oracle``)."""
        if self.segment_centers is None:
            raise ValueError(f"{name}: the run has no feature-extractor segments")
        if name == ALL_DYNAMIC:
            return all_dynamic_reports(self.segment_centers)
        if name == ORACLE:
            return oracle_reports(self.frames, self.segment_centers, config.match_radius_px)
        raise ValueError(f"reference row: expected one of {list(REFERENCES)}, got {name!r}")

    def score(self, config: ScoringConfig | None = None) -> dict[str, Score]:
        """design §7 score of every method of this run, then of each reference row."""
        config = config if config is not None else ScoringConfig()
        out = {m: score_run(self.frames, self.reports(m), config) for m in self.methods}
        for name in self.references:
            out[name] = score_run(self.frames, self.reference_reports(name, config), config)
        return out

    def tracking(self, config: ScoringConfig | None = None) -> dict[str, TrackingScore]:
        """CLEAR-MOT and velocity error of each tracked method of this run
        (:func:`is_tracker`), in the run's order."""
        config = config if config is not None else ScoringConfig()
        return {
            m: track_run(self.frames, self.reports(m), config)
            for m in self.methods
            if is_tracker(m)
        }


def clean_json(value: Any, digits: int = 6) -> Any:
    """JSON-safe numbers: floats rounded (stable text across platforms), non-finite -> null."""
    if isinstance(value, float):
        return round(value, digits) if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: clean_json(v, digits) for k, v in value.items()}
    return value


def eval_json(
    results: Sequence[RunResult], methods: Sequence[str], config: ScoringConfig | None = None
) -> dict[str, Any]:
    """The design §8 document: methods, reference rows, per-scenario metrics and tracking,
    and the pooled summary. Every run must have run every one of `methods` (pool runs that
    differ over :func:`common_methods`); the reference rows are there when every run has
    segments, the tracking rows for the methods every run tracked."""
    for r in results:
        missing = [m for m in methods if m not in r.methods]
        if missing:
            raise ValueError(f"{r.scenario}: no results for {missing} (it ran {list(r.methods)})")
    scores = [r.score(config) for r in results]
    tracks = [r.tracking(config) for r in results]
    references = [n for n in REFERENCES if all(n in r.references for r in results)]
    rows = [*methods, *references]
    tracked = [m for m in methods if all(m in t for t in tracks)]
    return {
        "methods": list(methods),
        "references": references,
        "scenarios": [
            {
                "name": r.scenario,
                "collisions": r.collisions,
                "min_clearance": clean_json(r.min_clearance_px, 3),
                "metrics": {m: clean_json(s[m].as_dict()) for m in rows},
                "tracking": {m: clean_json(t[m].as_dict()) for m in tracked},
            }
            for r, s, t in zip(results, scores, tracks, strict=True)
        ],
        "summary": {m: clean_json(pool(s[m] for s in scores).as_dict()) for m in rows},
        "tracking": {m: clean_json(pool_tracking(t[m] for t in tracks).as_dict())
                     for m in tracked},
    }


def common_methods(results: Sequence[RunResult]) -> list[str]:
    """The methods every run of `results` ran, in the first run's order."""
    if not results:
        return []
    return [m for m in results[0].methods if all(m in r.methods for r in results)]


def mean_compute_ms(results: Iterable[RunResult], method: str) -> float:
    """Mean per-sample compute time of `method` over all samples of `results`."""
    times = [t for r in results for t in r.compute_ms[method]]
    return statistics.fmean(times) if times else math.nan


def format_table(doc: Mapping[str, Any], results: Sequence[RunResult] = ()) -> str:
    """The summary as a fixed-width text table (the markdown report has the same columns)."""
    header = (
        f"{'method':<11} {'tp':>5} {'fp':>5} {'fn':>5} {'tn':>6} {'prec':>5} {'rec':>5} "
        f"{'f1':>5} {'f1 str':>6} {'f1 rot':>6} {'ttd':>5} {'missed':>6} {'ms/smp':>7}"
    )
    lines = [header, "-" * len(header)]
    references = list(doc.get("references", []))
    for method in [*doc["methods"], *references]:
        s = doc["summary"][method]
        ttd = "-" if s["time_to_detect"] is None else f"{s['time_to_detect']:.1f}"
        ms = mean_compute_ms(results, method) if results and method in doc["methods"] else None
        ms_text = f"{ms:.3f}" if ms is not None and math.isfinite(ms) else "-"
        lines.append(
            f"{method:<11} {s['tp']:>5} {s['fp']:>5} {s['fn']:>5} {s['tn']:>6} "
            f"{s['precision']:>5.2f} {s['recall']:>5.2f} {s['f1']:>5.2f} "
            f"{s['straight']['f1']:>6.2f} {s['rotating']['f1']:>6.2f} {ttd:>5} "
            f"{s['missed']:>6} {ms_text:>7}"
        )
    collisions = sum(sc["collisions"] for sc in doc["scenarios"])
    clearances = [sc["min_clearance"] for sc in doc["scenarios"] if sc["min_clearance"] is not None]
    clearance = f"{min(clearances):.1f} px" if clearances else "-"
    lines.append(f"{len(doc['scenarios'])} scenarios, {collisions} collisions, "
                 f"min clearance {clearance}")
    lines += tracking_table(doc)
    return "\n".join(lines)


def _opt(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def tracking_table(doc: Mapping[str, Any]) -> list[str]:
    """The tracking metrics of the summary as text lines; none without tracked methods."""
    tracking = doc.get("tracking", {})
    if not tracking:
        return []
    header = (f"{'tracking':<11} {'mota':>6} {'motp px':>7} {'idsw':>5} {'objects':>7} "
              f"{'misses':>6} {'fp':>5} {'vel rmse px/smp':>15}")
    lines = ["", header, "-" * len(header)]
    for method, t in tracking.items():
        lines.append(
            f"{method:<11} {_opt(t['mota'], '6.2f'):>6} {_opt(t['motp_px'], '7.2f'):>7} "
            f"{t['id_switches']:>5} {t['objects']:>7} {t['misses']:>6} "
            f"{t['false_positives']:>5} {_opt(t['velocity_rmse_px_per_sample'], '15.2f'):>15}"
        )
    return lines
