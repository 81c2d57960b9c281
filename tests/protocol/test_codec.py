"""Codec tier: round trips, foreign decoders, and rejection of bad input with named fields."""

from __future__ import annotations

import contextlib
import math

import msgpack
import msgspec
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import protocol as p

from .samples import every_message


@pytest.mark.parametrize("msg", every_message(), ids=lambda m: m.TYPE)
def test_round_trip(msg: p.Message) -> None:
    assert p.decode(p.encode(msg)) == msg


def test_every_message_type_has_a_sample() -> None:
    assert {m.TYPE for m in every_message()} == set(p.MESSAGE_TYPES)


@pytest.mark.parametrize("msg", every_message(), ids=lambda m: m.TYPE)
def test_plain_msgpack_reads_every_message(msg: p.Message) -> None:
    # A user's own code with nothing but msgpack must see the header and plain arrays.
    raw = msgpack.unpackb(p.encode(msg), raw=False)
    assert raw["v"] == p.SCHEMA_VERSION
    assert raw["type"] == msg.TYPE
    assert (raw["robot"], raw["seq"], raw["stamp"]) == ("r1", 7, 0.7)
    for value in raw.values():
        assert isinstance(value, int | float | str | list | dict | bool | type(None))


@pytest.mark.parametrize("msg", every_message(), ids=lambda m: m.TYPE)
def test_expected_type_is_enforced(msg: p.Message) -> None:
    other = p.Odometry if not isinstance(msg, p.Odometry) else p.Pose
    with pytest.raises(p.ProtocolError, match="field 'type': expected"):
        p.decode(p.encode(msg), expected=other)


def _tamper(msg: p.Message, **changes: object) -> bytes:
    raw = msgpack.unpackb(p.encode(msg), raw=False)
    raw.update(changes)
    return msgpack.packb(raw)


def _scan() -> p.Scan:
    return next(m for m in every_message() if isinstance(m, p.Scan))


@pytest.mark.parametrize(
    ("changes", "fragment"),
    [
        ({"v": 2}, "field 'v': unknown schema version 2"),
        ({"v": "1"}, "field 'v': missing or not an integer"),
        ({"type": "Bogus"}, "field 'type': unknown message type 'Bogus'"),
        ({"seq": 1.5}, "field 'Scan.seq': expected an integer"),
        ({"seq": True}, "field 'Scan.seq': expected an integer"),
        ({"robot": 3}, "field 'Scan.robot': expected a string"),
        ({"stamp": float("nan")}, "field 'Scan.stamp': NaN is not allowed"),
        ({"ranges": [1.0, float("nan"), 2.0]}, "field 'Scan.ranges[1]': NaN is not allowed"),
        ({"ranges": [1.0, -float("inf"), 2.0]}, "field 'Scan.ranges[1]': -inf is not allowed"),
        ({"ranges": [1.0, "x", 2.0]}, "field 'Scan.ranges[1]': expected a number, got str"),
        ({"ranges": [[1.0], 2.0, 3.0]}, "field 'Scan.ranges[0]': expected a number, got array"),
        ({"ranges": [1.0, 2.0]}, "field 'Scan': Scan: ranges has 2 beams"),
        ({"bearings_rad": [0.0, float("inf"), 1.0]},
         "field 'Scan.bearings_rad[1]': must be finite"),
        ({"max_range": float("inf")}, "field 'Scan.max_range': must be finite"),
        ({"ranges": 5}, "field 'Scan.ranges': expected an array"),
    ],
)
def test_bad_fields_are_named(changes: dict[str, object], fragment: str) -> None:
    with pytest.raises(p.ProtocolError) as info:
        p.decode(_tamper(_scan(), **changes))
    assert fragment in str(info.value)


def test_missing_field_is_named() -> None:
    raw = msgpack.unpackb(p.encode(_scan()), raw=False)
    del raw["ranges"]
    with pytest.raises(p.ProtocolError, match="field 'Scan.ranges': missing"):
        p.decode(msgpack.packb(raw))


def test_nested_field_path_is_named() -> None:
    feats = next(m for m in every_message() if isinstance(m, p.Features))
    raw = msgpack.unpackb(p.encode(feats), raw=False)
    raw["objects"][1]["endpoints"][0] = [1.0]
    with pytest.raises(p.ProtocolError, match=r"Features\.objects\[1\]\.endpoints\[0\]"):
        p.decode(msgpack.packb(raw))


def test_oversized_array_is_rejected() -> None:
    n = 250_000
    data = _tamper(_scan(), ranges=[1.0] * n, bearings_rad=[0.0] * n)
    # 4.5 MB: over the Scan's byte budget, refused before parsing (tests/protocol/test_budgets)
    with pytest.raises(p.ProtocolError, match="payload of Scan: 4500133 bytes exceeds") as err:
        p.decode(data)
    assert err.value.reason == "too_large"
    feats = next(m for m in every_message() if isinstance(m, p.Features))
    raw = msgpack.unpackb(p.encode(feats), raw=False)
    raw["objects"][0]["beams"] = list(range(n))
    with pytest.raises(p.ProtocolError, match=r"Features\.objects\[0\]\.beams': 250000 elem"):
        p.decode(msgpack.packb(raw))


def test_unknown_extra_keys_are_ignored() -> None:
    # Forward compatibility inside one major version: a newer minor may add fields.
    assert p.decode(_tamper(_scan(), future_field=[1, 2])) == _scan()


