"""Drawing a recorded run with matplotlib: one sample (:func:`draw_sample`) and the whole run
(:func:`draw_summary`), from decoded messages only (no MCAP, no Zenoh). What is drawn, and
in which colours and markers, is described in :mod:`deploy.render`, the command around it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only; never a window, whatever the user's backend is

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Circle, Patch  # noqa: E402
from matplotlib.patches import Polygon as PolygonPatch  # noqa: E402

from deploy.drawing_parts import (  # noqa: E402
    describe_method,
    draw_scan,
    draw_score,
    follow,
    reach_px,
)
from protocol import GroundTruth, ObjectReport, PointWindow, Pose, Scan, Tracks  # noqa: E402
from protocol.messages import TruthObject  # noqa: E402

ARROW_SAMPLES = 5.0
"""A track's velocity arrow shows where it would be this many samples later (px/sample
arrows of one sample are too short to see at the scale of a room)."""
DEFAULT_ROBOT_RADIUS_PX = 5.0
"""The paper's robot (design §3), used when the recording has no ``sim/scan``."""

DYNAMIC_COLOR = "#d62728"
STATIC_COLOR = "#1f5fbf"
TRUTH_FILL = {True: "#f4b6b6", False: "#d0d0d0"}
"""Obstacle fill by ``dynamic``: a pale version of the label colours, under the markers."""

METHOD_MARKERS = {"sta": "v", "mba": "o", "cba1": "s", "cba2": "D"}
"""The paper's four methods (§2.1-§2.3) keep their marker in every picture."""
_SPARE_MARKERS = ("^", "P", "X", "*", "h", "<", ">", "p")


def label_color(label: str) -> str:
    return DYNAMIC_COLOR if label == "dynamic" else STATIC_COLOR


def method_order(methods: Iterable[str]) -> list[str]:
    """The paper's methods in its order (STA, MBA, CBA-I, CBA-II), then the others by name."""
    paper = list(METHOD_MARKERS)
    return sorted(set(methods), key=lambda m: (paper.index(m) if m in paper else len(paper), m))


def method_markers(methods: Iterable[str]) -> dict[str, str]:
    """A marker per method: the paper's fixed, any other (plugins) by name order."""
    out: dict[str, str] = {}
    spare = iter(_SPARE_MARKERS * 4)
    for m in method_order(methods):
        out[m] = METHOD_MARKERS.get(m) or next(spare, ".")
    return out


@dataclass
class SampleFrame:
    """The decoded messages of one seq that a picture needs; any may be missing."""

    seq: int
    truth: GroundTruth | None = None
    pose: Pose | None = None
    points: PointWindow | None = None
    reports: dict[str, ObjectReport] = field(default_factory=dict)
    """By method name (``perception/{method}/objects``)."""
    tracks: Tracks | None = None
    scan: Scan | None = None
    """The sensor's ranges at this seq (drawn as cones or rays from the robot)."""



# --- drawing (pure: decoded messages in, artists out) ----------------------------------------


def _robot_disc(ax: Axes, x: float, y: float, theta_rad: float, radius_px: float,
                style: str, color: str) -> None:
    ax.add_patch(Circle((x, y), radius_px, fill=False, linestyle=style, edgecolor=color,
                        linewidth=1.4, zorder=4))
    ax.plot([x, x + 1.8 * radius_px * math.cos(theta_rad)],
            [y, y + 1.8 * radius_px * math.sin(theta_rad)],
            linestyle=style, color=color, linewidth=1.4, zorder=4)


def _truth_object(ax: Axes, obj: TruthObject) -> tuple[float, float] | None:
    fill = TRUTH_FILL[bool(obj.dynamic)]
    edge = DYNAMIC_COLOR if obj.dynamic else "#707070"
    if obj.polygon is not None:
        verts = np.asarray(obj.polygon, dtype=float)
        ax.add_patch(PolygonPatch(verts, closed=True, facecolor=fill, edgecolor=edge,
                                  linewidth=0.8, zorder=1))
        cx, cy = verts.mean(axis=0)
    elif obj.circle is not None:
        cx, cy, r = obj.circle
        ax.add_patch(Circle((cx, cy), r, facecolor=fill, edgecolor=edge, linewidth=0.8,
                            zorder=1))
    else:
        return None
    ax.annotate(obj.id, (float(cx), float(cy)), fontsize=6, color="#404040", ha="center",
                va="center", zorder=2)
    return float(cx), float(cy)


