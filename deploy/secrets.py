"""``dynobs secrets init DIR``: the identities of a secured deployment (docs/security.md).

``dynobs secrets init DIR [--robot R] [--operator NAME]... [--observer NAME]... [--launch
FILE | --hosts NAME,...]`` writes, in the layout :mod:`transport.auth` reads:

- one identity per service of the graph (``deploy/graph.toml``): ``simulator``,
  ``odometry``, ``features``, ``fusion``, ``controller``, and one per classifier method
  (``--methods``, default every registered one, so that a swap can become any of them);
- the ``operator`` and ``observer`` identities (more with ``--operator NAME`` /
  ``--observer NAME``, e.g. one per person);
- with ``--launch FILE`` (its robot and hosts) or ``--hosts``: ``router-{host}`` for each
  launch host's router;
- ``DIR/passwords``, the routers' user/password dictionary, rewritten from every identity of
  every robot in DIR.

Passwords are 32 random URL-safe characters (:func:`secrets.token_urlsafe`). Files are
created mode 0600 (never briefly readable by others: ``O_EXCL`` with the mode), directories
0700. Running it again on the same DIR keeps every existing identity and adds what is
missing (another ``--robot``, a new operator); to revoke one, delete its file and run it
again, then restart the routers (Zenoh reads the dictionary and the access control once,
when a router opens).

:func:`load_secrets` is what a secured router reads: every identity of DIR, checked against
the dictionary. Exit status: 0, or 2 naming what is wrong.
"""

from __future__ import annotations

import argparse
import os
import secrets as random_source
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from deploy.graph import DEFAULT_GRAPH, Graph, GraphError, load_graph
from transport.auth import (
    OBSERVER,
    OPERATOR,
    PASSWORDS,
    Identity,
    SecretsError,
    identity_path,
    private_problem,
    read_identity,
    user_name,
)

ROUTER_PREFIX = "router-"
"""A launch host's router is identity ``router-{host}``."""
PASSWORD_BYTES = 24
"""token_urlsafe(24): 32 characters, 192 random bits."""


@dataclass(frozen=True)
class Secrets:
    """Every identity of a secrets directory, by robot and name."""

    directory: Path
    identities: Mapping[str, Mapping[str, Identity]]
    """robot -> identity name -> identity."""

    @property
    def dictionary(self) -> Path:
        return self.directory / PASSWORDS

    def robots(self) -> list[str]:
        return sorted(self.identities)

    def of(self, robot: str) -> Mapping[str, Identity]:
        return self.identities.get(robot, {})

    def require(self, robot: str, names: Iterable[str], what: str) -> None:
        """SecretsError naming every identity of `names` that `robot` lacks (`what` needs
        them) and the command that makes them."""
        have = self.of(robot)
        missing = [n for n in dict.fromkeys(names) if n not in have]
        if missing:
            raise SecretsError(f"--secure {self.directory}: robot {robot} has no identity "
                               f"{', '.join(missing)}, which {what} needs (dynobs secrets "
                               f"init {self.directory} --robot {robot} adds them)")

    def identity(self, robot: str, name: str) -> Identity:
        self.require(robot, [name], "this")
        return self.of(robot)[name]


def router_name(host: str) -> str:
    return ROUTER_PREFIX + host


def graph_identities(graph: Graph, methods: Sequence[str]) -> list[str]:
    """The service identities of `graph`: every service, a per-method one once per method."""
    names = [s.name for s in graph.services if not s.per_method]
    return names + [m for m in methods if m not in names]


