"""Issue #16 items 1 and 3: one hostile seq, robot id or method cannot stop or steer a stage.

Real node processes over loopback Zenoh. Ports 27800-27809 are this file's.
"""

from __future__ import annotations

import queue
import time
from contextlib import ExitStack
from typing import Any

import numpy as np

from protocol import (
    ObjectReport,
    Odometry,
    Pose,
    ReportedObject,
    Scan,
    Tracks,
    decode,
    encode,
    keys,
)
from services.runtime import SEQ_WINDOW, Node, NodeConfig, SeqJoiner
from tests.transport.helpers import (
    client,
    endpoint,
    output,
    process,
    router,
    service_status,
    wait_until,
)

FAR = 10**9


def _scan(seq: int, robot: str = "r1", stamp: float | None = None) -> Scan:
    return Scan(robot=robot, seq=seq, stamp=time.time() if stamp is None else stamp,
                ranges=np.full(24, np.inf), bearings_rad=np.radians((np.arange(24) - 11) * 15.0),
                cone_rad=np.radians(10), max_range=100.0, sensor_radius=5.0)


def _odom(seq: int) -> Odometry:
    return Odometry(robot="r1", seq=seq, stamp=time.time(), d_forward=1.0)


# ---------------------------------------------------------------------------- pure parts


def test_seq_joiner_rejects_a_seq_far_ahead_and_counts_late_lost_per_input() -> None:
    j: SeqJoiner[str] = SeqJoiner({"a", "b"})
    for s in range(3):
        j.add("a", s, "a")
        assert j.add("b", s, "b") == (s, {"a": "a", "b": "b"})
    assert j.add("a", 2 + SEQ_WINDOW + 1, "x") is None  # beyond the window: rejected
    assert j.add("b", 2 + SEQ_WINDOW + 1, "x") is None  # and never completes
    assert j.ahead == {"a": 1, "b": 1} and j.pending == 0 and j.last_seq == 2
    j.add("a", 2 + SEQ_WINDOW, "edge")  # at the window's edge: still taken
    assert j.pending == 1
    j.add("a", 3, "a3")
    assert j.add("b", 4, "b4") is None
    assert j.add("a", 4, "a4") == (4, {"a": "a4", "b": "b4"})
    assert j.lost == {"a": 0, "b": 1}  # seq 3 never got its "b"
    assert j.add("a", 0, "unannounced") is None  # seq 0 alone: late, not a restart
    assert j.late == {"a": 1, "b": 0} and j.restarts == 0 and j.last_seq == 4
    c = j.counts()
    assert c == {"late": {"a": 1, "b": 0}, "lost": {"a": 0, "b": 1},
                 "ahead": {"a": 1, "b": 1}, "skipped": 0, "restarts": 0}


def test_seq_joiner_counts_the_seqs_that_never_reached_it_as_skipped() -> None:
    """A stage downstream of one that dropped samples sees gaps in the stream: they are
    `skipped`, and a sample that came in part is `lost` (and dropped) instead, never both."""
    j: SeqJoiner[int] = SeqJoiner({"a", "b"})
    for s in (0, 1):
        j.add("a", s, s)
        j.add("b", s, s)
    j.add("a", 3, 3)  # seq 2 never came; seq 3 only in part
    j.add("a", 6, 6)
    assert j.add("b", 6, 6) == (6, {"a": 6, "b": 6})
    assert j.skipped == 3  # 2, 4, 5
    assert j.lost == {"a": 0, "b": 1} and j.dropped == 1  # 3
    assert j.counts()["skipped"] == 3
    single: SeqJoiner[int] = SeqJoiner({"a"}, start_seq=40)
    for s in (42, 43, 47):  # a late joiner's first seq is no gap
        single.add("a", s, s)
    assert single.skipped == 3


def test_seq_joiner_resyncs_beyond_the_window_only_after_an_announcement() -> None:
    j: SeqJoiner[str] = SeqJoiner({"a"}, window=10)
    j.add("a", 5, "x")
    j.announce_restart()  # e.g. the source's token came back after a partition
    assert j.add("a", 500, "rejoin") == (500, {"a": "rejoin"}) and j.restarts == 1
    assert j.add("a", 0, "zero") is None  # the announcement was used up


def test_an_announcement_before_the_first_sample_resets_nothing() -> None:
    j: SeqJoiner[str] = SeqJoiner({"a"})
    j.announce_restart()  # the source's first token
    assert j.add("a", 0, "x") == (0, {"a": "x"})
    j.add("a", 1, "y")
    assert not j.starts_new_run(0)


