"""``dynobs render FILE.mcap``: PNG pictures of a recorded run (DESIGN §8 "draw").

Per chosen sample one PNG, ``{scenario}-seq{N}.png``, showing what the pipeline saw and
decided at that sample (DESIGN §1 data flow, §4 keys):

- the map builder's point window (``map/points``, the last W samples' world points, older
  ones fainter: the x,y,t window MBA and the CBAs classify, paper §2.2-§2.3);
- the robot: the estimated pose (``map/pose``, solid) and the true pose (``sim/truth``,
  dashed), each a disc of the robot's radius with a heading line;
- the ground-truth obstacles (``sim/truth``): dynamic ones filled red, static ones grey;
- every classifier's detections (``perception/{method}/objects``): one marker shape per
  method, red for ``dynamic``, blue for ``static``;
- fusion's tracks (``perception/fused/tracks``): a ring per track, coloured by label, with
  its velocity drawn as the displacement over :data:`ARROW_SAMPLES` samples.

Axes are world px with equal aspect (DESIGN §3); the title is ``scenario/seq``. Without
``--seq``/``--every`` the last sample is drawn. A summary PNG of the whole run,
``{scenario}-summary.png``, is always written: the true and estimated robot paths, each
obstacle's true path, and every position where fusion reported a dynamic track.

Reading goes through :func:`deploy.record.read_recording` and decoding through the one codec
(:func:`protocol.decode`); the drawing functions (:func:`draw_sample`, :func:`draw_summary`)
take decoded messages only, no MCAP, no Zenoh.

Bad input: a missing, unreadable or non-MCAP file, or a recording without any of the keys
above, is an error naming the file (exit 2). A message that fails to decode (or has the
wrong type for its key) is reported with its key and seq, counted and skipped; a requested
seq that is not in the recording is reported and skipped. Exit 0 when at least one PNG was
written, 2 when none was.

Choices of this module (DESIGN is silent on them):

- Per (key, seq) the first message wins, as in :mod:`deploy.recorder`; later ones are
  counted as duplicates (a restarted service would publish a second one).
- The title's scenario is ``--scenario``, else the ``scenario`` entry of the recording's
  ``dynobs`` metadata record if it has one, else the file's stem: the messages themselves do
  not carry the scenario's name.
- The robot's radius comes from a recorded ``sim/scan`` (its ``sensor_radius``: the ring sits
  on the rim, paper §3) and is 5 px (the paper's robot, DESIGN §3) without one.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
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

from protocol import (  # noqa: E402
    GroundTruth,
    ObjectReport,
    PointWindow,
    Pose,
    ProtocolError,
    Scan,
    Tracks,
    decode,
    keys,
    unpack,
)
from protocol.messages import Message, TruthObject  # noqa: E402

ARROW_SAMPLES = 5.0
"""A track's velocity arrow shows where it would be this many samples later (px/sample
arrows of one sample are too short to see at the scale of a room)."""
DEFAULT_ROBOT_RADIUS_PX = 5.0
"""The paper's robot (DESIGN §3), used when the recording has no ``sim/scan``."""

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


# --- decoded recording -----------------------------------------------------------------------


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


@dataclass
class Collected:
    """A recording's messages for one robot, decoded and gathered per seq."""

    robot: str
    frames: dict[int, SampleFrame] = field(default_factory=dict)
    keys_seen: dict[str, int] = field(default_factory=dict)
    """Messages per drawable key."""
    bad: list[str] = field(default_factory=list)
    """One line per skipped message: key, seq and the codec's reason."""
    duplicates: int = 0
    robot_radius_px: float = DEFAULT_ROBOT_RADIUS_PX

    def frame(self, seq: int) -> SampleFrame:
        f = self.frames.get(seq)
        if f is None:
            f = self.frames[seq] = SampleFrame(seq)
        return f


def _slot(key: str, robot: str) -> tuple[str, type[Message]] | None:
    """What a key is to the renderer: (slot name, expected message type), or None."""
    fixed: dict[str, tuple[str, type[Message]]] = {
        keys.truth(robot): ("truth", GroundTruth),
        keys.pose(robot): ("pose", Pose),
        keys.points(robot): ("points", PointWindow),
        keys.tracks(robot): ("tracks", Tracks),
        keys.scan(robot): ("scan", Scan),
    }
    if key in fixed:
        return fixed[key]
    if key.startswith(keys.robot_prefix(robot) + "/"):
        method = keys.method_from_perception_key(key)
        if method is not None and key == keys.perception(method, robot):
            return (f"report:{method}", ObjectReport)
    return None


def _seq_of(payload: bytes) -> str:
    try:
        seq = unpack(payload).get("seq")
    except ProtocolError:
        return "?"
    return str(seq) if isinstance(seq, int) and not isinstance(seq, bool) else "?"


