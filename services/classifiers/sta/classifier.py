"""STA as a :class:`~services.classifiers.base.Classifier` (paper §2.1, §2.1.1, §2.2, Fig. 11).

Per sample: every reading is classified by the fuzzy sets (Fig. 5) and appended to its
sensor's sequence (:mod:`.voc`); a sensor whose sequence reaches its first *near* has its VOC
classified by the network (Fig. 2), corrected by Table I when the experience is a sudden
decrease (§2.1.1); rear sensors use the rear-sensor rule instead; a sensor keeps its decision
while it stays near or very near. The dynamic sensors' readings go through the feature
extractor (``beams=...``) for the objects' endpoints and centres in the world frame.

Choices where the paper is silent (each tested in tests/classifiers/test_sta_classifier.py):

- Table I is applied to sudden experiences (:mod:`.voc`), as §2.1.1 says. Sensor m must
  "have experienced the object earlier": the comparator C is 1 only when m's latest reading
  is in the same or an adjacent fuzzy set as n's *and* m's sequence began before n's. C_m is
  m's final decision (after its own post-processing, so a wall swept outward sensor by
  sensor inherits the centre-most verdict); see :meth:`StaClassifier._neighbour_decision`
  for an m that has not reached near yet.
- Sequences under way on the first sample (or right after a rotation) have no known past
  and yield no decision until they restart.
- Rotation (§2.2): while |omega| of the pose exceeds ``rotation_threshold_rad`` (design §7's
  2°/sample) the sequences are frozen — readings taken while turning see a different scene.
  On the first rotating sample, every front sensor with an unfinished, closing sequence has
  its VOC completed by :func:`.postprocess.extrapolate_voc` and classified; the dynamic ones
  are reported once, located from the last scan before the rotation. When the rotation ends
  every sequence starts afresh.
- The robot velocity input v_r is the pose's average velocity ``PoseEstimate.v``.
- Table I's comparator looks at sensor m's most recent reading *within the last
  ``neighbour_window_samples``*, not only at this sample's: the cones are 10° wide and 15°
  apart (§2.1), so the edge of an object passing outward from m to n crosses a 5° blind gap
  and m often reads nothing (or something behind) at the very sample n picks the object up.
  m's decision is then the one it had at that reading. The training data leaves out exactly
  these experiences with the same window (:class:`.dataset.DatasetConfig`), because at run
  time Table I decides them.
- The rear-sensor rule also checks §2.1.1's "average decrease in distance of separation over
  a time window" (:func:`.postprocess.rear_rule`).
- A dynamic object, once perceived, stays reported while the sensors follow it, from cone to
  cone (:mod:`.carry`): §2.1.1 identifies the object for tracking and avoidance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np

from services.classifiers.base import Classifier, Input
from services.features.core import extract_features
from services.odometry.core import cone_edge_sides, project_scan
from services.types import Detection, Observation, PoseEstimate, ScanData

from .carry import CarryConfig, DynamicCarrier
from .fuzzy import FuzzyClass, FuzzyConfig, classify_ranges, comparable
from .laser import LaserConfig, adapt_observation
from .network import NumpyNet
from .postprocess import (
    adjacent_table,
    closing_rate_px,
    extrapolate_voc,
    rear_mask,
    rear_rule,
    table_i,
)
from .voc import TemporalOrderExtractor, VocConfig

_BLANK = int(FuzzyClass.BLANK)
_MEDIUM = int(FuzzyClass.MEDIUM)
"""FuzzyClass members as plain ints (an IntEnum member lookup costs about a microsecond)."""

DEFAULT_WEIGHTS = Path(__file__).with_name("weights.npz")
"""The trained network shipped with the package (``dynobs train sta`` rewrites it)."""


@dataclass(frozen=True)
class StaConfig:
    """Settings of the STA classifier; the fuzzy and VOC parts have their own configs."""

    fuzzy: FuzzyConfig = field(default_factory=FuzzyConfig)
    """Membership functions of Fig. 5."""
    voc: VocConfig = field(default_factory=VocConfig)
    """Restart rules of the temporal order extractor (§2.1)."""
    decision_threshold: float = 0.5
    """Network output at or above this is C_n = 1, dynamic (Fig. 2's binary output)."""
    rotation_threshold_rad: float = math.radians(2.0)
    """|omega| per sample above which the robot counts as rotating (design §7: 2°/sample)."""
    rear_beyond_rad: float = math.pi / 2
    """Sensors looking more than this off the heading are rear sensors (§2.1.1)."""
    rear_confidence: float = 0.9
    """Confidence reported for the rear-sensor rule, which has no network output; below 1
    because the rule only knows the range fell from far to medium."""
    rear_min_closing_px: float = 1.0
    """Least average decrease of a rear sensor's range, px/sample, over its last readings
    (§2.1.1's "average decrease ... over a time window"): twice the 0.5 px noise (design §6),
    so flicker never fires; an overtaker slower than this is no threat for many samples."""
    rear_max_step_px: float = 8.0
    """A rear sensor's range falling by more than this in one sample is a jump onto another
    object, not an approach: an object behind closes by at most its own speed, 6 px/sample in
    §2.1's data, plus noise and cone drift."""
    neighbour_window_samples: int = 5
    """How recent sensor m's reading may be for Table I's comparator (module doc); the same
    window as DatasetConfig.neighbour_window."""
    carry: CarryConfig = field(default_factory=CarryConfig)
    """Following a perceived dynamic object from sensor to sensor (:mod:`.carry`)."""
    laser: LaserConfig = field(default_factory=LaserConfig)
    """An addition for laser scans (:mod:`.laser`): every beam a sensor, or virtual sonars."""

    def __post_init__(self) -> None:
        if not 0 < self.decision_threshold < 1:
            raise ValueError(
                f"decision_threshold must be in (0, 1), got {self.decision_threshold}"
            )
        if not self.rotation_threshold_rad > 0:
            raise ValueError(
                f"rotation_threshold_rad must be > 0, got {self.rotation_threshold_rad}"
            )
        if not 0 < self.rear_beyond_rad < math.pi:
            raise ValueError(f"rear_beyond_rad must be in (0, pi), got {self.rear_beyond_rad}")
        if not 0 < self.rear_confidence <= 1:
            raise ValueError(f"rear_confidence must be in (0, 1], got {self.rear_confidence}")
        if not self.rear_min_closing_px >= 0:
            raise ValueError(
                f"rear_min_closing_px must be >= 0, got {self.rear_min_closing_px}"
            )
        if not self.rear_max_step_px > 0:
            raise ValueError(f"rear_max_step_px must be > 0, got {self.rear_max_step_px}")
        if self.neighbour_window_samples < 0:
            raise ValueError(
                f"neighbour_window_samples must be >= 0, got {self.neighbour_window_samples}"
            )
        if self.voc.max_range_px != self.fuzzy.max_range_px:
            raise ValueError(
                f"voc.max_range_px ({self.voc.max_range_px}) must equal fuzzy.max_range_px "
                f"({self.fuzzy.max_range_px})"
            )


class StaClassifier(Classifier):
    """The spatio-temporal approach; reports only dynamic objects."""

    name: ClassVar[str] = "sta"
    inputs: ClassVar[frozenset[Input]] = frozenset({"scan", "pose"})
    reports_static: ClassVar[bool] = False

    def __init__(
        self,
        config: StaConfig | None = None,
        weights: Path | None = None,
        net: NumpyNet | None = None,
    ) -> None:
        """Load `weights` (default: the shipped file) unless a `net` is given directly."""
        self.config = config or StaConfig()
        self.net = net if net is not None else NumpyNet.load(weights or DEFAULT_WEIGHTS)
        self._n_beams = -1
        self.reset()

    def load_weights(self, path: Path) -> None:
        """Swap in another trained network; raises WeightsError naming `path` if unusable."""
        self.net = NumpyNet.load(Path(path))
        self.reset()

    def reset(self) -> None:
        self._n_beams = -1
        self._allocate(0)
        self._frozen = False
        self._last: tuple[ScanData, PoseEstimate] | None = None
        self.last_classes = np.zeros(0, dtype=np.int8)
        """Fuzzy class of every reading of the last sample (for inspection and tests)."""
        self.last_dynamic = np.zeros(0, dtype=bool)
        """Which sensors were reported dynamic on the last sample."""

    def _setup(self, bearings_rad: np.ndarray) -> None:
        b = len(bearings_rad)
        self._n_beams = b
        self._extractor = TemporalOrderExtractor(b, self.config.voc)
        self._carrier = DynamicCarrier(b, self.config.carry)
        self._adjacent = adjacent_table(bearings_rad)
        full_ring = float(np.ptp(np.unwrap(np.sort(bearings_rad)))) > math.pi
        ids = np.arange(b)
        outward = 2 * ids - self._adjacent
        # The neighbour away from the centre; on a full ring sensor 0's is the last one.
        self._outward = np.where(full_ring, outward % b, np.where(
            (outward >= 0) & (outward < b), outward, ids))
        self._rear = rear_mask(bearings_rad, self.config.rear_beyond_rad)
        self._allocate(b)

    def _allocate(self, b: int) -> None:
        self._net_c = np.zeros(b, dtype=bool)
        """C_n: the network's output on the sensor's current VOC."""
        self._has_net = np.zeros(b, dtype=bool)
        self._y = np.zeros(b, dtype=bool)
        """Y_n: the decision after post-processing."""
        self._rear_fired = np.zeros(b, dtype=bool)
        self._prob = np.zeros(b)
        self.vocs = np.zeros((b, 2), dtype=np.int64)
        """VOC each sensor's current decision was made on (extrapolated under rotation)."""
        self._t = 0
        """Samples classified since the last reset (the clock of the records below)."""
        k = self.config.voc.history_samples
        # Each sensor's state at its last live sample, for Table I's windowed comparator.
        self._seen_t = np.full(b, -(10**6), dtype=np.int64)
        self._seen_class = np.zeros(b, dtype=np.int8)
        self._seen_start = np.zeros(b, dtype=np.int64)
        """Sample the then-current sequence began."""
        self._seen_decision = np.full(b, -1, dtype=np.int8)
        """-1 undecided, else the dynamic (1) / static (0) decision the sensor held."""
        self._seen_inherited = np.zeros(b, dtype=bool)
        self._seen_counts = np.zeros((b, 2), dtype=np.int64)
        self._seen_history = np.full((b, k), np.nan)

    def _clear_decisions(self, mask: np.ndarray) -> None:
        self._net_c[mask] = False
        self._has_net[mask] = False
        self._y[mask] = False
        self._rear_fired[mask] = False
        self._prob[mask] = 0.0

    def classify(self, obs: Observation) -> list[Detection]:
        obs = adapt_observation(obs, self.config.laser)  # a laser scan (.laser)
        scan, pose = obs.scan, obs.pose
        ranges = np.asarray(scan.ranges_px, dtype=float)
        if len(ranges) != self._n_beams:
            self._setup(np.asarray(scan.bearings_rad, dtype=float))
        limited = np.where(ranges < scan.max_range_px, ranges, np.inf)
        classes = classify_ranges(limited, self.config.fuzzy)
        self.last_classes = classes

        if abs(pose.omega_rad) > self.config.rotation_threshold_rad:
            self.last_dynamic = np.zeros(self._n_beams, dtype=bool)
            if self._frozen:
                return []
            self._frozen = True
            self._t += 1
            return self._extrapolate()
        if self._frozen:
            self._frozen = False
            self._extractor.reset()
            self._clear_decisions(np.ones(self._n_beams, dtype=bool))
            self._carrier.reset()
            # Readings before the turn lie in other directions now: no neighbour record holds.
            self._seen_t[:] = -(10**6)

        step = self._extractor.update(limited, classes)
        self._clear_decisions(step.restarted)
        front = ~self._rear
        done = np.flatnonzero(step.completed & front & ~step.inherited)
        if done.size:
            p = self.net.probability(pose.v, step.voc[done])
            self._prob[done] = p
            self._net_c[done] = p >= self.config.decision_threshold
            self._has_net[done] = True
            self.vocs[done] = step.voc[done]
            # Centre-most first, so that a sensor's C_m is its neighbour's final decision even
            # when both complete on this sample (a wall swept into several cones at once).
            order = np.argsort(np.abs(np.angle(np.exp(1j * scan.bearings_rad[done]))),
                               kind="stable")
            for n in done[order]:
                y = bool(self._net_c[n])
                if step.sudden[n]:
                    c_m = self._neighbour_decision(int(self._adjacent[n]), int(n), classes,
                                                   pose.v)
                    if c_m is None:
                        y = bool(table_i(0, int(y), 0))
                    else:
                        y = bool(table_i(int(c_m), int(y), 1))
                self._y[n] = y

        # A rear sensor that suddenly reads an object near (§2.1.1's "sudden decrease") gets
        # the same Table I check as a front one, with C_n = 1 as for any [0, 0] (§2.1: dynamic
        # "irrespective of the robot's velocity"): the rear rule below only sees objects that
        # close in from far, and an object crossing behind the robot never does. A static
        # object reaches a rear cone only by drifting back through its centre-ward neighbour,
        # which Table I then consults. One that arrives from the outward (rear-ward)
        # neighbour is overtaking from behind: the case §2.1.1 gives to the rear rule, so it
        # is left to it (Fig. 20's walker is perceived by sensor 5, not earlier).
        rear_sudden = np.flatnonzero(step.completed & self._rear & ~step.inherited & step.sudden)
        for n in rear_sudden:
            if self._seen_by(self._outward[n], int(n), classes):
                continue
            c_m = self._neighbour_decision(int(self._adjacent[n]), int(n), classes, pose.v)
            self._y[n] = bool(table_i(0, 1, 0) if c_m is None else table_i(int(c_m), 1, 1))
            self._has_net[n] = True
            self._prob[n] = self.config.rear_confidence
            self.vocs[n] = step.voc[n]

        ex = self._extractor
        # The rear rule and the closing rate cost more than everything else in a quiet
        # sample; both are skipped when they cannot matter: the rule is False wherever its
        # first condition (a far reading, now medium or closer) is, and the carrier reads the
        # rate only of sensors decided dynamic.
        maybe = self._rear & ~self._rear_fired & ~step.inherited
        closing: np.ndarray | None = None
        if np.any(maybe & (step.voc[:, 0] >= 1) & (classes >= _MEDIUM)):
            closing = closing_rate_px(ex.history_px)
            fires = maybe & rear_rule(
                step.voc, classes, ex.history_px, self.config.rear_min_closing_px,
                self.config.rear_max_step_px, closing_px=closing)
        else:
            fires = np.zeros(self._n_beams, dtype=bool)
        self._rear_fired |= fires
        self._prob[fires] = self.config.rear_confidence
        self.vocs[fires] = step.voc[fires]

        live = classes != _BLANK
        decided = (self._y & (step.completed | step.holding)) | (self._rear_fired & live)
        decided_static = self._has_net & ~self._y & (step.completed | step.holding)
        if closing is None and decided.any():
            closing = closing_rate_px(ex.history_px)
        rate = np.zeros(self._n_beams) if closing is None else -closing
        carried = self._carrier.update(limited, decided, rate,
                                       self._prob, ex.length, decided_static)
        handed = carried & ~decided
        self._prob[handed] = self._carrier.confidence[handed]
        self._remember(live, carried)
        self._t += 1
        self.last_dynamic = carried
        self._last = (scan, pose)
        return self._detections(scan, pose, np.flatnonzero(carried))

    def _seen_by(self, k: int, n: int, classes: np.ndarray) -> bool:
        """Whether sensor k read something comparable with n's reading now or within the
        last ``neighbour_window_samples``."""
        if k == n:
            return False
        if classes[k] != FuzzyClass.BLANK and comparable(int(classes[n]), int(classes[k])):
            return True
        return bool(self._t - int(self._seen_t[k]) <= self.config.neighbour_window_samples
                    and comparable(int(classes[n]), int(self._seen_class[k])))

    def _remember(self, live: np.ndarray, dynamic: np.ndarray) -> None:
        """Record every live sensor's state for Table I's windowed comparator."""
        ex = self._extractor
        self._seen_t[live] = self._t
        self._seen_class[live] = self.last_classes[live]
        self._seen_start[live] = self._t - ex.length[live] + 1
        decision = np.where(self._has_net | dynamic, (self._y | dynamic).astype(np.int8), -1)
        self._seen_decision[live] = decision[live]
        self._seen_inherited[live] = ex.inherited[live]
        self._seen_counts[live] = ex.counts[live]
        self._seen_history[live] = ex.history_px[live]

    def _neighbour_decision(self, m: int, n: int, classes: np.ndarray,
                            v_r: float) -> bool | None:
        """C_m of Table I when the comparator C is 1, or None when C = 0.

        C = 1 needs a reading of m in the same or an adjacent fuzzy set as n's latest, and m to
        "have experienced the object earlier" (§2.1.1): the sequence m was following then began
        before n's. m's reading is its current one or, failing that, its last one within
        ``neighbour_window_samples`` (module doc: the blind gap between cones). C_m is then
        m's decision at that reading if it had one; for a sequence inherited from the start of
        the run it is 0 (the scene the robot wakes up to counts as static); otherwise m's
        unfinished VOC is completed by the §2.2 extrapolation and classified, and one that is
        not closing in (no completion) is a static experience.
        """
        if m == n:
            return None
        ex = self._extractor
        start_n = self._t - int(ex.length[n]) + 1
        live_m = classes[m] != FuzzyClass.BLANK
        if (live_m and comparable(int(classes[n]), int(classes[m]))
                and self._t - int(ex.length[m]) + 1 < start_n):
            if self._has_net[m]:
                return bool(self._y[m])
            if self._carrier.carrying[m]:
                return True
            inherited, history = bool(ex.inherited[m]), ex.history_px[m]
            counts = (int(ex.counts[m, 0]), int(ex.counts[m, 1]))
        elif (self._t - int(self._seen_t[m]) <= self.config.neighbour_window_samples
              and comparable(int(classes[n]), int(self._seen_class[m]))
              and int(self._seen_start[m]) < start_n):
            if self._seen_decision[m] >= 0:
                return bool(self._seen_decision[m])
            inherited, history = bool(self._seen_inherited[m]), self._seen_history[m]
            counts = (int(self._seen_counts[m, 0]), int(self._seen_counts[m, 1]))
        else:
            return None
        if inherited or self._rear[m]:
            return False
        voc = extrapolate_voc(history, counts, self.config.fuzzy)
        if voc is None:
            return False
        return bool(self.net.probability(v_r, np.array([voc]))[0] >= self.config.decision_threshold)

    def _extrapolate(self) -> list[Detection]:
        """Complete the unfinished VOCs at the onset of a rotation (§2.2)."""
        if self._last is None:
            return []
        scan, pose = self._last
        ex = self._extractor
        unfinished = (
            ~self._rear & (ex.length > 0) & ~ex.decided
            & ((ex.prev_class == FuzzyClass.FAR) | (ex.prev_class == FuzzyClass.MEDIUM))
        )
        found: list[int] = []
        for n in np.flatnonzero(unfinished):
            voc = extrapolate_voc(ex.history_px[n], (int(ex.counts[n, 0]), int(ex.counts[n, 1])),
                                  self.config.fuzzy)
            if voc is None:
                continue
            p = float(self.net.probability(pose.v, np.array([voc]))[0])
            if p >= self.config.decision_threshold:
                self._prob[n] = p
                self.vocs[n] = voc
                found.append(int(n))
        return self._detections(scan, pose, np.array(found, dtype=int))

    def _detections(self, scan: ScanData, pose: PoseEstimate,
                    sensors: np.ndarray) -> list[Detection]:
        if sensors.size == 0:
            return []
        # The projection and the extractor's cone slack read the same §3.3 cone sides of this
        # scan (both at their default jump parameters); computing them once halves that cost.
        sides = None
        if scan.cone_rad > 0.0:
            sides = cone_edge_sides(np.asarray(scan.ranges_px, dtype=np.float64),
                                    np.asarray(scan.bearings_rad, dtype=np.float64))
        points = project_scan(scan, pose, sides=sides)
        wanted = {int(n) for n in sensors}
        out: list[Detection] = []
        covered: set[int] = set()
        for seg in extract_features(scan, points, beams=wanted, sides=sides):
            mine = [b for b in seg.beams if b in wanted]
            if not mine:
                continue
            covered.update(seg.beams)
            out.append(Detection(
                center=seg.center,
                label="dynamic",
                confidence=float(max(self._prob[b] for b in mine)),
                endpoints=seg.endpoints,
                beams=tuple(int(b) for b in seg.beams),
            ))
        # A dynamic reading the feature extractor kept in no edge (e.g. a lone echo) is still
        # reported, at its own world point.
        for n in sorted(wanted - covered):
            x, y = points[n]
            if np.isfinite(x) and np.isfinite(y):
                out.append(Detection(center=(float(x), float(y)), label="dynamic",
                                     confidence=float(self._prob[n]), beams=(n,)))
        return out
