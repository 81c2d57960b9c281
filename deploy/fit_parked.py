"""``dynobs fit fusion-parked``: fusion's evidence table for a parked laser scanner, fitted on
the labelled scans of positive_1 only (issue #11), into the file bag runs load.

The shipped table (``services/fusion/evidence.toml``) is fitted on simulated dev scenes: a
sonar ring on a moving robot. On a parked laser the methods err differently (STA reads
every beam, and no self-motion disturbs a beam's history), and that table left fused at
recall 0.68 on positive_1. This command fits the same naive-Bayes table
(:func:`services.fusion.fit.fit_table`, the evidence rule's model) on real scans instead:

1. every classifier runs once over the recording in process (:func:`deploy.bag_eval.run_inprocess`,
   no fusion, with bag runs' classifier settings: :func:`deploy.bag_fusion.make_classifier`),
   and its reports are written to ``--reports`` (a gzipped JSON of every scan's pose and of
   each method's (x, y, label) on the labelled scans);
2. fusion's candidates are built from those reports as fusion builds them
   (:func:`services.fusion.core.associate`, :func:`services.fusion.fit.vote_row`); a candidate
   the causal background model marks (fusion votes those static whatever the table says,
   docs/decisions/bag-background-model.md) is left out;
3. on each labelled scan a candidate's truth is the label rule's (docs/protocol.md,
   :func:`sim.label_scoring.output_classes`): dynamic when it would be a hit, static when it
   would be a false alarm, not used in between; unlabelled scans are not used;
4. the table is fitted, rounded, and written to ``--out`` (default
   :data:`deploy.bag_fusion.PARKED_EVIDENCE_FILE`).

Held out: the command refuses ``positive_2`` (reported only, never fitted on). ``--from-reports``
fits from a reports file without running the classifiers: ``tests/bag/test_fit_parked.py``
refits from the shipped reports and compares the table byte for byte, and checks the shipped
reports against a fresh run of every classifier over the recording's first scans (the whole
run takes over a minute). Decision: docs/decisions/bag-evidence-table.md.
"""

from __future__ import annotations

import argparse
import gzip
import json
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from deploy.fit_data import FIT_METHODS

if TYPE_CHECKING:
    from deploy.bag_eval import BagRun
    from services.bag.source import BagPlayback
    from services.fusion.fit import EvidenceFit

REPO = Path(__file__).resolve().parents[1]
REPORTS_FILE = REPO / "docs" / "eval" / "bags" / "positive_1_reports.json.gz"
"""The shipped reports of every classifier on positive_1 (step 1), refitted by the test."""
HELD_OUT = ("positive_2",)
"""Recordings only reported (their stems): the fit refuses them."""
PLACES_PX = 3
"""Decimals of the reports' coordinates in the file (a thousandth of a px, 0.05 mm at 20 px/m:
far below any gate, so the candidates are the same; the fit reads the file's values)."""


