"""A subscription decoded as ``Header`` (the lockstep simulator's awaits): the node gets each
message's header, and bad input is still refused, counted per reason and visible in status."""

from __future__ import annotations

import msgpack

from protocol import Header, encode, keys
from services.runtime import Node, NodeConfig
from tests.protocol.samples import every_message
from tests.transport.helpers import client, endpoint, router, wait_until
from transport.session import query_json

PORT = 28901


def test_a_header_subscription_reads_every_type_and_counts_what_it_refuses() -> None:
    conf = NodeConfig(connect=(endpoint(PORT),))
    key = keys.perception("*")
    with router(PORT), client(PORT) as other, Node("probe", conf, handle_signals=False) as node:
        node.subscribe(key, Header)
        node.announce()
        pub = other.declare_publisher(keys.perception("cba2"))
        assert wait_until(lambda: pub.matching_status.matching, 5.0)
        messages = every_message()
        pub.put(b"\xc1 not msgpack")
        pub.put(msgpack.packb({"v": 1, "type": "Tracks", "robot": "r1", "stamp": 0.0}))  # no seq
        command = next(m for m in messages if m.TYPE == "VelocityCommand")
        pub.put(msgpack.packb({**msgpack.unpackb(encode(command), raw=False),
                               "reason": "x" * 5000}))  # over its type's 4 KiB
        wrong_robot = msgpack.unpackb(encode(messages[0]), raw=False)
        pub.put(msgpack.packb({**wrong_robot, "robot": "r2"}))
        for seq, msg in enumerate(messages):
            raw = msgpack.unpackb(encode(msg), raw=False)
            pub.put(msgpack.packb({**raw, "seq": seq}))
        got = []
        while len(got) < len(messages):
            item = node.receive(timeout_s=5.0)
            assert item is not None, f"only {len(got)} of {len(messages)} headers arrived"
            got.append(item)
        assert [g.msg.seq for g in got] == list(range(len(messages)))
        assert all(isinstance(g.msg, Header) for g in got)
        assert [g.msg.of for g in got] == [m.TYPE for m in messages]
        assert {g.key for g in got} == {keys.perception("cba2")}

        status = query_json(other, keys.admin("probe", "status"), 2.0)[keys.admin("probe")]
        assert status["keys"][key]["received"] == len(messages)
        assert status["keys"][key]["rejected"] == 4, status["keys"][key]
        assert status["keys"][key]["rejected_by"] == {"decode": 2, "too_large": 1, "robot": 1}
