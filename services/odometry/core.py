"""Odometry integration and map building: scans projected into the world frame (paper §2.2, §3.3).

The map the MBA and both CBAs work on is "a representation of the robot's environment in a
reference frame" (§2.2): every echo of the last W samples projected through the dead-reckoned
pose, kept as feature vectors ``[x, y, t]`` (§2.3, "the recent five samples"). The projection
applies the cone-ray correction of §3.3 (Fig. 29): a sonar reading is not known to come from the
cone's centre ray, and the pattern of neighbouring readings tells which edge of the cone most
likely saw the object.

Pure numpy; no transport. Units: px, samples, radians (design §3).
"""

from __future__ import annotations

import functools
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from services.types import PoseEstimate, ScanData

__all__ = [
    "MapBuilder",
    "MapBuilderConfig",
    "cone_edge_sides",
    "is_full_ring",
    "project_scan",
    "range_jump_threshold_px",
]


@dataclass(frozen=True)
class MapBuilderConfig:
    """Settings of the odometry integrator and point-window map builder."""

    start_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """x px, y px, theta_rad of the robot at sample 0 (the scenario's start pose)."""
    window_samples: int = 5
    """W: how many most recent samples the point window holds (paper §2.3, "last five")."""
    velocity_window_samples: int = 5
    """How many most recent odometry increments the average velocity is taken over (§2.1,
    the robot's "average velocity" input to STA); the same five samples as the map window."""
    cone_correction: bool = True
    """Project each reading through the cone edge the §3.3 pattern points to (else centre)."""
    jump_px: float = 6.0
    """The cone correction reads one object per run of readings; a range jump between
    neighbours above ``max(jump_px, wall bound)`` (see :func:`range_jump_threshold_px`) starts a
    new one. The same numbers as the feature extractor's Fig. 8a split (``FeatureConfig``)."""
    jump_incidence_deg: float = 50.0
    """Incidence (from the wall normal) of the steepest wall kept whole by the jump split."""

    def __post_init__(self) -> None:
        if len(self.start_pose) != 3 or not all(math.isfinite(v) for v in self.start_pose):
            raise ValueError(f"start_pose: need three finite numbers, got {self.start_pose!r}")
        if self.window_samples < 1:
            raise ValueError(f"window_samples: must be >= 1, got {self.window_samples}")
        if not (math.isfinite(self.jump_px) and self.jump_px >= 0.0):
            raise ValueError(f"jump_px: must be a finite number >= 0, got {self.jump_px!r}")
        if not (0.0 < self.jump_incidence_deg < 90.0):
            raise ValueError(
                f"jump_incidence_deg: must lie in (0, 90), got {self.jump_incidence_deg!r}"
            )
        if self.velocity_window_samples < 1:
            raise ValueError(
                f"velocity_window_samples: must be >= 1, got {self.velocity_window_samples}"
            )


def is_full_ring(bearings_rad: np.ndarray) -> bool:
    """True when the beams cover the full circle, so the last beam neighbours beam 0.

    A ring of N beams is spaced 360°/N, so N spacings close the circle; a fan of N beams over
    fov < 360° has N-1 spacings of fov/(N-1) and closes the circle with a wider gap.
    Fewer than three beams never form a ring.
    """
    # A sensor's bearings never change, and every core asks this every sample: cache it.
    return _is_full_ring(np.ascontiguousarray(bearings_rad, dtype=np.float64).tobytes())


@functools.lru_cache(maxsize=32)
def _is_full_ring(raw: bytes) -> bool:
    bearings_rad = np.frombuffer(raw, dtype=np.float64)
    n = int(bearings_rad.shape[0])
    if n < 3:
        return False
    span = float(np.unwrap(bearings_rad)[-1] - bearings_rad[0])
    spacing = span / (n - 1)
    # The closing gap must equal the spacing; 5 % of it absorbs float error, not a real gap.
    return bool(abs(n * spacing - 2.0 * math.pi) < 0.05 * abs(spacing))


def range_jump_threshold_px(
    near_px: np.ndarray, spacing_rad: np.ndarray, jump_px: float, incidence_deg: float
) -> np.ndarray:
    """Largest range step between neighbouring beams still read as one surface (Fig. 8a).

    A flat wall seen by the nearer beam (range ``r``) at incidence α reads
    ``r·cos α / cos(α + Δφ)`` one beam spacing Δφ further on; a larger step is a jump to another
    object. The bound grows with range and spacing (0.52·r for the 15° ring at α = 50°, ~0.02·r
    for a 1° fan) and never drops below ``jump_px``, so range noise cannot split a close object.
    """
    alpha = math.radians(incidence_deg)
    # Past ~89° any step fits some wall; cap so the bound stays finite.
    far = np.minimum(alpha + spacing_rad, math.radians(89.0))
    return np.asarray(np.maximum(jump_px, near_px * (math.cos(alpha) / np.cos(far) - 1.0)))


