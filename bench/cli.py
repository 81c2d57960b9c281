"""``dynobs bench --json OUT``: compute cost, scaling with beams, the codec, the graph over
Zenoh beside the bare graph, and targets.

Prints a table and writes the JSON
``{"spine", "compute", "scaling", "codec", "cli", "pipeline", "real_scans", "targets"}``:
``spine`` the map builder's and the feature extractor's per-sample cost, ``codec``
decode/encode per message type against plain msgpack (:mod:`bench.codec`), ``cli`` the time
of ``dynobs --help``, ``pipeline`` the real-time graph beside the bare graph and lockstep
throughput (:mod:`bench.pipeline`), ``real_scans`` 768-beam recorded scans
(:mod:`bench.real_scans`). A missed target is a finding, not a failure: the command exits 0
whenever it could measure (docs/decisions/bench-targets.md).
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
CODEC_RATIO = 3.0
"""decode <= 3x msgpack.unpackb and encode <= 3x msgpack.packb of the same message."""
OVERHEAD_VS_BARE = 2.0
"""A service's CPU per sample minus its compute <= 2x the bare graph's same process."""
E2E_SLACK_MS = 3.0
"""e2e p99 <= bare p99 + the slowest classifier's compute p99 + this."""
RSS_TOTAL_MB, RSS_STA_MB = 600.0, 80.0
HELP_S, SWAP_S, LOCKSTEP_PER_S = 0.3, 1.0, 100.0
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
    p.add_argument("--port", type=int, default=7460,
                   help="loopback port of the bench router (and the next two)")
    p.add_argument("--pipeline-samples", type=int, default=None,
                   help="samples of fig27 for the runs over Zenoh (default its own 130)")
    p.set_defaults(func=run)


def _targets(report: dict[str, Any]) -> list[dict[str, Any]]:
    out = []
    for method, limit in TARGETS_P99_MS.items():
        value = report["compute"].get("sonar24", {}).get(method, {}).get("p99_ms")
        if value is not None:
            out.append(_target(f"{method} sonar24 p99", value, limit))
    for method, fit in report["scaling"].items():
        out.append(_target(f"{method} scaling exponent", fit["exponent"], TARGET_EXPONENT))
    for type_name, c in report.get("codec", {}).items():
        out.append(_target(f"{type_name} decode / msgpack.unpackb", c["decode_ratio"],
                           CODEC_RATIO))
        out.append(_target(f"{type_name} encode / msgpack.packb", c["encode_ratio"],
                           CODEC_RATIO))
    if "cli" in report:
        out.append(_target("dynobs --help s", report["cli"]["help_s"], HELP_S))
    rt = report.get("pipeline", {}).get("realtime")
    if rt:
        out += _realtime_targets(rt)
    ls = report.get("pipeline", {}).get("lockstep")
    if ls:
        out.append(_target("lockstep samples_per_s", ls["samples_per_s"], LOCKSTEP_PER_S,
                           at_least=True))
    return out


def _realtime_targets(rt: dict[str, Any]) -> list[dict[str, Any]]:
    graph, bare = rt["graph"], rt["bare"]
    out = [
        _target("realtime e2e p50", graph["e2e_p50_ms"], 6.0),
        _target("realtime e2e p99", graph["e2e_p99_ms"], 15.0),
        _target("realtime dropped", graph["dropped"], 0),
    ]
    slowest = max((v for m, v in graph["compute_p99_ms"].items() if m != "fusion"), default=0.0)
    out.append(_target("realtime e2e p99 vs bare p99 + slowest compute p99 + 3 ms",
                       graph["e2e_p99_ms"], bare["e2e_p99_ms"] + slowest + E2E_SLACK_MS))
    for name, p in rt["per_process"].items():
        if p["overhead_vs_bare"] is not None:
            out.append(_target(f"{name} (cpu - compute) / bare cpu", p["overhead_vs_bare"],
                               OVERHEAD_VS_BARE))
    out.append(_target("rss services + launcher MB", graph["rss_total_mb"], RSS_TOTAL_MB))
    if "sta" in graph["rss_mb"]:
        out.append(_target("sta rss MB", graph["rss_mb"]["sta"], RSS_STA_MB))
    swap = rt.get("swap")
    if swap:
        effect = swap["effect_s"] if swap["effect_s"] is not None else math.inf
        out.append(_target(f"swap {swap['from']} -> {swap['to']} to fused tracks s", effect,
                           SWAP_S))
    return out


