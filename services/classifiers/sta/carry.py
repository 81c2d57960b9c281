"""Keeping a perceived dynamic object while the sensors still see it (paper §2.1.1).

STA decides once per experience, on a sensor's first *near* reading (§2.1). What follows in the
paper is post-processing for tracking: "Once the presence of dynamic objects is identified,
their features are extracted ... which are required for tracking and avoiding these objects"
(§2.1.1). A robot avoiding a walker needs it reported for as long as it is in view, not only
at the one sample a sensor first read it near, and the walker moves from cone to cone as it
crosses. The paper does not say how STA follows the object once it is identified; this module
is the choice made here, in the spirit of Table I (a sensor that newly reads an object takes
the decision of the neighbour that "had experienced the object earlier"):

1. **Decided** — a sensor whose experience STA classifies dynamic this sample carries the
   object from now on.
2. **Continued** — a carrying sensor keeps carrying while its readings follow the object: it
   reads something, and that reading is within ``follow_px`` of the range predicted from its
   last carried reading and rate (constant range rate; the object and the robot move at
   constant speed over a few samples, §2.1). A jump beyond that — the object left the cone and
   the sensor now sees what was behind or in front of it — or a blank ends it.
3. **Handed over** — a sensor that is not carrying, whose current sequence began at most
   ``window_samples`` ago (it newly picked something up: the object crossing into its cone),
   carries the object when itself or a neighbour (n - 1, n + 1) carried it within the last
   ``window_samples`` samples and its reading is within ``handoff_px`` of that neighbour's
   predicted range. The window bridges the 5° blind gaps between the 10° cones (§2.1), which
   an object's edge crosses in a sample or two. A sensor that has watched its object for
   longer than the window is left alone: what it sees is something it was already following,
   not the crossing object.

A sensor the Table I post-processing decided *static* this sample is not handed the object
(its own experience of the same reading is the more specific evidence).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CarryConfig:
    """Thresholds of the carrier (the paper is silent; see the module doc)."""

    follow_px: float = 4.0
    """A carried reading may differ this much from its constant-rate prediction: 8 sigma of
    the 0.5 px range noise (design §6), plus the drift of a cone's nearest point as it slides
    across a curved or tilted object."""
    handoff_px: float = 10.0
    """A neighbour's new reading within this of the carried range is the same object: the
    width of a walker (radius 4-10 px in §2.1's data) seen from two cones 15° apart."""
    window_samples: int = 3
    """How recently a neighbour must have carried the object, and how young the receiving
    sensor's sequence must be, for a hand-over (two samples cross a 5° gap at the ring's
    closest ranges)."""
    max_rate_px: float = 11.0
    """Range rates are clipped to this, px/sample: the fastest closing in §2.1's data
    (robot 5 + object 6 px/sample); a larger step is a jump, not motion."""

    def __post_init__(self) -> None:
        if not self.follow_px > 0:
            raise ValueError(f"follow_px must be > 0, got {self.follow_px}")
        if not self.handoff_px > 0:
            raise ValueError(f"handoff_px must be > 0, got {self.handoff_px}")
        if self.window_samples < 1:
            raise ValueError(f"window_samples must be >= 1, got {self.window_samples}")
        if not self.max_rate_px > 0:
            raise ValueError(f"max_rate_px must be > 0, got {self.max_rate_px}")


class DynamicCarrier:
    """Per-sensor memory of the dynamic object each sensor follows; one update per sample."""

    def __init__(self, n_sensors: int, config: CarryConfig = CarryConfig()) -> None:
        if n_sensors < 1:
            raise ValueError(f"n_sensors must be >= 1, got {n_sensors}")
        self.n_sensors = n_sensors
        self.config = config
        ids = np.arange(n_sensors)
        self._sources = [
            ((ids + offset >= 0) & (ids + offset < n_sensors),
             np.clip(ids + offset, 0, n_sensors - 1))
            for offset in (0, -1, 1)
        ]
        """Per source offset n, n - 1, n + 1: which sensors have it, and its index (clipped)."""
        self.reset()

    def reset(self) -> None:
        """Forget every carried object."""
        b = self.n_sensors
        self.carrying = np.zeros(b, dtype=bool)
        """The sensor follows a dynamic object at this sample."""
        self.last_px = np.full(b, np.nan)
        """Last carried reading of every sensor (kept after carrying ends, for hand-overs)."""
        self.rate_px = np.zeros(b)
        """Range change per sample of the carried object, px/sample (negative = closing)."""
        self.age_samples = np.full(b, 10**6, dtype=np.int64)
        """Samples since the sensor last carried (0 = this sample)."""
        self.confidence = np.zeros(b)
        """Confidence of the decision the carried object goes back to."""

    def update(self, ranges_px: np.ndarray, decided: np.ndarray, decided_rate_px: np.ndarray,
               confidence: np.ndarray, sequence_age: np.ndarray,
               decided_static: np.ndarray) -> np.ndarray:
        """Advance one sample; returns the (B,) bool mask of carrying sensors.

        `ranges_px` (inf = blank) are this sample's readings, `decided` the sensors STA reports
        dynamic from their own experience this sample, `decided_rate_px` their range rate
        (NaN = unknown, taken as 0), `confidence` their confidence, `sequence_age` the number
        of readings in each sensor's current sequence, `decided_static` the sensors whose
        experience was classified static this sample.
        """
        cfg = self.config
        r = np.asarray(ranges_px, dtype=float)
        live = np.isfinite(r)
        predicted = self.last_px + self.rate_px * (self.age_samples + 1)
        was = self.carrying
        follows = was & live & (np.abs(r - predicted) <= cfg.follow_px)

        young = live & ~was & ~decided & ~decided_static & (sequence_age <= cfg.window_samples)
        recent = self.age_samples < cfg.window_samples
        # Candidate sources n, n - 1, n + 1 (no wrap-around: a fan has no neighbour past its
        # edge, and on a ring the sensors at the wrap look straight behind); the nearest
        # predicted range within handoff_px wins, ties to the lower offset in this order.
        best_gap = np.full(self.n_sensors, np.inf)
        source = np.full(self.n_sensors, -1)
        # Only young sensors can receive; most samples have none, and the search is then a
        # no-op.
        for ok, kc in self._sources if young.any() else ():
            gap = np.where(ok & recent[kc], np.abs(r - predicted[kc]), np.inf)
            better = young & (gap <= cfg.handoff_px) & (gap < best_gap)
            best_gap[better] = gap[better]
            source[better] = kc[better]
        new = source >= 0

        # Each masked assignment is guarded by its mask's any(): most samples carry nothing,
        # and numpy's per-call cost on empty selections is the bulk of this update.
        rate = np.zeros(self.n_sensors)
        if follows.any():
            step = r[follows] - self.last_px[follows]
            rate[follows] = np.clip(step / (self.age_samples[follows] + 1),
                                    -cfg.max_rate_px, cfg.max_rate_px)
        conf = self.confidence.copy()
        if new.any():
            rate[new] = self.rate_px[source[new]]
            conf[new] = self.confidence[source[new]]
        if decided.any():
            own = np.nan_to_num(np.asarray(decided_rate_px, dtype=float)[decided], nan=0.0)
            rate[decided] = np.clip(own, -cfg.max_rate_px, cfg.max_rate_px)
            conf[decided] = np.asarray(confidence, dtype=float)[decided]

        carrying = decided | follows | new
        self.age_samples = np.where(carrying, 0, self.age_samples + 1)
        self.last_px = np.where(carrying, r, self.last_px)
        self.rate_px = np.where(carrying, rate, self.rate_px)
        self.confidence = np.where(carrying, conf, self.confidence)
        self.carrying = carrying
        return carrying.copy()
