"""The one msgpack codec: ``encode(msg) -> bytes`` and ``decode(bytes) -> msg``.

Decoding is ``msgspec``'s: msgpack straight into the structs of :mod:`protocol.messages`,
whose annotations are the schema, every type, length and bound checked in C. Every problem
raises :class:`ProtocolError` naming the field path (``Features.objects[2].center``) and what
is wrong. Unknown map keys are ignored so that a newer minor revision can add fields; an
unknown ``v`` (major version) is an error.

The bytes are those of one plain msgpack map ``{"v": 1, "type": NAME, robot, seq, stamp,
fields...}`` in declaration order, numpy arrays as arrays of float64: exactly what
``msgpack.packb`` of that map gives, so any msgpack library reads them.

Budgets before work (issue #16): every type has a :class:`~protocol.messages.Budget`. The
payload's length is checked against its type's ``max_bytes`` before anything is parsed (the
expected type's, or the type the header names), and the decoded message's
:meth:`~protocol.messages.Message.elements` against ``max_elements`` right after msgspec's C
decode, before any receiver iterates. A rejection says why in :attr:`ProtocolError.reason`:
``too_large``, ``too_many_elements`` or ``decode`` (anything else wrong), which the runtime
counts per reason (decision: docs/decisions/message-budgets.md).

Header only: ``decode(data, expected=Header)`` (:func:`decode_header`) reads ``v``,
``type``, ``robot``, ``seq`` and ``stamp`` of a message of any type, each checked as the
full decode checks it, and the payload against its type's byte budget; msgspec walks the
rest of the map in C without building it (so it must still be well-formed msgpack), but
the body is not checked against its schema nor its elements counted: for a node that only
needs the ``seq`` (decision: docs/decisions/perf-lockstep.md).
"""

from __future__ import annotations

import math
import re
from typing import Any, TypeVar, Union

import msgpack
import msgspec
import numpy as np

from .limits import MAX_MESSAGE_BYTES
from .messages import (
    MAX_ARRAY_LEN,
    MAX_MAP_LEN,
    MESSAGE_TYPES,
    SCHEMA_VERSION,
    Finite,
    Header,
    Message,
)

if max(cls.BUDGET.max_bytes for cls in MESSAGE_TYPES.values()) != MAX_MESSAGE_BYTES:
    raise ImportError("protocol.limits.MAX_MESSAGE_BYTES must be the largest type's byte budget")

M = TypeVar("M", bound=Message)

__all__ = ["MAX_ARRAY_LEN", "MAX_MESSAGE_BYTES", "ProtocolError", "decode", "decode_header",
           "encode", "unpack"]


class ProtocolError(ValueError):
    """A message that cannot be decoded, does not match its schema or exceeds its budget.

    ``reason`` names the kind for the counters: ``too_large`` (payload bytes over budget),
    ``too_many_elements`` (array elements over budget) or ``decode`` (anything else)."""

    def __init__(self, message: str, reason: str = "decode") -> None:
        super().__init__(message)
        self.reason = reason


def _enc_hook(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"cannot encode {type(value).__name__}")


_ENCODER = msgspec.msgpack.Encoder(enc_hook=_enc_hook)
_VERSION_ENTRY = msgpack.packb("v") + msgpack.packb(SCHEMA_VERSION)
_MAX_FIXMAP = 15

for _cls in MESSAGE_TYPES.values():  # the header trick of encode() needs a fixmap
    assert len(_cls.__struct_fields__) + 2 <= _MAX_FIXMAP, _cls


def encode(msg: Message) -> bytes:
    """Serialise a message to one msgpack map with ``v`` and ``type`` first."""
    body = _ENCODER.encode(msg)
    # msgspec writes a fixmap whose first entry is the tag ``type``; ``v`` goes before it.
    return bytes((body[0] + 1,)) + _VERSION_ENTRY + body[1:]


class _Header(msgspec.Struct, gc=False):
    v: Any = None
    type: Any = None


_HEADER = msgspec.msgpack.Decoder(_Header)


class _HeaderFields(msgspec.Struct, frozen=True, gc=False):
    """The common header with ``v`` and ``type``, typed as :class:`Message` types them."""

    v: int
    type: str
    robot: str
    seq: int
    stamp: Finite


_HEADER_FIELDS = msgspec.msgpack.Decoder(_HeaderFields)
_DECODERS = {name: msgspec.msgpack.Decoder(cls) for name, cls in MESSAGE_TYPES.items()}
_ANY: msgspec.msgpack.Decoder[Any] = msgspec.msgpack.Decoder(
    Union[tuple(MESSAGE_TYPES.values())]  # type: ignore[arg-type]  # noqa: UP007
)


_TYPE_ENTRY = msgpack.packb("type")


