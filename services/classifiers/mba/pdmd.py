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
    to_object = centers - robot
    d_arr = np.hypot(to_object[:, 0], to_object[:, 1])
    s_bar = float(d_arr[0] - d_arr[-1]) / elapsed
    # Plain floats for the few steps of the window (numpy's per-call cost on 4-element arrays
    # dominated): the same IEEE operations in the same order; hypot and the final sum stay
    # numpy so that their rounding and summation order are unchanged.
    d = d_arr.tolist()
    obj = to_object.tolist()
    rob = robot.tolist()
    terms = []
    for i in range(1, len(d)):
        mx, my = rob[i][0] - rob[i - 1][0], rob[i][1] - rob[i - 1][1]
        ux, uy = _unit_component(obj[i][0], d[i]), _unit_component(obj[i][1], d[i])
        c_cos = mx * ux + my * uy
        c_sin = mx * uy - my * ux
        d_prev = d[i - 1]
        radicand = (d_prev - c_sin) * (d_prev + c_sin)
        # An imaginary root (the path crosses the centre) falls back to the d >> c limit.
        d_hat = -c_cos + math.sqrt(max(radicand, 0.0)) if radicand >= 0.0 else d_prev - c_cos
        terms.append(d_prev - d_hat)
    s_hat = float(np.sum(np.array(terms))) / elapsed
    return s_bar, s_hat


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
    unit = dirs / norm[:, None]
    rel = points - robot
    # The component of rel across the line: from the robot to its foot on the line.
    along = rel[:, 0] * unit[:, 0] + rel[:, 1] * unit[:, 1]
    foot = rel - along[:, None] * unit
    d = np.hypot(foot[:, 0], foot[:, 1])
    s_bar = float(d[0] - d[-1]) / elapsed
    with np.errstate(invalid="ignore", divide="ignore"):
        normal = np.nan_to_num(foot[:-1] / d[:-1, None])
    motion = np.diff(robot, axis=0)
    s_hat = float(np.sum(motion[:, 0] * normal[:, 0] + motion[:, 1] * normal[:, 1])) / elapsed
    return s_bar, s_hat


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
