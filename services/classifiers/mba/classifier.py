"""The model-based approach as a :class:`Classifier` (paper §2.2, Figs. 12–14, Eqs. 1–3).

Per sample: the feature extractor's edges (already in the world frame of the map builder,
which is what makes the MBA indifferent to the robot's rotation, §3.2.2) are tracked by the
:class:`~.tracker.ObjectTracker`; every matched track is judged by both tracks of §2.2.2 —
PEMD on its endpoint history, PDMD on its centre distance against the robot's motion — and
is dynamic when either says so ("certified as dynamic if one or both the schemes detect
motion", §2.2.2).

Choices where the paper is silent:

- PEMD is judged on the world-frame ends as the paper does, with one guard for sparse
  sensors: an end is only known to within one beam gap (the spacing of the edge's echoes,
  length / (beams − 1)), and a static object passing through the beams shifts its ends by
  exactly such gaps. The distance to cross is therefore at least ``gap_factor`` gaps; with
  the ring's 15° beams this asks for two beam events in n_th samples, which the parallax of a
  passing robot does not produce, while an object gliding along its edge does.
- A verdict of motion holds for ``hold_samples`` samples: PEMD fires on an event (an end
  passing the other's old place), not on every sample of a steady glide, and the scoring asks
  for the label in every sample the object is seen. A track that shows no new evidence for
  that long falls back to static.
- Confidence (it belongs to the label): PEMD fired → 0.5 + 0.5·margin; PDMD fired → its
  certainty, 1; while held, the last verdict's confidence decays linearly towards 0.5 over the
  hold. Static → 1 − 0.5·evidence, where evidence is the larger of PEMD's progress towards its
  threshold and PDMD's partial certainty (0.5 for a track seen once: no evidence either way).
- Only the tracks matched in this sample are reported; lost tracks are kept but not reported
  (their last position is not an observation).
- A sample index that does not increase starts a new run (:meth:`reset`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from services.classifiers.base import Classifier, Input
from services.types import Detection, Label, Observation

from .pdmd import PdmdConfig, pdmd_certainty, pdmd_partial, pdmd_rates
from .pemd import NOT_JUDGED, PemdConfig, PemdResult, pemd_over_history
from .tracker import ObjectTracker, TrackerConfig, TrackPoint


@dataclass(frozen=True)
class MbaConfig:
    """Everything the MBA classifier is configured by (defaults: paper §2.2 where it gives
    numbers, documented choices elsewhere)."""

    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    """Object tracker, §2.2.1."""
    pemd: PemdConfig = field(default_factory=PemdConfig)
    """Parallel edge motion detection, §2.2.2, Fig. 13."""
    pdmd: PdmdConfig = field(default_factory=PdmdConfig)
    """Perpendicular edge motion detection, §2.2.2, Eqs. (1)–(3)."""
    gap_factor: float = 1.5
    """PEMD's distance to cross is at least this many beam gaps of the edge (see module doc);
    the paper's dense-sensor view corresponds to 0."""
    hold_samples: int = 10
    """Samples a dynamic verdict is kept without fresh evidence (1 s at 0.1 s/sample)."""

    def __post_init__(self) -> None:
        if not (self.gap_factor >= 0 and math.isfinite(self.gap_factor)):
            raise ValueError(f"gap_factor must be >= 0 and finite, got {self.gap_factor}")
        if self.hold_samples < 0:
            raise ValueError(f"hold_samples must be >= 0, got {self.hold_samples}")
        needed = max(self.pemd.n_th_max, self.pdmd.window_samples)
        if self.tracker.history_samples < needed:
            raise ValueError(
                f"tracker.history_samples ({self.tracker.history_samples}) must cover "
                f"pemd.n_th_max and pdmd.window_samples ({needed})"
            )


@dataclass(frozen=True)
class TrackDecision:
    """Why a track got its label this sample (for tests, plots and the eval note)."""

    track: int
    label: Label
    confidence: float
    pemd: PemdResult
    """PEMD over the pairs that end at this sample."""
    s_bar: float | None
    """Observed rate of decrease, px/sample (None until the PDMD window is full)."""
    s_hat: float | None
    """Expected rate of decrease for a static object, px/sample."""
    certainty: float
    """PDMD certainty after this sample."""
    fired_by: tuple[str, ...]
    """Schemes that detected motion in this sample: "pemd", "pdmd"."""
    first_fired_by: tuple[str, ...]
    """Schemes of the track's first dynamic verdict (empty if it never had one)."""


@dataclass
class _TrackState:
    certainty: float = 0.0
    partials: list[float] = field(default_factory=list)
    dynamic_until: int = -1
    fire_seq: int = -1
    fire_confidence: float = 0.0
    first_fired_by: tuple[str, ...] = ()


