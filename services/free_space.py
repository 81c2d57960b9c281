"""A world-frame free-space gate: a mover enters space that earlier rays saw free (issue #11).

An addition of dynobs for real laser scans, not part of any of the paper's methods. A laser
ray that ends at range r says the space before r along it is empty. A walker steps into such
space; a static wall does not, however the scanner moves: where the scanner sees a wall for the
first time, no earlier ray crossed it (it was out of range, behind something, or out of
view), and where it had seen the wall before, earlier rays ended on it. So a fused candidate is
let stay dynamic only where the world-frame grid says (before this scan's rays are added):

- the candidate's cell was crossed by rays of at least ``min_free_scans`` earlier scans, and
- no cell within ``structure_radius_px`` of it is *occupied*: echoes ended in it in at least
  ``min_hits`` scans and in at least ``occupied_fraction`` of the scans that observed it
  (ended in or crossed it).

Otherwise the candidate is voted static, as the background model does
(:mod:`services.background`). Unlike that per-beam model, the grid is in the world frame, so it
holds for a moving scanner as long as its poses are right; ``structure_radius_px`` absorbs a
few centimetres of pose error (a wall seen again a little off its place is near its own
occupied cells).

Only the scans of a recent window count (``window_keyframes``, an addition measured on
negative_2 after it was chosen; docs/decisions/bag-free-space-gate.md): a pose is consistent
with the poses of the last few metres, not with those of a lap ago, when scan matching or
wheels drifted in between. A wall seen again after a drift lies in cells that the old, drifted
rays crossed, and away from their echoes, so the old scans would let it through as a mover.
The window is the scan matcher's own local map (:class:`services.bag.motion.ScanMatchConfig`):
a scan opens a new keyframe once the pose moved ``keyframe_px`` or turned ``keyframe_rad``
from the last keyframe, and the scans since the ``window_keyframes``-th latest keyframe count.
0 keeps every scan.

Per scan each echo's ray marks every cell it crosses up to ``end_margin_px`` before the echo
(the cells at the echo, and those a grazing ray passes just in front of a surface, are not
claimed free), and the echo's cell one hit; a beam without an echo marks nothing (a dark or
far surface gives no echo, which says nothing about what is in between). Each cell counts at
most once per scan. Units: px and the robot's world frame (design §3), as the map builder's
pose; the ray starts at the pose (a bag's laser is the robot's origin, ``sensor_radius`` 0;
the simulator's sonar ring sits on the rim, so its echo lies ``sensor_radius`` further along
the beam's bearing).

Besides the gate, fusion's track rule reads the same grid's evidence as two features of a
track (:meth:`FreeSpaceGrid.evidence`; an addition, docs/decisions/fusion-free-space-features.md).

Pure numpy. Decision: docs/decisions/bag-free-space-gate.md.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from services.types import PoseEstimate, ScanData

__all__ = ["FreeSpaceConfig", "FreeSpaceGrid"]


@dataclass(frozen=True)
class FreeSpaceConfig:
    """The gate's settings (decision: docs/decisions/bag-free-space-gate.md)."""

    enabled: bool = False
    """Fusion: use the gate (bag runs turn it on)."""
    cell_px: float = 2.0
    """Grid cell side: 10 cm at px_per_m 20, about a leg's width."""
    end_margin_px: float = 2.0
    """A ray claims free only the cells more than this before its echo (10 cm)."""
    min_free_scans: int = 2
    """A candidate's cell must have been crossed by rays of this many earlier scans."""
    structure_radius_px: float = 3.0
    """Cells within this of a candidate are checked for structure (15 cm: a cell and a half,
    plus the few centimetres a scan-matched pose may be off)."""
    min_hits: int = 2
    """A cell is occupied once echoes ended in it in this many scans ..."""
    occupied_fraction: float = 0.2
    """... and in this share of the scans that observed it."""
    window_keyframes: int = 20
    """Only the scans since the oldest of the latest this many keyframes count (0: every
    scan): the scan matcher's local map (``ScanMatchConfig.map_keyframes``), about 6 m of
    travel."""
    keyframe_px: float = 6.0
    """A scan opens a keyframe once the pose moved this far from the last one (the scan
    matcher's ``keyframe_m`` 0.3 m at px_per_m 20) ..."""
    keyframe_rad: float = math.radians(10.0)
    """... or turned this much (its ``keyframe_rad``)."""

    def __post_init__(self) -> None:
        for name in ("cell_px", "end_margin_px", "structure_radius_px", "keyframe_px",
                     "keyframe_rad"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name}: must be a finite number >= 0, got {value!r}")
        if not self.cell_px > 0:
            raise ValueError(f"cell_px: must be > 0, got {self.cell_px!r}")
        if self.min_free_scans < 0 or self.min_hits < 1 or self.window_keyframes < 0:
            raise ValueError("min_free_scans and window_keyframes: must be >= 0; min_hits: "
                             "must be >= 1")
        if not 0.0 < self.occupied_fraction <= 1.0:
            raise ValueError(f"occupied_fraction: must be in (0, 1], got "
                             f"{self.occupied_fraction!r}")


