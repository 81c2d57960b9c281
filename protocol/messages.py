"""The messages of design §5, one frozen ``msgspec.Struct`` each.

Every message carries the common header ``robot``, ``seq`` and ``stamp``; on the wire the
codec adds ``v`` (schema major version) and ``type`` (the class name). Lengths are px, time
is samples, speeds are px/sample, angles are radians (design §3).

The annotations are the schema: :mod:`protocol.codec` decodes msgpack straight into these
classes with ``msgspec``, which checks every type, length and bound in C. A number is finite
unless its annotation says ``+inf`` is legal (``FloatOrInf``: a scan's no-echo range, a
vertical edge's slope); NaN and ``-inf`` are never legal. Every variable-length array holds
at most :data:`MAX_ARRAY_LEN` elements.

Large numeric arrays (scan ranges, point windows) are ``numpy`` float64 arrays in memory and
plain msgpack arrays of numbers on the wire: the schema reads them as lists of checked floats
and ``__post_init__`` turns them into arrays; a message built in code from arrays is checked
there too, so a producer cannot build what its receivers would reject. Small fixed vectors
(a centre, a velocity) are tuples.
"""

from __future__ import annotations

import math
import sys
from itertools import chain
from typing import TYPE_CHECKING, Annotated, Any, ClassVar, Literal, NamedTuple

import numpy as np
from msgspec import Meta, Struct
from msgspec.structs import force_setattr

SCHEMA_VERSION = 1
MAX_ARRAY_LEN = 200_000
"""No array on the wire may hold more elements (beams, points, objects)."""
MAX_MAP_LEN = 10_000
"""No map on the wire (a track's votes) may hold more entries."""
MAX_BEAMS = 40_000
"""The most beams a scan may have (``sim.scenario.MAX_BEAMS``, which a test keeps equal):
the message budgets below are derived from it (decision: docs/decisions/message-budgets.md)."""

_KIB = 1024
_MIB = 1024 * _KIB


class Budget(NamedTuple):
    """What one message of a type may cost its receiver, checked before any per-element work:
    ``max_bytes`` of payload (before decoding) and ``max_elements``, the lengths of all its
    arrays and maps summed at every depth (right after msgspec's C decode;
    :meth:`Message.elements`).
    Each is above what the graph's producers can send at :data:`MAX_BEAMS`
    (decision: docs/decisions/message-budgets.md)."""

    max_bytes: int
    max_elements: int


_LONG = Meta(max_length=MAX_ARRAY_LEN)
_ROWS = MAX_ARRAY_LEN // 4
"""The most rows a point window may hold (four numbers a row)."""
_BIG = sys.float_info.max

Label = Literal["dynamic", "static"]
TrackState = Literal["tentative", "confirmed", "coasting"]
Finite = Annotated[float, Meta(ge=-_BIG, le=_BIG)]
"""A float that is neither NaN nor ±inf (NaN fails any bound, inf fails these)."""
FloatOrInf = Annotated[float, Meta(ge=-_BIG)]
"""A float where ``+inf`` means something (no echo, a vertical line); never NaN or -inf."""
Point2 = tuple[Finite, Finite]

if TYPE_CHECKING:
    FloatArray = np.ndarray
    FloatOrInfArray = np.ndarray
    RowArray4 = np.ndarray
else:
    FloatArray = Annotated[list[Finite], _LONG]
    """A 1-D float64 array of finite numbers."""
    FloatOrInfArray = Annotated[list[FloatOrInf], _LONG]
    """A 1-D float64 array where ``+inf`` is legal (NaN and -inf are not)."""
    RowArray4 = Annotated[list[tuple[Finite, Finite, Finite, Finite]], Meta(max_length=_ROWS)]
    """An (N, 4) float64 array of finite numbers, rows on the wire."""


