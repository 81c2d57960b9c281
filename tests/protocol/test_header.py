"""``decode(data, expected=Header)``: the common header of any message, its body not decoded.

What it must do (protocol/codec.py, module doc): give the header of every valid message;
refuse a bad header, bad msgpack and an over-budget payload with the same reason and the
same named field as the full decode; accept a well-formed body it does not check.
"""

from __future__ import annotations

from typing import Any

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import protocol as p

from .samples import every_message


def _raw(msg: p.Message) -> dict[str, Any]:
    return dict(msgpack.unpackb(p.encode(msg), raw=False))


def _scan() -> dict[str, Any]:
    return _raw(next(m for m in every_message() if isinstance(m, p.Scan)))


@pytest.mark.parametrize("msg", every_message(), ids=lambda m: m.TYPE)
def test_the_header_of_every_message(msg: p.Message) -> None:
    head = p.decode(p.encode(msg), expected=p.Header)
    assert head == p.Header(robot=msg.robot, seq=msg.seq, stamp=msg.stamp, of=msg.TYPE)
    assert p.decode_header(p.encode(msg)) == head


def test_a_map_in_another_order_gives_the_same_header() -> None:
    raw = _scan()
    reordered = dict(reversed(list(raw.items())))  # v and type last: the careful path's order
    head = p.decode_header(msgpack.packb(reordered))
    assert (head.robot, head.seq, head.stamp, head.of) == ("r1", 7, 0.7, "Scan")


@pytest.mark.parametrize(
    ("changes", "fragment"),
    [
        ({"v": 2}, "field 'v': unknown schema version 2"),
        ({"v": "1"}, "field 'v': missing or not an integer"),
        ({"type": "Bogus"}, "field 'type': unknown message type 'Bogus'"),
        ({"type": "Header"}, "field 'type': unknown message type 'Header'"),
        ({"seq": 1.5}, "field 'Scan.seq': expected an integer"),
        ({"seq": True}, "field 'Scan.seq': expected an integer"),
        ({"seq": "7"}, "field 'Scan.seq': expected an integer"),
        ({"robot": 3}, "field 'Scan.robot': expected a string"),
        ({"stamp": float("nan")}, "field 'Scan.stamp': NaN is not allowed"),
        ({"stamp": float("inf")}, "field 'Scan.stamp': must be finite"),
    ],
)
def test_a_bad_header_is_refused_and_named(changes: dict[str, object], fragment: str) -> None:
    raw = {**_scan(), **changes}
    with pytest.raises(p.ProtocolError, match=fragment) as err:
        p.decode(msgpack.packb(raw), expected=p.Header)
    assert err.value.reason == "decode"


@pytest.mark.parametrize("field", ["v", "type", "robot", "seq", "stamp"])
def test_a_missing_header_field_is_refused(field: str) -> None:
    raw = _scan()
    del raw[field]
    with pytest.raises(p.ProtocolError, match=f"'{field}'|\\.{field}'") as err:
        p.decode_header(msgpack.packb(raw))
    assert err.value.reason == "decode"


@pytest.mark.parametrize(
    ("data", "fragment"),
    [
        (b"", "not valid msgpack"),
        (b"\xc1", "not valid msgpack"),
        (msgpack.packb([1, 2, 3]), "expected a msgpack map, got array"),
        (p.encode(every_message()[0])[:-3], "not valid msgpack"),  # truncated body
        (p.encode(every_message()[0]) + b"\x00", "not valid msgpack"),  # trailing bytes
    ],
)
def test_bytes_that_are_not_one_msgpack_map_are_refused(data: bytes, fragment: str) -> None:
    with pytest.raises(p.ProtocolError, match=fragment) as err:
        p.decode_header(data)
    assert err.value.reason == "decode"


def test_not_bytes_is_refused() -> None:
    with pytest.raises(p.ProtocolError, match="payload: expected bytes, got str"):
        p.decode_header("not bytes")  # type: ignore[arg-type]


@pytest.mark.parametrize("reorder", [False, True], ids=["as-encoded", "reordered"])
@pytest.mark.parametrize("cls", list(p.MESSAGE_TYPES.values()), ids=lambda c: c.TYPE)
def test_one_byte_over_the_named_types_budget_is_refused(cls: type[p.Message],
                                                         reorder: bool) -> None:
    raw = _raw(next(m for m in every_message() if type(m) is cls))
    raw["robot"] = ""
    raw["robot"] = "r" * max(0, cls.BUDGET.max_bytes + 1 - len(msgpack.packb(raw)) - 5)
    if reorder:
        raw = dict(reversed(list(raw.items())))
    data = msgpack.packb(raw)
    while len(data) <= cls.BUDGET.max_bytes:
        raw["robot"] += "r"
        data = msgpack.packb(raw)
    budget = cls.BUDGET.max_bytes
    with pytest.raises(p.ProtocolError, match=f"exceeds its budget of {budget}$") as err:
        p.decode_header(data)
    assert err.value.reason == "too_large"


def test_over_the_largest_budget_is_refused_before_parsing() -> None:
    with pytest.raises(p.ProtocolError, match="exceeds its budget") as err:
        p.decode_header(b"\xc1" * (p.codec.MAX_MESSAGE_BYTES + 1))
    assert err.value.reason == "too_large"


def test_the_body_is_walked_but_not_checked() -> None:
    """The documented limit of a header read: a body its type's schema refuses still gives
    its header (the full decode refuses it); one that is not msgpack does not."""
    raw = {**_scan(), "ranges": "not an array"}
    with pytest.raises(p.ProtocolError, match="field 'Scan.ranges'"):
        p.decode(msgpack.packb(raw))
    assert p.decode_header(msgpack.packb(raw)).seq == 7


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_arbitrary_bytes_raise_only_protocol_error(data: bytes) -> None:
    try:
        head = p.decode_header(data)
    except p.ProtocolError:
        return
    assert isinstance(head, p.Header) and head.of in p.MESSAGE_TYPES


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(st.sampled_from(["v", "type", "robot", "seq", "stamp", "x"]),
                       st.one_of(st.none(), st.booleans(),
                                 st.integers(-(2**63), 2**63 - 1), st.floats(),
                                 st.text(max_size=12), st.sampled_from(["Scan", "Tracks"]))))
def test_arbitrary_headers_raise_only_protocol_error(raw: dict[str, object]) -> None:
    data = msgpack.packb(raw)
    try:
        head = p.decode_header(data)
    except p.ProtocolError:
        return
    assert raw.get("v") == 1 and head.seq == raw["seq"] and head.of == raw["type"]
