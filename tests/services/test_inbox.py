"""services.inbox: the bounded inbox drops the oldest and says why; the latency window."""

from __future__ import annotations

import threading
import time

import pytest

from services.inbox import DROP_REASONS, Inbox, LatencyWindow, percentile


def _take(inbox: Inbox) -> tuple[list[str], list[tuple[str, str]]]:
    """Everything there is, without waiting: (items handed over, (item, reason) dropped)."""
    got: list[str] = []
    dropped: list[tuple[str, str]] = []
    while True:
        item, lost = inbox.get(0.0)
        dropped += lost
        if item is None:
            return got, dropped
        got.append(item)


def test_full_by_count_pushes_out_the_oldest() -> None:
    inbox = Inbox(max_samples=3, max_bytes=1000)
    for i in range(3):
        assert inbox.put(f"k{i}", f"s{i}", 10) == []
    assert inbox.put("k3", "s3", 10) == [("s0", "inbox_samples")]
    assert inbox.depth == 3 and inbox.peak == 3
    assert _take(inbox) == (["s1", "s2", "s3"], [])
    assert inbox.depth == 0 and inbox.nbytes == 0


def test_full_by_bytes_pushes_out_the_oldest_until_it_fits() -> None:
    inbox = Inbox(max_samples=100, max_bytes=100)
    inbox.put("a", "a40", 40)
    inbox.put("b", "b40", 40)
    assert inbox.put("c", "c70", 70) == [("a40", "inbox_bytes"), ("b40", "inbox_bytes")]
    assert inbox.nbytes == 70 and inbox.peak_bytes == 80
    # One payload over the whole bound can never fit: it is the one dropped.
    assert inbox.put("d", "d101", 101) == [("d101", "inbox_bytes")]
    assert _take(inbox) == (["c70"], [])
    summary = inbox.summary()
    assert summary["max_bytes"] == 100 and summary["peak_bytes"] == 80 and summary["bytes"] == 0


def test_a_stage_that_fell_behind_drops_its_oldest_superseded_input() -> None:
    inbox = Inbox(max_samples=100, max_bytes=10_000, max_lag_s=0.05)
    for seq in range(4):
        inbox.put("scan", f"scan{seq}", 1)
    inbox.put("pose", "pose0", 1)
    time.sleep(0.1)  # everything has now waited over the lag
    inbox.put("scan", "scan4", 1)  # fresh
    got, dropped = _take(inbox)
    # scan0..3 are superseded by scan4 and stale; pose0 is the newest pose: kept, though old.
    assert got == ["pose0", "scan4"]
    assert dropped == [(f"scan{s}", "behind") for s in range(4)]


def test_within_the_lag_nothing_is_dropped_and_order_is_kept() -> None:
    inbox = Inbox(max_samples=100, max_bytes=10_000, max_lag_s=30.0)
    items = [f"s{i}" for i in range(50)]
    for i, item in enumerate(items):
        inbox.put(f"k{i % 3}", item, 1)
    assert _take(inbox) == (items, [])


def test_unbounded_inbox_drops_nothing_within_its_bytes() -> None:
    inbox = Inbox(max_samples=2, max_bytes=100, max_lag_s=0.01, unbounded=True)
    for i in range(20):
        assert inbox.put("k", i, 5) == []
    time.sleep(0.05)
    got, dropped = _take(inbox)  # type: ignore[arg-type]
    assert got == list(range(20)) and dropped == []
    assert inbox.summary()["max_samples"] is None


def test_unbounded_inbox_refuses_the_arriving_sample_beyond_its_bytes() -> None:
    # A hostile publisher on a recorder's key cannot grow it without limit (never_drop).
    inbox = Inbox(max_samples=2, max_bytes=100, unbounded=True)
    for i in range(10):
        assert inbox.put("k", i, 10) == []
    assert inbox.put("k", "over", 1) == [("over", "never_drop_bytes")]
    assert inbox.nbytes == 100 and inbox.depth == 10
    assert "never_drop_bytes" in DROP_REASONS
    got, dropped = _take(inbox)  # type: ignore[arg-type]
    assert got == list(range(10)) and dropped == []  # what was queued is all kept, in order
    assert inbox.summary()["max_bytes"] == 100
    assert inbox.put("k", "fits again", 100) == []


