"""The wire: message dataclasses, the msgpack codec and the key expressions.

Imports nothing from the other dynobs packages.
"""

from . import keys
from .codec import ProtocolError, decode, encode, unpack
from .messages import (
    MESSAGE_TYPES,
    SCHEMA_VERSION,
    Feature,
    Features,
    GroundTruth,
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

__all__ = [
    "MESSAGE_TYPES",
    "SCHEMA_VERSION",
    "Feature",
    "Features",
    "GroundTruth",
    "Message",
    "ObjectReport",
    "Odometry",
    "PointWindow",
    "Pose",
    "ProtocolError",
    "ReportedObject",
    "Scan",
    "Track",
    "Tracks",
    "TruthObject",
    "VelocityCommand",
    "decode",
    "encode",
    "keys",
    "unpack",
]
