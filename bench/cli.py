"""``dynobs bench --json OUT``: compute cost, scaling with beams, Zenoh latency, and targets.

Prints a table and writes the JSON of issue #7:
``{"compute": {...}, "scaling": {...}, "pipeline": {...}, "targets": [...]}``, plus ``spine``
(the map builder's and the feature extractor's per-sample cost). A missed target
is a finding, not a failure: the command exits 0 whenever it could measure.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

TARGETS_P99_MS = {"sta": 0.3, "mba": 1.0, "cba1": 3.0, "cba2": 10.0}
"""Issue #7: compute p99 on the sonar ring."""
TARGET_EXPONENT = 1.3
PAPER_METHODS = ("sta", "mba", "cba1", "cba2")
BENCH_SCENES = ("fig18", "fig22", "fig23", "fig25")
"""Paper scenes with static and dynamic objects, short enough to run at 720 beams."""


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("bench", help="measure compute cost, scaling and Zenoh latency")
    p.add_argument("--json", type=Path, help="write the figures here")
    p.add_argument("--methods", help="comma-separated methods (default: every registered one)")
    p.add_argument("--samples", type=int, default=40, help="samples per scene (default 40)")
    p.add_argument(
        "--quick", action="store_true", help="fewer scenes and beam counts (a smoke run)"
    )
    p.add_argument(
        "--no-pipeline", action="store_true", help="skip the Zenoh measurements (no processes)"
    )
    p.add_argument("--port", type=int, default=7460, help="loopback port of the bench router")
    p.set_defaults(func=run)


def _targets(report: dict[str, Any]) -> list[dict[str, Any]]:
    out = []
    for method, limit in TARGETS_P99_MS.items():
        value = report["compute"].get("sonar24", {}).get(method, {}).get("p99_ms")
        if value is not None:
            out.append(_target(f"{method} sonar24 p99", value, limit))
    for method, fit in report["scaling"].items():
        out.append(_target(f"{method} scaling exponent", fit["exponent"], TARGET_EXPONENT))
    rt = report.get("pipeline", {}).get("realtime")
    if rt:
        out.append(_target("realtime e2e p50", rt["e2e_p50_ms"], 6.0))
        out.append(_target("realtime e2e p99", rt["e2e_p99_ms"], 15.0))
        out.append(_target("realtime overhead_ratio", rt["overhead_ratio"], 2.0))
        out.append(_target("realtime dropped", rt["dropped"], 0))
    ls = report.get("pipeline", {}).get("lockstep")
    if ls:
        out.append(
            {
                "name": "lockstep samples_per_s",
                "value": ls["samples_per_s"],
                "limit": 100.0,
                "pass": bool(ls["samples_per_s"] >= 100.0),
            }
        )
    return out


def _target(name: str, value: float, limit: float) -> dict[str, Any]:
    ok = value is not None and not (isinstance(value, float) and math.isnan(value))
    return {"name": name, "value": value, "limit": limit, "pass": bool(ok and value <= limit)}


def run(args: argparse.Namespace) -> int:
    from bench.compute import SCALING_BEAMS, compute_section, scaling_section
    from bench.spine import spine_section
    from services.classifiers import registry
    from sim.suites import get_suite

    methods = args.methods.split(",") if args.methods else registry.available()
    scenes = [s for s in get_suite("paper") if s.name in BENCH_SCENES]
    beams: tuple[int, ...] = SCALING_BEAMS
    if args.quick:
        scenes, beams = scenes[:1], (24, 90, 360)

    def say(text: str) -> None:
        print(f"bench: {text}", file=sys.stderr, flush=True)

    say("spine cores")
    report: dict[str, Any] = {
        "spine": spine_section(scenes, max_samples=args.samples),
        "compute": compute_section(methods, scenes, max_samples=args.samples, progress=say),
        "scaling": scaling_section(
            methods, scenes, beams=beams, max_samples=args.samples, progress=say
        ),
        "pipeline": {},
    }
    if not args.no_pipeline:
        from bench.pipeline import pipeline_section

        # Issue #7: end to end "with all four classifiers and fusion running as processes".
        four = [m for m in PAPER_METHODS if m in methods] or list(methods)
        say(f"pipeline over Zenoh ({', '.join(four)}, fusion, controller)")
        report["pipeline"] = pipeline_section(four, port=args.port, progress=say)
    report["targets"] = _targets(report)
    _print(report)
    if args.json:
        args.json.write_text(json.dumps(report, indent=2, default=_jsonable) + "\n")
        say(f"wrote {args.json}")
    return 0


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _print(report: dict[str, Any]) -> None:
    for sensor, stages in report.get("spine", {}).items():
        print(f"spine {sensor}: " + ", ".join(
            f"{stage} p50 {v['p50_ms']:.3f} ms p99 {v['p99_ms']:.3f} ms"
            for stage, v in stages.items()))
    comp = report["compute"]
    head = ("method", "sonar24 p50", "p99", "laser360 p50", "p99", "exp")
    print("{:<8} {:>12} {:>9} {:>13} {:>9} {:>6}".format(*head))
    for m in comp.get("sonar24", {}):
        s, l_ = comp["sonar24"][m], comp["laser360"][m]
        e = report["scaling"].get(m, {}).get("exponent", math.nan)
        print(
            f"{m:<8} {s['p50_ms']:>10.3f}ms {s['p99_ms']:>7.3f}ms "
            f"{l_['p50_ms']:>11.3f}ms {l_['p99_ms']:>7.3f}ms {e:>6.2f}"
        )
    for name, section in report.get("pipeline", {}).items():
        print(f"pipeline {name}: " + ", ".join(f"{k}={v}" for k, v in section.items()))
    for t in report["targets"]:
        mark = "pass" if t["pass"] else "MISS"
        print(f"  [{mark}] {t['name']}: {t['value']} (limit {t['limit']})")
