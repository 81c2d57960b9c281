"""services.runtime: counters, admin queryables, rejected input, clean shutdown."""

from __future__ import annotations

import json
import logging
import queue
import signal
import time

import msgpack
import numpy as np
import pytest

from deploy import cli
from protocol import Odometry, Pose, Scan, decode, encode, keys
from services.runtime import Node, NodeConfig, RateLimitedLog, SeqJoiner, to_jsonable
from tests.transport.helpers import client, endpoint, output, process, router, wait_until
from transport.session import query_json


def _scan(seq: int) -> Scan:
    return Scan(robot="r1", seq=seq, stamp=time.time(), ranges=np.full(24, np.inf),
                bearings_rad=np.radians((np.arange(24) - 11) * 15.0), cone_rad=np.radians(10),
                max_range=100.0, sensor_radius=5.0)


# ---------------------------------------------------------------------------- pure parts


def test_seq_joiner_completes_in_order_and_drops_what_can_no_longer_be_used() -> None:
    j: SeqJoiner[str] = SeqJoiner({"a", "b"}, max_pending=3)
    assert j.add("a", 1, "a1") is None
    assert j.add("a", 2, "a2") is None
    assert j.add("b", 2, "b2") == (2, {"a": "a2", "b": "b2"})
    assert j.dropped == 1  # seq 1 never got its "b" and is older than 2
    assert j.add("b", 1, "late") is None and j.dropped == 2
    for s in range(3, 8):
        j.add("a", s, "x")
    assert j.pending == 3 and j.dropped == 4
    with pytest.raises(ValueError, match="part 'c'"):
        j.add("c", 9, "x")


def test_seq_joiner_starts_over_when_seq_0_comes_again_after_an_announcement() -> None:
    j: SeqJoiner[str] = SeqJoiner({"a", "b"})
    assert not j.starts_new_run(0)  # nothing completed yet: the first run's own seq 0
    j.add("a", 0, "a0")
    assert j.add("b", 0, "b0") == (0, {"a": "a0", "b": "b0"})
    j.add("a", 1, "a1")
    j.add("a", 2, "a2")
    assert not j.starts_new_run(0)  # seq 0 alone is no restart (issue #16)
    j.announce_restart()
    assert j.starts_new_run(0)
    # The simulator restarted: the new run's seq 0 completes, the old run's leftovers are
    # gone without being counted as dropped.
    assert j.add("a", 0, "new a0") is None and j.restarts == 1 and j.pending == 1
    assert j.add("b", 0, "new b0") == (0, {"a": "new a0", "b": "new b0"})
    assert j.dropped == 0 and j.pending == 0


def test_rate_limited_log_suppresses_and_then_reports_the_count(
    caplog: pytest.LogCaptureFixture,
) -> None:
    rl = RateLimitedLog(logging.getLogger("t"), interval_s=0.05)
    with caplog.at_level(logging.WARNING):
        assert rl.warning("k", "bad")
        assert not rl.warning("k", "bad")
        assert rl.warning("other", "bad too")
        time.sleep(0.06)
        assert rl.warning("k", "bad")
    assert [r.getMessage() for r in caplog.records] == [
        "bad", "bad too", "bad (1 similar suppressed)"
    ]


def test_to_jsonable_makes_strict_json() -> None:
    out = to_jsonable({"a": (1.0, float("inf")), "b": np.arange(2), "c": frozenset({"y", "x"})})
    assert json.loads(json.dumps(out, allow_nan=False)) == {
        "a": [1.0, "inf"], "b": [0, 1], "c": ["x", "y"]
    }


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"robot": "r 1"}, "robot"), ({"mode": "client", "connect": ()}, "connect"),
     ({"lease_ms": 0}, "lease_ms"), ({"mode": "bogus"}, "mode")],
)
def test_node_config_rejects_bad_values_naming_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        NodeConfig(**kwargs)


# ---------------------------------------------------------------------------- in process


