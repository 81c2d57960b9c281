"""``dynobs eval --bag RAW [--labels LABELS]``: every method and fusion on a real recording.

The cores run in one process, per scan exactly what the nodes do over Zenoh (as
:mod:`deploy.inprocess` does for a scenario): the bag source's scan and odometry increment
(:mod:`services.bag.source`), ``MapBuilder.update`` from the start pose (0, 0, 0), the feature
extractor on this scan's window rows, every classifier on its observation
(:func:`services.convert.observation`), fusion on the reports with this scan and pose (its
background model, :mod:`services.background`, is on for a stationary scanner). Fusion's and
the classifiers' configs are built by :func:`deploy.bag_fusion.fusion_settings` and
:func:`deploy.bag_fusion.classifier_settings` (both CBAs' beam stride) as ``--set`` items, the
same ones the launcher passes the nodes of ``dynobs run --bag``, so ``--pipeline`` (the real
processes in lockstep, scored from the run's MCAP recording) gives the same counts.

Scoring (:mod:`sim.label_scoring`, metres in the scanner's frame at each scan):

- with ``--labels`` (leg_tracker-style: ``/leg_cluster_positions`` PoseArrays with the
  ``/training_scan`` LaserScans they were cut from), recall, false alarms per frame,
  precision and F1 by the label rule;
- always: dynamic outputs per scan; for a stationary scanner also those *on the static
  structure*, a background model fitted on the whole recording (the scoring use of
  :class:`services.background.BackgroundModel`; for an unlabelled recording these are the false
  alarms). Where nothing moves (``negative_2``) every dynamic output is a false alarm.

The JSON (``--json``) holds no timings, so two runs write identical files; the table adds
ms per scan. STA's reading of a laser (every beam a sensor, ``services/classifiers/sta/laser.py``)
and the CBAs' beam stride are named in the table and the JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from deploy.bag_fusion import (
    classifier_settings,
    every_kth_beam,
    fusion_settings,
    make_classifier,
    make_fusion,
)
from deploy.results import FUSED, default_order
from services.background import BackgroundConfig, BackgroundModel
from services.bag.reader import BagError, read_pose_arrays
from services.bag.source import BagConfig, BagPlayback, load_bag
from services.classifiers.base import Classifier, classify_within_budget
from services.types import Detection, PoseEstimate
from sim.label_scoring import LabelRule, count_outputs, score_labelled

LABEL_POSES = "/leg_cluster_positions"
LABEL_SCANS = "/training_scan"
STATIC_STRUCTURE = BackgroundConfig(enabled=True, min_fraction=0.2, min_count=20)
"""Scoring: a (beam, range) cell that echoed in a fifth of all the scans of the recording is
static structure (decision: docs/decisions/bag-background-model.md)."""


@dataclass(frozen=True)
class BagRun:
    """One played recording: per method and scan the detections, and the pose per scan."""

    methods: tuple[str, ...]
    stamps_s: tuple[float, ...]
    poses: tuple[PoseEstimate, ...]
    detections: Mapping[str, tuple[tuple[Detection, ...], ...]]
    compute_ms: Mapping[str, tuple[float, ...]]
    over_budget: Mapping[str, int] = field(default_factory=dict)
    """Per method the scans it refused as over its budget (scored as seeing nothing)."""


def run_inprocess(playback: BagPlayback, classifiers: Sequence[Classifier],
                  fusion: Any = None) -> BagRun:
    """Every scan through the map builder, the features, `classifiers` and `fusion`."""
    from services.convert import observation, track_to_detection, window_points_xy
    from services.features.core import extract_features
    from services.odometry.core import MapBuilder, MapBuilderConfig

    names = [c.name for c in classifiers] + ([FUSED] if fusion is not None else [])
    for c in classifiers:
        c.reset()
    if fusion is not None:
        fusion.reset()
    mapper = MapBuilder(MapBuilderConfig())
    dets: dict[str, list[tuple[Detection, ...]]] = {n: [] for n in names}
    ms: dict[str, list[float]] = {n: [] for n in names}
    poses: list[PoseEstimate] = []
    over: dict[str, int] = {}
    for seq, (bag_scan, inc) in enumerate(zip(playback.scans, playback.increments, strict=True)):
        scan = bag_scan.scan
        pose, window = mapper.update(seq, float(inc[0]), float(inc[1]), scan, float(inc[2]))
        poses.append(pose)
        segments = extract_features(scan, window_points_xy(window, seq, scan.ranges_px.shape[0]))
        values = {"scan": scan, "pose": pose, "points": window, "features": segments}
        this: dict[str, tuple[Detection, ...]] = {}
        for c in classifiers:
            started = time.perf_counter()
            got = classify_within_budget(c, observation(seq, c.inputs, values))
            if got is None:  # over budget: counted, scored as a scan that saw nothing
                over[c.name] = over.get(c.name, 0) + 1
            found = tuple(got or ())
            ms[c.name].append((time.perf_counter() - started) * 1000.0)
            dets[c.name].append(found)
            this[c.name] = found
        if fusion is not None:
            started = time.perf_counter()
            tracks = fusion.update(this, pose.omega_rad, scan=scan, pose=pose)
            ms[FUSED].append((time.perf_counter() - started) * 1000.0)
            dets[FUSED].append(tuple(track_to_detection(t) for t in tracks))
    return BagRun(tuple(names), tuple(float(s) for s in playback.stamps_s), tuple(poses),
                  {n: tuple(v) for n, v in dets.items()}, {n: tuple(v) for n, v in ms.items()},
                  over)


def run_from_recording(path: Path, playback: BagPlayback) -> BagRun:
    """The same from the MCAP recording of ``dynobs run --bag ... --record``: reports, tracks
    (every track a Detection, as the recorder scores them) and poses by seq."""
    from deploy.record import read_recording
    from protocol import ObjectReport, Pose, Tracks, decode
    from services.convert import pose_to_estimate, reported_to_detection, track_to_detection

    n = len(playback.scans)
    found: dict[str, dict[int, tuple[Detection, ...]]] = {}
    poses: dict[int, PoseEstimate] = {}
    for rec in read_recording(path):
        try:
            msg = decode(rec.payload)
        except Exception:
            continue
        if isinstance(msg, ObjectReport):
            found.setdefault(msg.method, {})[msg.seq] = tuple(
                reported_to_detection(o) for o in msg.objects)
        elif isinstance(msg, Tracks):
            found.setdefault(FUSED, {})[msg.seq] = tuple(track_to_detection(t)
                                                        for t in msg.tracks)
        elif isinstance(msg, Pose):
            poses[msg.seq] = pose_to_estimate(msg)
    order = [m for m in default_order() if m in found] + sorted(
        m for m in found if m not in default_order() and m != FUSED)
    names = tuple(order + ([FUSED] if FUSED in found else []))
    zero = PoseEstimate(0.0, 0.0, 0.0)
    return BagRun(names, tuple(float(s) for s in playback.stamps_s),
                  tuple(poses.get(i, zero) for i in range(n)),
                  {m: tuple(found[m].get(i, ()) for i in range(n)) for m in names},
                  {m: () for m in names})


def in_scanner_m(xy_px: np.ndarray, pose: PoseEstimate, px_per_m: float) -> np.ndarray:
    """(K, 2) world px -> metres in the scanner's frame at `pose` (the label rule's frame)."""
    c, s = math.cos(pose.theta_rad), math.sin(pose.theta_rad)
    dx, dy = xy_px[:, 0] - pose.x, xy_px[:, 1] - pose.y
    out: np.ndarray = np.column_stack([c * dx + s * dy, -s * dx + c * dy]) / px_per_m
    return out


def dynamic_outputs_m(run: BagRun, method: str, px_per_m: float) -> dict[int, np.ndarray]:
    """Seq -> (K, 2) the method's dynamic outputs in metres, in the scanner's frame at that
    scan (world px through the scan's pose)."""
    out: dict[int, np.ndarray] = {}
    for seq, found in enumerate(run.detections[method]):
        xy = np.array([d.center for d in found if d.label == "dynamic"],
                      dtype=np.float64).reshape(-1, 2)
        if xy.shape[0] == 0:
            continue
        out[seq] = in_scanner_m(xy, run.poses[seq], px_per_m)
    return out


def load_labels(path: Path, playback: BagPlayback) -> tuple[dict[int, np.ndarray], int]:
    """Seq -> (L, 2) labelled legs (m) for the played scans whose header stamp a label has;
    and how many labels matched no played scan (outside ``--scans``, or foreign)."""
    by_stamp = {round(s.stamp_s, 6): seq for seq, s in enumerate(playback.scans)}
    out: dict[int, np.ndarray] = {}
    unmatched = 0
    for stamp, legs in read_pose_arrays(path, LABEL_POSES, LABEL_SCANS):
        seq = by_stamp.get(round(stamp, 6))
        if seq is None or legs.shape[0] == 0:
            unmatched += 1
            continue
        out[seq] = legs
    return out, unmatched


def score_run(run: BagRun, playback: BagPlayback, labels: Mapping[int, np.ndarray] | None
              ) -> dict[str, dict[str, Any]]:
    """Per method: the label score (when labelled), dynamic outputs per scan and, for a
    stationary scanner, those on the static structure per scan."""
    n = len(playback.scans)
    static = (BackgroundModel(STATIC_STRUCTURE).fit(s.scan for s in playback.scans)
              if playback.stationary else None)
    out: dict[str, dict[str, Any]] = {}
    for method in run.methods:
        outputs = dynamic_outputs_m(run, method, playback.px_per_m)
        total, per_scan = count_outputs(outputs, n)
        row: dict[str, Any] = {"scans": n, "dynamic": total,
                               "dynamic_per_scan": round(per_scan, 6)}
        if static is not None:
            on = sum(int(static.on_background(xy * playback.px_per_m).sum())
                     for xy in outputs.values())
            row["on_static"] = on
            row["on_static_per_scan"] = round(on / n, 6) if n else 0.0
        if labels is not None:
            row.update({k: (round(v, 6) if isinstance(v, float) else v)
                        for k, v in score_labelled(outputs, labels, LabelRule()).as_dict().items()})
        out[method] = row
    return out


def sta_reading() -> str:
    """How STA reads a laser, as the table and JSON name it."""
    from services.classifiers.sta.laser import LaserConfig

    cfg = LaserConfig()
    return (f"virtual sonars ({cfg.sector_deg:g} deg sectors, minimum range)"
            if cfg.mode == "virtual-sonars" else "every beam a sensor")


def eval_doc(playback: BagPlayback, labels_path: Path | None, metrics: Mapping[str, Any],
             unmatched: int, rule: str | None) -> dict[str, Any]:
    return {
        "bag": {k: (Path(str(v)).name if k == "bag" else v)
                for k, v in playback.describe().items()},
        "labels": Path(labels_path).name if labels_path is not None else None,
        "labels_unmatched": unmatched,
        "rule": {"person_hit_m": LabelRule.person_hit_m, "leg_hit_m": LabelRule.leg_hit_m,
                 "false_alarm_m": LabelRule.false_alarm_m, "skip_first": LabelRule.skip_first},
        "fusion": fusion_settings(playback, rule),
        "classifiers": classifier_settings(playback),
        "sta_laser": sta_reading(),
        "methods": list(metrics),
        "metrics": dict(metrics),
    }


def _cba_reading(doc: Mapping[str, Any]) -> str:
    if not {"cba1", "cba2"} & set(doc.get("methods", ())):
        return ""
    stride = doc.get("classifiers", {}).get("cba1", {}).get("beam_stride", 1)
    return f"; cba1 and cba2 read {every_kth_beam(stride)}" if stride > 1 else ""


def format_bag_table(doc: Mapping[str, Any], run: BagRun | None = None) -> str:
    """The score table: one row per method and fused."""
    labelled = doc["labels"] is not None
    head = ["method", "scans", "dyn/scan"]
    if doc["bag"]["stationary"]:
        head.append("on static/scan")
    if labelled:
        head += ["frames", "recall", "FA/frame", "precision", "F1"]
    head.append("ms/scan")
    lines = [f"{doc['bag']['bag']}: {doc['bag']['scans']} scans of {doc['bag']['scan_topic']}, "
             f"odometry {doc['bag']['odometry']}; sta reads the laser as {doc['sta_laser']}"
             + _cba_reading(doc),
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for method, m in doc["metrics"].items():
        cells = [method, str(m["scans"]), f"{m['dynamic_per_scan']:.3f}"]
        if doc["bag"]["stationary"]:
            cells.append(f"{m['on_static_per_scan']:.3f}")
        if labelled:
            cells += [str(m["frames"]), f"{m['recall']:.2f}", f"{m['fa_per_frame']:.3f}",
                      f"{m['precision']:.2f}", f"{m['f1']:.2f}"]
        ms = run.compute_ms.get(method, ()) if run is not None else ()
        cells.append(f"{float(np.mean(ms)):.2f}" if len(ms) else "-")
        lines.append("| " + " | ".join(cells) + " |")
    for method, n in sorted((run.over_budget if run is not None else {}).items()):
        lines.append(f"{method}: {n} scans over its budget, scored as seeing nothing")
    return "\n".join(lines)


def add_bag_eval_arguments(parser: argparse.ArgumentParser) -> None:
    """``--bag`` and its options on ``dynobs eval``."""
    from services.bag.node import add_bag_arguments

    add_bag_arguments(parser)
    parser.add_argument("--labels", type=Path, default=None, metavar="LABELS",
                        help="--bag: leg_tracker-style labels (PoseArrays of legs per scan)")


def _classifiers(methods: Sequence[str] | None, playback: BagPlayback
                 ) -> tuple[list[Classifier], bool]:
    """The classifiers to run (with the bag run's settings) and whether fusion runs:
    `methods`, or every registered one (as ``dynobs eval``) plus fused; ValueError naming one
    that cannot be created."""
    names = list(methods) if methods is not None else [*default_order(), FUSED]
    out = []
    for name in names:
        if name == FUSED:
            continue
        try:
            out.append(make_classifier(name, playback))
        except Exception as exc:
            if methods is not None:
                raise ValueError(f"method {name!r} is not available: {exc}") from exc
            print(f"warning: skipping {name}: {exc}", file=sys.stderr)
    return out, FUSED in names


def evaluate_bag(config: BagConfig, labels_path: Path | None, methods: Sequence[str] | None,
                 *, rule: str | None = None, pipeline: bool = False, listen: str | None = None
                 ) -> tuple[dict[str, Any], BagRun]:
    """Play, run and score one recording; BagError / ValueError for unusable input."""
    playback = load_bag(config)
    labels, unmatched = (load_labels(labels_path, playback) if labels_path is not None
                         else (None, 0))
    classifiers, fused = _classifiers(methods, playback)
    if pipeline:
        run = _pipeline(config, playback, [c.name for c in classifiers], fused, rule, listen)
    else:
        run = run_inprocess(playback, classifiers, make_fusion(playback, rule) if fused else None)
    metrics = score_run(run, playback, labels)
    return eval_doc(playback, labels_path, metrics, unmatched, rule), run


def _pipeline(config: BagConfig, playback: BagPlayback, methods: list[str], fused: bool,
              rule: str | None, listen: str | None) -> BagRun:
    import contextlib
    import tempfile

    from deploy.launcher import execute
    from deploy.run_plan import RunOptions
    from transport.config import DEFAULT_ROUTER_ENDPOINT

    with tempfile.TemporaryDirectory(prefix="dynobs-bag-") as tmp:
        record = Path(tmp) / "run.mcap"
        opts = RunOptions(bag=config, methods=methods, record=record, score=False,
                          listen=listen or DEFAULT_ROUTER_ENDPOINT, fusion_rule=rule,
                          exclude=() if fused else ("fusion",), status_interval_s=5.0)
        with contextlib.redirect_stdout(sys.stderr):
            outcome = execute(opts)
        if outcome.code != 0:
            raise ValueError(f"the pipeline run failed (launcher exit {outcome.code})")
        return run_from_recording(record, playback)


def run_bag_eval(args: argparse.Namespace) -> int:
    """``dynobs eval --bag``; exit 2 for unusable input, naming the file and topic."""
    from services.bag.node import bag_config_from_args

    try:
        if args.suite or args.scenario:
            raise ValueError("--bag: not with --suite or --scenario")
        config = bag_config_from_args(args)
        doc, run = evaluate_bag(config, args.labels, args.methods, rule=args.fusion_rule,
                                pipeline=args.pipeline, listen=args.listen)
    except (BagError, ValueError) as exc:
        print(f"dynobs eval: error: {exc}", file=sys.stderr)
        return 2
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    print(format_bag_table(doc, run))
    return 0