def rotated_order(n: int, shift: int) -> np.ndarray:
    """``np.roll(np.arange(n), -shift)``: beam indices starting at ``shift % n``.

    The modular form gives the same indices without np.roll's generic-axis machinery, a
    noticeable part of a 24-beam scan's cost when called on every sample."""
    return (np.arange(n) + shift) % n


def step_spacing_rad(bearings_rad: np.ndarray, order: np.ndarray) -> np.ndarray:
    """|wrapped angle| from beam ``order[i]`` to beam ``order[i + 1]``, for an ``order`` that is
    a rotation of ``arange(n)`` (so every step goes from beam k to beam k + 1 mod n).

    Equal, element for element, to ``np.abs(np.angle(np.exp(1j * np.diff(bearings[order]))))``:
    the same expression evaluated once per sensor on the same differences, looked up per scan,
    since the bearings of a sensor never change (cached on their bytes, so it cannot go stale).
    """
    raw = np.ascontiguousarray(bearings_rad, dtype=np.float64).tobytes()
    return _cyclic_spacing_rad(raw)[order[:-1]]


@functools.lru_cache(maxsize=32)
def _cyclic_spacing_rad(raw: bytes) -> np.ndarray:
    b = np.frombuffer(raw, dtype=np.float64)
    spacing = np.abs(np.angle(np.exp(1j * (np.roll(b, -1) - b))))
    spacing.setflags(write=False)
    return spacing


def _scan_order(echo: np.ndarray, ring: bool) -> tuple[np.ndarray, bool]:
    """Beam indices in counter-clockwise scan order, and whether that order is cyclic.

    On a ring with at least one no-echo beam the order starts just after a no-echo beam, so
    no run of echoes straddles the ends; a ring echoing on every beam stays cyclic.
    """
    n = echo.shape[0]
    order = np.arange(n)
    if not ring:
        return order, False
    free = np.flatnonzero(~echo)
    if free.size == 0:
        return order, True
    return rotated_order(n, int(free[0]) + 1), False


