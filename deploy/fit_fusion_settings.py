"""``dynobs fit fusion-settings``: the dev figures behind fusion's hand-chosen settings.

Five fusion settings are chosen by hand from figures (held-out protocol, docs/evaluation.md,
rule 3): the default vote rule (``FusionConfig.vote_rule``), ``suppress_duplicates`` and the
track rule's ``track_decay`` (decision: docs/decisions/fusion-track-rule.md),
``suppress_along_segment`` (docs/decisions/fusion-duplicates-along-segment.md) and
``coast_static_after`` (docs/decisions/fusion-coasting-label.md). This command
measures them on dev scenes only and prints the figures the decision file records.

Every scene runs once in process, open loop, with every shipped classifier
(:func:`deploy.fit_data.collect`); fusion then replays the recorded reports under each setting, so
the methods' reports are the same for all of them. Fused is scored as ``dynobs eval`` scores
it (:func:`sim.scoring.score_run` on every published track). The default suite is dev seed
1001 (30 scenes): disjoint from the scenes of seed 1000 that ``dynobs fit fusion`` fits the
table and the track model on, so the settings are not judged on the fit's own data.

``dynobs fit fusion-forest`` does the same for the track model's tree count
(``services.fusion.fit.FOREST``): it refits the model from the fit's recorded rows
(:mod:`deploy.fit_rows`) once per count and prints fused's figures on dev seed 1001, random
scenes and each family's (decision: docs/decisions/fusion-fit-rows.md).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

DEFAULT_SEED = 1001
DEFAULT_COUNT = 30
RULES = ("track", "evidence", "majority")
DECAYS = (0.0, 0.3, 0.5)
COAST_STATIC_AFTER = (1, 2, 3, 4)
"""``coast_static_after`` values compared; 4 is above ``max_coast_samples`` (3): never."""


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
    out += [(f"rule track, coast_static_after {n}", {"vote_rule": "track",
                                                      "coast_static_after": n})
            for n in COAST_STATIC_AFTER]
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


FOREST_TREES = (200, 400, 600, 800)
"""Tree counts ``dynobs fit fusion-forest`` compares (the shipped count among them)."""
FOREST_COUNT = 100
"""Random dev scenes ``dynobs fit fusion-forest`` judges on by default (seed 1001)."""
FOREST_FAMILIES = 30
"""Scenes of each family it judges on by default (seed 1001)."""


def add_forest_parser(sub: Any) -> None:
    """Register ``fit fusion-forest`` on the ``fit`` subparsers."""
    p = sub.add_parser("fusion-forest",
                       help="measure the track model's tree count on dev (prints)")
    p.add_argument("--count", type=int, default=FOREST_COUNT,
                   help=f"random dev scenes to judge on (default {FOREST_COUNT})")
    p.add_argument("--seed", type=int, default=DEFAULT_SEED,
                   help=f"their dev seed (default {DEFAULT_SEED}; not the fit's 1000)")
    p.add_argument("--families", type=int, default=FOREST_FAMILIES,
                   help=f"scenes of each family to judge on too (default {FOREST_FAMILIES})")
    p.add_argument("--trees", default=",".join(map(str, FOREST_TREES)),
                   help="tree counts to compare, comma-separated")
    p.add_argument("--rows", type=Path, default=None,
                   help="the fit's rows (default the shipped rows file)")
    p.set_defaults(func=run_forest)


def run_forest(args: argparse.Namespace) -> int:
    """Carry out ``dynobs fit fusion-forest``: refit the track model from the fit's rows with
    each tree count (the rest of :data:`services.fusion.fit.FOREST` as shipped) and print
    fused's figures on dev scenes of another seed than the fit's."""
    from deploy.fit_data import FIT_METHODS, collect
    from deploy.fit_rows import ROWS_FILE, FitRows, fit_from_rows
    from services.fusion import fit
    from sim.families import FAMILIES
    from sim.suites import DEV_SEED, get_suite, is_dev

    try:
        trees = [int(t) for t in args.trees.split(",")]
        if not trees or min(trees) < 1:
            raise ValueError("want positive integers")
    except ValueError as exc:
        print(f"dynobs fit fusion-forest: --trees: {args.trees!r}: {exc}", file=sys.stderr)
        return 2
    if args.seed == DEV_SEED or not is_dev("dev", args.count, args.seed) or args.families < 0:
        print(f"dynobs fit fusion-forest: --seed {args.seed}, --families {args.families}: "
              f"judge on a dev seed other than the fit's {DEV_SEED}, with --families >= 0 "
              "(docs/evaluation.md)", file=sys.stderr)
        return 2
    try:
        rows = FitRows.read(args.rows if args.rows is not None else ROWS_FILE)
    except ValueError as exc:
        print(f"dynobs fit fusion-forest: --rows: {exc}", file=sys.stderr)
        return 2
    suites = {"random": get_suite("dev", args.count, args.seed)}
    suites.update({f: get_suite(f, args.families, args.seed) for f in FAMILIES
                   if args.families})
    scenes = {name: collect(scs, list(FIT_METHODS)) for name, scs in suites.items() if scs}
    judged = ", ".join(f"{name} {len(s)} scenes" for name, s in scenes.items())
    print(f"track model refitted per tree count from the rows of `{rows.command}`; "
          f"fused F1 (time to detect) on dev seed {args.seed}, open loop: {judged}")
    try:
        for n in trees:
            table, track = fit_from_rows(rows, forest={**fit.FOREST, "max_iter": n})
            overrides = {"evidence": table.evidence, "evidence_bias": table.bias,
                         "track_model": track.model}
            cells = []
            for s in scenes.values():
                o = fused_score(s, overrides).overall
                ttd = "-" if o.time_to_detect is None else f"{o.time_to_detect:g}"
                cells.append(f"{o.f1:.3f} ({ttd})")
            mark = " (shipped)" if n == fit.FOREST["max_iter"] else ""
            print(f"  {n:4d} trees{mark:10s} " + "  ".join(
                f"{name} {c}" for name, c in zip(scenes, cells, strict=True)), flush=True)
    except ValueError as exc:
        print(f"dynobs fit fusion-forest: {exc}", file=sys.stderr)
        return 2
    return 0
