"""Zenoh session profiles as data (DESIGN §2 ``deploy/``: local, multi-host).

The profiles (``docs/deploy.md`` says which to use where):

- ``local-router``: the embedded router of ``dynobs run``; listens, connects nowhere.
- ``local-client``: every service, connected to its host's router.
- ``host-router``: the router of one host of a multi-host launch (``dynobs launch``): listens
  on that host's interface address(es) and connects to the other hosts' routers, retrying
  until they are up.
- ``peer``: a peer that meets others only through explicit endpoints.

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

DEFAULT_HOST_LEASE_MS = 3000
"""Lease of a multi-host router: a link between hosts (often Wi-Fi to a robot) survives a
dropout shorter than this; a host that died is noticed within about this long."""
HOST_CONNECT_RETRY: dict[str, Any] = {
    "period_init_ms": 250,
    "period_max_ms": 2000,
    "period_increase_factor": 2,
}
"""How a host router retries a router that is not up yet (hosts start in any order): first
after 250 ms, then doubling up to every 2 s, so a late host is linked within ~2 s."""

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
    # One host's router in a multi-host launch: listens on the host's address(es), connects
    # to the other hosts' routers. timeout_ms -1 with exit_on_failure false: opening does not
    # fail when a peer router is down, the connection is retried in the background forever
    # (0 would mean "try once", and a host started before the other would never link).
    "host-router": {
        **_COMMON,
        "mode": "router",
        "transport/link/tx/lease": DEFAULT_HOST_LEASE_MS,
        "connect/timeout_ms": -1,
        "connect/exit_on_failure": False,
        "connect/retry": HOST_CONNECT_RETRY,
    },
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


def host_router(
    listen: Sequence[str],
    connect: Sequence[str] = (),
    lease_ms: int = DEFAULT_HOST_LEASE_MS,
) -> dict[str, Any]:
    """The ``host-router`` profile: listen on `listen` (this host's endpoints, reachable from
    the other hosts), connect to `connect` (the other hosts' routers)."""
    if lease_ms <= 0:
        raise ValueError(f"lease_ms must be positive, got {lease_ms}")
    if not listen:
        raise ValueError("listen: a host router needs at least one endpoint")
    frag = dict(PROFILES["host-router"])
    frag["transport/link/tx/lease"] = lease_ms
    frag["connect/retry"] = dict(HOST_CONNECT_RETRY)
    frag["listen/endpoints"] = list(listen)
    frag["connect/endpoints"] = list(connect)
    return frag


def to_zenoh(fragments: Mapping[str, Any]) -> Any:
    """A ``zenoh.Config`` with every fragment inserted (zenoh imported only here)."""
    import zenoh

    conf = zenoh.Config()
    for key, value in fragments.items():
        conf.insert_json5(key, json.dumps(value))
    return conf
