"""Scenario files (design §6): TOML in, frozen dataclasses out, every error naming its key.

A scenario is a world (obstacles), a robot (start pose, motion source, limits, odometry noise),
a sensor and a run length. Units are the paper's (design §3): px, samples, px/sample; angles
are degrees in the file and in these specs (suffix ``_deg`` or documented), radians in code
that uses them.

File layout (keys not listed are errors)::

    name, description, samples, seed, sample_period_s      top level
    [sensor]   count, cone_deg, fov_deg, max_range, noise_std, dropout
    [robot]    radius, start, speed, goal | script, max_speed, max_turn_deg,
               odom_noise_forward, odom_noise_turn_deg
    [[obstacle]]  id, polygon | circle, velocity | path (+ speed, loop)

The odometry noise lives under ``[robot]``: it is a property of the robot's wheels.

Errors are :class:`ScenarioError` with the text ``"FILE: key.path: reason"``; obstacles are
numbered from 0 in file order (``obstacle[0]`` is the first ``[[obstacle]]`` table).
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

Point = tuple[float, float]
ScriptRow = tuple[int, float, float]

__all__ = [
    "ObstacleSpec",
    "RobotSpec",
    "Scenario",
    "ScenarioError",
    "ScriptRow",
    "SensorSpec",
    "load_scenario",
    "parse_scenario",
    "scenario_to_toml",
]


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the text is ``"FILE: key.path: reason"``."""


def _finite(value: float, key: str) -> None:
    if not math.isfinite(value):
        raise ValueError(f"{key}: must be finite, got {value!r}")


MAX_BEAMS = 40_000
"""Beams per scan at most: a PointWindow holds W = 5 samples' echoes as rows, and the wire
takes at most 200,000 elements per array (``protocol.messages.MAX_ARRAY_LEN``; sim imports
no protocol, a test keeps the two in step). docs/decisions/scenario-limits.md."""
MAX_SAMPLES = 1_000_000
"""Samples per run at most (28 h at 10 Hz): the scoring keeps a row per sample and method."""


@dataclass(frozen=True)
class SensorSpec:
    """The range sensor: by default the paper's sonar ring (§2.1, Fig. 1; §3)."""

    count: int = 24
    """Number of beams (§2.1: 24 sensors on the circumference)."""
    cone_deg: float = 10.0
    """Full angle of each beam's cone, degrees (§2.1: 10° conical spread); 0 = a single ray."""
    fov_deg: float = 360.0
    """Field of view, degrees; 360 = full ring (§2.1: 15° apart), less = a fan from -fov/2."""
    max_range: float = 100.0
    """px; echoes farther than this are reported as ``inf`` (paper silent; design §6)."""
    noise_std: float = 0.5
    """px, standard deviation of the Gaussian range noise (paper silent; design §6)."""
    dropout: float = 0.0
    """Probability per beam and sample that an echo is lost (reported ``inf``)."""

    def __post_init__(self) -> None:
        if self.count < 1:
            raise ValueError(f"count: must be >= 1, got {self.count}")
        if self.count > MAX_BEAMS:
            raise ValueError(f"count: at most {MAX_BEAMS} beams (the wire's array limit), "
                             f"got {self.count}")
        for key in ("cone_deg", "fov_deg", "max_range", "noise_std", "dropout"):
            _finite(getattr(self, key), key)
        if not 0.0 < self.fov_deg <= 360.0:
            raise ValueError(f"fov_deg: must be in (0, 360], got {self.fov_deg}")
        if not 0.0 <= self.cone_deg <= 360.0 / self.count:
            raise ValueError(
                f"cone_deg: must be in [0, 360/count = {360.0 / self.count:g}], "
                f"got {self.cone_deg}"
            )
        if self.max_range <= 0.0:
            raise ValueError(f"max_range: must be > 0, got {self.max_range}")
        if self.noise_std < 0.0:
            raise ValueError(f"noise_std: must be >= 0, got {self.noise_std}")
        if not 0.0 <= self.dropout <= 1.0:
            raise ValueError(f"dropout: must be in [0, 1], got {self.dropout}")


