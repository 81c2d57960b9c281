"""Fuzzy spatial classifier of STA (paper §2.1, Fig. 5).

Each range reading falls into one of four fuzzy sets (*very near*, *near*, *medium*, *far*)
or is *blank* (no echo). Fig. 5 shows the shape of the membership functions but gives no
breakpoints; :class:`FuzzyConfig` documents the ones chosen and why.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np


class FuzzyClass(IntEnum):
    """Spatial classes ordered from no echo outward-in, so adjacent values are adjacent sets.

    BLANK is not one of the paper's fuzzy sets (it is the absence of a reading); it sits next
    to FAR in the ordering, which only matters for the comparator when a sensor's neighbour
    sees nothing: a near/very-near reading is then never comparable with it.
    """

    BLANK = 0
    FAR = 1
    MEDIUM = 2
    NEAR = 3
    VERY_NEAR = 4


_BLANK = int(FuzzyClass.BLANK)
_VERY_NEAR = int(FuzzyClass.VERY_NEAR)
"""Plain ints for the per-sample path (an IntEnum member lookup costs about a microsecond)."""


@dataclass(frozen=True)
class FuzzyConfig:
    """Breakpoints of the membership functions of Fig. 5 (px, measured from the sensor).

    The paper is silent on the numbers. They are chosen so that the robot at the paper's
    3.2 px/sample, approaching a static object head-on from beyond the 100 px sensor range
    (Fig. 3c), sees exactly 9 readings in *far* and 9 in *medium*, the VOC [9, 9] of §2.1:
    each band is 9 x 3.2 = 28.8 px wide, so *far* is [71.2, 100) and *medium* [42.4, 71.2).
    With equal-width half-open bands, an arithmetic sequence of readings with step 3.2 puts
    exactly 9 readings in each, whatever the phase of the approach. *very near* below 15 px
    (three robot radii) is the zone where the rim is less than two samples from contact
    at the paper's top closing speeds.
    """

    very_near_below_px: float = 15.0
    """Readings below this are *very near* (crossover of very-near and near membership)."""
    near_below_px: float = 42.4
    """Readings below this (and above very near) are *near*; 100 - 2 x 28.8 (§2.1, Fig. 3c)."""
    medium_below_px: float = 71.2
    """Readings below this (and above near) are *medium*; 100 - 28.8 (§2.1, Fig. 3c)."""
    max_range_px: float = 100.0
    """Readings at or beyond this, and ``inf``, are *blank* (the ring's range, design §6)."""
    overlap_px: float = 6.0
    """Width of the linear crossover between neighbouring sets; shapes the memberships of
    Fig. 5 but not the crisp class, which is the set of highest membership."""

    def __post_init__(self) -> None:
        if not self.very_near_below_px > 0:
            raise ValueError(f"very_near_below_px must be > 0, got {self.very_near_below_px}")
        if not self.near_below_px > self.very_near_below_px:
            raise ValueError(
                f"near_below_px must exceed very_near_below_px, got {self.near_below_px}"
            )
        if not self.medium_below_px > self.near_below_px:
            raise ValueError(
                f"medium_below_px must exceed near_below_px, got {self.medium_below_px}"
            )
        if not self.max_range_px > self.medium_below_px:
            raise ValueError(f"max_range_px must exceed medium_below_px, got {self.max_range_px}")
        bands = np.diff(
            [0.0, self.very_near_below_px, self.near_below_px, self.medium_below_px,
             self.max_range_px]
        )
        if not 0 <= self.overlap_px <= float(bands.min()):
            raise ValueError(
                f"overlap_px must lie in [0, narrowest band {bands.min():g}], got {self.overlap_px}"
            )

    @property
    def boundaries_px(self) -> np.ndarray:
        """Ascending crossovers very-near|near, near|medium, medium|far."""
        return np.array([self.very_near_below_px, self.near_below_px, self.medium_below_px])


def memberships(ranges_px: np.ndarray, config: FuzzyConfig = FuzzyConfig()) -> np.ndarray:
    """Membership degrees of Fig. 5, shape (B, 4), columns (far, medium, near, very near).

    Shoulders for very near and far, trapezoids in between; neighbouring sets cross at 0.5 at
    each boundary and the degrees sum to 1 (a fuzzy partition). A blank reading has 0 in all.
    """
    r = np.asarray(ranges_px, dtype=float)
    half = config.overlap_px / 2.0
    # Degree of "at least as far as boundary b" rises linearly across [b - half, b + half].
    if half > 0:
        beyond = np.clip((r[:, None] - config.boundaries_px[None, :] + half) / (2 * half), 0, 1)
    else:
        beyond = (r[:, None] >= config.boundaries_px[None, :]).astype(float)
    very_near = 1.0 - beyond[:, 0]
    near = beyond[:, 0] - beyond[:, 1]
    medium = beyond[:, 1] - beyond[:, 2]
    far = beyond[:, 2]
    out = np.stack([far, medium, near, very_near], axis=1)
    out[~(r < config.max_range_px)] = 0.0
    return out


def classify_ranges(ranges_px: np.ndarray, config: FuzzyConfig = FuzzyConfig()) -> np.ndarray:
    """Crisp class (:class:`FuzzyClass` values, int8) of each reading: the set of highest
    membership, with a reading exactly on a boundary going to the farther set."""
    r = np.asarray(ranges_px, dtype=float)
    # searchsorted over the ascending boundaries is the argmax of `memberships` without
    # building the (B, 4) matrix: index 0 = very near ... 3 = far.
    band = np.searchsorted(config.boundaries_px, r, side="right")
    cls = (_VERY_NEAR - band).astype(np.int8)
    cls[~(r < config.max_range_px)] = _BLANK
    return cls


def comparable(class_a: int, class_b: int) -> bool:
    """The comparator of Table I (§2.1.1): same or adjacent fuzzy set.

    Near vs far or very near vs medium are not comparable. A blank is comparable only with a
    blank or far, so a near reading next to free space is never comparable.
    """
    return abs(int(class_a) - int(class_b)) <= 1
