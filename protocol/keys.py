"""Key expressions of design §4, built here and nowhere else.

Every key lives under ``dynobs/{robot}/``. Services call these functions rather than pasting
strings, so a rename happens in one place.
"""

from __future__ import annotations

import re

ROOT = "dynobs"
DEFAULT_ROBOT = "r1"
_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")


def _check(kind: str, name: str) -> str:
    if not _NAME.match(name):
        raise ValueError(f"{kind} {name!r}: use letters, digits, '-' and '_' only")
    return name


def robot_prefix(robot: str = DEFAULT_ROBOT) -> str:
    return f"{ROOT}/{_check('robot id', robot)}"


def scan(robot: str = DEFAULT_ROBOT) -> str:
    return f"{robot_prefix(robot)}/sim/scan"


def odom(robot: str = DEFAULT_ROBOT) -> str:
    return f"{robot_prefix(robot)}/sim/odom"


def truth(robot: str = DEFAULT_ROBOT) -> str:
    return f"{robot_prefix(robot)}/sim/truth"


def pose(robot: str = DEFAULT_ROBOT) -> str:
    return f"{robot_prefix(robot)}/map/pose"


def points(robot: str = DEFAULT_ROBOT) -> str:
    return f"{robot_prefix(robot)}/map/points"


def features(robot: str = DEFAULT_ROBOT) -> str:
    return f"{robot_prefix(robot)}/features/objects"


def perception(method: str, robot: str = DEFAULT_ROBOT) -> str:
    """``perception/{method}/objects``; `method` ``"*"`` subscribes to every classifier."""
    if method != "*":
        _check("method", method)
    return f"{robot_prefix(robot)}/perception/{method}/objects"


def tracks(robot: str = DEFAULT_ROBOT) -> str:
    return f"{robot_prefix(robot)}/perception/fused/tracks"


def cmd_vel(robot: str = DEFAULT_ROBOT) -> str:
    return f"{robot_prefix(robot)}/control/cmd_vel"


def alive(service: str, robot: str = DEFAULT_ROBOT) -> str:
    """Liveliness token of one service; `service` ``"*"`` matches them all."""
    if service != "*":
        _check("service", service)
    return f"{robot_prefix(robot)}/alive/{service}"


def done(service: str, robot: str = DEFAULT_ROBOT) -> str:
    """Liveliness token a source declares once it has published its last sample
    (``alive/{service}/done``; ``alive/*`` does not match it): how the launcher learns that the
    run is over without asking for the source's status."""
    return f"{alive(_check('service', service), robot)}/done"


def admin(service: str, what: str = "status", robot: str = DEFAULT_ROBOT) -> str:
    """Admin queryable: ``admin/{service}/{what}`` (status, config, swap, ...)."""
    if service != "*":
        _check("service", service)
    return f"{robot_prefix(robot)}/admin/{service}/{what}"


def method_from_perception_key(key: str) -> str | None:
    """The method name in a ``.../perception/{method}/objects`` key, else None."""
    parts = key.split("/")
    if len(parts) >= 5 and parts[-1] == "objects" and parts[-3] == "perception":
        return parts[-2]
    return None


def service_from_alive_key(key: str) -> str | None:
    parts = key.split("/")
    if len(parts) >= 4 and parts[-2] == "alive":
        return parts[-1]
    return None


def full_key(expr: str, robot: str = DEFAULT_ROBOT) -> str:
    """A key expression as given when absolute (``dynobs/...`` or ``**...``), else relative to
    ``dynobs/{robot}/`` (what ``dynobs echo`` and ``dynobs record --key`` accept)."""
    root = ROOT + "/"
    if expr.startswith(root) or expr.startswith("**"):
        return expr
    return f"{robot_prefix(robot)}/{expr}"