def _named_type(data: bytes | bytearray | memoryview) -> type[Message] | None:
    """The type encode()'s header names (``v`` then ``type`` first), read off the bytes."""
    if data[4:9] != _TYPE_ENTRY or len(data) < 10 or not 0xA0 <= data[9] <= 0xBF:
        return None
    name = bytes(data[10:10 + data[9] - 0xA0])
    return MESSAGE_TYPES.get(name.decode("ascii", "replace"))


def _check_bytes(data: bytes | bytearray | memoryview, cls: type[Message] | None) -> None:
    limit = MAX_MESSAGE_BYTES if cls is None else cls.BUDGET.max_bytes
    if len(data) > limit:
        what = "payload" if cls is None else f"payload of {cls.TYPE}"
        raise ProtocolError(f"{what}: {len(data)} bytes exceeds its budget of {limit}",
                            reason="too_large")


def _check_elements(msg: Message) -> Message:
    limit = msg.BUDGET.max_elements
    if limit == 0:
        return msg
    n = msg.elements()
    if n > limit:
        raise ProtocolError(
            f"{msg.TYPE}: {n} array elements in all exceeds its budget of {limit}",
            reason="too_many_elements")
    return msg


def decode(data: bytes | bytearray | memoryview, expected: type[M] | None = None) -> Any:
    """Parse and validate one message; with `expected`, its type must be that class.

    The payload's length is checked against the type's byte budget before parsing, the
    decoded message's array elements against its element budget (module doc). With
    `expected` :class:`~protocol.messages.Header`, :func:`decode_header`."""
    if expected is Header:
        return decode_header(data)
    if not isinstance(data, bytes | bytearray | memoryview):
        raise ProtocolError(f"payload: expected bytes, got {type(data).__name__}")
    fast = data[1:4] == _VERSION_ENTRY and 0x80 <= data[0] <= 0x8F
    _check_bytes(data, expected or (_named_type(data) if fast else None))
    # Fast path, one pass: a map that starts with v = 1, as encode() writes it, goes straight
    # to msgspec, which dispatches on ``type``. Anything else, and any failure, takes the
    # careful path, which finds and names the problem.
    if fast:
        try:
            msg = _ANY.decode(data)
        except Exception:
            pass
        else:
            if expected is None or type(msg) is expected:
                return _check_elements(msg)
    return _check_elements(_decode_carefully(data, expected))


def decode_header(data: bytes | bytearray | memoryview) -> Header:
    """The header of one message of any type, without decoding its body (module doc).

    The payload's length is checked against the byte budget of the type it names first;
    ``v`` must be this build's, ``type`` a known one, ``robot``, ``seq`` and ``stamp`` as
    :class:`~protocol.messages.Message` has them. Anything wrong raises the
    :class:`ProtocolError` the full decode would (it names the problem: the cold path)."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise ProtocolError(f"payload: expected bytes, got {type(data).__name__}")
    fast = data[1:4] == _VERSION_ENTRY and 0x80 <= data[0] <= 0x8F
    _check_bytes(data, _named_type(data) if fast else None)
    try:
        head = _HEADER_FIELDS.decode(data)
    except Exception:
        head = None
    if head is not None and head.v == SCHEMA_VERSION:
        cls = MESSAGE_TYPES.get(head.type)
        if cls is not None:
            if not fast:
                _check_bytes(data, cls)
            return Header(robot=head.robot, seq=head.seq, stamp=head.stamp, of=head.type)
    # Cold path: the careful decode finds and names what is wrong (it checks a superset).
    msg = _check_elements(_decode_carefully(data, None))
    return Header(robot=msg.robot, seq=msg.seq, stamp=msg.stamp, of=msg.TYPE)


def _decode_carefully(data: bytes | bytearray | memoryview, expected: type[M] | None) -> Any:
    """The header first (``v``, ``type``, wherever they are in the map), then the body."""
    try:
        head = _HEADER.decode(data)
    except msgspec.ValidationError as exc:
        raise ProtocolError(f"payload: {_payload_problem(str(exc))}") from None
    except Exception as exc:  # DecodeError, RecursionError on absurd nesting ...
        raise ProtocolError(f"payload: not valid msgpack ({type(exc).__name__}: {exc})") from None
    version = head.v
    if isinstance(version, bool) or not isinstance(version, int):
        raise ProtocolError(f"field 'v': missing or not an integer (got {version!r})")
    if version != SCHEMA_VERSION:
        raise ProtocolError(
            f"field 'v': unknown schema version {version} (this build speaks {SCHEMA_VERSION})"
        )
    type_name = head.type
    decoder = _DECODERS.get(type_name) if isinstance(type_name, str) else None
    if decoder is None:
        raise ProtocolError(f"field 'type': unknown message type {type_name!r}")
    if expected is not None and type_name != expected.TYPE:
        raise ProtocolError(f"field 'type': expected {expected.TYPE}, got {type_name}")
    _check_bytes(data, MESSAGE_TYPES[type_name])
    try:
        return decoder.decode(data)
    except msgspec.ValidationError as exc:
        raise ProtocolError(_explain(str(exc), data, type_name)) from None
    except Exception as exc:  # DecodeError past the header: bad UTF-8, truncated body ...
        raise ProtocolError(f"payload: not valid msgpack ({type(exc).__name__}: {exc})") from None


def unpack(data: bytes | bytearray | memoryview) -> dict[str, Any]:
    """msgpack bytes to a plain map, with size limits; no schema check."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise ProtocolError(f"payload: expected bytes, got {type(data).__name__}")
    _check_bytes(data, None)
    try:
        raw = msgpack.unpackb(
            bytes(data),
            raw=False,
            strict_map_key=True,
            max_array_len=MAX_ARRAY_LEN,
            max_map_len=MAX_MAP_LEN,
            max_str_len=1_000_000,
            max_bin_len=MAX_MESSAGE_BYTES,
        )
    except Exception as exc:  # msgpack raises a zoo of types for bad bytes
        raise ProtocolError(f"payload: not valid msgpack ({type(exc).__name__}: {exc})") from exc
    if not isinstance(raw, dict):
        raise ProtocolError(f"payload: expected a msgpack map, got {type(raw).__name__}")
    return raw


