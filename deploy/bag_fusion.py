"""The settings of bag runs, one place for ``dynobs eval --bag`` (in process) and ``dynobs
run --bag`` (the nodes' ``[params]``), so both classify and fuse alike (issue #11): fusion's
(:func:`fusion_settings`) and the classifiers' (:func:`classifier_settings`)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from services.bag.source import BagPlayback
    from services.classifiers.base import Classifier

LEG_WIDTH_M = 0.12
"""A leg's width as the laser sees it, for :data:`CBA_MAX_BEAM_SPACING_DEG`."""
LEG_RANGE_M = 5.0
"""The range out to which a leg must meet a beam in every scan: the paper's 100 px sensor
range at the default 20 px/m."""
CBA_MAX_BEAM_SPACING_DEG = math.degrees(2.0 * math.atan(LEG_WIDTH_M / 2.0 / LEG_RANGE_M))
"""The coarsest beam spacing both CBAs read a laser at (1.375 deg): ``beam_stride`` is the
largest whole number of the scan's beams within it (3 for leg_tracker's 0.35 deg lasers; 1
for anything coarser than 1.375 deg, such as the paper's 15 deg ring). Strides 1-3 measured
on positive_1 (docs/decisions/cba-laser-beam-stride.md)."""

DEFAULT_RULE = "evidence"
"""Fusion's vote rule on bag runs (decision: docs/decisions/bag-fusion.md)."""
PARKED_EVIDENCE_FILE = (Path(__file__).resolve().parents[1] / "services" / "fusion"
                        / "evidence_parked_laser.toml")
"""The evidence rule's table on bag runs of a parked scanner, fitted on positive_1's labels
by ``dynobs fit fusion-parked`` (deploy/fit_parked.py; docs/decisions/bag-evidence-table.md).
A moving scanner keeps the dev table (services/fusion/evidence.toml): its scans are nothing
like positive_1's."""


def fusion_settings(playback: BagPlayback, rule: str | None = None) -> dict[str, Any]:
    """Fusion's config fields for a bag run (``--set`` names): the vote rule, the background
    model (for a moving scanner in its current frame, where it marks the robot's own body)
    and, for a moving scanner, the free-space gate (docs/decisions/bag-free-space-gate.md:
    on positive_1's parked scanner it cost recall and removed no false alarm). A parked
    scanner's fusion takes the evidence table fitted on positive_1
    (:data:`PARKED_EVIDENCE_FILE`); a moving one keeps the dev table. Both suppress duplicate
    dynamic tracks: chosen on positive_1 for a parked scanner
    (docs/decisions/bag-evidence-table.md) and on simulated dev recordings of a moving laser
    for a moving one (docs/decisions/bag-moving-laser-dev.md)."""
    settings: dict[str, Any] = {
        "vote_rule": rule or DEFAULT_RULE, "background.enabled": True,
        "background.follow_scanner": not playback.stationary,
        "free_space.enabled": not playback.stationary,
        "suppress_duplicates": True}
    if playback.stationary:
        from services.fusion.core import load_evidence

        table, bias = load_evidence(PARKED_EVIDENCE_FILE)
        settings["evidence"] = {m: list(pair) for m, pair in table.items()}
        settings["evidence_bias"] = bias
    return settings


def make_fusion(playback: BagPlayback, rule: str | None = None,
                sets: Sequence[str] = ()) -> Any:
    """Fusion configured by :func:`fusion_settings`, through the node's own ``--set`` path;
    `sets` (``FIELD=VALUE``) apply after them, as later ``--set`` do."""
    from services.fusion.core import Fusion, FusionConfig
    from services.params import override

    return Fusion(override(override(FusionConfig(), fusion_settings(playback, rule)), sets))


def beam_stride(playback: BagPlayback) -> int:
    """Both CBAs' ``beam_stride`` for `playback`'s scans (:data:`CBA_MAX_BEAM_SPACING_DEG`)."""
    import numpy as np

    bearings = np.asarray(playback.scans[0].scan.bearings_rad, dtype=float)
    if bearings.size < 2:
        return 1
    spacing_deg = math.degrees(float(np.median(np.abs(np.diff(bearings)))))
    if not spacing_deg > 0:
        return 1
    return max(1, math.floor(CBA_MAX_BEAM_SPACING_DEG / spacing_deg))


def every_kth_beam(stride: int) -> str:
    """``every beam``, ``every second beam``, ..., ``every 21st beam``: a stride in words."""
    if stride <= 1:
        return "every beam"
    words = {2: "second", 3: "third", 4: "fourth", 5: "fifth"}
    last = {1: "st", 2: "nd", 3: "rd"}
    suffix = "th" if 10 <= stride % 100 <= 20 else last.get(stride % 10, "th")
    return f"every {words.get(stride, f'{stride}{suffix}')} beam"


def classifier_settings(playback: BagPlayback) -> dict[str, dict[str, Any]]:
    """Per classifier its config fields (``--set`` names) on a bag run: both CBAs' beam
    stride (:func:`beam_stride`); every other method runs on its defaults."""
    stride = beam_stride(playback)
    return {m: {"beam_stride": stride} for m in ("cba1", "cba2")}


def make_classifier(name: str, playback: BagPlayback) -> Classifier:
    """Classifier `name` configured by :func:`classifier_settings`: its default config with
    those fields overridden by ``services.params.override``, as the node applies ``--set``
    (``services.classifiers.node.build_classifier``)."""
    from services.classifiers import registry
    from services.params import override

    classifier = registry.create(name)
    sets: Mapping[str, Any] = classifier_settings(playback).get(name, {})
    if not sets:
        return classifier
    return type(classifier)(config=override(classifier.config, sets))  # type: ignore[attr-defined, call-arg]
