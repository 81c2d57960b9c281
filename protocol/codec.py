"""The one msgpack codec: ``encode(msg) -> bytes`` and ``decode(bytes) -> msg``.

Decoding validates against the dataclass annotations in :mod:`protocol.messages`, so a schema
is written once. Every problem raises :class:`ProtocolError` naming the field path
(``Features.objects[2].center``) and what is wrong. Unknown map keys are ignored so that a
newer minor revision can add fields; an unknown ``v`` (major version) is an error.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from functools import cache
from typing import Any, Literal, TypeVar, get_args, get_origin

import msgpack
import numpy as np

from .messages import MESSAGE_TYPES, SCHEMA_VERSION, Message

MAX_MESSAGE_BYTES = 16 * 1024 * 1024
MAX_ARRAY_LEN = 200_000
"""No array on the wire may hold more elements (beams, points, objects)."""

M = TypeVar("M", bound=Message)


class ProtocolError(ValueError):
    """A message that cannot be decoded or does not match its schema."""


def encode(msg: Message) -> bytes:
    """Serialise a message to one msgpack map with ``v`` and ``type`` added."""
    body: dict[str, Any] = {"v": SCHEMA_VERSION, "type": msg.TYPE}
    for f in dataclasses.fields(msg):
        body[f.name] = _to_wire(getattr(msg, f.name))
    return msgpack.packb(body, use_bin_type=True)


def _to_wire(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _to_wire(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, tuple | list):
        return [_to_wire(v) for v in value]
    if isinstance(value, dict):
        return {k: _to_wire(v) for k, v in value.items()}
    if isinstance(value, np.generic):
        return value.item()
    return value


def decode(data: bytes | bytearray | memoryview, expected: type[M] | None = None) -> Any:
    """Parse and validate one message; with `expected`, its type must be that class."""
    raw = unpack(data)
    version = raw.get("v")
    if isinstance(version, bool) or not isinstance(version, int):
        raise ProtocolError(f"field 'v': missing or not an integer (got {version!r})")
    if version != SCHEMA_VERSION:
        raise ProtocolError(
            f"field 'v': unknown schema version {version} (this build speaks {SCHEMA_VERSION})"
        )
    type_name = raw.get("type")
    cls = MESSAGE_TYPES.get(type_name) if isinstance(type_name, str) else None
    if cls is None:
        raise ProtocolError(f"field 'type': unknown message type {type_name!r}")
    if expected is not None and cls is not expected:
        raise ProtocolError(f"field 'type': expected {expected.TYPE}, got {type_name}")
    return _build(cls, raw, cls.TYPE)


def unpack(data: bytes | bytearray | memoryview) -> dict[str, Any]:
    """msgpack bytes to a plain map, with size limits; no schema check."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise ProtocolError(f"payload: expected bytes, got {type(data).__name__}")
    if len(data) > MAX_MESSAGE_BYTES:
        raise ProtocolError(f"payload: {len(data)} bytes exceeds {MAX_MESSAGE_BYTES}")
    try:
        raw = msgpack.unpackb(
            bytes(data),
            raw=False,
            strict_map_key=True,
            max_array_len=MAX_ARRAY_LEN,
            max_map_len=10_000,
            max_str_len=1_000_000,
            max_bin_len=MAX_MESSAGE_BYTES,
        )
    except Exception as exc:  # msgpack raises a zoo of types for bad bytes
        raise ProtocolError(f"payload: not valid msgpack ({type(exc).__name__}: {exc})") from exc
    if not isinstance(raw, dict):
        raise ProtocolError(f"payload: expected a msgpack map, got {type(raw).__name__}")
    return raw


@cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _build(cls: type, raw: Any, path: str) -> Any:
    if not isinstance(raw, dict):
        raise ProtocolError(f"field '{path}': expected a map, got {type(raw).__name__}")
    hints = _hints(cls)
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        sub = f"{path}.{f.name}"
        if f.name not in raw:
            has_default = (
                f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
            )
            if has_default and "shape" not in f.metadata:
                continue
            raise ProtocolError(f"field '{sub}': missing")
        kwargs[f.name] = _convert(hints[f.name], raw[f.name], sub, f.metadata)
    try:
        return cls(**kwargs)
    except ValueError as exc:
        raise ProtocolError(f"field '{path}': {exc}") from exc


def _convert(tp: Any, value: Any, path: str, meta: Any = None) -> Any:
    meta = meta or {}
    origin = get_origin(tp)
    if tp is np.ndarray:
        return _array(value, path, meta.get("shape", (None,)), meta.get("allow_inf", False))
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ProtocolError(f"field '{path}': expected a number, got {type(value).__name__}")
        value = float(value)
        if math.isnan(value):
            raise ProtocolError(f"field '{path}': NaN is not allowed")
        if math.isinf(value) and not meta.get("allow_inf", False):
            raise ProtocolError(f"field '{path}': must be finite")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ProtocolError(f"field '{path}': expected an integer, got {type(value).__name__}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ProtocolError(f"field '{path}': expected true/false, got {type(value).__name__}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ProtocolError(f"field '{path}': expected a string, got {type(value).__name__}")
        return value
    if origin is Literal:
        allowed = get_args(tp)
        if value not in allowed or not isinstance(value, str):
            raise ProtocolError(f"field '{path}': {value!r} is not one of {list(allowed)}")
        return value
    if origin in (typing.Union, types.UnionType):
        args = get_args(tp)
        if value is None:
            if type(None) in args:
                return None
            raise ProtocolError(f"field '{path}': must not be null")
        inner = [a for a in args if a is not type(None)]
        if len(inner) != 1:
            raise TypeError(f"unsupported union at {path}: {tp}")
        return _convert(inner[0], value, path, meta)
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, list):
            raise ProtocolError(f"field '{path}': expected an array, got {type(value).__name__}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{path}[{i}]", meta) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ProtocolError(
                f"field '{path}': expected {len(args)} elements, got {len(value)}"
            )
        return tuple(
            _convert(a, v, f"{path}[{i}]", meta)
            for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    if origin is dict:
        key_tp, val_tp = get_args(tp)
        if not isinstance(value, dict):
            raise ProtocolError(f"field '{path}': expected a map, got {type(value).__name__}")
        return {
            _convert(key_tp, k, f"{path}<key>"): _convert(val_tp, v, f"{path}[{k!r}]")
            for k, v in value.items()
        }
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return _build(tp, value, path)
    raise TypeError(f"unsupported annotation at {path}: {tp}")


def _array(value: Any, path: str, shape: tuple[int | None, ...], allow_inf: bool) -> np.ndarray:
    if not isinstance(value, list):
        raise ProtocolError(f"field '{path}': expected an array, got {type(value).__name__}")
    if len(shape) > 1 and not value:
        return np.zeros((0, *[d or 0 for d in shape[1:]]), dtype=np.float64)
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ProtocolError(f"field '{path}': not a rectangular array of numbers") from exc
    if arr.dtype.kind not in "iuf":
        raise ProtocolError(f"field '{path}': not a rectangular array of numbers")
    arr = arr.astype(np.float64)
    if arr.ndim != len(shape) or any(
        want is not None and got != want for want, got in zip(shape, arr.shape, strict=True)
    ):
        want_s = "x".join("N" if d is None else str(d) for d in shape)
        raise ProtocolError(f"field '{path}': expected shape {want_s}, got {arr.shape}")
    if arr.size > MAX_ARRAY_LEN:
        raise ProtocolError(f"field '{path}': {arr.size} elements exceeds {MAX_ARRAY_LEN}")
    if np.isnan(arr).any():
        raise ProtocolError(f"field '{path}': NaN is not allowed")
    if not allow_inf and np.isinf(arr).any():
        raise ProtocolError(f"field '{path}': must be finite")
    return arr
