"""services.fusion.node: per-seq gathering, and the real node process over loopback Zenoh.

Ports 7710-7719 are this file's.
"""

from __future__ import annotations

import json
import queue
import signal
import textwrap
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from typing import Any

import msgpack
import pytest

from protocol import ObjectReport, ReportedObject, Tracks, decode, encode, keys
from protocol.messages import Label
from services.convert import reported_to_detection
from services.fusion.core import Fusion, FusionConfig
from services.fusion.node import FusionNodeConfig, SeqGather, tracks_message
from tests.transport.helpers import (
    client,
    endpoint,
    output,
    process,
    router,
    service_status,
    wait_until,
)
from transport.session import alive_services, query_json

P = (100.0, 100.0)
"""An object two of three classifiers call dynamic."""
Q = (200.0, 200.0)
"""An object only one classifier calls dynamic."""


# ---------------------------------------------------------------------------- pure parts


def test_seq_gather_releases_complete_seqs_at_once_and_others_at_their_deadline() -> None:
    g: SeqGather[str] = SeqGather(deadline_s=0.05)
    assert g.add("a", 0, "a0", now=0.0) and g.add("b", 0, "b0", now=0.01)
    assert [(r.seq, r.why, sorted(r.reports)) for r in g.release({"a", "b"}, 0.01)] == [
        (0, "complete", ["a", "b"])
    ]
    assert g.add("a", 1, "a1", now=1.0)
    assert g.release({"a", "b"}, 1.04) == []
    assert g.time_to_deadline(1.04) == pytest.approx(0.01)
    (ready,) = g.release({"a", "b"}, 1.05)
    assert (ready.seq, ready.why, ready.reports) == (1, "deadline", {"a": "a1"})
    assert not g.add("b", 1, "b1 late", now=1.06) and g.late == 1
    assert g.last_fused == 1 and g.pending == 0


def test_seq_gather_fuses_older_seqs_first_when_a_newer_one_completes() -> None:
    g: SeqGather[str] = SeqGather(deadline_s=10.0)
    g.add("a", 3, "a3", now=0.0)
    g.add("a", 4, "a4", now=0.1)
    assert not g.add("a", 4, "again", now=0.1) and g.duplicates == 1
    g.add("b", 4, "b4", now=0.2)
    out = g.release({"a", "b"}, 0.2)
    assert [(r.seq, r.why) for r in out] == [(3, "superseded"), (4, "complete")]
    # Nobody expected (no live classifier): whatever arrived is complete.
    g.add("c", 5, "c5", now=0.3)
    assert [r.why for r in g.release(set(), 0.3)] == ["complete"]


def test_seq_gather_bounds_what_waits() -> None:
    g: SeqGather[str] = SeqGather(deadline_s=10.0, max_pending=2)
    for seq in range(4):
        g.add("a", seq, "x", now=0.0)
    assert g.pending == 2 and g.overflow == 2
    with pytest.raises(ValueError, match="deadline_s"):
        SeqGather(deadline_s=0.0)
    with pytest.raises(ValueError, match="deadline_s"):
        FusionNodeConfig(deadline_s=-1.0)
    with pytest.raises(ValueError, match="max_pending"):
        FusionNodeConfig(max_pending=0)


def test_tracks_message_survives_the_codec() -> None:
    fusion = Fusion(FusionConfig(vote_rule="majority"))  # one mba vote decides: dynamic
    obj = ReportedObject(center=P, label="dynamic", confidence=0.9)
    fused = fusion.update({"mba": [reported_to_detection(obj)]})
    msg = tracks_message(fused, ["mba"], "r1", 4, 1.5)
    back = decode(encode(msg), expected=Tracks)
    assert back == msg
    assert back.methods == ("mba",) and back.tracks[0].label == "dynamic"
    assert back.tracks[0].position == pytest.approx(P)
    assert len(back.tracks[0].covariance) == 4


# ---------------------------------------------------------------------------- real process


def _report(method: str, seq: int, objects: list[tuple[tuple[float, float], Label]]) -> bytes:
    return encode(ObjectReport(
        robot="r1", seq=seq, stamp=0.0, method=method, compute_ms=1.0,
        objects=tuple(ReportedObject(center=c, label=lab, confidence=0.8) for c, lab in objects),
    ))


