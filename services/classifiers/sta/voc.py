"""Temporal order extractor of STA (paper §2.1, Fig. 2).

Per sensor, the fuzzy classes of its readings form a sequence such as ``bbffmm...``; what the
network sees is the VOC (vector of occurrences of classes) ``[y1, y2]`` = [number of *far*,
number of *medium*] counted until the first *near* (or closer) reading.

The paper says when a VOC ends (the first near) but not when a sequence starts over. The rules
here, applied per sensor in this order every sample:

1. **Blank again** — a blank reading (no echo) empties the sequence: whatever the sensor
   follows next is a new experience (Fig. 4: free space, then an object suddenly near).
2. **Object lost / a new object by a jump** — before the first near, a reading more than
   ``lost_px`` beyond the closest reading of the current sequence means the object it was
   following receded or left the cone and the sensor now sees something farther: the
   sequence starts over with this reading. A jump *inward* does not restart it: a nearer
   object appearing in front of what the sensor saw is the transverse-object signature STA
   exists to catch (Figs. 4, 19: VOCs like [7, 0]). Fuzzy-class flicker at a band edge
   (noise) is far below ``lost_px``.
3. **Decision over** — after its first near the sensor holds its decision while it stays
   near/very near; a reading back in medium or far starts a new sequence with that reading.

4. **Inherited** — sequences already under way on the first sample after :meth:`reset`
   (the start of a run, the end of a rotation) have an unknown past: they are flagged
   ``inherited`` until they restart, and their VOC is not an experience.

A VOC is complete on the first sample its sequence reads near or very near. The experience
is *sudden* (§2.1.1's "sudden decrease in a sensor reading", Figs. 9 and 20) when the
sensor did not watch the object close in from the edge of its range: the sequence's first
reading was more than ``appear_margin_px`` inside the range limit (the object was swept into
the cone, or crossed into it, rather than coming in from beyond range), or its completing
reading is not comparable (same or adjacent fuzzy set) with the previous one (far then near,
medium then very near). The
classifier applies the Table I check to sudden experiences.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .fuzzy import FuzzyClass

# Plain ints of the classes for the per-sample update: an IntEnum member lookup costs about a
# microsecond each, on a path that runs a few dozen of them every sample.
_BLANK = int(FuzzyClass.BLANK)
_FAR = int(FuzzyClass.FAR)
_MEDIUM = int(FuzzyClass.MEDIUM)
_NEAR = int(FuzzyClass.NEAR)


@dataclass(frozen=True)
class VocConfig:
    """Restart rules of the temporal order extractor (the paper is silent; see module doc)."""

    lost_px: float = 5.0
    """A reading this far beyond the sequence's closest one restarts it (10 sigma of the
    0.5 px sensor noise of design §6, well under one band of 28.8 px)."""
    appear_margin_px: float = 12.0
    """A sequence whose first reading is more than this inside ``max_range_px`` appeared
    within range (sudden); 12 px exceeds one sample of the fastest closing in the paper's
    data (5 + 6 px/sample, §2.1), so an object coming in from beyond range never counts."""
    max_range_px: float = 100.0
    """The range limit the margin is measured from (FuzzyConfig.max_range_px)."""
    history_samples: int = 4
    """Recent readings kept per sensor for the rotation extrapolation of §2.2."""

    def __post_init__(self) -> None:
        if not self.lost_px > 0:
            raise ValueError(f"lost_px must be > 0, got {self.lost_px}")
        if not self.appear_margin_px >= 0:
            raise ValueError(f"appear_margin_px must be >= 0, got {self.appear_margin_px}")
        if not self.max_range_px > self.appear_margin_px:
            raise ValueError(f"max_range_px must exceed appear_margin_px, got {self.max_range_px}")
        if self.history_samples < 2:
            raise ValueError(f"history_samples must be >= 2, got {self.history_samples}")


@dataclass(frozen=True)
class VocStep:
    """What one sample did to every sensor's sequence; all arrays have shape (B,)."""

    completed: np.ndarray
    """bool: the sequence reached its first near on this sample (the VOC is final)."""
    holding: np.ndarray
    """bool: the sequence is past its first near and still near/very near."""
    voc: np.ndarray
    """(B, 2) int: [y1 far count, y2 medium count] of the current sequence."""
    sudden: np.ndarray
    """bool: the completed experience is a sudden decrease (module doc, §2.1.1)."""
    restarted: np.ndarray
    """bool: the sequence started over on this sample (any rule of the module doc)."""
    inherited: np.ndarray
    """bool: the sequence was already under way when the extractor was (re)started."""


