"""What every service node shares (design §2): session config, liveliness token, admin
queryables, signal handling, decode-and-count subscriptions, encoding publishers.

A node is a loop over one inbox::

    with Node("features", conf, config=feature_config) as node:
        node.subscribe(keys.points(conf.robot), PointWindow)
        out = node.publisher(keys.features(conf.robot))
        while node.running:
            got = node.receive(timeout_s=0.2)
            ...

Zenoh delivers samples on its own threads; the subscription callbacks only copy the payload
(with the key, the receive time and the Zenoh timestamp) into a bounded queue (never decode,
never block), and :meth:`Node.receive` decodes in the node's thread. A payload the codec
rejects is counted per key, logged at most once per second per key, and skipped: a bad
publisher cannot kill a consumer (design §5).

Overload is visible (design §10, :mod:`services.inbox`): the inbox is bounded in samples
(``NodeConfig.inbox_size``) and in payload bytes (``inbox_bytes``); when full it drops the
OLDEST sample, and an input that waited over ``max_lag_s`` while a newer one of its key
waits behind it is dropped as ``behind`` (the stage fell behind in real time; never in
lockstep). Every drop is counted per key and reason (``dropped_by``) and logged
rate-limited; what is still unread when the node closes is counted as ``shutdown`` and
logged. Status shows the inbox depth and bytes (now and peak), the drops per reason, and
the input-to-output latency p50/p99 of the last seconds (:class:`services.inbox.
LatencyWindow`; decision: docs/decisions/inbox-overload.md).

The recorders' inbox mode: ``Node(..., never_drop=True)`` makes the inbox unbounded in
samples and never drops as ``behind`` (a recording that silently lost a sample would not be
the run; the callback still blocks nothing); only a far larger byte bound
(:data:`services.inbox.NEVER_DROP_BYTES`) stays, against a hostile publisher, and a sample
refused by it is counted (``never_drop_bytes``) and logged, never silent. Its depth is
counted in status, and ``subscribe(key, raw=True)`` hands over the
payload bytes as received instead of decoding them. At the end, :meth:`Node.unsubscribe`
then :meth:`Node.drain` read everything that arrived, even after a stop::

    with Node("record", conf, never_drop=True) as node:
        node.subscribe(f"{keys.robot_prefix(robot)}/**", raw=True)
        node.announce()
        while node.running:
            got = node.receive(timeout_s=0.1)  # got.msg: bytes, got.stamp_ns: Zenoh stamp
            ...
        node.unsubscribe()
        for got in node.drain():
            ...
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import logging
import math
import os
import signal
import threading
import time
from collections.abc import Callable, Collection, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType, TracebackType
from typing import Any, Generic, NamedTuple, TypeVar

import numpy as np
import zenoh

from protocol import Message, ProtocolError, decode, encode, keys
from services import parent_death, run_guard
from services.inbox import (
    DROP_REASONS,
    INBOX_BYTES,
    INBOX_SAMPLES,
    MAX_LAG_S,
    NEVER_DROP_BYTES,
    Inbox,
    LatencyWindow,
)
from services.memory import return_freed_memory
from transport.auth import load_identity
from transport.config import DEFAULT_LEASE_MS, DEFAULT_ROUTER_ENDPOINT, Mode, profile
from transport.session import open_session

log = logging.getLogger("dynobs.runtime")

T = TypeVar("T")


@dataclass(frozen=True)
class NodeConfig:
    """How a node joins the Zenoh network (design §4: everything under ``dynobs/{robot}``)."""

    robot: str = keys.DEFAULT_ROBOT
    """Robot id; several robots share one network by id."""
    mode: Mode = "client"
    """Zenoh session mode; services are clients of the launcher's router by default."""
    connect: tuple[str, ...] = (DEFAULT_ROUTER_ENDPOINT,)
    """Endpoints to connect to (the router)."""
    listen: tuple[str, ...] = ()
    """Endpoints to listen on (router/peer modes)."""
    lease_ms: int = DEFAULT_LEASE_MS
    """Transport lease; a dead process is noticed after about this long."""
    inbox_size: int = INBOX_SAMPLES
    """Samples buffered between Zenoh's threads and the node loop; beyond, the oldest is
    dropped and counted (``inbox_samples``)."""
    inbox_bytes: int = INBOX_BYTES
    """Payload bytes buffered at most; beyond, the oldest is dropped (``inbox_bytes``)."""
    max_lag_s: float = MAX_LAG_S
    """An input superseded by a newer one of its key is dropped (``behind``) once it has
    waited this long (services.inbox)."""
    secrets: Path | None = None
    """``--secure``: a secrets directory or one identity file (transport.auth); the session
    authenticates as :attr:`identity`. None: an unsecured session (docs/security.md)."""
    identity: str | None = None
    """The identity's name under `secrets`; None = the node's service name."""

    def __post_init__(self) -> None:
        keys.robot_prefix(self.robot)  # raises ValueError naming the robot id
        if self.mode not in ("client", "peer", "router"):
            raise ValueError(f"mode: must be client, peer or router, got {self.mode!r}")
        if self.mode == "client" and not self.connect:
            raise ValueError("connect: a client needs at least one endpoint")
        if self.lease_ms <= 0:
            raise ValueError(f"lease_ms: must be positive, got {self.lease_ms}")
        if self.inbox_size <= 0:
            raise ValueError(f"inbox_size: must be positive, got {self.inbox_size}")
        if self.inbox_bytes <= 0:
            raise ValueError(f"inbox_bytes: must be positive, got {self.inbox_bytes}")
        if not (math.isfinite(self.max_lag_s) and self.max_lag_s > 0):
            raise ValueError(f"max_lag_s: must be positive, got {self.max_lag_s}")

    def zenoh_fragments(self, service: str | None = None) -> dict[str, Any]:
        """The session's fragments; under `secrets`, with the credentials of
        :attr:`identity` (default `service`) of :attr:`robot` (SecretsError if missing)."""
        frag = profile(self.mode, self.connect, self.listen, self.lease_ms)
        if self.secrets is not None:
            name = self.identity or service
            frag.update(load_identity(self.secrets, self.robot, name).client_fragments())
        return frag


