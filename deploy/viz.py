"""Live viewer: a robot's messages as Foxglove scene updates (``dynobs run --viz``, design §8).

``python -m deploy.viz --connect ENDPOINT --robot R --port P`` is a Zenoh client beside the
services (design §2). It subscribes to ``dynobs/{robot}/**``, declares the liveliness token
``alive/viz`` after subscribing (as every node does, :mod:`services.runtime`), and serves a
Foxglove WebSocket server on 127.0.0.1:P (default 8765; 0 = any free port, the one taken is
logged) that Foxglove Studio connects to (``ws://127.0.0.1:P``).

Every message it can draw becomes one ``foxglove.SceneUpdate`` on the topic named after its
Zenoh key with a leading slash (``/dynobs/r1/map/points``), so each stream can be switched
on and off in Foxglove; every entity is in frame ``world`` (design §3's world frame, 1 px =
1 unit, z up, the ground at z = 0):

- ``map/points`` -> entity ``points``: a small sphere per window point, older ones fainter
  (the x,y,t window of paper §2.2);
- ``map/pose`` -> ``robot/estimate``: a disc of the robot's radius and a heading arrow;
- ``sim/truth`` -> ``truth`` (obstacle outlines, moving ones red, static grey, with their ids)
  and ``robot/truth`` (the true pose, grey);
- ``features/objects`` -> ``features``: each extracted edge as a line (paper §2.1.1);
- ``perception/{method}/objects`` -> ``perception/{method}``: one shape per detection, red for
  ``dynamic``, blue for ``static``; the paper's four methods each have their own shape and
  height (:data:`METHOD_SHAPES`) so they stay apart where they overlap;
- ``perception/fused/tracks`` -> ``tracks``: a translucent sphere per track coloured by label,
  its velocity as an arrow of :data:`ARROW_SAMPLES` samples' displacement, id and state as text.

Each update replaces the entity of the same id, so a stream's picture is always its latest
message. Beside the scene, the scan is sent as ``foxglove.LaserScan`` and the estimated pose as
``foxglove.FrameTransforms`` (``world`` -> ``base_link``, :class:`FoxgloveFeed`,
:mod:`deploy.foxglove_msgs`). Shapes are computed in px and sent in metres
(``--px-per-m``, :mod:`protocol.units`, default 20 px per metre).

The port serves both subprotocol names, ``foxglove.sdk.v1`` (Foxglove) and
``foxglove.websocket.v1`` (``@foxglove/ws-protocol``, Lichtblick): :mod:`deploy.foxglove_ws`.

Conversion is pure (:func:`entities_for` to plain :class:`Entity` values, then
:func:`to_scene_update`); Zenoh callbacks only enqueue (``services.runtime.Node``), decoding
and conversion run on the main loop. SIGINT/SIGTERM stop it cleanly: the token and the
subscription are undeclared, the channels closed and the server stopped; the last line on
stderr says how many scene updates were published. Exit status 0 after a clean stop, 1 when
the Zenoh network cannot be reached, 2 for a bad command line or a port already in use.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

from deploy.foxglove_msgs import WORLD_FRAME, laser_scan, tf_topic, transforms
from protocol import (
    Features,
    GroundTruth,
    Message,
    ObjectReport,
    PointWindow,
    Pose,
    Scan,
    Tracks,
    keys,
)
from protocol.units import DEFAULT_PX_PER_M, Units
from transport.session import is_transport_error

if TYPE_CHECKING:
    from foxglove.messages import SceneUpdate

    from services.runtime import NodeConfig

log = logging.getLogger("dynobs.viz")

SERVICE = "viz"
"""The viewer's liveliness name: ``alive/viz``; the launcher waits for it like the recorder's."""
HOST = "127.0.0.1"
"""The WebSocket server only listens on loopback: the viewer is for this host's Studio."""
DEFAULT_PORT = 8765
"""Foxglove Studio's default WebSocket port."""
FRAME = WORLD_FRAME
ARROW_SAMPLES = 5.0
"""A track's arrow is its displacement over this many samples (one sample is too short)."""
DEFAULT_ROBOT_RADIUS_PX = 5.0
"""The paper's robot (design §3) until a ``sim/scan`` says otherwise (its sensor_radius)."""
POINT_SIZE_PX = 1.5
DETECTION_SIZE_PX = 3.0
TRACK_SIZE_PX = 8.0

