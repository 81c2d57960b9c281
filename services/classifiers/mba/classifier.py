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
  (partial 0). A clipped end or centre slides with the robot, which is motion to both
  schemes (decision: docs/decisions/mba-clipped-ends.md).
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

from services import scipy_parts
from services.classifiers.base import Classifier, Input
from services.odometry.core import is_full_ring
from services.types import Detection, Label, Observation

from .ends import NO_EVIDENCE, EndConfig, EndInfo, examine_all_ends
from .pdmd import (
    CentreRow,
    LineRow,
    PdmdConfig,
    centre_rates,
    centre_row,
    line_rates,
    line_row,
    pdmd_certainty,
    pdmd_partial,
)
from .pemd import PemdConfig, PemdResult, PemdRow, latest_pairs
from .tracker import ObjectTracker, Track, TrackerConfig, TrackPoint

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


class _PointRows:
    """What PEMD and PDMD read of one track point (§2.2.2), computed once: a point stays in
    its track's PEMD window for n_th_max samples and in the PDMD window for N, and rebuilding
    these rows from the points (numpy (2,) arithmetic, n_th, 1/n, hypot) on every sample was
    most of the MBA's time. The values are those the schemes computed from the point before.
    """

    __slots__ = (
        "_centre", "_line", "centre_ok", "dir_rad", "length", "line_ok", "pemd", "point",
        "rear", "robot_x", "robot_y", "seq", "span",
    )

    def __init__(self, point: TrackPoint, cfg: MbaConfig) -> None:
        self.point = point
        self.seq = point.seq
        rear, front = point.ends.tolist()
        span = [front[0] - rear[0], front[1] - rear[1]]
        # np.hypot, as pemd_over_history and Segment.length_px compute it: the ends are the
        # segment's endpoints, perhaps swapped, and hypot ignores the signs.
        length = float(np.hypot(span[0], span[1]))
        beams = len(point.segment.beams)
        # The edge's echo spacing, how well its ends are known (0 for one echo).
        gap = length / (beams - 1) if beams > 1 else 0.0
        clipped = point.end_clipped
        quantum = point.end_quantum_px
        factor = cfg.gap_factor
        self.pemd = PemdRow(
            float(point.seq), rear, front, span, length,
            (not clipped[0], not clipped[1]),
            (
                0.0 if clipped[0] else factor * max(gap, quantum[0]),
                0.0 if clipped[1] else factor * max(gap, quantum[1]),
            ),
            cfg.pemd,
        )
        self.robot_x, self.robot_y = point.robot_xy.tolist()
        self.rear = rear
        self.span = span
        self.length = length
        # PDMD's reference (module doc): the centre when no end is clipped, or for one echo
        # when not both sides are; the line for edges of two or more echoes, long enough to
        # have a direction.
        self.centre_ok = not (clipped[0] or clipped[1]) or (
            beams == 1 and not (clipped[0] and clipped[1])
        )
        self.line_ok = beams > 1 and length >= max(cfg.pemd.min_length_px, 1e-9)
        self.dir_rad = math.atan2(span[1], span[0])
        self._centre: CentreRow | None = None
        self._line: LineRow | None = None

    @property
    def centre(self) -> CentreRow:
        """:func:`~.pdmd.centre_row` of this point (computed on first use)."""
        if self._centre is None:
            cx, cy = self.point.center.tolist()
            self._centre = centre_row(cx, cy, self.robot_x, self.robot_y)
        return self._centre

    @property
    def line(self) -> LineRow:
        """:func:`~.pdmd.line_row` of this point's edge line (computed on first use)."""
        if self._line is None:
            rear, span = self.rear, self.span
            self._line = line_row(
                rear[0], rear[1], span[0], span[1], self.length, self.robot_x, self.robot_y
            )
        return self._line


@dataclass
class _TrackState:
    certainty: float = 0.0
    partials: list[float] = field(default_factory=list)
    dynamic_until: int = -1
    fire_seq: int = -1
    fire_confidence: float = 0.0
    first_fired_by: tuple[str, ...] = ()
    last_label: Label = "static"
    rows: dict[int, _PointRows] = field(default_factory=dict)
    """:class:`_PointRows` of the track's recent points by ``id(point)``; each row holds its
    point, so no id in here can be reused by a newer point."""


