"""Identities of a secured deployment (``docs/security.md``): who a Zenoh session is.

``dynobs secrets init DIR`` (:mod:`deploy.secrets`) writes one identity file per service,
operator, observer and host router, each a small JSON object readable by its owner only::

    DIR/                     mode 0700
      passwords              mode 0600: the routers' usrpwd dictionary, USER:PASSWORD a line
      r1/                    one directory per robot id
        simulator.json       mode 0600: {"robot": "r1", "name": "simulator", "role": "service",
        ...                              "user": "r1.simulator", "password": "..."}
        operator.json        role "operator"; observer.json role "observer"
        router-base.json     role "router": the router of launch host "base"

A session presents its identity with Zenoh's user/password authentication
(``transport/auth/usrpwd``): :meth:`Identity.client_fragments`. A secured router checks it
against the ``passwords`` dictionary and applies the access control generated from the
service graph (:mod:`deploy.acl`) to the user name, ``ROBOT.NAME`` (a robot id and a service
name never contain a dot, so the name is unambiguous). :func:`router_fragments` is the
router's side as profile fragments (:mod:`transport.config`).

This module only reads identities (every node does, so it lives below the services); making
them is :mod:`deploy.secrets`.
"""

from __future__ import annotations

import json
import re
import stat
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROLES = ("service", "operator", "observer", "router")
"""service: a process of the graph (its rights come from its graph entry); operator: may
control (swap, stop, config, fusion's rule) and read; observer: may read data and status;
router: a launch host's router, linked to the other hosts' routers."""
OPERATOR = "operator"
"""The default operator identity (``dynobs swap/stop/status/echo/record`` use it)."""
OBSERVER = "observer"
"""The default observer identity (the launcher's recorder, ``--record``, ``--viz``)."""
PASSWORDS = "passwords"
"""The routers' usrpwd dictionary file in a secrets directory."""
USER_KEY = "transport/auth/usrpwd/user"
PASSWORD_KEY = "transport/auth/usrpwd/password"
DICTIONARY_KEY = "transport/auth/usrpwd/dictionary_file"
_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")
_FIELDS = ("robot", "name", "role", "user", "password")


class SecretsError(ValueError):
    """A secrets directory or identity file that cannot be used; the message names the file
    and says what to do."""


def user_name(robot: str, name: str) -> str:
    """The Zenoh user name of identity `name` of robot `robot`: ``ROBOT.NAME``."""
    for what, value in (("robot id", robot), ("identity", name)):
        if not _NAME.match(value):
            raise SecretsError(f"{what} {value!r}: use letters, digits, '-' and '_' only")
    return f"{robot}.{name}"


def identity_path(secrets_dir: Path, robot: str, name: str) -> Path:
    user_name(robot, name)  # checks both names
    return secrets_dir / robot / f"{name}.json"


@dataclass(frozen=True)
class Identity:
    """One identity: what a session presents, and for a router, what it is."""

    robot: str
    name: str
    role: str
    user: str
    password: str
    path: Path | None = None
    """The file it was read from (in messages)."""

    def __repr__(self) -> str:  # never print a password
        return f"Identity({self.user!r}, role={self.role!r})"

    def client_fragments(self) -> dict[str, Any]:
        """The usrpwd fragments a session presents (profile fragments, transport.config)."""
        return {USER_KEY: self.user, PASSWORD_KEY: self.password}


def private_problem(path: Path) -> str | None:
    """Why `path` (a secret) is not private to its owner, or None."""
    mode = path.stat().st_mode
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        return (f"{path} is readable by other users (mode {stat.S_IMODE(mode):o}); "
                f"chmod 600 {path}")
    return None


def read_identity(path: Path) -> Identity:
    """The identity in `path`; SecretsError naming the file when it is missing, not private,
    or not an identity file."""
    try:
        text = path.read_text()
    except OSError as exc:
        raise SecretsError(f"cannot read identity {path}: {exc.strerror or exc} (make it "
                           "with dynobs secrets init DIR)") from exc
    problem = private_problem(path)
    if problem is not None:
        raise SecretsError(problem)
    try:
        data = json.loads(text)
    except ValueError as exc:
        raise SecretsError(f"{path}: not an identity file (not JSON: {exc})") from exc
    if not isinstance(data, dict) or not all(isinstance(data.get(k), str) for k in _FIELDS):
        raise SecretsError(f"{path}: not an identity file (needs the string fields "
                           f"{', '.join(_FIELDS)})")
    ident = Identity(data["robot"], data["name"], data["role"], data["user"],
                     data["password"], path)
    if ident.role not in ROLES:
        raise SecretsError(f"{path}: role {ident.role!r} is not one of {', '.join(ROLES)}")
    if ident.user != user_name(ident.robot, ident.name):
        raise SecretsError(f"{path}: user {ident.user!r} is not "
                           f"{user_name(ident.robot, ident.name)!r}")
    return ident


def load_identity(secure: Path, robot: str, name: str | None) -> Identity:
    """The identity a session of robot `robot` presents under ``--secure SECURE``.

    `secure` is a secrets directory (then identity `name` of `robot` in it) or one identity
    file (then it must be `robot`'s, and `name`'s unless `name` is None). SecretsError says
    what is missing."""
    if secure.is_dir():
        if name is None:
            raise SecretsError(f"--secure {secure}: a secrets directory needs --identity NAME")
        path = identity_path(secure, robot, name)
        if not (secure / robot).is_dir():
            raise SecretsError(f"--secure {secure}: no identities of robot {robot} (make "
                               f"them with dynobs secrets init {secure} --robot {robot})")
        if not path.is_file():
            raise SecretsError(f"--secure {secure}: no identity {name!r} of robot {robot} "
                               f"({path} is missing; dynobs secrets init {secure} --robot "
                               f"{robot} makes it)")
        return read_identity(path)
    if not secure.exists():
        raise SecretsError(f"--secure {secure}: no such secrets directory or identity file "
                           f"(make one with dynobs secrets init {secure})")
    ident = read_identity(secure)
    if ident.robot != robot:
        raise SecretsError(f"--secure {secure}: identity {ident.user} belongs to robot "
                           f"{ident.robot}, not {robot}")
    if name is not None and ident.name != name:
        raise SecretsError(f"--secure {secure}: identity {ident.user} is not {name!r}; give "
                           "the secrets directory, or that identity's own file")
    return ident


def router_fragments(dictionary: Path, access_control: Mapping[str, Any],
                     identity: Identity | None = None) -> dict[str, Any]:
    """A secured router's fragments: admit only users of `dictionary` (usrpwd) and apply
    `access_control` (a Zenoh ``access_control`` object); with `identity`, present it when
    connecting to other routers (which check it against their dictionary)."""
    frag: dict[str, Any] = {DICTIONARY_KEY: str(dictionary.resolve()),
                            "access_control": dict(access_control)}
    if identity is not None:
        frag.update(identity.client_fragments())
    return frag
