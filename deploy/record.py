"""``dynobs record``: every message of a robot, byte for byte, into an MCAP file (design §8).

The recorder is a :class:`services.runtime.Node` named ``record`` beside the services (design
§2), in the Node's recorder mode: an unbounded inbox and a raw subscription to
``dynobs/{robot}/**`` (or ``--key``), so Zenoh's callbacks only queue ``(key, payload bytes,
receive time, Zenoh stamp)`` and the main loop writes them into the file. After subscribing it
declares the liveliness token ``alive/record``, so a launcher that waits for the token before
starting the simulator knows nothing is missed (as :mod:`deploy.recorder` does for scoring);
like every node it answers ``admin/record/status`` (counts, inbox depth) and
``admin/record/config``. On SIGINT or SIGTERM (or after ``--duration-s`` / ``--count``) the
subscription is undeclared, what is queued is written, the MCAP summary and footer are written
and the process exits 0: nothing received is lost.

File format (shared with :mod:`deploy.replay` and :mod:`deploy.render`; docs/protocol.md,
"Recordings (MCAP)"):

- The ``mcap`` package's writer, chunk compression NONE (zstd or lz4 would add a dependency),
  profile ``""``, library ``"dynobs <version>"``.
- One MCAP channel per Zenoh key seen, topic = the key (e.g. ``dynobs/r1/sim/scan``),
  message_encoding ``"msgpack"``, schema_id 0: no schema, the schema lives in ``protocol/``
  and each payload's header names its type and version (design §4). Channel metadata
  ``{"robot": ROBOT}``.
- Each message: data = the Zenoh payload exactly as received (so a replay is byte-exact),
  log_time = receive time (``time.time_ns()``), publish_time = the Zenoh sample timestamp in
  ns when the sample has one, else log_time, sequence = a per-channel counter from 0.
- One metadata record ``"dynobs"`` written at the start: ``{"robot": ROBOT, "keyexpr": the
  subscribed key expression, "started_utc": ISO 8601}``.
- Admin and liveliness traffic (``dynobs/{robot}/admin/**``, ``dynobs/{robot}/alive/**``) is
  not recorded: it is the services' control plane, not the run.
- Beside the raw channels, the Foxglove-schema channels of :mod:`deploy.foxglove_channels`
  (``protobuf``: the viewer's scene, ``foxglove.LaserScan``, ``foxglove.FrameTransforms``,
  in metres at ``--px-per-m``), so that Foxglove shows the run from the file; ``--raw-only``
  leaves them out. :func:`read_recording` reads only the ``msgpack`` channels.
- ``--ros2 OUT`` also writes a ROS 2 bag as the messages arrive (:mod:`deploy.ros2_export`).

Choices of this module (docs/design.md is silent on them):

- The inbox is unbounded in samples (``Node(never_drop=True)``), like
  :mod:`deploy.recorder`'s: a recording that silently drops samples would not be the run; a
  run is at most a few thousand samples a minute. Only a 512 MiB byte bound stays
  (``services.inbox.NEVER_DROP_BYTES``, against a hostile publisher): what it refuses is
  counted as ``never_drop_bytes`` and logged.
- A file that cannot be created is a bad command line (exit 2, the path named), found before
  any Zenoh session opens.
- A file without its footer (a recorder killed with SIGKILL, or a crash) is read as far as
  its complete chunks go (:data:`CHUNK_BYTES`), with a warning; the chunk being filled at that
  moment is lost.

Exit status: 0 after a clean stop, 1 when the Zenoh network cannot be reached, 2 for a bad
command line or an unwritable file.
"""

from __future__ import annotations

import argparse
import datetime as dt
import io
import logging
import struct
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Any

from deploy.secure import add_secure_arguments, identity_from
from protocol import keys
from services.runtime import Node, NodeConfig, Received
from transport.config import DEFAULT_ROUTER_ENDPOINT
from transport.session import is_transport_error

logger = logging.getLogger("dynobs.record")

SERVICE = "record"
"""The liveliness token is ``alive/record`` of the recorded robot."""
MESSAGE_ENCODING = "msgpack"
METADATA_NAME = "dynobs"
_MAGIC = b"\x89MCAP0\r\n"
CHUNK_BYTES = 64 * 1024
"""MCAP chunk size. The writer hands the file only whole chunks, and the recorder flushes them
to the OS as they come, so a recorder killed outright (SIGKILL, a crash) loses at most the chunk
it was filling: well under a second of a 10 Hz run (about 100 kB/s on the sonar ring)."""
_CONTROL_PLANE = ("admin", "alive")
"""Third key segment (after ``dynobs/{robot}``) of traffic that is not recorded."""


