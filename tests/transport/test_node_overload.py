"""services.runtime.Node over real Zenoh: what the inbox drops is counted per key and reason,
logged, shown in status; unread input at shutdown is counted and logged (issue #16)."""

from __future__ import annotations

import logging
import re
import time
from typing import Any

import numpy as np
import pytest
import zenoh

from protocol import Pose, Scan, encode, keys
from services.inbox import NEVER_DROP_BYTES
from services.runtime import Node, NodeConfig
from tests.transport.helpers import client, endpoint, router, wait_until


def _scan(seq: int, beams: int = 24) -> Scan:
    return Scan(robot="r1", seq=seq, stamp=time.time(), ranges=np.full(beams, np.inf),
                bearings_rad=np.linspace(-np.pi, np.pi, beams, endpoint=False),
                cone_rad=0.0, max_range=100.0, sensor_radius=5.0)


def _publisher(other: Any, key: str) -> Any:
    pub = other.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    assert wait_until(lambda: pub.matching_status.matching, 5.0)
    time.sleep(0.2)  # the subscription is at the router
    return pub


def test_a_loop_that_fell_behind_gets_the_newest_and_counts_the_rest_as_behind(
    caplog: pytest.LogCaptureFixture,
) -> None:
    port = 28210
    conf = NodeConfig(connect=(endpoint(port),), max_lag_s=0.2)
    with router(port), client(port) as other, Node("slow", conf, handle_signals=False) as node:
        node.subscribe(keys.scan(), Scan)
        out = node.publisher(keys.pose())
        pub = _publisher(other, keys.scan())
        for seq in range(20):
            pub.put(encode(_scan(seq)))
        assert wait_until(lambda: node.inbox_depth == 20, 10.0), node.inbox_depth
        time.sleep(0.4)  # the loop was busy: all 20 waited over the lag
        pub.put(encode(_scan(20)))
        assert wait_until(lambda: node.inbox_depth == 21, 10.0), node.inbox_depth
        with caplog.at_level(logging.WARNING):
            got = node.receive(timeout_s=5.0)
        assert got is not None and got.msg.seq == 20  # the oldest went, the newest came
        out.put(Pose(robot="r1", seq=20, stamp=time.time(), x=1.0))
        assert node.receive(timeout_s=0.0) is None
        st = node.status()
    counters = st["keys"][keys.scan()]
    assert counters["received"] == 1 and counters["dropped"] == 20
    assert counters["dropped_by"] == {"behind": 20}
    assert st["dropped"] == {"behind": 20, "inbox_samples": 0, "inbox_bytes": 0,
                           "never_drop_bytes": 0, "shutdown": 0}
    assert st["inbox"]["peak"] == 21 and st["inbox"]["depth"] == 0
    assert st["latency_ms"]["n"] == 1  # pose 20 answered scan 20
    # Logged, rate-limited: one line for the 20 drops of one second.
    lines = [r for r in caplog.records if "falling behind" in r.getMessage()]
    assert len(lines) == 1 and keys.scan() in lines[0].getMessage()


def test_the_inbox_byte_bound_drops_the_oldest_and_says_why() -> None:
    port = 28211
    beams = 1000
    one = len(encode(_scan(0, beams)))
    conf = NodeConfig(connect=(endpoint(port),), inbox_bytes=3 * one + one // 2,
                      max_lag_s=60.0)
    with router(port), client(port) as other, Node("tight", conf, handle_signals=False) as node:
        node.subscribe(keys.scan(), Scan)
        pub = _publisher(other, keys.scan())
        for seq in range(10):
            pub.put(encode(_scan(seq, beams)))

        def settled() -> bool:
            c = node.status()["keys"][keys.scan()]
            return int(c["dropped"]) + node.inbox_depth >= 10

        assert wait_until(settled, 10.0), node.status()
        st = node.status()
        assert st["inbox"]["depth"] == 3 and st["inbox"]["bytes"] <= conf.inbox_bytes
        assert st["keys"][keys.scan()]["dropped_by"] == {"inbox_bytes": 7}
        seqs = [g.msg.seq for g in node.drain()]
    assert seqs == [7, 8, 9]  # the newest stayed


def test_what_is_unread_at_shutdown_is_counted_and_logged(
    caplog: pytest.LogCaptureFixture,
) -> None:
    port = 28212
    conf = NodeConfig(connect=(endpoint(port),))
    with router(port), client(port) as other:
        node = Node("stopping", conf, handle_signals=False)
        with caplog.at_level(logging.WARNING), node:
            node.subscribe(keys.scan(), Scan)
            pub = _publisher(other, keys.scan())
            for seq in range(5):
                pub.put(encode(_scan(seq)))
            assert wait_until(lambda: node.inbox_depth == 5, 10.0), node.inbox_depth
            node.stop()
            assert node.receive(timeout_s=5.0) is None  # stopped: the loop ends
    st = node.status()
    assert st["keys"][keys.scan()]["dropped_by"] == {"shutdown": 5}
    assert st["dropped"]["shutdown"] == 5 and st["inbox"]["depth"] == 0
    assert "stopping: stopped with 5 inputs unread" in caplog.text
    assert f"{keys.scan()} 5" in caplog.text


def test_never_drop_counts_nothing_dropped_even_when_late() -> None:
    port = 28213
    conf = NodeConfig(connect=(endpoint(port),), inbox_size=2, inbox_bytes=10, max_lag_s=0.01)
    with router(port), client(port) as other, Node(
        "rec", conf, handle_signals=False, never_drop=True
    ) as node:
        node.subscribe(keys.scan(), raw=True)
        pub = _publisher(other, keys.scan())
        for seq in range(30):
            pub.put(encode(_scan(seq)))
        assert wait_until(lambda: node.inbox_depth == 30, 10.0), node.inbox_depth
        time.sleep(0.05)
        got = [node.receive(timeout_s=1.0) for _ in range(30)]
        st = node.status()
    assert all(g is not None for g in got)
    assert st["keys"][keys.scan()]["dropped"] == 0 and sum(st["dropped"].values()) == 0
    assert st["inbox"]["max_bytes"] == NEVER_DROP_BYTES  # the only bound it keeps


def test_dynobs_status_shows_queue_drops_and_latency(capsys: pytest.CaptureFixture[str]) -> None:
    from deploy import cli

    port = 28214
    conf = NodeConfig(connect=(endpoint(port),), max_lag_s=0.1)
    with router(port), client(port) as other, Node("slow", conf, handle_signals=False) as node:
        node.subscribe(keys.scan(), Scan)
        out = node.publisher(keys.pose())
        node.announce()
        pub = _publisher(other, keys.scan())
        for seq in range(8):
            pub.put(encode(_scan(seq)))
        assert wait_until(lambda: node.inbox_depth == 8, 10.0), node.inbox_depth
        time.sleep(0.3)
        got = node.receive(timeout_s=5.0)
        assert got is not None and got.msg.seq == 7
        out.put(Pose(robot="r1", seq=7, stamp=time.time(), x=1.0))
        pub.put(encode(_scan(8)))
        assert wait_until(lambda: node.inbox_depth == 1, 10.0)
        assert cli.main(["status", "--connect", endpoint(port), "--timeout-s", "2"]) == 0
    text = capsys.readouterr().out
    line = next(ln for ln in text.splitlines() if ln.strip().startswith("inbox "))
    assert re.search(r"inbox 1 \(peak 8, ", line), line
    assert "dropped behind 7" in line and re.search(r"latency p50 \d+ ms p99 \d+ ms \(n 1,", line)