def _floats(value: Any, name: str, allow_inf: bool) -> np.ndarray:
    """A 1-D float64 array from what code passed in, checked as the schema checks the wire."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D array, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        if np.isnan(arr).any():
            raise ValueError(f"{name}: NaN is not allowed")
        if not allow_inf or (arr == -np.inf).any():
            raise ValueError(f"{name}: must be finite" + (" or +inf" if allow_inf else ""))
    return arr


class Message(Struct, frozen=True, gc=False, tag_field="type"):
    """Common header. ``seq`` is the simulation sample index; ``stamp`` is seconds."""

    robot: str
    seq: int
    stamp: Finite

    TYPE: ClassVar[str] = "Message"
    BUDGET: ClassVar[Budget] = Budget(4 * _KIB, 0)

    def elements(self) -> int:
        """Array and map lengths summed at every depth (what :attr:`BUDGET` bounds)."""
        return 0

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return all(
            _equal(getattr(self, name), getattr(other, name)) for name in self.__struct_fields__
        )

    __hash__ = None  # type: ignore[assignment]


def _equal(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return bool(np.array_equal(np.asarray(a), np.asarray(b)))
    return bool(a == b)


class Scan(Message, frozen=True, gc=False, tag="Scan"):
    """One sweep of the range sensor. ``ranges`` px (``inf`` = no echo), bearings robot frame."""

    ranges: FloatOrInfArray
    bearings_rad: FloatArray
    cone_rad: Finite = 0.0
    max_range: Finite = 100.0
    sensor_radius: Finite = 0.0
    """px from the robot centre to each sensor (the ring sits on the rim, paper §3)."""

    TYPE: ClassVar[str] = "Scan"
    BUDGET: ClassVar[Budget] = Budget(768 * _KIB, 2 * MAX_BEAMS)

    def elements(self) -> int:
        return len(self.ranges) + len(self.bearings_rad)

    def __post_init__(self) -> None:
        ranges, bearings = self.ranges, self.bearings_rad
        if type(ranges) is list and type(bearings) is list:  # decoded: every number checked
            n = len(ranges)
            if len(bearings) != n:
                raise ValueError(f"Scan: ranges has {n} beams, bearings_rad {len(bearings)}")
            both = np.fromiter(chain(ranges, bearings), np.float64, 2 * n)
            ranges, bearings = both[:n], both[n:]
        else:
            ranges = _floats(ranges, "ranges", allow_inf=True)
            bearings = _floats(bearings, "bearings_rad", allow_inf=False)
            if ranges.shape != bearings.shape:
                raise ValueError(
                    f"Scan: ranges has {ranges.shape[0]} beams, bearings_rad {bearings.shape[0]}"
                )
        force_setattr(self, "ranges", ranges)
        force_setattr(self, "bearings_rad", bearings)


class Odometry(Message, frozen=True, gc=False, tag="Odometry"):
    """Noisy wheel increments for this sample: forward distance px, heading change rad; and
    a sideways step px (to the left), 0 for wheels, which a bag's measured motion may carry."""

    d_forward: Finite = 0.0
    d_theta_rad: Finite = 0.0
    d_lateral: Finite = 0.0

    TYPE: ClassVar[str] = "Odometry"


class Pose(Message, frozen=True, gc=False, tag="Pose"):
    """Estimated pose (world frame) and average velocity over a short window.

    design §5 calls the forward speed ``v``, but ``v`` is already the header's schema version,
    so on the wire it is ``speed`` (px/sample).
    """

    x: Finite = 0.0
    y: Finite = 0.0
    theta_rad: Finite = 0.0
    speed: Finite = 0.0
    omega_rad: Finite = 0.0

    TYPE: ClassVar[str] = "Pose"


class PointWindow(Message, frozen=True, gc=False, tag="PointWindow"):
    """World points of the last ``window`` samples, rows ``[x px, y px, t sample, beam]``."""

    points: RowArray4
    window: int = 5

    TYPE: ClassVar[str] = "PointWindow"
    BUDGET: ClassVar[Budget] = Budget(2 * _MIB, 5 * _ROWS)

    def elements(self) -> int:
        return 5 * len(self.points)

    def __post_init__(self) -> None:
        points = self.points
        if type(points) is list:  # decoded: rows of four checked numbers
            arr = np.fromiter(chain.from_iterable(points), np.float64, 4 * len(points))
            arr = arr.reshape(len(points), 4)
        else:
            arr = np.asarray(points, dtype=np.float64)
            if arr.size == 0:
                arr = np.zeros((0, 4))
            elif arr.ndim != 2 or arr.shape[1] != 4:
                raise ValueError(f"points: expected shape Nx4, got {arr.shape}")
            elif not math.isfinite(arr.sum()) and not np.isfinite(arr).all():
                # (a finite sum needs every number finite: one reduction on the common path)
                raise ValueError("points: must be finite")
        force_setattr(self, "points", arr)


class Feature(Struct, frozen=True, gc=False):
    """One extracted edge (paper §2.1.1). World frame.

    ``slope`` is dy/dx and ``intercept`` the y-intercept; for a vertical edge ``slope`` is
    ``inf`` and ``intercept`` is the x-intercept instead.
    """

    center: Point2
    endpoints: tuple[Point2, Point2]
    slope: FloatOrInf = 0.0
    intercept: Finite = 0.0
    beams: Annotated[tuple[int, ...], _LONG] = ()


class Features(Message, frozen=True, gc=False, tag="Features"):
    objects: Annotated[tuple[Feature, ...], _LONG] = ()

    TYPE: ClassVar[str] = "Features"
    BUDGET: ClassVar[Budget] = Budget(5 * _MIB, 10 * MAX_BEAMS)

    def elements(self) -> int:
        # each edge: 1 in objects, center 2, endpoints 2 + 2 x 2, its beams
        return sum(9 + len(o.beams) for o in self.objects)


