"""An example third-party classifier: a segment is dynamic when its centre moved.

Rule (not a method of the paper; the smallest real rule a plugin can show): each segment of
this sample is matched to the nearest segment centre of the previous sample within
``match_radius_px``; it is *dynamic* if that centre moved more than ``moved_threshold_px``,
else *static*. A segment with no match is new and reported static at confidence 0.5 (nothing
is known about its motion yet). Centres are in the world frame, so the robot's own motion
does not count as motion of the object.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from services.classifiers.base import Classifier, Input
from services.types import Detection, Label, Observation


@dataclass(frozen=True)
class ExampleConfig:
    """Thresholds of the moved-centre rule."""

    moved_threshold_px: float = 2.0
    """A centre moving more than this between two samples makes its segment dynamic."""
    match_radius_px: float = 10.0
    """Farthest a centre may move and still be the same segment (above the paper's 3-6
    px/sample walkers, below the gaps between the paper's objects)."""

    def __post_init__(self) -> None:
        if not self.moved_threshold_px > 0:
            raise ValueError(f"moved_threshold_px: must be > 0, got {self.moved_threshold_px}")
        if not self.match_radius_px > self.moved_threshold_px:
            raise ValueError("match_radius_px: must exceed moved_threshold_px, got "
                             f"{self.match_radius_px} <= {self.moved_threshold_px}")


class ExampleClassifier(Classifier):
    """Dynamic if the segment centre moved more than 2 px since the last sample."""

    name: ClassVar[str] = "example"
    inputs: ClassVar[frozenset[Input]] = frozenset({"features"})

    def __init__(self, config: ExampleConfig | None = None) -> None:
        self.config = config or ExampleConfig()
        self._previous = np.zeros((0, 2))

    def reset(self) -> None:
        self._previous = np.zeros((0, 2))

    def classify(self, obs: Observation) -> list[Detection]:
        cfg = self.config
        centres = np.array([s.center for s in obs.segments], dtype=float).reshape(-1, 2)
        out: list[Detection] = []
        for segment, centre in zip(obs.segments, centres, strict=True):
            moved = (np.hypot(*(self._previous - centre).T).min()
                     if len(self._previous) else np.inf)
            label: Label
            if moved > cfg.match_radius_px:
                label, confidence = "static", 0.5
            else:
                # 0.5 at the threshold, 1 at zero or twice the threshold.
                margin = abs(moved - cfg.moved_threshold_px) / cfg.moved_threshold_px
                label = "dynamic" if moved > cfg.moved_threshold_px else "static"
                confidence = 0.5 + 0.5 * min(1.0, margin)
            out.append(Detection(center=segment.center, label=label, confidence=confidence,
                                 endpoints=segment.endpoints, beams=segment.beams))
        self._previous = centres
        return out
