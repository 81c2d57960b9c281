"""The messages of DESIGN §5, one frozen dataclass each.

Every message carries the common header ``robot``, ``seq`` and ``stamp``; the codec adds ``v``
(schema major version) and ``type`` (the class name) on the wire. Lengths are px, time is
samples, speeds are px/sample, angles are radians (DESIGN §3).

Large numeric arrays (scan ranges, point windows) are ``numpy`` float64 arrays in memory and
plain msgpack arrays of numbers on the wire; their allowed shape is declared in the field's
metadata (``shape``: ``None`` for any length) and whether ``inf`` is a legal value
(``allow_inf``). Small fixed vectors (a centre, a velocity) are tuples.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, Literal

import numpy as np

SCHEMA_VERSION = 1

Label = Literal["dynamic", "static"]
TrackState = Literal["tentative", "confirmed", "coasting"]
Point2 = tuple[float, float]


def array_field(*shape: int | None, allow_inf: bool = False) -> Any:
    """A float64 array field: `shape` with ``None`` for a free dimension."""
    return field(metadata={"shape": shape, "allow_inf": allow_inf})


def finite_or_inf() -> Any:
    """A float field where ``inf`` is meaningful (e.g. no echo, a vertical line's slope)."""
    return field(metadata={"allow_inf": True})


@dataclass(frozen=True, eq=False)
class Message:
    """Common header. ``seq`` is the simulation sample index; ``stamp`` is seconds."""

    robot: str
    seq: int
    stamp: float

    TYPE: ClassVar[str] = "Message"

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return all(_equal(getattr(self, f.name), getattr(other, f.name)) for f in fields(self))

    __hash__ = None  # type: ignore[assignment]


def _equal(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return bool(np.array_equal(np.asarray(a), np.asarray(b)))
    return bool(a == b)


@dataclass(frozen=True, eq=False)
class Scan(Message):
    """One sweep of the range sensor. ``ranges`` px (``inf`` = no echo), bearings robot frame."""

    ranges: np.ndarray = array_field(None, allow_inf=True)
    bearings_rad: np.ndarray = array_field(None)
    cone_rad: float = 0.0
    max_range: float = 100.0
    sensor_radius: float = 0.0
    """px from the robot centre to each sensor (the ring sits on the rim, paper §3)."""

    TYPE: ClassVar[str] = "Scan"

    def __post_init__(self) -> None:
        if self.ranges.shape != self.bearings_rad.shape:
            raise ValueError(
                f"Scan: ranges has {self.ranges.shape[0]} beams, bearings_rad "
                f"{self.bearings_rad.shape[0]}"
            )


@dataclass(frozen=True, eq=False)
class Odometry(Message):
    """Noisy wheel increments for this sample: forward distance px, heading change rad."""

    d_forward: float = 0.0
    d_theta_rad: float = 0.0

    TYPE: ClassVar[str] = "Odometry"


@dataclass(frozen=True, eq=False)
class Pose(Message):
    """Estimated pose (world frame) and average velocity over a short window.

    DESIGN §5 calls the forward speed ``v``, but ``v`` is already the header's schema version,
    so on the wire it is ``speed`` (px/sample).
    """

    x: float = 0.0
    y: float = 0.0
    theta_rad: float = 0.0
    speed: float = 0.0
    omega_rad: float = 0.0

    TYPE: ClassVar[str] = "Pose"


@dataclass(frozen=True, eq=False)
class PointWindow(Message):
    """World points of the last ``window`` samples, rows ``[x px, y px, t sample, beam]``."""

    points: np.ndarray = array_field(None, 4)
    window: int = 5

    TYPE: ClassVar[str] = "PointWindow"


@dataclass(frozen=True)
class Feature:
    """One extracted edge (paper §2.1.1). World frame.

    ``slope`` is dy/dx and ``intercept`` the y-intercept; for a vertical edge ``slope`` is
    ``inf`` and ``intercept`` is the x-intercept instead.
    """

    center: Point2
    endpoints: tuple[Point2, Point2]
    slope: float = finite_or_inf()
    intercept: float = 0.0
    beams: tuple[int, ...] = ()


@dataclass(frozen=True, eq=False)
class Features(Message):
    objects: tuple[Feature, ...] = ()

    TYPE: ClassVar[str] = "Features"


@dataclass(frozen=True)
class ReportedObject:
    """One object as a classifier sees it; ``confidence`` in 0..1 is for ``label``."""

    center: Point2
    label: Label
    confidence: float
    endpoints: tuple[Point2, Point2] | None = None
    beams: tuple[int, ...] | None = None
    track: int | None = None


@dataclass(frozen=True, eq=False)
class ObjectReport(Message):
    method: str = ""
    objects: tuple[ReportedObject, ...] = ()
    compute_ms: float = 0.0

    TYPE: ClassVar[str] = "ObjectReport"


@dataclass(frozen=True)
class Track:
    """A fused, tracked object. ``covariance`` is 4x4 over (x, y, vx, vy), row-major."""

    id: int
    label: Label
    confidence: float
    votes: dict[str, Label]
    position: Point2
    velocity: Point2
    covariance: tuple[tuple[float, float, float, float], ...]
    state: TrackState


@dataclass(frozen=True, eq=False)
class Tracks(Message):
    methods: tuple[str, ...] = ()
    tracks: tuple[Track, ...] = ()
    compute_ms: float = 0.0
    """Time fusion spent on this sample (association, vote, tracking)."""

    TYPE: ClassVar[str] = "Tracks"


@dataclass(frozen=True, eq=False)
class VelocityCommand(Message):
    """Forward speed px/sample and turn rad/sample, with a short human-readable reason.

    ``speed`` is DESIGN §5's ``v``, renamed because ``v`` is the header's schema version.
    """

    speed: float = 0.0
    omega_rad: float = 0.0
    reason: str = ""

    TYPE: ClassVar[str] = "VelocityCommand"


@dataclass(frozen=True)
class TruthObject:
    """An obstacle as it really is at this sample; exactly one of polygon / circle is set."""

    id: str
    dynamic: bool
    velocity: Point2
    polygon: tuple[Point2, ...] | None = None
    circle: tuple[float, float, float] | None = None


@dataclass(frozen=True, eq=False)
class GroundTruth(Message):
    """What really is: obstacles, the owner id of every beam's echo, the true robot pose."""

    objects: tuple[TruthObject, ...] = ()
    beam_owner: tuple[str | None, ...] = ()
    robot_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    robot_velocity: tuple[float, float] = (0.0, 0.0)
    """True (speed px/sample, omega rad/sample): scoring splits by the real rotation."""

    TYPE: ClassVar[str] = "GroundTruth"


MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.TYPE: cls
    for cls in (
        Scan,
        Odometry,
        Pose,
        PointWindow,
        Features,
        ObjectReport,
        Tracks,
        VelocityCommand,
        GroundTruth,
    )
}
