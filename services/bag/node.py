"""Bag source node: a ROS recording's LaserScans as ``sim/scan`` and ``sim/odom`` (issue #11).

It takes the simulator's place in the service graph, under the simulator's service name
(``alive/simulator``, ``admin/simulator/status`` with ``source: "bag"``), so lockstep, the
launcher, launch files and ``dynobs status`` work unchanged; it publishes no ``sim/truth``.

Per played scan k (:mod:`.source`): ``Odometry`` with the increment from scan k-1 to k and
then the ``Scan`` (px, :mod:`.scan`), both with ``seq = k`` and ``stamp`` = the scan's header
stamp in seconds. Pacing as the simulator's (``services/simulator/node.py``):

- ``lockstep`` (default): after scan k, wait until every key of ``node.awaits`` published seq
  k, then publish k+1, so every scan goes through every service and every run gives the same
  results; a wait beyond ``await_timeout_s`` is counted and logged;
- ``realtime``: scan k at ``start + (stamp_k - stamp_0) / speed``, the recording's own pace.

Unusable input (:class:`.reader.BagError`: the file, the topic and why) exits 2 with the
message and no traceback.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from protocol import Header, Odometry, keys
from services.convert import data_to_scan
from services.params import add_set_argument, apply_or_exit, override_node, published
from services.runtime import (
    Node,
    NodeConfig,
    add_node_arguments,
    node_config_from_args,
    setup_logging,
)

from .motion import ODOM_SOURCES, OdomSource
from .reader import BagError
from .source import BagConfig, BagPlayback, load_bag

log = logging.getLogger("dynobs.bag")

SERVICE = "simulator"
"""The graph slot it fills: the sensor source (see the module docstring)."""


@dataclass(frozen=True)
class BagNodeConfig:
    """How the bag is played; ``--set node.FIELD=VALUE`` (the simulator's run settings)."""

    pacing: Literal["lockstep", "realtime"] = "lockstep"
    awaits: tuple[str, ...] = ()
    """Lockstep: full keys that must publish seq k before scan k+1 is played."""
    await_timeout_s: float = 10.0
    linger: bool = False
    """After the last scan keep the admin queryables until stopped."""
    match_timeout_s: float = 5.0
    """How long to wait for a subscriber on ``sim/scan`` before scan 0."""
    speed: float = 1.0
    """Real time: play this many times faster than recorded."""

    def __post_init__(self) -> None:
        if self.pacing not in ("lockstep", "realtime"):
            raise ValueError(f"pacing: must be lockstep or realtime, got {self.pacing!r}")
        for name in ("await_timeout_s", "speed"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be positive, got {getattr(self, name)}")
        if not self.match_timeout_s >= 0:
            raise ValueError(f"match_timeout_s: must be >= 0, got {self.match_timeout_s}")


def _await(node: Node, seq: int, config: BagNodeConfig, missing: dict[str, int]) -> bool:
    """Lockstep: wait for every awaited key's seq; False (counted, logged) on a timeout."""
    pending = set(config.awaits)
    until = time.monotonic() + config.await_timeout_s
    while pending and node.running:
        got = node.receive(timeout_s=max(0.0, until - time.monotonic()))
        if got is None:
            break
        if got.msg.seq == seq:
            pending.discard(got.key)
    if pending and node.running:
        for key in pending:
            missing[key] = missing.get(key, 0) + 1
        node.record_error(f"lockstep: no answer for seq {seq} within "
                          f"{config.await_timeout_s:g} s on {sorted(pending)}", key="lockstep")
        return False
    return True


def play(playback: BagPlayback, conf: NodeConfig, config: BagNodeConfig) -> int:
    settings = published(None, config, source="bag", **playback.describe())
    with Node(SERVICE, conf, config=settings) as node:
        robot = conf.robot
        scan_out = node.publisher(keys.scan(robot))
        odom_out = node.publisher(keys.odom(robot))
        for key in config.awaits:  # only their seq is read: the header, not the body
            node.subscribe(key, Header)
        node.announce()
        node.set_status(done=False, source="bag", published_samples=0, lockstep_timeouts=0,
                        odometry=playback.odometry, stationary=playback.stationary)
        deadline = time.monotonic() + config.match_timeout_s
        while node.running and not scan_out.matching and time.monotonic() < deadline:
            node.wait(0.02)
        timeouts = 0
        missing: dict[str, int] = {}
        started = time.monotonic()
        t0 = playback.scans[0].stamp_s
        for seq, (bag_scan, (d_forward, d_theta, d_lateral)) in enumerate(
                zip(playback.scans, playback.increments, strict=True)):
            if not node.running:
                break
            if config.pacing == "realtime":
                until = started + (bag_scan.stamp_s - t0) / config.speed
                while node.running and (remaining := until - time.monotonic()) > 0:
                    node.wait(min(remaining, 0.05))
            stamp = bag_scan.stamp_s
            odom_out.put(Odometry(robot=robot, seq=seq, stamp=stamp, d_forward=float(d_forward),
                                  d_theta_rad=float(d_theta), d_lateral=float(d_lateral)))
            scan_out.put(data_to_scan(bag_scan.scan, robot, seq, stamp))
            node.set_status(published_samples=seq + 1)
            if config.pacing == "lockstep" and not _await(node, seq, config, missing):
                timeouts += 1
                node.set_status(lockstep_timeouts=timeouts, lockstep_missing=missing)
        finished = node.running
        node.set_status(done=finished)
        if finished:
            node.announce_done()
        log.info("%s: %d scans published, %d lockstep timeouts", playback.path.name,
                 len(playback.scans), timeouts)
        if config.linger:
            while node.running:
                node.wait(0.5)
    return 0


def parse_scans(text: str) -> tuple[int, int | None]:
    """``START:STOP`` (either may be empty) as (start, stop); ValueError otherwise."""
    start, sep, stop = text.partition(":")
    if not sep:
        raise ValueError(f"--scans: expected START:STOP, got {text!r}")
    return (int(start) if start.strip() else 0, int(stop) if stop.strip() else None)


def add_bag_arguments(parser: argparse.ArgumentParser, *, positional: bool = False) -> None:
    """The options that say what to play out of a bag (``run``, ``replay``, ``eval`` and the
    node share them)."""
    if positional:
        parser.add_argument("bag", type=Path, help="ROS 1 .bag, rosbag2 folder or .mcap")
    else:
        parser.add_argument("--bag", type=Path, default=None, metavar="PATH",
                            help="play a ROS recording (ROS 1 .bag, rosbag2 folder, .mcap) "
                                 "instead of a scenario")
    parser.add_argument("--scan-topic", default=None, metavar="TOPIC",
                        help="the sensor_msgs/LaserScan topic (default: the only one)")
    parser.add_argument("--odom-topic", default=None, metavar="TOPIC",
                        help="a nav_msgs/Odometry topic for the motion")
    parser.add_argument("--odom", choices=ODOM_SOURCES, default="auto",
                        help="where the motion comes from (default auto: --odom-topic, the "
                             "bag's Odometry topic, /tf odom->base_link, else stationary)")
    parser.add_argument("--scan-matching", action="store_true",
                        help="estimate the motion from the scans (= --odom scan-matching)")
    parser.add_argument("--px-per-m", type=float, default=None, metavar="PX",
                        help="px per metre inside (default 20: 1 px = 5 cm)")
    parser.add_argument("--scans", default=None, metavar="START:STOP",
                        help="play only the scans with these indices")


def bag_config_from_args(args: argparse.Namespace, path: Path | None = None) -> BagConfig:
    """The BagConfig of :func:`add_bag_arguments`' options; ValueError for bad values."""
    start, stop = parse_scans(args.scans) if args.scans else (0, None)
    odom: OdomSource = "scan-matching" if args.scan_matching else args.odom
    return BagConfig(
        path=Path(path if path is not None else args.bag), scan_topic=args.scan_topic,
        odom=odom, odom_topic=args.odom_topic,
        px_per_m=args.px_per_m if args.px_per_m is not None else BagConfig.px_per_m,
        start=start, stop=stop,
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.bag.node", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bag_arguments(parser, positional=True)
    parser.add_argument("--realtime", action="store_true",
                        help="pace by the header stamps (= --set node.pacing=realtime)")
    add_node_arguments(parser)
    add_set_argument(parser, "the bag source's settings, node.FIELD of BagNodeConfig")
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    aliases = ["node.pacing=realtime"] if args.realtime else []
    config = apply_or_exit(parser, override_node, BagNodeConfig(), [*aliases, *args.set])
    try:
        playback = load_bag(bag_config_from_args(args))
    except (BagError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return play(playback, node_config_from_args(args), config)


if __name__ == "__main__":
    raise SystemExit(main())