def test_wake_never_blocks_while_its_own_thread_holds_the_lock() -> None:
    # What a signal handler does when it interrupts get() in the loop's thread while get()
    # holds the inbox's lock: wake() must not take that lock (it would wait for itself).
    inbox = Inbox()
    with inbox._lock:
        waker = threading.Thread(target=inbox.wake)
        waker.start()
        waker.join(timeout=10.0)
        assert not waker.is_alive()  # returned while the lock was held
    assert inbox.get(30.0) == (None, [])  # and a later get() returns at once


def test_a_put_rings_a_waiting_get_at_once() -> None:
    inbox = Inbox()
    threading.Timer(0.1, lambda: inbox.put("k", "late", 1)).start()
    started = time.monotonic()
    assert inbox.get(30.0) == ("late", [])
    assert time.monotonic() - started < 20.0  # rung, not timed out
    # The put rang once only (it found the loop waiting); no ring is left for nothing.
    assert inbox._bell.qsize() == 0
    inbox.put("k", "unheard", 1)  # nobody waits: no ring
    assert inbox._bell.qsize() == 0
    assert inbox.get(0.0) == ("unheard", [])


def test_wake_ends_a_waiting_get_and_take_all_empties() -> None:
    inbox = Inbox()
    threading.Timer(0.1, inbox.wake).start()
    started = time.monotonic()
    assert inbox.get(30.0) == (None, [])
    assert time.monotonic() - started < 20.0  # woken, not timed out
    inbox.put("k", "left", 4)
    assert inbox.get(0.0) == ("left", [])  # after a wake what is there is still handed over
    inbox.put("k", "a", 4)
    inbox.put("j", "b", 4)
    assert inbox.take_all() == ["a", "b"] and inbox.depth == 0 and inbox.nbytes == 0


@pytest.mark.parametrize("kwargs", [{"max_samples": 0}, {"max_bytes": -1}, {"max_lag_s": 0.0}])
def test_bad_bounds_are_named(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        Inbox(**kwargs)  # type: ignore[arg-type]


def test_latency_is_from_the_last_input_of_a_seq_to_its_output() -> None:
    window = LatencyWindow(window_s=60.0)
    assert window.summary() is None
    window.input(7, 1_000_000_000)
    window.input(7, 1_300_000_000)  # the part that completed seq 7
    assert window.output(7, 1_500_000_000) == pytest.approx(0.2)
    assert window.output(8, 1_600_000_000) is None  # no input had seq 8: a source's output
    for seq in range(10, 110):
        window.input(seq, seq * 1_000_000_000)
        window.output(seq, seq * 1_000_000_000 + seq * 1_000_000)  # seq ms
    summary = window.summary()
    assert summary is not None and summary["n"] == 101
    # 10..109 ms and seq 7's 200 ms: nearest rank 51 and 100 of 101.
    assert summary["p50"] == pytest.approx(60.0) and summary["p99"] == pytest.approx(109.0)
    assert summary["max"] == pytest.approx(200.0)


def test_percentile_nearest_rank() -> None:
    values = [float(v) for v in range(1, 101)]
    assert percentile(values, 50) == 50.0 and percentile(values, 99) == 99.0
    assert percentile([3.0], 99) == 3.0


def test_the_largest_legal_message_fits_an_inbox() -> None:
    from protocol.codec import MAX_MESSAGE_BYTES
    from services.inbox import INBOX_BYTES

    assert INBOX_BYTES >= 2 * MAX_MESSAGE_BYTES
