"""A node's inbox and its latency window: visible overload (design §10 status, issue #16).

:class:`Inbox` sits between Zenoh's threads (:meth:`Inbox.put`, never blocks) and the node's
loop (:meth:`Inbox.get`). It is bounded three ways, and every sample it lets go is handed
back to the caller with its reason, so that the node counts it per key and logs it
(decision: docs/decisions/inbox-overload.md):

- ``samples``: at most `max_samples` samples wait; one more pushes out the OLDEST.
- ``bytes``: at most `max_bytes` payload bytes wait; one more pushes out the oldest until
  it fits (a payload alone larger than the bound is itself dropped).
- ``behind``: the loop takes samples in arrival order; one that has waited more than
  `max_lag_s` while a newer sample of the same key waits behind it is dropped instead of
  handed over: the stage has fallen behind in real time and that input is superseded. The
  newest sample of a key is always handed over, however old.

In lockstep nothing is ever dropped for ``behind``: the source publishes sample t+1 only
once every stage published t, so a key never has a newer sample queued behind an unread
one, except after a lockstep timeout. `unbounded` (the recorders' ``never_drop``) has no
sample bound and never drops as ``behind``, but keeps a byte bound (:data:`NEVER_DROP_BYTES`
by default, far above a normal inbox's): a hostile publisher on a key a recorder subscribes
to cannot grow its process without limit. When it is hit the NEWEST sample (the one
arriving) is refused as ``never_drop_bytes`` (what is queued is kept in order) and the node
counts and logs it like every drop.

:class:`LatencyWindow` keeps, per seq, the receive time of the latest input of that seq and,
per output, the time from it to the publish; :meth:`LatencyWindow.summary` gives p50/p99 of
the outputs of the last `window_s` seconds.
"""

from __future__ import annotations

import contextlib
import queue
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Hashable
from typing import Any

INBOX_SAMPLES = 4096
"""Samples an inbox holds at most (``NodeConfig.inbox_size``)."""
INBOX_BYTES = 64 * 1024 * 1024
"""Payload bytes an inbox holds at most (``NodeConfig.inbox_bytes``): several of the largest
message the codec takes (``protocol.codec.MAX_MESSAGE_BYTES``, 8 MiB with the message
budgets; a test keeps the inbox above it), so the largest legal message always fits."""
NEVER_DROP_BYTES = 512 * 1024 * 1024
"""Payload bytes an `unbounded` (never_drop) inbox holds at most: 64 of the largest legal
message (8 MiB) and eight times a normal inbox; decision: docs/decisions/inbox-overload.md."""
MAX_LAG_S = 0.5
"""An input superseded by a newer one of its key is dropped once it waited this long
(``NodeConfig.max_lag_s``): five samples at the default 10 Hz."""
LATENCY_WINDOW_S = 5.0
"""Status latency percentiles are over the outputs of this many recent seconds."""
LATENCY_SEQS = 4096
"""Seqs whose input receive time is remembered (older ones are forgotten first)."""
LATENCY_SAMPLES = 16384
"""Latency samples kept at most (the window's, at up to 3 kHz of outputs)."""

DROP_REASONS = ("behind", "inbox_samples", "inbox_bytes", "never_drop_bytes", "shutdown")
"""Why a sample was dropped on purpose: fell behind (superseded and older than the lag),
the inbox was full by count, by bytes, a never_drop inbox was full by bytes (the arriving
sample refused), or the node stopped with it unread."""


_Entry = tuple[Hashable, Any, int, float]
"""(key the backlog is counted by, item, nbytes, time.monotonic() when it entered): a plain
tuple, as every sample makes one."""

Dropped = list[tuple[Any, str]]
"""(item, reason) of every sample let go by one call."""


