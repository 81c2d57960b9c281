"""``dynobs render FILE.mcap``: PNG pictures of a recorded run (design §8 "draw").

Per chosen sample one PNG, ``{scenario}-seq{N}.png``, showing what the pipeline saw and
decided at that sample (design §1 data flow, §4 keys):

- the map builder's point window (``map/points``, the last W samples' world points, older
  ones fainter: the x,y,t window MBA and the CBAs classify, paper §2.2-§2.3);
- the robot: the estimated pose (``map/pose``, solid) and the true pose (``sim/truth``,
  dashed), each a disc of the robot's radius with a heading line;
- the ground-truth obstacles (``sim/truth``): dynamic ones filled red, static ones grey;
- every classifier's detections (``perception/{method}/objects``): one marker shape per
  method, red for ``dynamic``, blue for ``static``;
- fusion's tracks (``perception/fused/tracks``): a ring per track, coloured by label, with
  its velocity drawn as the displacement over :data:`ARROW_SAMPLES` samples for a dynamic
  track only (a static one's filtered velocity is noise the decision denies);
- the sensor (``sim/scan``): each beam with an echo as its cone (a sonar) or ray (a laser)
  from its sensor on the rim to the echo (:mod:`deploy.drawing_parts`).

Axes are world px with equal aspect (design §3), centred on the robot (its estimate, else its
true pose) and spanning its sensor's reach: the framing follows the robot. The title says the
scenario, the sample and its time (``--sample-period-s``, default 0.1 s); the legend says what
each method's marker is. Without ``--seq``/``--every`` the last sample is drawn. A summary PNG
of the whole run, ``{scenario}-summary.png``, is always written: the true and estimated robot
paths, each obstacle's true path, every position where fusion reported a dynamic track, and
the design §7 score of every method and ``fused`` against the recorded ground truth.

Reading goes through :func:`deploy.record.read_recording` and decoding through the one codec
(:func:`protocol.decode`); the drawing functions (:func:`draw_sample`, :func:`draw_summary`)
take decoded messages only, no MCAP, no Zenoh.

Bad input: a missing, unreadable or non-MCAP file, or a recording without any of the keys
above, is an error naming the file (exit 2). A message that fails to decode (or has the
wrong type for its key) is reported with its key and seq, counted and skipped; a requested
seq that is not in the recording is reported and skipped. Exit 0 when at least one PNG was
written, 2 when none was.

Choices of this module (docs/design.md is silent on them):

- Per (key, seq) the first message wins, as in :mod:`deploy.recorder`; later ones are
  counted as duplicates (a restarted service would publish a second one).
- The title's scenario is ``--scenario``, else the ``scenario`` entry of the recording's
  ``dynobs`` metadata record if it has one, else the file's stem: the messages themselves do
  not carry the scenario's name.
- The robot's radius comes from a recorded ``sim/scan`` (its ``sensor_radius``: the ring sits
  on the rim, paper §3) and is 5 px (the paper's robot, design §3) without one.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from deploy.drawing import (
    DEFAULT_ROBOT_RADIUS_PX,
    SampleFrame,
    plot_sample,
    plot_summary,
)
from protocol import (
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
from protocol.messages import Message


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

    A payload the codec rejects, or of another type than its key carries (design §4), is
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
        if name == "scan" and msg.sensor_radius > 0:
            out.robot_radius_px = float(msg.sensor_radius)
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


def score_of(got: Collected, scenario: str) -> list[str]:
    """The design §7 score of the recorded run (every method, then ``fused``), as the
    summary's table; empty without ground truth."""
    from deploy.drawing import method_order
    from deploy.drawing_parts import score_lines
    from deploy.recorder import RunAccumulator
    from deploy.results import FUSED

    frames = [f for f in got.frames.values() if f.truth is not None]
    if not frames:
        return []
    methods = method_order({m for f in got.frames.values() for m in f.reports})
    fused = any(f.tracks is not None for f in got.frames.values())
    acc = RunAccumulator(scenario, max(got.frames) + 1,
                         (*methods, *([FUSED] if fused else [])), got.robot_radius_px)
    for f in got.frames.values():
        if f.truth is not None:
            acc.add_truth(f.truth)
        for method, report in f.reports.items():
            acc.add_report(method, report)
        if f.tracks is not None:
            acc.add_tracks(f.tracks)
    result = acc.result()
    scores = {m: s.overall.as_dict() for m, s in result.score().items()}
    return score_lines(scores, result.collisions, result.min_clearance_px)


