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
   dynamic; the default until the track rule, docs/decisions/fusion-track-rule.md), ``evidence``
   (below), ``weighted`` (per-method weights; the weight of a rotation-sensitive method is
   multiplied by ``rotation_weight_factor`` while |ω| exceeds ``rotation_threshold_rad`` —
   paper §3.2.1: STA "is however susceptible to rotation"), ``track`` (the default,
   below), ``any`` or ``unanimous``.
3. **Track.** Candidates are assigned to tracks by gated Hungarian assignment on the
   Mahalanobis distance of the centre to each track's predicted position (chi-square gate,
   2 dof). Lifecycle: a new track is ``tentative``; after ``confirm_hits`` updates it is
   ``confirmed``; a confirmed track that misses a sample is ``coasting`` (predicted only);
   a track is deleted after ``max_coast_samples`` consecutive misses (a tentative one after
   its first miss), and published ``static`` from ``coast_static_after`` misses on (an
   addition). A track's label flips only after ``label_hysteresis`` consecutive
   decisions for the other label, so one dissenting sample cannot flip a confirmed track.
4. **One claim per object** (an addition, ``suppress_duplicates``): a dynamic track within
   ``association_gate_px`` of a stronger dynamic track (updated this sample rather than
   coasting, then the larger accumulated evidence) is published ``static``; with
   ``suppress_along_segment`` (an addition too) also one within the gate of anywhere along
   that track's latest segment, as on a mover seen along its long edge. Two tracks on one
   walker (a coasting one and its successor, or two methods' centres more than the gate
   apart) were most of the evidence rule's false positives on dev.

**The evidence rule.** Each vote adds a log-likelihood ratio (dynamic : static) to a
prior ``evidence_bias``: ``evidence[m] = (dynamic report, static report)``; a silent method adds
0 (naive Bayes over the methods). A track keeps ``L <- clip(evidence_decay * L + l_t,
±evidence_cap)`` and is dynamic while ``L > 0``; that decayed sum is its hysteresis (a track
at the cap needs two strongly dissenting samples to flip), so ``label_hysteresis`` is not
applied on top. A rotation-sensitive method's ratios are scaled by ``rotation_weight_factor``
while turning, as its weight is under ``weighted``. The confidence is ``sigmoid(|L|)``.

The evidence rule exists because the majority vote does worse than the ``kf`` baseline:
STA's silence (it reports only dynamic objects, paper §2.1) says almost nothing, and CBA-I and
CBA-II, sharing the clustering, err together. Its default table is a joint logistic fit of
the truth on the votes (so methods that err together are not counted twice), fitted on dev
scenes only (``dynobs fit fusion --suite dev`` writes ``services/fusion/evidence.toml``,
:mod:`services.fusion.fit`; docs/evaluation.md). As fitted: kf and MBA ``dynamic`` are the
strongest (MBA is the least *sensitive* method, paper §3.2, but rarely wrong when it claims
motion), STA's silence is 0 by construction, and the CBA methods' ``static`` is informative
(paper §3.2 finds CBA-I the most reliable under rotation). Plugins get ``default_evidence``
(decision: docs/decisions/fusion-evidence-table.md). The other rules are unchanged and
selectable at runtime.

