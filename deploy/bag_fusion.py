"""Fusion's settings on bag runs, one place for ``dynobs eval --bag`` (in process) and
``dynobs run --bag`` (the fusion node's ``[params]``), so both fuse alike (issue #11)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from services.bag.source import BagPlayback

DEFAULT_RULE = "evidence"
"""Fusion's vote rule on bag runs (decision: docs/decisions/bag-fusion.md)."""


def fusion_settings(playback: BagPlayback, rule: str | None = None) -> dict[str, Any]:
    """Fusion's config fields for a bag run (``--set`` names): the vote rule, and the
    background model when the scanner is stationary."""
    return {"vote_rule": rule or DEFAULT_RULE, "background.enabled": playback.stationary}


def make_fusion(playback: BagPlayback, rule: str | None = None) -> Any:
    """Fusion configured by :func:`fusion_settings`, through the node's own ``--set`` path."""
    from services.fusion.core import Fusion, FusionConfig
    from services.params import override

    return Fusion(override(FusionConfig(), fusion_settings(playback, rule)))
