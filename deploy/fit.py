"""``dynobs fit fusion``: fit fusion's evidence table and track model on dev scenes, into the
shipped files.

Held-out protocol (docs/evaluation.md): a number may be fitted on dev data only, so the
command refuses any suite that is not dev (``sim.suites.is_dev``: ``dev``, or a generated
suite with a seed >= 1000). Every scene runs in process (:func:`deploy.inprocess.run_scenario`)
open loop, with every default classifier and a fusion whose inputs are recorded: the reports
of the methods do not depend on fusion's table then, so the fit is not chasing itself
(:func:`deploy.fit_data.collect`). From those samples come the rows the fit reads
(:func:`deploy.fit_rows.make_rows`): the candidates of the random scenes, on which the table
is fitted (:func:`services.fusion.fit.fit_table`), then the track updates of every scene with
fusion voting by that table, on which the track model is fitted
(:func:`services.fusion.fit.fit_forest`). The table is written as TOML to ``--out`` (default
``services/fusion/evidence.toml``), the model as JSON to ``--track-out`` (default
``services/fusion/track_model.json``): the files fusion loads. The rows go to ``--rows-out``
(by default the shipped rows file, :data:`deploy.fit_rows.ROWS_FILE`, when the shipped table
and model are written).

``--from-rows [ROWS]`` refits from recorded rows without running any classifier (seconds
against minutes). ``tests/eval/test_fit.py`` refits the shipped files from the shipped rows
byte for byte, checks the rows of a few scenes against a fresh run, and checks on a small
suite that a fresh fit and a refit from its rows write the same files.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from deploy.fit_rows import FitRows

SHIPPED_ARGS = ("fusion", "--suite", "dev", "--count", "200", "--families", "50")
"""The arguments of ``dynobs fit`` that wrote the shipped ``evidence.toml``,
``track_model.json`` and rows: the table on 200 dev scenes, the track model on those and 50 dev
scenes of each failure-class family (decisions: docs/decisions/fusion-track-forest.md,
docs/decisions/fusion-fit-rows.md)."""


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``fit`` (with its one model, ``fusion``) on the ``dynobs`` subparsers."""
    parser: argparse.ArgumentParser = subparsers.add_parser(
        "fit", help="fit a number the code loads, on dev scenes only",
        description=__doc__.split("\n\n")[0] if __doc__ else None)
    sub = parser.add_subparsers(dest="what", metavar="WHAT", required=True)
    fusion = sub.add_parser("fusion", help="the fusion evidence table and track model "
                            "(services/fusion/evidence.toml)")
    fusion.add_argument("--suite", default="dev",
                        help="a dev suite: dev, or a generated suite with --seed >= 1000")
    fusion.add_argument("--count", type=int, default=None, help="scenes (default the suite's)")
    fusion.add_argument("--seed", type=int, default=None, help="generator seed (>= 1000)")
    fusion.add_argument("--families", type=int, default=0, metavar="N",
                        help="the track model also reads N scenes of each failure-class "
                        "family at the same dev seed (default 0)")
    fusion.add_argument("--out", type=Path, default=None,
                        help="where to write the table (default the shipped file)")
    fusion.add_argument("--track-out", type=Path, default=None,
                        help="where to write the track model (default the shipped file)")
    fusion.add_argument("--rows-out", type=Path, default=None,
                        help="where to write the rows fitted on (default the shipped rows "
                        "file when the shipped table and model are written, else none)")
    from deploy.fit_rows import ROWS_FILE

    fusion.add_argument("--from-rows", type=Path, nargs="?", const=ROWS_FILE, default=None,
                        metavar="ROWS", help="refit from recorded rows instead of running the "
                        "classifiers (default the shipped rows file)")
    fusion.set_defaults(func=run_fusion)
    from deploy import fit_cba, fit_controller_settings, fit_fusion_settings, fit_parked

    fit_cba.add_parser(sub)
    fit_controller_settings.add_parser(sub)
    fit_fusion_settings.add_parser(sub)
    fit_fusion_settings.add_forest_parser(sub)
    fit_parked.add_parser(sub)
    return parser


def table_toml(fit: Any, command: str, scenes: int) -> str:
    """The evidence file's text: the evidence rule's table (fixed order and rounding: the
    same fit gives the same bytes)."""
    lines = [
        "# The evidence rule's table (services/fusion/core.py), fitted on dev scenes only.",
        f"# Written by `{command}` (deploy/fit.py); do not edit by hand.",
        f"# {scenes} scenes, {fit.candidates} fused candidates ({fit.dynamic} dynamic), "
        f"mean log-loss {fit.log_loss:.4f}.",
        "[evidence]",
        f"bias = {fit.bias:.2f}",
        "",
        "[evidence.methods]",
    ]
    lines += [f"{m} = [{d:.2f}, {s:.2f}]" for m, (d, s) in fit.evidence.items()]
    return "\n".join(lines) + "\n"