ShapeKind = Literal["sphere", "cube", "cylinder", "arrow", "line", "text"]


@dataclass(frozen=True)
class Rgba:
    """A colour, each channel 0..1."""

    r: float
    g: float
    b: float
    a: float = 1.0


DYNAMIC = Rgba(0.84, 0.15, 0.16)
STATIC = Rgba(0.12, 0.37, 0.75)
TRUTH_DYNAMIC = Rgba(0.84, 0.15, 0.16, 0.8)
TRUTH_STATIC = Rgba(0.45, 0.45, 0.45, 0.8)
ROBOT_ESTIMATE = Rgba(0.1, 0.1, 0.1, 0.5)
ROBOT_TRUTH = Rgba(0.5, 0.5, 0.5, 0.35)
FEATURE = Rgba(0.15, 0.6, 0.3, 0.9)

METHOD_SHAPES: dict[str, tuple[ShapeKind, float]] = {
    "sta": ("sphere", 2.0),
    "mba": ("cube", 4.0),
    "cba1": ("cylinder", 6.0),
    "cba2": ("cube", 8.0),
}
"""Per paper method (§2.1-§2.3): the shape of its detections and their height z (px)."""
OTHER_METHOD_SHAPE: tuple[ShapeKind, float] = ("sphere", 10.0)
"""Any other classifier (a plugin): its own topic tells it apart."""


def label_color(label: str) -> Rgba:
    return DYNAMIC if label == "dynamic" else STATIC


@dataclass(frozen=True)
class Shape:
    """One primitive in world px: a solid of `size_px` at (x, y, z), an arrow of length
    `size_px` along `heading_rad`, a line through `points`, or a text label."""

    kind: ShapeKind
    x: float
    y: float
    z: float
    size_px: float
    color: Rgba
    heading_rad: float = 0.0
    points: tuple[tuple[float, float], ...] = ()
    loop: bool = False
    text: str = ""


@dataclass(frozen=True)
class Entity:
    """One scene entity: what Foxglove replaces as a whole when the same id comes again."""

    id: str
    stamp_s: float
    shapes: tuple[Shape, ...]


def topic_for(key: str) -> str:
    """The Foxglove topic of a Zenoh key: the key with a leading slash."""
    return "/" + key.lstrip("/")


def _robot(entity_id: str, stamp_s: float, x: float, y: float, theta_rad: float,
           radius_px: float, color: Rgba) -> Entity:
    return Entity(entity_id, stamp_s, (
        Shape("cylinder", x, y, 0.5, 2.0 * radius_px, color),
        Shape("arrow", x, y, 1.0, 2.0 * radius_px, Rgba(color.r, color.g, color.b, 1.0),
              heading_rad=theta_rad),
    ))


def _points(msg: PointWindow) -> Entity:
    window = max(int(msg.window), 1)
    shapes = []
    for x, y, t, _beam in msg.points:
        age = min(max(msg.seq - float(t), 0.0), float(window))
        shapes.append(Shape("sphere", float(x), float(y), 0.5, POINT_SIZE_PX,
                            Rgba(0.0, 0.0, 0.0, 1.0 - 0.8 * age / window)))
    return Entity("points", msg.stamp, tuple(shapes))


def _truth(msg: GroundTruth, radius_px: float) -> tuple[Entity, Entity]:
    shapes: list[Shape] = []
    for obj in msg.objects:
        color = TRUTH_DYNAMIC if obj.dynamic else TRUTH_STATIC
        if obj.polygon is not None:
            pts = tuple((float(px), float(py)) for px, py in obj.polygon)
            cx = sum(p[0] for p in pts) / len(pts)
            cy = sum(p[1] for p in pts) / len(pts)
            shapes.append(Shape("line", cx, cy, 0.0, 1.5, color, points=pts, loop=True))
        elif obj.circle is not None:
            cx, cy, r = (float(v) for v in obj.circle)
            shapes.append(Shape("cylinder", cx, cy, 0.5, 2.0 * r, color))
        else:
            continue
        shapes.append(Shape("text", cx, cy, 3.0, 10.0, color, text=obj.id))
    x, y, th = msg.robot_pose
    return (Entity("truth", msg.stamp, tuple(shapes)),
            _robot("robot/truth", msg.stamp, x, y, th, radius_px, ROBOT_TRUTH))