def _target(name: str, value: float, limit: float, at_least: bool = False) -> dict[str, Any]:
    ok = value is not None and not (isinstance(value, float) and math.isnan(value))
    met = ok and (value >= limit if at_least else value <= limit)
    return {"name": name, "value": value, "limit": round(limit, 3), "pass": bool(met)}


def run(args: argparse.Namespace) -> int:
    from bench.codec import cli_section, codec_section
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
    # End to end "with all four classifiers and fusion running as processes".
    four = [m for m in PAPER_METHODS if m in methods] or list(methods)
    say("codec against plain msgpack, and the cores on fig27 in one process")
    report["codec"] = codec_section(four, samples=30 if args.quick else 130,
                                    rounds=5 if args.quick else 15)
    report["cli"] = cli_section(runs=3 if args.quick else 10)
    if not args.no_pipeline:
        from bench.codec import fig27_run
        from bench.pipeline import per_process, pipeline_section, scene_samples

        samples = args.pipeline_samples or scene_samples()
        before = fig27_run(four, samples=samples).compute_ms
        say("the cores on fig27 in one process again, paced at the graph's 10 Hz")
        paced = fig27_run(four, samples=samples, pace_s=0.1).compute_ms
        say(f"pipeline over Zenoh ({', '.join(four)}, fusion, controller) and the bare graph")
        report["pipeline"] = pipeline_section(four, port=args.port, progress=say,
                                              samples=samples, compute_ms=before)
        # The in-process compute once more after the runs: the mean of both is what the
        # overheads subtract, their difference says how much the machine's load moved.
        after = fig27_run(four, samples=samples).compute_ms
        rt = report["pipeline"]["realtime"]
        rt["per_process"] = per_process(rt["graph"], rt["bare"], {
            k: (before[k] + after[k]) / 2.0 for k in before})
        for name, p in rt["per_process"].items():
            if name in before:
                p["in_process_spread_ms"] = round(abs(before[name] - after[name]), 3)
            p["in_process_paced_compute_ms"] = (round(paced[name], 3) if name in paced
                                                else None)
    from bench.real_scans import real_scans_section  # issue #11: 768-beam real scans

    report["real_scans"] = real_scans_section(methods, port=args.port + 3, progress=say,
                                              pipeline=not args.no_pipeline)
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
    for type_name, c in report.get("codec", {}).items():
        print(f"codec {type_name:<16} {c['bytes']:>6.0f} B  decode {c['decode_us']:7.1f} us "
              f"(x{c['decode_ratio']:.2f} unpackb)  encode {c['encode_us']:7.1f} us "
              f"(x{c['encode_ratio']:.2f} packb)")
    rt = report.get("pipeline", {}).get("realtime")
    if rt:
        g, b = rt["graph"], rt["bare"]
        print(f"realtime e2e p50/p99 {g['e2e_p50_ms']}/{g['e2e_p99_ms']} ms, bare graph "
              f"{b['e2e_p50_ms']}/{b['e2e_p99_ms']} ms; RSS {g['rss_total_mb']} MB, bare "
              f"{b['rss_total_mb']} MB")
        print("{:<11} {:>8} {:>8} {:>8} {:>8} {:>8} {:>9} {:>6} {:>7} {:>7}".format(
            "process", "cpu ms", "compute", "in-proc", "paced", "overhead", "bare cpu",
            "ratio", "rss MB", "bare"))
        for name, p in rt["per_process"].items():
            print(f"{name:<11} {p['cpu_ms']:>8} {_cell(p['compute_ms'])} "
                  f"{_cell(p['in_process_compute_ms'])} "
                  f"{_cell(p.get('in_process_paced_compute_ms'))} "
                  f"{_cell(p['overhead_ms'])} {_cell(p['bare_cpu_ms'], 9)} "
                  f"{_cell(p['overhead_vs_bare'], 6)} {_cell(p['rss_mb'], 7)} "
                  f"{_cell(p['bare_rss_mb'], 7)}")
        if rt.get("swap"):
            print(f"swap: {rt['swap']}")
    if report.get("pipeline", {}).get("lockstep"):
        print(f"lockstep: {report['pipeline']['lockstep']}")
    for t in report["targets"]:
        mark = "pass" if t["pass"] else "MISS"
        print(f"  [{mark}] {t['name']}: {t['value']} (limit {t['limit']})")


def _cell(value: float | None, width: int = 8) -> str:
    return f"{'-' if value is None else value:>{width}}"
