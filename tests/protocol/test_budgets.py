"""Issue #16 item 2: every message type's budget (payload bytes, total array elements) is
checked before any per-element work (CBA's own budget: tests/classifiers/test_cba_budgets.py).

The largest message each producer of the graph can send at ``MAX_BEAMS`` passes; the probe's
hostile payloads (tests/protocol/hostile.py) are refused with their reason
(decision: docs/decisions/message-budgets.md).
"""

from __future__ import annotations

from typing import Any

import msgpack
import msgspec
import numpy as np
import pytest

import protocol as p
from protocol.messages import MAX_BEAMS, MAX_MAP_LEN

from . import hostile
from .samples import every_message

pytestmark = pytest.mark.timeout(120)

def _reason(data: bytes, expected: type[p.Message] | None = None) -> str:
    with pytest.raises(p.ProtocolError) as err:
        p.decode(data, expected=expected)
    return err.value.reason


def _count(value: Any, key: str | None = None) -> int:
    """Array lengths at every depth and the length of a track's ``votes`` map."""
    if isinstance(value, list):
        return len(value) + sum(_count(v) for v in value)
    if isinstance(value, dict):
        own = len(value) if key == "votes" else 0
        return own + sum(_count(v, k) for k, v in value.items())
    return 0


def test_scenario_beam_cap_is_the_wires() -> None:
    from sim.scenario import MAX_BEAMS as SIM_MAX_BEAMS

    assert SIM_MAX_BEAMS == MAX_BEAMS


@pytest.mark.parametrize("msg", every_message(), ids=lambda m: m.TYPE)
def test_elements_counts_every_array_at_every_depth(msg: p.Message) -> None:
    raw = msgpack.unpackb(p.encode(msg), raw=False)
    assert msg.elements() == _count(raw)


def _largest() -> list[p.Message]:
    """What each producer can send at the caps: MAX_BEAMS beams, one object per beam, every
    optional field set (its largest encoding: a track id needs 9 bytes at 2**63 - 1)."""
    b = MAX_BEAMS
    head: dict[str, Any] = {"robot": "r1", "seq": 10**9, "stamp": 1.7e9}
    big = float(np.finfo(float).max)
    feat = p.Feature(center=(1.1, 2.2), endpoints=((1.1, 2.2), (3.3, 4.4)), slope=0.1,
                     intercept=5.5, beams=(b - 1,))
    obj = p.ReportedObject(center=(1.1, 2.2), label="dynamic", confidence=0.5,
                           endpoints=((1.1, 2.2), (3.3, 4.4)), beams=(b - 1,), track=2**63 - 1,
                           velocity=(0.1, 0.2))
    track = p.Track(id=10**6, label="dynamic", confidence=0.5,
                    votes={m: "dynamic" for m in ("sta", "mba", "cba1", "cba2", "kf")},
                    position=(1.1, 2.2), velocity=(0.1, 0.2),
                    covariance=((1.1, 0.1, 0.1, 0.1),) * 4, state="confirmed")
    truth = p.TruthObject(id="walker-1", dynamic=True, velocity=(1.0, 2.0),
                          polygon=((1.1, 2.2),) * 8)
    return [
        p.Scan(**head, ranges=np.full(b, big), bearings_rad=np.full(b, big)),
        p.PointWindow(**head, points=np.full((50_000, 4), 1234.5678)),
        p.Features(**head, objects=(feat,) * b),
        p.ObjectReport(**head, method="cba2", objects=(obj,) * b, compute_ms=1.5),
        p.Tracks(**head, methods=("sta", "mba", "cba1", "cba2", "kf"),
                 tracks=(track,) * 10_000, compute_ms=1.5),
        p.GroundTruth(**head, objects=(truth,) * 1000, beam_owner=("walker-1",) * b),
        p.Pose(**head, x=big, y=big, theta_rad=big, speed=big, omega_rad=big),
        p.Odometry(**head, d_forward=big, d_theta_rad=big),
        p.VelocityCommand(**head, speed=big, omega_rad=big, reason="x" * 200),
    ]


@pytest.mark.parametrize("msg", _largest(), ids=lambda m: m.TYPE)
def test_the_largest_message_the_graph_sends_is_within_its_budget(msg: p.Message) -> None:
    data = p.encode(msg)
    assert len(data) <= msg.BUDGET.max_bytes
    assert msg.elements() <= msg.BUDGET.max_elements or msg.BUDGET.max_elements == 0
    assert p.decode(data, expected=type(msg)) == msg


@pytest.mark.parametrize("cls", list(p.MESSAGE_TYPES.values()), ids=lambda c: c.TYPE)
def test_one_byte_over_the_budget_is_refused_before_parsing(cls: type[p.Message]) -> None:
    sample = next(m for m in every_message() if type(m) is cls)
    raw = msgpack.unpackb(p.encode(sample), raw=False)
    raw["robot"] = ""
    pad = cls.BUDGET.max_bytes + 1 - len(msgpack.packb(raw))
    raw["robot"] = "r" * (pad - 5)  # a str8/16/32 header: 2, 3 or 5 bytes
    data = msgpack.packb(raw)
    while len(data) <= cls.BUDGET.max_bytes:
        raw["robot"] += "r"
        data = msgpack.packb(raw)
    assert _reason(data, cls) == "too_large"
    assert _reason(data) == "too_large"  # the type the header names, without `expected`
    assert _reason(b"\xc1" * (cls.BUDGET.max_bytes + 1), cls) == "too_large"  # not even msgpack


def test_the_probes_are_refused_with_their_reason() -> None:
    assert _reason(hostile.big_features(), p.Features) == "too_large"
    assert _reason(hostile.big_report("madeup"), p.ObjectReport) == "too_large"
    assert _reason(hostile.many_element_features(), p.Features) == "too_many_elements"
    # 20,000 and 50,000 points are within the wire's budget: CBA's own budget refuses them
    assert len(p.decode(hostile.big_window(20_000), p.PointWindow).points) == 20_000
    assert len(p.decode(hostile.big_window(50_000), p.PointWindow).points) == 50_000
    assert _reason(hostile.big_window(50_001), p.PointWindow) == "decode"  # the array limit


def test_a_votes_map_counts_toward_the_elements() -> None:
    track = next(m for m in every_message() if isinstance(m, p.Tracks)).tracks[0]
    crowded = msgspec.structs.replace(
        track, votes={str(i): "static" for i in range(MAX_MAP_LEN)})
    many = p.Tracks(robot="r1", seq=1, stamp=0.0, methods=(), tracks=(crowded,) * 41)
    assert many.elements() > p.Tracks.BUDGET.max_elements
    assert _reason(p.encode(many), p.Tracks) == "too_many_elements"


def test_a_body_that_is_not_valid_msgpack_past_a_good_header_is_a_protocol_error() -> None:
    # Found by the fault test: bad UTF-8 after a valid header escaped as msgspec.DecodeError.
    raw = msgpack.packb({"type": "Pose", "v": 1, "robot": "r1", "seq": 1, "stamp": 0.0})
    bad = raw.replace(b"\xa2r1", b"\xa2\xff\xfe")
    assert _reason(bad, p.Pose) == "decode"
