"""Parallel edge motion detection, procedure MBA-PEMD (paper §2.2.2, Fig. 13).

An object that slides along its own visible edge keeps its distance to the robot, so only the
endpoints betray it: PEMD calls the edge dynamic when its rear (front) end gets past the place
its front (rear) end held ``ε < n_th`` samples earlier. For longer edges only a fraction
``1/n`` of the length has to be crossed (Fig. 13b). Both ``n_th`` and ``1/n`` come from the
edge's length at the reference sample through :func:`crossing_ratio` and :func:`n_th_samples`.

The core, :func:`pemd_over_history`, works on plain endpoint histories, so that CBA's
time-based PEMD (§2.3.3) calls it with the ends of a line-like cluster per time stamp.

Long-object limitation (§3.2, item 2): when an edge is longer than the region the sensors can
see, its visible endpoints are where the outermost beams hit, not the object's corners. They
stay put (relative to the robot) while the object slides, so such an edge is reported static
though it moves; nothing here can recover that, and the tests pin the behaviour.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

Direction = Literal["rear_to_front", "front_to_rear"]


@dataclass(frozen=True)
class PemdConfig:
    """Thresholds of procedure MBA-PEMD (§2.2.2). The paper gives no numbers for Fig. 13b;
    these are the chosen relation (see :func:`crossing_ratio`)."""

    crossing_px: float = 10.0
    """Edges up to this length must be crossed entirely (1/n = 1); longer ones must be crossed
    by this distance, i.e. 1/n = crossing_px / length (Fig. 13b's falling curve). 10 px is two
    robot radii, about twice the endpoint jitter of the ring at 40 px range."""
    min_ratio: float = 0.25
    """Floor of 1/n for very long edges: at least a quarter of the length must be crossed, so a
    long static edge whose visible ends slide with the beams is not called dynamic (§3.2)."""
    ref_speed_px: float = 2.0
    """px/sample: the slowest along-edge speed that should be detected; n_th is the number of
    samples such an object needs to cross the required distance, plus one (ε < n_th)."""
    n_th_min: int = 3
    """Smallest n_th in samples (ε ≥ 1 must be possible and one noisy sample must not suffice)."""
    n_th_max: int = 8
    """Largest n_th in samples; bounds the history PEMD looks back over."""
    axis_tol_deg: float = 10.0
    """An axis carrying less than sin(axis_tol_deg) of the edge's direction is left out of the
    per-axis test: for an edge within this angle of the x (y) axis the y (x) span is noise and
    the paper's strict per-axis inequality would be a coin toss there."""
    min_length_px: float = 3.0
    """Edges shorter than this have no usable direction (one or two coincident echoes): PEMD
    does not judge them."""
    length_change_max: float = 0.5
    """A pair whose visible length changed by more than this fraction of the longer of the two
    is not judged: a rigid object sliding along its edge keeps its length, while an edge that
    split, merged with a neighbour or collapsed to one echo moves an end without any motion."""

    def __post_init__(self) -> None:
        if not (self.crossing_px > 0 and math.isfinite(self.crossing_px)):
            raise ValueError(f"crossing_px must be positive and finite, got {self.crossing_px}")
        if not 0 < self.min_ratio <= 1:
            raise ValueError(f"min_ratio must be in (0, 1], got {self.min_ratio}")
        if not (self.ref_speed_px > 0 and math.isfinite(self.ref_speed_px)):
            raise ValueError(f"ref_speed_px must be positive and finite, got {self.ref_speed_px}")
        if self.n_th_min < 2:
            raise ValueError(f"n_th_min must be at least 2 samples, got {self.n_th_min}")
        if self.n_th_max < self.n_th_min:
            raise ValueError(f"n_th_max ({self.n_th_max}) must be >= n_th_min ({self.n_th_min})")
        if not 0 <= self.axis_tol_deg < 45:
            raise ValueError(f"axis_tol_deg must be in [0, 45), got {self.axis_tol_deg}")
        if not self.min_length_px >= 0:
            raise ValueError(f"min_length_px must be >= 0, got {self.min_length_px}")
        if not 0 < self.length_change_max <= 1:
            raise ValueError(
                f"length_change_max must be in (0, 1], got {self.length_change_max}"
            )


@dataclass(frozen=True)
class PemdResult:
    """Outcome of PEMD over one endpoint history."""

    dynamic: bool
    progress: float
    """Best over all judged pairs of (distance crossed) / (distance required), taken on the
    worse of the constrained axes; > 1 means the edge crossed, 0 when nothing was judged."""
    direction: Direction | None = None
    """Which end moved past the other's old place, for the best pair."""
    t_from: int | None = None
    """Reference sample t of the best pair."""
    t_to: int | None = None
    """Later sample t + ε of the best pair."""
    required_px: float = 0.0
    """Length to cross at t_from: length / n."""
    n_th: int = 0
    """n_th at t_from, samples."""

    @property
    def margin(self) -> float:
        """0..1 confidence of a dynamic verdict: how far past the threshold the end got."""
        return float(np.clip(self.progress - 1.0, 0.0, 1.0)) if self.dynamic else 0.0


NOT_JUDGED = PemdResult(dynamic=False, progress=0.0)


def crossing_ratio(length_px: float, config: PemdConfig = PemdConfig()) -> float:
    """The ratio 1/n of Fig. 13b for an edge of ``length_px``.

    Chosen relation (the paper shows only a plot): 1/n = 1 up to ``crossing_px``, then
    ``crossing_px / length`` (the distance to cross stays constant), floored at ``min_ratio``
    (beyond ``crossing_px / min_ratio`` the distance grows with the length again).
    """
    if length_px <= config.crossing_px:
        return 1.0
    return max(config.min_ratio, config.crossing_px / length_px)


def n_th_samples(length_px: float, config: PemdConfig = PemdConfig()) -> int:
    """The threshold n_th (§2.2.2) for an edge of ``length_px``: samples an object at
    ``ref_speed_px`` needs to cross ``length / n``, plus one because the test is ε < n_th."""
    required_px = length_px * crossing_ratio(length_px, config)
    n = math.ceil(required_px / config.ref_speed_px - 1e-9) + 1
    return int(min(config.n_th_max, max(config.n_th_min, n)))


def _axis_progress(
    span_x: float, span_y: float, disp_x: float, disp_y: float, length: float, ratio: float,
    axis_floor: float,
) -> float:
    """min over constrained axes of sign(span)·Δ / (|span|/n); the four orderings of front and
    rear (x_f ≷ x_r, y_f ≷ y_r) are the four sign combinations. ``length`` is |span|.

    Plain floats, not (2,) arrays: this runs for every pair of every track each sample, and
    numpy's per-call overhead on two-element arrays is most of its cost."""
    progress = math.inf
    for span, disp in ((span_x, disp_x), (span_y, disp_y)):
        if abs(span) < axis_floor * length:
            continue
        need = abs(span) * ratio
        progress = min(progress, math.copysign(1.0, span) * disp / need)
    return progress


def pemd_over_history(
    t_samples: ArrayLike,
    rear_xy: ArrayLike,
    front_xy: ArrayLike,
    config: PemdConfig = PemdConfig(),
    latest_only: bool = False,
    min_crossing_px: ArrayLike | None = None,
    rear_valid: ArrayLike | None = None,
    front_valid: ArrayLike | None = None,
) -> PemdResult:
    """Procedure MBA-PEMD (§2.2.2) over an endpoint history, both motion directions.

    Row i holds sample ``t_samples[i]`` (increasing, gaps allowed) and the two ends of the
    visible edge; ``rear_xy[i]`` must be the same physical end in every row (which one is
    "rear" does not matter: both directions are tested). For every pair i < j with
    ``ε = t_j − t_i < n_th(L_i)`` the edge is dynamic when, for each constrained axis a,

        sign(f_a − r_a) · (r_a(t_j) − r_a(t_i)) > |f_a(t_i) − r_a(t_i)| / n       (rear → front)

    and likewise with rear and front swapped (front → rear). For x_f > x_r, y_f > y_r this is
    the paper's listing literally; the other orderings flip the signs. Edges shorter than
    ``min_length_px`` at t_i, and pairs whose length changed by more than
    ``length_change_max``, are not judged.

    ``min_crossing_px`` (per row, optional) raises the distance to cross at t_i to at least
    that value: the quantum to which the ends are known (the MBA passes its beam gap), so
    that an end jumping by one quantum is not taken for motion.

    With ``latest_only`` only pairs ending at the last row are judged: calling it once per
    new sample then judges every pair exactly once (the MBA's incremental use).

    ``rear_valid`` / ``front_valid`` (per row, optional, default all True) say whether that end
    is the object's own corner; a direction is judged on a pair only when its moving end is
    valid at both samples. An end clipped by the sensors' range or coverage, or by an
    occluder, moves with the robot rather than with the object (§3.2, limitation 2; the MBA
    passes :func:`~.ends.clipped_ends`).

    This is the function CBA's §2.3.3 time-based PEMD calls with a cluster's ends per stamp.
    """
    t_arr = np.asarray(t_samples, dtype=float).reshape(-1)
    rear_arr = np.asarray(rear_xy, dtype=float).reshape(-1, 2)
    front_arr = np.asarray(front_xy, dtype=float).reshape(-1, 2)
    n = len(t_arr)
    if not (n == len(rear_arr) == len(front_arr)):
        raise ValueError(
            f"t_samples, rear_xy and front_xy must have equal lengths, got "
            f"{n}, {len(rear_arr)}, {len(front_arr)}"
        )
    # Python floats from here on: the loops below run on a handful of rows, where each numpy
    # scalar operation would cost a microsecond. The arithmetic is the same IEEE double
    # arithmetic; only hypot stays numpy (math.hypot rounds differently in the last ulp).
    t = t_arr.tolist()
    if any(b - a <= 0 for a, b in zip(t, t[1:], strict=False)):
        raise ValueError("t_samples must be strictly increasing")
    span_arr = front_arr - rear_arr
    lengths = np.hypot(span_arr[:, 0], span_arr[:, 1]).tolist()
    floor_px = (
        [0.0] * n
        if min_crossing_px is None
        else np.asarray(min_crossing_px, dtype=float).reshape(-1).tolist()
    )
    if len(floor_px) != n:
        raise ValueError(f"min_crossing_px must have {n} rows, got {len(floor_px)}")
    valid = {}
    for label, given in (("rear_valid", rear_valid), ("front_valid", front_valid)):
        flags = (
            [True] * n
            if given is None
            else np.asarray(given, dtype=bool).reshape(-1).tolist()
        )
        if len(flags) != n:
            raise ValueError(f"{label} must have {n} rows, got {len(flags)}")
        valid[label] = flags
    return best_pair(
        t, rear_arr.tolist(), front_arr.tolist(), span_arr.tolist(), lengths, floor_px,
        valid["rear_valid"], valid["front_valid"], config, latest_only,
    )


def best_pair(
    t: list[float],
    rear: list[list[float]],
    front: list[list[float]],
    spans: list[list[float]],
    lengths: list[float],
    floor_px: list[float],
    rear_ok: list[bool],
    front_ok: list[bool],
    config: PemdConfig,
    latest_only: bool,
) -> PemdResult:
    """The loop of :func:`pemd_over_history` on already checked plain-float rows (``spans`` =
    front − rear, ``lengths`` = np.hypot of them). :func:`latest_pairs` is the MBA's one-pass
    form of it on rows kept per track point (a test holds the two equal)."""
    axis_floor = math.sin(math.radians(config.axis_tol_deg))
    n = len(t)
    best = NOT_JUDGED
    for i in range(n - 1):
        sx, sy = spans[i]
        length = lengths[i]
        if not math.isfinite(length) or length < config.min_length_px:
            continue
        if latest_only:
            # The one pair (i, n - 1) is skipped below unless one direction's ends are valid
            # and the length held; testing that first spares n_th for most rows (same result).
            j = n - 1
            if not ((rear_ok[i] and rear_ok[j]) or (front_ok[i] and front_ok[j])):
                continue
            if abs(lengths[j] - length) > config.length_change_max * max(lengths[j], length):
                continue
        ratio = crossing_ratio(length, config)
        if length * ratio < floor_px[i]:
            ratio = floor_px[i] / length
        n_th = n_th_samples(length, config)
        for j in range(n - 1 if latest_only else i + 1, n):
            if t[j] - t[i] >= n_th:
                break
            if abs(lengths[j] - length) > config.length_change_max * max(lengths[j], length):
                continue
            for direction, moving, dsx, dsy, ok in (
                ("rear_to_front", rear, sx, sy, rear_ok),
                ("front_to_rear", front, -sx, -sy, front_ok),
            ):
                if not (ok[i] and ok[j]):
                    continue
                progress = _axis_progress(
                    dsx, dsy, moving[j][0] - moving[i][0], moving[j][1] - moving[i][1],
                    length, ratio, axis_floor,
                )
                if math.isfinite(progress) and progress > best.progress:
                    best = PemdResult(
                        dynamic=progress > 1.0,
                        progress=progress,
                        direction=direction,  # type: ignore[arg-type]
                        t_from=int(t[i]),
                        t_to=int(t[j]),
                        required_px=length * ratio,
                        n_th=n_th,
                    )
    return best


class PemdRow:
    """One sample of an endpoint history, prepared once for :func:`latest_pairs` (§2.2.2,
    Fig. 13): the MBA keeps a row per track point, and a point is the reference sample t of
    up to n_th_max − 1 later pairs, so its n_th, its 1/n and the axes its edge constrains are
    computed once instead of on every sample and for each direction.

    Same values as :func:`best_pair` computes from the same plain floats: ``length`` is
    np.hypot of front − rear, ``floor_px`` the per-direction distance to cross (row 0 the rear
    end moving, row 1 the front end), ``valid`` whether that end is the object's corner."""

    __slots__ = (
        "axes", "base_ratio", "floor_px", "front", "judged", "length", "n_th", "rear", "t",
        "valid",
    )

    def __init__(
        self,
        t: float,
        rear: list[float],
        front: list[float],
        span: list[float],
        length: float,
        valid: tuple[bool, bool],
        floor_px: tuple[float, float],
        config: PemdConfig,
    ) -> None:
        self.t = t
        self.rear = rear
        self.front = front
        self.length = length
        self.valid = valid
        self.floor_px = floor_px
        self.judged = math.isfinite(length) and length >= config.min_length_px
        self.base_ratio = crossing_ratio(length, config) if self.judged else 0.0
        self.n_th = n_th_samples(length, config) if self.judged else 0
        # Per direction, the constrained axes as (axis, |span|, sign of the moving end's way
        # towards the other end): rear → front follows +span, front → rear −span.
        axis_floor = math.sin(math.radians(config.axis_tol_deg)) * length
        axes: tuple[list[tuple[int, float, float]], list[tuple[int, float, float]]] = ([], [])
        if self.judged:
            for axis in (0, 1):
                s = span[axis]
                if abs(s) < axis_floor:
                    continue
                axes[0].append((axis, abs(s), math.copysign(1.0, s)))
                axes[1].append((axis, abs(-s), math.copysign(1.0, -s)))
        self.axes = axes


_DIRECTIONS: tuple[Direction, Direction] = ("rear_to_front", "front_to_rear")


def latest_pairs(
    rows: Sequence[PemdRow], config: PemdConfig
) -> tuple[PemdResult, PemdResult]:
    """PEMD (§2.2.2, Fig. 13) on the pairs (i, last) of ``rows``, one result per direction
    (rear → front, front → rear), each exactly what :func:`best_pair` with ``latest_only``
    returns when only that direction's ends are valid and ``floor_px`` is that direction's:
    the MBA judges each end with its own quantum, and this is one pass for both."""
    n = len(rows)
    if n < 2:
        return NOT_JUDGED, NOT_JUDGED
    last = rows[-1]
    l_last = last.length
    change_max = config.length_change_max
    best_progress = [0.0, 0.0]
    best_row: list[PemdRow | None] = [None, None]
    best_ratio = [0.0, 0.0]
    for row in rows[: n - 1]:
        if not row.judged:
            continue
        judge = (row.valid[0] and last.valid[0], row.valid[1] and last.valid[1])
        if not (judge[0] or judge[1]):
            continue
        length = row.length
        if abs(l_last - length) > change_max * max(l_last, length):
            continue
        elapsed = last.t - row.t
        for d in (0, 1):
            if not judge[d]:
                continue
            ratio = row.base_ratio
            if length * ratio < row.floor_px[d]:
                ratio = row.floor_px[d] / length
            if elapsed >= row.n_th:
                continue
            moving_i, moving_j = (row.rear, last.rear) if d == 0 else (row.front, last.front)
            progress = math.inf
            for axis, abs_span, sign in row.axes[d]:
                value = sign * (moving_j[axis] - moving_i[axis]) / (abs_span * ratio)
                if value < progress:
                    progress = value
            if math.isfinite(progress) and progress > best_progress[d]:
                best_progress[d] = progress
                best_row[d] = row
                best_ratio[d] = ratio
    results = [NOT_JUDGED, NOT_JUDGED]
    for d in (0, 1):
        found = best_row[d]
        if found is not None:
            results[d] = PemdResult(
                dynamic=best_progress[d] > 1.0,
                progress=best_progress[d],
                direction=_DIRECTIONS[d],
                t_from=int(found.t),
                t_to=int(last.t),
                required_px=found.length * best_ratio[d],
                n_th=found.n_th,
            )
    return results[0], results[1]
