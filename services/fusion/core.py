"""Fusion: vote across classifiers, then track what moves with a constant-velocity Kalman filter.

The paper stops at per-method labels; fusing them is dynobs' addition. Per sample:

1. **Associate across methods.** Each method's objects are assigned to a growing list of
   fused candidates by gated Hungarian assignment on centre distance
   (``scipy.optimize.linear_sum_assignment``, gate ``association_gate_px``); an object left
   unassigned starts a candidate of its own. A method never contributes two objects to one
   candidate.
2. **Vote.** Each method that answered for this sample votes on each candidate: its own label
   when it reported the object; a *dynamic-only* method (STA reports only dynamic objects,
   paper §2.1) that did not report it votes ``static``; any other method that did not see it
   abstains. The rule is one of ``majority`` (dynamic when more than half of the votes are
   dynamic), ``weighted`` (per-method weights; the weight of a rotation-sensitive method is
   multiplied by ``rotation_weight_factor`` while |ω| exceeds ``rotation_threshold_rad`` —
   paper §3.2.1: STA "is however susceptible to rotation"), ``any`` or ``unanimous``.
3. **Track.** Candidates are assigned to tracks by gated Hungarian assignment on the
   Mahalanobis distance of the centre to each track's predicted position (chi-square gate,
   2 dof). Lifecycle: a new track is ``tentative``; after ``confirm_hits`` updates it is
   ``confirmed``; a confirmed track that misses a sample is ``coasting`` (predicted only);
   a track is deleted after ``max_coast_samples`` consecutive misses (a tentative one after
   its first miss). A track's label flips only after ``label_hysteresis`` consecutive
   decisions for the other label, so one dissenting sample cannot flip a confirmed track.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from services import tracking
from services.types import Detection, Label

VoteRule = Literal["majority", "weighted", "any", "unanimous"]
VOTE_RULES: tuple[VoteRule, ...] = ("majority", "weighted", "any", "unanimous")
TrackState = Literal["tentative", "confirmed", "coasting"]


@dataclass(frozen=True)
class FusionConfig:
    """Fusion and tracking parameters; the paper gives none of these (it stops at labels)."""

    vote_rule: VoteRule = "majority"
    """How per-method labels become one label; changeable at runtime."""
    weights: Mapping[str, float] = field(
        default_factory=lambda: {"sta": 1.0, "mba": 0.8, "cba1": 1.2, "cba2": 1.0}
    )
    """Per-method weights for the weighted rule (paper §3.2: CBA-I most reliable, MBA least)."""
    default_weight: float = 1.0
    """Weight of a method not listed in ``weights`` (a plugin)."""
    rotation_sensitive: tuple[str, ...] = ("sta",)
    """Methods whose weight drops while the robot turns (paper §3.2.1)."""
    rotation_threshold_rad: float = float(np.radians(2.0))
    """|ω| in rad/sample above which the robot counts as rotating (DESIGN §7's 2°/sample)."""
    rotation_weight_factor: float = 0.3
    """Multiplier on a rotation-sensitive method's weight while rotating."""
    dynamic_only: tuple[str, ...] = ("sta",)
    """Methods that only report dynamic objects: their silence is a static vote."""
    association_gate_px: float = 15.0
    """Objects of different methods closer than this may be the same object (DESIGN §7)."""
    track_gate_chi2: float = 13.8
    """Chi-square gate (2 dof, 99.9 %) for a candidate to update a track."""
    process_noise: float = 0.5
    """Acceleration noise std, px/sample²."""
    measurement_noise_px: float = 3.0
    """Std of a fused centre, px."""
    initial_speed_std: float = 4.0
    """Velocity std of a new track, px/sample (objects move 3–6 px/sample, paper §2.1)."""
    confirm_hits: int = 3
    """Updates before a track is confirmed."""
    max_coast_samples: int = 3
    """Consecutive misses before a confirmed track is deleted."""
    label_hysteresis: int = 2
    """Consecutive decisions needed to flip a track's label."""

    def __post_init__(self) -> None:
        if self.vote_rule not in VOTE_RULES:
            raise ValueError(f"vote_rule: {self.vote_rule!r} is not one of {list(VOTE_RULES)}")
        for name in ("association_gate_px", "track_gate_chi2", "measurement_noise_px"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0")
        if self.process_noise < 0 or self.initial_speed_std <= 0:
            raise ValueError("process_noise must be >= 0 and initial_speed_std > 0")
        for name in ("confirm_hits", "max_coast_samples", "label_hysteresis"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: must be >= 1")
        if any(w < 0 for w in self.weights.values()) or self.default_weight < 0:
            raise ValueError("weights: must be >= 0")


@dataclass(frozen=True)
class FusedTrack:
    """One track as fusion publishes it (mirrors ``protocol.Track``)."""

    id: int
    label: Label
    confidence: float
    votes: dict[str, Label]
    position: tuple[float, float]
    velocity: tuple[float, float]
    covariance: np.ndarray
    state: TrackState


@dataclass
class _Candidate:
    center: np.ndarray
    members: dict[str, Detection]


@dataclass
class _Track:
    id: int
    x: np.ndarray
    P: np.ndarray
    label: Label
    confirm_hits: int
    pending: Label | None = None
    pending_count: int = 0
    hits: int = 1
    misses: int = 0
    confidence: float = 0.5
    votes: dict[str, Label] = field(default_factory=dict)

    @property
    def state(self) -> TrackState:
        if self.misses > 0:
            return "coasting"
        return "tentative" if self.hits < self.confirm_hits else "confirmed"


def associate(
    reports: Mapping[str, Sequence[Detection]], gate_px: float
) -> list[tuple[np.ndarray, dict[str, Detection]]]:
    """Group objects of different methods that lie within `gate_px` of a candidate centre.

    Methods are taken in sorted order so the result does not depend on arrival order.
    """
    candidates: list[_Candidate] = []
    for method in sorted(reports):
        dets = list(reports[method])
        if not dets:
            continue
        centers = np.array([d.center for d in dets], dtype=float)
        assigned: set[int] = set()
        if candidates:
            cand = np.array([c.center for c in candidates])
            dist = np.linalg.norm(centers[:, None, :] - cand[None, :, :], axis=2)
            for r, c in tracking.gated_assignment(dist, gate_px).items():
                members = candidates[c].members
                members[method] = dets[r]
                candidates[c].center = np.mean([m.center for m in members.values()], axis=0)
                assigned.add(r)
        for i, det in enumerate(dets):
            if i not in assigned:
                candidates.append(_Candidate(np.asarray(det.center, float), {method: det}))
    return [(c.center, c.members) for c in candidates]


def vote(
    votes: Mapping[str, Label], rule: VoteRule, weights: Mapping[str, float]
) -> tuple[Label, float]:
    """Combine per-method labels into one label and a confidence in it (0.5..1)."""
    if not votes:
        return "static", 0.5
    dyn = sum(weights[m] for m, lab in votes.items() if lab == "dynamic")
    total = sum(weights[m] for m in votes)
    n_dyn = sum(1 for lab in votes.values() if lab == "dynamic")
    if rule == "any":
        dynamic = n_dyn > 0
    elif rule == "unanimous":
        dynamic = n_dyn == len(votes)
    elif rule == "majority":
        dynamic = n_dyn * 2 > len(votes)
    else:
        dynamic = total > 0 and dyn * 2 > total
    share = dyn / total if total > 0 else float(n_dyn) / len(votes)
    label: Label = "dynamic" if dynamic else "static"
    confidence = share if dynamic else 1.0 - share
    return label, float(min(1.0, max(0.5, confidence)))


class Fusion:
    """Stateful fusion of per-method reports into labelled tracks; see the module docstring."""

    def __init__(self, config: FusionConfig | None = None) -> None:
        self.config = config or FusionConfig()
        self._tracks: list[_Track] = []
        self._next_id = 1

    def set_rule(self, rule: VoteRule) -> None:
        """Change the vote rule from the next sample on (the admin queryable calls this)."""
        if rule not in VOTE_RULES:
            raise ValueError(f"vote rule {rule!r} is not one of {list(VOTE_RULES)}")
        self.config = replace(self.config, vote_rule=rule)

    def reset(self) -> None:
        self._tracks = []
        self._next_id = 1

    def _weights(self, methods: Sequence[str], omega_rad: float) -> dict[str, float]:
        cfg = self.config
        rotating = abs(omega_rad) > cfg.rotation_threshold_rad
        out = {}
        for m in methods:
            w = cfg.weights.get(m, cfg.default_weight)
            if rotating and m in cfg.rotation_sensitive:
                w *= cfg.rotation_weight_factor
            out[m] = w
        return out

    def update(
        self, reports: Mapping[str, Sequence[Detection]], omega_rad: float = 0.0
    ) -> list[FusedTrack]:
        """Fuse one sample. `reports` holds exactly the methods that answered for it."""
        cfg = self.config
        methods = sorted(reports)
        weights = self._weights(methods, omega_rad)
        decided: list[tuple[np.ndarray, dict[str, Label], Label, float]] = []
        for center, members in associate(reports, cfg.association_gate_px):
            votes: dict[str, Label] = {m: d.label for m, d in members.items()}
            for m in methods:
                if m not in votes and m in cfg.dynamic_only:
                    votes[m] = "static"
            label, conf = vote(votes, cfg.vote_rule, weights)
            decided.append((center, votes, label, conf))

        self._predict()
        pairs = self._assign([d[0] for d in decided])
        for ti, track in enumerate(self._tracks):
            if ti in pairs:
                self._correct(track, *decided[pairs[ti]])
            else:
                track.misses += 1
                track.votes = {}
        self._tracks = [t for t in self._tracks if self._alive(t)]
        used = set(pairs.values())
        for ci, cand in enumerate(decided):
            if ci not in used:
                self._spawn(*cand)
        return [self._publish(t) for t in self._tracks]

    def _predict(self) -> None:
        for t in self._tracks:
            t.x, t.P = tracking.predict(t.x, t.P, self.config.process_noise)

    def _assign(self, centers: list[np.ndarray]) -> dict[int, int]:
        """Track index -> candidate index, gated on the Mahalanobis distance."""
        if not self._tracks or not centers:
            return {}
        C = np.array(centers)
        noise = self.config.measurement_noise_px
        cost = np.array([tracking.mahalanobis2(t.x, t.P, C, noise) for t in self._tracks])
        return tracking.gated_assignment(cost, self.config.track_gate_chi2)

    def _correct(
        self, t: _Track, center: np.ndarray, votes: dict[str, Label], label: Label, conf: float
    ) -> None:
        t.x, t.P = tracking.correct(t.x, t.P, center, self.config.measurement_noise_px)
        t.hits += 1
        t.misses = 0
        t.votes = votes
        self._apply_label(t, label, conf)

    def _apply_label(self, t: _Track, label: Label, conf: float) -> None:
        if label == t.label:
            t.pending, t.pending_count = None, 0
            t.confidence = conf
            return
        if t.pending == label:
            t.pending_count += 1
        else:
            t.pending, t.pending_count = label, 1
        if t.pending_count >= self.config.label_hysteresis:
            t.label, t.confidence = label, conf
            t.pending, t.pending_count = None, 0

    def _spawn(
        self, center: np.ndarray, votes: dict[str, Label], label: Label, conf: float
    ) -> None:
        cfg = self.config
        x, P = tracking.initial_state(center, cfg.measurement_noise_px, cfg.initial_speed_std)
        t = _Track(
            id=self._next_id,
            x=x,
            P=P,
            label=label,
            confirm_hits=cfg.confirm_hits,
            confidence=conf,
            votes=votes,
        )
        self._next_id += 1
        self._tracks.append(t)

    def _alive(self, t: _Track) -> bool:
        if t.misses == 0:
            return True
        if t.hits < self.config.confirm_hits:
            return False  # a tentative track that misses once was noise
        return t.misses <= self.config.max_coast_samples

    @staticmethod
    def _publish(t: _Track) -> FusedTrack:
        return FusedTrack(
            id=t.id,
            label=t.label,
            confidence=t.confidence,
            votes=dict(t.votes),
            position=(float(t.x[0]), float(t.x[1])),
            velocity=(float(t.x[2]), float(t.x[3])),
            covariance=t.P.copy(),
            state=t.state,
        )