class Inbox:
    """A FIFO bounded in samples and bytes that drops the oldest (module docstring).

    Thread-safe: :meth:`put` from any thread, :meth:`get` from the node's loop.

    The queue and its counts are guarded by one plain lock, held only for a few dict and
    deque operations and never while waiting. A :meth:`get` that finds nothing waits on a
    bell (a ``queue.SimpleQueue``: a C-level wait, and the one put that signal handlers may
    call); :meth:`put` rings it only when the loop is waiting, so at most one stale ring is
    ever pending and costs one spurious wake-up (docs/decisions/lean-inbox.md).
    """

    def __init__(self, max_samples: int = INBOX_SAMPLES, max_bytes: int = INBOX_BYTES,
                 max_lag_s: float = MAX_LAG_S, unbounded: bool = False) -> None:
        if max_samples <= 0:
            raise ValueError(f"max_samples: must be positive, got {max_samples}")
        if max_bytes <= 0:
            raise ValueError(f"max_bytes: must be positive, got {max_bytes}")
        if not max_lag_s > 0:
            raise ValueError(f"max_lag_s: must be positive, got {max_lag_s}")
        self.max_samples = max_samples
        self.max_bytes = max_bytes
        self.max_lag_s = max_lag_s
        self.unbounded = unbounded
        self._queue: deque[_Entry] = deque()
        self._per_key: dict[Hashable, int] = {}
        self._bytes = 0
        self._lock = threading.Lock()
        self._bell: queue.SimpleQueue[None] = queue.SimpleQueue()
        self._waiting = False
        """The loop is (about to be) waiting on the bell: the next put rings it."""
        self._woken = False
        """Set by :meth:`wake` for good: a waiting :meth:`get` returns (the node stopped)."""
        self.peak = 0
        self.peak_bytes = 0

    # -- producer side

    def put(self, key: Hashable, item: Any, nbytes: int) -> Dropped:
        """Queue `item` (counted under `key` for the backlog, `nbytes` for the byte bound);
        returns what was dropped to make room, possibly `item` itself."""
        dropped: Dropped = []
        with self._lock:
            if self.unbounded:
                if self._bytes + nbytes > self.max_bytes:
                    return [(item, "never_drop_bytes")]
            else:
                if nbytes > self.max_bytes:
                    return [(item, "inbox_bytes")]
                while len(self._queue) >= self.max_samples:
                    dropped.append((self._pop()[1], "inbox_samples"))
                while self._bytes + nbytes > self.max_bytes:
                    dropped.append((self._pop()[1], "inbox_bytes"))
            self._queue.append((key, item, nbytes, time.monotonic()))
            self._per_key[key] = self._per_key.get(key, 0) + 1
            self._bytes += nbytes
            if len(self._queue) > self.peak:
                self.peak = len(self._queue)
            if self._bytes > self.peak_bytes:
                self.peak_bytes = self._bytes
            ring, self._waiting = self._waiting, False
        if ring:
            self._bell.put(None)
        return dropped

    def wake(self) -> None:
        """Make a blocked :meth:`get` return now (a stop); safe from any thread or signal
        handler: it sets a flag and rings the bell, and takes no lock (``SimpleQueue.put``
        is reentrant), so a handler that interrupted the loop inside :meth:`get` neither
        blocks nor re-enters it."""
        self._woken = True
        self._bell.put(None)

    # -- consumer side

    def get(self, timeout_s: float | None = None) -> tuple[Any, Dropped]:
        """The oldest sample still worth handing over, or None after `timeout_s` (0: do not
        wait; None: wait until one comes) or, when there is none, once woken (:meth:`wake`);
        with what was dropped as ``behind`` on the way."""
        dropped: Dropped = []
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            with self._lock:
                self._waiting = False
                while self._queue:
                    key, item, _nbytes, queued_at = self._pop()
                    if self.unbounded or key not in self._per_key:
                        return item, dropped  # the newest of its key: always handed over
                    if time.monotonic() - queued_at <= self.max_lag_s:
                        return item, dropped
                    dropped.append((item, "behind"))
                if self._woken:
                    return None, dropped
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return None, dropped
                self._waiting = True
            with contextlib.suppress(queue.Empty):  # timed out: the loop above says so
                self._bell.get(timeout=remaining)

    def take_all(self) -> list[Any]:
        """Empty the inbox; every item still in it, oldest first (a stop's count)."""
        with self._lock:
            items = [entry[1] for entry in self._queue]
            self._queue.clear()
            self._per_key.clear()
            self._bytes = 0
            return items

    def _pop(self) -> _Entry:
        entry = self._queue.popleft()
        key = entry[0]
        left = self._per_key[key] - 1
        if left:
            self._per_key[key] = left
        else:
            del self._per_key[key]
        self._bytes -= entry[2]
        return entry

    # -- status

    @property
    def depth(self) -> int:
        return len(self._queue)

    @property
    def nbytes(self) -> int:
        return self._bytes

    def summary(self) -> dict[str, Any]:
        """Status ``inbox``: depth and bytes now, their peaks, and the bounds."""
        with self._lock:
            return {
                "depth": len(self._queue), "peak": self.peak,
                "bytes": self._bytes, "peak_bytes": self.peak_bytes,
                "max_samples": None if self.unbounded else self.max_samples,
                "max_bytes": self.max_bytes,
                "max_lag_s": None if self.unbounded else self.max_lag_s,
            }


def percentile(sorted_values: list[float], q: float) -> float:
    """Nearest-rank percentile `q` (0..100) of a non-empty sorted list."""
    rank = max(1, -(-len(sorted_values) * q // 100))  # ceil(n q / 100), at least 1
    return sorted_values[int(rank) - 1]


class LatencyWindow:
    """Input-to-output latency of one node (design §10 status; decision inbox-overload).

    The latency of an output with seq s is its publish time minus the receive time (Zenoh
    handing the sample over, before the inbox) of the latest input with seq s the node took
    before publishing: for a stage that joins parts by seq that is the input that completed
    s. An output whose seq no input had (a source's samples) has no latency.
    """

    def __init__(self, window_s: float = LATENCY_WINDOW_S) -> None:
        self.window_s = window_s
        self._received: OrderedDict[int, int] = OrderedDict()
        self._samples: deque[tuple[float, float]] = deque(maxlen=LATENCY_SAMPLES)
        self._lock = threading.Lock()

    def input(self, seq: int, received_ns: int) -> None:
        """`received_ns`: ``time.monotonic_ns()`` when the input arrived (as outputs')."""
        with self._lock:
            known = self._received.get(seq)
            if known is None:
                self._received[seq] = received_ns
                if len(self._received) > LATENCY_SEQS:  # the oldest seq taken in goes
                    self._received.popitem(last=False)
            elif received_ns > known:
                self._received[seq] = received_ns

    def output(self, seq: int, published_ns: int) -> float | None:
        """Record the output `seq` published at `published_ns` (``time.monotonic_ns()``); its
        latency in s, if any."""
        with self._lock:
            received = self._received.get(seq)
            if received is None:
                return None
            latency_s = max(0.0, (published_ns - received) / 1e9)
            self._samples.append((time.monotonic(), latency_s))
            return latency_s

    def summary(self) -> dict[str, Any] | None:
        """Status ``latency_ms``: p50, p99, max and n of the last `window_s`, or None."""
        since = time.monotonic() - self.window_s
        with self._lock:
            values = sorted(v for t, v in self._samples if t >= since)
        if not values:
            return None
        return {"p50": round(percentile(values, 50) * 1000.0, 3),
                "p99": round(percentile(values, 99) * 1000.0, 3),
                "max": round(values[-1] * 1000.0, 3),
                "n": len(values), "window_s": self.window_s}
