"""``dynobs replay``: publish a recording (:mod:`deploy.record`) back onto Zenoh (design §8).

``dynobs replay FILE.mcap [--connect ENDPOINT] [--speed X | --fast] [--robot R]`` opens a
Zenoh client and puts each recorded message's bytes, unchanged, on the key it was recorded
on, in log_time order, spaced as they were received divided by ``--speed`` (``--fast``: no
waiting). ``--robot R`` re-roots every ``dynobs/{robot}/...`` key to ``dynobs/R/...``, so a
run of robot r1 can feed a viewer or a service of another robot id. The payloads' own
``robot`` header field is not rewritten: replay is byte-exact by design.

Choices of this module (docs/design.md is silent on them):

- The whole file is checked (magic, footer, summary) before the session opens, so a bad
  file is an error with nothing published.
- Timing follows the recorder's receive times (log_time), not the publishers' stamps: that
  is what a subscriber beside the recorder saw.
- Each put is reliable and blocking (Zenoh's default congestion control for puts would drop
  under load; a replay that loses samples is not the recording).

Exit status: 0 after the last message, 1 when the Zenoh network cannot be reached, 2 for a
missing or non-MCAP file, one truncated before its first complete chunk, or a bad option, 130
after Ctrl-C. A file cut later (the recorder was killed) is replayed as far as it goes.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from deploy.record import RecordedMessage, RecordingError, read_recording
from protocol import keys
from transport.config import DEFAULT_ROUTER_ENDPOINT
from transport.session import client_session


def reroot(key: str, robot: str | None) -> str:
    """`key` under ``dynobs/{robot}/`` instead of its own robot; other keys unchanged."""
    if robot is None:
        return key
    parts = key.split("/")
    if len(parts) >= 2 and parts[0] == keys.ROOT:
        return "/".join([keys.robot_prefix(robot), *parts[2:]])
    return key


def schedule(
    messages: Iterable[RecordedMessage],
    publish: Callable[[str, bytes], None],
    speed: float | None,
    robot: str | None = None,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> dict[str, int]:
    """Publish `messages` (in log_time order) with their recorded spacing divided by `speed`
    (None: as fast as possible); returns how many went out per published key."""
    counts: dict[str, int] = {}
    first_ns: int | None = None
    start = clock()
    for msg in messages:
        if speed is not None:
            if first_ns is None:
                first_ns = msg.log_ns
            due = start + (msg.log_ns - first_ns) / 1e9 / speed
            wait = due - clock()
            if wait > 0:
                sleep(wait)
        key = reroot(msg.key, robot)
        publish(key, msg.payload)
        counts[key] = counts.get(key, 0) + 1
    return counts


def check_file(path: Path) -> int:
    """Read the whole recording once; its message count (RecordingError if it is bad)."""
    return sum(1 for _ in read_recording(path))


def replay_bag(args: argparse.Namespace) -> int:
    """``dynobs replay --bag PATH``: the recording's scans and odometry onto Zenoh, as the
    bag source of ``dynobs run --bag`` publishes them (issue #11): at the recorded pace
    times ``--speed``, or with ``--fast`` as fast as they go. Exit 2 for unusable input."""
    from services.bag.node import BagNodeConfig, bag_config_from_args, play
    from services.bag.reader import BagError
    from services.bag.source import load_bag
    from services.runtime import NodeConfig

    try:
        playback = load_bag(bag_config_from_args(args))
        config = BagNodeConfig(pacing="lockstep" if args.fast else "realtime",
                               speed=args.speed if args.speed > 0 else 1.0, match_timeout_s=1.0)
        conf = NodeConfig(robot=args.robot or keys.DEFAULT_ROBOT, connect=(args.connect,))
    except (BagError, ValueError) as exc:
        print(f"dynobs replay: {exc}", file=sys.stderr)
        return 2
    code = play(playback, conf, config)
    print(f"dynobs replay: {len(playback.scans)} scans of {playback.topic} from "
          f"{playback.path} published", file=sys.stderr)
    return code


def run_replay(args: argparse.Namespace) -> int:
    if getattr(args, "bag", None) is not None:
        return replay_bag(args)
    if args.file is None:
        print("dynobs replay: give FILE.mcap or --bag PATH", file=sys.stderr)
        return 2
    path = Path(args.file)
    speed: float | None = None if args.fast else args.speed
    if speed is not None and not speed > 0:
        print(f"dynobs replay: --speed must be > 0, got {speed}", file=sys.stderr)
        return 2
    if args.robot is not None:
        try:
            keys.robot_prefix(args.robot)
        except ValueError as exc:
            print(f"dynobs replay: --robot: {exc}", file=sys.stderr)
            return 2
    try:
        total = check_file(path)
    except RecordingError as exc:
        print(f"dynobs replay: {exc}", file=sys.stderr)
        return 2
    import zenoh


    session = client_session(args.connect)
    publishers: dict[str, Any] = {}

    def publish(key: str, payload: bytes) -> None:
        pub = publishers.get(key)
        if pub is None:
            pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
            publishers[key] = pub
        pub.put(payload)

    try:
        counts = schedule(read_recording(path), publish, speed, args.robot)
    except KeyboardInterrupt:
        print("dynobs replay: interrupted", file=sys.stderr)
        return 130
    except RecordingError as exc:  # the file changed under us
        print(f"dynobs replay: {exc}", file=sys.stderr)
        return 2
    finally:
        for pub in publishers.values():
            pub.undeclare()
        session.close()
    print(f"dynobs replay: {sum(counts.values())} of {total} messages from {path} published "
          f"on {len(counts)} keys", file=sys.stderr)
    return 0


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("replay", help="publish an MCAP recording back onto Zenoh",
                              description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", type=Path, metavar="FILE.mcap", nargs="?", default=None)
    p.add_argument("--connect", default=DEFAULT_ROUTER_ENDPOINT, metavar="ENDPOINT")
    from services.bag.node import add_bag_arguments

    add_bag_arguments(p)  # --bag PATH: a ROS recording's scans instead of an MCAP (issue #11)
    pace = p.add_mutually_exclusive_group()
    pace.add_argument("--speed", type=float, default=1.0, metavar="X",
                      help="replay X times as fast as recorded (default 1)")
    pace.add_argument("--fast", action="store_true", help="no waiting between messages")
    p.add_argument("--robot", default=None,
                   help="publish under dynobs/R/ instead of the recorded robot")
    p.set_defaults(func=run_replay)
