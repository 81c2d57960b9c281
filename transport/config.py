"""Zenoh session profiles as data (design §2 ``transport/``: local, multi-host).

The profiles (``docs/deploy.md`` says which to use where):

- ``local-router``: the embedded router of ``dynobs run``; listens, connects nowhere.
- ``local-client``: every service, connected to its host's router.
- ``host-router``: the router of one host of a multi-host launch (``dynobs launch``): listens
  on that host's interface address(es) and connects to the other hosts' routers, retrying
  until they are up.
- ``host-router-tls``: ``host-router`` for links between hosts over ``tls/`` endpoints with
  mutual authentication (the "secure" profile; ``docs/deploy.md``, "Secure links (TLS)"):
  each router presents its host's certificate both when it listens and when it connects, and
  accepts only peers whose certificate chains to the launch's CA. :func:`host_router` with
  ``tls=`` adds the certificate files (made by ``dynobs launch --make-certs``).
- ``peer``: a peer that meets others only through explicit endpoints.

A profile is a plain dict of json5 fragments keyed by Zenoh config path; :func:`to_zenoh`
turns it into a ``zenoh.Config``. Keeping them as data lets a test (or a user) read what a
profile sets without opening a session.

Every profile turns multicast scouting off: services find each other only through the
endpoints they are given, so two test runs on one host (or two teams on one LAN) never meet
by accident. Every profile caps the size of a message a link reassembles at just above the
protocol's largest payload (:data:`RX_MAX_MESSAGE_BYTES`; Zenoh's default is 1 GiB). The
lease is short so that a dead process is noticed within ~2 s (the default 10 s would keep a
crashed service's liveliness token and routes alive for that long).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from protocol.limits import MAX_MESSAGE_BYTES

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

CLIENT_RECONNECT: dict[str, Any] = {
    "period_init_ms": 250,
    "period_max_ms": 1000,
    "period_increase_factor": 2,
}
"""How a service retries its router after losing it: within 1 s of the router being back, so
a restarted router is rejoined well inside :data:`ROUTER_GRACE_S`
(docs/decisions/run-id-and-router-grace.md)."""

RUN_ID_ENV = "DYNOBS_RUN_ID"
"""The environment variable that gives a service its run: the Zenoh id of the router of the
``dynobs run`` or ``dynobs launch`` host that started it (:func:`new_run_id`). The service
joins only that router and exits when it is gone for longer than :data:`ROUTER_GRACE_S`
(services/run_guard.py)."""

RX_MARGIN_BYTES = 64 * 1024
"""What a Zenoh message may carry beyond our payload (key expression, timestamp, encoding,
QoS and fragment headers: well under 1 KiB on our keys) (docs/decisions/rx-max-message-size.md)."""
RX_MAX_MESSAGE_BYTES = MAX_MESSAGE_BYTES + RX_MARGIN_BYTES
"""``transport/link/rx/max_message_size`` of every session: the largest Zenoh message
(after defragmentation) a link accepts. Zenoh's default is 1 GiB; ours is the protocol's
largest valid payload (:data:`protocol.MAX_MESSAGE_BYTES`) plus :data:`RX_MARGIN_BYTES`. A
larger message is dropped by the first of our sessions it reaches (the router, for a client
that is not ours), before it is reassembled, and the link it came on stays open
(tests/transport/test_rx_limit.py)."""

ROUTER_GRACE_S = 5.0
"""How long a service waits for its run's router to come back before it exits
(docs/decisions/run-id-and-router-grace.md)."""


def new_run_id() -> str:
    """A fresh run id: 32 hex digits, a valid Zenoh id (no leading 0), set as the run's
    router's ``id`` so that its services can tell it from any later router on the port."""
    import secrets

    return f"{secrets.randbits(128) | (1 << 127):x}"


Mode = Literal["router", "client", "peer"]


