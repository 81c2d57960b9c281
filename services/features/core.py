"""Feature extractor: the visible edges of the objects around the robot (paper §2.1.1, §2.2.1).

The FE walks one scan counter-clockwise (increasing beam index) and demarcates objects in the
order the paper gives:

1. *distinctly separable objects* are split at free-space readings (Fig. 7: sensors 7–10 and
   12–14 with 11 free are two objects);
2. *partly occluded objects* are split at a sudden jump within contiguous readings (Fig. 8a)
   or at an increase-then-decrease pattern of the ranges (Fig. 8b);
3. a recursive least-squares (RLS) line fit runs along each object "as a final procedure for
   separating the visible edges of occluding objects that do not get demarcated" by 1–2, and
   "parameterizes the visible edges in terms of their slopes and intercepts".

Each edge becomes a :class:`~services.types.Segment` (world frame): endpoints, centre, slope,
intercept, beams. STA asks only for the objects around its dynamic sensors (``beams``, §2.1.1);
MBA asks for all of them (§2.2.1). Pure numpy and floats; no transport.
"""

from __future__ import annotations

import math
from collections.abc import Collection
from dataclasses import dataclass

import numpy as np

from services.odometry.core import (
    cone_edge_sides,
    is_full_ring,
    range_jump_threshold_px,
    rotated_order,
    step_spacing_rad,
)
from services.types import ScanData, Segment

__all__ = ["FeatureConfig", "demarcate_objects", "extract_features", "rls_fit_edges"]


@dataclass(frozen=True)
class FeatureConfig:
    """Thresholds of the feature extractor. The paper gives no numbers for any of them (§2.1.1);
    the defaults suit its sonar ring (24 beams, 15° apart, 0.5 px range noise, objects of
    6–30 px at up to 100 px) and scale to denser fans through the beam spacing."""

    jump_px: float = 6.0
    """Smallest range jump between neighbouring beams that separates two objects (Fig. 8a);
    12σ of the 0.5 px sonar noise, about one walker radius."""
    jump_incidence_deg: float = 50.0
    """Where one flat surface stops being plausible: neighbours split when the range step
    exceeds what a wall seen by the nearer beam at this incidence (from the wall's normal) gives
    one beam spacing Δφ further, ``r_near·(cos α / cos(α + Δφ) − 1)``
    (:func:`~services.odometry.core.range_jump_threshold_px`): 0.52·r on the 15° ring,
    ~0.02·r on a 1° fan, never below ``jump_px``."""
    pattern_tol_px: float = 2.0
    """A rise or fall of the ranges counts for the increase-then-decrease pattern (Fig. 8b) only
    when larger than this (4σ of the sonar noise), so noise near a minimum cannot split."""
    rls_split_px: float = 3.0
    """RLS (§2.1.1): a new point whose distance from the line fitted so far exceeds this starts
    a new edge (a corner, or an occluding object the patterns missed); 6σ of the noise."""
    cone_slack: bool = True
    """Widen the RLS split test of a reading projected through its cone's centre ray by its
    lateral uncertainty ``r·sin(cone/2)`` (§3.3: such readings carry up to half a cone of angular
    error, edge-ray readings a negligible one). Which readings those are is recomputed with
    :func:`~services.odometry.core.cone_edge_sides`, so this assumes the points were projected
    with the cone correction on (the map builder's default)."""
    min_beams: int = 1
    """Edges with fewer beams are dropped; 1 keeps single-beam objects, which are legal."""

    def __post_init__(self) -> None:
        for name in ("jump_px", "pattern_tol_px", "rls_split_px"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name}: must be a finite number >= 0, got {value!r}")
        if not (0.0 < self.jump_incidence_deg < 90.0):
            raise ValueError(
                f"jump_incidence_deg: must lie in (0, 90), got {self.jump_incidence_deg!r}"
            )
        if self.min_beams < 1:
            raise ValueError(f"min_beams: must be >= 1, got {self.min_beams!r}")


_DEFAULT = FeatureConfig()