def _pemd(rows: list[_PointRows], cfg: MbaConfig) -> PemdResult:
    """PEMD over the track's recent points, one end moving at a time (module doc): each end's
    distance to cross is at least ``gap_factor`` times the larger of the edge's echo spacing
    and that end's own quantum. The rear end's verdict is taken first and the front end's
    only when it got further (:func:`~.pemd.latest_pairs` judges both in one pass)."""
    rear, front = latest_pairs([r.pemd for r in rows], cfg.pemd)
    best = rear
    if front.progress > best.progress:
        best = front
    return best


def _direction_spread_rad(dirs_rad: list[float]) -> float:
    """Largest angle, modulo π, between the edge's direction in any sample and in the first."""
    ref = dirs_rad[0]
    spread = 0.0
    for direction in dirs_rad[1:]:
        turn = abs(direction - ref) % math.pi
        spread = max(spread, min(turn, math.pi - turn))
    return spread


def _pdmd_window(
    window: list[_PointRows], line_angle_tol_rad: float
) -> tuple[PdmdReference, tuple[float, float] | None]:
    """PDMD's rates over ``window`` on the most object-bound reference (module doc)."""
    if all(r.centre_ok for r in window):
        elapsed = _elapsed(window)
        return "centre", centre_rates(elapsed, [r.centre for r in window])
    if all(r.line_ok for r in window) and (
        _direction_spread_rad([r.dir_rad for r in window]) <= line_angle_tol_rad
    ):
        elapsed = _elapsed(window)
        return "line", line_rates(elapsed, [r.line for r in window])
    return "none", None


def _elapsed(window: list[_PointRows]) -> float:
    """Samples from the window's first point to its last (PDMD divides its rates by it)."""
    elapsed = float(window[-1].seq) - float(window[0].seq)
    if elapsed <= 0:
        raise ValueError("t_samples must be strictly increasing")
    return elapsed


def _track_rows(track: Track, state: _TrackState, cfg: MbaConfig, keep: int) -> list[_PointRows]:
    """Rows of the track's last ``keep`` points, reusing those of earlier samples."""
    history = track.history
    points = list(history)[-keep:] if len(history) > keep else list(history)
    cached = state.rows
    rows = []
    for point in points:
        row = cached.get(id(point))
        if row is None or row.point is not point:
            row = _PointRows(point, cfg)
        rows.append(row)
    state.rows = {id(r.point): r for r in rows}
    return rows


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
        """is_full_ring of the scan's bearings, recomputed only when they change: the
        bearings are fixed per sensor (decision: docs/decisions/same-results-less-time.md)."""
        key = bearings_rad.tobytes()
        if key != self._ring_key:
            self._ring_key = key
            self._ring = is_full_ring(bearings_rad)
        return self._ring

    def warm_up(self) -> None:
        scipy_parts.warm_up("linear_sum_assignment")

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
            infos = examine_all_ends(obs.segments, obs.scan, obs.pose, cfg.ends, ring)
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
        keep = max(cfg.pemd.n_th_max, cfg.pdmd.window_samples)
        line_tol_rad = math.radians(cfg.line_angle_tol_deg)
        for segment, track in zip(obs.segments, tracks, strict=True):
            state = self._state.get(track.id)
            if state is None:
                state = self._state[track.id] = _TrackState()
            if track.last.reacquired:
                # The Fig. 12 jump restarted the history; partial certainty built on the old
                # centre would be measured against a different point of the object.
                state.certainty = 0.0
                state.partials.clear()

            rows = _track_rows(track, state, cfg, keep)
            newest = rows[-1].seq
            pemd = _pemd([r for r in rows if r.seq > newest - cfg.pemd.n_th_max], cfg)

            s_bar: float | None = None
            s_hat: float | None = None
            reference: PdmdReference = "none"
            if len(rows) >= cfg.pdmd.window_samples:
                reference, rates = _pdmd_window(
                    rows[len(rows) - cfg.pdmd.window_samples :], line_tol_rad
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
