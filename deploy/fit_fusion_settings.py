"""``dynobs fit fusion-settings``: the dev figures behind fusion's hand-chosen settings.

Four fusion settings are chosen by hand from figures (held-out protocol, docs/evaluation.md,
rule 3): the default vote rule (``FusionConfig.vote_rule``), ``suppress_duplicates`` and the
track rule's ``track_decay`` (decision: docs/decisions/fusion-track-rule.md), and
``suppress_along_segment`` (docs/decisions/fusion-duplicates-along-segment.md). This command
measures them on dev scenes only and prints the figures the decision file records.

Every scene runs once in process, open loop, with every shipped classifier
(:func:`deploy.fit_data.collect`); fusion then replays the recorded reports under each setting, so
the methods' reports are the same for all of them. Fused is scored as ``dynobs eval`` scores
it (:func:`sim.scoring.score_run` on every published track). The default suite is dev seed
1001 (30 scenes): disjoint from the 12 scenes of seed 1000 that ``dynobs fit fusion`` fits
the table and the track model on, so the settings are not judged on the fit's own data.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any

DEFAULT_SEED = 1001
DEFAULT_COUNT = 30
RULES = ("track", "evidence", "majority")
DECAYS = (0.0, 0.3, 0.5)


def add_parser(sub: Any) -> None:
    """Register ``fit fusion-settings`` on the ``fit`` subparsers."""
    p = sub.add_parser("fusion-settings",
                       help="measure fusion's hand-chosen settings on dev (prints)")
    p.add_argument("--suite", default="dev", help="a dev suite (see dynobs fit fusion)")
    p.add_argument("--count", type=int, default=None,
                   help=f"scenes (default {DEFAULT_COUNT} for dev)")
    p.add_argument("--seed", type=int, default=None,
                   help=f"generator seed (default {DEFAULT_SEED} for dev)")
    p.set_defaults(func=run_settings)


def settings() -> list[tuple[str, dict[str, Any]]]:
    """(label, FusionConfig overrides) of every setting compared, the shipped one first."""
    out: list[tuple[str, dict[str, Any]]] = []
    for rule in RULES:
        for suppress in (True, False):
            out.append((f"rule {rule}, suppress_duplicates {suppress}",
                        {"vote_rule": rule, "suppress_duplicates": suppress}))
    out += [(f"rule track, track_decay {d}", {"vote_rule": "track", "track_decay": d})
            for d in DECAYS]
    out += [(f"rule track, suppress_along_segment {along}",
             {"vote_rule": "track", "suppress_along_segment": along}) for along in (True, False)]
    return out


def fused_score(scenes: Sequence[Sequence[Any]], overrides: dict[str, Any]) -> Any:
    """The pooled score of fusion with `overrides` replaying the recorded `scenes`."""
    from services.fusion.core import Fusion, FusionConfig
    from sim.scoring import ReportedPoint, pool, score_run

    scores = []
    for samples in scenes:
        fusion = Fusion(FusionConfig(**overrides))
        reports = [[ReportedPoint(t.position, t.label)
                    for t in fusion.update(s.reports, s.omega_rad, scan=s.scan, pose=s.pose)]
                   for s in samples]
        scores.append(score_run([s.frame for s in samples], reports))
    return pool(scores)


def run_settings(args: argparse.Namespace) -> int:
    """Carry out ``dynobs fit fusion-settings``: print fused's dev figures per setting."""
    from deploy.fit_data import FIT_METHODS, collect
    from sim.suites import get_suite, is_dev

    seed = args.seed if args.seed is not None or args.suite != "dev" else DEFAULT_SEED
    count = args.count if args.count is not None or args.suite != "dev" else DEFAULT_COUNT
    try:
        if not is_dev(args.suite, count, seed):
            raise ValueError(f"{args.suite!r} (seed {seed}) is not dev data: choose only on "
                             "dev (docs/evaluation.md)")
        scenarios = get_suite(args.suite, count, seed)
        if not scenarios:
            raise ValueError("no scenes to measure on")
    except ValueError as exc:
        print(f"dynobs fit fusion-settings: --suite: {exc}", file=sys.stderr)
        return 2
    scenes = collect(scenarios, list(FIT_METHODS))
    print(f"{args.suite} seed {seed}, {len(scenes)} scenes, open loop; fused:")
    print(f"  {'setting':44s} {'F1':>5s} {'prec':>5s} {'rec':>5s} {'FP':>5s} {'FN':>5s} ttd")
    for label, overrides in settings():
        o = fused_score(scenes, overrides).overall
        ttd = "-" if o.time_to_detect is None else f"{o.time_to_detect:.1f}"
        print(f"  {label:44s} {o.f1:5.3f} {o.precision:5.3f} {o.recall:5.3f} {o.fp:5d} "
              f"{o.fn:5d} {ttd}")
    return 0
