"""Feature extractor node: ``map/points`` + ``sim/scan`` -> ``features/objects``.

Per sample, the window rows with ``t == seq`` are put back on their beams as the (B, 2) array
:func:`~services.features.core.extract_features` takes (NaN = no echo), exactly as the
in-process runner does, so both paths give the same segments.

``map/pose`` is not subscribed although design §1 draws it into this box: the core does not
read the pose (the points are already in the world frame), and joining a third key per sample
would only add latency and one more way to drop a sample.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

from protocol import PointWindow, Scan, keys
from services.convert import scan_to_data, segments_to_features, window_points_xy
from services.features.core import FeatureConfig, extract_features
from services.params import add_set_argument, apply_or_exit, override, published
from services.runtime import (
    Node,
    NodeConfig,
    SeqJoiner,
    add_node_arguments,
    node_config_from_args,
    setup_logging,
)

SERVICE = "features"


def run(config: FeatureConfig, conf: NodeConfig) -> int:
    with Node(SERVICE, conf, config=published(config)) as node:
        robot = conf.robot
        node.subscribe(keys.points(robot), PointWindow)
        node.subscribe(keys.scan(robot), Scan)
        out = node.publisher(keys.features(robot))
        joiner: SeqJoiner[PointWindow | Scan] = SeqJoiner({"points", "scan"})
        node.watch_source(joiner.announce_restart)
        joiner.start_seq = node.stream_start_seq()  # the window before the first sample
        cpu_spent = 0.0  # this thread's CPU seconds extracting (status compute_cpu_s)
        node.add_status(lambda: {"unpaired": joiner.dropped, "seq_inputs": joiner.counts(),
                                 "compute_cpu_s": round(cpu_spent, 6)})
        node.announce()
        while node.running:
            got = node.receive(timeout_s=0.5)
            if got is None:
                continue
            msg = got.msg
            done = joiner.add("scan" if isinstance(msg, Scan) else "points", msg.seq, msg)
            if done is None:
                continue
            seq, parts = done
            window, scan_msg = parts["points"], parts["scan"]
            assert isinstance(window, PointWindow) and isinstance(scan_msg, Scan)
            scan = scan_to_data(scan_msg)
            cpu_started = time.thread_time()
            try:
                points_xy = window_points_xy(window.points, seq, scan.ranges_px.shape[0])
                segments = extract_features(scan, points_xy, config)
                cpu_spent += time.thread_time() - cpu_started
                features = segments_to_features(segments, robot, seq, time.time())
            except ValueError as exc:
                node.record_error(f"seq {seq}: {exc}", key="extract")
                continue
            out.put(features)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.features.node", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_node_arguments(parser)
    add_set_argument(parser, "FeatureConfig")
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    config = apply_or_exit(parser, override, FeatureConfig(), args.set)
    return run(config, node_config_from_args(args))


if __name__ == "__main__":
    raise SystemExit(main())
