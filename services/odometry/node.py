"""Odometry/map builder node: ``sim/odom`` + ``sim/scan`` -> ``map/pose`` + ``map/points``.

Odometry and scan of one sample are paired by ``seq``; :class:`~services.odometry.core.
MapBuilder` integrates the increments from the scenario's start pose (``--scenario``, or
``--start X,Y,DEG``) and projects the scan. Choices of this adapter:

- A sample whose odometry or scan never arrives is dropped (counted as ``unpaired``): the
  pose then misses that increment, which the log says, since integrating a guess would hide
  it.
- seq 0 after a later seq is a new run: the builder is reset to the start pose.
"""

from __future__ import annotations

import argparse
import logging
import math
import time
from collections.abc import Sequence
from pathlib import Path

from protocol import Odometry, PointWindow, Scan, keys
from services.convert import estimate_to_pose, scan_to_data, scenario_start_pose
from services.odometry.core import MapBuilder, MapBuilderConfig
from services.params import add_set_argument, apply_or_exit, override, published
from services.runtime import (
    Node,
    NodeConfig,
    SeqJoiner,
    add_node_arguments,
    node_config_from_args,
    setup_logging,
)

log = logging.getLogger("dynobs.odometry")

SERVICE = "odometry"


def start_pose_of(scenario_path: Path) -> tuple[float, float, float]:
    """x px, y px, theta rad of the scenario's ``[robot] start`` (degrees in the file)."""
    from sim.scenario import load_scenario

    return scenario_start_pose(load_scenario(scenario_path))


def run(config: MapBuilderConfig, conf: NodeConfig) -> int:
    with Node(SERVICE, conf, config=published(config)) as node:
        robot = conf.robot
        node.subscribe(keys.odom(robot), Odometry)
        node.subscribe(keys.scan(robot), Scan)
        pose_out = node.publisher(keys.pose(robot))
        points_out = node.publisher(keys.points(robot))
        builder = MapBuilder(config)
        joiner: SeqJoiner[Odometry | Scan] = SeqJoiner({"odom", "scan"})
        node.watch_source(joiner.announce_restart)
        joiner.start_seq = node.stream_start_seq()  # the window before the first sample
        cpu_spent = 0.0  # this thread's CPU seconds in the map builder (status compute_cpu_s)
        node.add_status(lambda: {"unpaired": joiner.dropped, "seq_inputs": joiner.counts(),
                                 "compute_cpu_s": round(cpu_spent, 6)})
        node.announce()
        while node.running:
            got = node.receive(timeout_s=0.5)
            if got is None:
                continue
            msg = got.msg
            if joiner.starts_new_run(msg.seq):
                log.info("the source announced a new run: back to the start pose")
                builder.reset()
            part = "odom" if isinstance(msg, Odometry) else "scan"
            done = joiner.add(part, msg.seq, msg)
            if done is None:
                continue
            seq, parts = done
            odom, scan = parts["odom"], parts["scan"]
            assert isinstance(odom, Odometry) and isinstance(scan, Scan)
            cpu_started = time.thread_time()
            try:
                pose, window = builder.update(
                    seq, odom.d_forward, odom.d_theta_rad, scan_to_data(scan), odom.d_lateral
                )
            except ValueError as exc:
                node.record_error(f"seq {seq}: {exc}", key="update")
                continue
            finally:
                cpu_spent += time.thread_time() - cpu_started
            stamp = time.time()
            pose_out.put(estimate_to_pose(pose, robot, seq, stamp))
            points_out.put(
                PointWindow(
                    robot=robot, seq=seq, stamp=stamp, points=window,
                    window=config.window_samples,
                )
            )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.odometry.node", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    start = parser.add_mutually_exclusive_group(required=True)
    start.add_argument("--scenario", type=Path, help="scenario file whose start pose to use")
    start.add_argument("--start", metavar="X,Y,DEG", help="start pose: px, px, degrees")
    parser.add_argument("--window-samples", type=int, default=None,
                        help="the same as --set window_samples=N")
    add_node_arguments(parser)
    add_set_argument(parser, "MapBuilderConfig (start_pose: x px, y px, theta rad)")
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    if args.scenario is not None:
        start_pose = start_pose_of(args.scenario)
    else:
        try:
            x, y, deg = (float(v) for v in args.start.split(","))
        except ValueError:
            parser.error(f"--start: expected X,Y,DEG, got {args.start!r}")
        start_pose = (x, y, math.radians(deg))
    aliases = [] if args.window_samples is None else [f"window_samples={args.window_samples}"]
    config = apply_or_exit(parser, override, MapBuilderConfig(start_pose=start_pose),
                           [*aliases, *args.set])
    return run(config, node_config_from_args(args))


if __name__ == "__main__":
    raise SystemExit(main())
