"""``--secure DIR`` for the commands: the secured router of a run or a launch host, and the
operator commands' authenticated sessions (docs/security.md).

- :func:`run_router` is the router of ``dynobs run`` (profile ``local-router``); under
  ``--secure DIR`` it admits only DIR's identities (usrpwd) and applies the access control
  :mod:`deploy.acl` derives from the graph. :func:`check_run` finds, before anything starts,
  every identity a run needs (each service's, the observer's for a recording or a viewer).
- :func:`secure_host_router` does the same to a launch host's ``host-router`` fragments: the
  router also presents its own identity ``router-{host}`` to the routers it connects to, and
  admits the other hosts' routers by their certificates' common names. Several hosts need a
  ``[tls]`` table: Zenoh's usrpwd authenticates only the side that dials, so on plain TCP a
  router could not tell the other host's router from anyone with a password.
- :func:`add_secure_arguments` + :func:`identity_from` + :func:`operator_session` give the
  operator commands (``swap``, ``stop``, ``status``, ``echo``, ``record``, ``launch --add``)
  ``--secure DIR|FILE`` and ``--identity NAME`` (default ``operator``). A bad secrets path or
  refused credentials is printed as one line and exits 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn, Protocol

from transport.auth import OBSERVER, OPERATOR, Identity, SecretsError, load_identity

if TYPE_CHECKING:  # imported where used: a command's --help stays light (deploy/cli.py)
    from deploy.graph import Graph
    from deploy.secrets import Secrets


class RunOptions(Protocol):
    """What this module reads of :class:`deploy.run_plan.RunOptions` (not imported: the run
    plan imports the commands that import this module)."""

    secure: Path | None
    robot: str
    graph: Path
    listen: str
    score: bool
    record: Path | None
    viz: bool

UNSECURED = ("UNSECURED: anyone who reaches this router may read, drive and stop "
             "everything (--secure DIR; docs/security.md)")
"""The plain default's note in the start line of ``dynobs run`` and ``dynobs launch``."""


def open_listen_warning(listen: str, secure: Path | None,
                        what: str = "--listen") -> str | None:
    """The warning for a router listening beyond this host without ``--secure`` (issue
    #16), None when `listen` is loopback (or not tcp/tls/udp host:port) or secured; `what`
    names where `listen` came from (``dynobs run --listen``, a launch file's key)."""
    import ipaddress
    import re

    if secure is not None:
        return None
    m = re.match(r"^(?:tcp|tls|udp|quic)/(?:\[([^\]]+)\]|([^:/\[\]]+)):\d+", listen)
    if m is None:
        return None
    host = m.group(1) or m.group(2)
    if host == "localhost":
        return None
    try:
        if ipaddress.ip_address(host).is_loopback:
            return None
    except ValueError:
        pass  # a host name: it may be reached from elsewhere
    return (f"warning: {what} {listen} without --secure: other hosts can reach this "
            "router and read, drive and stop everything (docs/security.md)")


def secured_note(secrets: Path) -> str:
    return f"secured by {secrets} (identities and default-deny access control)"


def needed_identities(g: Graph, opts: RunOptions) -> list[str]:
    """The identities a run of `g` with `opts` authenticates as: every service, and the
    observer when a recording (``--record``) or a viewer runs. The scoring recorder needs
    none: it declares on the router's own session (deploy/recorder.py)."""
    names = [s.name for s in g.services]
    if opts.record is not None or opts.viz:
        names.append(OBSERVER)
    return names


def _secrets(opts: RunOptions, g: Graph, only: Iterable[str] | None = None) -> Secrets:
    from deploy.secrets import load_secrets

    assert opts.secure is not None
    secrets = load_secrets(opts.secure)
    names = needed_identities(g, opts)
    if only is not None:
        keep = set(only) | {OBSERVER}
        names = [n for n in names if n in keep]
    secrets.require(opts.robot, names, "this run")
    return secrets


def check_run(opts: RunOptions, g: Graph) -> None:
    """SecretsError unless `opts.secure` holds every identity the run of `g` needs."""
    if opts.secure is not None:
        _secrets(opts, g)


def run_router(opts: RunOptions, g: Graph) -> dict[str, Any]:
    """The fragments of the router of ``dynobs run``: plain, or secured by `opts.secure`."""
    from deploy.acl import access_control
    from deploy.graph import load_graph
    from transport.auth import router_fragments
    from transport.config import profile

    frag = profile("router", listen=[opts.listen])
    if opts.secure is not None:
        secrets = _secrets(opts, g)
        frag.update(router_fragments(secrets.dictionary,
                                     access_control(secrets, load_graph(opts.graph))))
    return frag


def secure_host_router(router: Mapping[str, Any], opts: RunOptions, g: Graph, host: str,
                       local: Sequence[str], peer_hosts: Sequence[str], tls: bool
                       ) -> dict[str, Any]:
    """A launch host's `router` fragments secured by `opts.secure` (see the module doc);
    `local` are the services this host starts, `peer_hosts` the other hosts' names."""
    from deploy.acl import access_control
    from deploy.graph import load_graph
    from deploy.secrets import router_name
    from transport.auth import router_fragments

    assert opts.secure is not None
    if peer_hosts and not tls:
        raise SecretsError("--secure over several hosts needs a [tls] table in the launch "
                           "file: the routers admit each other by certificate "
                           "(docs/security.md)")
    secrets = _secrets(opts, g, local)
    own = secrets.identity(opts.robot, router_name(host)) if peer_hosts else None
    acl = access_control(secrets, load_graph(opts.graph), {opts.robot: list(peer_hosts)})
    return {**router, **router_fragments(secrets.dictionary, acl, own)}


# ---------------------------------------------------------------------------- commands


def add_secure_arguments(parser: argparse.ArgumentParser,
                         default_identity: str = OPERATOR) -> None:
    parser.add_argument("--secure", type=Path, default=None, metavar="DIR|FILE",
                        help="authenticate with an identity of this secrets directory, or "
                             "this identity file (dynobs secrets init; docs/security.md)")
    parser.add_argument("--identity", default=None, metavar="NAME",
                        help=f"with --secure DIR: which identity (default {default_identity})")
    parser.set_defaults(default_identity=default_identity)


def _fail(command: str, exc: Exception) -> NoReturn:
    print(f"dynobs {command}: {exc}", file=sys.stderr, flush=True)
    raise SystemExit(2)


def identity_from(args: argparse.Namespace, robot: str, command: str) -> Identity | None:
    """The identity ``--secure``/``--identity`` name (None without --secure); a bad one is
    printed and exits 2."""
    secure: Path | None = getattr(args, "secure", None)
    if secure is None:
        return None
    name = getattr(args, "identity", None)
    if name is None and secure.is_dir():
        name = getattr(args, "default_identity", OPERATOR)
    try:
        return load_identity(secure.expanduser(), robot, name)
    except SecretsError as exc:
        _fail(command, exc)


def operator_session(args: argparse.Namespace, robot: str, command: str,
                     connect: str | Sequence[str] | None = None) -> Any:
    """A client session of ``args.connect`` (or `connect`) as the command's identity;
    refused credentials are printed and exit 2."""
    from transport.session import CredentialsRefused, client_session

    identity = identity_from(args, robot, command)
    try:
        return client_session(connect if connect is not None else args.connect,
                              identity=identity)
    except CredentialsRefused as exc:
        _fail(command, exc)
