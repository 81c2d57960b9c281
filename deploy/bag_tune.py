"""``python -m deploy.bag_tune``: the sweep behind fusion's bag settings (issue #11).

Runs the classifiers once over a labelled recording (in process, :mod:`deploy.bag_eval`),
then fusion once per vote rule and background setting, and writes every row's label score:
the measurement of docs/decisions/bag-background-model.md and bag-fusion.md. Run it on
``positive_1`` only (the held-out ``positive_2`` must not choose anything)::

    python -m deploy.bag_tune ../shared/data/leg_tracker/positive_1.bag \\
        ../shared/data/leg_tracker/positive_1_labels.bag --json docs/eval/bags/tuning.json
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

RULES = ("track", "evidence", "majority", "any")
FRACTIONS = (0.05, 0.1, 0.2)
COUNTS = (5, 10)


def sweep(raw: Path, labels_path: Path, methods: Sequence[str], start: int = 0,
          stop: int | None = None) -> list[dict[str, Any]]:
    """One row per (rule, background on/off, min_fraction, min_count), duplicate suppression
    off; then one row per rule with the background model's defaults and suppression on
    (``suppress_duplicates``, docs/decisions/fusion-track-rule.md: bag runs of a parked
    scanner). Every row with the evidence table bag runs use (:mod:`deploy.bag_fusion`)."""
    from deploy.bag_eval import BagRun, load_labels, run_inprocess, score_run
    from deploy.bag_fusion import fusion_settings, make_classifier
    from deploy.results import FUSED
    from services.background import BackgroundConfig
    from services.bag.source import BagConfig, load_bag
    from services.convert import track_to_detection
    from services.fusion.core import Fusion, FusionConfig
    from services.params import override

    playback = load_bag(BagConfig(path=raw, start=start, stop=stop))
    labels, _ = load_labels(labels_path, playback)
    base = run_inprocess(playback, [make_classifier(m, playback) for m in methods])
    # The table bag runs use (for a parked scanner the one fitted on positive_1,
    # docs/decisions/bag-evidence-table.md); the swept settings replace the rest.
    parked = {k: v for k, v in fusion_settings(playback).items()
              if k in ("evidence", "evidence_bias")}
    table = override(FusionConfig(), parked)
    rows = []
    default = BackgroundConfig()
    settings: list[tuple[str, float | None, int | None, bool]] = [
        (r, None, None, False) for r in RULES]
    settings += [(r, f, c, False) for r, f, c in itertools.product(RULES, FRACTIONS, COUNTS)]
    settings += [(r, default.min_fraction, default.min_count, True) for r in RULES]
    for rule, fraction, count, suppress in settings:
        background = (BackgroundConfig() if fraction is None else BackgroundConfig(
            enabled=True, min_fraction=fraction, min_count=int(count or 0)))
        fusion = Fusion(replace(table, vote_rule=rule, background=background,  # type: ignore[arg-type]
                                suppress_duplicates=suppress))
        fused = []
        for seq, bag_scan in enumerate(playback.scans):
            tracks = fusion.update({m: base.detections[m][seq] for m in base.methods},
                                   base.poses[seq].omega_rad, scan=bag_scan.scan,
                                   pose=base.poses[seq])
            fused.append(tuple(track_to_detection(t) for t in tracks))
        run = BagRun((FUSED,), base.stamps_s, base.poses, {FUSED: tuple(fused)}, {})
        score = score_run(run, playback, labels)[FUSED]
        rows.append({"rule": rule, "background": fraction is not None,
                     "min_fraction": fraction, "min_count": count,
                     "suppress_duplicates": suppress,
                     **{k: score[k] for k in ("frames", "recall", "fa_per_frame", "f1")}})
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m deploy.bag_tune", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bag", type=Path)
    p.add_argument("labels", type=Path)
    p.add_argument("--methods", default="sta,mba,cba1,cba2,kf")
    p.add_argument("--scans", default=None, metavar="START:STOP")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    from services.bag.node import parse_scans
    from services.bag.reader import BagError

    start, stop = parse_scans(args.scans) if args.scans else (0, None)
    try:
        rows = sweep(args.bag, args.labels, args.methods.split(","), start, stop)
    except (BagError, ValueError) as exc:
        print(f"bag_tune: error: {exc}", file=sys.stderr)
        return 2
    text = json.dumps({"bag": args.bag.name, "rows": rows}, indent=2) + "\n"
    if args.json is not None:
        args.json.write_text(text, encoding="utf-8")
    for r in rows:
        print(f"{r['rule']:9} bg={str(r['min_fraction']):5} count={str(r['min_count']):4} "
              f"suppress={str(r['suppress_duplicates']):5} "
              f"recall {r['recall']:.3f}  FA/frame {r['fa_per_frame']:.3f}  F1 {r['f1']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