def _beam_gap_px(point: TrackPoint) -> float:
    """Spacing of the edge's echoes: how well its ends are known (0 for one echo)."""
    beams = len(point.segment.beams)
    return point.segment.length_px / (beams - 1) if beams > 1 else 0.0


class MbaClassifier(Classifier):
    """MBA (§2.2): tracker + PEMD + PDMD over the feature extractor's edges and the pose."""

    name: ClassVar[str] = "mba"
    inputs: ClassVar[frozenset[Input]] = frozenset({"pose", "features"})

    def __init__(self, config: MbaConfig | None = None) -> None:
        self.config = config if config is not None else MbaConfig()
        self.tracker = ObjectTracker(self.config.tracker)
        self._state: dict[int, _TrackState] = {}
        self._last_seq: int | None = None
        self.decisions: list[TrackDecision] = []
        """The per-track reasons behind the latest :meth:`classify` result, same order."""

    def reset(self) -> None:
        self.tracker.reset()
        self._state.clear()
        self._last_seq = None
        self.decisions = []

    def classify(self, obs: Observation) -> list[Detection]:
        if self._last_seq is not None and obs.seq <= self._last_seq:
            self.reset()
        self._last_seq = obs.seq
        cfg = self.config
        tracks = self.tracker.update(
            obs.seq, obs.segments, (obs.pose.x, obs.pose.y), obs.pose.theta_rad
        )
        live = {t.id for t in self.tracker.tracks}
        for stale in [k for k in self._state if k not in live]:
            del self._state[stale]

        detections: list[Detection] = []
        decisions: list[TrackDecision] = []
        for segment, track in zip(obs.segments, tracks, strict=True):
            state = self._state.setdefault(track.id, _TrackState())
            if track.last.reacquired:
                # The Fig. 12 jump restarted the history; partial certainty built on the old
                # centre would be measured against a different point of the object.
                state.certainty = 0.0
                state.partials.clear()

            pemd_points = track.recent(cfg.pemd.n_th_max)
            pemd = NOT_JUDGED
            if len(pemd_points) >= 2:
                pemd = pemd_over_history(
                    [p.seq for p in pemd_points],
                    np.array([p.ends[0] for p in pemd_points]),
                    np.array([p.ends[1] for p in pemd_points]),
                    cfg.pemd,
                    latest_only=True,
                    min_crossing_px=[cfg.gap_factor * _beam_gap_px(p) for p in pemd_points],
                )

            s_bar: float | None = None
            s_hat: float | None = None
            window = list(track.history)[-cfg.pdmd.window_samples :]
            if len(window) == cfg.pdmd.window_samples:
                s_bar, s_hat = pdmd_rates(
                    [p.seq for p in window],
                    np.array([p.center for p in window]),
                    np.array([p.robot_xy for p in window]),
                )
                state.partials.append(pdmd_partial(s_bar, s_hat, cfg.pdmd))
                del state.partials[: -cfg.pdmd.certainty_samples]
                state.certainty = pdmd_certainty(state.partials, cfg.pdmd)
            pdmd_fired = state.certainty >= 1.0

            fired = tuple(
                name for name, hit in (("pemd", pemd.dynamic), ("pdmd", pdmd_fired)) if hit
            )
            if fired:
                state.dynamic_until = obs.seq + cfg.hold_samples
                state.fire_seq = obs.seq
                state.fire_confidence = max(
                    0.5 + 0.5 * pemd.margin if pemd.dynamic else 0.0,
                    state.certainty if pdmd_fired else 0.0,
                )
                if not state.first_fired_by:
                    state.first_fired_by = fired

            label: Label
            if obs.seq <= state.dynamic_until:
                label = "dynamic"
                age = obs.seq - state.fire_seq
                fade = age / (cfg.hold_samples + 1)
                confidence = state.fire_confidence - (state.fire_confidence - 0.5) * fade
            else:
                label = "static"
                if len(track.history) < 2:
                    confidence = 0.5
                else:
                    evidence = max(min(max(pemd.progress, 0.0), 1.0), state.certainty)
                    confidence = 1.0 - 0.5 * evidence
            if not math.isfinite(confidence):
                confidence = 0.5
            confidence = float(min(1.0, max(0.0, confidence)))

            detections.append(
                Detection(
                    center=(float(segment.center[0]), float(segment.center[1])),
                    label=label,
                    confidence=confidence,
                    endpoints=segment.endpoints,
                    beams=segment.beams,
                    track=track.id,
                )
            )
            decisions.append(
                TrackDecision(
                    track=track.id,
                    label=label,
                    confidence=confidence,
                    pemd=pemd,
                    s_bar=s_bar,
                    s_hat=s_hat,
                    certainty=state.certainty,
                    fired_by=fired,
                    first_fired_by=state.first_fired_by,
                )
            )
        self.decisions = decisions
        return detections