@dataclass(frozen=True)
class ReportLog:
    """Step 1's output: the pose of every scan, and each method's reports on the scans the
    fit reads (the labelled ones)."""

    methods: tuple[str, ...]
    poses: tuple[tuple[float, float, float, float], ...]
    """(x px, y px, theta rad, omega rad/sample) of every scan."""
    reports: Mapping[str, Mapping[int, tuple[tuple[float, float, str], ...]]]
    """Method -> seq -> its objects as (x px, y px, label), rounded to PLACES_PX."""

    @classmethod
    def of(cls, run: BagRun, seqs: Sequence[int]) -> ReportLog:
        def objects(found: Sequence[Any]) -> tuple[tuple[float, float, str], ...]:
            return tuple((round(float(d.center[0]), PLACES_PX),
                          round(float(d.center[1]), PLACES_PX), str(d.label)) for d in found)

        return cls(run.methods,
                   tuple((p.x, p.y, p.theta_rad, p.omega_rad) for p in run.poses),
                   {m: {q: objects(run.detections[m][q]) for q in sorted(seqs)
                        if q < len(run.poses)} for m in run.methods})

    def write(self, path: Path) -> None:
        """Gzipped JSON, the same bytes for the same reports (no timestamp in the header)."""
        doc = {"methods": list(self.methods), "poses": self.poses,
               "reports": {m: {str(q): v for q, v in r.items()} for m, r in self.reports.items()}}
        data = json.dumps(doc, separators=(",", ":")).encode("utf-8")
        path.write_bytes(gzip.compress(data, mtime=0))

    @classmethod
    def read(cls, path: Path) -> ReportLog:
        try:
            doc = json.loads(gzip.decompress(path.read_bytes()))
            methods = tuple(str(m) for m in doc["methods"])
            poses = tuple(tuple(float(v) for v in p) for p in doc["poses"])
            reports = {m: {int(q): tuple((float(x), float(y), str(lab)) for x, y, lab in scan)
                           for q, scan in doc["reports"][m].items()} for m in methods}
        except (OSError, EOFError, gzip.BadGzipFile, ValueError, KeyError, TypeError,
                AttributeError) as exc:
            raise ValueError(f"{path}: not a reports file of dynobs fit fusion-parked: "
                             f"{exc}") from None
        if any(q >= len(poses) for r in reports.values() for q in r):
            raise ValueError(f"{path}: reports of scans beyond its {len(poses)} poses")
        return cls(methods, poses, reports)  # type: ignore[arg-type]


def collect(playback: BagPlayback, seqs: Sequence[int],
            methods: Sequence[str] = FIT_METHODS) -> ReportLog:
    """Step 1: every classifier of `methods` over the whole recording, in process; the reports
    of `seqs` kept."""
    from deploy.bag_eval import run_inprocess
    from deploy.bag_fusion import make_classifier

    return ReportLog.of(
        run_inprocess(playback, [make_classifier(m, playback) for m in methods]), seqs)


def parked_rows(log: ReportLog, playback: BagPlayback, labels: Mapping[int, Any]
                ) -> tuple[Any, Any]:
    """Steps 2 and 3: the (N, 2M) design matrix and (N,) truth of the labelled candidates."""
    import numpy as np

    from deploy.bag_eval import in_scanner_m
    from deploy.bag_fusion import fusion_settings
    from services.background import BackgroundModel
    from services.fusion.core import FusionConfig, associate
    from services.fusion.fit import vote_row
    from services.params import override
    from services.types import Detection, PoseEstimate
    from sim.label_scoring import LabelRule, output_classes

    # Bag runs' fusion settings (its background model, gate and vote conventions); the table
    # being fitted plays no part in the rows.
    config = override(FusionConfig(), fusion_settings(playback))
    background = BackgroundModel(config.background)
    rule = LabelRule()
    rows: list[Any] = []
    truth: list[float] = []
    for seq, bag_scan in enumerate(playback.scans):
        x, y, theta, omega = log.poses[seq]
        pose = PoseEstimate(x, y, theta, omega_rad=omega)
        background.add(bag_scan.scan, pose)  # as fusion's, causal: scans 0..seq
        if seq not in labels:
            continue
        reports = {m: [Detection((cx, cy), lab, 1.0)  # type: ignore[arg-type]
                       for cx, cy, lab in log.reports[m][seq]] for m in log.methods}
        candidates = associate(reports, config.association_gate_px)
        if not candidates:
            continue
        centers = np.array([c for c, _ in candidates])
        on_background = background.on_background(centers, pose)
        hit, far = output_classes(in_scanner_m(centers, pose, playback.px_per_m),
                                  labels[seq], rule)
        rotating = abs(omega) > config.rotation_threshold_rad
        for (_, members), bg, is_hit, is_far in zip(candidates, on_background, hit, far,
                                                    strict=True):
            if bg or not (is_hit or is_far):
                continue
            rows.append(vote_row(members, sorted(reports), log.methods, config, rotating))
            truth.append(1.0 if is_hit else 0.0)
    return np.array(rows).reshape(-1, 2 * len(log.methods)), np.array(truth)