def add_node_arguments(parser: argparse.ArgumentParser) -> None:
    """The command-line options every node takes (``--connect``, ``--robot``, ...)."""
    parser.add_argument(
        "--connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help=f"Zenoh endpoint to connect to (repeatable; default {DEFAULT_ROUTER_ENDPOINT})",
    )
    parser.add_argument("--listen", action="append", default=None, metavar="ENDPOINT")
    parser.add_argument("--mode", choices=("client", "peer", "router"), default="client")
    parser.add_argument("--robot", default=keys.DEFAULT_ROBOT, help="robot id (default r1)")
    parser.add_argument("--lease-ms", type=int, default=DEFAULT_LEASE_MS)
    parser.add_argument("--log-level", default="INFO")
    parser.add_argument("--secure", type=_existing_path, default=None, metavar="DIR",
                        help="authenticate with an identity of this secrets directory (or "
                             "this identity file); docs/security.md")
    parser.add_argument("--identity", default=None, metavar="NAME",
                        help="with --secure: the identity's name (default: the service's)")


def _existing_path(text: str) -> Path:
    path = Path(text).expanduser()
    if not path.exists():
        raise argparse.ArgumentTypeError(f"no secrets directory or identity file {path} "
                                         "(dynobs secrets init DIR makes one)")
    return path


def node_config_from_args(args: argparse.Namespace) -> NodeConfig:
    connect = tuple(args.connect) if args.connect else ()
    if not connect and args.mode == "client":
        connect = (DEFAULT_ROUTER_ENDPOINT,)
    return NodeConfig(
        robot=args.robot,
        mode=args.mode,
        connect=connect,
        listen=tuple(args.listen or ()),
        lease_ms=args.lease_ms,
        secrets=getattr(args, "secure", None),
        identity=getattr(args, "identity", None),
    )


def setup_logging(level: str = "INFO") -> None:
    """One line per record on stderr; the launcher prefixes it with the service name."""
    logging.basicConfig(
        level=getattr(logging, level.upper(), logging.INFO),
        format="%(levelname)s %(name)s: %(message)s",
    )


# ---------------------------------------------------------------------------- JSON helpers


def to_jsonable(value: Any) -> Any:
    """Plain JSON types for a config dataclass, numpy values, paths; non-finite floats as text
    (strict JSON has no inf/NaN and a `jq` on the other end should not choke)."""
    # Fast path for the exact builtin types a status reply is made of (same output as the
    # general chain below, which tests dataclass/Mapping/ndarray first: an ABC isinstance per
    # leaf made every status reply cost ~0.3 ms of a node's CPU, docs/decisions/perf-lockstep.md).
    kind = type(value)
    if kind is str or kind is int or kind is bool or value is None:
        return value
    if kind is float:
        return value if math.isfinite(value) else str(value)
    if kind is dict:
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if kind is list or kind is tuple:
        return [to_jsonable(v) for v in value]
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, list | tuple | set | frozenset):
        items = sorted(value, key=str) if isinstance(value, set | frozenset) else value
        return [to_jsonable(v) for v in items]
    if isinstance(value, np.generic):
        return to_jsonable(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, Path):
        return str(value)
    if value is None or isinstance(value, bool | int | float | str):
        return value
    return repr(value)


# ---------------------------------------------------------------------------- pieces


