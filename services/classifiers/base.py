"""The one interface every static/dynamic classifier implements (design §9.2).

A classifier is a stateful object fed one :class:`~services.types.Observation` per sample, in
sample order; it returns the objects it sees this sample. It holds no transport: the
classifier node (``services.classifiers.node``) and the in-process runner drive it the same way.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from pathlib import Path
from typing import ClassVar, Literal

from services.types import Detection, Observation

Input = Literal["scan", "pose", "points", "features"]


class InputOverBudget(ValueError):
    """An observation beyond what a method takes per sample (issue #16: every algorithm's cost
    is bounded by what it is given). The classifier node rejects it and counts it as
    ``over_budget``; an offline run stops with this message instead of freezing."""


class Classifier(ABC):
    """Base of STA, MBA, CBA-I, CBA-II and any plugin."""

    name: ClassVar[str]
    """The method id used in keys (``perception/{name}/objects``) and tables."""
    inputs: ClassVar[frozenset[Input]]
    """Which parts of the observation this method reads; the node subscribes only to these."""
    reports_static: ClassVar[bool] = True
    """False for methods that only ever report dynamic objects (STA)."""
    tracks: ClassVar[bool] = False
    """True for a tracker: its dynamic reports carry a track id unique per sample (and a
    velocity, px/sample), so the evaluation scores its tracking (design §7)."""

    @abstractmethod
    def classify(self, obs: Observation) -> list[Detection]:
        """Process sample ``obs.seq`` and return this sample's objects."""

    def points_budget(self) -> int | None:
        """The most point-window rows this method takes in one sample (None: no limit); the
        node rejects a larger window before it is joined (reason ``over_budget``)."""
        return None

    def reset(self) -> None:  # noqa: B027 - stateless classifiers need not override it
        """Forget all history (a new run, or after a gap in the samples)."""

    def load_weights(self, path: Path) -> None:
        """Reload learned parameters from `path`; methods without any say so."""
        raise ValueError(f"classifier {self.name!r} has no weights to load (asked for {path})")