class FreeSpaceGrid:
    """Per-cell counts of the window's scans whose rays crossed (``free``) or ended in
    (``hits``) each world cell; see the module docstring."""

    def __init__(self, config: FreeSpaceConfig | None = None) -> None:
        self.config = config or FreeSpaceConfig()
        cfg = self.config
        reach = int(math.ceil(cfg.structure_radius_px / cfg.cell_px))
        self._near: np.ndarray = np.array(
            [(i, j) for i in range(-reach, reach + 1) for j in range(-reach, reach + 1)
             if math.hypot(i, j) * cfg.cell_px <= cfg.structure_radius_px + 1e-9])
        """The cell offsets within ``structure_radius_px`` of a cell."""
        self.reset()

    def reset(self) -> None:
        self._free: np.ndarray = np.zeros((0, 0), dtype=np.int32)
        self._hits: np.ndarray = np.zeros((0, 0), dtype=np.int32)
        self._origin: np.ndarray = np.zeros(2, dtype=np.int64)   # cell index of array [0, 0]
        self.scans = 0
        self._window: deque[tuple[int, np.ndarray, np.ndarray]] = deque()
        """Per counted scan: its number, and the world cells (K, 2) its rays crossed and
        ended in, each once (what :meth:`_keyframe` takes back out)."""
        self._keyframes: deque[int] = deque()
        """The scan numbers that opened the latest ``window_keyframes`` keyframes."""
        self._key_pose: PoseEstimate | None = None

    def _cells(self, xy_px: np.ndarray) -> np.ndarray:
        return np.floor(np.asarray(xy_px, dtype=np.float64) / self.config.cell_px).astype(np.int64)

    def _grow(self, cells: np.ndarray) -> None:
        """Make the arrays cover `cells` (K, 2), keeping their counts."""
        if cells.shape[0] == 0:
            return
        lo, hi = cells.min(axis=0), cells.max(axis=0) + 1
        if self._free.size:
            end = self._origin + np.array(self._free.shape)
            if (lo >= self._origin).all() and (hi <= end).all():
                return
            lo, hi = np.minimum(lo, self._origin), np.maximum(hi, end)
        pad = 32  # cells of slack on each side, so a moving scanner grows the arrays rarely
        lo, hi = lo - pad, hi + pad
        shape = tuple(int(v) for v in hi - lo)
        free, hits = np.zeros(shape, np.int32), np.zeros(shape, np.int32)
        if self._free.size:
            o = self._origin - lo
            sx, sy = self._free.shape
            free[o[0]:o[0] + sx, o[1]:o[1] + sy] = self._free
            hits[o[0]:o[0] + sx, o[1]:o[1] + sy] = self._hits
        self._free, self._hits, self._origin = free, hits, lo

    def add(self, scan: ScanData, pose: PoseEstimate) -> None:
        """Count `scan`'s rays from `pose` (world frame), and forget the scans that left the
        window."""
        cfg = self.config
        r = np.asarray(scan.ranges_px, dtype=np.float64)
        echo = np.flatnonzero(np.isfinite(r) & (r > 0))
        number = self.scans
        self.scans += 1
        if cfg.window_keyframes:
            self._keyframe(number, pose)
        if echo.size == 0:
            return
        a = np.asarray(scan.bearings_rad, dtype=np.float64)[echo] + pose.theta_rad
        ca, sa = np.cos(a), np.sin(a)
        # A sonar's echo is measured from the rim along its own bearing (sim/sensor.py), so
        # from the centre it lies sensor_radius further (a bag's laser has radius 0).
        rng = r[echo] + scan.sensor_radius_px
        ends = np.column_stack([pose.x + rng * ca, pose.y + rng * sa])
        step = 0.5 * cfg.cell_px
        reach = np.maximum(rng - cfg.end_margin_px, 0.0)
        n = np.floor(reach / step).astype(np.int64)
        total = int(n.sum())
        ray = np.repeat(np.arange(echo.size), n)
        starts = np.repeat(np.cumsum(n) - n, n)
        t = (np.arange(total) - starts + 0.5) * step
        along = np.column_stack([pose.x + t * ca[ray], pose.y + t * sa[ray]])
        free_cells, hit_cells = self._cells(along), self._cells(ends)
        self._grow(np.concatenate([free_cells, hit_cells]))
        counted = []
        for counts, cells in ((self._free, free_cells), (self._hits, hit_cells)):
            rel = cells - self._origin
            once = np.zeros(counts.size, dtype=bool)      # each cell once per scan
            once[rel[:, 0] * counts.shape[1] + rel[:, 1]] = True
            counts.reshape(-1)[once] += 1
            if cfg.window_keyframes:
                flat = np.flatnonzero(once)
                counted.append(np.column_stack(np.divmod(flat, counts.shape[1]))
                               + self._origin)
        if cfg.window_keyframes:
            self._window.append((number, counted[0], counted[1]))

    def _keyframe(self, number: int, pose: PoseEstimate) -> None:
        """Scan `number` at `pose` opens a keyframe when the pose moved or turned enough
        since the last one; the scans before the oldest kept keyframe are forgotten."""
        cfg, last = self.config, self._key_pose
        if (last is not None and math.hypot(pose.x - last.x, pose.y - last.y) <= cfg.keyframe_px
                and abs(math.remainder(pose.theta_rad - last.theta_rad, math.tau))
                <= cfg.keyframe_rad):
            return
        self._key_pose = pose
        self._keyframes.append(number)
        if len(self._keyframes) > cfg.window_keyframes:
            self._keyframes.popleft()
        while self._window and self._window[0][0] < self._keyframes[0]:
            _, free_cells, hit_cells = self._window.popleft()
            for counts, cells in ((self._free, free_cells), (self._hits, hit_cells)):
                rel = cells - self._origin
                counts[rel[:, 0], rel[:, 1]] -= 1         # each cell once: no repeats

    def _lookup(self, counts: np.ndarray, cells: np.ndarray) -> np.ndarray:
        if counts.size == 0:
            return np.zeros(cells.shape[0], dtype=np.int32)
        rel = cells - self._origin
        inside = ((rel >= 0) & (rel < np.array(counts.shape))).all(axis=1)
        out = np.zeros(cells.shape[0], dtype=np.int32)
        out[inside] = counts[rel[inside, 0], rel[inside, 1]]
        return out

    def evidence(self, xy_px: np.ndarray) -> np.ndarray:
        """(K, 2) for world positions (K, 2): how many scans' rays crossed each one's cell,
        and 1.0 where a cell within ``structure_radius_px`` is occupied (structure), else 0.0.
        The gate reads both (:meth:`entered`); the track model reads them as
        features (:func:`services.fusion.core.track_features`)."""
        cfg = self.config
        pts = np.asarray(xy_px, dtype=np.float64).reshape(-1, 2)
        out = np.zeros((pts.shape[0], 2))
        if pts.shape[0] == 0:
            return out
        centre = self._cells(pts)
        out[:, 0] = self._lookup(self._free, centre)
        # Every position's neighbour cells at once: (K * M, 2), read back as (K, M).
        near = (centre[:, None, :] + self._near[None, :, :]).reshape(-1, 2)
        hits = self._lookup(self._hits, near)
        seen = hits + self._lookup(self._free, near)
        occupied = (hits >= cfg.min_hits) & (hits >= cfg.occupied_fraction * seen)
        out[:, 1] = occupied.reshape(pts.shape[0], -1).any(axis=1)
        return out

    def entered(self, evidence: np.ndarray) -> np.ndarray:
        """(K,) bool from :meth:`evidence`'s (K, 2): where earlier rays saw free space and no
        structure is near (the module docstring's two conditions)."""
        out: np.ndarray = (evidence[:, 0] >= self.config.min_free_scans) & (evidence[:, 1] == 0.0)
        return out

    def entered_free_space(self, xy_px: np.ndarray) -> np.ndarray:
        """(K,) bool: whether each world position (K, 2) entered free space (:meth:`entered`)."""
        return self.entered(self.evidence(xy_px))