**The track rule** (the default; an addition: track-level evidence). The votes say what each
method thinks of one sample; the track also knows how it has moved and how each method voted
over its life. At each update a model (:class:`services.fusion.track_model.TrackModel`,
boosted trees) reads the track's :data:`TRACK_FEATURES` (:func:`track_features`: the votes'
decayed log-odds ``L`` as above, its speed and how many standard deviations that is from 0,
its mean speed over the last :data:`BASELINE_SAMPLES` updates and since birth, its updates,
the speed a tracking method such as ``kf`` reported, the robot's turn, the longest member
segment, how much it coasted, the free-space evidence at its centre, and every shipped
method's vote now, recently and over its life); the track keeps
``M <- clip(track_decay * M + z, ±evidence_cap)`` (``track_decay`` 0: the model reads the
history itself) and is dynamic while ``M > 0``. A new track, with no
motion yet, is labelled by its votes (``L``). The model is fitted with the table on dev
scenes, from the tracker's own features (which no label changes), by ``dynobs fit fusion``;
decisions: docs/decisions/fusion-track-rule.md, docs/decisions/fusion-track-forest.md,
docs/decisions/fusion-free-space-features.md.
"""

from __future__ import annotations

import functools
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

import numpy as np

from services import tracking
from services.background import BackgroundConfig, BackgroundModel
from services.free_space import FreeSpaceConfig, FreeSpaceGrid
from services.fusion.track_model import TrackModel
from services.fusion.track_model import fitted_track_model as _fitted_track_model
from services.types import Detection, Label, PoseEstimate, ScanData
from sim.geometry import point_segment_distance

EVIDENCE_FILE = Path(__file__).resolve().with_name("evidence.toml")
"""The evidence rule's fitted table, written by ``dynobs fit fusion --suite dev``
(``deploy/fit.py``, ``services/fusion/fit.py``) and read by :func:`fitted_evidence`."""


VOTE_METHODS = ("sta", "mba", "cba1", "cba2", "kf")
"""The methods whose votes the track model reads one by one (the shipped ones, as
``deploy.fit_data.FIT_METHODS``); a plugin's votes reach it through ``vote_evidence``."""
TRACK_FEATURES = (
    "vote_evidence", "speed_significance", "baseline_speed_px", "updates", "reported_speed_px",
    "speed_px", "life_speed_px", "turn_rad", "extent_px", "coast_share", "voters",
    "ends_step_px", "ends_shear_px", "free_scans", "structure_near",
    *(f"vote_{m}" for m in VOTE_METHODS),
    *(f"recent_vote_{m}" for m in VOTE_METHODS),
    *(f"dynamic_share_{m}" for m in VOTE_METHODS),
)
"""The track model's inputs (:func:`track_features`), in order."""
SPEED_CAP_PX = 6.0
"""Speeds (px/sample) and speed significances are capped here in the track model: objects
move 3-6 px/sample (paper §2.1), so a faster estimate is noise, not more evidence."""
FREE_SCANS_CAP = 5.0
"""The track model's ``free_scans`` stops here: a few scans that saw the cell free are the
evidence; more add nothing (set by hand, not tuned)."""
BASELINE_SAMPLES = 5
"""The track model's ``baseline_speed_px`` is the mean displacement over this many updates."""
UPDATES_CAP = 40
"""The track model's ``updates`` count stops here."""
VOTE_MEMORY = 0.6
"""Factor per update on ``recent_vote_<method>`` (memory of about 2.5 updates; chosen by hand,
not fitted: docs/decisions/fusion-track-forest.md)."""


def fitted_track_model() -> TrackModel:
    """The shipped track model for :data:`TRACK_FEATURES`, read once per process."""
    return _fitted_track_model(TRACK_FEATURES)


def load_evidence(path: Path) -> tuple[dict[str, tuple[float, float]], float]:
    """The ``[evidence]`` table of `path`: per method (dynamic, static) log-likelihood
    ratios, and the bias; ValueError naming the file and the field if it is broken."""
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
        section = doc["evidence"]
        bias = section["bias"]
        methods = section["methods"]
        if not isinstance(bias, int | float) or not isinstance(methods, dict):
            raise TypeError("evidence.bias must be a number, evidence.methods a table")
        table: dict[str, tuple[float, float]] = {}
        for name, pair in methods.items():
            if (not isinstance(pair, list) or len(pair) != 2
                    or not all(isinstance(v, int | float) and math.isfinite(v) for v in pair)):
                raise TypeError(f"evidence.methods.{name} must be [dynamic, static] numbers")
            table[name] = (float(pair[0]), float(pair[1]))
    except (OSError, tomllib.TOMLDecodeError, KeyError, TypeError) as exc:
        detail = f"missing {exc}" if isinstance(exc, KeyError) else str(exc)
        raise ValueError(f"{path}: not a fusion evidence table: {detail}") from None
    return table, float(bias)


@functools.cache
def fitted_evidence() -> tuple[dict[str, tuple[float, float]], float]:
    """The shipped table (:data:`EVIDENCE_FILE`), read once per process."""
    return load_evidence(EVIDENCE_FILE)


VoteRule = Literal["track", "evidence", "majority", "weighted", "any", "unanimous"]
VOTE_RULES: tuple[VoteRule, ...] = ("track", "evidence", "majority", "weighted", "any",
                                    "unanimous")
TrackState = Literal["tentative", "confirmed", "coasting"]