VIEWS: dict[str, list[tuple[tuple[float, float], Label]]] = {
    # STA reports only dynamic objects (its silence on Q is a static vote).
    "sta": [(P, "dynamic")],
    "mba": [(P, "dynamic"), (Q, "static")],
    "cba1": [(P, "static"), (Q, "dynamic")],
}


class Classifier:
    """A classifier stand-in on its own session: a real alive token, real encoded reports."""

    def __init__(self, stack: ExitStack, port: int, name: str) -> None:
        self.name = name
        self.session = stack.enter_context(client(port))
        self.token = self.session.liveliness().declare_token(keys.alive(name))
        self.pub = self.session.declare_publisher(keys.perception(name))

    def send(self, seq: int) -> None:
        self.pub.put(_report(self.name, seq, VIEWS[self.name]))


@contextmanager
def fusion_node(port: int, *args: str) -> Iterator[tuple[Any, queue.Queue[Tracks], Any]]:
    """A probe session + the fusion process on a running router; (probe, tracks, process)."""
    got: queue.Queue[Tracks] = queue.Queue()
    with client(port) as probe, process(
        ["-m", "services.fusion.node", "--connect", endpoint(port), *args]
    ) as proc:
        probe.declare_subscriber(
            keys.tracks(), lambda s: got.put(decode(s.payload.to_bytes(), expected=Tracks))
        )
        # Ready once its liveliness token is up: announce() comes after the status fields
        # (the admin queryable answers earlier, while the node still asks the source).
        up = wait_until(lambda: "fusion" in alive_services(probe, timeout_s=0.5), 30.0)
        assert up, output(proc, 1.0)
        yield probe, got, proc


def _status(probe: Any) -> dict[str, Any]:
    return service_status(probe, "fusion")


def _tracks_of(got: queue.Queue[Tracks], seq: int) -> Tracks:
    while True:
        msg = got.get(timeout=10.0)
        if msg.seq == seq:
            return msg


def _label_at(msg: Tracks, where: tuple[float, float]) -> str:
    (track,) = [t for t in msg.tracks
                if abs(t.position[0] - where[0]) + abs(t.position[1] - where[1]) < 5.0]
    return track.label


def test_fusion_node_votes_by_majority_changes_rule_by_admin_and_survives_garbage() -> None:
    port = 7710
    with ExitStack() as stack:
        stack.enter_context(router(port))
        classifiers = [Classifier(stack, port, n) for n in ("sta", "mba", "cba1")]
        # The majority rule by name (the default is the track rule): this test is its votes.
        probe, got, proc = stack.enter_context(fusion_node(port, "--rule", "majority",
                                                           "--deadline-s", "2.0"))
        # Registered classifiers are expected from their token alone, before they publish.
        assert wait_until(lambda: _status(probe)["expected_classifiers"]
                          == ["cba1", "mba", "sta"], 5.0)
        assert wait_until(lambda: all(c.pub.matching_status.matching for c in classifiers),
                          5.0)

        for seq in range(3):
            for c in classifiers:
                c.send(seq)
            msg = _tracks_of(got, seq)
            assert msg.methods == ("cba1", "mba", "sta")
            assert _label_at(msg, P) == "dynamic"  # 2 of 3
            assert _label_at(msg, Q) == "static"  # 1 of 3
        # The long deadline never fired: every seq was complete on the last report. (Status is
        # updated just after the Tracks go out, so give it a moment.)
        assert wait_until(lambda: _status(probe)["fused_complete"] == 3, 5.0)
        st = _status(probe)
        assert (st["fused_complete"], st["fused_by_deadline"], st["rule"]) == (
            3, 0, "majority")

        bad = probe.declare_publisher(keys.perception("x"))
        assert wait_until(lambda: bad.matching_status.matching, 5.0)
        bad.put(b"\xc1 garbage")
        bad.put(msgpack.packb({"v": 1, "type": "ObjectReport", "robot": "r1"}))

        reply = query_json(probe, keys.admin("fusion", "rule") + "?rule=bogus", 2.0)
        assert reply[keys.admin("fusion", "rule")]["ok"] is False
        replies = list(probe.get(keys.admin("fusion", "rule"), payload=b"any", timeout=2.0))
        assert len(replies) == 1 and replies[0].ok is not None
        assert json.loads(replies[0].ok.payload.to_bytes()) == {
            "ok": True, "rule": "any", "previous": "majority"}

        # Label hysteresis (2 decisions) lets Q's track flip to dynamic under "any".
        labels = []
        for seq in range(3, 6):
            for c in classifiers:
                c.send(seq)
            msg = _tracks_of(got, seq)
            assert msg.methods == ("cba1", "mba", "sta")
            labels.append(_label_at(msg, Q))
        assert labels[-1] == "dynamic" and labels[0] == "static"

        assert wait_until(lambda: _status(probe)["fused_complete"] == 6, 5.0)
        st = _status(probe)
        counters = st["keys"][keys.perception("*")]
        assert counters["rejected"] == 2 and counters["received"] == 18
        assert st["rule"] == "any" and st["fused_complete"] == 6
        assert "x" not in st["expected_classifiers"]

        proc.send_signal(signal.SIGTERM)
        log = output(proc, 10.0)
        assert proc.returncode == 0, log


