"""A background model of a parked scanner: which (beam, range) cells hold static structure.

An addition of dynobs for real laser scans (issue #11), not part of any of the paper's methods.
A parked scanner sees its walls, furniture and clutter at the same range on the same beam
scan after scan, while a walker occupies any one (beam, range) cell only for the few scans it
takes to pass. The model counts, per beam, how often each range bin of ``bin_px`` held an
echo; a position is *on the background* when some beam within ``neighbour_beams`` of its
bearing saw an echo within ``neighbour_bins`` bins of its range in at least ``min_fraction``
of the scans so far, and at least ``min_count`` times (so the first few scans mark nothing).

Two uses:

- **fusion** (``FusionConfig.background``): fed every scan as it comes (causal: scan k's
  decision knows scans 0..k), it turns a fused candidate on the background static. It only
  applies while the scanner stays where it started (the pose within ``still_px`` and
  ``still_rad`` of the first); once the scanner moves the model is off for the rest of the run,
  unless ``follow_scanner``: then it keeps counting and reads positions in the scanner's
  *current* frame. What stays on one beam at one range while the scanner moves travels with
  the scanner: the robot's own body at the edges of the laser's view (``negative_2``'s
  right_scan sees it at 0.17–0.7 m on about 25 beams in nearly every scan), which every method
  otherwise sees move through the world. For a parked scanner both readings are the same;
- **scoring** unlabelled recordings (``dynobs eval --bag`` on ``demo_stationary_...``):
  fitted on the whole recording (:meth:`BackgroundModel.fit`), it marks the static structure on
  which any dynamic output is a false alarm.

Positions are px in the scanner's frame at its start (for a stationary scanner that is the
world frame). Pure numpy.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from services.types import PoseEstimate, ScanData

__all__ = ["BackgroundConfig", "BackgroundModel"]


@dataclass(frozen=True)
class BackgroundConfig:
    """The background model's settings (decision: docs/decisions/bag-background-model.md)."""

    enabled: bool = False
    """Fusion: use the model (bag runs of a stationary scanner turn it on)."""
    bin_px: float = 5.0
    """Width of a range bin: 25 cm at px_per_m 20, about a leg's width."""
    min_fraction: float = 0.1
    """A cell is background once echoes fell in it in this share of the scans so far."""
    min_count: int = 5
    """... and at least this many times."""
    neighbour_beams: int = 2
    """Beams either side of a position's bearing that are checked."""
    neighbour_bins: int = 1
    """Range bins either side of a position's range that are checked."""
    still_px: float = 1.0
    """The scanner counts as parked while its pose stays this close to the first ..."""
    still_rad: float = math.radians(1.0)
    """... and turned less than this."""
    follow_scanner: bool = False
    """Keep the model on when the scanner moves, read in its current frame (module docstring;
    bag runs of a moving scanner turn it on)."""

    def __post_init__(self) -> None:
        if not (self.bin_px > 0 and math.isfinite(self.bin_px)):
            raise ValueError(f"bin_px: must be > 0, got {self.bin_px!r}")
        if not 0.0 < self.min_fraction <= 1.0:
            raise ValueError(f"min_fraction: must be in (0, 1], got {self.min_fraction!r}")
        for name in ("min_count", "neighbour_beams", "neighbour_bins"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: must be >= 0")
        if self.still_px < 0 or self.still_rad < 0:
            raise ValueError("still_px, still_rad: must be >= 0")


class BackgroundModel:
    """Per-beam range histograms of the scans seen (see the module docstring)."""

    def __init__(self, config: BackgroundConfig | None = None) -> None:
        self.config = config or BackgroundConfig()
        self.reset()

    def reset(self) -> None:
        self._counts: np.ndarray | None = None
        self._bearings: np.ndarray | None = None
        self._start: PoseEstimate | None = None
        self._latest: PoseEstimate | None = None
        self.scans = 0
        self.moved = False
        """True once the scanner left its start pose: the model marks nothing any more."""

    def _setup(self, scan: ScanData) -> None:
        bins = int(math.ceil(float(scan.max_range_px) / self.config.bin_px)) + 2
        self._counts = np.zeros((scan.ranges_px.shape[0], bins), dtype=np.int32)
        self._bearings = np.asarray(scan.bearings_rad, dtype=np.float64).copy()

    def add(self, scan: ScanData, pose: PoseEstimate | None = None) -> None:
        """Count `scan`'s echoes; `pose` (world frame) tells whether the scanner still stands
        where it started (None: it does)."""
        if pose is not None:
            self._latest = pose
        if pose is not None and not self.moved and not self.config.follow_scanner:
            if self._start is None:
                self._start = pose
            else:
                s = self._start
                turned = abs((pose.theta_rad - s.theta_rad + math.pi) % (2 * math.pi) - math.pi)
                if (math.hypot(pose.x - s.x, pose.y - s.y) > self.config.still_px
                        or turned > self.config.still_rad):
                    self.moved = True
        if self.moved:
            return
        if self._counts is None or self._counts.shape[0] != scan.ranges_px.shape[0]:
            self._setup(scan)
        assert self._counts is not None
        r = np.asarray(scan.ranges_px, dtype=np.float64)
        echo = np.flatnonzero(np.isfinite(r))
        bins = np.minimum((r[echo] / self.config.bin_px).astype(np.int64),
                          self._counts.shape[1] - 1)
        self._counts[echo, bins] += 1
        self.scans += 1

    def fit(self, scans: Iterable[ScanData]) -> BackgroundModel:
        """Count every scan of a recording (the scoring use); returns self."""
        for scan in scans:
            self.add(scan)
        return self

    @property
    def ready(self) -> bool:
        return self._counts is not None and not self.moved and self.scans >= self.config.min_count

    def on_background(self, xy_px: np.ndarray, pose: PoseEstimate | None = None) -> np.ndarray:
        """(K,) bool: whether each world position (K, 2) lies on the background, seen from
        the start pose (with ``follow_scanner``, from `pose`, else the latest pose
        :meth:`add` got). All False while the model is not :attr:`ready`."""
        pts = np.asarray(xy_px, dtype=np.float64).reshape(-1, 2)
        out = np.zeros(pts.shape[0], dtype=bool)
        if not self.ready or pts.shape[0] == 0:
            return out
        assert self._counts is not None and self._bearings is not None
        cfg = self.config
        frame = (pose or self._latest) if cfg.follow_scanner else self._start
        s = frame or PoseEstimate(0.0, 0.0, 0.0)
        dx, dy = pts[:, 0] - s.x, pts[:, 1] - s.y
        r = np.hypot(dx, dy)
        phi = np.arctan2(dy, dx) - s.theta_rad
        b = self._bearings
        need = max(float(cfg.min_count), cfg.min_fraction * self.scans)
        n_beams, n_bins = self._counts.shape
        for k in range(pts.shape[0]):
            rel = (b - phi[k] + math.pi) % (2 * math.pi) - math.pi
            i = int(np.argmin(np.abs(rel)))
            spacing = abs(float(b[1] - b[0])) if n_beams > 1 else math.pi
            if abs(float(rel[i])) > 2 * spacing:
                continue  # outside the field of view: nothing known
            j = int(r[k] / cfg.bin_px)
            nb, nr = cfg.neighbour_beams, cfg.neighbour_bins
            cells = self._counts[max(0, i - nb):i + nb + 1, max(0, j - nr):min(n_bins, j + nr + 1)]
            out[k] = bool(cells.size and cells.max() >= need)
        return out