def _line_residual_px(xy: np.ndarray, q: int, a: int, b: int) -> float:
    """Distance of point ``q`` from the line through points ``a`` and ``b`` (NaN if a == b)."""
    d = xy[b] - xy[a]
    length = math.hypot(float(d[0]), float(d[1]))
    if not length > 1e-9:
        return math.nan
    w = xy[q] - xy[a]
    return abs(float(d[0] * w[1] - d[1] * w[0])) / length


def _peak_cut(
    rise: int,
    fall: int,
    dr: np.ndarray,
    cut: np.ndarray,
    xy: np.ndarray | None,
    split_px: float,
) -> int:
    """The step at which to cut a Fig. 8b peak: ``rise`` (peak joins the right-hand object) or
    ``fall`` (peak joins the left-hand one); see :func:`demarcate_objects`."""
    n_steps = dr.shape[0]
    left = right = math.nan
    if xy is not None:
        # The peak's first reading against the line of the two readings before it, and its
        # last reading against the two after it; only readings of the same run count.
        if rise >= 1 and not cut[rise - 1]:
            left = _line_residual_px(xy, rise + 1, rise - 1, rise)
        if fall + 1 < n_steps and not cut[fall + 1]:
            right = _line_residual_px(xy, fall, fall + 1, fall + 2)
    if math.isfinite(left) and math.isfinite(right):
        return fall if left <= right else rise
    if math.isfinite(left):
        return fall if left <= split_px else rise
    if math.isfinite(right):
        return rise if right <= split_px else fall
    return rise if abs(dr[rise]) >= abs(dr[fall]) else fall


def demarcate_objects(
    ranges_px: np.ndarray,
    bearings_rad: np.ndarray,
    echo: np.ndarray | None = None,
    config: FeatureConfig = _DEFAULT,
    points_xy: np.ndarray | None = None,
) -> list[np.ndarray]:
    """Objects of one scan as arrays of beam indices in counter-clockwise order (§2.1.1 1–2).

    Splits at no-echo beams (Fig. 7), at jumps above the :class:`FeatureConfig` threshold
    (Fig. 8a) and at increase-then-decrease patterns (Fig. 8b). A full ring (detected from the
    bearings) wraps: an object may run from beam 23 through beam 0; a fan does not.

    Choices where the paper is silent:

    * Fig. 8b's peak reading could belong to either object (in a V both edges meet there).
      With ``points_xy`` (B, 2) it joins the side it is more nearly collinear with: its
      distance from the line through the two readings before it against that from the line
      through the two after it; with only one side testable, it joins that side if within
      ``rls_split_px`` of its line; without points, or with neither side testable, it joins
      the side of the smaller range step (the step within one surface is the smaller one).
      A flat-topped peak (steps within ``pattern_tol_px``) moves as one.
    * A ring that echoes on every beam is cut first at its largest range step, the most likely
      object boundary, so the loop becomes an open sequence.
    """
    r_all = np.asarray(ranges_px, dtype=np.float64)
    b_all = np.asarray(bearings_rad, dtype=np.float64)
    n = int(r_all.shape[0])
    e_all = (
        np.isfinite(r_all) if echo is None else (np.asarray(echo, dtype=bool) & np.isfinite(r_all))
    )
    if n == 0 or not e_all.any():
        return []
    ring = is_full_ring(b_all)
    order = np.arange(n)
    if ring:
        free = np.flatnonzero(~e_all)
        if free.size:
            order = rotated_order(n, int(free[0]) + 1)
        else:
            closing = np.abs(np.diff(np.append(r_all, r_all[0])))
            order = rotated_order(n, int(np.argmax(closing)) + 1)
    r = r_all[order]
    e = e_all[order]
    if n == 1:
        return [order.copy()]

    rn = np.where(e, r, 0.0)
    dr = rn[1:] - rn[:-1]
    spacing = step_spacing_rad(b_all, order)
    cut = ~(e[1:] & e[:-1])
    cut |= np.abs(dr) > range_jump_threshold_px(
        np.minimum(rn[1:], rn[:-1]), spacing, config.jump_px, config.jump_incidence_deg
    )

    # Fig. 8b: a rise followed, across flat steps only, by a fall.
    sign = np.where(dr > config.pattern_tol_px, 1, np.where(dr < -config.pattern_tol_px, -1, 0))
    sign[cut] = 2
    nz = np.flatnonzero(sign != 0)
    if nz.size > 1:
        peak = (sign[nz[:-1]] == 1) & (sign[nz[1:]] == -1)
        xy = None if points_xy is None else np.asarray(points_xy, dtype=np.float64)[order]
        free_cut = cut.copy()
        for rise, fall in zip(nz[:-1][peak].tolist(), nz[1:][peak].tolist(), strict=True):
            cut[_peak_cut(rise, fall, dr, free_cut, xy, config.rls_split_px)] = True
    bounds = np.flatnonzero(cut) + 1
    objects = []
    for piece in np.split(np.arange(n), bounds):
        keep = piece[e[piece]]
        if keep.size:
            objects.append(order[keep])
    return objects


