"""Foxglove-schema channels of a run, live (:mod:`deploy.viz`) and in recordings
(:mod:`deploy.record`): what Foxglove (or Lichtblick) draws without knowing dynobs.

:class:`deploy.viz.FoxgloveFeed` turns one decoded message into ``(topic, Foxglove message)`` pairs:

- the scene the live viewer draws (:func:`deploy.viz.entities_for`), one ``foxglove.SceneUpdate``
  on the message's own topic (``/dynobs/r1/map/points`` ...), in frame ``world``;
- ``sim/scan`` -> ``foxglove.LaserScan`` on ``/dynobs/{robot}/sim/scan`` in frame
  ``base_link``: ranges from the robot centre (the range from the rim sensor plus
  ``sensor_radius``), start and end angle the first and last bearing;
- ``map/pose`` -> ``foxglove.FrameTransforms`` on ``/dynobs/{robot}/tf``: ``world`` ->
  ``base_link`` from the estimated pose, so the scan sits where the robot is.

Everything is in metres and radians (:mod:`protocol.units`, ``px_per_m`` per robot, default
20); ``world`` is design §3's world frame (x right, y up: REP 103's x east, y north), and
``base_link`` is x forward, y left. Timestamps are the messages' stamps.

:class:`McapFoxglove` writes those pairs into an MCAP file being written with the ``mcap``
package (schema encoding ``protobuf``, the SDK's own schemas), beside the raw ``msgpack``
channels; :func:`deploy.record.read_recording` reads back only the raw ones.
"""

from __future__ import annotations

from typing import Any

from deploy.viz import FoxgloveFeed
from protocol.units import Units

SCHEMA_ENCODING = "protobuf"


class McapFoxglove:
    """Foxglove channels in an MCAP file being written with an ``mcap.writer.Writer``."""

    def __init__(self, writer: Any, units: Units | None = None) -> None:
        self._writer = writer
        self.feed = FoxgloveFeed(units)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        """Messages written per Foxglove topic."""

    def _channel(self, topic: str, message: Any) -> int:
        channel = self._channels.get(topic)
        if channel is not None:
            return channel
        schema = type(message).get_schema()
        schema_id = self._schemas.get(schema.name)
        if schema_id is None:
            schema_id = self._writer.register_schema(name=schema.name,
                                                     encoding=schema.encoding,
                                                     data=bytes(schema.data))
            self._schemas[schema.name] = schema_id
        channel = self._writer.register_channel(topic=topic, message_encoding=SCHEMA_ENCODING,
                                                schema_id=schema_id)
        self._channels[topic] = channel
        self.counts[topic] = 0
        return channel

    def write(self, key: str, payload: bytes, log_ns: int) -> None:
        """The Foxglove messages of one raw payload (nothing for what does not decode)."""
        from protocol import ProtocolError, decode

        try:
            msg = decode(payload)
        except ProtocolError:
            return
        for topic, message in self.feed.messages(key, msg):
            channel = self._channel(topic, message)
            self._writer.add_message(channel_id=channel, log_time=int(log_ns),
                                     data=message.encode(), publish_time=int(log_ns),
                                     sequence=self.counts[topic])
            self.counts[topic] += 1
