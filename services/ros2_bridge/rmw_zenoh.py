"""rmw_zenoh's formats on the wire, so that a ROS 2 node on rmw_zenoh lists and receives what
the bridge publishes and the bridge receives what the robot publishes.

Followed: ros2/rmw_zenoh (rolling; the same formats ship in Jazzy's rmw_zenoh_cpp from 0.2.4,
after PR #601 changed the attachment), files of ``rmw_zenoh_cpp/src/detail/``:

- ``liveliness_utils.cpp`` (commit 3411fdec149f): a topic's **data key expression** is
  ``<domain_id>/<topic name without its leading and trailing slash>/<type name>/<type hash>``
  (``TopicInfo``); the **liveliness token** of an entity is
  ``@ros2_lv/<domain_id>/<zid>/<node id>/<entity id>/<kind>/<enclave>/<namespace>/<node
  name>[/<topic>/<type>/<type hash>/<qos>]`` with kind ``NN`` (node), ``MP`` (publisher),
  ``MS`` (subscription), every ``/`` inside a name replaced by ``%`` (``mangle_name``: the
  root namespace ``/`` is ``%``, topic ``/scan`` is ``%scan``), and the QoS written by
  ``qos_to_keyexpr``: ``reliability:durability:history,depth:deadline_s,deadline_ns:
  lifespan_s,lifespan_ns:liveliness,lease_s,lease_ns`` where a value equal to rmw_zenoh's
  default (``qos.cpp``: reliable, volatile, keep last 42, infinite durations, automatic
  liveliness) is left empty. The entity's **GID** is the XXH3 128-bit hash of its token key
  expression, low 64 bits then high 64 bits, little-endian (``Entity::Entity``); a node's
  entity id is its node id (``rmw_node_data.cpp``).
- ``message_type_support.cpp`` / ``type_support_common.hpp``: the **type name** is
  ``pkg::msg::dds_::Name_``; the **type hash** is ``rosidl_stringify_type_hash``'s
  ``RIHS01_<64 hex>`` (REP 2011), here from the ``rosbags`` type store
  (:func:`services.ros2_bridge.msgdefs.type_hash`).
- ``rmw_publisher_data.cpp`` (commit 3e19ec730c52): the **payload** is CDR with its 4-byte
  encapsulation header; every put carries an **attachment** (``attachment_helpers.cpp``,
  commit 534747dca92a): zenoh-ext serialisation of ``int64 sequence_number`` (from 1),
  ``int64 source_timestamp`` (ns since the epoch) and the 16-byte GID as a
  ``std::array<uint8_t, 16>``, which zenoh-ext writes as a sequence: a LEB128 length (16)
  then the bytes. :func:`attachment` writes it with ``zenoh.ext.z_serialize``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

ADMIN_SPACE = "@ros2_lv"
NODE_KIND = "NN"
PUBLISHER_KIND = "MP"
SUBSCRIPTION_KIND = "MS"
GID_SIZE = 16
DEFAULT_DEPTH = 10
"""The depth of ``create_publisher(topic, 10)``: the QoS most ROS 2 code uses."""

_RMW_DEFAULT_DEPTH = 42
_RELIABLE, _BEST_EFFORT = 1, 2
_TRANSIENT_LOCAL, _VOLATILE = 1, 2
_TOPIC = re.compile(r"^/?[A-Za-z_~{][A-Za-z0-9_/{}~]*$")


def check_topic(topic: str) -> str:
    """A fully qualified ROS 2 topic name (``/scan``); ValueError naming what is wrong."""
    if not topic.startswith("/") or not _TOPIC.match(topic) or "//" in topic \
            or topic.endswith("/") or topic == "/":
        raise ValueError(f"topic {topic!r}: expected an absolute ROS 2 name like /scan "
                         "(letters, digits, '_' and '/' separators)")
    return topic


def mangle(name: str) -> str:
    """``mangle_name``: every ``/`` of `name` as ``%``."""
    return name.replace("/", "%")


def qos_string(depth: int = DEFAULT_DEPTH, reliable: bool = True,
               transient_local: bool = False) -> str:
    """``qos_to_keyexpr`` of a keep-last QoS with infinite deadline, lifespan and lease."""
    reliability = "" if reliable else str(_BEST_EFFORT)
    durability = str(_TRANSIENT_LOCAL) if transient_local else ""
    depth_s = "" if depth == _RMW_DEFAULT_DEPTH else str(depth)
    return f"{reliability}:{durability}:,{depth_s}:,:,:,,"


def topic_key(domain: int, topic: str, type_name: str, type_hash: str) -> str:
    """The data key expression of `topic` (``TopicInfo``)."""
    return f"{domain}/{topic.strip('/')}/{type_name}/{type_hash}"


@dataclass(frozen=True)
class NodeIdentity:
    """Who the bridge is in the ROS 2 graph."""

    domain: int
    zid: str
    """The Zenoh session id, as ``str(session.zid())``."""
    node_id: int = 0
    name: str = "dynobs_bridge"
    namespace: str = "/"
    enclave: str = "/"

    def _prefix(self, entity_id: int, kind: str) -> str:
        return (f"{ADMIN_SPACE}/{self.domain}/{self.zid}/{self.node_id}/{entity_id}/{kind}/"
                f"{mangle(self.enclave)}/{mangle(self.namespace)}/{mangle(self.name)}")

    def node_token(self) -> str:
        """The node's liveliness token key expression."""
        return self._prefix(self.node_id, NODE_KIND)

    def entity_token(self, entity_id: int, kind: str, topic: str, type_name: str,
                     type_hash: str, qos: str) -> str:
        """A publisher's (``MP``) or subscription's (``MS``) liveliness token."""
        return (f"{self._prefix(entity_id, kind)}/{mangle(topic)}/{mangle(type_name)}/"
                f"{mangle(type_hash)}/{qos}")


def gid_of(token: str) -> bytes:
    """An entity's GID: XXH3-128 of its token key expression, low then high 64 bits, LE."""
    import xxhash

    return int(xxhash.xxh3_128_intdigest(token.encode())).to_bytes(GID_SIZE, "little")


def attachment(sequence_number: int, source_timestamp_ns: int, gid: bytes) -> bytes:
    """The attachment of one put (module docstring)."""
    from zenoh.ext import Int64, UInt8, z_serialize

    if len(gid) != GID_SIZE:
        raise ValueError(f"gid: expected {GID_SIZE} bytes, got {len(gid)}")
    data = z_serialize((Int64(sequence_number), Int64(source_timestamp_ns),
                        [UInt8(b) for b in gid]))
    return bytes(data.to_bytes())


def parse_attachment(data: bytes) -> tuple[int, int, bytes]:
    """(sequence number, source timestamp ns, GID) of an attachment; ValueError if it is
    not one."""
    if len(data) != 8 + 8 + 1 + GID_SIZE or data[16] != GID_SIZE:
        raise ValueError(f"not an rmw_zenoh attachment ({len(data)} bytes)")
    seq = int.from_bytes(data[0:8], "little", signed=True)
    stamp = int.from_bytes(data[8:16], "little", signed=True)
    return seq, stamp, bytes(data[17:])
