"""Fusion's settings on bag runs, one place for ``dynobs eval --bag`` (in process) and
``dynobs run --bag`` (the fusion node's ``[params]``), so both fuse alike (issue #11)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from services.bag.source import BagPlayback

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
    (:data:`PARKED_EVIDENCE_FILE`) and duplicate suppression (docs/decisions/bag-evidence-table.md,
    chosen on positive_1); a moving one keeps the dev table and no suppression, as measured
    on negative_2 (docs/decisions/bag-fusion.md)."""
    settings: dict[str, Any] = {
        "vote_rule": rule or DEFAULT_RULE, "background.enabled": True,
        "background.follow_scanner": not playback.stationary,
        "free_space.enabled": not playback.stationary,
        "suppress_duplicates": playback.stationary}
    if playback.stationary:
        from services.fusion.core import load_evidence

        table, bias = load_evidence(PARKED_EVIDENCE_FILE)
        settings["evidence"] = {m: list(pair) for m, pair in table.items()}
        settings["evidence_bias"] = bias
    return settings


def make_fusion(playback: BagPlayback, rule: str | None = None) -> Any:
    """Fusion configured by :func:`fusion_settings`, through the node's own ``--set`` path."""
    from services.fusion.core import Fusion, FusionConfig
    from services.params import override

    return Fusion(override(FusionConfig(), fusion_settings(playback, rule)))