@dataclass(frozen=True)
class _Edge:
    start: int
    stop: int
    point: tuple[float, float]
    direction: tuple[float, float]


def rls_fit_edges(
    xs: list[float], ys: list[float], split_px: float, slack_px: list[float] | None = None
) -> list[_Edge]:
    """Recursive least-squares line fit along points in scan order, split at corners (§2.1.1).

    Each edge's line is ``h = a·s + b`` in a frame with origin at its first point and ``s``
    along the direction to its second point, so walls of any orientation (vertical included)
    stay well conditioned. The first two points give the exact fit and its covariance
    ``P = (ΦᵀΦ)⁻¹``; every later point ``φ = (s, 1)`` updates it by the RLS recursion

        ``k = Pφ / (1 + φᵀPφ)``, ``θ ← θ + k (h − φᵀθ)``, ``P ← P − k φᵀP``,

    the textbook recursion without forgetting, equal to the batch fit of the same points.
    Before the update the new point's distance from the current line, ``|h − φᵀθ| / √(1+a²)``,
    is compared with ``split_px`` (plus the point's ``slack_px``, if given); above it, the point
    starts a new edge. A point coinciding with
    the first one carries no direction and joins without a residual test.

    Returns edges as ``[start, stop)`` index ranges with a point on the fitted line and its
    unit direction; a one-point edge gets direction (1, 0) (orientation unknown from one
    reading, so slope 0).
    """
    n = len(xs)
    edges: list[_Edge] = []
    i = 0
    while i < n:
        x0, y0 = xs[i], ys[i]
        j = i + 1
        have_frame = False
        ux = uy = 0.0
        a = b = 0.0
        p11 = p12 = p22 = 0.0
        while j < n:
            dx, dy = xs[j] - x0, ys[j] - y0
            if not have_frame:
                length = math.hypot(dx, dy)
                if length < 1e-9:
                    j += 1
                    continue
                ux, uy = dx / length, dy / length
                # Exact fit through the first two points: θ = 0 and P = (ΦᵀΦ)⁻¹ with
                # Φ = [[0, 1], [L, 1]].
                p11, p12, p22 = 2.0 / (length * length), -1.0 / length, 1.0
                have_frame = True
                j += 1
                continue
            s = dx * ux + dy * uy
            h = -dx * uy + dy * ux
            err = h - (a * s + b)
            limit = split_px if slack_px is None else split_px + slack_px[j]
            if abs(err) / math.sqrt(1.0 + a * a) > limit:
                break
            g1 = p11 * s + p12
            g2 = p12 * s + p22
            denom = 1.0 + s * g1 + g2
            k1, k2 = g1 / denom, g2 / denom
            a += k1 * err
            b += k2 * err
            p11 -= k1 * g1
            p12 -= k1 * g2
            p22 -= k2 * g2
            j += 1
        if have_frame:
            # Frame normal is (-uy, ux); the line is origin + b·normal + t·(u + a·normal).
            nx, ny = -uy, ux
            dir_x, dir_y = ux + a * nx, uy + a * ny
            norm = math.hypot(dir_x, dir_y)
            edges.append(_Edge(i, j, (x0 + b * nx, y0 + b * ny), (dir_x / norm, dir_y / norm)))
        else:
            edges.append(_Edge(i, j, (x0, y0), (1.0, 0.0)))
        i = j
    return edges