def _report(msg: ObjectReport) -> Entity:
    kind, z = METHOD_SHAPES.get(msg.method, OTHER_METHOD_SHAPE)
    shapes: list[Shape] = []
    for obj in msg.objects:
        color = label_color(obj.label)
        shapes.append(Shape(kind, obj.center[0], obj.center[1], z, DETECTION_SIZE_PX, color))
        if obj.endpoints is not None:
            (x0, y0), (x1, y1) = obj.endpoints
            shapes.append(Shape("line", obj.center[0], obj.center[1], z, 1.0, color,
                                points=((x0, y0), (x1, y1))))
    return Entity(f"perception/{msg.method}", msg.stamp, tuple(shapes))


def _tracks(msg: Tracks) -> Entity:
    shapes: list[Shape] = []
    for t in msg.tracks:
        color = label_color(t.label)
        x, y = t.position
        shapes.append(Shape("sphere", x, y, 1.0, TRACK_SIZE_PX,
                            Rgba(color.r, color.g, color.b, 0.4)))
        speed = math.hypot(t.velocity[0], t.velocity[1])
        if speed > 1e-9:
            shapes.append(Shape("arrow", x, y, 1.0, ARROW_SAMPLES * speed, color,
                                heading_rad=math.atan2(t.velocity[1], t.velocity[0])))
        shapes.append(Shape("text", x, y, TRACK_SIZE_PX, 10.0, color, text=f"{t.id} {t.state}"))
    return Entity("tracks", msg.stamp, tuple(shapes))


def _features(msg: Features) -> Entity:
    return Entity("features", msg.stamp, tuple(
        Shape("line", f.center[0], f.center[1], 0.2, 1.0, FEATURE, points=tuple(f.endpoints))
        for f in msg.objects
    ))


def entities_for(msg: Message, robot_radius_px: float = DEFAULT_ROBOT_RADIUS_PX
                 ) -> tuple[Entity, ...]:
    """The scene entities of one decoded message (module docstring); () for what is not drawn
    (scans, odometry, velocity commands)."""
    if isinstance(msg, PointWindow):
        return (_points(msg),)
    if isinstance(msg, Pose):
        return (_robot("robot/estimate", msg.stamp, msg.x, msg.y, msg.theta_rad,
                       robot_radius_px, ROBOT_ESTIMATE),)
    if isinstance(msg, GroundTruth):
        return _truth(msg, robot_radius_px)
    if isinstance(msg, ObjectReport):
        return (_report(msg),)
    if isinstance(msg, Tracks):
        return (_tracks(msg),)
    if isinstance(msg, Features):
        return (_features(msg),)
    return ()


# --- foxglove objects ------------------------------------------------------------------------


def _timestamp(stamp_s: float) -> Any:
    from foxglove.messages import Timestamp

    # A negative or non-finite stamp cannot be a Timestamp; the codec already refuses NaN.
    stamp_s = stamp_s if math.isfinite(stamp_s) and stamp_s > 0.0 else 0.0
    sec = int(stamp_s)
    return Timestamp(sec, min(int((stamp_s - sec) * 1e9), 999_999_999))