def _safe_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.\-]+", "_", text) or "run"


def _robots_in(keys_seen: Iterable[str]) -> list[str]:
    from deploy.record import robot_of_key

    return sorted({r for k in keys_seen if (r := robot_of_key(k)) is not None})


def _bad_numbers(args: argparse.Namespace) -> str | None:
    if args.every is not None and args.every < 1:
        return f"--every must be >= 1, got {args.every}"
    if not 0 < args.sample_period_s < float("inf"):
        return f"--sample-period-s must be > 0, got {args.sample_period_s}"
    return None


def _load(args: argparse.Namespace) -> tuple[list[tuple[str, bytes]], str] | None:
    """The recording's (key, payload) messages and the robot to draw; None (after saying
    why on stderr) when the arguments, the file or the robot are not usable."""
    from deploy.record import RecordingError, read_recording

    path = Path(args.file)
    err = sys.stderr
    problem = _bad_numbers(args)
    if problem is not None:
        print(f"dynobs render: {problem}", file=err)
        return None
    if not path.exists():
        print(f"dynobs render: {path}: no such file", file=err)
        return None
    if path.is_dir():
        print(f"dynobs render: {path}: is a directory, not an MCAP file", file=err)
        return None
    try:
        messages = [(m.key, m.payload) for m in read_recording(path)]
    except RecordingError as exc:
        print(f"dynobs render: {exc}", file=err)
        return None
    robot = args.robot
    if robot is None:
        robots = _robots_in(k for k, _ in messages)
        if len(robots) > 1:
            print(f"dynobs render: {path}: robots {robots} recorded; choose one with --robot",
                  file=err)
            return None
        robot = robots[0] if robots else keys.DEFAULT_ROBOT
    try:
        keys.robot_prefix(robot)
    except ValueError as exc:
        print(f"dynobs render: --robot: {exc}", file=err)
        return None
    return messages, robot


def _say_skipped(path: Path, got: Collected, robot: str) -> None:
    """Tell stderr which messages were skipped and which channels were not recorded."""
    err = sys.stderr
    for line in got.bad[:20]:
        print(f"dynobs render: {path}: skipped {line}", file=err)
    if len(got.bad) > 20:
        print(f"dynobs render: {path}: ... {len(got.bad) - 20} more skipped", file=err)
    absent = [k for k in (keys.points(robot), keys.pose(robot), keys.truth(robot),
                          keys.tracks(robot)) if k not in got.keys_seen]
    if absent:
        print(f"dynobs render: {path}: not recorded, not drawn: {', '.join(absent)}", file=err)


def render(args: argparse.Namespace) -> int:
    loaded = _load(args)
    if loaded is None:
        return 2
    messages, robot = loaded
    path = Path(args.file)
    err = sys.stderr
    got = collect(messages, robot)
    if not got.keys_seen:
        found = sorted({k for k, _ in messages})
        print(f"dynobs render: {path}: no channel to draw for robot {robot!r} (wanted "
              f"{keys.points(robot)}, {keys.pose(robot)}, {keys.truth(robot)}, "
              f"{keys.perception('*', robot)}, {keys.tracks(robot)}); channels in the file: "
              f"{found or 'none'}", file=err)
        return 2
    _say_skipped(path, got, robot)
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
    # A run without ground truth is a bag run (issue #11): axes in metres.
    px_per_m = args.px_per_m or (None if keys.truth(robot) in got.keys_seen else 20.0)
    written: list[Path] = []
    for s in seqs:
        written.append(plot_sample(out_dir / f"{stem}-seq{s:05d}.png", got.frames[s], scenario,
                                   got.robot_radius_px, args.sample_period_s, px_per_m))
    if got.frames:
        written.append(plot_summary(out_dir / f"{stem}-summary.png", list(got.frames.values()),
                                    scenario, score_of(got, scenario), args.sample_period_s,
                                    px_per_m))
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
    p.add_argument("--sample-period-s", type=float, default=0.1, metavar="S",
                   help="seconds per sample, for the time in the titles (default 0.1)")
    p.add_argument("--px-per-m", type=float, default=None, metavar="PX",
                   help="axes in metres at this scale (default: 20 for a run without ground "
                        "truth, a bag run; px otherwise)")
    p.set_defaults(func=render)