def collect(messages: Iterable[tuple[str, bytes]], robot: str) -> Collected:
    """Decode the (key, payload) pairs of `robot` that a picture uses; skip and count the rest.

    A payload the codec rejects, or of another type than its key carries (DESIGN §4), is
    listed in ``bad`` with its key and seq and skipped.
    """
    out = Collected(robot)
    seen: set[tuple[str, int]] = set()
    for key, payload in messages:
        slot = _slot(key, robot)
        if slot is None:
            continue
        name, expected = slot
        out.keys_seen[key] = out.keys_seen.get(key, 0) + 1
        try:
            msg = decode(payload, expected)
        except ProtocolError as exc:
            out.bad.append(f"{key} seq {_seq_of(payload)}: {exc}")
            continue
        if name == "scan":
            if msg.sensor_radius > 0:
                out.robot_radius_px = float(msg.sensor_radius)
            continue
        if (key, msg.seq) in seen:
            out.duplicates += 1
            continue
        seen.add((key, msg.seq))
        frame = out.frame(msg.seq)
        if name.startswith("report:"):
            frame.reports[name.removeprefix("report:")] = msg
        else:
            setattr(frame, name, msg)
    return out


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


def draw_sample(ax: Axes, frame: SampleFrame, title: str,
                robot_radius_px: float = DEFAULT_ROBOT_RADIUS_PX) -> list[str]:
    """Draw one seq's picture into `ax`; returns the legend labels (what was drawn).

    Everything is in world px (DESIGN §3); detections keep the method's marker and take the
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
                              label=f"{method} ({len(report.objects)})"))
    if frame.tracks is not None and frame.tracks.tracks:
        for t in frame.tracks.tracks:
            color = label_color(t.label)
            ax.plot(t.position[0], t.position[1], linestyle="", marker="o", markersize=13,
                    markerfacecolor="none", markeredgecolor=color, markeredgewidth=1.6,
                    zorder=7)
            ax.annotate(str(t.id), (t.position[0], t.position[1]), xytext=(6, 6),
                        textcoords="offset points", fontsize=6, color=color, zorder=8)
        pos = np.asarray([t.position for t in frame.tracks.tracks], dtype=float)
        vel = np.asarray([t.velocity for t in frame.tracks.tracks], dtype=float)
        ax.quiver(pos[:, 0], pos[:, 1], ARROW_SAMPLES * vel[:, 0], ARROW_SAMPLES * vel[:, 1],
                  color=[label_color(t.label) for t in frame.tracks.tracks],
                  angles="xy", scale_units="xy", scale=1.0, width=0.004, zorder=8)
        handles.append(Line2D([], [], linestyle="", marker="o", markersize=9,
                              markerfacecolor="none", markeredgecolor="black",
                              label=f"fused track ({len(frame.tracks.tracks)}; arrow = "
                                    f"{ARROW_SAMPLES:g} samples)"))
    if frame.reports or (frame.tracks is not None and frame.tracks.tracks):
        handles.append(Patch(color=DYNAMIC_COLOR, label="dynamic"))
        handles.append(Patch(color=STATIC_COLOR, label="static"))
    _finish_axes(ax, title, handles)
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


def plot_sample(path: Path, frame: SampleFrame, scenario: str,
                robot_radius_px: float = DEFAULT_ROBOT_RADIUS_PX) -> Path:
    """Write :func:`draw_sample`'s picture of `frame` to `path` (PNG)."""
    fig, ax = plt.subplots(figsize=(8.0, 6.0))
    try:
        draw_sample(ax, frame, f"{scenario}/{frame.seq}", robot_radius_px)
        fig.tight_layout()
        fig.savefig(path, dpi=110)
    finally:
        plt.close(fig)
    return path


def plot_summary(path: Path, frames: Sequence[SampleFrame], scenario: str) -> Path:
    """Write :func:`draw_summary`'s picture of the run to `path` (PNG)."""
    fig, ax = plt.subplots(figsize=(8.0, 6.0))
    try:
        draw_summary(ax, frames, f"{scenario}/summary ({len(frames)} samples)")
        fig.tight_layout()
        fig.savefig(path, dpi=110)
    finally:
        plt.close(fig)
    return path


# --- the command -----------------------------------------------------------------------------


def choose_seqs(available: Sequence[int], seqs: Sequence[int] | None, every: int | None
                ) -> tuple[list[int], list[int]]:
    """(seqs to draw, requested seqs not in the recording). Default: the last one."""
    have = sorted(available)
    if not have:
        return [], list(seqs or [])
    chosen: set[int] = set()
    missing = [s for s in (seqs or []) if s not in set(have)]
    chosen.update(s for s in (seqs or []) if s in set(have))
    if every is not None:
        chosen.update(s for s in have if (s - have[0]) % every == 0)
    if seqs is None and every is None:
        chosen.add(have[-1])
    return sorted(chosen), missing