@dataclass(frozen=True)
class FusionConfig:
    """Fusion and tracking parameters; the paper gives none of these (it stops at labels)."""

    vote_rule: VoteRule = "track"
    """How per-method labels become one label; changeable at runtime. ``track`` (the votes'
    evidence and the track's own motion, a learned model) is the default: it scores best on
    dev scenes (decision: docs/decisions/fusion-track-rule.md)."""
    weights: Mapping[str, float] = field(
        default_factory=lambda: {"sta": 1.0, "mba": 0.8, "cba1": 1.2, "cba2": 1.0}
    )
    """Per-method weights for the weighted rule (paper §3.2: CBA-I most reliable, MBA least)."""
    default_weight: float = 1.0
    """Weight of a method not listed in ``weights`` (a plugin)."""
    rotation_sensitive: tuple[str, ...] = ("sta",)
    """Methods whose weight drops while the robot turns (paper §3.2.1)."""
    rotation_threshold_rad: float = float(np.radians(2.0))
    """|ω| in rad/sample above which the robot counts as rotating (design §7's 2°/sample)."""
    rotation_weight_factor: float = 0.3
    """Multiplier on a rotation-sensitive method's weight while rotating."""
    evidence: Mapping[str, tuple[float, float]] = field(
        default_factory=lambda: dict(fitted_evidence()[0])
    )
    """Evidence rule: per method, the log-likelihood ratio (dynamic : static) that a
    ``dynamic`` and a ``static`` report carry; silence carries 0. The second entry of a
    dynamic-only method is what its silence carries. Default: the table fitted on the dev
    suite, ``services/fusion/evidence.toml`` (decision: docs/decisions/fusion-evidence-table.md)."""
    default_evidence: tuple[float, float] = (1.0, -1.0)
    """Evidence of a method not listed in ``evidence`` (a plugin): a symmetric, moderate vote."""
    evidence_bias: float = field(default_factory=lambda: fitted_evidence()[1])
    """Evidence rule: prior log-odds of a candidate being dynamic, added once per sample
    (fitted with the table, ``evidence.toml``)."""
    evidence_decay: float = 0.7
    """Evidence rule: factor on a track's accumulated log-odds per sample (memory ~3 samples)."""
    evidence_cap: float = 4.0
    """Evidence rule: bound on |accumulated log-odds|, so a long-held label can still flip."""
    track_model: TrackModel = field(default_factory=lambda: fitted_track_model())
    """Track rule: the boosted trees over :data:`TRACK_FEATURES` (default: fitted on dev
    scenes with the evidence table, ``services/fusion/track_model.json``)."""
    track_decay: float = 0.0
    """Track rule: factor on a track's accumulated model log-odds per update (bounded by
    ``evidence_cap``). 0: each update's model log-odds alone, the model reading the track's
    history through its features; chosen on dev scenes
    (docs/decisions/fusion-track-forest.md)."""
    suppress_duplicates: bool = True
    """An addition: a dynamic track within ``association_gate_px`` of a stronger dynamic track
    (updated this sample rather than coasting, then the larger accumulated evidence; ties: the
    older) is published ``static``, so one moving object carries one dynamic claim. The track
    lives on (and is still an obstacle to the controller)."""
    suppress_along_segment: bool = True
    """An addition to ``suppress_duplicates``: a dynamic track within ``association_gate_px``
    of anywhere along a stronger, updated track's latest segment (its longest member's two
    ends and the line between) is its duplicate too, not only one near its centre. A mover
    seen along its long edge carries several tracks along that edge, each more than the gate
    from the others' centres (docs/decisions/fusion-duplicates-along-segment.md)."""
    dynamic_only: tuple[str, ...] = ("sta",)
    """Methods that only report dynamic objects: their silence is a static vote."""
    association_gate_px: float = 15.0
    """Objects of different methods closer than this may be the same object (design §7)."""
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
    coast_static_after: int = 2
    """An addition: a track that has missed this many consecutive samples is published
    ``static`` (it lives on, an obstacle at its predicted position, and keeps its own label
    for when it is measured again). Its position is then a prediction no method has
    confirmed for that long; on dev scenes such dynamic claims were mostly more than the
    scoring gate from every mover (docs/decisions/fusion-coasting-label.md). Above
    ``max_coast_samples``: never."""
    label_hysteresis: int = 2
    """Consecutive decisions needed to flip a track's label under the per-sample rules
    (``majority``, ``weighted``, ``any``, ``unanimous``); the ``evidence`` rule's memory is
    its decayed log-odds instead (``evidence_decay``, ``evidence_cap``)."""
    background: BackgroundConfig = field(default_factory=BackgroundConfig)
    """An addition for real scans of a parked scanner (:mod:`services.background`): when
    enabled and :meth:`Fusion.update` gets the scan, a candidate on the background is voted
    static (its log-odds set to ``-evidence_cap``). Off by default; bag runs turn it on."""
    free_space: FreeSpaceConfig = field(default_factory=FreeSpaceConfig)
    """An addition for real scans of a moving or parked scanner (:mod:`services.free_space`):
    when enabled and :meth:`Fusion.update` gets the scan and pose, a candidate that did not
    enter space earlier rays saw free, or lies next to structure, is voted static (log-odds
    ``-evidence_cap``). Off by default; bag runs turn it on."""

    def __post_init__(self) -> None:
        if self.vote_rule not in VOTE_RULES:
            raise ValueError(f"vote_rule: {self.vote_rule!r} is not one of {list(VOTE_RULES)}")
        for name in ("association_gate_px", "track_gate_chi2", "measurement_noise_px"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0")
        if self.process_noise < 0 or self.initial_speed_std <= 0:
            raise ValueError("process_noise must be >= 0 and initial_speed_std > 0")
        for name in ("confirm_hits", "max_coast_samples", "coast_static_after",
                     "label_hysteresis"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: must be >= 1")
        if any(w < 0 for w in self.weights.values()) or self.default_weight < 0:
            raise ValueError("weights: must be >= 0")
        for name, (dyn, sta) in [*self.evidence.items(), ("<default>", self.default_evidence)]:
            if not (np.isfinite(dyn) and np.isfinite(sta) and dyn >= 0 >= sta):
                raise ValueError(
                    f"evidence: {name}: a dynamic report must carry >= 0 and a static one <= 0"
                )
        if not np.isfinite(self.evidence_bias):
            raise ValueError("evidence_bias: must be finite")
        if not 0.0 <= self.evidence_decay <= 1.0:
            raise ValueError("evidence_decay: must be in [0, 1]")
        if not 0.0 <= self.track_decay <= 1.0:
            raise ValueError("track_decay: must be in [0, 1]")
        if not self.evidence_cap > 0:
            raise ValueError("evidence_cap: must be > 0")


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
class _Decision:
    """One fused candidate of this sample and what the votes say about it."""

    center: np.ndarray
    votes: dict[str, Label]
    label: Label
    confidence: float
    score: float
    """This sample's log-odds of dynamic (``log_odds``), whatever the rule."""
    reported_speed: float = 0.0
    """The largest speed (px/sample) a member reported with its own velocity estimate (a
    tracking method such as ``kf``), 0 when none did."""
    ends: np.ndarray | None = None
    """The endpoints of the longest member segment, (2, 2) px, world frame; None when no
    member reported endpoints."""
    free_scans: float = 0.0
    """How many earlier scans' rays crossed the centre's cell (:meth:`FreeSpaceGrid.evidence`;
    0 without a scan)."""
    structure_near: float = 0.0
    """1.0 when structure (an occupied cell) lies within the grid's ``structure_radius_px``."""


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
    evidence: float = 0.0
    """Accumulated log-odds of being dynamic (kept under every rule, so a runtime switch to
    ``evidence`` starts warm)."""
    model_evidence: float = 0.0
    """The track rule's accumulated model log-odds (kept under every rule, as ``evidence``)."""
    centers: list[np.ndarray] = field(default_factory=list)
    """The last ``BASELINE_SAMPLES + 1`` candidate centres this track was updated with."""
    ends: np.ndarray | None = None
    """The endpoints of its longest member at its last update (``_Decision.ends``)."""
    ends_step: tuple[float, float] = (0.0, 0.0)
    """How its longest member's two ends moved at this update (:func:`ends_step`), px."""
    first_center: np.ndarray = field(default_factory=lambda: np.zeros(2))
    """The candidate centre the track was born at."""
    coasted: int = 0
    """Samples the track has coasted through, in all."""
    recent_votes: np.ndarray = field(default_factory=lambda: np.zeros(len(VOTE_METHODS)))
    """Per :data:`VOTE_METHODS`, the decayed sum (:data:`VOTE_MEMORY`) of its votes, +1
    dynamic, -1 static, 0 silent."""
    dynamic_votes: np.ndarray = field(default_factory=lambda: np.zeros(len(VOTE_METHODS)))
    """Per :data:`VOTE_METHODS`, how many of its updates that method voted dynamic."""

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


def log_odds(
    votes: Mapping[str, Label],
    evidence: Mapping[str, tuple[float, float]],
    bias: float,
    default: tuple[float, float] = (1.0, -1.0),
) -> float:
    """Log-odds that a candidate is dynamic: `bias` plus each vote's log-likelihood ratio.

    Naive Bayes over the methods: ``evidence[m] = (dynamic report, static report)``; a method
    absent from `votes` (silent, or not answering) adds nothing.
    """
    total = bias
    for m, lab in votes.items():
        dyn, sta = evidence.get(m, default)
        total += dyn if lab == "dynamic" else sta
    return float(total)


def track_features(t: _Track, d: _Decision, turn_rad: float) -> np.ndarray:
    """The track model's inputs after `t` was updated with `d` (:data:`TRACK_FEATURES`, in
    order); `turn_rad` is this sample's estimated turn, rad/sample:

    - ``vote_evidence``: the track's decayed votes' log-odds (the evidence rule's ``L``);
    - ``speed_significance``: |v| / sqrt(var vx + var vy) of the track's Kalman state, how
      many standard deviations its speed is from standing still;
    - ``baseline_speed_px``: mean displacement px/sample of its last ``BASELINE_SAMPLES``
      updates (a steadier motion cue than the filter's velocity; 0 after one centre);
    - ``updates``: how often it was updated, at most :data:`UPDATES_CAP`;
    - ``reported_speed_px``: the largest speed a member method reported with its own
      velocity estimate (``kf``'s tracks), px/sample;
    - ``speed_px``: |v| of its Kalman state, px/sample;
    - ``life_speed_px``: its displacement since birth over its updates, px/sample;
    - ``turn_rad``: |turn| of the robot this sample (rad/sample, the odometry's estimate);
    - ``extent_px``: the longest member segment this update (a long wall and a walker's legs
      move their centres differently as the robot passes);
    - ``coast_share``: samples coasted over updates;
    - ``voters``: how many methods voted on this update;
    - ``ends_step_px``, ``ends_shear_px``: how the longest member's two ends moved since the
      last update (:func:`ends_step`: both alike for a rigid mover, such as an object moving
      along its own long edge whose centre hardly moves; one alone where an occlusion or
      the range moved it);
    - ``free_scans``, ``structure_near``: the free-space grid's evidence at this update's
      centre (:meth:`services.free_space.FreeSpaceGrid.evidence`, earlier scans only): how
      many scans' rays crossed its cell, at most :data:`FREE_SCANS_CAP` (a mover steps into
      space seen free), and whether structure is near (both 0 without scans);
    - ``vote_<m>``, ``recent_vote_<m>``, ``dynamic_share_<m>`` per :data:`VOTE_METHODS`: the
      method's vote now (+1 dynamic, -1 static, 0 silent), its decayed sum
      (:data:`VOTE_MEMORY`) and the share of updates it voted dynamic.

    Speeds, the significance and ``ends_step_px`` are capped at :data:`SPEED_CAP_PX`,
    ``ends_shear_px`` at four times that.
    """
    speed = math.hypot(float(t.x[2]), float(t.x[3]))
    spread = math.sqrt(max(float(t.P[2, 2] + t.P[3, 3]), 1e-12))
    steps = len(t.centers) - 1
    baseline = (float(np.linalg.norm(t.centers[-1] - t.centers[0])) / steps if steps >= 1
                else 0.0)
    life = float(np.linalg.norm(t.centers[-1] - t.first_center)) / max(t.hits - 1, 1)
    now = _vote_vector(d.votes)
    return np.concatenate([
        [t.evidence, min(speed / spread, SPEED_CAP_PX), min(baseline, SPEED_CAP_PX),
         min(t.hits, UPDATES_CAP), min(d.reported_speed, SPEED_CAP_PX),
         min(speed, SPEED_CAP_PX), min(life, SPEED_CAP_PX), abs(turn_rad), _length_px(d.ends),
         t.coasted / t.hits, len(d.votes), min(t.ends_step[0], SPEED_CAP_PX),
         min(t.ends_step[1], 4 * SPEED_CAP_PX), min(d.free_scans, FREE_SCANS_CAP),
         d.structure_near],
        now, t.recent_votes, t.dynamic_votes / t.hits,
    ])


def _vote_vector(votes: Mapping[str, Label]) -> np.ndarray:
    """Per :data:`VOTE_METHODS`: +1 for a dynamic vote, -1 for a static one, 0 silent."""
    return np.array([0.0 if (v := votes.get(m)) is None else 1.0 if v == "dynamic" else -1.0
                     for m in VOTE_METHODS])


def _longest(members: Mapping[str, Detection]) -> np.ndarray | None:
    """The longest member segment's endpoints, (2, 2) px (None when none has them)."""
    segments = [d.endpoints for d in members.values() if d.endpoints is not None]
    if not segments:
        return None
    return np.asarray(max(segments, key=lambda e: math.dist(*e)), float)


def _near(p: tuple[float, float], segments: np.ndarray, gate_px: float) -> bool:
    """Whether `p` lies within `gate_px` of any of `segments` ((S, 2, 2) px end pairs)."""
    d = point_segment_distance([p], segments[:, 0], segments[:, 1])
    return bool((d < gate_px).any())


def _length_px(ends: np.ndarray | None) -> float:
    """A segment's length, px (0 for None)."""
    return 0.0 if ends is None else math.dist(*ends)


def ends_step(before: np.ndarray | None, after: np.ndarray | None) -> tuple[float, float]:
    """How a segment's two ends moved from `before` to `after` ((2, 2) px each), ends paired
    to move least: (the smaller end displacement, |difference of the two displacements|). A
    rigid mover moves both ends alike (large, small); an end that an occlusion or the sensor's
    range moved moves alone (small, large); a still segment gives (0, 0). (0, 0) when either
    is None."""
    if before is None or after is None:
        return 0.0, 0.0
    straight, swapped = after - before, after[::-1] - before
    step = min((straight, swapped), key=lambda s: float(np.abs(s).sum()))
    a, b = float(np.hypot(*step[0])), float(np.hypot(*step[1]))
    return min(a, b), float(np.hypot(*(step[0] - step[1])))


def _sigmoid(x: float) -> float:
    return float(1.0 / (1.0 + np.exp(-x)))


def vote(
    votes: Mapping[str, Label],
    rule: VoteRule,
    weights: Mapping[str, float],
    *,
    evidence: Mapping[str, tuple[float, float]] | None = None,
    bias: float = 0.0,
) -> tuple[Label, float]:
    """Combine per-method labels into one label and a confidence in it (0.5..1).

    `evidence` (this sample's table, :meth:`Fusion._evidence`) and `bias` are read by the
    ``evidence`` rule only (``log_odds``), which needs them.
    """
    if rule in ("evidence", "track"):  # a candidate's label: its votes' evidence
        if evidence is None:
            raise ValueError("vote: the evidence rule needs an evidence table")
        score = log_odds(votes, evidence, bias)
        label_e: Label = "dynamic" if score > 0 else "static"
        return label_e, _sigmoid(abs(score))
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
        self._background = BackgroundModel(self.config.background)
        self._free_space = FreeSpaceGrid(self.config.free_space)

    def set_rule(self, rule: VoteRule) -> None:
        """Change the vote rule from the next sample on (the admin queryable calls this)."""
        if rule not in VOTE_RULES:
            raise ValueError(f"vote rule {rule!r} is not one of {list(VOTE_RULES)}")
        self.config = replace(self.config, vote_rule=rule)

    def reset(self) -> None:
        self._tracks = []
        self._next_id = 1
        self._background.reset()
        self._free_space.reset()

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
        self, reports: Mapping[str, Sequence[Detection]], omega_rad: float = 0.0,
        *, scan: ScanData | None = None, pose: PoseEstimate | None = None,
    ) -> list[FusedTrack]:
        """Fuse one sample. `reports` holds exactly the methods that answered for it; `scan`
        and `pose` (this sample's) feed the background model when it is enabled, and the
        free-space grid when the gate or the track rule reads it."""
        cfg = self.config
        methods = sorted(reports)
        weights = self._weights(methods, omega_rad)
        table = self._evidence(methods, omega_rad)
        decided: list[_Decision] = []
        for center, members in associate(reports, cfg.association_gate_px):
            votes: dict[str, Label] = {m: d.label for m, d in members.items()}
            for m in methods:
                if m not in votes and m in cfg.dynamic_only:
                    votes[m] = "static"
            label, conf = vote(votes, cfg.vote_rule, weights, evidence=table,
                               bias=cfg.evidence_bias)
            score = log_odds(votes, table, cfg.evidence_bias, cfg.default_evidence)
            speeds = [math.hypot(*d.velocity) for d in members.values() if d.velocity is not None]
            decided.append(_Decision(center, votes, label, conf, score, max(speeds, default=0.0),
                                     _longest(members)))
        if cfg.background.enabled and scan is not None:
            self._background.add(scan, pose)
            on_bg = self._background.on_background(np.array([d.center for d in decided]), pose)
            for d, static in zip(decided, on_bg, strict=True):
                if static:
                    d.label, d.confidence, d.score = "static", 1.0, -cfg.evidence_cap
        if scan is not None and pose is not None and self._reads_free_space():
            # The free-space grid of earlier rays: the track model's two features, and where
            # the gate is on, a candidate that did not enter free space is voted static.
            evidence = self._free_space.evidence(np.array([d.center for d in decided]))
            entered = self._free_space.entered(evidence)
            for d, (free_scans, structure), moved_in in zip(decided, evidence.tolist(), entered,
                                                            strict=True):
                d.free_scans, d.structure_near = free_scans, structure
                if cfg.free_space.enabled and not moved_in:
                    d.label, d.confidence, d.score = "static", 1.0, -cfg.evidence_cap
            self._free_space.add(scan, pose)  # after the decision: only earlier rays count

        self._predict()
        pairs = self._assign([d.center for d in decided])
        updated: list[tuple[_Track, _Decision, np.ndarray]] = []
        for ti, track in enumerate(self._tracks):
            if ti in pairs:
                d = decided[pairs[ti]]
                updated.append((track, d, self._correct(track, d, omega_rad)))
            else:
                track.misses += 1
                track.coasted += 1
                track.votes = {}
        self._label_updated(updated)
        self._tracks = [t for t in self._tracks if self._alive(t)]
        used = set(pairs.values())
        for ci, cand in enumerate(decided):
            if ci not in used:
                self._spawn(cand)
        published = [self._publish(t) for t in self._tracks]
        return self._without_duplicates(published) if cfg.suppress_duplicates else published

    def _reads_free_space(self) -> bool:
        """Whether anything reads the free-space grid: the gate, or the track rule's model.
        Otherwise its rays are not traced (on a bag's 768-beam scans, about half of fusion's
        time: decisions/fusion-free-space-features.md), and its two features stay 0; a swap
        to the track rule starts the grid on that sample."""
        return self.config.free_space.enabled or self.config.vote_rule == "track"

    def _without_duplicates(self, tracks: list[FusedTrack]) -> list[FusedTrack]:
        """`tracks` with each dynamic one near a stronger dynamic one published static
        (``FusionConfig.suppress_duplicates``): stronger = updated this sample rather than
        coasting, then the larger accumulated evidence of its rule (the track rule's model
        evidence, else the votes'), ties the older."""
        own = {t.id: t for t in self._tracks}
        track_rule = self.config.vote_rule == "track"

        def strength(t: FusedTrack) -> tuple[int, float, int]:
            it = own[t.id]
            return (it.misses, -(it.model_evidence if track_rule else it.evidence), t.id)

        gate = self.config.association_gate_px
        along = self.config.suppress_along_segment
        # Per kept track, (S, 2, 2) segments a duplicate lies near: its centre (a segment of
        # no length) and, with ``suppress_along_segment``, its latest segment.
        kept: list[np.ndarray] = []
        duplicate: set[int] = set()
        for t in sorted((t for t in tracks if t.label == "dynamic"), key=strength):
            if kept and _near(t.position, np.concatenate(kept), gate):
                duplicate.add(t.id)
                continue
            c = np.asarray(t.position, float)
            reach = [np.stack((c, c))]
            it = own[t.id]
            if along and it.misses == 0 and it.ends is not None:
                reach.append(it.ends)  # this sample's segment; a coasting track's is stale
            kept.append(np.stack(reach))
        return [replace(t, label="static") if t.id in duplicate else t for t in tracks]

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

    def _evidence(self, methods: Sequence[str], omega_rad: float) -> dict[str, tuple[float, float]]:
        """This sample's evidence table: a rotation-sensitive method's counts less while turning."""
        cfg = self.config
        rotating = abs(omega_rad) > cfg.rotation_threshold_rad
        out = {}
        for m in methods:
            dyn, sta = cfg.evidence.get(m, cfg.default_evidence)
            if rotating and m in cfg.rotation_sensitive:
                dyn, sta = dyn * cfg.rotation_weight_factor, sta * cfg.rotation_weight_factor
            out[m] = (dyn, sta)
        return out

    def _accumulate(self, t: _Track, score: float) -> None:
        cfg = self.config
        t.evidence = float(np.clip(cfg.evidence_decay * t.evidence + score, -cfg.evidence_cap,
                                   cfg.evidence_cap))

    def _decision(self, t: _Track, d: _Decision) -> tuple[Label, float]:
        """The label this sample argues for: the track's evidence under the evidence rule,
        its model evidence under the track rule (votes' evidence while it has no update)."""
        rule = self.config.vote_rule
        if rule == "track" and t.hits > 1:
            score = t.model_evidence
        elif rule in ("evidence", "track"):
            score = t.evidence
        else:
            return d.label, d.confidence
        label: Label = "dynamic" if score > 0 else "static"
        return label, _sigmoid(abs(score))

    def _correct(self, t: _Track, d: _Decision, turn_rad: float) -> np.ndarray:
        """Update `t` with `d`; returns its :func:`track_features` for the track model, which
        :meth:`_label_updated` then reads for every track updated this sample at once."""
        cfg = self.config
        t.x, t.P = tracking.correct(t.x, t.P, d.center, cfg.measurement_noise_px)
        t.hits += 1
        t.misses = 0
        t.votes = d.votes
        t.centers = [*t.centers[-BASELINE_SAMPLES:], np.asarray(d.center, float)]
        self._remember_votes(t, d)
        t.ends_step, t.ends = ends_step(t.ends, d.ends), d.ends
        self._accumulate(t, d.score)
        return track_features(t, d, turn_rad)

    def _label_updated(self, updated: Sequence[tuple[_Track, _Decision, np.ndarray]]) -> None:
        """The track model on every updated track's features in one walk, then each one's
        label (a track's label does not depend on another's, so the order is free)."""
        if not updated:
            return
        cfg = self.config
        z = cfg.track_model.log_odds_rows(np.array([f for _, _, f in updated]))
        for (t, d, _), zt in zip(updated, z.tolist(), strict=True):
            t.model_evidence = float(np.clip(cfg.track_decay * t.model_evidence + zt,
                                             -cfg.evidence_cap, cfg.evidence_cap))
            self._apply_label(t, *self._decision(t, d))

    @staticmethod
    def _remember_votes(t: _Track, d: _Decision) -> None:
        now = _vote_vector(d.votes)
        t.recent_votes = VOTE_MEMORY * t.recent_votes + now
        t.dynamic_votes = t.dynamic_votes + (now > 0)

    def _hysteresis(self) -> int:
        # The evidence and track rules' decisions are already decayed sums over samples: one
        # dissenting sample cannot undo them, and a second count on top only delays
        # detections (decision: docs/decisions/fusion-evidence-table.md).
        return 1 if self.config.vote_rule in ("evidence", "track") else self.config.label_hysteresis

    def _apply_label(self, t: _Track, label: Label, conf: float) -> None:
        if label == t.label:
            t.pending, t.pending_count = None, 0
            t.confidence = conf
            return
        if t.pending == label:
            t.pending_count += 1
        else:
            t.pending, t.pending_count = label, 1
        if t.pending_count >= self._hysteresis():
            t.label, t.confidence = label, conf
            t.pending, t.pending_count = None, 0

    def _spawn(self, d: _Decision) -> None:
        cfg = self.config
        x, P = tracking.initial_state(d.center, cfg.measurement_noise_px, cfg.initial_speed_std)
        t = _Track(
            id=self._next_id,
            x=x,
            P=P,
            label=d.label,
            confirm_hits=cfg.confirm_hits,
            confidence=d.confidence,
            votes=d.votes,
            centers=[np.asarray(d.center, float)],
            first_center=np.asarray(d.center, float),
            ends=d.ends,
        )
        self._remember_votes(t, d)
        self._accumulate(t, d.score)
        t.label, t.confidence = self._decision(t, d)
        self._next_id += 1
        self._tracks.append(t)

    def _alive(self, t: _Track) -> bool:
        if t.misses == 0:
            return True
        if t.hits < self.config.confirm_hits:
            return False  # a tentative track that misses once was noise
        return t.misses <= self.config.max_coast_samples

    def _publish(self, t: _Track) -> FusedTrack:
        label, confidence = t.label, t.confidence
        if label == "dynamic" and t.misses >= self.config.coast_static_after:
            label, confidence = "static", 0.5  # no measurement backs either label
        return FusedTrack(
            id=t.id,
            label=label,
            confidence=confidence,
            votes=dict(t.votes),
            position=(float(t.x[0]), float(t.x[1])),
            velocity=(float(t.x[2]), float(t.x[3])),
            covariance=t.P.copy(),
            state=t.state,
        )

