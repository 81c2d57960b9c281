"""Parts of the render pictures (:mod:`deploy.drawing`): the sensor's cones or rays, framing
that follows the robot, what each method's marker means, and the score box of the summary.
Decoded messages and numbers in, matplotlib artists out; no MCAP, no Zenoh.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection, PatchCollection
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Wedge

from protocol import Scan

SCAN_COLOR = "#e8b400"
"""The sensor's cones (sonar) or rays (laser): amber, under everything else."""
FRAME_MARGIN = 1.15
"""The picture around the robot spans its sensor's reach times this, on every side."""
DEFAULT_HALF_WIDTH_PX = 120.0
"""Half the picture's width around the robot when the recording has no scan."""

METHOD_NAMES = {
    "sta": "spatio-temporal approach, paper §2.1",
    "mba": "model-based approach, §2.2",
    "cba1": "cluster-based approach I, §2.3",
    "cba2": "cluster-based approach II, §2.4",
    "kf": "Kalman-filter baseline (not in the paper)",
}


def describe_method(method: str) -> str:
    """What a method's legend entry says it is."""
    return METHOD_NAMES.get(method, "plugin classifier")


def draw_scan(ax: Axes, scan: Scan, x: float, y: float, theta_rad: float) -> Any:
    """Each beam with an echo from its sensor on the rim to the echo: a cone of the beam's
    opening angle (a sonar) or a ray (a laser, ``cone_rad`` 0); the legend handle, or None
    when no beam had an echo."""
    ranges = np.asarray(scan.ranges, dtype=float)
    bearings = np.asarray(scan.bearings_rad, dtype=float)
    echo = np.isfinite(ranges)
    if not echo.any():
        return None
    r_sensor = float(scan.sensor_radius)
    heading = theta_rad + bearings[echo]
    sx = x + r_sensor * np.cos(heading)
    sy = y + r_sensor * np.sin(heading)
    reach = ranges[echo]
    n, total = int(echo.sum()), int(ranges.size)
    if scan.cone_rad > 0.0:
        half = math.degrees(scan.cone_rad) / 2.0
        wedges = [Wedge((float(a), float(b)), float(r), math.degrees(h) - half,
                        math.degrees(h) + half)
                  for a, b, r, h in zip(sx, sy, reach, heading, strict=True)]
        ax.add_collection(PatchCollection(wedges, facecolor=SCAN_COLOR, edgecolor=SCAN_COLOR,
                                          alpha=0.22, linewidth=0.4, zorder=0.5))
        label = f"sonar cone to its echo ({n} of {total} beams)"
        return Patch(facecolor=SCAN_COLOR, alpha=0.5, label=label)
    ex = sx + reach * np.cos(heading)
    ey = sy + reach * np.sin(heading)
    segments = np.stack([np.stack([sx, sy], axis=1), np.stack([ex, ey], axis=1)], axis=1)
    ax.add_collection(LineCollection(list(segments), colors=SCAN_COLOR, linewidths=0.5, alpha=0.5,
                                     zorder=0.5))
    return Line2D([], [], color=SCAN_COLOR, label=f"laser ray to its echo ({n} of {total})")


def reach_px(scan: Scan | None) -> float:
    """Half the width of a picture that follows the robot."""
    if scan is None:
        return DEFAULT_HALF_WIDTH_PX
    return FRAME_MARGIN * (float(scan.max_range) + float(scan.sensor_radius))


def follow(ax: Axes, x: float, y: float, half_px: float) -> None:
    """Centre the picture on the robot at (x, y), `half_px` to each side."""
    ax.set_xlim(x - half_px, x + half_px)
    ax.set_ylim(y - half_px, y + half_px)


def score_lines(scores: Mapping[str, Mapping[str, Any]], collisions: int | None = None,
                min_clearance_px: float | None = None) -> list[str]:
    """The design §7 score as a small fixed-width table: a line per method."""
    lines = [f"{'method':<7}{'tp':>4}{'fp':>4}{'fn':>4}{'prec':>6}{'rec':>6}{'f1':>6}{'ttd':>5}"]
    for method, s in scores.items():
        ttd = s.get("time_to_detect")
        lines.append(f"{method:<7}{s['tp']:>4}{s['fp']:>4}{s['fn']:>4}"
                     f"{s['precision']:>6.2f}{s['recall']:>6.2f}{s['f1']:>6.2f}"
                     f"{'-' if ttd is None else f'{ttd:g}':>5}")
    if collisions is not None:
        clear = ("" if min_clearance_px is None or not math.isfinite(min_clearance_px)
                 else f", min clearance {min_clearance_px:.1f} px")
        lines.append(f"{collisions} collisions{clear}")
    return lines


def draw_score(ax: Axes, lines: Sequence[str]) -> None:
    """The score table in a box under the legend, outside the map."""
    if not lines:
        return
    ax.text(1.01, 0.0, "score (design §7)\n" + "\n".join(lines), transform=ax.transAxes,
            fontsize=6.5, family="monospace", va="bottom", ha="left",
            bbox={"boxstyle": "round", "facecolor": "white", "edgecolor": "#a0a0a0"})