def test_inf_is_legal_only_where_declared() -> None:
    assert math.isinf(p.decode(p.encode(_scan())).ranges[1])
    pw = p.PointWindow(robot="r1", seq=0, stamp=0.0, points=np.array([[1.0, 0, 0, 0]]))
    with pytest.raises(p.ProtocolError, match=r"PointWindow.points\[0\]\[0\]': must be finite"):
        p.decode(_tamper(pw, points=[[math.inf, 0.0, 0.0, 0.0]]))
    feats = next(m for m in every_message() if isinstance(m, p.Features))
    raw = msgpack.unpackb(p.encode(feats), raw=False)
    raw["objects"][0]["slope"] = math.nan
    with pytest.raises(p.ProtocolError, match=r"Features.objects\[0\].slope': NaN is not"):
        p.decode(msgpack.packb(raw))


def test_a_producer_cannot_build_what_receivers_reject() -> None:
    with pytest.raises(ValueError, match="points: must be finite"):
        p.PointWindow(robot="r1", seq=0, stamp=0.0, points=np.array([[np.inf, 0, 0, 0]]))
    with pytest.raises(ValueError, match="bearings_rad: must be finite"):
        p.Scan(robot="r1", seq=0, stamp=0.0, ranges=np.ones(1), bearings_rad=np.array([np.inf]))
    with pytest.raises(ValueError, match="ranges: NaN"):
        p.Scan(robot="r1", seq=0, stamp=0.0, ranges=np.array([np.nan]), bearings_rad=np.zeros(1))
    with pytest.raises(ValueError, match="points: expected shape Nx4"):
        p.PointWindow(robot="r1", seq=0, stamp=0.0, points=np.zeros((3, 3)))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=512))
def test_arbitrary_bytes_raise_only_protocol_error(data: bytes) -> None:
    with contextlib.suppress(p.ProtocolError):
        p.decode(data)


_scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**63), max_value=2**64 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
    st.binary(max_size=8),
)
_values = st.recursive(
    _scalars,
    lambda inner: st.lists(inner, max_size=5)
    | st.dictionaries(st.text(max_size=6), inner, max_size=5),
    max_leaves=25,
)


@st.composite
def _plausible_maps(draw: st.DrawFn) -> dict[str, object]:
    # Start from a valid message and corrupt it, so the fuzzer reaches deep validation paths.
    base = draw(st.sampled_from(every_message()))
    raw: dict[str, object] = msgpack.unpackb(p.encode(base), raw=False)
    for key in draw(st.lists(st.sampled_from(sorted(raw)), max_size=3)):
        if draw(st.booleans()):
            raw[key] = draw(_values)
        else:
            raw.pop(key, None)
    return raw


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(_plausible_maps(), st.dictionaries(st.text(max_size=8), _values, max_size=8)))
def test_arbitrary_maps_raise_only_protocol_error(raw: dict[str, object]) -> None:
    try:
        data = msgpack.packb(raw)
    except (OverflowError, TypeError, ValueError):
        return  # not encodable by msgpack at all, so it cannot arrive on the wire
    try:
        msg = p.decode(data)
    except p.ProtocolError:
        return
    assert isinstance(msg, p.Message)
    assert p.decode(p.encode(msg)) == msg


def _plain(value: object) -> object:
    if isinstance(value, msgspec.Struct):
        return {name: _plain(getattr(value, name)) for name in value.__struct_fields__}
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


@pytest.mark.parametrize("msg", every_message(), ids=lambda m: m.TYPE)
def test_the_bytes_are_plain_msgpack_of_the_documented_map(msg: p.Message) -> None:
    # The wire is msgpack.packb of {"v", "type", header, fields in declaration order}: byte
    # for byte what the codec wrote before it ran on msgspec, and what any msgpack writer makes.
    body = {"v": p.SCHEMA_VERSION, "type": msg.TYPE, **_plain(msg)}  # type: ignore[dict-item]
    assert p.encode(msg) == msgpack.packb(body, use_bin_type=True)


def test_a_point_window_reads_the_same_whoever_wrote_it() -> None:
    # Another writer's rows (ints, keys in another order, no v first) take the careful path:
    # the same message as our own encoder's.
    pw = p.PointWindow(robot="r1", seq=3, stamp=0.5,
                       points=np.array([[1.0, 2.0, 3.0, 11.0], [4.0, -5.5, 3.0, 12.0]]))
    ours = p.decode(p.encode(pw))
    assert ours == pw and ours.points.dtype == np.float64 and ours.points.flags.writeable
    foreign = msgpack.packb({"points": [[1, 2, 3, 11], [4, -5.5, 3, 12]], "window": 5,
                             "stamp": 0.5, "seq": 3, "robot": "r1", "type": "PointWindow",
                             "v": 1})
    assert p.decode(foreign) == pw
    for bad, fragment in ((math.nan, "NaN is not allowed"), (math.inf, "must be finite")):
        raw = msgpack.unpackb(p.encode(pw), raw=False)
        raw["points"][1][2] = bad
        with pytest.raises(p.ProtocolError, match=rf"PointWindow.points\[1\]\[2\]': {fragment}"):
            p.decode(msgpack.packb(raw))
    many = p.PointWindow(robot="r1", seq=0, stamp=0.0, points=np.arange(4000.0).reshape(-1, 4))
    assert p.decode(p.encode(many)) == many  # 1000 rows: an array16 header
