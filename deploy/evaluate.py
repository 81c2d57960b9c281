"""``dynobs eval``: score every method (and fusion) on a scenario suite (DESIGN §7, §8).

The default path runs the cores in one process (:mod:`deploy.inprocess`): fast and
deterministic, so two runs write byte-identical JSON. ``--pipeline`` (the real processes over
Zenoh in lockstep) needs the launcher and is not available yet; the flag says so and exits 2.

Method selection: without ``--methods``, every classifier registered in the
``dynobs.classifiers`` entry-point group that can be created is used (one that fails is skipped
with a warning on stderr), plus ``fused`` when the fusion core imports. With ``--methods``,
exactly the listed ones run, ``fused`` only if listed, and any that fails is an error (exit 2).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from deploy.inprocess import FUSED, RunResult, run_scenario
from services.classifiers import registry
from services.classifiers.base import Classifier
from sim.scenario import Scenario, ScenarioError, load_scenario
from sim.scoring import Score, ScoringConfig, pool

ClassifierFactory = Callable[[], Classifier]
FusionFactory = Callable[[], Any]
"""Returns a fresh ``services.fusion.core.Fusion``."""

SUITES = ("paper", "rotation", "random")
"""The suites of ``sim.suites`` (DESIGN §8 ``--suite NAME``)."""
PAPER_ORDER = ("sta", "mba", "cba1", "cba2")
"""Built-ins in the paper's order (§2.1-2.4); plugins follow, sorted by name."""

EXIT_USAGE = 2
"""Bad arguments, unknown or broken methods, unreadable scenarios, unavailable features."""


class EvalError(Exception):
    """A problem the user must fix; printed without a traceback, exit code 2."""


@dataclass(frozen=True)
class MethodSet:
    """The methods of one evaluation: classifier factories by name, and fusion if used."""

    classifiers: Mapping[str, ClassifierFactory]
    fusion: FusionFactory | None = None

    @property
    def names(self) -> list[str]:
        return [*self.classifiers, *([FUSED] if self.fusion is not None else [])]


def _fusion_factory() -> FusionFactory:
    from services.fusion.core import Fusion

    return Fusion


def resolve_methods(requested: Sequence[str] | None, warn: Callable[[str], None]) -> MethodSet:
    """Classifier factories for `requested` names, or for every registered one if None.

    A factory is tried once here so that a broken method is reported before any run starts.
    """
    factories: dict[str, ClassifierFactory] = {}
    fusion: FusionFactory | None = None
    explicit = requested is not None
    names = list(requested) if requested is not None else [*_default_order(), FUSED]
    for name in names:
        if name in factories or (name == FUSED and fusion is not None):
            continue
        try:
            if name == FUSED:
                fusion = _fusion_factory()
                fusion()
                continue
            registry.create(name)
        except Exception as exc:  # an entry point can fail in any way its module does
            message = f"method {name!r} is not available: {type(exc).__name__}: {exc}"
            if explicit:
                raise EvalError(message) from exc
            warn(f"warning: skipping {message}")
            continue
        factories[name] = _creator(name)
    if not factories and fusion is None:
        raise EvalError(
            "no method to evaluate: none of the registered classifiers "
            f"({', '.join(registry.available()) or 'none'}) could be created"
        )
    if fusion is not None and not factories:
        raise EvalError("fused: fusion needs at least one classifier to fuse")
    return MethodSet(classifiers=factories, fusion=fusion)


def _default_order() -> list[str]:
    known = registry.available()
    return [m for m in PAPER_ORDER if m in known] + [m for m in known if m not in PAPER_ORDER]


def _creator(name: str) -> ClassifierFactory:
    return lambda: registry.create(name)


def suite_scenarios(name: str, count: int | None, seed: int | None) -> list[Scenario]:
    """The scenarios of suite `name` (``sim.suites.get_suite``; count/seed for random only)."""
    from sim.suites import get_suite

    try:
        return get_suite(name, count, seed)
    except ValueError as exc:  # ScenarioError is a ValueError too
        raise EvalError(f"--suite {name}: {exc}") from exc


def run_all(
    scenarios: Sequence[Scenario],
    methods: MethodSet,
    *,
    show_progress: bool | None = None,
) -> list[RunResult]:
    """Run every scenario with fresh method instances; a tqdm bar on stderr over scenarios.

    `show_progress` None shows the bar only when stderr is a terminal.
    """
    from tqdm import tqdm

    results = []
    disable = None if show_progress is None else not show_progress
    bar = tqdm(scenarios, desc="eval", unit="scenario", file=sys.stderr, disable=disable)
    for scenario in bar:
        bar.set_postfix_str(scenario.name)
        classifiers = [factory() for factory in methods.classifiers.values()]
        fusion = methods.fusion() if methods.fusion is not None else None
        results.append(run_scenario(scenario, classifiers, fusion=fusion))
    return results