@dataclass(frozen=True)
class RobotSpec:
    """The robot: a disc (§3: radius 5 px) driven as a unicycle, by a goal or a script."""

    start: tuple[float, float, float]
    """Initial pose: x px, y px, heading degrees counter-clockwise from +x."""
    radius: float = 5.0
    """px, the robot's radius; the sensors sit on this rim (§3: radius 5 pixels)."""
    speed: float = 3.2
    """px/sample cruise speed when driving to ``goal`` (§2.1: average 3.2 pixels/sample)."""
    goal: Point | None = None
    """Target (x px, y px) for straight pursuit or the avoidance controller."""
    script: tuple[ScriptRow, ...] | None = None
    """Open-loop rows (from_sample, speed px/sample, turn deg/sample); a row governs the motion
    from its sample onwards, i.e. the step from sample t to t+1 uses the last row with
    from_sample <= t. The first row must start at sample 0; from_sample strictly increases."""
    max_speed: float = 6.0
    """px/sample, |v| limit (paper silent; above its fastest robot, 3.2 px/sample)."""
    max_turn_deg: float = 30.0
    """degrees/sample, |omega| limit (paper silent)."""
    odom_noise_forward: float = 0.01
    """Standard deviation of the odometry forward increment as a fraction of |d| (paper silent)."""
    odom_noise_turn_deg: float = 0.1
    """degrees, standard deviation of the odometry turn increment per moving sample."""

    def __post_init__(self) -> None:
        for i, v in enumerate(self.start):
            _finite(v, f"start[{i}]")
        for key in (
            "radius", "speed", "max_speed", "max_turn_deg",
            "odom_noise_forward", "odom_noise_turn_deg",
        ):
            _finite(getattr(self, key), key)
        if self.radius <= 0.0:
            raise ValueError(f"radius: must be > 0, got {self.radius}")
        if self.max_speed <= 0.0:
            raise ValueError(f"max_speed: must be > 0, got {self.max_speed}")
        if not 0.0 < self.max_turn_deg <= 180.0:
            raise ValueError(f"max_turn_deg: must be in (0, 180], got {self.max_turn_deg}")
        if not 0.0 < self.speed <= self.max_speed:
            raise ValueError(
                f"speed: must be in (0, max_speed = {self.max_speed:g}], got {self.speed}"
            )
        if self.odom_noise_forward < 0.0:
            raise ValueError(f"odom_noise_forward: must be >= 0, got {self.odom_noise_forward}")
        if self.odom_noise_turn_deg < 0.0:
            raise ValueError(
                f"odom_noise_turn_deg: must be >= 0, got {self.odom_noise_turn_deg}"
            )
        if (self.goal is None) == (self.script is None):
            raise ValueError("goal: exactly one of goal or script is required")
        if self.goal is not None:
            for i, v in enumerate(self.goal):
                _finite(v, f"goal[{i}]")
        if self.script is not None:
            if not self.script:
                raise ValueError("script: must have at least one row")
            previous = -1
            for i, (from_sample, speed, turn_deg) in enumerate(self.script):
                key = f"script[{i}]"
                _finite(speed, key)
                _finite(turn_deg, key)
                if i == 0 and from_sample != 0:
                    raise ValueError(f"{key}: the first row must start at sample 0")
                if from_sample <= previous:
                    raise ValueError(f"{key}: from_sample must increase, got {from_sample}")
                if abs(speed) > self.max_speed:
                    raise ValueError(
                        f"{key}: |speed| {speed:g} exceeds max_speed {self.max_speed:g}"
                    )
                if abs(turn_deg) > self.max_turn_deg:
                    raise ValueError(
                        f"{key}: |turn| {turn_deg:g} exceeds max_turn_deg {self.max_turn_deg:g}"
                    )
                previous = from_sample