def _fg_shape(shape: Shape, k: float = 1.0) -> tuple[str, Any]:
    """The Foxglove primitive of `shape`, its lengths multiplied by `k` (px -> m)."""
    from foxglove.messages import (
        ArrowPrimitive,
        Color,
        CubePrimitive,
        CylinderPrimitive,
        LinePrimitive,
        LinePrimitiveLineType,
        Point3,
        Quaternion,
        SpherePrimitive,
        TextPrimitive,
        Vector3,
    )
    from foxglove.messages import Pose as FgPose

    c = Color(r=shape.color.r, g=shape.color.g, b=shape.color.b, a=shape.color.a)
    half = shape.heading_rad / 2.0
    pose = FgPose(position=Vector3(x=k * shape.x, y=k * shape.y, z=k * shape.z),
                  orientation=Quaternion(x=0.0, y=0.0, z=math.sin(half), w=math.cos(half)))
    s = k * shape.size_px
    if shape.kind == "sphere":
        return "spheres", SpherePrimitive(pose=pose, size=Vector3(x=s, y=s, z=s), color=c)
    if shape.kind == "cube":
        return "cubes", CubePrimitive(pose=pose, size=Vector3(x=s, y=s, z=s), color=c)
    if shape.kind == "cylinder":
        return "cylinders", CylinderPrimitive(pose=pose, size=Vector3(x=s, y=s, z=k),
                                              bottom_scale=1.0, top_scale=1.0, color=c)
    if shape.kind == "arrow":
        return "arrows", ArrowPrimitive(pose=pose, shaft_length=0.75 * s, shaft_diameter=0.8 * k,
                                        head_length=0.25 * s, head_diameter=2.0 * k, color=c)
    if shape.kind == "line":
        line_type = (LinePrimitiveLineType.LineLoop if shape.loop
                     else LinePrimitiveLineType.LineStrip)
        # Thickness in screen pixels: a 1 px line stays visible at any zoom.
        return "lines", LinePrimitive(type=line_type, thickness=shape.size_px,
                                      scale_invariant=True,
                                      points=[Point3(x=k * px, y=k * py, z=k * shape.z)
                                              for px, py in shape.points],
                                      color=c)
    return "texts", TextPrimitive(pose=pose, billboard=True, font_size=shape.size_px,
                                  scale_invariant=True,
                                  color=c, text=shape.text)


def to_scene_update(entities: Iterable[Entity], px_per_m: float = DEFAULT_PX_PER_M
                    ) -> SceneUpdate:
    """Foxglove's ``SceneUpdate`` of `entities`, each in frame ``world``, in metres."""
    from foxglove.messages import SceneEntity, SceneUpdate

    out = []
    for e in entities:
        parts: dict[str, list[Any]] = {}
        for shape in e.shapes:
            field_name, primitive = _fg_shape(shape, 1.0 / px_per_m)
            parts.setdefault(field_name, []).append(primitive)
        out.append(SceneEntity(
            timestamp=_timestamp(e.stamp_s), frame_id=FRAME, id=e.id,
            spheres=parts.get("spheres"), cubes=parts.get("cubes"),
            cylinders=parts.get("cylinders"), arrows=parts.get("arrows"),
            lines=parts.get("lines"), texts=parts.get("texts"),
        ))
    return SceneUpdate(entities=out)


# --- the process -----------------------------------------------------------------------------


def fixed_topics(robot: str) -> list[str]:
    """Topics advertised from the start (per-method ones appear with their first report)."""
    return [topic_for(k) for k in (keys.points(robot), keys.pose(robot), keys.truth(robot),
                                   keys.features(robot), keys.tracks(robot))]


class FoxgloveFeed:
    """Decoded messages -> ``(topic, Foxglove message)`` pairs: the scene of
    :func:`entities_for` on the message's topic, the scan as ``foxglove.LaserScan`` on it,
    the estimated pose as ``foxglove.FrameTransforms`` on ``/dynobs/{robot}/tf``; in metres.
    The live viewer and the recordings (:mod:`deploy.foxglove_channels`) share it."""

    def __init__(self, units: Units | None = None) -> None:
        self.units = units if units is not None else Units()
        self.radius_px = DEFAULT_ROBOT_RADIUS_PX
        """The robot radius the scene draws: the last scan's sensor radius."""

    def messages(self, key: str, msg: Message) -> list[tuple[str, Any]]:
        out: list[tuple[str, Any]] = []
        if isinstance(msg, Scan):
            if msg.sensor_radius > 0:
                self.radius_px = float(msg.sensor_radius)
            out.append((topic_for(key), laser_scan(msg, self.units)))
        elif isinstance(msg, Pose):
            out.append((tf_topic(key), transforms(msg, self.units)))
        entities = entities_for(msg, self.radius_px)
        if entities:
            out.append((topic_for(key), to_scene_update(entities, self.units.px_per_m)))
        return out


