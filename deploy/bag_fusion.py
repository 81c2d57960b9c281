"""Fusion's settings on bag runs, one place for ``dynobs eval --bag`` (in process) and
``dynobs run --bag`` (the fusion node's ``[params]``), so both fuse alike (issue #11)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from services.bag.source import BagPlayback

DEFAULT_RULE = "evidence"
"""Fusion's vote rule on bag runs (decision: docs/decisions/bag-fusion.md)."""


def fusion_settings(playback: BagPlayback, rule: str | None = None) -> dict[str, Any]:
    """Fusion's config fields for a bag run (``--set`` names): the vote rule, the background
    model (for a moving scanner in its current frame, where it marks the robot's own body)
    and, for a moving scanner, the free-space gate (docs/decisions/bag-free-space-gate.md:
    on positive_1's parked scanner it cost recall and removed no false alarm). Duplicate
    suppression (the scenario default since docs/decisions/fusion-track-rule.md) stays off
    on bags: the bag figures were measured without it, and it is not measured on bags yet."""
    return {"vote_rule": rule or DEFAULT_RULE, "background.enabled": True,
            "background.follow_scanner": not playback.stationary,
            "free_space.enabled": not playback.stationary,
            "suppress_duplicates": False}


def make_fusion(playback: BagPlayback, rule: str | None = None) -> Any:
    """Fusion configured by :func:`fusion_settings`, through the node's own ``--set`` path."""
    from services.fusion.core import Fusion, FusionConfig
    from services.params import override

    return Fusion(override(FusionConfig(), fusion_settings(playback, rule)))