def _polygon_area(points: Sequence[Point]) -> float:
    area = 0.0
    for (x0, y0), (x1, y1) in zip(points, [*points[1:], points[0]], strict=True):
        area += x0 * y1 - x1 * y0
    return 0.5 * area


@dataclass(frozen=True)
class ObstacleSpec:
    """One obstacle: a polygon or a circle, static, at constant velocity, or along a path.

    A path moves the shape rigidly so that it is displaced by ``path(t) - path[0]``: the shape
    is where the file puts it at sample 0, and its reference point (for a circle, usually the
    centre) follows the waypoints when it coincides with ``path[0]``.
    """

    id: str
    """Unique name, reported as the owner of the beams it echoes."""
    polygon: tuple[Point, ...] | None = None
    """Vertices (x px, y px) in order, at least 3, non-zero area."""
    circle: tuple[float, float, float] | None = None
    """Centre x px, centre y px, radius px (> 0)."""
    velocity: Point | None = None
    """Constant velocity (vx, vy) px/sample."""
    path: tuple[Point, ...] | None = None
    """Waypoints (x px, y px), at least 2, traversed at ``speed``."""
    speed: float | None = None
    """px/sample along ``path``; required with it, not allowed without."""
    loop: bool = False
    """After the last waypoint return to the first and go round again; else stop there."""

    def __post_init__(self) -> None:
        if not self.id:
            raise ValueError("id: must be a non-empty string")
        if (self.polygon is None) == (self.circle is None):
            raise ValueError("polygon: exactly one of polygon or circle is required")
        if self.polygon is not None:
            if len(self.polygon) < 3:
                raise ValueError(
                    f"polygon: needs at least 3 vertices, got {len(self.polygon)}"
                )
            for i, p in enumerate(self.polygon):
                for v in p:
                    _finite(v, f"polygon[{i}]")
            if abs(_polygon_area(self.polygon)) <= 1e-9:
                raise ValueError("polygon: has zero area")
        if self.circle is not None:
            for v in self.circle:
                _finite(v, "circle")
            if self.circle[2] <= 0.0:
                raise ValueError(f"circle: radius must be > 0, got {self.circle[2]}")
        if self.velocity is not None:
            if self.path is not None:
                raise ValueError("path: at most one of velocity or path")
            for v in self.velocity:
                _finite(v, "velocity")
        if self.path is not None:
            if len(self.path) < 2:
                raise ValueError(f"path: needs at least 2 waypoints, got {len(self.path)}")
            for i, p in enumerate(self.path):
                for v in p:
                    _finite(v, f"path[{i}]")
            if self.speed is None:
                raise ValueError("speed: required with path")
            _finite(self.speed, "speed")
            if self.speed <= 0.0:
                raise ValueError(f"speed: must be > 0, got {self.speed}")
        else:
            if self.speed is not None:
                raise ValueError("speed: only allowed with path")
            if self.loop:
                raise ValueError("loop: only allowed with path")

    @property
    def moving(self) -> bool:
        """Whether the obstacle has any motion at all (velocity non-zero or a path)."""
        if self.path is not None:
            return True
        return self.velocity is not None and self.velocity != (0.0, 0.0)