def test_node_counts_rejects_garbage_and_serves_status_and_config() -> None:
    port = 27402
    conf = NodeConfig(connect=(endpoint(port),))
    with router(port), client(port) as other, Node(
        "probe", conf, config={"limit_px": float("inf")}, handle_signals=False
    ) as node:
        node.subscribe(keys.scan(), Scan)
        out = node.publisher(keys.pose())
        node.announce()
        pub = other.declare_publisher(keys.scan())
        assert wait_until(lambda: pub.matching_status.matching, 5.0)
        pub.put(b"\xc1 not msgpack")
        pub.put(msgpack.packb({"v": 1, "type": "Scan", "robot": "r1"}))  # fields missing
        pub.put(encode(_scan(3)))
        got = node.receive(timeout_s=5.0)
        assert got is not None and got.msg.seq == 3 and got.key == keys.scan()
        out.put(Pose(robot="r1", seq=3, stamp=0.0, x=1.0))

        status = query_json(other, keys.admin("probe", "status"), 2.0)[keys.admin("probe")]
        assert status["keys"][keys.scan()] == {
            "received": 1, "published": 0, "rejected": 2, "dropped": 0,
            "rejected_by": {"decode": 2}, "far_stamps": 0, "dropped_by": {},
        }
        assert status["keys"][keys.pose()]["published"] == 1
        # pose 3 answers scan 3: one input-to-output latency sample, and nothing dropped.
        assert status["latency_ms"]["n"] == 1 and status["latency_ms"]["p50"] >= 0
        assert sum(status["dropped"].values()) == 0 and status["inbox"]["depth"] == 0
        assert "Scan.ranges" in status["last_error"] or "missing" in status["last_error"]
        assert status["uptime_s"] >= 0
        config = query_json(other, keys.admin("probe", "config"), 2.0)
        assert config[keys.admin("probe", "config")] == {"limit_px": "inf"}

        node.add_admin("echo", lambda req: {"params": req.parameters})
        # A queryable declared just now takes a moment to reach the router: ask until it answers.
        echo_key = keys.admin("probe", "echo")
        replies: list[dict[str, object]] = []

        def answered() -> bool:
            replies.append(query_json(other, echo_key + "?x=1", 0.5))
            return bool(replies[-1])

        assert wait_until(answered, 5.0)
        assert replies[-1][echo_key] == {"params": {"x": "1"}}


def test_status_fields_are_computed_when_status_is_asked_for() -> None:
    # Node.add_status: a loop's counters are read at the query, not copied every sample.
    port = 27404
    conf = NodeConfig(connect=(endpoint(port),))
    counters = {"samples": 0}
    with router(port), client(port) as other, Node("probe", conf,
                                                    handle_signals=False) as node:
        node.set_status(samples=-1, mode="set")
        node.add_status(lambda: {"samples": counters["samples"]})
        node.announce()
        key = keys.admin("probe")
        assert wait_until(lambda: query_json(other, key, 0.5).get(key), 5.0)
        first = query_json(other, key, 2.0)[key]
        assert first["samples"] == 0 and first["mode"] == "set"  # add_status wins
        counters["samples"] = 7
        assert query_json(other, key, 2.0)[key]["samples"] == 7


def test_stop_wakes_a_blocked_receive() -> None:
    port = 27403
    with router(port), Node("probe", NodeConfig(connect=(endpoint(port),)),
                            handle_signals=False) as node:
        node.subscribe(keys.scan(), Scan)
        node.stop()
        started = time.monotonic()
        assert node.receive(timeout_s=30.0) is None
        assert time.monotonic() - started < 5.0
        assert not node.running


