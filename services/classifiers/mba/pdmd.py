"""Perpendicular edge motion detection, MBA-PDMD (paper §2.2.2, Fig. 14, Eqs. 1–3).

Signs. The paper writes both rates loosely; here both are rates of DEcrease of the distance d
from the robot's centre to the object's centre, positive when the two get closer:

    s̄ = (d_t − d_{t+N−1}) / (N − 1)                 observed average rate of decrease
    ŝ = Σ_{i=1}^{N−1} (d_{i−1} − d̂_i) / (N − 1)      expected one for a static object, Eq. (3)

with d̂_i from Eq. (1), d̂_i = −c_i cos ψ_i + sqrt((d_{i−1} − c_i sin ψ_i)(d_{i−1} + c_i sin ψ_i)),
c_i the robot's displacement from sample i−1 to i and ψ_i the angle at sample i between that
displacement and the direction to the object's centre. For d ≫ c this is the paper's closed
form ŝ = Σ c_i cos ψ_i / (N − 1). The object is dynamic when s̄ > ŝ + Δ (Eq. 2), Δ = 1.6
px/sample.

Choices where the paper is silent, written down here and tested:

- The exact root of Eq. (1) is used, not its d ≫ c limit: the limit understates a static
  object's decrease by c² sin²ψ / (2d), up to 0.34 px/sample at c = 3.2, d = 15 (a fifth of Δ,
  always towards "dynamic", and accumulated by the certainty). Where the root is imaginary
  (c sin ψ > d: the robot's path crosses the object's centre) the limit is used.
- ψ_i is measured from the chord of the robot's motion (its displacement vector), which is
  what the law-of-cosines derivation of Eq. (1) uses; the paper's "heading" differs from it by
  half the turn of the sample on an arc. cos ψ_i and sin ψ_i come from the dot and cross
  products of the displacement with the unit vector towards the object.
- Rates are divided by the elapsed samples t_last − t_first, so a track that missed a sample
  still yields px/sample.
- Certainty (end of §2.2.2): when 0 < s̄ − ŝ ≤ Δ the sample has p = (s̄ − ŝ)/Δ; s̄ − ŝ > Δ
  sets the certainty to 1 at once. The paper says the certainties "are incremented" while the
  inequality holds over successive instants and "reach unity in general within the subsequent
  three samples": the certainty is the sum of p over the current run of successive samples
  with 0 < s̄ − ŝ, counting only the last ``certainty_samples`` (3) of them, capped at 1; it is
  dynamic at 1. As soon as s̄ − ŝ ≤ 0 the run is broken and the certainty is 0. Counting only
  three samples keeps a small persistent bias (a single echo sliding over a face as the robot
  approaches, ~0.3 px/sample) from adding up to a dynamic verdict over a long run.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike


@dataclass(frozen=True)
class PdmdConfig:
    """Parameters of MBA-PDMD (§2.2.2)."""

    delta_px: float = 1.6
    """Δ in px/sample, Eq. (2): the paper's fixed tolerance for the sensors not hitting the
    same spots of an object in successive samples."""
    window_samples: int = 5
    """N, the ensemble of Eq. (3). The paper does not give it; 5 matches the 5-sample window
    the paper uses elsewhere (CBA, Fig. 15) and turns a 3 px jump of the centre (beam
    quantisation of the ring at ~40 px) into 0.75 px/sample, half of Δ."""

    certainty_samples: int = 3
    """How many successive partial certainties are summed (§2.2.2: unity "within the
    subsequent three samples")."""

    def __post_init__(self) -> None:
        if self.certainty_samples < 1:
            raise ValueError(f"certainty_samples must be >= 1, got {self.certainty_samples}")
        if not (self.delta_px > 0 and math.isfinite(self.delta_px)):
            raise ValueError(f"delta_px must be a positive finite px/sample, got {self.delta_px}")
        if self.window_samples < 2:
            raise ValueError(f"window_samples must be at least 2, got {self.window_samples}")


def _unit_component(value: float, norm: float) -> float:
    """``value / norm`` as ``np.nan_to_num`` leaves it: NaN (0/0) is 0, ±inf the largest
    finite float of that sign."""
    if norm == 0.0:  # numpy's division, for its inf / NaN where Python's would raise
        with np.errstate(invalid="ignore", divide="ignore"):
            q = float(np.float64(value) / np.float64(norm))
    else:
        q = value / norm
    if math.isfinite(q):
        return q
    return 0.0 if math.isnan(q) else math.copysign(sys.float_info.max, q)


def _elapsed_samples(t: np.ndarray) -> float:
    """Samples from the first to the last of `t`; PDMD needs two samples, in order."""
    if len(t) < 2:
        raise ValueError(f"PDMD needs at least two samples, got {len(t)}")
    elapsed = float(t[-1] - t[0])
    if elapsed <= 0:
        raise ValueError("t_samples must be strictly increasing")
    return elapsed


def _sum_like_numpy(terms: list[float]) -> float:
    """``float(np.sum(np.array(terms)))`` without the array: numpy adds fewer than 8 terms one
    by one onto 0.0 (its pairwise split starts at 8), so the same loop gives the same bits;
    Eq. (3)'s N − 1 terms are 4 with the default window."""
    if len(terms) >= 8:
        return float(np.sum(np.array(terms)))
    total = 0.0
    for term in terms:
        total += term
    return total


CentreRow = tuple[float, float, float, float, float]
"""One sample's share of Eqs. (1)–(3) for :func:`centre_rates`: (d, u_x, u_y, robot x, robot y),
d the distance from the robot's centre to the object's and u the unit vector towards the
object."""

LineRow = tuple[float, float, float, float, float]
"""One sample's share of :func:`line_rates`: (d, n_x, n_y, robot x, robot y), d the distance
from the robot's centre to the edge's line and n the unit normal from the robot towards it."""


def centre_row(center_x: float, center_y: float, robot_x: float, robot_y: float) -> CentreRow:
    """:data:`CentreRow` of one sample; u is ``np.nan_to_num`` of the quotient (0 when d = 0).
    It depends on that sample alone, so the MBA computes it once per track point."""
    rel_x, rel_y = center_x - robot_x, center_y - robot_y
    d = float(np.hypot(rel_x, rel_y))
    return d, _unit_component(rel_x, d), _unit_component(rel_y, d), robot_x, robot_y


def centre_rates(elapsed: float, rows: Sequence[CentreRow]) -> tuple[float, float]:
    """(s̄, ŝ) of Eqs. (1)–(3) from per-sample :func:`centre_row` values, oldest first (see
    :func:`pdmd_rates`); ``elapsed`` is t_last − t_first in samples."""
    s_bar = (rows[0][0] - rows[-1][0]) / elapsed
    terms = []
    _, _, _, prev_x, prev_y = rows[0]
    d_prev = rows[0][0]
    for d, ux, uy, robot_x, robot_y in rows[1:]:
        mx, my = robot_x - prev_x, robot_y - prev_y
        c_cos = mx * ux + my * uy
        c_sin = mx * uy - my * ux
        radicand = (d_prev - c_sin) * (d_prev + c_sin)
        # An imaginary root (the path crosses the centre) falls back to the d >> c limit.
        d_hat = -c_cos + math.sqrt(max(radicand, 0.0)) if radicand >= 0.0 else d_prev - c_cos
        terms.append(d_prev - d_hat)
        d_prev, prev_x, prev_y = d, robot_x, robot_y
    return s_bar, _sum_like_numpy(terms) / elapsed


def pdmd_rates(
    t_samples: ArrayLike, centers_xy: ArrayLike, robot_xy: ArrayLike
) -> tuple[float, float]:
    """(s̄, ŝ) in px/sample over the given window, Eqs. (1)–(3); both are rates of decrease.

    For a static point object both are equal (up to the centre's jitter) whatever the robot's
    path, turning included.

    Row i: sample ``t_samples[i]`` (increasing), the object's centre and the robot's centre,
    world frame. Needs at least two rows.
    """
    t = np.asarray(t_samples, dtype=float).reshape(-1)
    centers = np.asarray(centers_xy, dtype=float).reshape(-1, 2)
    robot = np.asarray(robot_xy, dtype=float).reshape(-1, 2)
    if not (len(t) == len(centers) == len(robot)):
        raise ValueError(
            f"t_samples, centers_xy and robot_xy must have equal lengths, got "
            f"{len(t)}, {len(centers)}, {len(robot)}"
        )
    elapsed = _elapsed_samples(t)
    # Plain floats for the few rows of a window (numpy's per-call cost on 4-element arrays
    # dominated): the same IEEE operations in the same order; hypot stays numpy's (math.hypot
    # rounds differently in the last ulp).
    rows = [
        centre_row(c[0], c[1], r[0], r[1])
        for c, r in zip(centers.tolist(), robot.tolist(), strict=True)
    ]
    return centre_rates(elapsed, rows)


def line_row(
    point_x: float, point_y: float, dir_x: float, dir_y: float, dir_norm: float,
    robot_x: float, robot_y: float,
) -> LineRow:
    """:data:`LineRow` of one sample: the line through ``point`` along ``dir`` (``dir_norm``
    = np.hypot of it); n is 0 when the robot is on the line."""
    if dir_norm < 1e-12:
        raise ValueError("line_dirs_xy must be non-zero")
    ux, uy = dir_x / dir_norm, dir_y / dir_norm
    rel_x, rel_y = point_x - robot_x, point_y - robot_y
    # The component of rel across the line: from the robot to its foot on the line.
    along = rel_x * ux + rel_y * uy
    foot_x, foot_y = rel_x - along * ux, rel_y - along * uy
    d = float(np.hypot(foot_x, foot_y))
    return d, _unit_component(foot_x, d), _unit_component(foot_y, d), robot_x, robot_y


def line_rates(elapsed: float, rows: Sequence[LineRow]) -> tuple[float, float]:
    """(s̄, ŝ) of :func:`pdmd_line_rates` from per-sample :func:`line_row` values, oldest
    first; ``elapsed`` is t_last − t_first in samples."""
    s_bar = (rows[0][0] - rows[-1][0]) / elapsed
    terms = [
        (nxt[3] - row[3]) * row[1] + (nxt[4] - row[4]) * row[2]
        for row, nxt in zip(rows, rows[1:], strict=False)
    ]
    return s_bar, _sum_like_numpy(terms) / elapsed


def pdmd_line_rates(
    t_samples: ArrayLike, line_points_xy: ArrayLike, line_dirs_xy: ArrayLike, robot_xy: ArrayLike
) -> tuple[float, float]:
    """(s̄, ŝ) in px/sample for the distance from the robot's centre to an edge's *line*.

    The MBA's fallback for an edge whose ends are both clipped (§3.2, limitation 2, see
    :mod:`.ends`): its centre then slides with the robot and is no point of the object, so the
    static-point model of Eq. (1) does not hold for it; the line does stay put. For a static
    line the perpendicular distance after a step of the robot is exactly
    d̂_i = d_{i−1} − c_i cos ψ_i with ψ_i the angle between the step and the line's normal
    towards the line — Eq. (1)'s d ≫ c form, which is exact here — so
    ŝ = Σ c_i cos ψ_i / (t_last − t_first) as in Eq. (3), and s̄ as for :func:`pdmd_rates`.
    Both are rates of decrease. An edge approaching across itself (the motion PDMD is named
    for) shows as s̄ > ŝ; one gliding along itself does not.

    Row i: sample, a point on the line, its direction (any length, any sign) and the robot's
    centre, world frame.
    """
    t = np.asarray(t_samples, dtype=float).reshape(-1)
    points = np.asarray(line_points_xy, dtype=float).reshape(-1, 2)
    dirs = np.asarray(line_dirs_xy, dtype=float).reshape(-1, 2)
    robot = np.asarray(robot_xy, dtype=float).reshape(-1, 2)
    if not (len(t) == len(points) == len(dirs) == len(robot)):
        raise ValueError(
            f"t_samples, line_points_xy, line_dirs_xy and robot_xy must have equal lengths, "
            f"got {len(t)}, {len(points)}, {len(dirs)}, {len(robot)}"
        )
    elapsed = _elapsed_samples(t)
    norm = np.hypot(dirs[:, 0], dirs[:, 1])
    if np.any(norm < 1e-12):
        raise ValueError("line_dirs_xy must be non-zero")
    rows = [
        line_row(p[0], p[1], u[0], u[1], n, r[0], r[1])
        for p, u, n, r in zip(
            points.tolist(), dirs.tolist(), norm.tolist(), robot.tolist(), strict=True
        )
    ]
    return line_rates(elapsed, rows)


def pdmd_partial(s_bar: float, s_hat: float, config: PdmdConfig = PdmdConfig()) -> float:
    """This sample's evidence: (s̄ − ŝ)/Δ when positive, else 0; above 1 Eq. (2) holds.

    Only approach is tested, as in Eq. (2): a receding object is left to PEMD and the other
    methods (it is also the less urgent case for collision avoidance)."""
    return max(0.0, (s_bar - s_hat) / config.delta_px)


def pdmd_certainty(partials: Sequence[float], config: PdmdConfig = PdmdConfig()) -> float:
    """The certainty after the given run of per-sample evidence (oldest first), §2.2.2.

    1 when the latest sample satisfies Eq. (2); else the sum of the latest consecutive
    positive partials, at most ``certainty_samples`` of them, capped at 1; 0 when the latest
    is not positive."""
    run: list[float] = []
    for p in reversed(partials):
        if p <= 0 or len(run) == config.certainty_samples:
            break
        run.append(p)
    if not run:
        return 0.0
    if run[0] > 1.0:
        return 1.0
    return min(1.0, sum(run))