class RateLimitedLog:
    """Log the first occurrence per key, then at most once per `interval_s` with a count."""

    def __init__(self, logger: logging.Logger, interval_s: float = 1.0) -> None:
        self._logger = logger
        self._interval_s = interval_s
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def warning(self, key: str, message: str) -> bool:
        """Log `message` unless `key` logged less than `interval_s` ago; True if logged."""
        now = time.monotonic()
        last = self._last.get(key)
        if last is not None and now - last < self._interval_s:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
            return False
        skipped = self._suppressed.pop(key, 0)
        suffix = f" ({skipped} similar suppressed)" if skipped else ""
        self._logger.warning("%s%s", message, suffix)
        self._last[key] = now
        return True


SEQ_WINDOW = 1000
"""How far ahead of the last accepted seq a sample may be (docs/decisions/seq-window.md): a
seq beyond ``last + SEQ_WINDOW`` is rejected and counted (``ahead``), never adopted."""

STAMP_SKEW_S = 300.0
"""A message whose ``stamp`` is this far (s) from its receive time is counted per key
(``far_stamps``) and kept: the cores order by seq, never by stamp (a bag's stamps are old)."""

KEY_ROBOT_MEMO = 1024
"""Concrete keys whose robot id a node remembers (more are parsed each time)."""

SOURCE_SERVICE = "simulator"
"""The service whose liveliness token announces a new run (:meth:`Node.watch_source`)."""


class SeqJoiner(Generic[T]):
    """Collect the parts of one sample that arrive on different keys, by ``seq``.

    :meth:`add` returns ``(seq, parts)`` once every needed part of `seq` is there. Cores want
    samples in order, so when `seq` completes every older incomplete sample is dropped (it
    can never be used any more) and counted in :attr:`dropped` (and per missing part in
    :attr:`lost`). At most `max_pending` samples wait; beyond that the oldest is dropped, so
    a key that went silent cannot grow memory. A part at or below the last completed seq is
    late (:attr:`late`, per part); a part more than `window` beyond it is rejected
    (:attr:`ahead`, per part) and never adopted: one hostile seq cannot stop the stream.
    A seq between two completed ones of which no part ever arrived is counted in
    :attr:`skipped`: the stream's gap as this stage saw it (an upstream stage dropped that
    sample, or it was lost on the wire), so a stage that answers fewer samples because its
    input did shows why.

    A new run (the source restarted) is never inferred from seq 0 alone: it must be
    announced (:meth:`announce_restart`, e.g. by the source's liveliness token coming back,
    :meth:`Node.watch_source`). After an announcement the next part with seq 0, or beyond
    the window, starts the new run: what was pending is discarded, not counted as dropped,
    and :attr:`restarts` goes up. An unannounced seq 0 is just late.

    Before the first completed sample the window is measured from :attr:`start_seq`, the
    stream's position when this stage joined (:meth:`Node.stream_start_seq`: the source's
    next seq, or 0 before the source has published): a far-ahead seq is rejected then too,
    never adopted as the stream's start (docs/decisions/seq-window.md).
    """

    def __init__(self, needed: Collection[str], max_pending: int = 64,
                 window: int = SEQ_WINDOW, start_seq: int = 0) -> None:
        if not needed:
            raise ValueError("needed: at least one part is required")
        if max_pending <= 0:
            raise ValueError(f"max_pending: must be positive, got {max_pending}")
        if window <= 0:
            raise ValueError(f"window: must be positive, got {window}")
        self.needed = frozenset(needed)
        self.max_pending = max_pending
        self.window = window
        self.dropped = 0
        self.restarts = 0
        self.skipped = 0
        self.last_seq: int | None = None
        self.start_seq = start_seq
        """Where the window starts while no sample is complete yet (the class doc)."""
        self.late: dict[str, int] = dict.fromkeys(sorted(self.needed), 0)
        self.lost: dict[str, int] = dict.fromkeys(sorted(self.needed), 0)
        self.ahead: dict[str, int] = dict.fromkeys(sorted(self.needed), 0)
        self._announced = False
        self._pending: dict[int, dict[str, T]] = {}
        self._discarded: list[int] = []
        """Seqs discarded beyond the last completed one (counted as dropped, not skipped)."""

    def announce_restart(self) -> None:
        """The source announced a new run (safe from any thread: one flag)."""
        self._announced = True

    def starts_new_run(self, seq: int) -> bool:
        """Whether a part with `seq` would start a new run (see the class doc)."""
        if not self._announced or self.last_seq is None:
            return False
        return seq == 0 or seq > self.last_seq + self.window

    def _discard(self, seq: int) -> None:
        parts = self._pending.pop(seq)
        self.dropped += 1
        self._discarded.append(seq)
        for missing in self.needed - parts.keys():
            self.lost[missing] += 1

    def add(self, part: str, seq: int, value: T) -> tuple[int, dict[str, T]] | None:
        if part not in self.needed:
            raise ValueError(f"part {part!r} is not one of {sorted(self.needed)}")
        if self.starts_new_run(seq):
            self._pending.clear()
            self._discarded = []
            self.last_seq = None
            self.start_seq = seq  # the announced new run starts here
            self._announced = False
            self.restarts += 1
        if self.last_seq is not None and seq <= self.last_seq:
            # Older than what the core already processed: too late to be used.
            self.dropped += 1
            self.late[part] += 1
            return None
        if seq > self.window_end:
            self.ahead[part] += 1
            return None
        parts = self._pending.setdefault(seq, {})
        parts[part] = value
        if parts.keys() < self.needed:
            while len(self._pending) > self.max_pending:
                self._discard(min(self._pending))
            return None
        del self._pending[seq]
        for old in [s for s in self._pending if s < seq]:
            self._discard(old)
        if self.last_seq is not None:
            seen = sum(1 for s in self._discarded if s < seq)
            self.skipped += seq - self.last_seq - 1 - seen
        self._discarded = [s for s in self._discarded if s > seq]
        if self.last_seq is None:
            self._announced = False  # announced before any sample: nothing to reset
        self.last_seq = seq
        return seq, parts

    @property
    def window_end(self) -> int:
        """The highest seq taken now: ``window`` beyond the last completed seq, or beyond
        :attr:`start_seq` before the first."""
        return (self.start_seq if self.last_seq is None else self.last_seq) + self.window

    @property
    def pending(self) -> int:
        return len(self._pending)

    def counts(self) -> dict[str, Any]:
        """Status fields: per input ``late``, ``lost``, ``ahead``; ``skipped``, ``restarts``."""
        return {"late": dict(self.late), "lost": dict(self.lost), "ahead": dict(self.ahead),
                "skipped": self.skipped, "restarts": self.restarts}


