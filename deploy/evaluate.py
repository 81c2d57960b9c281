"""``dynobs eval``: score every method (and fusion) on a scenario suite (design §7, §8).

The default path runs the cores in one process (:mod:`deploy.inprocess`): fast and
deterministic, so two runs write byte-identical JSON. ``--pipeline`` runs every scenario
through the real processes over Zenoh in lockstep (:func:`deploy.launcher.execute`, embedded
router on ``--listen``) with a recorder attached (:mod:`deploy.recorder`), and scores the
recordings with the same code; design §2 and §8 require the same result, and
``tests/deploy/test_pipeline_equality.py`` checks it.

``--pipeline`` choices: each scenario is written to a temporary TOML file
(``sim.scenario.scenario_to_toml``, which loads back equal) so suites of generated scenarios
run too; the avoidance controller is left out, since the in-process evaluation runs every
scenario open loop (the scenario's script or straight goal pursuit); fusion runs only when
``fused`` is evaluated. The launcher's output goes to stderr, so stdout has only the table.
A run that fails, or whose recording misses any message, is an error (exit 1) after the
JSON is written: its figures would not be the pipeline's.

Method selection: without ``--methods``, every classifier registered in the
``dynobs.classifiers`` entry-point group that can be created is used (one that fails is skipped
with a warning on stderr), plus ``fused`` when the fusion core imports. With ``--methods``,
exactly the listed ones run, ``fused`` only if listed, and any that fails is an error (exit 2).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from deploy.inprocess import avoidance_controller, run_scenario
from deploy.results import FUSED, RunResult, default_order, eval_json, format_table
from services.classifiers import registry
from services.classifiers.base import Classifier
from sim import suites
from sim.scenario import Scenario, ScenarioError, load_scenario

if TYPE_CHECKING:
    from deploy.run_plan import RunOptions

ClassifierFactory = Callable[[], Classifier]
FusionFactory = Callable[[], Any]
"""Returns a fresh ``services.fusion.core.Fusion``."""

SUITES = suites.SUITES
"""The suites of ``sim.suites`` (design §8 ``--suite NAME``; which are dev and which are
reported: docs/evaluation.md)."""
FUSION_RULES = ("track", "majority", "evidence", "weighted", "any", "unanimous")
"""The vote rules of services.fusion.core (not imported here: it is only needed to run)."""

EXIT_USAGE = 2
"""Bad arguments, unknown or broken methods, unreadable scenarios, unavailable features."""
EXIT_PIPELINE = 1
"""``--pipeline``: a service failed or the recording is incomplete."""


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


def _fusion_factory(rule: str | None = None) -> FusionFactory:
    from services.fusion.core import Fusion, FusionConfig

    if rule is None:
        return Fusion
    config = FusionConfig(vote_rule=rule)  # type: ignore[arg-type]  # checked in __post_init__
    return lambda: Fusion(config)


def resolve_methods(
    requested: Sequence[str] | None,
    warn: Callable[[str], None],
    fusion_rule: str | None = None,
) -> MethodSet:
    """Classifier factories for `requested` names, or for every registered one if None.

    A factory is tried once here so that a broken method is reported before any run starts.
    `fusion_rule` overrides fusion's default vote rule.
    """
    factories: dict[str, ClassifierFactory] = {}
    fusion: FusionFactory | None = None
    explicit = requested is not None
    names = list(requested) if requested is not None else [*default_order(), FUSED]
    for name in names:
        if name in factories or (name == FUSED and fusion is not None):
            continue
        try:
            if name == FUSED:
                fusion = _fusion_factory(fusion_rule)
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


def _creator(name: str) -> ClassifierFactory:
    return lambda: registry.create(name)


def suite_scenarios(name: str, count: int | None, seed: int | None) -> list[Scenario]:
    """The scenarios of suite `name` (``sim.suites.get_suite``; count/seed for the generated
    suites only)."""
    try:
        return suites.get_suite(name, count, seed)
    except ValueError as exc:  # ScenarioError is a ValueError too
        raise EvalError(f"--suite {name}: {exc}") from exc


def run_all(
    scenarios: Sequence[Scenario],
    methods: MethodSet,
    *,
    show_progress: bool | None = None,
    treat_all_static: bool = False,
) -> list[RunResult]:
    """Run every scenario with fresh method instances; a tqdm bar on stderr over scenarios.

    A goal-driven scenario runs closed loop when ``fused`` is evaluated: the avoidance
    controller steers from this run's fused tracks, ignoring their velocities with
    `treat_all_static`. Without fusion it runs open loop, as the pipeline does (there the
    controller's required input, the fused tracks, has no publisher). A scripted scenario always
    runs open loop. `show_progress` None shows the bar only when stderr is a terminal.
    """
    from tqdm import tqdm

    results = []
    disable = None if show_progress is None else not show_progress
    bar = tqdm(scenarios, desc="eval", unit="scenario", file=sys.stderr, disable=disable)
    for scenario in bar:
        bar.set_postfix_str(scenario.name)
        classifiers = [factory() for factory in methods.classifiers.values()]
        fusion = methods.fusion() if methods.fusion is not None else None
        controller = None
        if scenario.robot.goal is not None and fusion is not None:
            controller = avoidance_controller(scenario, treat_all_static=treat_all_static)
        results.append(
            run_scenario(scenario, classifiers, fusion=fusion, controller=controller)
        )
    return results


@dataclass(frozen=True)
class PipelineRun:
    """One scenario through the real processes: the recorded run and what went wrong."""

    scenario: str
    code: int
    """The launcher's exit status (0 = every service ran and exited cleanly)."""
    result: RunResult | None
    """The recording; None when the run did not finish."""
    missing: Mapping[str, Sequence[int]]
    """Streams with seqs the recorder never got (``truth`` or a method)."""

    @property
    def ok(self) -> bool:
        return self.code == 0 and self.result is not None and not self.missing


def pipeline_options(
    scenario_path: Path, methods: MethodSet, listen: str, **overrides: Any
) -> RunOptions:
    """The launcher options of one ``--pipeline`` run (see the module docstring)."""
    from deploy.graph import load_graph
    from deploy.run_plan import RunOptions

    services = {s.name for s in load_graph().services}
    # The launcher itself drops the controller for a scripted scene, and for any scene once
    # fusion is left out; a goal-driven scene with fusion runs closed loop, as in process.
    exclude = []
    if methods.fusion is None and "fusion" in services:
        exclude.append("fusion")
    return RunOptions(
        scenario=scenario_path,
        methods=list(methods.classifiers),
        realtime=False,
        listen=listen,
        exclude=tuple(exclude),
        status_interval_s=5.0,
        **overrides,
    )


def run_pipeline(
    scenarios: Sequence[Scenario],
    methods: MethodSet,
    *,
    listen: str,
    log: Any = None,
    **overrides: Any,
) -> list[PipelineRun]:
    """Run every scenario through the launcher in lockstep with a recorder, one at a time.

    `log` receives the launcher's output (default stderr); `overrides` go to
    :class:`deploy.launcher.RunOptions` (e.g. ``start_timeout_s``).
    """
    import contextlib
    import tempfile

    from deploy.launcher import execute
    from sim.scenario import scenario_to_toml

    runs = []
    for scenario in scenarios:
        with tempfile.TemporaryDirectory(prefix="dynobs-eval-") as tmp:
            path = Path(tmp) / f"{_file_stem(scenario.name)}.toml"
            path.write_text(scenario_to_toml(scenario), encoding="utf-8")
            opts = pipeline_options(path, methods, listen, **overrides)
            with contextlib.redirect_stdout(log if log is not None else sys.stderr):
                outcome = execute(opts)
        result = outcome.result
        if result is not None and result.scenario != scenario.name:
            raise RuntimeError(f"recorded {result.scenario!r} for scenario {scenario.name!r}")
        runs.append(PipelineRun(scenario.name, outcome.code, result, dict(outcome.missing)))
    return runs


def _file_stem(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name) or "scenario"


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``eval`` on the ``dynobs`` command's subparsers."""
    parser: argparse.ArgumentParser = subparsers.add_parser(
        "eval",
        help="score the methods against ground truth (design §7)",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--suite", choices=SUITES, help="a named scenario suite (default paper)")
    source.add_argument(
        "--scenario", nargs="+", action="extend", type=Path, metavar="FILE",
        help="scenario TOML files instead of a suite",
    )
    parser.add_argument("--count", type=int,
                        help="number of scenarios (generated suites: random, dev, families)")
    parser.add_argument("--seed", type=int,
                        help="generator seed (generated suites; seeds >= 1000 are dev data)")
    parser.add_argument(
        "--methods", type=_method_list, metavar="a,b,...",
        help="comma-separated methods (default: every registered classifier, plus fused)",
    )
    parser.add_argument("--json", type=Path, metavar="OUT", help="write the design §8 JSON here")
    parser.add_argument("--report", type=Path, metavar="DIR", help="write PNG plots + report.md")
    parser.add_argument(
        "--fusion-rule", choices=FUSION_RULES, default=None,
        help="fusion's vote rule (default: fusion's own default, track)",
    )
    parser.add_argument(
        "--treat-all-static", action="store_true",
        help="closed-loop scenes: the controller ignores track velocities (what classification "
        "buys)",
    )
    parser.add_argument(
        "--pipeline", action="store_true",
        help="run the real processes over Zenoh in lockstep (same result, much slower)",
    )
    parser.add_argument(
        "--listen", default=None, metavar="ENDPOINT",
        help="--pipeline: the embedded router's endpoint (default the launcher's)",
    )
    from deploy.bag_eval import add_bag_eval_arguments

    add_bag_eval_arguments(parser)  # --bag RAW [--labels LABELS]: a real recording (issue #11)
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
    if getattr(args, "bag", None) is not None:
        from deploy.bag_eval import run_bag_eval

        return run_bag_eval(args)
    try:
        if args.listen is not None and not args.pipeline:
            raise EvalError("--listen: only applies to --pipeline")
        scenarios = _scenarios(args)
        if not scenarios:
            raise EvalError("no scenarios to evaluate")
        methods = resolve_methods(
            args.methods, lambda text: print(text, file=sys.stderr), args.fusion_rule
        )
    except EvalError as exc:
        print(f"dynobs eval: error: {exc}", file=sys.stderr)
        return EXIT_USAGE

    problems: list[str] = []
    if args.pipeline:
        from deploy.recorder import describe_missing
        from transport.config import DEFAULT_ROUTER_ENDPOINT

        runs = run_pipeline(
            scenarios,
            methods,
            listen=args.listen or DEFAULT_ROUTER_ENDPOINT,
            treat_all_static=args.treat_all_static,
            fusion_rule=args.fusion_rule,
        )
        for r in runs:
            if r.code != 0:
                problems.append(f"{r.scenario}: the pipeline run failed (launcher exit {r.code})")
            if r.missing:
                problems.append(
                    f"{r.scenario}: incomplete recording:\n" + describe_missing(r.missing)
                )
        results = [r.result for r in runs if r.result is not None]
        if len(results) < len(runs):
            problems.append("scenarios without a recording are left out of the JSON")
    else:
        results = run_all(scenarios, methods, treat_all_static=args.treat_all_static)
    doc = eval_json(results, methods.names)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    if args.report is not None:
        from deploy.report import write_report

        write_report(args.report, doc, results)
    print(format_table(doc, results))
    for problem in problems:
        print(f"dynobs eval: error: {problem}", file=sys.stderr)
    return EXIT_PIPELINE if problems else 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``eval`` alone (``python -m deploy.evaluate ...``), without the dynobs CLI."""
    parser = argparse.ArgumentParser(prog="dynobs")
    add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["eval", *(argv if argv is not None else sys.argv[1:])])
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