def cone_edge_sides(
    ranges_px: np.ndarray,
    bearings_rad: np.ndarray,
    *,
    jump_px: float = 6.0,
    jump_incidence_deg: float = 50.0,
) -> np.ndarray:
    """Which cone ray each reading is projected through (§3.3, Fig. 29): -1, 0 or +1.

    0 is the centre ray, +1 the counter-clockwise edge (towards higher beam index), -1 the
    clockwise edge. Along each contiguous run of echoes (broken at no-echo beams; wrapping from
    the last beam to beam 0 on a full ring) the ranges are cut into valleys: a valley falls, then
    rises, and its minimum sensor is the one the object is closest to. The paper's three
    patterns are all valleys — increasing (minimum first), decreasing (minimum last),
    decrease-then-increase (minimum inside) — and, as the paper prescribes for sensor 7 of
    Fig. 29, the minimum reads through its centre ray and every other reading through the edge
    nearest the minimum.

    Where the paper is silent (our choices):

    * An increase followed by a decrease is two objects (Fig. 8b); the run is cut at the peak
      and each piece is corrected on its own. The peak reading itself cannot be assigned to
      either side with confidence, so it reads through its centre ray (error bound 5°, as for
      the paper's sensor 7). A flat-topped peak (equal readings) is treated the same way.
    * A single-beam run, and a minimum tied between several beams, use the centre ray for the
      (first) minimum; the tied others lean towards it.
    * The paper's runs are the readings of one object (Fig. 29), so a run is also broken at a
      range jump above :func:`range_jump_threshold_px` (the feature extractor's Fig. 8a
      criterion): the two sides are different objects with their own minima (decision:
      docs/decisions/odometry-cone-runs-break-at-jumps.md).
    * Exact comparisons, no tolerance: a noise wiggle near a minimum can only turn an edge ray
      into a centre ray there, which keeps the paper's 5° bound.
    """
    n = int(ranges_px.shape[0])
    sides = np.zeros(n, dtype=np.int8)
    echo = np.isfinite(ranges_px)
    if n == 0 or not echo.any():
        return sides
    order, cyclic = _scan_order(echo, is_full_ring(bearings_rad))
    if cyclic:
        # Every beam echoes: the farthest reading is a peak of the closed loop; start there so
        # the loop becomes one open run, and give that reading its centre ray below.
        order = rotated_order(n, int(np.argmax(ranges_px)))
    r = ranges_px[order]
    e = echo[order]
    pos = np.arange(n)

    # Step i joins positions i and i+1; 2 marks a step that leaves the run (no echo).
    both = e[1:] & e[:-1]
    rn = np.where(e, r, 0.0)
    dr = rn[1:] - rn[:-1]
    spacing = step_spacing_rad(bearings_rad, order)
    jump = both & (
        np.abs(dr)
        > range_jump_threshold_px(np.minimum(rn[1:], rn[:-1]), spacing, jump_px, jump_incidence_deg)
    )
    step = np.sign(dr).astype(np.int8)
    step[~both | jump] = 2
    # Nearest non-flat step to the left and to the right of each position, within its run.
    if n > 1:
        nz = np.flatnonzero(step != 0)
        left = np.full(n, 2, dtype=np.int8)
        right = np.full(n, 2, dtype=np.int8)
        if nz.size:
            last = np.full(n - 1, -1)
            last[nz] = nz
            last = np.maximum.accumulate(last)
            ok = last >= 0
            left[1:][ok] = step[last[ok]]
            nxt = np.full(n - 1, n - 1)
            nxt[nz] = nz
            nxt = np.minimum.accumulate(nxt[::-1])[::-1]
            ok = nxt < n - 1
            right[:-1][ok] = step[nxt[ok]]
        peak = e & (left == 1) & (right == -1)
    else:
        peak = np.zeros(n, dtype=bool)
    if cyclic:
        peak[0] = True

    # Pieces: a new one starts at a run start, at a peak and right after a peak, so every peak
    # is its own single-beam piece and every other piece is one valley.
    start = np.ones(n, dtype=bool)
    start[1:] = ~both | jump | peak[1:] | peak[:-1]
    piece = np.cumsum(start) - 1
    by_piece_then_range = np.lexsort((np.where(e, r, np.inf), piece))
    first = np.ones(n, dtype=bool)
    first[1:] = piece[by_piece_then_range[1:]] != piece[by_piece_then_range[:-1]]
    minimum_pos = np.empty(int(piece[-1]) + 1, dtype=np.int64)
    minimum_pos[piece[by_piece_then_range[first]]] = by_piece_then_range[first]
    side_in_order = np.sign(minimum_pos[piece] - pos).astype(np.int8)
    side_in_order[~e] = 0
    sides[order] = side_in_order
    return sides


def project_scan(
    scan: ScanData,
    pose: PoseEstimate,
    correct_cone: bool = True,
    *,
    jump_px: float = 6.0,
    jump_incidence_deg: float = 50.0,
    sides: np.ndarray | None = None,
) -> np.ndarray:
    """(B, 2) world points of one scan, NaN rows where there is no echo (``inf`` range).

    Sensor k sits on the rim at ``robot + R·u(θ + b_k)`` and its echo at range r along ray
    angle ``θ + b_k + s_k·cone/2``, with ``s_k`` from :func:`cone_edge_sides` when
    ``correct_cone`` (paper §3.3) and 0 otherwise; on the centre ray this is
    ``robot + (R + r)·u(θ + b_k)``. ``jump_px`` and ``jump_incidence_deg`` are passed to
    :func:`cone_edge_sides`. Single-ray sensors (``cone_rad == 0``, a laser fan) are
    unaffected by the correction. ``sides``, when given, must be what
    :func:`cone_edge_sides` returns for this scan and these jump parameters: a caller that also
    extracts features (STA, §2.1.1) computes them once for both.
    """
    ranges = np.asarray(scan.ranges_px, dtype=np.float64)
    bearings = np.asarray(scan.bearings_rad, dtype=np.float64)
    sensor_angle = pose.theta_rad + bearings
    ray_angle = sensor_angle
    if correct_cone and scan.cone_rad > 0.0:
        if sides is None:
            sides = cone_edge_sides(
                ranges, bearings, jump_px=jump_px, jump_incidence_deg=jump_incidence_deg
            )
        ray_angle = sensor_angle + sides * (0.5 * scan.cone_rad)
    rim = scan.sensor_radius_px
    r = np.where(np.isfinite(ranges), ranges, np.nan)
    out = np.empty((ranges.shape[0], 2))
    out[:, 0] = pose.x + rim * np.cos(sensor_angle) + r * np.cos(ray_angle)
    out[:, 1] = pose.y + rim * np.sin(sensor_angle) + r * np.sin(ray_angle)
    return out