def fit(log: ReportLog, playback: BagPlayback, labels: Mapping[int, Any]) -> EvidenceFit:
    """Step 4's table."""
    from services.fusion.core import FusionConfig
    from services.fusion.fit import fit_table

    X, y = parked_rows(log, playback, labels)
    return fit_table(X, y, log.methods, FusionConfig())


def table_toml(result: EvidenceFit, command: str, scans: int, frames: int) -> str:
    """The parked-laser evidence file (fixed order and rounding: same fit, same bytes)."""
    lines = [
        "# The evidence rule's table for a parked laser scanner (deploy/bag_fusion.py),",
        "# fitted on the labelled scans of positive_1 only; positive_2 is held out.",
        f"# Written by `{command}` (deploy/fit_parked.py); do not edit by hand.",
        f"# {scans} scans, {frames} labelled; {result.candidates} candidates off the "
        f"background ({result.dynamic} dynamic), mean log-loss {result.log_loss:.4f}.",
        "[evidence]",
        f"bias = {result.bias:.2f}",
        "",
        "[evidence.methods]",
    ]
    lines += [f"{m} = [{d:.2f}, {s:.2f}]" for m, (d, s) in result.evidence.items()]
    return "\n".join(lines) + "\n"


def add_parser(sub: Any) -> None:
    """Register ``fit fusion-parked`` on the ``fit`` subparsers."""
    from deploy.bag_fusion import PARKED_EVIDENCE_FILE

    p = sub.add_parser("fusion-parked", help="the evidence table of bag runs of a parked "
                       "laser, on positive_1's labels (services/fusion/evidence_parked_laser.toml)")
    p.add_argument("--bag", type=Path, default=REPO.parent / "shared" / "data" / "leg_tracker"
                   / "positive_1.bag", help="the raw recording (default ../shared's positive_1)")
    p.add_argument("--labels", type=Path, default=None,
                   help="its labels (default: BAG's name with _labels)")
    p.add_argument("--reports", type=Path, default=REPORTS_FILE,
                   help="where the classifiers' reports are written (or read)")
    p.add_argument("--from-reports", action="store_true",
                   help="fit from --reports instead of running the classifiers")
    p.add_argument("--out", type=Path, default=PARKED_EVIDENCE_FILE)
    p.set_defaults(func=run_parked)


def run_parked(args: argparse.Namespace) -> int:
    """Carry out ``dynobs fit fusion-parked``; exit 2 for a held-out or unusable recording."""
    from deploy.bag_eval import load_labels
    from services.bag.reader import BagError
    from services.bag.source import BagConfig, load_bag

    labels_path = args.labels or args.bag.with_name(f"{args.bag.stem}_labels.bag")
    try:
        if args.bag.stem in HELD_OUT or labels_path.stem.removesuffix("_labels") in HELD_OUT:
            raise ValueError(f"{args.bag.stem} is held out: reported only, never fitted on")
        playback = load_bag(BagConfig(path=args.bag))
        if not playback.stationary:
            raise ValueError(f"{args.bag}: the scanner moves; this table is for a parked one")
        labels, _ = load_labels(labels_path, playback)
        log = (ReportLog.read(args.reports) if args.from_reports
               else collect(playback, sorted(labels)))
        if len(log.poses) != len(playback.scans) or any(
                set(r) != set(labels) for r in log.reports.values()):
            raise ValueError(f"{args.reports}: not the reports of {args.bag.name}'s "
                             f"{len(playback.scans)} scans and {len(labels)} labelled ones")
        result = fit(log, playback, labels)
    except (BagError, ValueError) as exc:
        print(f"dynobs fit fusion-parked: error: {exc}", file=sys.stderr)
        return 2
    if not args.from_reports:
        log.write(args.reports)
    command = "dynobs fit fusion-parked"
    text = table_toml(result, command, len(playback.scans), len(labels))
    args.out.write_text(text, encoding="utf-8")
    print(text, end="")
    return 0
