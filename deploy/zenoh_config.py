"""Zenoh session profiles as data (DESIGN §2 ``deploy/``: local, multi-host).

A profile is a plain dict of json5 fragments keyed by Zenoh config path; :func:`to_zenoh`
turns it into a ``zenoh.Config``. Keeping them as data lets a test (or a user) read what a
profile sets without opening a session.

Every profile turns multicast scouting off: services find each other only through the
endpoints they are given, so two test runs on one host (or two teams on one LAN) never meet
by accident. The lease is short so that a dead process is noticed within ~2 s (the default
10 s would keep a crashed service's liveliness token and routes alive for that long).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any, Literal

DEFAULT_ROUTER_ENDPOINT = "tcp/127.0.0.1:7447"
"""Where ``dynobs run`` listens and where nodes connect unless told otherwise."""
DEFAULT_LEASE_MS = 1000
"""transport/link/tx/lease: with keep_alive 4 a silent peer is dropped after 1 s."""

Mode = Literal["router", "client", "peer"]

_COMMON: dict[str, Any] = {
    "scouting/multicast/enabled": False,
    "scouting/gossip/enabled": False,
    "transport/link/tx/lease": DEFAULT_LEASE_MS,
    "transport/link/tx/keep_alive": 4,
    # Stamps on every sample let `dynobs echo` and the benchmarks read the send time.
    "timestamping/enabled": True,
}

PROFILES: dict[str, dict[str, Any]] = {
    # The embedded router inside `dynobs run`: listens, connects nowhere.
    "local-router": {**_COMMON, "mode": "router", "connect/endpoints": []},
    # A service on the same host as the router.
    "local-client": {**_COMMON, "mode": "client", "listen/endpoints": []},
    # A peer that meets others only through explicit endpoints (multi-host without router).
    "peer": {**_COMMON, "mode": "peer"},
}


def profile(
    mode: Mode,
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    lease_ms: int = DEFAULT_LEASE_MS,
) -> dict[str, Any]:
    """The json5 fragments of one session: a named profile plus its endpoints."""
    if lease_ms <= 0:
        raise ValueError(f"lease_ms must be positive, got {lease_ms}")
    base = {"router": "local-router", "client": "local-client", "peer": "peer"}.get(mode)
    if base is None:
        raise ValueError(f"mode must be router, client or peer, got {mode!r}")
    if mode == "client" and not connect:
        raise ValueError("mode client needs at least one connect endpoint")
    frag = dict(PROFILES[base])
    frag["transport/link/tx/lease"] = lease_ms
    if connect:
        frag["connect/endpoints"] = list(connect)
    if listen:
        frag["listen/endpoints"] = list(listen)
    elif mode == "router":
        frag["listen/endpoints"] = [DEFAULT_ROUTER_ENDPOINT]
    return frag


def to_zenoh(fragments: Mapping[str, Any]) -> Any:
    """A ``zenoh.Config`` with every fragment inserted (zenoh imported only here)."""
    import zenoh

    conf = zenoh.Config()
    for key, value in fragments.items():
        conf.insert_json5(key, json.dumps(value))
    return conf
