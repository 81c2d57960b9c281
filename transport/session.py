"""The one way dynobs opens a Zenoh session, and the queries every tool shares.

Modelled on zenoh-python's examples (``with zenoh.open(conf) as session:``): a profile from
:mod:`transport.config` becomes a ``zenoh.Config`` here and nowhere else, and a failure to
open (``zenoh.ZError``: an unreachable router, a port in use, refused credentials) becomes a
:class:`TransportError` whose message says what was tried, so a command can print one line
instead of a traceback::

    with client_session("tcp/127.0.0.1:7447") as session:
        names = alive_services(session, "r1")
"""

from __future__ import annotations

import json
import re
import socket
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import zenoh

from protocol import keys
from transport.auth import USER_KEY
from transport.config import DEFAULT_LEASE_MS, profile, to_zenoh

if TYPE_CHECKING:
    from transport.auth import Identity


class TransportError(RuntimeError):
    """A Zenoh session could not be opened; the message names the endpoints."""


class CredentialsRefused(TransportError):
    """A router that is up refused this session's identity (``--secure``): a wrong password,
    an identity the router's secrets directory does not hold, or an unsecured router (which
    admits no credentials at all; docs/security.md)."""


class PortInUse(TransportError):
    """A listen endpoint's port is taken (another router or run is on it)."""


_TCP_LIKE = re.compile(r"^(tcp|tls)/(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.\-]+):(\d+)")


def _reachable(endpoint: str, timeout_s: float = 1.0) -> bool:
    """Whether something accepts TCP connections at `endpoint` (tcp/ or tls/ only)."""
    m = _TCP_LIKE.match(endpoint)
    if m is None:
        return False
    try:
        with socket.create_connection((m.group(2).strip("[]"), int(m.group(3))), timeout_s):
            return True
    except OSError:
        return False


def _refusal(fragments: Mapping[str, Any]) -> str | None:
    """Why a router that is up refused a client of `fragments`, or None when none is up."""
    if fragments.get("mode") != "client":
        return None
    up = [e for e in fragments.get("connect/endpoints") or [] if _reachable(e)]
    if not up:
        return None
    user = fragments.get(USER_KEY)
    if user is None:
        return (f"the router at {', '.join(up)} is up but refused the session: a secured "
                "router admits only identities of its secrets directory (give --secure)")
    return (f"the router at {', '.join(up)} refused identity {user}: a wrong password, an "
            "identity its secrets directory does not hold (made after the router started, or "
            "for another directory), or a router that is not secured (then leave out --secure)")


def _where(fragments: Mapping[str, Any]) -> str:
    parts = []
    for what in ("connect", "listen"):
        endpoints = fragments.get(f"{what}/endpoints") or []
        if endpoints:
            parts.append(f"{what} {', '.join(endpoints)}")
    return "; ".join(parts) or "no endpoints"


def open_session(fragments: Mapping[str, Any]) -> Any:
    """A session from profile `fragments` (:func:`transport.config.profile`, ...).

    Raises :class:`TransportError` when Zenoh refuses: the router is not reachable, the
    listen endpoint is taken, or the credentials are refused."""
    try:
        return zenoh.open(to_zenoh(fragments))
    except zenoh.ZError as exc:
        refusal = _refusal(fragments)
        if refusal is not None and USER_KEY in fragments:
            raise CredentialsRefused(f"cannot open a Zenoh session: {refusal}") from exc
        listen = fragments.get("listen/endpoints") or []
        if listen and "address already in use" in str(exc).lower():
            raise PortInUse(f"cannot listen on {', '.join(listen)}: the port is in use "
                            "(another router or dynobs run? pick another --listen)") from exc
        why = refusal or str(exc)
        raise TransportError(f"cannot open a Zenoh session ({_where(fragments)}): {why}") from exc


def client_session(connect: str | Sequence[str], lease_ms: int = DEFAULT_LEASE_MS,
                   identity: Identity | None = None) -> Any:
    """A client of the router(s) at `connect`: what every operator command opens; with
    `identity`, authenticated as it (a secured router, docs/security.md)."""
    endpoints = [connect] if isinstance(connect, str) else list(connect)
    fragments = profile("client", connect=endpoints, lease_ms=lease_ms)
    if identity is not None:
        fragments.update(identity.client_fragments())
    return open_session(fragments)


def router_session(listen: str | Sequence[str], lease_ms: int = DEFAULT_LEASE_MS) -> Any:
    """The embedded router of ``dynobs run`` (profile ``local-router``) on `listen`."""
    endpoints = [listen] if isinstance(listen, str) else list(listen)
    return open_session(profile("router", listen=endpoints, lease_ms=lease_ms))


def is_transport_error(exc: BaseException) -> bool:
    """Whether `exc` is Zenoh refusing a session or an operation (not a bug of ours)."""
    return isinstance(exc, TransportError | zenoh.ZError)


def query_json(session: Any, selector: str, timeout_s: float = 1.0) -> dict[str, Any]:
    """Every JSON reply to `selector`, by replying key; error replies as ``{"error": ...}``."""
    out: dict[str, Any] = {}
    for reply in session.get(selector, timeout=timeout_s):
        ok = reply.ok
        if ok is not None:
            try:
                out[str(ok.key_expr)] = json.loads(ok.payload.to_bytes())
            except ValueError as exc:
                out[str(ok.key_expr)] = {"error": f"reply is not JSON: {exc}"}
        else:
            err = reply.err
            replier = reply.replier_id
            name = f"<error from {replier}>" if replier is not None else "<error>"
            out[name] = {"error": err.payload.to_string() if err is not None else "unknown"}
    return out


def alive_services(
    session: Any, robot: str = keys.DEFAULT_ROBOT, timeout_s: float = 1.0
) -> set[str]:
    """Names of the services whose liveliness token ``alive/{service}`` is present."""
    names: set[str] = set()
    for reply in session.liveliness().get(keys.alive("*", robot), timeout=timeout_s):
        if reply.ok is not None:
            name = keys.service_from_alive_key(str(reply.ok.key_expr))
            if name:
                names.add(name)
    return names