def test_before_the_first_sample_the_window_starts_where_the_stream_was_on_joining() -> None:
    j: SeqJoiner[str] = SeqJoiner({"a"}, window=10)  # a stage up before the source: start 0
    assert j.add("a", FAR, "hostile") is None and j.ahead == {"a": 1}  # never adopted
    j.announce_restart()  # the source's first token opens nothing either
    assert j.add("a", FAR, "hostile") is None and j.ahead == {"a": 2}
    assert j.add("a", 0, "x") == (0, {"a": "x"})
    late: SeqJoiner[str] = SeqJoiner({"a"}, window=10, start_seq=5000)  # joined mid-run
    assert late.add("a", 5011, "x") is None and late.ahead == {"a": 1}
    assert late.add("a", 5003, "x") == (5003, {"a": "x"})


# ---------------------------------------------------------------------------- one node


def test_node_rejects_another_robots_message_and_counts_far_stamps() -> None:
    port = 27800
    conf = NodeConfig(connect=(endpoint(port),))
    with router(port), client(port) as s, Node("probe", conf, handle_signals=False) as node:
        node.subscribe(keys.scan(), Scan)
        pub = s.declare_publisher(keys.scan())
        assert wait_until(lambda: pub.matching_status.matching, 5.0)
        pub.put(encode(_scan(0, robot="r2")))  # names r2 on r1's key
        pub.put(encode(_scan(1, stamp=time.time() + 10**6)))  # far-future stamp: kept
        pub.put(encode(_scan(2)))
        got = [node.receive(timeout_s=5.0) for _ in range(2)]
        assert [g.msg.seq for g in got if g is not None] == [1, 2]
        c = node.status()["keys"][keys.scan()]
        assert c["rejected"] == 1 and c["rejected_by"] == {"robot": 1}
        assert c["far_stamps"] == 1 and c["received"] == 2


# ---------------------------------------------------------------------------- real processes


def _alive(s: Any, name: str) -> bool:
    return keys.alive(name) in [
        str(r.ok.key_expr) for r in s.liveliness().get(keys.alive("*"), timeout=0.5) if r.ok]


def _poses(got: queue.Queue[bytes], n: int) -> list[int]:
    return [decode(got.get(timeout=10.0), expected=Pose).seq for _ in range(n)]


def test_odometry_survives_a_seq_far_ahead_and_restarts_only_when_announced() -> None:
    port = 27801
    poses: queue.Queue[bytes] = queue.Queue()
    with ExitStack() as stack:
        stack.enter_context(router(port))
        s = stack.enter_context(client(port))
        proc = stack.enter_context(process(
            ["-m", "services.odometry.node", "--start", "10,20,90", "--connect", endpoint(port)]))
        s.declare_subscriber(keys.pose(), lambda smp: poses.put(smp.payload.to_bytes()))
        assert wait_until(lambda: _alive(s, "odometry"), 30.0), output(proc, 1.0)
        odom, scan = s.declare_publisher(keys.odom()), s.declare_publisher(keys.scan())
        assert wait_until(lambda: scan.matching_status.matching
                          and odom.matching_status.matching, 5.0)

        def pair(seq: int) -> None:
            odom.put(encode(_odom(seq)))
            scan.put(encode(_scan(seq)))

        for seq in range(3):
            pair(seq)
        assert _poses(poses, 3) == [0, 1, 2]
        pair(2 + FAR)  # the hostile pair: before, it stopped every stage for good
        for seq in range(3, 6):
            pair(seq)
        assert _poses(poses, 3) == [3, 4, 5]
        pair(0)  # seq 0 alone: before, the pose went back to the start
        pair(6)
        assert _poses(poses, 1) == [6]
        st = service_status(s, "odometry")["seq_inputs"]
        assert st["ahead"] == {"odom": 1, "scan": 1}
        assert st["late"] == {"odom": 1, "scan": 1} and st["restarts"] == 0

        # A restart the source announces: its alive/simulator token is declared.
        token = s.liveliness().declare_token(keys.alive("simulator"))
        assert wait_until(lambda: _alive(s, "simulator"), 5.0)
        time.sleep(0.3)  # the token reaches the node before the new run's first sample
        pair(0)
        pair(1)
        assert _poses(poses, 2) == [0, 1]
        assert wait_until(lambda: service_status(s, "odometry")["seq_inputs"]["restarts"] == 1, 5.0)
        token.undeclare()


def _report(method: str, seq: int, robot: str = "r1") -> bytes:
    obj = ReportedObject(center=(100.0, 100.0), label="dynamic", confidence=0.9)
    return encode(ObjectReport(robot=robot, seq=seq, stamp=time.time(), method=method,
                               objects=(obj,), compute_ms=1.0))