@dataclass(frozen=True)
class TlsFiles:
    """One host's TLS material, as absolute paths (Zenoh opens them from its own cwd).

    Made by ``dynobs launch --make-certs`` (:mod:`deploy.tls`)."""

    ca: Path
    """The CA certificate every peer's certificate must chain to."""
    cert: Path
    """This host's certificate, presented when listening and when connecting."""
    key: Path
    """This host's private key."""

_COMMON: dict[str, Any] = {
    "scouting/multicast/enabled": False,
    "scouting/gossip/enabled": False,
    "transport/link/tx/lease": DEFAULT_LEASE_MS,
    "transport/link/tx/keep_alive": 4,
    # Nothing longer than the protocol's largest message is reassembled (RX_MAX_MESSAGE_BYTES).
    "transport/link/rx/max_message_size": RX_MAX_MESSAGE_BYTES,
    # Stamps on every sample let `dynobs echo` and the benchmarks read the send time.
    "timestamping/enabled": True,
    # No shared-memory pools: a receiver would map each sender's 16 MiB pool, and its pages
    # would count in the receiver's memory (docs/decisions/no-zenoh-shared-memory.md).
    "transport/shared_memory/enabled": False,
}

PROFILES: dict[str, dict[str, Any]] = {
    # The embedded router inside `dynobs run`: listens, connects nowhere.
    "local-router": {**_COMMON, "mode": "router", "connect/endpoints": []},
    # A service on the same host as the router.
    # A lost router is retried quickly (CLIENT_RECONNECT); a service that has a run id exits
    # when its router is gone for ROUTER_GRACE_S or another router answers (run_guard).
    "local-client": {**_COMMON, "mode": "client", "listen/endpoints": [],
                     "connect/retry": CLIENT_RECONNECT},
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
PROFILES["host-router-tls"] = {
    **PROFILES["host-router"],
    # Mutual TLS: a listener demands the connecting router's certificate too, so a host
    # without one signed by the CA is refused (server-only TLS would admit anyone).
    "transport/link/tls/enable_mtls": True,
    # The dialling router checks that the address it dialled is in the listener's
    # certificate (subjectAltName), so a stolen certificate of one host cannot pose as
    # another host's address.
    "transport/link/tls/verify_name_on_connect": True,
    # A link whose certificate expires is closed instead of living on past the expiry.
    "transport/link/tls/close_link_on_expiration": True,
}


def profile(
    mode: Mode,
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    lease_ms: int = DEFAULT_LEASE_MS,
) -> dict[str, Any]:
    """The json5 fragments of one session: a named profile plus its endpoints. Its Zenoh id
    is random; a run's router sets its own with ``{**fragment, "id": new_run_id()}``."""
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
    tls: TlsFiles | None = None,
) -> dict[str, Any]:
    """The ``host-router`` profile: listen on `listen` (this host's endpoints, reachable from
    the other hosts), connect to `connect` (the other hosts' routers).

    With `tls`, the ``host-router-tls`` profile: every ``tls/`` link, listening or
    connecting, presents `tls.cert` and accepts only peers whose certificate chains to
    `tls.ca`. Non-``tls/`` endpoints in `listen` (the loopback one this host's services use)
    are unaffected."""
    if lease_ms <= 0:
        raise ValueError(f"lease_ms must be positive, got {lease_ms}")
    if not listen:
        raise ValueError("listen: a host router needs at least one endpoint")
    frag = dict(PROFILES["host-router" if tls is None else "host-router-tls"])
    if tls is not None:
        # Absolute: zenoh opens them relative to the process's cwd, not the launch file.
        ca, cert, key = (str(p.resolve()) for p in (tls.ca, tls.cert, tls.key))
        frag["transport/link/tls/root_ca_certificate"] = ca
        frag["transport/link/tls/listen_certificate"] = cert
        frag["transport/link/tls/listen_private_key"] = key
        frag["transport/link/tls/connect_certificate"] = cert
        frag["transport/link/tls/connect_private_key"] = key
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