def test_never_drop_raw_inbox_keeps_every_payload_byte_for_byte() -> None:
    """The recorders' mode: 10,000 samples published as fast as the publisher can while the
    loop reads nothing (2.4x the default inbox) all come out, raw and in order, with their
    Zenoh stamps; a bounded node beside it drops and counts what did not fit."""
    import zenoh

    port = 27405
    n = 10_000
    payloads = [i.to_bytes(4, "big") + (b"\xc1 not msgpack" if i % 2 else b"") for i in range(n)]
    conf = NodeConfig(connect=(endpoint(port),))
    small = NodeConfig(connect=(endpoint(port),), inbox_size=64)
    with router(port), client(port) as other, Node(
        "rec", conf, handle_signals=False, never_drop=True
    ) as node, Node("small", small, handle_signals=False) as bounded:
        with pytest.raises(ValueError, match="raw"):
            node.subscribe(keys.scan(), Scan, raw=True)
        node.subscribe(f"{keys.robot_prefix()}/**", raw=True)
        bounded.subscribe(keys.scan(), raw=True)
        node.announce()
        pub = other.declare_publisher(keys.scan(), congestion_control=zenoh.CongestionControl.BLOCK)
        assert wait_until(lambda: pub.matching_status.matching, 5.0)
        time.sleep(0.2)  # both subscriptions at the router
        sent_ns = time.time_ns()
        for payload in payloads:
            pub.put(payload)
        assert wait_until(lambda: node.inbox_depth >= n, 20.0), node.inbox_depth

        def bounded_total() -> int:
            c = bounded.status()["keys"][keys.scan()]
            return int(c["dropped"]) + bounded.inbox_depth

        assert wait_until(lambda: bounded_total() >= n, 10.0), bounded.status()
        st = node.status()
        assert st["inbox_depth"] == n and st["inbox_peak"] >= n
        assert bounded.status()["keys"][keys.scan()]["dropped"] >= n - 64

        first = node.receive(timeout_s=0)  # takes what is there without waiting
        node.stop()
        assert node.receive(timeout_s=5.0) is None  # stopped: the loop ends ...
        node.unsubscribe()
        got = [first, *node.drain()]  # ... and the last read still gets everything
    assert [g.msg for g in got if g is not None] == payloads
    assert all(g is not None and g.key == keys.scan() for g in got)
    for g in (got[0], got[-1]):
        assert g is not None and g.stamp_ns is not None
        assert sent_ns - 1e9 < g.stamp_ns < g.received_ns + 1e9 < sent_ns + 31e9
        assert g.received_at == g.received_ns / 1e9
    st = node.status()
    assert st["keys"][f"{keys.robot_prefix()}/**"] == {
        "received": n, "published": 0, "rejected": 0, "dropped": 0, "rejected_by": {},
        "far_stamps": 0, "dropped_by": {},
    }
    assert st["inbox_depth"] == 0


# ---------------------------------------------------------------------------- real process


def test_node_process_survives_bad_input_reports_it_and_exits_0_on_sigterm(
    capsys: pytest.CaptureFixture[str],
) -> None:
    port = 27404
    poses: queue.Queue[bytes] = queue.Queue()
    with router(port), client(port) as s, process(
        ["-m", "services.odometry.node", "--start", "10,20,90", "--connect", endpoint(port)]
    ) as proc:
        s.declare_subscriber(keys.pose(), lambda smp: poses.put(smp.payload.to_bytes()))
        up = wait_until(lambda: keys.alive("odometry") in [
            str(r.ok.key_expr) for r in s.liveliness().get(keys.alive("*"), timeout=0.5) if r.ok
        ], 30.0)
        assert up, output(proc, 1.0)
        odom = s.declare_publisher(keys.odom())
        scan = s.declare_publisher(keys.scan())
        assert wait_until(
            lambda: scan.matching_status.matching and odom.matching_status.matching, 5.0
        )
        scan.put(b"garbage")
        odom.put(msgpack.packb([1, 2, 3]))  # valid msgpack, not a map
        odom.put(msgpack.packb({"v": 99, "type": "Odometry"}))  # unknown schema version
        for seq in range(3):
            odom.put(encode(Odometry(robot="r1", seq=seq, stamp=0.0, d_forward=float(seq > 0))))
            scan.put(encode(_scan(seq)))
        seqs = [decode(poses.get(timeout=10.0), expected=Pose).seq for _ in range(3)]
        assert seqs == [0, 1, 2]

        st = query_json(s, keys.admin("odometry", "status"), 2.0)[keys.admin("odometry")]
        assert st["keys"][keys.scan()]["rejected"] == 1
        assert st["keys"][keys.odom()]["rejected"] == 2
        assert st["keys"][keys.pose()]["published"] == 3
        assert st["errors"] == 3 and st["last_error"].startswith("rejected on")

        assert cli.main(["status", "--connect", endpoint(port)]) == 0
        printed = capsys.readouterr().out
        assert "odometry: pid" in printed and "rejected    2" in printed

        proc.send_signal(signal.SIGTERM)
        log = output(proc, 5.0)
        assert proc.returncode == 0, log
        # The first rejection per key is logged; the second on odom within 1 s is not.
        assert "expected a msgpack map, got array" in log
        assert "unknown schema version 99" not in log
