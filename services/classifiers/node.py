"""The one generic classifier node: ``python -m services.classifiers.node --method NAME``.

Builds the classifier through the registry (entry points ``dynobs.classifiers``), subscribes
only to the keys its ``inputs`` name, assembles one :class:`~services.types.Observation` per
seq once every needed input of that seq has arrived, and publishes an ``ObjectReport`` on
``perception/{method}/objects`` with the wall time of ``classify`` as ``compute_ms``.

Choices of this adapter:

- An Observation always has a scan and a pose. For a method that does not list ``scan`` the
  scan is empty (zero beams); for one that does not list ``pose`` every pose field is NaN.
  A method reading what it did not declare thus fails loudly (NaN centres are rejected by
  the codec downstream) instead of silently working here and nowhere else.
- A gap in seq (an input lost) resets the classifier before the next sample, as
  :meth:`Classifier.reset` asks for; so does seq 0 after a later seq (a new run).
- An exception in ``classify`` is counted and logged (rate-limited); the sample produces no
  report and the node carries on.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from protocol import Features, Message, PointWindow, Pose, Scan, keys
from services.classifiers import registry
from services.classifiers.base import Classifier
from services.convert import (
    EMPTY_SCAN,
    detections_to_report,
    features_to_segments,
    pose_to_estimate,
    scan_to_data,
)
from services.runtime import (
    Node,
    NodeConfig,
    SeqJoiner,
    add_node_arguments,
    node_config_from_args,
    setup_logging,
)
from services.types import Observation, PoseEstimate

INPUT_KEYS: dict[str, tuple[Callable[[str], str], type[Message]]] = {
    "scan": (keys.scan, Scan),
    "pose": (keys.pose, Pose),
    "points": (keys.points, PointWindow),
    "features": (keys.features, Features),
}
"""Classifier.inputs name -> (key of DESIGN §4, message type); deploy/graph.toml lists the same."""

NO_POSE = PoseEstimate(x=math.nan, y=math.nan, theta_rad=math.nan, v=math.nan, omega_rad=math.nan)


def observation(seq: int, parts: dict[str, Any]) -> Observation:
    """The Observation of sample `seq` from the decoded messages of the needed inputs."""
    scan = scan_to_data(parts["scan"]) if "scan" in parts else EMPTY_SCAN
    pose = pose_to_estimate(parts["pose"]) if "pose" in parts else NO_POSE
    points = parts["points"].points if "points" in parts else np.zeros((0, 4))
    segments = features_to_segments(parts["features"]) if "features" in parts else ()
    return Observation(seq=seq, scan=scan, pose=pose, points=points, segments=segments)


def run(classifier: Classifier, conf: NodeConfig) -> int:
    method = classifier.name
    needed = sorted(classifier.inputs)
    unknown = [n for n in needed if n not in INPUT_KEYS]
    if not needed or unknown:
        raise ValueError(f"classifier {method!r}: inputs {needed} must be a non-empty subset of "
                         f"{sorted(INPUT_KEYS)}")
    settings = {"method": method, "class": f"{type(classifier).__module__}."
                f"{type(classifier).__qualname__}", "inputs": needed,
                "config": getattr(classifier, "config", None)}
    with Node(method, conf, config=settings) as node:
        robot = conf.robot
        part_of: dict[str, str] = {}
        for name in needed:
            key_of, msg_type = INPUT_KEYS[name]
            part_of[key_of(robot)] = name
            node.subscribe(key_of(robot), msg_type)
        out = node.publisher(keys.perception(method, robot))
        node.announce()
        joiner: SeqJoiner[Message] = SeqJoiner(needed)
        last_seq: int | None = None
        resets = 0
        while node.running:
            got = node.receive(timeout_s=0.5)
            if got is None:
                continue
            msg = got.msg
            if msg.seq == 0 and joiner.last_seq is not None:
                joiner = SeqJoiner(needed)
            done = joiner.add(part_of[got.key], msg.seq, msg)
            if done is None:
                continue
            seq, parts = done
            if last_seq is not None and seq != last_seq + 1:
                classifier.reset()
                resets += 1
                node.record_error(f"seq {seq} after {last_seq}: classifier reset", key="gap")
            last_seq = seq
            node.set_status(incomplete=joiner.dropped, resets=resets)
            try:
                obs = observation(seq, parts)
                started = time.perf_counter()
                detections = classifier.classify(obs)
                compute_ms = (time.perf_counter() - started) * 1000.0
                report = detections_to_report(
                    detections, method, robot, seq, time.time(), compute_ms
                )
            except Exception as exc:  # a classifier bug must not take the pipeline down
                node.record_error(f"seq {seq}: {type(exc).__name__}: {exc}", key="classify")
                continue
            out.put(report)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.classifiers.node",
                                     description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--method", required=True,
                        help=f"registered classifier ({', '.join(registry.available())})")
    add_node_arguments(parser)
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    try:
        classifier = registry.create(args.method)
    except ValueError as exc:
        parser.error(str(exc))
    return run(classifier, node_config_from_args(args))


if __name__ == "__main__":
    raise SystemExit(main())