def _draw_tracks(ax: Axes, tracks: Tracks) -> Any:
    """Fusion's tracks: a ring per track coloured by label, its id, and an arrow for a
    dynamic one; the legend handle."""
    for t in tracks.tracks:
        color = label_color(t.label)
        ax.plot(t.position[0], t.position[1], linestyle="", marker="o", markersize=13,
                markerfacecolor="none", markeredgecolor=color, markeredgewidth=1.6,
                zorder=7)
        ax.annotate(str(t.id), (t.position[0], t.position[1]), xytext=(6, 6),
                    textcoords="offset points", fontsize=6, color=color, zorder=8)
    # A velocity arrow only where fusion says the object moves: a static track's filtered
    # velocity is noise, and drawing it would claim a motion the decision denies.
    moving = [t for t in tracks.tracks if t.label == "dynamic"]
    if moving:
        pos = np.asarray([t.position for t in moving], dtype=float)
        vel = np.asarray([t.velocity for t in moving], dtype=float)
        ax.quiver(pos[:, 0], pos[:, 1], ARROW_SAMPLES * vel[:, 0],
                  ARROW_SAMPLES * vel[:, 1], color=DYNAMIC_COLOR, angles="xy",
                  scale_units="xy", scale=1.0, width=0.004, zorder=8)
    return Line2D([], [], linestyle="", marker="o", markersize=9, markerfacecolor="none",
                  markeredgecolor="black", label=f"fused track ({len(tracks.tracks)}; arrow = "
                                                 f"{ARROW_SAMPLES:g} samples)")


def draw_sample(ax: Axes, frame: SampleFrame, title: str,
                robot_radius_px: float = DEFAULT_ROBOT_RADIUS_PX) -> list[str]:
    """Draw one seq's picture into `ax`; returns the legend labels (what was drawn).

    Everything is in world px (design §3); detections keep the method's marker and take the
    label's colour, as in the paper's figures of classified points (§3).
    """
    handles: list[Any] = []
    if frame.truth is not None:
        for obj in frame.truth.objects:
            _truth_object(ax, obj)
        if frame.truth.objects:
            if any(o.dynamic for o in frame.truth.objects):
                handles.append(Patch(facecolor=TRUTH_FILL[True], edgecolor=DYNAMIC_COLOR,
                                     label="obstacle, moving (truth)"))
            if not all(o.dynamic for o in frame.truth.objects):
                handles.append(Patch(facecolor=TRUTH_FILL[False], edgecolor="#707070",
                                     label="obstacle, static (truth)"))
    if frame.points is not None and frame.points.points.size:
        pts = frame.points.points
        window = max(int(frame.points.window), 1)
        age = np.clip(frame.seq - pts[:, 2], 0, window)
        alpha = 1.0 - 0.8 * age / window
        colors = np.zeros((pts.shape[0], 4))
        colors[:, 3] = alpha
        ax.scatter(pts[:, 0], pts[:, 1], s=5, c=colors, linewidths=0, zorder=3)
        handles.append(Line2D([], [], linestyle="", marker=".", color="black",
                              label=f"map points (last {window} samples)"))
    if frame.pose is not None:
        p = frame.pose
        _robot_disc(ax, p.x, p.y, p.theta_rad, robot_radius_px, "-", "black")
        handles.append(Line2D([], [], color="black", label="robot (estimate)"))
    if frame.truth is not None:
        x, y, th = frame.truth.robot_pose
        _robot_disc(ax, x, y, th, robot_radius_px, "--", "#606060")
        handles.append(Line2D([], [], color="#606060", linestyle="--", label="robot (truth)"))
    robot = ((frame.pose.x, frame.pose.y, frame.pose.theta_rad) if frame.pose is not None
             else frame.truth.robot_pose if frame.truth is not None else None)
    if frame.scan is not None and robot is not None:
        scan_handle = draw_scan(ax, frame.scan, *robot)
        if scan_handle is not None:
            handles.append(scan_handle)
    markers = method_markers(frame.reports)
    for method in method_order(frame.reports):
        report = frame.reports[method]
        for det in report.objects:
            color = label_color(det.label)
            if det.endpoints is not None:
                (x0, y0), (x1, y1) = det.endpoints
                ax.plot([x0, x1], [y0, y1], color=color, linewidth=0.8, alpha=0.6, zorder=5)
            ax.plot(det.center[0], det.center[1], linestyle="", marker=markers[method],
                    markersize=6, markerfacecolor=color, markeredgecolor="black",
                    markeredgewidth=0.4, alpha=0.85, zorder=6)
        handles.append(Line2D([], [], linestyle="", marker=markers[method],
                              markerfacecolor="white", markeredgecolor="black",
                              label=f"{method} ({len(report.objects)}): "
                                    f"{describe_method(method)}"))
    if frame.tracks is not None and frame.tracks.tracks:
        handles.append(_draw_tracks(ax, frame.tracks))
    if frame.reports or (frame.tracks is not None and frame.tracks.tracks):
        handles.append(Patch(color=DYNAMIC_COLOR, label="dynamic"))
        handles.append(Patch(color=STATIC_COLOR, label="static"))
    _finish_axes(ax, title, handles)
    if robot is not None:  # the picture follows the robot, its sensor's reach around it
        follow(ax, robot[0], robot[1], reach_px(frame.scan))
    return [h.get_label() for h in handles]


