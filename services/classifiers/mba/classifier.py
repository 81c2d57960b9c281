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
- Clipped ends (§3.2, limitation 2; :mod:`.ends`): the MBA reads the scan too, to tell the
  object's own corners from ends where the sensors merely stopped seeing the edge (out of
  range, out of a fan's coverage, or behind an occluder). PEMD judges a direction only when
  its moving end is a true end at both samples. PDMD measures the distance to the centre, as
  the paper does, when every end in its window is true; else to an end that is true all
  through the window; else, for edges of two or more echoes, to the edge's line
  (:func:`~.pdmd.pdmd_line_rates`) if its direction held steady; else it does not judge
  (partial 0). A clipped end or
  centre slides with the robot, which is motion to both schemes: on the paper's Fig. 21 this
  is where a static wall beside the turning robot looked dynamic.
- Merges: when an edge is contested by a track that lost its own edge this sample (two
  objects seen as one, :mod:`.tracker`) and the two tracks disagree on their label, the winner
  is restarted with no history, no evidence and no held verdict.
- Only the tracks matched in this sample are reported; lost tracks are kept but not reported
  (their last position is not an observation).
- A sample index that does not increase starts a new run (:meth:`reset`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar, Literal

import numpy as np

from services.classifiers.base import Classifier, Input
from services.odometry.core import is_full_ring
from services.types import Detection, Label, Observation

from .ends import NO_EVIDENCE, EndConfig, EndInfo, examine_ends
from .pdmd import PdmdConfig, pdmd_certainty, pdmd_line_rates, pdmd_partial, pdmd_rates
from .pemd import NOT_JUDGED, PemdConfig, PemdResult, best_pair
from .tracker import ObjectTracker, TrackerConfig, TrackPoint

PdmdReference = Literal["centre", "end", "line", "none"]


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
    ends: EndConfig = field(default_factory=EndConfig)
    """Tolerances of the clipped-end test (§3.2, limitation 2)."""
    clip_aware: bool = True
    """Tell clipped ends from true ones (module doc); False is the paper's view, every end
    the object's corner."""
    line_angle_tol_deg: float = 10.0
    """PDMD measures to an edge's line only when its direction stayed within this angle over
    the window: a straight face keeps its fitted direction to a few degrees, while the chords
    of a curved one (a post, a walker) swing as the visible part changes and their line
    distance jumps."""
    gap_factor: float = 1.5
    """PEMD's distance to cross is at least this many beam gaps of the edge (see module doc);
    the paper's dense-sensor view corresponds to 0."""
    hold_samples: int = 10
    """Samples a dynamic verdict is kept without fresh evidence (1 s at 0.1 s/sample)."""

    def __post_init__(self) -> None:
        if not (self.gap_factor >= 0 and math.isfinite(self.gap_factor)):
            raise ValueError(f"gap_factor must be >= 0 and finite, got {self.gap_factor}")
        if not 0.0 <= self.line_angle_tol_deg < 90.0:
            raise ValueError(
                f"line_angle_tol_deg must be in [0, 90), got {self.line_angle_tol_deg}"
            )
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
    pdmd_reference: PdmdReference = "none"
    """What PDMD measured the distance to this sample (module doc)."""
    end_clipped: tuple[bool, bool] = (False, False)
    """The edge's ends clipped, in the order of its ``endpoints``."""


@dataclass
class _TrackState:
    certainty: float = 0.0
    partials: list[float] = field(default_factory=list)
    dynamic_until: int = -1
    fire_seq: int = -1
    fire_confidence: float = 0.0
    first_fired_by: tuple[str, ...] = ()
    last_label: Label = "static"


def _pemd(points: list[TrackPoint], cfg: MbaConfig) -> PemdResult:
    """PEMD over the track's recent points, one end moving at a time (module doc): each end's
    distance to cross is at least ``gap_factor`` times the larger of the edge's echo spacing
    and that end's own quantum.

    Calls PEMD's loop (:func:`~.pemd.best_pair`) on rows cached per track point rather than
    :func:`~.pemd.pemd_over_history`, which would rebuild and recheck them every sample; the
    rows are the same values, so the verdict is too."""
    n = len(points)
    if n < 2:
        return NOT_JUDGED
    t = [float(p.seq) for p in points]
    rows = [p.end_rows for p in points]
    rear = [r[0] for r in rows]
    front = [r[1] for r in rows]
    spans = [r[2] for r in rows]
    lengths = [r[3] for r in rows]
    none = [False] * n
    best = NOT_JUDGED
    for row in (0, 1):
        valid = [not p.end_clipped[row] for p in points]
        if not any(valid):
            continue
        floor = [
            cfg.gap_factor * max(p.beam_gap_px, p.end_quantum_px[row]) if ok else 0.0
            for p, ok in zip(points, valid, strict=True)
        ]
        result = best_pair(
            t, rear, front, spans, lengths, floor,
            valid if row == 0 else none, valid if row == 1 else none,
            cfg.pemd, latest_only=True,
        )
        if result.progress > best.progress:
            best = result
    return best


def _direction_spread_rad(window: list[TrackPoint]) -> float:
    """Largest angle, modulo π, between the edge's direction in any sample and in the first."""
    dirs = [p.ends[1] - p.ends[0] for p in window]
    ref = math.atan2(dirs[0][1], dirs[0][0])
    spread = 0.0
    for d in dirs[1:]:
        turn = abs(math.atan2(d[1], d[0]) - ref) % math.pi
        spread = max(spread, min(turn, math.pi - turn))
    return spread


def _pdmd_window(
    window: list[TrackPoint], min_length_px: float, line_angle_tol_rad: float
) -> tuple[PdmdReference, tuple[float, float] | None]:
    """PDMD's rates over ``window`` on the most object-bound reference (module doc)."""
    t = [p.seq for p in window]
    robot = np.array([p.robot_xy for p in window])
    single = [len(p.segment.beams) == 1 for p in window]
    if all(not any(p.end_clipped) or (one and not all(p.end_clipped))
           for p, one in zip(window, single, strict=True)):
        return "centre", pdmd_rates(t, np.array([p.center for p in window]), robot)
    if all(
        len(p.segment.beams) > 1 and p.segment.length_px >= max(min_length_px, 1e-9)
        for p in window
    ) and _direction_spread_rad(window) <= line_angle_tol_rad:
        return "line", pdmd_line_rates(
            t,
            np.array([p.ends[0] for p in window]),
            np.array([p.ends[1] - p.ends[0] for p in window]),
            robot,
        )
    return "none", None


class MbaClassifier(Classifier):
    """MBA (§2.2): tracker + PEMD + PDMD over the feature extractor's edges and the pose."""

    name: ClassVar[str] = "mba"
    inputs: ClassVar[frozenset[Input]] = frozenset({"scan", "pose", "features"})

    def __init__(self, config: MbaConfig | None = None) -> None:
        self.config = config if config is not None else MbaConfig()
        self.tracker = ObjectTracker(self.config.tracker)
        self._state: dict[int, _TrackState] = {}
        self._last_seq: int | None = None
        self.decisions: list[TrackDecision] = []
        """The per-track reasons behind the latest :meth:`classify` result, same order."""
        self._ring_key: bytes | None = None
        self._ring = False

    def _is_ring(self, bearings_rad: np.ndarray) -> bool:
        """is_full_ring of the scan's bearings, recomputed only when they change (np.unwrap
        on every sample was a tenth of the MBA's time; the bearings are fixed per sensor)."""
        key = bearings_rad.tobytes()
        if key != self._ring_key:
            self._ring_key = key
            self._ring = is_full_ring(bearings_rad)
        return self._ring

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
        infos: list[EndInfo] = [NO_EVIDENCE] * len(obs.segments)
        if cfg.clip_aware and obs.segments:
            ring = self._is_ring(np.asarray(obs.scan.bearings_rad, dtype=float))
            infos = [examine_ends(seg, obs.scan, obs.pose, cfg.ends, ring) for seg in obs.segments]
        tracks = self.tracker.update(
            obs.seq,
            obs.segments,
            (obs.pose.x, obs.pose.y),
            obs.pose.theta_rad,
            [info.clipped for info in infos],
            [info.quantum_px for info in infos],
        )
        live = {t.id for t in self.tracker.tracks}
        for stale in [k for k in self._state if k not in live]:
            del self._state[stale]
        for track in tracks:
            rivals = [self._state[r] for r in track.last.contested_by if r in self._state]
            mine = self._state.get(track.id)
            if mine is not None and any(r.last_label != mine.last_label for r in rivals):
                self.tracker.restart(track.id)
                self._state[track.id] = _TrackState()

        detections: list[Detection] = []
        decisions: list[TrackDecision] = []
        for segment, track in zip(obs.segments, tracks, strict=True):
            state = self._state.setdefault(track.id, _TrackState())
            if track.last.reacquired:
                # The Fig. 12 jump restarted the history; partial certainty built on the old
                # centre would be measured against a different point of the object.
                state.certainty = 0.0
                state.partials.clear()

            pemd = _pemd(track.recent(cfg.pemd.n_th_max), cfg)

            s_bar: float | None = None
            s_hat: float | None = None
            reference: PdmdReference = "none"
            window = list(track.history)[-cfg.pdmd.window_samples :]
            if len(window) == cfg.pdmd.window_samples:
                reference, rates = _pdmd_window(
                    window, cfg.pemd.min_length_px, math.radians(cfg.line_angle_tol_deg)
                )
                if rates is not None:
                    s_bar, s_hat = rates
                state.partials.append(
                    0.0 if rates is None else pdmd_partial(rates[0], rates[1], cfg.pdmd)
                )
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
            state.last_label = label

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
                    pdmd_reference=reference,
                    end_clipped=infos[len(decisions)].clipped,
                )
            )
        self.decisions = decisions
        return detections