def _segment(xs: list[float], ys: list[float], beams: tuple[int, ...], edge: _Edge) -> Segment:
    (qx, qy), (dx, dy) = edge.point, edge.direction

    def onto(k: int) -> tuple[float, float]:
        t = (xs[k] - qx) * dx + (ys[k] - qy) * dy
        return (qx + t * dx, qy + t * dy)

    first, last = onto(edge.start), onto(edge.stop - 1)
    if abs(dx) < 1e-12:
        slope, intercept = math.inf, qx
    else:
        slope = dy / dx
        intercept = qy - slope * qx
    center = (0.5 * (first[0] + last[0]), 0.5 * (first[1] + last[1]))
    return Segment(
        center=center, endpoints=(first, last), slope=slope, intercept=intercept, beams=beams
    )


def extract_features(
    scan: ScanData,
    points_xy: np.ndarray,
    config: FeatureConfig = _DEFAULT,
    beams: Collection[int] | None = None,
    sides: np.ndarray | None = None,
) -> list[Segment]:
    """The visible edges of one scan as world-frame segments (paper §2.1.1, §2.2.1).

    ``points_xy`` are this sample's (B, 2) world points (NaN = no echo), e.g. from
    :func:`services.odometry.core.project_scan`; objects are demarcated on the ranges
    (:func:`demarcate_objects`) and each is cut into edges by the RLS fit
    (:func:`rls_fit_edges`). A segment's endpoints are its first and last points projected onto
    its fitted line, ordered by scan order (clockwise-most first; an edge across the wrap of a
    ring lists its beams as 22, 23, 0, …). Segments come in scan order.

    ``beams`` restricts the output to the edges that contain at least one of those sensors (STA
    extracts only its dynamic objects, §2.1.1); the demarcation still looks at the whole scan, so
    the edges are the same as without the filter.

    ``sides``, when given, must be :func:`~services.odometry.core.cone_edge_sides` of this scan
    with ``config``'s jump parameters (the ones the points were projected with): STA computes
    them once for the projection and the extraction of the same scan.
    """
    pts = np.asarray(points_xy, dtype=np.float64)
    ranges = np.asarray(scan.ranges_px, dtype=np.float64)
    if pts.shape != (ranges.shape[0], 2):
        raise ValueError(f"points_xy: expected shape ({ranges.shape[0]}, 2), got {pts.shape}")
    echo = np.isfinite(ranges) & np.isfinite(pts).all(axis=1)
    wanted = None if beams is None else {int(k) for k in beams}
    slack_all = None
    if config.cone_slack and scan.cone_rad > 0.0:
        if sides is None:
            sides = cone_edge_sides(
                ranges,
                np.asarray(scan.bearings_rad, dtype=np.float64),
                jump_px=config.jump_px,
                jump_incidence_deg=config.jump_incidence_deg,
            )
        centre = sides == 0
        slack_all = np.where(centre & echo, ranges * math.sin(0.5 * scan.cone_rad), 0.0)
    segments: list[Segment] = []
    for obj in demarcate_objects(ranges, scan.bearings_rad, echo, config, pts):
        beam_list = obj.tolist()
        if wanted is not None and wanted.isdisjoint(beam_list):
            continue
        xs = pts[obj, 0].tolist()
        ys = pts[obj, 1].tolist()
        slack = None if slack_all is None else slack_all[obj].tolist()
        for edge in rls_fit_edges(xs, ys, config.rls_split_px, slack):
            edge_beams = tuple(beam_list[edge.start : edge.stop])
            if len(edge_beams) < config.min_beams:
                continue
            if wanted is not None and wanted.isdisjoint(edge_beams):
                continue
            segments.append(_segment(xs, ys, edge_beams, edge))
    return segments