# ------------------------------------------------------------------ error messages (cold path)

_AT = re.compile(r"^(?P<what>.*?)(?: - at `(?P<path>[^`]*)`(?: in `(?P<within>[^`]*)`)?)?$",
                 re.DOTALL)
_MISSING = re.compile(r"^Object missing required field `(?P<name>[^`]*)`$")
_OWN_FIELD = re.compile(r"^(?P<name>[a-z_][a-z0-9_]*): (?P<what>.*)$", re.DOTALL)
_EXPECTED = re.compile(r"^Expected `(?P<want>[^`]*)`(?:, got `(?P<got>[^`]*)`)?(?P<rest>.*)$")
_LENGTH = re.compile(r"^ of length (?P<op><=|>=)? ?(?P<n>\d+)(?:, got (?P<got>\d+))?$")
_STEP = re.compile(r"\.(?P<name>[A-Za-z_][A-Za-z0-9_]*)|\[(?P<index>\d+)\]")
_WANT = {"int": "an integer", "float": "a number", "str": "a string", "bool": "true/false",
         "array": "an array", "object": "a map"}


def _payload_problem(text: str) -> str:
    what = (_AT.match(text) or _AT.match("")).group("what")  # type: ignore[union-attr]
    if what.startswith("Expected `object`"):
        got = what.partition("got `")[2].rstrip("`") or "something else"
        return f"expected a msgpack map, got {got}"
    return f"not valid msgpack ({text})"


def _explain(text: str, data: bytes | bytearray | memoryview, type_name: str) -> str:
    """msgspec's ``ValidationError`` text as ``field 'Type.path': what is wrong``."""
    m = _AT.match(text)
    what, at = (m.group("what"), m.group("within") or m.group("path")) if m else (text, None)
    path = type_name + (at[1:] if at else "")
    missing = _MISSING.match(what)
    if missing:
        return f"field '{path}.{missing.group('name')}': missing"
    own = _OWN_FIELD.match(what)  # a __post_init__ check: "ranges: NaN is not allowed"
    if own:
        return f"field '{path}.{own.group('name')}': {own.group('what')}"
    return f"field '{path}': {_problem(what, data, at)}"


def _problem(what: str, data: bytes | bytearray | memoryview, at: str | None) -> str:
    exp = _EXPECTED.match(what)
    if exp is None:
        return what
    want, got, rest = exp.group("want"), exp.group("got"), exp.group("rest")
    if want == "float" and rest.strip().startswith(("<=", ">=")):
        value = _value_at(data, at)
        if isinstance(value, float) and math.isnan(value):
            return "NaN is not allowed"
        return "-inf is not allowed" if value == -math.inf else "must be finite"
    length = _LENGTH.match(rest)
    if length:
        n = int(length.group("n"))
        if length.group("op") == "<=":
            value = _value_at(data, at)
            size = len(value) if isinstance(value, list | dict) else "too many"
            return f"{size} elements exceeds {n}"
        return f"expected {n} elements, got {length.group('got')}"
    if got is not None:
        return f"expected {_WANT.get(want, want)}, got {got}"
    return what


def _value_at(data: bytes | bytearray | memoryview, at: str | None) -> Any:
    """The raw value at a msgspec path (``$.objects[2].center``), or None."""
    try:
        value: Any = msgpack.unpackb(bytes(data), raw=False, strict_map_key=False)
        for step in _STEP.finditer((at or "$")[1:]):
            name, index = step.group("name"), step.group("index")
            value = value[name] if name is not None else value[int(index)]
        return value
    except Exception:
        return None