class RecordingError(ValueError):
    """A recording that cannot be read; the message names the file."""


@dataclass(frozen=True)
class RecordedMessage:
    """One recorded Zenoh sample."""

    key: str
    """The Zenoh key it was published on, e.g. ``dynobs/r1/sim/scan``."""
    payload: bytes
    """The payload exactly as received."""
    log_ns: int
    """When the recorder received it, ns since the Unix epoch."""
    publish_ns: int
    """The Zenoh sample timestamp, ns since the Unix epoch (log_ns if it had none)."""


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("dynobs")
    except PackageNotFoundError:
        return "unknown"


def robot_of_key(key: str) -> str | None:
    """The robot id of a ``dynobs/{robot}/...`` key, else None."""
    parts = key.split("/")
    if len(parts) >= 3 and parts[0] == keys.ROOT:
        return parts[1]
    return None


def is_control_plane(key: str) -> bool:
    """True for ``dynobs/{robot}/admin/**`` and ``dynobs/{robot}/alive/**`` (not recorded)."""
    parts = key.split("/")
    return len(parts) >= 3 and parts[0] == keys.ROOT and parts[2] in _CONTROL_PLANE


class McapLog:
    """An MCAP file being written in the dynobs format (module docstring); no Zenoh here.

    Opening creates the file (``OSError`` if it cannot be) and writes the header and the
    ``dynobs`` metadata record; :meth:`close` writes the last chunk, the summary and the
    footer. A context manager.
    """

    def __init__(self, path: Path, robot: str = keys.DEFAULT_ROBOT,
                 keyexpr: str | None = None, foxglove: Any = None) -> None:
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self.robot = robot
        self.keyexpr = keyexpr if keyexpr is not None else f"{keys.robot_prefix(robot)}/**"
        self.counts: dict[str, int] = {}
        """Messages written per key."""
        self._channels: dict[str, int] = {}
        self._stream: IO[bytes] | None = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        try:
            self._writer = Writer(self._stream, chunk_size=CHUNK_BYTES,
                                  compression=CompressionType.NONE)
            self._writer.start(profile="", library=f"dynobs {_version()}")
            self._writer.add_metadata(METADATA_NAME, {
                "robot": robot,
                "keyexpr": self.keyexpr,
                "started_utc": dt.datetime.now(dt.UTC).isoformat(),
            })
        except BaseException:
            self._stream.close()
            self._stream = None
            raise
        self._foxglove: Any = None
        if foxglove is not None:  # a protocol.units.Units: the Foxglove channels' scale
            from deploy.foxglove_channels import McapFoxglove

            self._foxglove = McapFoxglove(self._writer, foxglove)

    def __enter__(self) -> McapLog:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._stream is None

    def write(self, key: str, payload: bytes, log_ns: int, publish_ns: int) -> None:
        """Append one message on `key`'s channel (registered on first use)."""
        if self._stream is None:
            raise ValueError(f"{self.path}: recording already closed")
        channel = self._channels.get(key)
        if channel is None:
            channel = self._writer.register_channel(
                topic=key, message_encoding=MESSAGE_ENCODING, schema_id=0,
                metadata={"robot": robot_of_key(key) or self.robot},
            )
            self._channels[key] = channel
            self.counts[key] = 0
        self._writer.add_message(channel_id=channel, log_time=int(log_ns), data=bytes(payload),
                                 publish_time=int(publish_ns), sequence=self.counts[key])
        self.counts[key] += 1
        if self._foxglove is not None:
            self._foxglove.write(key, payload, log_ns)

    def flush(self) -> None:
        """Hand what the writer has completed (whole chunks) to the OS (see CHUNK_BYTES)."""
        if self._stream is not None:
            self._stream.flush()

    def close(self) -> None:
        """Finish the file (last chunk, summary, footer) and close it; idempotent."""
        if self._stream is None:
            return
        stream, self._stream = self._stream, None
        try:
            self._writer.finish()
            stream.flush()
        finally:
            stream.close()


def _check_complete(path: Path, stream: IO[bytes]) -> bool:
    """Whether the MCAP file ends with its footer; RecordingError if it is not MCAP at all."""
    stream.seek(0, io.SEEK_END)
    size = stream.tell()
    stream.seek(0)
    head = stream.read(len(_MAGIC))
    if head != _MAGIC:
        raise RecordingError(f"{path}: not an MCAP file")
    stream.seek(max(0, size - len(_MAGIC)))
    complete = size >= 2 * len(_MAGIC) and stream.read(len(_MAGIC)) == _MAGIC
    stream.seek(0)
    return complete


