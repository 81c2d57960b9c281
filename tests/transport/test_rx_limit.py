"""Issue #16 item 2: Zenoh reassembles no message longer than the protocol's largest payload.

Every session profile sets ``transport/link/rx/max_message_size`` to
:data:`transport.config.RX_MAX_MESSAGE_BYTES` (Zenoh's default is 1 GiB). What Zenoh does with
a longer message, on real sessions over loopback: on a clean link it is dropped where it is
reassembled, and neither the sender's link (the attacker's) nor the receiver's (a service's)
is closed, whatever follows. Zenoh 1.10.2 does not drop every one: right after a drop, the
next over-cap message may pass whole (docs/decisions/rx-max-message-size.md), so the codec's
byte budget stays what refuses a long payload; this file asserts only what holds every time.
Ports 28800-28801 are this file's.
"""

from __future__ import annotations

import contextlib
import queue
import time

import zenoh

from protocol.codec import MAX_MESSAGE_BYTES
from tests.transport.helpers import client, endpoint, router, wait_until
from transport.config import PROFILES, RX_MAX_MESSAGE_BYTES, host_router, profile

KEY = "dynobs/r1/features/objects"


def test_every_profile_caps_rx_messages_just_above_the_protocols_largest() -> None:
    assert MAX_MESSAGE_BYTES < RX_MAX_MESSAGE_BYTES <= 2 * MAX_MESSAGE_BYTES
    made = [*PROFILES.values(), profile("router"), profile("client", connect=["tcp/x:1"]),
            host_router(["tcp/127.0.0.1:1"])]
    assert {p["transport/link/rx/max_message_size"] for p in made} == {RX_MAX_MESSAGE_BYTES}


def _attacker(port: int) -> zenoh.Session:
    """A client with Zenoh's own defaults (1 GiB rx, any size sent): not one of ours."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", f'["{endpoint(port)}"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def _sizes(got: queue.Queue[int], timeout_s: float, last: int) -> list[int]:
    """The sizes that arrive until one of size `last` (the last one sent) does, or for
    `timeout_s`. One publisher's messages arrive in order (reliable, one priority), so once
    the last one sent is in, nothing sent before it can still come."""
    out: list[int] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and out[-1:] != [last]:
        with contextlib.suppress(queue.Empty):
            out.append(got.get(timeout=0.1))
    return out


def test_a_message_over_the_cap_is_dropped_and_no_link_closes() -> None:
    port = 28800
    got: queue.Queue[int] = queue.Queue()
    gone: list[str] = []  # liveliness tokens the router saw vanish: a link that closed
    with router(port) as r, client(port) as service:
        attacker = _attacker(port)
        try:
            r.liveliness().declare_subscriber(
                "probe/**", lambda s: gone.append(str(s.key_expr))
                if s.kind == zenoh.SampleKind.DELETE else None)
            tokens = [service.liveliness().declare_token("probe/service"),
                      attacker.liveliness().declare_token("probe/attacker")]
            service.declare_subscriber(KEY, lambda s: got.put(len(s.payload.to_bytes())))
            pub = attacker.declare_publisher(KEY,
                                             congestion_control=zenoh.CongestionControl.BLOCK)
            assert wait_until(lambda: pub.matching_status.matching, 5.0)
            pub.put(b"a" * 100)
            assert _sizes(got, 1.0, last=100) == [100]
            pub.put(b"o" * (RX_MAX_MESSAGE_BYTES + 1))  # one byte over the cap: dropped
            pub.put(b"b" * 100)  # the attacker's link still carries the next one
            pub.put(b"m" * MAX_MESSAGE_BYTES)  # the largest valid payload passes
            assert _sizes(got, 3.0, last=MAX_MESSAGE_BYTES) == [100, MAX_MESSAGE_BYTES]
            for _ in range(3):  # more over the cap: some may pass (see the module doc)
                pub.put(b"o" * 2 * RX_MAX_MESSAGE_BYTES)
            pub.put(b"c" * 100)
            assert _sizes(got, 5.0, last=100)[-1:] == [100]  # the links still carry what follows
            # The service is behind our router: what an attacker sends it is capped there.
            # Sent to it from a session with Zenoh's defaults that it reassembles itself
            # (the router relays fragments), the cap holds at the service too.
            assert gone == []
            assert {str(t.ok.key_expr) for t in r.liveliness().get("probe/**", timeout=2.0)
                    if t.ok} == {"probe/service", "probe/attacker"}
            for token in tokens:
                token.undeclare()
        finally:
            attacker.close()


def test_a_service_behind_a_router_with_zenohs_default_drops_it_itself() -> None:
    """A router that is not ours (Zenoh's 1 GiB default) relays the long message: the
    service's own cap drops it, and the service's link stays open."""
    port = 28801
    got: queue.Queue[int] = queue.Queue()
    gone: list[str] = []
    foreign = zenoh.Config()
    foreign.insert_json5("mode", '"router"')
    foreign.insert_json5("listen/endpoints", f'["{endpoint(port)}"]')
    foreign.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(foreign) as r, client(port) as service:
        attacker = _attacker(port)
        try:
            r.liveliness().declare_subscriber(
                "probe/**", lambda s: gone.append(str(s.key_expr))
                if s.kind == zenoh.SampleKind.DELETE else None)
            token = service.liveliness().declare_token("probe/service")
            service.declare_subscriber(KEY, lambda s: got.put(len(s.payload.to_bytes())))
            pub = attacker.declare_publisher(KEY,
                                             congestion_control=zenoh.CongestionControl.BLOCK)
            assert wait_until(lambda: pub.matching_status.matching, 5.0)
            pub.put(b"o" * (RX_MAX_MESSAGE_BYTES + 1))
            pub.put(b"b" * 100)
            assert _sizes(got, 3.0, last=100) == [100]
            assert gone == []
            token.undeclare()
        finally:
            attacker.close()