@dataclass
class KeyCounters:
    received: int = 0
    published: int = 0
    rejected: int = 0
    dropped: int = 0
    """Samples dropped on purpose before the loop took them (see `dropped_by`)."""
    dropped_by: dict[str, int] = field(default_factory=dict)
    """``dropped`` per reason (services.inbox.DROP_REASONS): ``behind`` (superseded after
    waiting over ``max_lag_s``), ``inbox_samples`` / ``inbox_bytes`` (the inbox was full:
    the oldest went), ``never_drop_bytes`` (a never_drop inbox was full: the arriving one
    went), ``shutdown`` (unread when the node closed: counted after the session closed, so
    only the close's log line and an in-process ``status()`` show it)."""
    rejected_by: dict[str, int] = field(default_factory=dict)
    """``rejected`` per reason: the codec's (``decode``, ``too_large``, ``too_many_elements``:
    :class:`protocol.ProtocolError` ``.reason``), ``robot`` (its ``robot`` field is not
    its key's robot), or a node's own (:meth:`Node.reject`, e.g. ``unknown_method``)."""
    far_stamps: int = 0
    """Messages kept whose ``stamp`` is over :data:`STAMP_SKEW_S` from their receive time."""

    def as_dict(self) -> dict[str, Any]:
        """``dataclasses.asdict`` of these counters (its dict and list fields copied), at a
        fraction of its cost: every status reply builds one per key."""
        return {k: dict(v) if isinstance(v, dict) else list(v) if isinstance(v, list) else v
                for k, v in vars(self).items()}


class Received(NamedTuple, Generic[T]):
    """One message from a subscription: decoded, or the payload bytes of a raw one (a named
    tuple: one is made per sample, and a tuple is the cheapest immutable record)."""

    key: str
    """The key the sample was published on (a concrete key, not the subscription's)."""
    msg: T
    """The decoded message; for a ``raw=True`` subscription the payload bytes as received."""
    received_at: float
    """time.time() when Zenoh handed the sample over (before queueing and decoding)."""
    received_ns: int = 0
    """The same instant in ns since the Unix epoch (``time.time_ns()``)."""
    stamp_ns: int | None = None
    """The sample's Zenoh timestamp in ns since the Unix epoch, None if it had none; read for
    ``raw=True`` subscriptions only (the recorders store it; for a decoded one it is None,
    which spares every sample of the spine a few calls into Zenoh)."""


@dataclass(frozen=True)
class AdminRequest:
    """What an extra admin handler sees of a query on ``admin/{service}/{what}``."""

    what: str
    parameters: dict[str, str]
    payload: bytes | None


AdminHandler = Callable[[AdminRequest], Any]
"""Returns a JSON-able reply; runs on a Zenoh thread, so it must be quick and thread-safe.
A raised exception becomes an error reply naming it."""


class Outlet:
    """A publisher that encodes messages with the one codec and counts them."""

    def __init__(self, node: Node, key: str, publisher: Any) -> None:
        self.key = key
        self._node = node
        self._publisher = publisher

    def put(self, msg: Message) -> None:
        payload = encode(msg)
        # Counted before the put: a subscriber that got N messages then asks for the status
        # must see at least N (counting after raced that query on a Zenoh thread).
        self._node._count(self.key, "published")
        self._publisher.put(payload)
        if msg.seq >= 0:  # every Message has a seq
            self._node._latency.output(msg.seq, time.monotonic_ns())  # a duration: monotonic

    @property
    def matching(self) -> bool:
        """True once at least one subscriber on this key is known to the network."""
        return bool(self._publisher.matching_status.matching)