@dataclass(frozen=True)
class Scenario:
    """A complete run: world, robot, sensor and length (design §6)."""

    name: str
    """Short name, e.g. the paper figure ("fig18")."""
    samples: int
    """How many samples to simulate, sample 0 (initial sensing) included; >= 1."""
    robot: RobotSpec
    """The robot's start, motion source, limits and odometry noise."""
    description: str = ""
    """One line for humans."""
    seed: int = 0
    """Seed of ``numpy.random.default_rng``: same seed, same run (>= 0)."""
    sample_period_s: float = 0.1
    """Wall-clock seconds per sample when run in real time (design §3)."""
    sensor: SensorSpec = field(default_factory=SensorSpec)
    """The range sensor; the paper's sonar ring by default."""
    obstacles: tuple[ObstacleSpec, ...] = ()
    """Everything the sensor can see, in file order."""
    source: str = field(default="<memory>", compare=False)
    """Where the scenario came from (file path), used in error messages; not compared."""

    def __post_init__(self) -> None:
        if not self.name:
            raise ValueError("name: must be a non-empty string")
        if self.samples < 1:
            raise ValueError(f"samples: must be >= 1, got {self.samples}")
        if self.samples > MAX_SAMPLES:
            raise ValueError(f"samples: at most {MAX_SAMPLES}, got {self.samples}")
        if self.seed < 0:
            raise ValueError(f"seed: must be >= 0, got {self.seed}")
        _finite(self.sample_period_s, "sample_period_s")
        if self.sample_period_s <= 0.0:
            raise ValueError(f"sample_period_s: must be > 0, got {self.sample_period_s}")
        seen: dict[str, int] = {}
        for i, obstacle in enumerate(self.obstacles):
            if obstacle.id in seen:
                raise ValueError(
                    f"obstacle[{i}].id: duplicate id {obstacle.id!r} "
                    f"(also obstacle[{seen[obstacle.id]}])"
                )
            seen[obstacle.id] = i


# --------------------------------------------------------------------------------------------
# Parsing: strict type checks here, value checks in the dataclasses' __post_init__.


class _Fail(Exception):
    """Internal: a key path and a reason, turned into ScenarioError at the top."""

    def __init__(self, key: str, reason: str) -> None:
        super().__init__(f"{key}: {reason}")
        self.key = key
        self.reason = reason


def _join(prefix: str, key: str) -> str:
    return f"{prefix}.{key}" if prefix else key


def _type_name(value: Any) -> str:
    return {bool: "boolean", int: "integer", float: "float", str: "string",
            list: "array", dict: "table"}.get(type(value), type(value).__name__)


def _number(value: Any, key: str) -> float:
    # bool is an int subclass in Python; a TOML `true` is never a number.
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _Fail(key, f"expected a number, got {_type_name(value)}")
    return float(value)