def _salvage(path: Path, stream: IO[bytes]) -> list[RecordedMessage]:
    """The messages of a file cut short, up to the first record that is incomplete or fails
    its CRC (the chunk being filled when the recorder died), in log_time order."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    topics: dict[int, str] = {}
    out: list[RecordedMessage] = []
    try:
        for record in StreamReader(stream, validate_crcs=True).records:
            if isinstance(record, Channel) and record.message_encoding == MESSAGE_ENCODING:
                topics[record.id] = record.topic
            elif isinstance(record, Message) and record.channel_id in topics:
                out.append(RecordedMessage(topics[record.channel_id], bytes(record.data),
                                           int(record.log_time), int(record.publish_time)))
    except Exception:  # noqa: BLE001 - wherever the cut falls, what came before it stands
        pass
    if not out:
        raise RecordingError(f"{path}: truncated MCAP file (no footer, and no complete chunk "
                             "to recover: was the recorder killed before it wrote one?)")
    out.sort(key=lambda m: m.log_ns)
    return out


def read_recording(path: Path) -> Iterator[RecordedMessage]:
    """Every message of the recording at `path`, in log_time order.

    A file without its footer (the recorder was killed before it could finish) is read as far
    as its whole chunks go, with a warning on the ``dynobs.record`` logger saying how many
    messages were recovered. Raises :class:`RecordingError` (naming the file) for a missing,
    unreadable, non-MCAP or corrupt file, or a truncated one with nothing to recover; the
    checks run at the first ``next()``, before any message is yielded.
    """
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    path = Path(path)
    try:
        stream = open(path, "rb")  # noqa: SIM115 - closed when the generator ends
    except OSError as exc:
        raise RecordingError(f"{path}: cannot open: {exc.strerror or exc}") from exc
    with stream:
        try:
            if not _check_complete(path, stream):
                recovered = _salvage(path, stream)
                logger.warning("%s: no footer (the recorder was killed?): recovered %d messages "
                            "from its complete chunks", path, len(recovered))
                yield from recovered
                return
            reader = make_reader(stream, validate_crcs=True)  # a flipped byte is an error
            if reader.get_summary() is None:
                raise RecordingError(f"{path}: MCAP file without a summary")
            for _schema, channel, message in reader.iter_messages(log_time_order=True):
                if channel.message_encoding != MESSAGE_ENCODING:
                    continue  # a Foxglove channel, not a Zenoh payload
                yield RecordedMessage(channel.topic, bytes(message.data), int(message.log_time),
                                      int(message.publish_time))
        except RecordingError:
            raise
        except (McapError, struct.error, EOFError, ValueError, KeyError, OSError) as exc:
            raise RecordingError(f"{path}: corrupt MCAP file: {type(exc).__name__}: "
                                 f"{exc}") from exc


# --- the command -----------------------------------------------------------------------------

def record(path: Path, connect: str, robot: str, keyexpr: str | None = None,
           duration_s: float | None = None, count: int | None = None,
           stop: threading.Event | None = None, handle_signals: bool = True,
           foxglove: Any = None, also: Any = None, secrets: Path | None = None,
           identity: str | None = None) -> dict[str, int]:
    """Record into `path` until `stop` is set, SIGINT/SIGTERM (with `handle_signals`, in the
    main thread), `duration_s` passed or `count` messages were written; returns the messages
    written per key. ``OSError`` if `path` cannot be created, :class:`TransportError` if the
    router cannot be reached (checked first: an existing file is then left alone).
    `foxglove` (a ``Units``) adds the Foxglove channels; `also` (a ``Ros2Bag``) gets every
    message too. `secrets`/`identity`: authenticate as that identity (--secure)."""
    stop = stop if stop is not None else threading.Event()
    expr = keyexpr if keyexpr is not None else f"{keys.robot_prefix(robot)}/**"
    settings = {"file": path, "keyexpr": expr, "duration_s": duration_s, "count": count}
    conf = NodeConfig(robot=robot, connect=(connect,), secrets=secrets, identity=identity)
    node = Node(SERVICE, conf, config=settings,
                handle_signals=handle_signals, never_drop=True)
    with node, McapLog(path, robot, expr, foxglove) as log:
        written = 0

        def write(got: Received[bytes]) -> None:
            nonlocal written
            if is_control_plane(got.key):
                return
            publish_ns = got.stamp_ns if got.stamp_ns is not None else got.received_ns
            log.write(got.key, got.msg, got.received_ns, publish_ns)
            if also is not None:
                also.write(got.key, got.msg, got.received_ns, publish_ns)
            written += 1

        try:
            node.subscribe(expr, raw=True)
            node.announce()
            deadline = None if duration_s is None else time.monotonic() + duration_s
            while node.running and not stop.is_set() and (count is None or written < count):
                timeout = 0.1
                if deadline is not None:
                    timeout = min(timeout, deadline - time.monotonic())
                    if timeout <= 0:
                        break
                got = node.receive(timeout_s=timeout)
                if got is None:
                    continue
                write(got)
                if node.inbox_depth == 0:
                    log.flush()
        finally:
            # Unsubscribe first: after this nothing more is queued, so the drain is whole.
            node.unsubscribe()
            for got in node.drain():
                if count is not None and written >= count:
                    break
                write(got)
        return dict(log.counts)


def summary_lines(path: Path, counts: dict[str, int]) -> list[str]:
    total = sum(counts.values())
    lines = [f"dynobs record: {total} messages on {len(counts)} channels written to {path}"]
    lines += [f"  {key}: {n}" for key, n in sorted(counts.items())]
    return lines


def _check_writable(path: Path) -> str | None:
    """Why `path` cannot be recorded to, or None (nothing is created here)."""
    if path.is_dir():
        return f"{path} is a directory"
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        return f"{path}: directory {parent} does not exist"
    return None


def run_record(args: argparse.Namespace) -> int:
    path = Path(args.file)
    problem = _check_writable(path)
    if problem is None and args.duration_s is not None and not args.duration_s > 0:
        problem = f"--duration-s must be > 0, got {args.duration_s}"
    if problem is None and args.count is not None and args.count < 1:
        problem = f"--count must be >= 1, got {args.count}"
    if problem is None:
        try:
            keys.robot_prefix(args.robot)
        except ValueError as exc:
            problem = f"--robot: {exc}"
    if problem is not None:
        print(f"dynobs record: {problem}", file=sys.stderr)
        return 2
    from deploy.ros2_bag import bag_summary, open_bag
    from protocol.units import Units

    try:
        units = None if args.raw_only else Units(args.px_per_m, args.sample_period_s)
    except ValueError as exc:
        print(f"dynobs record: {exc}", file=sys.stderr)
        return 2
    bag = open_bag(args, args.robot)
    if isinstance(bag, str):
        print(f"dynobs record: --ros2: {bag}", file=sys.stderr)
        return 2
    keyexpr = None
    if args.key is not None:
        keyexpr = keys.full_key(args.key, args.robot)
    ident = identity_from(args, args.robot, "record")  # --secure: exit 2 if unusable
    try:
        counts = record(path, args.connect, args.robot, keyexpr, args.duration_s, args.count,
                        foxglove=units, also=bag,
                        secrets=ident.path if ident is not None else None,
                        identity=ident.name if ident is not None else None)
    except OSError as exc:
        print(f"dynobs record: cannot write {path}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    finally:
        if bag is not None:
            bag.close()
    for line in summary_lines(path, counts) + (bag_summary(bag) if bag is not None else []):
        print(line, file=sys.stderr)
    return 0


def default_file() -> Path:
    return Path(dt.datetime.now().strftime("dynobs-%Y%m%d-%H%M%S.mcap"))


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", nargs="?", type=Path, default=None, metavar="FILE.mcap",
                   help="where to write (default: dynobs-YYYYmmdd-HHMMSS.mcap here)")
    p.add_argument("--robot", default=keys.DEFAULT_ROBOT)
    p.add_argument("--connect", default=DEFAULT_ROUTER_ENDPOINT, metavar="ENDPOINT")
    p.add_argument("--key", default=None, metavar="KEYEXPR",
                   help="record this key expression (absolute or relative to dynobs/{robot}/) "
                        "instead of dynobs/{robot}/**")
    p.add_argument("--duration-s", type=float, default=None, help="stop after S seconds")
    p.add_argument("--raw-only", action="store_true",
                   help="only the raw msgpack channels, no Foxglove-schema channels")
    from deploy.ros2_bag import add_ros2_arguments

    add_ros2_arguments(p)
    p.add_argument("--count", type=int, default=None, help="stop after N messages")
    add_secure_arguments(p)
    p.set_defaults(func=_run_with_default_file)


def _run_with_default_file(args: argparse.Namespace) -> int:
    if args.file is None:
        args.file = default_file()
    return run_record(args)


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("record", help="record a robot's messages into an MCAP file",
                              description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    _add_arguments(p)


def main(argv: list[str] | None = None) -> int:
    """``python -m deploy.record``, as ``dynobs run --record`` starts it."""
    parser = argparse.ArgumentParser(prog="dynobs record", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    _add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except Exception as exc:
        if not is_transport_error(exc):
            raise
        print(f"dynobs record: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
