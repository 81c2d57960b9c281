"""The one interface every static/dynamic classifier implements (design §9.2).

A classifier is a stateful object fed one :class:`~services.types.Observation` per sample, in
sample order; it returns the objects it sees this sample. It holds no transport: the
classifier node (``services.classifiers.node``) and the in-process runner drive it the same way.
"""

from __future__ import annotations

import logging
from abc import ABC, abstractmethod
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np

from services.types import Detection, Observation

log = logging.getLogger("dynobs.classifiers")

Input = Literal["scan", "pose", "points", "features"]


class InputOverBudget(ValueError):
    """An observation beyond what a method takes per sample (issue #16: every algorithm's cost
    is bounded by what it is given). The classifier node rejects it and counts it as
    ``over_budget`` and publishes an empty report for that sample (so a lockstep source is
    never left waiting); an offline run (:func:`classify_within_budget`) counts it and scores
    the sample as seeing nothing. Decision: docs/decisions/message-budgets.md."""


def finite_rows(points: object) -> np.ndarray:
    """The rows ``[x, y, t, beam]`` of a point window with every coordinate finite."""
    pts = np.asarray(points, dtype=float).reshape(-1, 4)
    out: np.ndarray = pts[np.all(np.isfinite(pts), axis=1)]
    return out


def count_points(points: object) -> int:
    """What :meth:`Classifier.points_budget` bounds: the finite rows of a point window. The
    classifier node (before the window is joined) and the CBA classifiers (before clustering)
    both count with this one function."""
    pts = np.asarray(points, dtype=float).reshape(-1, 4)
    return int(np.count_nonzero(np.all(np.isfinite(pts), axis=1)))


def classify_within_budget(classifier: Classifier, obs: Observation) -> list[Detection] | None:
    """``classifier.classify(obs)``, or None when the method refuses the sample as
    :class:`InputOverBudget` (logged; the classifier is reset, since it did not see this
    sample). The in-process runs use it so an over-budget window is a sample that saw
    nothing, counted by the caller, as in the pipeline (an empty report)."""
    try:
        return classifier.classify(obs)
    except InputOverBudget as exc:
        log.warning("%s: seq %d over budget, reported as empty: %s", classifier.name, obs.seq,
                    exc)
        classifier.reset()
        return None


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

    def warm_up(self) -> None:  # noqa: B027 - most classifiers have nothing to load
        """Load now what the first :meth:`classify` would otherwise load on first use (a
        compiled routine, :func:`services.scipy_parts.warm_up`). The classifier node calls it
        before it announces the classifier, also after a swap; it changes no state."""

    def reset(self) -> None:  # noqa: B027 - stateless classifiers need not override it
        """Forget all history (a new run, or after a gap in the samples)."""

    def load_weights(self, path: Path) -> None:
        """Reload learned parameters from `path`; methods without any say so."""
        raise ValueError(f"classifier {self.name!r} has no weights to load (asked for {path})")