class MapBuilder:
    """Dead-reckoned pose and the world points of the last W samples (paper §2.2, §2.3).

    Feed one sample at a time, in order. Each call integrates that sample's odometry
    increments with the midpoint rule (docs/architecture.md: ``x += d cos(θ + dθ/2)``,
    ``y += d sin(θ + dθ/2)``, ``θ += dθ``), projects the scan through the new pose and slides
    the window.
    """

    def __init__(self, config: MapBuilderConfig | None = None) -> None:
        self.config = config if config is not None else MapBuilderConfig()
        self.reset()

    def reset(self) -> None:
        """Back to the start pose with empty windows (a new run)."""
        x, y, theta = self.config.start_pose
        self._x, self._y, self._theta = float(x), float(y), float(theta)
        self._increments: deque[tuple[float, float]] = deque(
            maxlen=self.config.velocity_window_samples
        )
        self._window: deque[np.ndarray] = deque(maxlen=self.config.window_samples)
        self._last_seq: int | None = None
        self._pose = PoseEstimate(self._x, self._y, self._theta)

    @property
    def pose(self) -> PoseEstimate:
        """The pose after the latest update (the start pose before any)."""
        return self._pose

    def points(self) -> np.ndarray:
        """(N, 4) rows ``[x, y, t, beam]`` of the window, oldest sample first, beam order."""
        if not self._window:
            return np.zeros((0, 4))
        return np.concatenate(tuple(self._window), axis=0)

    def update(
        self, seq: int, d_forward_px: float, d_theta_rad: float, scan: ScanData,
        d_lateral_px: float = 0.0,
    ) -> tuple[PoseEstimate, np.ndarray]:
        """Integrate sample ``seq``'s odometry, project its scan, return (pose, window points).

        Design §3's kinematics; `d_lateral_px` (to the left of the mid-step heading, 0 for
        wheels and the simulator) is the sideways step a bag's measured motion may carry
        (a laser mounted off the turning centre moves sideways while the robot turns):
        ``x += d cos h - s sin h``, ``y += d sin h + s cos h`` with ``h = θ + dθ/2``.

        ``v`` and ``omega_rad`` of the pose are the means of the increments of the last
        ``velocity_window_samples`` updates, counting sample 0's zero increments (the robot is
        at rest before the run), so the average is over what has actually happened so far.
        Points carry ``t = seq``; no-echo beams contribute no row.

        Raises ``ValueError`` for a ``seq`` that does not increase (call :meth:`reset` to start
        over) and for non-finite increments.
        """
        if self._last_seq is not None and seq <= self._last_seq:
            raise ValueError(f"seq: {seq} does not follow {self._last_seq}; reset() first")
        if not (math.isfinite(d_forward_px) and math.isfinite(d_theta_rad)
                and math.isfinite(d_lateral_px)):
            raise ValueError(
                f"d_forward_px/d_theta_rad/d_lateral_px: need finite numbers, got "
                f"{d_forward_px}, {d_theta_rad}, {d_lateral_px}"
            )
        heading = self._theta + 0.5 * d_theta_rad
        c, s = math.cos(heading), math.sin(heading)
        self._x += d_forward_px * c - d_lateral_px * s
        self._y += d_forward_px * s + d_lateral_px * c
        self._theta += d_theta_rad
        self._increments.append((float(d_forward_px), float(d_theta_rad)))
        k = len(self._increments)
        v = sum(d for d, _ in self._increments) / k
        omega = sum(w for _, w in self._increments) / k
        self._pose = PoseEstimate(self._x, self._y, self._theta, v=v, omega_rad=omega)
        self._last_seq = seq

        cfg = self.config
        xy = project_scan(
            scan,
            self._pose,
            correct_cone=cfg.cone_correction,
            jump_px=cfg.jump_px,
            jump_incidence_deg=cfg.jump_incidence_deg,
        )
        hit = np.flatnonzero(np.isfinite(xy[:, 0]))
        rows = np.empty((hit.size, 4))
        rows[:, :2] = xy[hit]
        rows[:, 2] = seq
        rows[:, 3] = hit
        self._window.append(rows)
        return self._pose, self.points()