SILENT_CLASSIFIER = textwrap.dedent("""
    import sys, time, zenoh
    from transport.config import profile, to_zenoh
    from protocol import keys
    s = zenoh.open(to_zenoh(profile("client", connect=[sys.argv[1]])))
    token = s.liveliness().declare_token(keys.alive("cba1"))
    print("token up", flush=True)
    time.sleep(120)
""")


def test_fusion_node_stops_waiting_for_a_killed_classifier_and_drops_late_reports() -> None:
    port = 7711
    with ExitStack() as stack:
        stack.enter_context(router(port))
        sta, mba = (Classifier(stack, port, n) for n in ("sta", "mba"))
        silent = stack.enter_context(process(["-c", SILENT_CLASSIFIER, endpoint(port)]))
        assert silent.stdout is not None and silent.stdout.readline().strip() == "token up"
        probe, got, proc = stack.enter_context(
            fusion_node(port, "--rule", "unanimous", "--deadline-s", "0.1"))
        assert wait_until(lambda: _status(probe)["expected_classifiers"]
                          == ["cba1", "mba", "sta"], 5.0)
        assert wait_until(lambda: sta.pub.matching_status.matching
                          and mba.pub.matching_status.matching, 5.0)

        # cba1 is alive but silent: each seq waits for it until the deadline, no longer.
        for seq in range(3):
            sta.send(seq)
            mba.send(seq)
            msg = _tracks_of(got, seq)
            assert msg.methods == ("mba", "sta")
            assert _label_at(msg, P) == "dynamic"  # sta and mba agree
        # Status counts a seq just after its Tracks go out: give it a moment.
        assert wait_until(lambda: _status(probe)["fused_by_deadline"] == 3, 5.0)
        assert _status(probe)["rule"] == "unanimous"

        mba.send(1)  # older than the last fused seq
        assert wait_until(lambda: _status(probe)["late_reports"] == 1, 5.0)

        # SIGKILL: no goodbye; the router drops the token when the lease (1 s) runs out.
        silent.send_signal(signal.SIGKILL)
        assert wait_until(lambda: _status(probe)["expected_classifiers"] == ["mba", "sta"], 2.0)
        for seq in range(3, 6):
            sta.send(seq)
            mba.send(seq)
            assert _tracks_of(got, seq).methods == ("mba", "sta")
        assert wait_until(lambda: _status(probe)["fused_complete"] == 3, 5.0)
        assert _status(probe)["fused_by_deadline"] == 3

        # A classifier that goes away is gone from `methods` at once; tracks keep flowing.
        mba.token.undeclare()
        mba.pub.undeclare()
        for seq in range(6, 9):
            sta.send(seq)
            msg = _tracks_of(got, seq)
            assert msg.methods == ("sta",)
        assert wait_until(lambda: _status(probe)["expected_classifiers"] == ["sta"], 2.0)
        assert _status(probe)["late_reports"] == 1