class TemporalOrderExtractor:
    """Per-sensor sequences of fuzzy classes for a ring or fan of ``n_sensors`` beams.

    Vectorised over sensors: one :meth:`update` per sample, in sample order.
    """

    def __init__(self, n_sensors: int, config: VocConfig = VocConfig()) -> None:
        if n_sensors < 1:
            raise ValueError(f"n_sensors must be >= 1, got {n_sensors}")
        self.n_sensors = n_sensors
        self.config = config
        self.reset()

    def reset(self) -> None:
        """Empty every sequence."""
        b, k = self.n_sensors, self.config.history_samples
        self.counts = np.zeros((b, 2), dtype=np.int64)
        self.length = np.zeros(b, dtype=np.int64)
        """Readings in the current sequence (0 = empty)."""
        self.closest_px = np.full(b, np.inf)
        self.prev_class = np.full(b, int(FuzzyClass.BLANK), dtype=np.int8)
        self.decided = np.zeros(b, dtype=bool)
        self.entry_px = np.full(b, np.inf)
        """First reading of the current sequence."""
        self.inherited = np.zeros(b, dtype=bool)
        """The sequence was under way at the first update after reset (rule 4)."""
        self._fresh = True
        self.history_px = np.full((b, k), np.nan)
        """Last k readings of the current sequence, oldest first; NaN before its start."""

    def update(self, ranges_px: np.ndarray, classes: np.ndarray) -> VocStep:
        """Append this sample's readings (px) and their fuzzy classes to every sequence."""
        r = np.asarray(ranges_px, dtype=float)
        c = np.asarray(classes, dtype=np.int8)
        if r.shape != (self.n_sensors,) or c.shape != (self.n_sensors,):
            raise ValueError(
                f"ranges_px and classes must have shape ({self.n_sensors},), "
                f"got {r.shape} and {c.shape}"
            )
        blank = c == _BLANK
        close = c >= _NEAR
        # A decided sequence is exempt: an object passing close by recedes within near, and
        # restarting there would turn its tail into a fresh, sudden [0, 0].
        lost = (
            (self.length > 0) & ~self.decided & ~blank
            & (r > self.closest_px + self.config.lost_px)
        )
        over = self.decided & ~blank & ~close
        restart = blank | lost | over
        had = self.length > 0
        restarted = restart & (had | ~blank)

        self.counts[restart] = 0
        self.length[restart] = 0
        self.closest_px[restart] = np.inf
        self.decided[restart] = False
        self.history_px[restart] = np.nan
        self.entry_px[restart] = np.inf
        self.inherited[restart] = False
        if self._fresh:
            self.inherited = ~blank
            self._fresh = False
        # A restarted sequence's "previous reading" is free space, so a restart straight into
        # near is a sudden decrease, as in Fig. 4.
        self.prev_class[restart] = _BLANK

        live = ~blank
        holding = self.decided & live & close
        completed = ~self.decided & live & close
        self.counts[:, 0] += live & ~self.decided & (c == _FAR)
        self.counts[:, 1] += live & ~self.decided & (c == _MEDIUM)
        entering = live & (self.length == 0)
        self.entry_px[entering] = r[entering]
        jump = np.abs(c.astype(np.int16) - self.prev_class) > 1
        appeared = self.entry_px < self.config.max_range_px - self.config.appear_margin_px
        sudden = completed & (jump | appeared)

        self.length[live] += 1
        self.closest_px[live] = np.minimum(self.closest_px[live], r[live])
        # Shift the live rows one reading older (the fancy-indexed right side is a copy).
        self.history_px[live, :-1] = self.history_px[live, 1:]
        self.history_px[live, -1] = r[live]
        self.prev_class = np.where(live, c, self.prev_class).astype(np.int8)
        self.decided |= completed
        return VocStep(
            completed=completed,
            holding=holding,
            voc=self.counts.copy(),
            sudden=sudden,
            restarted=restarted,
            inherited=self.inherited.copy(),
        )