def _channel_for(topic: str, message: Any) -> Any:
    from foxglove.channels import FrameTransformsChannel, LaserScanChannel, SceneUpdateChannel
    from foxglove.messages import FrameTransforms, LaserScan

    if isinstance(message, LaserScan):
        return LaserScanChannel(topic)
    if isinstance(message, FrameTransforms):
        return FrameTransformsChannel(topic)
    return SceneUpdateChannel(topic)


def _serve(conf: NodeConfig, port: int) -> tuple[Any, Any] | None:
    """The SDK's server on a private port and the front on `port` (both subprotocols), or
    None (logged) when `port` cannot be had."""
    import foxglove

    from deploy.foxglove_ws import SubprotocolFront

    try:
        front = SubprotocolFront(HOST, port)
    except OSError as exc:
        log.error("cannot serve on %s:%d: %s", HOST, port, exc.strerror or exc)
        return None
    try:
        server = foxglove.start_server(name=f"dynobs {conf.robot}", host=HOST, port=0)
    except Exception as exc:  # the SDK raises its own error types
        front.close()
        log.error("cannot serve on %s:%d: %s", HOST, port, exc)
        return None
    front.forward_to(server.port)
    return server, front


def run(conf: NodeConfig, port: int, units: Units | None = None) -> int:
    from foxglove.channels import SceneUpdateChannel

    from services.runtime import Node

    served = _serve(conf, port)
    if served is None:
        return 2
    server, front = served
    log.info("foxglove server on ws://%s:%d", HOST, front.port)
    channels: dict[str, Any] = {t: SceneUpdateChannel(t) for t in fixed_topics(conf.robot)}
    feed = FoxgloveFeed(units)
    counts = {"scene_updates": 0, "scans": 0, "transforms": 0}
    scene_topics = set(channels)
    try:
        with Node(SERVICE, conf) as node:
            node.subscribe(f"{keys.robot_prefix(conf.robot)}/**", None)
            node.announce()
            node.set_status(port=front.port, **counts)
            while node.running:
                got = node.receive(timeout_s=0.5)
                if got is None:
                    continue
                for topic, message in feed.messages(got.key, got.msg):
                    channel = channels.get(topic)
                    if channel is None:
                        channel = channels[topic] = _channel_for(topic, message)
                    channel.log(message)
                    kind = type(message).__name__
                    what = {"LaserScan": "scans", "FrameTransforms": "transforms"}.get(
                        kind, "scene_updates")
                    counts[what] += 1
                    if what == "scene_updates":
                        scene_topics.add(topic)
                node.set_status(**counts)
    finally:
        for channel in channels.values():
            channel.close()
        front.close()
        server.stop()
        log.info("published %d scene updates on %d topics, %d scans, %d transforms",
                 counts["scene_updates"], len(scene_topics), counts["scans"],
                 counts["transforms"])
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    from services.runtime import add_node_arguments, node_config_from_args, setup_logging

    parser = argparse.ArgumentParser(prog="python -m deploy.viz", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_node_arguments(parser)
    parser.add_argument("--px-per-m", type=float, default=DEFAULT_PX_PER_M,
                        help=f"the robot's scale: px per metre (default {DEFAULT_PX_PER_M:g})")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT,
                        help=f"Foxglove WebSocket port on {HOST} (default {DEFAULT_PORT}; "
                             "0 = any free port)")
    args = parser.parse_args(argv)
    if not 0 <= args.port <= 65535:
        parser.error(f"--port: must be 0..65535, got {args.port}")
    try:
        keys.robot_prefix(args.robot)
    except ValueError as exc:
        parser.error(f"--robot: {exc}")
    try:
        units = Units(px_per_m=args.px_per_m)
    except ValueError as exc:
        parser.error(f"--px-per-m: {exc}")
    setup_logging(args.log_level)
    try:
        return run(node_config_from_args(args), args.port, units)
    except Exception as exc:
        if not is_transport_error(exc):
            raise
        log.error("%s", exc)
        return 1


if __name__ == "__main__":
    from services.runtime import run_main

    run_main(main, sys.argv[1:])