def _finish_axes(ax: Axes, title: str, handles: Sequence[Any]) -> None:
    ax.set_title(title)
    ax.set_xlabel("x (px)")
    ax.set_ylabel("y (px)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.grid(alpha=0.25)
    if handles:
        ax.legend(handles=list(handles), loc="upper left", bbox_to_anchor=(1.01, 1.0),
                  fontsize=7, borderaxespad=0.0)


def _centre(obj: TruthObject) -> tuple[float, float] | None:
    if obj.polygon is not None:
        c = np.asarray(obj.polygon, dtype=float).mean(axis=0)
        return float(c[0]), float(c[1])
    if obj.circle is not None:
        return float(obj.circle[0]), float(obj.circle[1])
    return None


def draw_summary(ax: Axes, frames: Sequence[SampleFrame], title: str) -> list[str]:
    """The whole run in one picture; returns the legend labels.

    True robot path (``sim/truth``), estimated path (``map/pose``), each obstacle's true path
    (its centre per sample; a static one is drawn where it last was), and every position at
    which fusion published a ``dynamic`` track.
    """
    ordered = sorted(frames, key=lambda f: f.seq)
    handles: list[Any] = []
    truths = [f.truth for f in ordered if f.truth is not None]
    if truths:
        last: dict[str, TruthObject] = {}
        paths: dict[str, list[tuple[float, float]]] = {}
        for t in truths:
            for obj in t.objects:
                last[obj.id] = obj
                c = _centre(obj)
                if c is not None:
                    paths.setdefault(obj.id, []).append(c)
        moved = {oid for oid, p in paths.items()
                 if len(p) > 1 and np.ptp(np.asarray(p), axis=0).max() > 1e-9}
        for oid, obj in last.items():
            if oid not in moved:
                _truth_object(ax, obj)
        for oid in sorted(moved):
            p = np.asarray(paths[oid])
            ax.plot(p[:, 0], p[:, 1], color=DYNAMIC_COLOR, linewidth=1.0, alpha=0.7, zorder=2)
            ax.plot(p[0, 0], p[0, 1], marker="o", markersize=4, color=DYNAMIC_COLOR, zorder=2)
            _truth_object(ax, last[oid])
        if moved:
            handles.append(Line2D([], [], color=DYNAMIC_COLOR, marker="o", markersize=4,
                                  label="obstacle path (truth, from o)"))
        if len(moved) < len(last):
            handles.append(Patch(facecolor=TRUTH_FILL[False], edgecolor="#707070",
                                 label="static obstacle (truth)"))
        rp = np.asarray([t.robot_pose[:2] for t in truths], dtype=float)
        ax.plot(rp[:, 0], rp[:, 1], color="#606060", linewidth=1.6, zorder=3)
        ax.plot(rp[0, 0], rp[0, 1], marker="o", color="#606060", zorder=3)
        handles.append(Line2D([], [], color="#606060", linewidth=1.6, marker="o",
                              label="robot path (truth, from o)"))
    poses = [f.pose for f in ordered if f.pose is not None]
    if poses:
        ep = np.asarray([(p.x, p.y) for p in poses], dtype=float)
        ax.plot(ep[:, 0], ep[:, 1], color="black", linestyle="--", linewidth=1.0, zorder=4)
        handles.append(Line2D([], [], color="black", linestyle="--",
                              label="robot path (estimate)"))
    dyn = [(t.position[0], t.position[1]) for f in ordered if f.tracks is not None
           for t in f.tracks.tracks if t.label == "dynamic"]
    if dyn:
        d = np.asarray(dyn, dtype=float)
        ax.plot(d[:, 0], d[:, 1], linestyle="", marker="x", markersize=4, color=DYNAMIC_COLOR,
                markeredgewidth=1.0, zorder=5)
        handles.append(Line2D([], [], linestyle="", marker="x", color=DYNAMIC_COLOR,
                              label=f"fused dynamic track ({len(dyn)} track-samples)"))
    _finish_axes(ax, title, handles)
    return [h.get_label() for h in handles]


def metres_axes(ax: Axes, px_per_m: float | None) -> None:
    """Label `ax` in metres, ``px / px_per_m`` (a bag run, issue #11); px when None."""
    if px_per_m is None:
        return
    from matplotlib.ticker import FuncFormatter

    for axis in (ax.xaxis, ax.yaxis):
        axis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v / px_per_m:g}"))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def sample_title(scenario: str, seq: int, sample_period_s: float) -> str:
    """``fig18 - sample 12, t = 1.2 s``: the scenario and the time of the picture."""
    return f"{scenario} - sample {seq}, t = {seq * sample_period_s:.1f} s"