@dataclass
class _Subscription:
    key: str
    msg_type: type[Message] | None
    raw: bool = False
    handle: Any = field(default=None, repr=False)


def _key_robot(key: str) -> str | None:
    """The robot id of a ``dynobs/{robot}/...`` key, None for any other key."""
    parts = key.split("/", 2)
    return parts[1] if len(parts) > 2 and parts[0] == keys.ROOT else None


def stamp_ns(sample: Any) -> int | None:
    """A Zenoh sample's timestamp in ns since the Unix epoch, or None without one."""
    stamp = getattr(sample, "timestamp", None)
    if stamp is None:
        return None
    try:
        # Zenoh's NTP64 counts from the Unix epoch (not NTP's 1900), as time.time_ns() does.
        return int(stamp.get_time_as_ntp64().as_nanos())
    except Exception:  # an unexpected stamp must not lose the sample
        return None


class Node:
    """One service's presence on the network; use as a context manager.

    On entry: opens the session, declares the admin queryables ``admin/{service}/status``
    and ``admin/{service}/config``, and (in the main thread, with `handle_signals`) makes
    SIGINT/SIGTERM request a clean stop; :meth:`announce` declares ``alive/{service}``. On
    exit: undeclares everything, closes the session and restores the previous signal
    handlers; nothing is left running.

    `never_drop` makes the inbox unbounded in samples instead of ``conf.inbox_size``, with
    the byte bound :data:`~services.inbox.NEVER_DROP_BYTES` (the recorders' mode, module
    docstring).

    `session`: an open session to declare on instead of opening one (the launcher's router
    session, for its scoring recorder: docs/decisions/recorder-on-the-router-session.md).
    The node neither guards it (:mod:`services.run_guard`) nor closes it.
    """

    def __init__(
        self,
        service: str,
        conf: NodeConfig | None = None,
        config: Any = None,
        handle_signals: bool = True,
        never_drop: bool = False,
        session: Any = None,
    ) -> None:
        keys.alive(service)  # raises ValueError for a bad service name
        parent_death.apply_from_env()  # a launcher's child dies with it (once per process)
        self.service = service
        self.conf = conf or NodeConfig()
        self.robot = self.conf.robot
        self._config_json = to_jsonable(config) if config is not None else {}
        self._handle_signals = handle_signals
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._counters: dict[str, KeyCounters] = {}
        self.never_drop = never_drop
        self._inbox = Inbox(self.conf.inbox_size,
                            max(self.conf.inbox_bytes, NEVER_DROP_BYTES) if never_drop
                            else self.conf.inbox_bytes, self.conf.max_lag_s,
                            unbounded=never_drop)
        self._latency = LatencyWindow()
        self._subs: dict[str, _Subscription] = {}
        self._key_robots: dict[str, str | None] = {}
        """The robot id of each concrete key seen (:func:`_key_robot`, once per key)."""
        self._admin: dict[str, AdminHandler] = {}
        self._declared: list[Any] = []
        self._extra: dict[str, Any] = {}
        self._status_fields: list[Callable[[], Mapping[str, Any]]] = []
        self._last_error: str | None = None
        self._errors = 0
        self._ratelog = RateLimitedLog(logging.getLogger(f"dynobs.{service}"))
        self._started = time.monotonic()
        self._old_handlers: dict[int, Any] = {}
        self.session: Any = None
        self._given_session = session
        self._run_guard: run_guard.RunGuard | None = None

    # -- lifecycle

    def __enter__(self) -> Node:
        if self._handle_signals and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old_handlers[sig] = signal.signal(sig, self._on_signal)
        return_freed_memory()  # once per process: freed buffers go back (services/memory.py)
        try:
            if self._given_session is not None:
                self.session = self._given_session
            else:
                self.session = open_session(self.conf.zenoh_fragments(self.service))
                # Only the run that started it (issue #16 item 5): services/run_guard.py.
                self._run_guard = run_guard.join(self, self.conf.mode, self.conf.connect)
            self._started = time.monotonic()
            self.add_admin("status", lambda _req: self.status())
            self.add_admin("config", lambda _req: self._config_json)
        except BaseException:
            self._close()
            raise
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self._close()

    def _close(self) -> None:
        self._stop.set()
        for handle in reversed(self._declared):
            try:
                handle.undeclare()
            except Exception as err:  # the session may already be gone; closing is best-effort
                log.debug("undeclare failed: %s", err)
        self._declared.clear()
        guard, self._run_guard = self._run_guard, None
        if guard is not None:
            guard.close()
        if self.session is not None and self._given_session is None:
            self.session.close()
        self.session = None
        self._count_unread()
        for sig, old in self._old_handlers.items():
            signal.signal(sig, old)
        self._old_handlers.clear()
        code = guard.exit_code() if guard is not None else None
        if code is not None:  # linked to another run's router: stopped cleanly, now leave
            raise SystemExit(code)

    def _on_signal(self, signum: int, _frame: FrameType | None) -> None:
        log.info("%s: %s, stopping", self.service, signal.Signals(signum).name)
        self.stop()

    def stop(self) -> None:
        """Ask the loop to end; wakes a blocked :meth:`receive`. Safe from any thread."""
        self._stop.set()
        self._inbox.wake()

    @property
    def running(self) -> bool:
        return not self._stop.is_set()

    def wait(self, timeout_s: float) -> bool:
        """Sleep up to `timeout_s` or until stopped; True if stopped."""
        return self._stop.wait(timeout_s)

    def announce(self) -> None:
        """Declare the liveliness token: call after every subscription and publisher exists,
        so that whoever sees ``alive/{service}`` can rely on them (the router learns
        declarations of one session in order)."""
        token = self.session.liveliness().declare_token(keys.alive(self.service, self.robot))
        self._declared.append(token)

    def announce_done(self) -> None:
        """Declare ``alive/{service}/done`` (:func:`protocol.keys.done`): a source has
        published its last sample (the launcher waits for it instead of polling status)."""
        self._declared.append(
            self.session.liveliness().declare_token(keys.done(self.service, self.robot)))

    # -- data

    def subscribe(
        self, key: str, msg_type: type[Message] | None = None, *, raw: bool = False
    ) -> None:
        """Receive `key` (a key expression, wildcards allowed) through :meth:`receive`,
        decoded as `msg_type` (None accepts any message type the codec knows); with `raw`
        the payload bytes are handed over as received, never decoded nor rejected."""
        if key in self._subs:
            raise ValueError(f"already subscribed to {key}")
        if raw and msg_type is not None:
            raise ValueError(f"subscribe {key}: a raw subscription decodes nothing, no msg_type")
        sub = _Subscription(key, msg_type, raw)
        self._counter(key)
        sub.handle = self.session.declare_subscriber(
            key, lambda s, k=key, r=raw: self._enqueue(k, s, r))
        self._declared.append(sub.handle)
        self._subs[key] = sub

    def unsubscribe(self) -> None:
        """Undeclare every subscription: nothing more enters the inbox, so a :meth:`drain`
        after this reads the last of what was received."""
        for sub in self._subs.values():
            if sub.handle is None:
                continue
            handle, sub.handle = sub.handle, None
            with contextlib.suppress(ValueError):
                self._declared.remove(handle)
            try:
                handle.undeclare()
            except Exception as err:  # the session may already be gone; best-effort
                log.debug("undeclare failed: %s", err)

    def _enqueue(self, key: str, sample: Any, raw: bool) -> None:
        # On a Zenoh thread, once per sample: as little as can be (docs/decisions/
        # lean-inbox.md). Wall time for the stamps (``received_at``, far stamps); monotonic
        # for latency.
        payload = sample.payload.to_bytes()
        sample_key = str(sample.key_expr)
        item = (key, sample_key, payload, time.time_ns(), stamp_ns(sample) if raw else None,
                time.monotonic_ns())
        dropped = self._inbox.put(sample_key, item, len(payload))
        if dropped:
            self._dropped(dropped)

    def _count_drop(self, key: str, reason: str, n: int = 1) -> None:
        """Count `n` samples of subscription `key` as ``dropped`` for `reason`."""
        with self._lock:
            c = self._counters.setdefault(key, KeyCounters())
            c.dropped += n
            c.dropped_by[reason] = c.dropped_by.get(reason, 0) + n

    def _dropped(self, dropped: Sequence[tuple[Any, str]]) -> None:
        """Count and log (rate-limited) inbox items let go on purpose (services.inbox)."""
        for item, reason in dropped:
            sub_key, sample_key = item[0], item[1]
            self._count_drop(sub_key, reason)
            if reason == "behind":
                message = (f"{self.service}: falling behind on {sample_key}: dropped its oldest "
                           f"input (waited over {self.conf.max_lag_s:g} s, newer ones queued)")
            elif reason == "never_drop_bytes":
                message = (f"{self.service}: never-drop inbox full ({self._inbox.max_bytes} "
                           f"bytes queued at most): refused the arriving sample on {sample_key}")
            else:
                message = (f"{self.service}: inbox full ({reason}): dropped the oldest sample, "
                           f"on {sample_key}")
            self._ratelog.warning(f"drop:{reason}:{sub_key}", message)

    def _count_unread(self) -> None:
        """Count what is still in the inbox as dropped at ``shutdown`` and say so."""
        items = self._inbox.take_all()
        if not items:
            return
        per_key: dict[str, int] = {}
        per_sub: dict[str, int] = {}
        for item in items:
            per_sub[item[0]] = per_sub.get(item[0], 0) + 1
            per_key[item[1]] = per_key.get(item[1], 0) + 1
        for sub_key, n in per_sub.items():
            self._count_drop(sub_key, "shutdown", n)
        log.warning("%s: stopped with %d inputs unread, dropped: %s", self.service, len(items),
                    ", ".join(f"{k} {n}" for k, n in sorted(per_key.items())))

    def _open(self, item: tuple[str, str, bytes, int, int | None, int]) -> Received[Any] | None:
        """An inbox item as handed to the loop: decoded (None if rejected), or raw."""
        sub_key, sample_key, payload, received_ns, stamp, received_mono_ns = item
        sub = self._subs[sub_key]
        msg: Any = payload
        if not sub.raw:
            try:
                msg = decode(payload, expected=sub.msg_type)
            except ProtocolError as exc:
                self.reject(sub_key, exc.reason, f"rejected on {sample_key}: {exc}")
                return None
            # Every Message has robot, seq and stamp (protocol.messages.Message).
            key_robot = self._key_robots.get(sample_key, False)
            if key_robot is False:
                key_robot = _key_robot(sample_key)
                if len(self._key_robots) < KEY_ROBOT_MEMO:  # a flood of new keys: no growth
                    self._key_robots[sample_key] = key_robot
            if key_robot is not None and msg.robot != key_robot:
                self.reject(sub_key, "robot",
                            f"rejected on {sample_key}: robot {msg.robot!r} is not {key_robot!r}")
                return None
            if abs(msg.stamp - received_ns / 1e9) > STAMP_SKEW_S:
                self._count(sub_key, "far_stamps")
            if msg.seq >= 0:
                self._latency.input(msg.seq, received_mono_ns)
        self._count(sub_key, "received")
        return Received(sample_key, msg, received_ns / 1e9, received_ns, stamp)

    def reject(self, key: str, reason: str, message: str) -> None:
        """Count a message on `key` (its subscription's, or a concrete key it covers) as
        ``rejected`` for `reason` and log it (rate-limited per key and reason); for a node's
        own checks after decoding."""
        if key not in self._subs:
            key = next((k for k in self._subs
                        if zenoh.KeyExpr(k).intersects(zenoh.KeyExpr(key))), key)
        with self._lock:
            c = self._counters.setdefault(key, KeyCounters())
            c.rejected += 1
            c.rejected_by[reason] = c.rejected_by.get(reason, 0) + 1
        self.record_error(message, key=f"reject:{reason}:{key}")

    def watch_source(self, on_restart: Callable[[], None],
                     service: str = SOURCE_SERVICE) -> None:
        """Call `on_restart` (on a Zenoh thread) each time ``alive/{service}`` is declared:
        the source's announcement of a new run (a restarted simulator declares a new token;
        :meth:`SeqJoiner.announce_restart`). Its first token counts too: before any sample
        the joiner has nothing to reset."""
        def on_sample(sample: Any) -> None:
            if sample.kind == zenoh.SampleKind.PUT:
                on_restart()

        sub = self.session.liveliness().declare_subscriber(
            keys.alive(service, self.robot), on_sample, history=False)
        self._declared.append(sub)

    def stream_start_seq(self, service: str = SOURCE_SERVICE, timeout_s: float = 2.0) -> int:
        """The seq the source (``admin/{service}/status``, its ``published_samples``) will
        publish next: where a stage that joins now starts its seq window
        (:attr:`SeqJoiner.start_seq`). 0 when the source has not answered (not up yet: its
        first seq is 0) or has published nothing. Call it before :meth:`announce`."""
        from transport.session import query_json

        key = keys.admin(service, robot=self.robot)
        try:
            st = query_json(self.session, key, timeout_s).get(key)
        except zenoh.ZError as exc:
            self.record_error(f"cannot read {service}'s status: {exc}", key="stream_start")
            return 0
        seq = st.get("published_samples") if isinstance(st, dict) else None
        return seq if isinstance(seq, int) and not isinstance(seq, bool) and seq >= 0 else 0

    def receive(self, timeout_s: float = 0.5) -> Received[Any] | None:
        """The next valid message on any subscription, or None on timeout or stop.

        A message the codec rejects is counted (``rejected``), logged rate-limited and
        skipped; receive() then keeps waiting for the rest of `timeout_s`. A `timeout_s` of
        0 (or less) takes what is already there without waiting.
        """
        deadline = time.monotonic() + timeout_s
        while self.running:
            item, dropped = self._inbox.get(max(0.0, deadline - time.monotonic()))
            self._dropped(dropped)
            if item is None:
                return None
            got = self._open(item)
            if got is not None:
                return got
        return None

    def drain(self) -> Iterator[Received[Any]]:
        """Every valid message already in the inbox, as :meth:`receive` gives them, without
        waiting and also after a stop (a recorder's last read; :meth:`unsubscribe` first)."""
        while True:
            item, dropped = self._inbox.get(0.0)
            self._dropped(dropped)
            if item is None:
                return
            got = self._open(item)
            if got is not None:
                yield got

    @property
    def inbox_depth(self) -> int:
        """Samples received and not yet taken by :meth:`receive` / :meth:`drain`."""
        return self._inbox.depth

    def publisher(self, key: str, block: bool = True) -> Outlet:
        """An encoding publisher on `key`.

        `block` (default) applies back-pressure instead of dropping when the transport queue
        is full: every spine message matters to the cores (a lost odometry increment is a
        pose error), and subscribers here never block since they only enqueue.
        """
        cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        pub = self.session.declare_publisher(key, congestion_control=cc)
        self._declared.append(pub)
        self._counter(key)
        return Outlet(self, key, pub)

    # -- admin and status

    def add_admin(self, what: str, handler: AdminHandler) -> None:
        """Serve ``admin/{service}/{what}`` with `handler` (the hook for swap and friends)."""
        if what in self._admin:
            raise ValueError(f"admin/{self.service}/{what} is already served")
        key = keys.admin(self.service, what, self.robot)
        self._admin[what] = handler

        def on_query(query: Any) -> None:
            payload = query.payload.to_bytes() if query.payload is not None else None
            request = AdminRequest(what, dict(query.parameters), payload)
            try:
                body = json.dumps(to_jsonable(handler(request)))
            except Exception as exc:
                query.reply_err(f"{type(exc).__name__}: {exc}")
                return
            query.reply(key, body)

        self._declared.append(self.session.declare_queryable(key, on_query))

    def set_status(self, **fields: Any) -> None:
        """Extra fields for the status reply (e.g. ``done=True``, ``lockstep_timeouts=3``)."""
        with self._lock:
            self._extra.update(fields)

    def add_status(self, fields: Callable[[], Mapping[str, Any]]) -> None:
        """Extra fields for the status reply, computed when it is asked for: for counters a
        loop updates on every sample (a node's loop then builds nothing per sample for a
        status asked about once a second). `fields` runs on a Zenoh thread while the loop
        goes on, so it must only read: plain attributes, and dicts whose keys are fixed.
        Its fields win over :meth:`set_status`'s."""
        self._status_fields.append(fields)

    def record_error(self, message: str, key: str = "error") -> None:
        """Remember `message` as last_error and log it, at most once per second per `key`."""
        with self._lock:
            self._last_error = message
            self._errors += 1
        self._ratelog.warning(key, f"{self.service}: {message}")

    def status(self) -> dict[str, Any]:
        """The ``admin/{service}/status`` reply: per-key counters, errors, and overload:
        ``inbox`` (depth and bytes now and peak, bounds), ``dropped`` (on purpose, per
        reason, all keys), ``latency_ms`` (input-to-output p50/p99/max/n over the last
        ``window_s``, None without outputs of a received seq; services.inbox)."""
        inbox = self._inbox.summary()
        latency = self._latency.summary()
        computed: dict[str, Any] = {}
        for fields in self._status_fields:
            computed.update(fields())
        with self._lock:
            dropped = dict.fromkeys(DROP_REASONS, 0)
            for c in self._counters.values():
                for reason, n in c.dropped_by.items():
                    dropped[reason] = dropped.get(reason, 0) + n
            return {
                "service": self.service,
                "robot": self.robot,
                "pid": os.getpid(),
                "uptime_s": round(time.monotonic() - self._started, 3),
                "keys": {k: c.as_dict() for k, c in self._counters.items()},
                "errors": self._errors,
                "last_error": self._last_error,
                "inbox_depth": inbox["depth"],
                "inbox_peak": inbox["peak"],
                "inbox": inbox,
                "dropped": dropped,
                "latency_ms": latency,
                **self._extra,
                **computed,
            }

    def _counter(self, key: str) -> KeyCounters:
        with self._lock:
            return self._counters.setdefault(key, KeyCounters())

    def _count(self, key: str, what: str) -> None:
        with self._lock:
            c = self._counters.get(key)  # no KeyCounters() built per call for setdefault
            if c is None:
                c = self._counters[key] = KeyCounters()
            setattr(c, what, getattr(c, what) + 1)


def run_main(
    main: Callable[[Sequence[str] | None], int], argv: Sequence[str] | None = None
) -> None:
    """``raise SystemExit(main(argv))`` with KeyboardInterrupt as a clean stop (exit 0)."""
    parent_death.apply_from_env()
    try:
        code = main(argv)
    except KeyboardInterrupt:
        code = 0
    raise SystemExit(code)
