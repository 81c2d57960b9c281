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
from sim.scoring import ReportedPoint, Score, ScoringConfig, TruthFrame, pool, score_run

FUSED = "fused"
"""The method name under which fusion's tracks are recorded and scored (design §8)."""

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

    def reports(self, method: str) -> list[list[ReportedPoint]]:
        """Method `method`'s detections reduced to what scoring reads (centre, label)."""
        return [
            [ReportedPoint((float(d.center[0]), float(d.center[1])), d.label) for d in sample]
            for sample in self.detections[method]
        ]

    def score(self, config: ScoringConfig | None = None) -> dict[str, Score]:
        """design §7 score of every method of this run (default scoring parameters)."""
        config = config if config is not None else ScoringConfig()
        return {m: score_run(self.frames, self.reports(m), config) for m in self.methods}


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
    """The design §8 document: methods, per-scenario metrics, and the pooled summary."""
    scores = [r.score(config) for r in results]
    return {
        "methods": list(methods),
        "scenarios": [
            {
                "name": r.scenario,
                "collisions": r.collisions,
                "min_clearance": clean_json(r.min_clearance_px, 3),
                "metrics": {m: clean_json(s[m].as_dict()) for m in methods},
            }
            for r, s in zip(results, scores, strict=True)
        ],
        "summary": {m: clean_json(pool(s[m] for s in scores).as_dict()) for m in methods},
    }


def mean_compute_ms(results: Iterable[RunResult], method: str) -> float:
    """Mean per-sample compute time of `method` over all samples of `results`."""
    times = [t for r in results for t in r.compute_ms[method]]
    return statistics.fmean(times) if times else math.nan


def format_table(doc: Mapping[str, Any], results: Sequence[RunResult] = ()) -> str:
    """The summary as a fixed-width text table (the markdown report has the same columns)."""
    header = (
        f"{'method':<8} {'tp':>5} {'fp':>5} {'fn':>5} {'tn':>6} {'prec':>5} {'rec':>5} "
        f"{'f1':>5} {'f1 str':>6} {'f1 rot':>6} {'ttd':>5} {'missed':>6} {'ms/smp':>7}"
    )
    lines = [header, "-" * len(header)]
    for method in doc["methods"]:
        s = doc["summary"][method]
        ttd = "-" if s["time_to_detect"] is None else f"{s['time_to_detect']:.1f}"
        ms = mean_compute_ms(results, method) if results else math.nan
        lines.append(
            f"{method:<8} {s['tp']:>5} {s['fp']:>5} {s['fn']:>5} {s['tn']:>6} "
            f"{s['precision']:>5.2f} {s['recall']:>5.2f} {s['f1']:>5.2f} "
            f"{s['straight']['f1']:>6.2f} {s['rotating']['f1']:>6.2f} {ttd:>5} "
            f"{s['missed']:>6} {ms:>7.3f}"
        )
    collisions = sum(sc["collisions"] for sc in doc["scenarios"])
    clearances = [sc["min_clearance"] for sc in doc["scenarios"] if sc["min_clearance"] is not None]
    clearance = f"{min(clearances):.1f} px" if clearances else "-"
    lines.append(f"{len(doc['scenarios'])} scenarios, {collisions} collisions, "
                 f"min clearance {clearance}")
    return "\n".join(lines)
