"""The codec's cost per message type, beside plain ``msgpack`` on the same bytes.

The messages are the pipeline's own: fig27 (the closed loop) run through the cores in one
process, every sample's scan, odometry, ground truth, pose, point window, features, one
report per method and the fused tracks built with the nodes' converters, as the services
publish them. For each type, over every sample's message: ``decode_us`` (this project's
:func:`protocol.decode`: parse and validate into the structs) against ``unpackb_us``
(``msgpack.unpackb`` of the same bytes into plain maps and lists, no validation), and
``encode_us`` against ``packb_us`` (``msgpack.packb`` of that plain map). Each round times
ours and plain msgpack back to back over every message; the figures are medians over the
rounds, the ratios medians of the per-round ratios, so load on the machine (it is shared)
hits both sides alike.
"""

from __future__ import annotations

import dataclasses
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgpack

from deploy.inprocess import avoidance_controller
from protocol import Message, PointWindow, decode, encode
from services.classifiers import registry
from services.convert import (
    detections_to_report,
    estimate_to_pose,
    observation,
    sample_to_odometry,
    sample_to_scan,
    sample_to_scan_data,
    sample_to_truth,
    scenario_start_pose,
    segments_to_features,
    window_points_xy,
)
from services.features.core import extract_features
from services.fusion.core import Fusion
from services.fusion.node import tracks_message
from services.odometry.core import MapBuilder, MapBuilderConfig
from sim.scenario import load_scenario
from sim.simulation import Simulation

SCENE = Path(__file__).resolve().parents[1] / "sim" / "scenarios" / "paper" / "fig27.toml"
ROBOT = "r1"


@dataclass(frozen=True)
class Fig27Run:
    messages: dict[str, list[Message]]
    """Every message the graph publishes, by type."""
    compute_ms: dict[str, float]
    """Per service (``simulator``, ``odometry``, ``features``, each method, ``fusion``,
    ``controller``): the mean CPU time its core takes per sample, in ms."""


def fig27_run(methods: Sequence[str], samples: int = 60, scenario: Path = SCENE,
              pace_s: float = 0.0) -> Fig27Run:
    """The graph's cores on fig27 in one process for `samples` samples, as the nodes run
    them: every message they publish, and each service's compute per sample.

    `pace_s` > 0 sleeps that long before each sample (untimed), as the nodes of a run at
    1 / `pace_s` Hz idle between samples: the same work then costs more CPU time, because the
    caches have gone cold and the core has been idle (docs/decisions/cold-cores-at-10-hz.md).
    It changes no result."""
    scene = dataclasses.replace(load_scenario(scenario), samples=samples)
    sim = Simulation(scene)
    mapper = MapBuilder(MapBuilderConfig(start_pose=scenario_start_pose(scene)))
    classifiers = [registry.create(m) for m in methods]
    fusion = Fusion()
    controller = avoidance_controller(scene)
    out: dict[str, list[Message]] = {}
    spent: dict[str, float] = {}

    def put(msg: Message) -> None:
        out.setdefault(msg.TYPE, []).append(msg)

    def timed(service: str, fn: Callable[..., Any], *args: Any) -> Any:
        # CPU seconds, as /proc/<pid>/stat counts a process's: comparable with the services'.
        t0 = time.process_time()
        result = fn(*args)
        spent[service] = spent.get(service, 0.0) + time.process_time() - t0
        return result

    command = None
    while not sim.done:
        if pace_s > 0:
            time.sleep(pace_s)
        sample = timed("simulator", sim.step, command)
        seq, stamp = int(sample.seq), time.time()
        put(sample_to_scan(sample, ROBOT, stamp))
        put(sample_to_odometry(sample, ROBOT, stamp))
        put(sample_to_truth(sample, ROBOT, stamp))
        scan = sample_to_scan_data(sample)
        pose, window = timed("odometry", mapper.update, seq, sample.d_forward_px,
                             sample.d_theta_rad, scan)
        put(estimate_to_pose(pose, ROBOT, seq, stamp))
        put(PointWindow(robot=ROBOT, seq=seq, stamp=stamp, points=window, window=5))
        segments = timed("features", _features, scan, window, seq)
        put(segments_to_features(segments, ROBOT, seq, stamp))
        values = {"scan": scan, "pose": pose, "points": window, "features": segments}
        found = {}
        for c in classifiers:
            found[c.name] = tuple(timed(c.name, c.classify, observation(seq, c.inputs, values)))
            put(detections_to_report(found[c.name], c.name, ROBOT, seq, stamp, 0.1))
        tracks = timed("fusion", fusion.update, found, pose.omega_rad)
        put(tracks_message(tracks, found, ROBOT, seq, stamp, 0.1))
        command = timed("controller", controller, pose, segments, tracks)
    n = max(1, sim.sample)
    return Fig27Run(out, {k: v * 1000.0 / n for k, v in spent.items()})