def _integer(value: Any, key: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise _Fail(key, f"expected an integer, got {_type_name(value)}")
    return value


def _string(value: Any, key: str) -> str:
    if not isinstance(value, str):
        raise _Fail(key, f"expected a string, got {_type_name(value)}")
    return value


def _boolean(value: Any, key: str) -> bool:
    if not isinstance(value, bool):
        raise _Fail(key, f"expected a boolean, got {_type_name(value)}")
    return value


def _array(value: Any, key: str, length: int | None = None) -> list[Any]:
    if not isinstance(value, list):
        raise _Fail(key, f"expected an array, got {_type_name(value)}")
    if length is not None and len(value) != length:
        raise _Fail(key, f"expected {length} elements, got {len(value)}")
    return value


def _numbers(value: Any, key: str, length: int) -> tuple[float, ...]:
    items = _array(value, key, length)
    return tuple(_number(v, f"{key}[{i}]") for i, v in enumerate(items))


def _point(value: Any, key: str) -> Point:
    x, y = _numbers(value, key, 2)
    return (x, y)


def _points(value: Any, key: str) -> tuple[Point, ...]:
    return tuple(_point(v, f"{key}[{i}]") for i, v in enumerate(_array(value, key)))


def _table(value: Any, key: str, allowed: Sequence[str], required: Sequence[str] = ()
           ) -> Mapping[str, Any]:
    if not isinstance(value, dict):
        raise _Fail(key, f"expected a table, got {_type_name(value)}")
    for k in value:
        if k not in allowed:
            raise _Fail(_join(key, k), f"unknown key (allowed: {', '.join(allowed)})")
    for k in required:
        if k not in value:
            raise _Fail(_join(key, k), "missing required key")
    return value


def _build(cls: Any, prefix: str, **kwargs: Any) -> Any:
    """Construct a spec; its __post_init__ messages start with the field, we add the prefix."""
    try:
        return cls(**kwargs)
    except ValueError as exc:
        text = str(exc)
        key, sep, reason = text.partition(": ")
        if not sep:
            raise _Fail(prefix or "<scenario>", text) from exc
        raise _Fail(_join(prefix, key), reason) from exc


_SENSOR_KEYS = ("count", "cone_deg", "fov_deg", "max_range", "noise_std", "dropout")
_ROBOT_KEYS = ("radius", "start", "speed", "goal", "script", "max_speed", "max_turn_deg",
               "odom_noise_forward", "odom_noise_turn_deg")
_OBSTACLE_KEYS = ("id", "polygon", "circle", "velocity", "path", "speed", "loop")
_TOP_KEYS = ("name", "description", "samples", "seed", "sample_period_s", "sensor", "robot",
             "obstacle")


def _parse_sensor(value: Any) -> SensorSpec:
    table = _table(value, "sensor", _SENSOR_KEYS)
    kwargs: dict[str, Any] = {}
    for k, v in table.items():
        key = _join("sensor", k)
        kwargs[k] = _integer(v, key) if k == "count" else _number(v, key)
    return _build(SensorSpec, "sensor", **kwargs)  # type: ignore[no-any-return]


def _parse_robot(value: Any) -> RobotSpec:
    table = _table(value, "robot", _ROBOT_KEYS, required=("start",))
    kwargs: dict[str, Any] = {}
    for k, v in table.items():
        key = _join("robot", k)
        if k == "start":
            x, y, heading = _numbers(v, key, 3)
            kwargs[k] = (x, y, heading)
        elif k == "goal":
            kwargs[k] = _point(v, key)
        elif k == "script":
            rows = []
            for i, row in enumerate(_array(v, key)):
                row_key = f"{key}[{i}]"
                items = _array(row, row_key, 3)
                rows.append((
                    _integer(items[0], f"{row_key}[0]"),
                    _number(items[1], f"{row_key}[1]"),
                    _number(items[2], f"{row_key}[2]"),
                ))
            kwargs[k] = tuple(rows)
        else:
            kwargs[k] = _number(v, key)
    return _build(RobotSpec, "robot", **kwargs)  # type: ignore[no-any-return]


def _parse_obstacle(value: Any, index: int) -> ObstacleSpec:
    prefix = f"obstacle[{index}]"
    table = _table(value, prefix, _OBSTACLE_KEYS, required=("id",))
    kwargs: dict[str, Any] = {}
    for k, v in table.items():
        key = _join(prefix, k)
        if k == "id":
            kwargs[k] = _string(v, key)
        elif k in ("polygon", "path"):
            kwargs[k] = _points(v, key)
        elif k == "circle":
            x, y, r = _numbers(v, key, 3)
            kwargs[k] = (x, y, r)
        elif k == "velocity":
            kwargs[k] = _point(v, key)
        elif k == "speed":
            kwargs[k] = _number(v, key)
        else:
            kwargs[k] = _boolean(v, key)
    return _build(ObstacleSpec, prefix, **kwargs)  # type: ignore[no-any-return]


def parse_scenario(data: Mapping[str, Any], source: str = "<memory>") -> Scenario:
    """Build a Scenario from an already-parsed TOML table; ``source`` names it in errors."""
    try:
        table = _table(dict(data), "", _TOP_KEYS, required=("name", "samples", "robot"))
        kwargs: dict[str, Any] = {"source": source}
        for k, v in table.items():
            if k in ("name", "description"):
                kwargs[k] = _string(v, k)
            elif k in ("samples", "seed"):
                kwargs[k] = _integer(v, k)
            elif k == "sample_period_s":
                kwargs[k] = _number(v, k)
            elif k == "sensor":
                kwargs[k] = _parse_sensor(v)
            elif k == "robot":
                kwargs[k] = _parse_robot(v)
            else:
                items = _array(v, "obstacle")
                kwargs["obstacles"] = tuple(
                    _parse_obstacle(item, i) for i, item in enumerate(items)
                )
        scenario: Scenario = _build(Scenario, "", **kwargs)
    except _Fail as exc:
        raise ScenarioError(f"{source}: {exc.key}: {exc.reason}") from None
    return scenario


def load_scenario(path: str | Path) -> Scenario:
    """Read and check a design §6 scenario file; errors name the file, the key and why."""
    source = str(path)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: <toml>: {exc}") from None
    except OSError as exc:
        raise ScenarioError(f"{source}: <file>: {exc.strerror or exc}") from None
    return parse_scenario(data, source)


# --------------------------------------------------------------------------------------------
# Writing: the inverse of parse_scenario, so a generator's files load back equal.


def _toml_str(text: str) -> str:
    # JSON escapes are valid TOML basic-string escapes, except that TOML also wants DEL escaped.
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def _toml_num(value: float) -> str:
    # repr round-trips a float exactly and is valid TOML for finite values.
    return repr(float(value))


def _toml_arr(values: Sequence[float]) -> str:
    return "[" + ", ".join(_toml_num(v) for v in values) + "]"


def _toml_pts(points: Sequence[Sequence[float]]) -> str:
    return "[" + ", ".join(_toml_arr(p) for p in points) + "]"


def scenario_to_toml(scenario: Scenario) -> str:
    """TOML text that :func:`parse_scenario` turns back into an equal Scenario."""
    out = [
        f"name = {_toml_str(scenario.name)}",
        f"description = {_toml_str(scenario.description)}",
        f"samples = {scenario.samples}",
        f"seed = {scenario.seed}",
        f"sample_period_s = {_toml_num(scenario.sample_period_s)}",
        "",
        "[sensor]",
    ]
    s = scenario.sensor
    out += [
        f"count = {s.count}",
        f"cone_deg = {_toml_num(s.cone_deg)}",
        f"fov_deg = {_toml_num(s.fov_deg)}",
        f"max_range = {_toml_num(s.max_range)}",
        f"noise_std = {_toml_num(s.noise_std)}",
        f"dropout = {_toml_num(s.dropout)}",
        "",
        "[robot]",
    ]
    r = scenario.robot
    out += [
        f"radius = {_toml_num(r.radius)}",
        f"start = {_toml_arr(r.start)}",
        f"speed = {_toml_num(r.speed)}",
    ]
    if r.goal is not None:
        out.append(f"goal = {_toml_arr(r.goal)}")
    if r.script is not None:
        rows = ", ".join(
            f"[{n}, {_toml_num(v)}, {_toml_num(w)}]" for n, v, w in r.script
        )
        out.append(f"script = [{rows}]")
    out += [
        f"max_speed = {_toml_num(r.max_speed)}",
        f"max_turn_deg = {_toml_num(r.max_turn_deg)}",
        f"odom_noise_forward = {_toml_num(r.odom_noise_forward)}",
        f"odom_noise_turn_deg = {_toml_num(r.odom_noise_turn_deg)}",
    ]
    for o in scenario.obstacles:
        out += ["", "[[obstacle]]", f"id = {_toml_str(o.id)}"]
        if o.polygon is not None:
            out.append(f"polygon = {_toml_pts(o.polygon)}")
        if o.circle is not None:
            out.append(f"circle = {_toml_arr(o.circle)}")
        if o.velocity is not None:
            out.append(f"velocity = {_toml_arr(o.velocity)}")
        if o.path is not None:
            out.append(f"path = {_toml_pts(o.path)}")
        if o.speed is not None:
            out.append(f"speed = {_toml_num(o.speed)}")
        if o.loop:
            out.append("loop = true")
    return "\n".join(out) + "\n"