class ReportedObject(Struct, frozen=True, gc=False):
    """One object as a classifier sees it; ``confidence`` in 0..1 is for ``label``."""

    center: Point2
    label: Label
    confidence: Finite
    endpoints: tuple[Point2, Point2] | None = None
    beams: Annotated[tuple[int, ...], _LONG] | None = None
    track: int | None = None
    velocity: Point2 | None = None


class ObjectReport(Message, frozen=True, gc=False, tag="ObjectReport"):
    method: str = ""
    objects: Annotated[tuple[ReportedObject, ...], _LONG] = ()
    compute_ms: Finite = 0.0

    TYPE: ClassVar[str] = "ObjectReport"
    BUDGET: ClassVar[Budget] = Budget(7 * _MIB, 12 * MAX_BEAMS)

    def elements(self) -> int:
        # each object: 1 in objects, center 2; when given, endpoints 2 + 2 x 2, its beams,
        # velocity 2
        n = 3 * len(self.objects)
        for o in self.objects:
            if o.endpoints is not None:
                n += 6
            if o.beams is not None:
                n += len(o.beams)
            if o.velocity is not None:
                n += 2
        return n


class Track(Struct, frozen=True, gc=False):
    """A fused, tracked object. ``covariance`` is 4x4 over (x, y, vx, vy), row-major."""

    id: int
    label: Label
    confidence: Finite
    votes: Annotated[dict[str, Label], Meta(max_length=MAX_MAP_LEN)]
    position: Point2
    velocity: Point2
    covariance: Annotated[tuple[tuple[Finite, Finite, Finite, Finite], ...], _LONG]
    state: TrackState


class Tracks(Message, frozen=True, gc=False, tag="Tracks"):
    methods: Annotated[tuple[str, ...], _LONG] = ()
    tracks: Annotated[tuple[Track, ...], _LONG] = ()
    compute_ms: Finite = 0.0
    """Time fusion spent on this sample (association, vote, tracking)."""

    TYPE: ClassVar[str] = "Tracks"
    BUDGET: ClassVar[Budget] = Budget(8 * _MIB, 10 * MAX_BEAMS)

    def elements(self) -> int:
        # each track: 1 in tracks, position 2, velocity 2, its votes, covariance rows x (1 + 4)
        return len(self.methods) + sum(
            5 + len(t.votes) + 5 * len(t.covariance) for t in self.tracks)


class VelocityCommand(Message, frozen=True, gc=False, tag="VelocityCommand"):
    """Forward speed px/sample and turn rad/sample, with a short human-readable reason.

    ``speed`` is design §5's ``v``, renamed because ``v`` is the header's schema version.
    """

    speed: Finite = 0.0
    omega_rad: Finite = 0.0
    reason: str = ""

    TYPE: ClassVar[str] = "VelocityCommand"


class TruthObject(Struct, frozen=True, gc=False):
    """An obstacle as it really is at this sample; exactly one of polygon / circle is set."""

    id: str
    dynamic: bool
    velocity: Point2
    polygon: Annotated[tuple[Point2, ...], _LONG] | None = None
    circle: tuple[Finite, Finite, Finite] | None = None


class GroundTruth(Message, frozen=True, gc=False, tag="GroundTruth"):
    """What really is: obstacles, the owner id of every beam's echo, the true robot pose."""

    objects: Annotated[tuple[TruthObject, ...], _LONG] = ()
    beam_owner: Annotated[tuple[str | None, ...], _LONG] = ()
    robot_pose: tuple[Finite, Finite, Finite] = (0.0, 0.0, 0.0)
    robot_velocity: tuple[Finite, Finite] = (0.0, 0.0)
    """True (speed px/sample, omega rad/sample): scoring splits by the real rotation."""

    TYPE: ClassVar[str] = "GroundTruth"
    BUDGET: ClassVar[Budget] = Budget(4 * _MIB, 10 * MAX_BEAMS)

    def elements(self) -> int:
        # robot_pose 3, robot_velocity 2, beam_owner; each obstacle: 1 in objects, velocity 2,
        # polygon vertices x (1 + 2) or circle 3
        n = 5 + len(self.beam_owner) + 3 * len(self.objects)
        for o in self.objects:
            if o.polygon is not None:
                n += 3 * len(o.polygon)
            if o.circle is not None:
                n += 3
        return n


class Header(Message, frozen=True, gc=False, tag="Header"):
    """The common header alone, read off a message of any type without decoding its body:
    what a node reads that needs only the ``seq`` (the lockstep simulator's awaits).

    ``decode(data, expected=Header)`` (:func:`protocol.codec.decode_header`) gives one;
    ``of`` is the type the message names. Never on the wire itself, so not in
    :data:`MESSAGE_TYPES` (decision: docs/decisions/perf-lockstep.md)."""

    of: str = ""
    """The ``type`` of the message this header was read from."""

    TYPE: ClassVar[str] = "Header"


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