def plot_sample(path: Path, frame: SampleFrame, scenario: str,
                robot_radius_px: float = DEFAULT_ROBOT_RADIUS_PX,
                sample_period_s: float = 0.1, px_per_m: float | None = None) -> Path:
    """Write :func:`draw_sample`'s picture of `frame` to `path` (PNG); axes in metres
    with `px_per_m`."""
    fig, ax = plt.subplots(figsize=(8.0, 6.0))
    try:
        draw_sample(ax, frame, sample_title(scenario, frame.seq, sample_period_s),
                    robot_radius_px)
        metres_axes(ax, px_per_m)
        fig.tight_layout()
        fig.savefig(path, dpi=110)
    finally:
        plt.close(fig)
    return path


def plot_summary(path: Path, frames: Sequence[SampleFrame], scenario: str,
                 score: Sequence[str] = (), sample_period_s: float = 0.1,
                 px_per_m: float | None = None) -> Path:
    """Write :func:`draw_summary`'s picture of the run to `path` (PNG), with the `score`
    table (:func:`deploy.drawing_parts.score_lines`) beside it."""
    fig, ax = plt.subplots(figsize=(8.0, 6.0))
    try:
        draw_summary(ax, frames, f"{scenario} - whole run, {len(frames)} samples "
                                 f"({len(frames) * sample_period_s:.1f} s)")
        metres_axes(ax, px_per_m)
        draw_score(ax, score)
        fig.tight_layout()
        fig.savefig(path, dpi=110, bbox_inches="tight")  # the score box sits outside the axes
    finally:
        plt.close(fig)
    return path