def track_json(track: Any, command: str, scenes: int) -> str:
    """The track model file's text (services/fusion/track_model.py)."""
    return track.model.to_json([
        "The track rule's model (services/fusion/track_model.py), fitted on dev scenes only.",
        f"Written by `{command}` (deploy/fit.py); do not edit by hand.",
        f"{scenes} scenes, {track.updates} track updates ({track.dynamic} dynamic), "
        f"mean log-loss {track.log_loss:.4f}.",
    ])


def run_fusion(args: argparse.Namespace) -> int:
    """Carry out ``dynobs fit fusion``; exit 2 for a suite that is not dev or a bad rows file."""
    from deploy.fit_rows import ROWS_FILE, FitRows, fit_from_rows
    from services.fusion.core import EVIDENCE_FILE
    from services.fusion.track_model import TRACK_MODEL_FILE

    out = args.out if args.out is not None else EVIDENCE_FILE
    track_out = args.track_out if args.track_out is not None else TRACK_MODEL_FILE
    if args.from_rows is not None:
        if args.count is not None or args.seed is not None or args.families:
            print("dynobs fit fusion: --from-rows refits the recorded rows; --count, --seed "
                  "and --families are the recording's", file=sys.stderr)
            return 2
        try:
            rows = FitRows.read(args.from_rows)
            fit, track = fit_from_rows(rows)
        except ValueError as exc:
            print(f"dynobs fit fusion: --from-rows: {exc}", file=sys.stderr)
            return 2
    else:
        fresh = _fresh_rows(args)
        if fresh is None:
            return 2
        rows = fresh
        shipped = args.out is None and args.track_out is None
        rows_out = args.rows_out if args.rows_out is not None else ROWS_FILE if shipped else None
        if rows_out is not None:
            rows.write(rows_out)
        # Fitted from the rows as written, as --from-rows fits them: the table once more
        # (0.3 s; make_rows needed it for the track rows), so both paths give the same bytes.
        fit, track = fit_from_rows(rows)
    text = table_toml(fit, rows.command, len(rows.candidate_scenes))
    out.write_text(text, encoding="utf-8")
    track_out.write_text(track_json(track, rows.command, len(rows.track_scenes)),
                         encoding="utf-8")
    print(text, end="")
    print(f"# track model: {track.updates} updates ({track.dynamic} dynamic), mean log-loss "
          f"{track.log_loss:.4f}, {len(track.model.feature)} trees -> {track_out}")
    return 0


def _fresh_rows(args: argparse.Namespace) -> FitRows | None:
    """The fit's rows of the dev scenes `args` name, every classifier run over them; None
    (after saying why) when they are not dev data."""
    from deploy.fit_data import FIT_METHODS, collect
    from deploy.fit_rows import make_rows
    from sim.families import FAMILIES
    from sim.suites import DEV_SEED, get_suite, is_dev

    if args.families < 0:
        print(f"dynobs fit fusion: --families: must be >= 0, got {args.families}",
              file=sys.stderr)
        return None
    try:
        if not is_dev(args.suite, args.count, args.seed):
            raise ValueError(f"{args.suite!r} (seed {args.seed}) is not dev data: fit only on "
                             "dev (docs/evaluation.md)")
        scenarios = get_suite(args.suite, args.count, args.seed)
        if not scenarios:
            raise ValueError("no scenes to fit on")
        seed = DEV_SEED if args.seed is None else args.seed
        family_scenarios = [sc for f in FAMILIES
                            for sc in get_suite(f, args.families, seed)] if args.families else []
    except ValueError as exc:
        print(f"dynobs fit fusion: --suite: {exc}", file=sys.stderr)
        return None
    parts = ["dynobs fit fusion", "--suite", args.suite]
    parts += [] if args.count is None else ["--count", str(args.count)]
    parts += [] if args.seed is None else ["--seed", str(args.seed)]
    parts += [] if not args.families else ["--families", str(args.families)]
    methods = list(FIT_METHODS)
    return make_rows(" ".join(parts), scenarios, collect(scenarios, methods), family_scenarios,
                     collect(family_scenarios, methods), methods)
