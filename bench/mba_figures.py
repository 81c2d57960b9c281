"""The MBA's figures for issue #4's note: per-sample compute and accuracy, ring and 360-beam fan.

Runs the MBA classifier (``services.classifiers.mba``) through the in-process runner
(``deploy.inprocess.run_scenario``, which times every ``classify`` call) on paper scenes, once
with the 24-sonar ring the scene files describe and once re-sensed with a 360-ray full-circle
laser fan (``bench.compute.with_sensor``). Per sensor and scene it prints the design §7 score
and, per truth object, in how many of the samples it was observed it was reported dynamic.

    .venv/bin/python -m bench.mba_figures                    # fig21 fig22 fig28
    .venv/bin/python -m bench.mba_figures --scenes fig28 --paper-view   # without clip test

Timings on a shared machine are noisy; the accuracy figures are deterministic (seeded).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from bench.compute import percentiles, with_sensor
from deploy.inprocess import run_scenario
from deploy.results import RunResult
from services.classifiers.mba import MbaClassifier, MbaConfig
from sim.scenario import load_scenario
from sim.scoring import match_reports

PAPER = Path(__file__).resolve().parents[1] / "sim" / "scenarios" / "paper"
SENSORS: dict[str, int | None] = {"ring24": None, "fan360": 360}
"""Sensor label -> beam count of the full-circle laser fan (None: the scene's own ring)."""


def per_object(result: RunResult) -> dict[str, dict[str, int]]:
    """Per truth object: samples observed, and of those reported dynamic by the MBA."""
    seen: dict[str, Counter[str]] = {}
    for frame, reports in zip(result.frames, result.reports("mba"), strict=True):
        owners = match_reports(frame, reports)
        dynamic_ids = {
            owner for owner, rep in zip(owners, reports, strict=True)
            if owner is not None and rep.label == "dynamic"
        }
        for obj in frame.objects:
            if obj.id not in frame.observed:
                continue
            counts = seen.setdefault(obj.id, Counter())
            counts["observed"] += 1
            counts["dynamic"] += obj.id in dynamic_ids
    truth = {o.id: o.dynamic for f in result.frames for o in f.objects if o.dynamic}
    return {
        k: {"observed": v["observed"], "reported_dynamic": v["dynamic"],
            "truly_dynamic": int(k in truth)}
        for k, v in sorted(seen.items())
    }


def figures(scenes: Sequence[str], config: MbaConfig) -> dict[str, Any]:
    out: dict[str, Any] = {"config": {"clip_aware": config.clip_aware}, "sensors": {}}
    for label, beams in SENSORS.items():
        timings: list[float] = []
        per_scene: dict[str, Any] = {}
        for name in scenes:
            scene = with_sensor(load_scenario(PAPER / f"{name}.toml"), beams)
            result = run_scenario(scene, [MbaClassifier(config)])
            timings.extend(result.compute_ms["mba"])
            score = result.score()["mba"].overall
            per_scene[name] = {
                "tp": score.tp, "fp": score.fp, "fn": score.fn, "tn": score.tn,
                "precision": round(score.precision, 3), "recall": round(score.recall, 3),
                "objects": per_object(result),
            }
        out["sensors"][label] = {"compute": percentiles(timings), "samples": len(timings),
                                 "scenes": per_scene}
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", nargs="+", default=["fig21", "fig22", "fig28"])
    parser.add_argument("--paper-view", action="store_true",
                        help="MbaConfig(clip_aware=False): every end taken as a true corner")
    parser.add_argument("--json", type=Path, help="also write the figures to this file")
    args = parser.parse_args(argv)
    result = figures(args.scenes, MbaConfig(clip_aware=not args.paper_view))
    for label, block in result["sensors"].items():
        c = block["compute"]
        print(f"{label}: classify p50 {c['p50_ms']:.3f} ms, p99 {c['p99_ms']:.3f} ms "
              f"over {block['samples']} samples")
        for name, sc in block["scenes"].items():
            objs = ", ".join(
                f"{k}{'*' if v['truly_dynamic'] else ''} {v['reported_dynamic']}/{v['observed']}"
                for k, v in sc["objects"].items()
            )
            print(f"  {name}: tp {sc['tp']} fp {sc['fp']} fn {sc['fn']} tn {sc['tn']} "
                  f"precision {sc['precision']} recall {sc['recall']} | dynamic/observed: {objs}")
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