def _write_private(path: Path, text: str) -> None:
    """`text` into a new file `path`, mode 0600 from its creation."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as out:
        out.write(text)


def _private_dir(path: Path) -> None:
    path.mkdir(mode=0o700, parents=True, exist_ok=True)
    path.chmod(0o700)


def _new_identity(directory: Path, robot: str, name: str, role: str) -> Path | None:
    """Write identity `name` unless it exists (then check its role); the path if written."""
    import json

    path = identity_path(directory, robot, name)
    if path.exists():
        old = read_identity(path)
        if old.role != role:
            raise SecretsError(f"{path} exists with role {old.role}, not {role}; choose "
                               "another name")
        return None
    body = {"robot": robot, "name": name, "role": role, "user": user_name(robot, name),
            "password": random_source.token_urlsafe(PASSWORD_BYTES)}
    _write_private(path, json.dumps(body, indent=2) + "\n")
    return path


def write_dictionary(directory: Path) -> Path:
    """``DIR/passwords`` from every identity in DIR (replaced atomically, mode 0600)."""
    lines = [f"{i.user}:{i.password}\n" for robot in _read_all(directory).values()
             for i in robot.values()]
    target = directory / PASSWORDS
    tmp = directory / f".{PASSWORDS}.{os.getpid()}"
    tmp.unlink(missing_ok=True)
    _write_private(tmp, "".join(sorted(lines)))
    tmp.replace(target)
    return target


def init_secrets(directory: Path, robot: str, services: Sequence[str],
                 operators: Sequence[str] = (OPERATOR,), observers: Sequence[str] = (OBSERVER,),
                 hosts: Sequence[str] = ()) -> list[Path]:
    """Add robot `robot`'s identities to `directory` (made if missing); the files written.

    `services` are service identities (:func:`graph_identities`), then the operators,
    observers and one ``router-{host}`` per host. Existing identities are kept."""
    user_name(robot, "x")  # a bad robot id fails before anything is written
    wanted: dict[str, str] = {}
    for role, names in (("service", services), ("operator", operators),
                        ("observer", observers), ("router", [router_name(h) for h in hosts])):
        for name in names:
            user_name(robot, name)
            if name in wanted and wanted[name] != role:
                raise SecretsError(f"identity {name!r} cannot be both {wanted[name]} and "
                                   f"{role}; choose another name")
            if role in ("operator", "observer") and name.startswith(ROUTER_PREFIX):
                raise SecretsError(f"identity {name!r}: {ROUTER_PREFIX}* names are routers'")
            wanted[name] = role
    _private_dir(directory)
    _private_dir(directory / robot)
    written = [p for name, role in wanted.items()
               if (p := _new_identity(directory, robot, name, role)) is not None]
    write_dictionary(directory)
    return written


def _read_all(directory: Path) -> dict[str, dict[str, Identity]]:
    out: dict[str, dict[str, Identity]] = {}
    for robot_dir in sorted(p for p in directory.iterdir() if p.is_dir()):
        for path in sorted(robot_dir.glob("*.json")):
            ident = read_identity(path)
            if ident.robot != robot_dir.name or path.stem != ident.name:
                raise SecretsError(f"{path}: holds identity {ident.user}, which belongs in "
                                   f"{directory / ident.robot / ident.name}.json")
            out.setdefault(ident.robot, {})[ident.name] = ident
    return out


def load_secrets(directory: Path) -> Secrets:
    """Every identity of `directory`, checked against its dictionary; SecretsError naming
    the file and the fix."""
    if not directory.is_dir():
        raise SecretsError(f"--secure {directory}: no such secrets directory (make it with "
                           f"dynobs secrets init {directory})")
    identities = _read_all(directory)
    if not identities:
        raise SecretsError(f"--secure {directory}: no identities in it (make them with "
                           f"dynobs secrets init {directory})")
    dictionary = directory / PASSWORDS
    try:
        lines = dictionary.read_text().splitlines()
    except OSError as exc:
        raise SecretsError(f"--secure {directory}: cannot read {dictionary}: "
                           f"{exc.strerror or exc} (dynobs secrets init {directory} "
                           "writes it)") from exc
    problem = private_problem(dictionary)
    if problem is not None:
        raise SecretsError(problem)
    expected = {f"{i.user}:{i.password}" for robot in identities.values()
                for i in robot.values()}
    if {line for line in lines if line.strip()} != expected:
        raise SecretsError(f"{dictionary} does not match the identity files beside it; "
                           f"run dynobs secrets init {directory} again to rewrite it")
    return Secrets(directory, identities)


# ---------------------------------------------------------------------------- the command


def _names(values: Sequence[str] | None, default: str) -> list[str]:
    items = [n.strip() for v in (values or [default]) for n in v.split(",") if n.strip()]
    return list(dict.fromkeys(items))


def _robot_and_hosts(args: argparse.Namespace) -> tuple[str, list[str]]:
    hosts = _names([args.hosts], "") if args.hosts else []
    robot = args.robot
    if args.launch is not None:
        from deploy.launch_file import load_launch

        launch = load_launch(args.launch, args.graph)
        if robot is not None and robot != launch.robot:
            raise SecretsError(f"--robot {robot}: {args.launch} is robot {launch.robot}'s")
        robot = launch.robot
        hosts = list(dict.fromkeys([*hosts, *(h.name for h in launch.hosts)]))
    return robot or "r1", hosts


def run_init(args: argparse.Namespace) -> int:
    from services.classifiers import registry

    try:
        robot, hosts = _robot_and_hosts(args)
        graph = load_graph(args.graph)
        methods = (_names([args.methods], "") if args.methods is not None
                   else registry.available())
        services = graph_identities(graph, methods)
        written = init_secrets(args.directory, robot, services,
                               _names(args.operator, OPERATOR), _names(args.observer, OBSERVER),
                               hosts)
        secrets = load_secrets(args.directory)
    except (SecretsError, GraphError, ValueError, OSError) as exc:
        print(f"dynobs secrets init: {exc}", file=sys.stderr)
        return 2
    mine = secrets.of(robot)
    print(f"{args.directory}/{robot}: {len(mine)} identities ({len(written)} new): "
          + ", ".join(f"{n} ({i.role})" for n, i in sorted(mine.items())))
    users = sum(len(ids) for ids in secrets.identities.values())
    print(f"{secrets.dictionary}: the routers' dictionary, {users} users of robots "
          f"{', '.join(secrets.robots())}")
    print("every file is mode 0600: give each host the directory, each operator or observer "
          "only their own identity file (docs/security.md)")
    return 0


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("secrets", help="make the identities of a secured deployment",
                              description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    init = sub.add_parser("init", help="write identities into DIR (keeps existing ones)")
    init.add_argument("directory", type=Path, metavar="DIR")
    init.add_argument("--robot", default=None, help="robot id (default r1, or the launch's)")
    init.add_argument("--methods", default=None, metavar="M1,M2",
                      help="classifier identities (default: every registered classifier)")
    init.add_argument("--operator", action="append", default=None, metavar="NAME",
                      help=f"an operator identity (repeatable; default {OPERATOR})")
    init.add_argument("--observer", action="append", default=None, metavar="NAME",
                      help=f"an observer identity (repeatable; default {OBSERVER})")
    init.add_argument("--launch", type=Path, default=None, metavar="LAUNCH.toml",
                      help="also a router identity per host of this launch file (its robot)")
    init.add_argument("--hosts", default=None, metavar="NAME,...",
                      help="also a router identity per named launch host")
    init.add_argument("--graph", type=Path, default=DEFAULT_GRAPH)
    init.set_defaults(func=run_init)
