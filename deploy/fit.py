"""``dynobs fit fusion``: fit fusion's evidence table and track model on dev scenes, into the
shipped file.

Held-out protocol (docs/evaluation.md): a number may be fitted on dev data only, so the
command refuses any suite that is not dev (``sim.suites.is_dev``: ``dev``, or a generated
suite with a seed >= 1000). Every scene runs in process (:func:`deploy.inprocess.run_scenario`)
open loop, with every default classifier and a fusion whose inputs are recorded: the reports
of the methods do not depend on fusion's table then, so the fit is not chasing itself
(:func:`deploy.fit_data.collect`). The table comes from
:func:`services.fusion.fit.fit_evidence`, then the track model from
:func:`services.fusion.fit.fit_track_model`. The table is written as TOML to ``--out``
(default ``services/fusion/evidence.toml``), the model as JSON to ``--track-out`` (default
``services/fusion/track_model.json``): the files fusion loads.

``tests/eval/test_fit.py`` reruns the shipped command (:data:`SHIPPED_ARGS`) and compares
its output with the shipped files byte for byte.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

SHIPPED_ARGS = ("fusion", "--suite", "dev", "--count", "60", "--families", "12")
"""The arguments of ``dynobs fit`` that wrote the shipped ``evidence.toml`` and
``track_model.json``: the table on 60 dev scenes, the track model on those and 12 dev scenes
of each failure-class family (decision: docs/decisions/fusion-track-forest.md)."""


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
    fusion.set_defaults(func=run_fusion)
    from deploy import fit_cba, fit_fusion_settings, fit_parked

    fit_cba.add_parser(sub)
    fit_fusion_settings.add_parser(sub)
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
    """Carry out ``dynobs fit fusion``; exit 2 for a suite that is not dev."""
    from deploy.fit_data import FIT_METHODS, collect
    from services.fusion.core import EVIDENCE_FILE
    from services.fusion.fit import fit_evidence, fit_track_model
    from services.fusion.track_model import TRACK_MODEL_FILE
    from sim.families import FAMILIES
    from sim.suites import DEV_SEED, get_suite, is_dev

    if args.families < 0:
        print(f"dynobs fit fusion: --families: must be >= 0, got {args.families}",
              file=sys.stderr)
        return 2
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
        return 2
    methods = list(FIT_METHODS)
    scenes = collect(scenarios, methods)
    fit = fit_evidence([s for scene in scenes for s in scene], methods)
    track = fit_track_model([*scenes, *collect(family_scenarios, methods)], fit)
    parts = ["dynobs fit fusion", "--suite", args.suite]
    parts += [] if args.count is None else ["--count", str(args.count)]
    parts += [] if args.seed is None else ["--seed", str(args.seed)]
    parts += [] if not args.families else ["--families", str(args.families)]
    command = " ".join(parts)
    text = table_toml(fit, command, len(scenarios))
    out = args.out if args.out is not None else EVIDENCE_FILE
    out.write_text(text, encoding="utf-8")
    track_out = args.track_out if args.track_out is not None else TRACK_MODEL_FILE
    track_out.write_text(track_json(track, command, len(scenarios) + len(family_scenarios)),
                         encoding="utf-8")
    print(text, end="")
    print(f"# track model: {track.updates} updates ({track.dynamic} dynamic), mean log-loss "
          f"{track.log_loss:.4f}, {len(track.model.feature)} trees -> {track_out}")
    return 0