def test_fusion_takes_only_this_robots_reports_from_live_methods_within_the_window() -> None:
    port = 27802
    tracks: queue.Queue[Tracks] = queue.Queue()
    with ExitStack() as stack:
        stack.enter_context(router(port))
        s = stack.enter_context(client(port))
        proc = stack.enter_context(process(
            ["-m", "services.fusion.node", "--connect", endpoint(port), "--deadline-s", "0.2"]))
        s.declare_subscriber(keys.tracks(),
                             lambda m: tracks.put(decode(m.payload.to_bytes(), expected=Tracks)))
        assert wait_until(lambda: _alive(s, "fusion"), 30.0), output(proc, 1.0)
        token = s.liveliness().declare_token(keys.alive("sta"))
        sta = s.declare_publisher(keys.perception("sta"))
        fake = s.declare_publisher(keys.perception("madeup"))  # never alive on the graph
        assert wait_until(
            lambda: service_status(s, "fusion")["expected_classifiers"] == ["sta"], 5.0)
        assert wait_until(lambda: sta.matching_status.matching
                          and fake.matching_status.matching, 5.0)

        def fused(seq: int) -> Tracks:
            while True:
                msg = tracks.get(timeout=10.0)
                if msg.seq == seq:
                    return msg

        sta.put(_report("sta", FAR))  # before any fused seq: before, it became the start
        for seq in range(3):
            fake.put(_report("madeup", seq))
            sta.put(_report("sta", seq, robot="r2"))  # another robot's, on r1's key
            sta.put(_report("sta", seq))
            assert fused(seq).methods == ("sta",)
        sta.put(_report("sta", 2 + FAR))  # before, this latched fusion for good
        for seq in range(3, 6):
            sta.put(_report("sta", seq))
            assert fused(seq).methods == ("sta",)
        # The status may be read a moment before fusion notes seq 5 as fused.
        assert wait_until(lambda: service_status(s, "fusion")["last_fused_seq"] == 5, 5.0)
        st = service_status(s, "fusion")
        by = st["keys"][keys.perception("*")]["rejected_by"]
        assert by == {"unknown_method": 3, "robot": 3, "ahead": 2}
        assert "madeup" not in st["expected_classifiers"]
        token.undeclare()


def test_a_stage_joining_a_running_stream_learns_its_seq_from_the_source() -> None:
    """Odometry started before the source rejects a first far-ahead pair; one started while
    the source is at seq 5000 (its status) takes 5000 on, and rejects far beyond it."""
    port = 27803
    poses: queue.Queue[bytes] = queue.Queue()
    with ExitStack() as stack:
        stack.enter_context(router(port))
        s = stack.enter_context(client(port))
        s.declare_subscriber(keys.pose(), lambda smp: poses.put(smp.payload.to_bytes()))
        odom, scan = s.declare_publisher(keys.odom()), s.declare_publisher(keys.scan())

        def pair(seq: int) -> None:
            odom.put(encode(_odom(seq)))
            scan.put(encode(_scan(seq)))

        argv = ["-m", "services.odometry.node", "--start", "10,20,90", "--connect",
                endpoint(port)]
        with process(argv) as proc:  # no source yet: the stream starts at 0
            assert wait_until(lambda: _alive(s, "odometry"), 30.0), output(proc, 1.0)
            assert wait_until(lambda: scan.matching_status.matching
                              and odom.matching_status.matching, 5.0)
            pair(FAR)  # before, the first pair was adopted whatever its seq
            pair(0)
            pair(1)
            assert _poses(poses, 2) == [0, 1]
            st = service_status(s, "odometry")["seq_inputs"]
            assert st["ahead"] == {"odom": 1, "scan": 1}, st
        assert wait_until(lambda: not _alive(s, "odometry"), 10.0)  # the first one is gone
        # The source is at seq 5000 when a new odometry joins.
        source = stack.enter_context(
            Node("simulator", NodeConfig(connect=(endpoint(port),)), handle_signals=False))
        source.set_status(published_samples=5000)
        source.announce()
        with process(argv) as proc:
            assert wait_until(lambda: _alive(s, "odometry"), 30.0), output(proc, 1.0)
            assert wait_until(lambda: scan.matching_status.matching
                              and odom.matching_status.matching, 5.0)
            pair(5000 + SEQ_WINDOW + 1)  # beyond the window from the source's seq
            pair(5000)
            pair(5001)
            assert _poses(poses, 2) == [5000, 5001]
            st = service_status(s, "odometry")["seq_inputs"]
            assert st["ahead"] == {"odom": 1, "scan": 1} and st["restarts"] == 0, st