def _metadata_scenario(path: Path) -> str | None:
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as stream:
            for record in make_reader(stream).iter_metadata():
                if record.name == "dynobs" and record.metadata.get("scenario"):
                    return str(record.metadata["scenario"])
    except Exception:  # the title is cosmetic; a broken file is reported by the reader
        return None
    return None


def _safe_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.\-]+", "_", text) or "run"


def _robots_in(keys_seen: Iterable[str]) -> list[str]:
    from deploy.record import robot_of_key

    return sorted({r for k in keys_seen if (r := robot_of_key(k)) is not None})


def render(args: argparse.Namespace) -> int:
    from deploy.record import RecordingError, read_recording

    path = Path(args.file)
    err = sys.stderr
    if args.every is not None and args.every < 1:
        print(f"dynobs render: --every must be >= 1, got {args.every}", file=err)
        return 2
    if not path.exists():
        print(f"dynobs render: {path}: no such file", file=err)
        return 2
    if path.is_dir():
        print(f"dynobs render: {path}: is a directory, not an MCAP file", file=err)
        return 2
    try:
        messages = [(m.key, m.payload) for m in read_recording(path)]
    except RecordingError as exc:
        print(f"dynobs render: {exc}", file=err)
        return 2
    robot = args.robot
    if robot is None:
        robots = _robots_in(k for k, _ in messages)
        if len(robots) > 1:
            print(f"dynobs render: {path}: robots {robots} recorded; choose one with --robot",
                  file=err)
            return 2
        robot = robots[0] if robots else keys.DEFAULT_ROBOT
    try:
        keys.robot_prefix(robot)
    except ValueError as exc:
        print(f"dynobs render: --robot: {exc}", file=err)
        return 2
    got = collect(messages, robot)
    if not got.keys_seen:
        found = sorted({k for k, _ in messages})
        print(f"dynobs render: {path}: no channel to draw for robot {robot!r} (wanted "
              f"{keys.points(robot)}, {keys.pose(robot)}, {keys.truth(robot)}, "
              f"{keys.perception('*', robot)}, {keys.tracks(robot)}); channels in the file: "
              f"{found or 'none'}", file=err)
        return 2
    for line in got.bad[:20]:
        print(f"dynobs render: {path}: skipped {line}", file=err)
    if len(got.bad) > 20:
        print(f"dynobs render: {path}: ... {len(got.bad) - 20} more skipped", file=err)
    absent = [k for k in (keys.points(robot), keys.pose(robot), keys.truth(robot),
                          keys.tracks(robot)) if k not in got.keys_seen]
    if absent:
        print(f"dynobs render: {path}: not recorded, not drawn: {', '.join(absent)}", file=err)
    scenario = args.scenario or _metadata_scenario(path) or path.stem
    out_dir = Path(args.out) if args.out is not None else path.with_name(f"{path.stem}-render")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"dynobs render: cannot create {out_dir}: {exc.strerror or exc}", file=err)
        return 2
    seqs, missing = choose_seqs(list(got.frames), args.seq, args.every)
    for s in missing:
        have = sorted(got.frames)
        span = f"{have[0]}..{have[-1]}" if have else "none"
        print(f"dynobs render: {path}: seq {s} not in the recording (seqs {span}), skipped",
              file=err)
    stem = _safe_name(scenario)
    written: list[Path] = []
    for s in seqs:
        written.append(plot_sample(out_dir / f"{stem}-seq{s:05d}.png", got.frames[s], scenario,
                                   got.robot_radius_px))
    if got.frames:
        written.append(plot_summary(out_dir / f"{stem}-summary.png", list(got.frames.values()),
                                    scenario))
    for p in written:
        print(p)
    tail = f", {len(got.bad)} bad messages skipped" if got.bad else ""
    tail += f", {got.duplicates} duplicates ignored" if got.duplicates else ""
    print(f"dynobs render: {len(written)} PNGs from {sum(got.keys_seen.values())} messages "
          f"of {path}{tail}", file=err)
    return 0 if written else 2


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("render", help="draw a recorded run (MCAP) as PNGs",
                              description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", type=Path, metavar="FILE.mcap")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="where to write the PNGs (default: FILE-render/ beside the file)")
    p.add_argument("--seq", type=int, nargs="+", default=None, metavar="N",
                   help="draw these samples (default: the last one)")
    p.add_argument("--every", type=int, default=None, metavar="K",
                   help="draw every K-th sample, from the first")
    p.add_argument("--robot", default=None,
                   help="the robot to draw (default: the only one recorded)")
    p.add_argument("--scenario", default=None,
                   help="name in the titles (default: from the recording, else the file name)")
    p.set_defaults(func=render)