def _clean(value: Any, digits: int = 6) -> Any:
    """JSON-safe numbers: floats rounded (stable text across platforms), non-finite -> null."""
    if isinstance(value, float):
        return round(value, digits) if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _clean(v, digits) for k, v in value.items()}
    return value


def eval_json(
    results: Sequence[RunResult], methods: Sequence[str], config: ScoringConfig | None = None
) -> dict[str, Any]:
    """The DESIGN §8 document: methods, per-scenario metrics, and the pooled summary."""
    scores = [r.score(config) for r in results]
    return {
        "methods": list(methods),
        "scenarios": [
            {
                "name": r.scenario,
                "collisions": r.collisions,
                "min_clearance": _clean(r.min_clearance_px, 3),
                "metrics": {m: _clean(s[m].as_dict()) for m in methods},
            }
            for r, s in zip(results, scores, strict=True)
        ],
        "summary": {m: _clean(pool(s[m] for s in scores).as_dict()) for m in methods},
    }


def pooled_scores(results: Iterable[RunResult], methods: Sequence[str]) -> dict[str, Score]:
    """Each method's score pooled over all `results`."""
    scores = [r.score() for r in results]
    return {m: pool(s[m] for s in scores) for m in methods}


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
    lines.append(f"{len(doc['scenarios'])} scenarios, {collisions} collisions")
    return "\n".join(lines)


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``eval`` on the ``dynobs`` command's subparsers."""
    parser: argparse.ArgumentParser = subparsers.add_parser(
        "eval",
        help="score the methods against ground truth (DESIGN §7)",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--suite", choices=SUITES, help="a named scenario suite (default paper)")
    source.add_argument(
        "--scenario", nargs="+", action="extend", type=Path, metavar="FILE",
        help="scenario TOML files instead of a suite",
    )
    parser.add_argument("--count", type=int, help="number of scenarios (suite random)")
    parser.add_argument("--seed", type=int, help="generator seed (suite random)")
    parser.add_argument(
        "--methods", type=_method_list, metavar="a,b,...",
        help="comma-separated methods (default: every registered classifier, plus fused)",
    )
    parser.add_argument("--json", type=Path, metavar="OUT", help="write the DESIGN §8 JSON here")
    parser.add_argument("--report", type=Path, metavar="DIR", help="write PNG plots + report.md")
    parser.add_argument(
        "--pipeline", action="store_true",
        help="run the real processes over Zenoh in lockstep (not available yet)",
    )
    parser.set_defaults(func=run)
    return parser


def _method_list(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise argparse.ArgumentTypeError("expected at least one method name")
    return names


def _scenarios(args: argparse.Namespace) -> list[Scenario]:
    if args.scenario:
        if args.count is not None or args.seed is not None:
            raise EvalError("--count/--seed: only apply to --suite, not to --scenario files")
        try:
            return [load_scenario(path) for path in args.scenario]
        except (ScenarioError, OSError) as exc:
            raise EvalError(str(exc)) from exc
    if args.count is not None and args.count < 1:
        raise EvalError(f"--count: must be >= 1, got {args.count}")
    return suite_scenarios(args.suite or "paper", args.count, args.seed)


def run(args: argparse.Namespace) -> int:
    """Carry out ``dynobs eval``; returns the process exit code."""
    try:
        if args.pipeline:
            raise EvalError(
                "--pipeline is not available yet: it needs the launcher to start the service "
                "processes; run without it for the in-process evaluation"
            )
        scenarios = _scenarios(args)
        if not scenarios:
            raise EvalError("no scenarios to evaluate")
        methods = resolve_methods(args.methods, lambda text: print(text, file=sys.stderr))
    except EvalError as exc:
        print(f"dynobs eval: error: {exc}", file=sys.stderr)
        return EXIT_USAGE

    results = run_all(scenarios, methods)
    doc = eval_json(results, methods.names)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    if args.report is not None:
        from deploy.report import write_report

        write_report(args.report, doc, results)
    print(format_table(doc, results))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``eval`` alone (``python -m deploy.evaluate ...``), without the dynobs CLI."""
    parser = argparse.ArgumentParser(prog="dynobs")
    add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["eval", *(argv if argv is not None else sys.argv[1:])])
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
