"""The wire: message structs, the msgpack codec and the key expressions.

Imports nothing from the other dynobs packages. The names below are loaded on first use, so
``from protocol import keys`` (every control command: ``dynobs swap``, ``stop``, ``status``)
does not pay for numpy and msgspec, which only the codec and the messages need.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from . import keys
    from .codec import ProtocolError, decode, decode_header, encode, unpack
    from .messages import (
        MESSAGE_TYPES,
        SCHEMA_VERSION,
        Feature,
        Features,
        GroundTruth,
        Header,
        Message,
        ObjectReport,
        Odometry,
        PointWindow,
        Pose,
        ReportedObject,
        Scan,
        Track,
        Tracks,
        TruthObject,
        VelocityCommand,
    )

_CODEC = ("ProtocolError", "decode", "decode_header", "encode", "unpack")
_MESSAGES = (
    "MESSAGE_TYPES",
    "SCHEMA_VERSION",
    "Feature",
    "Features",
    "GroundTruth",
    "Header",
    "Message",
    "ObjectReport",
    "Odometry",
    "PointWindow",
    "Pose",
    "ReportedObject",
    "Scan",
    "Track",
    "Tracks",
    "TruthObject",
    "VelocityCommand",
)

__all__ = [
    "Feature",
    "Features",
    "GroundTruth",
    "Header",
    "MESSAGE_TYPES",
    "Message",
    "ObjectReport",
    "Odometry",
    "PointWindow",
    "Pose",
    "ProtocolError",
    "ReportedObject",
    "SCHEMA_VERSION",
    "Scan",
    "Track",
    "Tracks",
    "TruthObject",
    "VelocityCommand",
    "decode",
    "decode_header",
    "encode",
    "keys",
    "unpack",
]


def __getattr__(name: str) -> Any:
    if name in _CODEC:
        module = importlib.import_module(".codec", __name__)
    elif name in _MESSAGES:
        module = importlib.import_module(".messages", __name__)
    elif name == "keys":
        return importlib.import_module(".keys", __name__)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(module, name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
