"""Two sessions in one process exchange an encoded message through a router (design §9.7)."""

from __future__ import annotations

import queue

import numpy as np

from protocol import Scan, decode, encode, keys
from tests.transport.helpers import client, router, wait_until

PORT = 27401


def test_two_clients_exchange_an_encoded_scan_through_a_router() -> None:
    got: queue.Queue[bytes] = queue.Queue()
    sent = Scan(robot="r1", seq=7, stamp=12.5, ranges=np.array([1.0, np.inf, 3.5]),
                bearings_rad=np.array([-0.1, 0.0, 0.1]), cone_rad=0.17, max_range=100.0,
                sensor_radius=5.0)
    with router(PORT), client(PORT) as pub_session, client(PORT) as sub_session:
        sub = sub_session.declare_subscriber(keys.scan(), lambda s: got.put(s.payload.to_bytes()))
        pub = pub_session.declare_publisher(keys.scan())
        assert wait_until(lambda: pub.matching_status.matching, 5.0)
        pub.put(encode(sent))
        received = decode(got.get(timeout=5.0), expected=Scan)
        sub.undeclare()
    assert received == sent
    assert np.isinf(received.ranges[1])