def _features(scan: Any, window: Any, seq: int) -> Any:
    """What the feature node computes: this sample's rows of the window, then the edges."""
    return extract_features(scan, window_points_xy(window, seq, len(scan.ranges_px)))


def _paired_us(
    ours: Callable[[Any], Any], ours_items: Sequence[Any],
    plain: Callable[[Any], Any], plain_items: Sequence[Any], rounds: int,
) -> tuple[float, float, float]:
    """Per-message µs of `ours` and `plain`, and their ratio: medians over `rounds` rounds,
    each timing both back to back, so load on the machine hits both alike."""
    a, b, ratio = [], [], []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for item in ours_items:
            ours(item)
        t1 = time.perf_counter()
        for item in plain_items:
            plain(item)
        t2 = time.perf_counter()
        a.append((t1 - t0) / len(ours_items) * 1e6)
        b.append((t2 - t1) / len(plain_items) * 1e6)
        ratio.append((t1 - t0) / (t2 - t1))
    return statistics.median(a), statistics.median(b), statistics.median(ratio)


def codec_section(
    methods: Sequence[str], *, samples: int = 60, rounds: int = 15
) -> dict[str, dict[str, float]]:
    """Per message type: bytes, decode/unpackb and encode/packb in µs, and their ratios."""
    section: dict[str, dict[str, float]] = {}
    for type_name, msgs in sorted(fig27_run(methods, samples).messages.items()):
        payloads = [encode(m) for m in msgs]
        plain = [msgpack.unpackb(b, raw=False) for b in payloads]
        dec, unp, dec_ratio = _paired_us(
            decode, payloads, lambda b: msgpack.unpackb(b, raw=False), payloads, rounds)
        enc, pak, enc_ratio = _paired_us(
            encode, msgs, lambda d: msgpack.packb(d, use_bin_type=True), plain, rounds)
        section[type_name] = {
            "bytes": statistics.median(len(b) for b in payloads),
            "decode_us": dec,
            "unpackb_us": unp,
            "decode_ratio": dec_ratio,
            "encode_us": enc,
            "packb_us": pak,
            "encode_ratio": enc_ratio,
        }
    return section


def cli_section(runs: int = 10) -> dict[str, Any]:
    """``dynobs --help`` (as ``python -m deploy --help``) in a fresh interpreter each time:
    the median and the fastest of `runs` wall-clock times, and a bare ``python -c pass``
    beside it (what any command pays before its first import)."""

    def wall(argv: list[str]) -> list[float]:
        times = []
        for _ in range(runs):
            t0 = time.perf_counter()
            subprocess.run([sys.executable, *argv], check=True, capture_output=True)
            times.append(time.perf_counter() - t0)
        return times

    helps, bare = wall(["-m", "deploy", "--help"]), wall(["-c", "pass"])
    return {"help_s": round(statistics.median(helps), 3), "help_min_s": round(min(helps), 3),
            "python_s": round(statistics.median(bare), 3), "runs": runs}
