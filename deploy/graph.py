"""The service graph as data (DESIGN §9.5): ``graph.toml`` loaded, expanded, type-checked.

Key names in the file are DESIGN §4's (``sim/scan``, ``perception/{method}/objects``);
:func:`resolve_key` turns them into full key expressions through :mod:`protocol.keys` only,
so no key string is pasted anywhere else.
"""

from __future__ import annotations

import importlib.util
import tomllib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from protocol import MESSAGE_TYPES, keys

DEFAULT_GRAPH = Path(__file__).with_name("graph.toml")

_FIXED_KEYS: dict[str, Callable[[str], str]] = {
    "sim/scan": keys.scan,
    "sim/odom": keys.odom,
    "sim/truth": keys.truth,
    "map/pose": keys.pose,
    "map/points": keys.points,
    "features/objects": keys.features,
    "perception/fused/tracks": keys.tracks,
    "control/cmd_vel": keys.cmd_vel,
}


class GraphError(ValueError):
    """A graph file that cannot be used: ``FILE: service[i].field: reason``."""


def resolve_key(name: str, robot: str = keys.DEFAULT_ROBOT) -> str:
    """The full key expression of graph key `name` for `robot`."""
    if name in _FIXED_KEYS:
        return _FIXED_KEYS[name](robot)
    parts = name.split("/")
    if len(parts) == 3 and parts[0] == "perception" and parts[2] == "objects":
        return keys.perception(parts[1], robot)
    raise ValueError(f"unknown key name {name!r}; known: {sorted(_FIXED_KEYS)} and "
                     "perception/{method}/objects")


def _matches(pattern: str, name: str) -> bool:
    """Whether subscription `pattern` (``*`` = one chunk) covers publication `name`."""
    p, n = pattern.split("/"), name.split("/")
    return len(p) == len(n) and all(a == "*" or a == b for a, b in zip(p, n, strict=True))


@dataclass(frozen=True)
class Port:
    """One input or output of a service: a key name and its message type."""

    key: str
    type: str
    optional: bool = False
    """For an input: the service runs without a publisher of it."""


@dataclass(frozen=True)
class ServiceSpec:
    name: str
    """Service id: ``alive/{name}``, ``admin/{name}/**``, the log prefix."""
    module: str
    """Run as ``python -m {module}``."""
    inputs: tuple[Port, ...] = ()
    outputs: tuple[Port, ...] = ()
    args: tuple[str, ...] = ()
    """Extra command-line arguments, with {method}/{scenario} placeholders."""
    doc: str = ""
    per_method: bool = False
    """A template instantiated once per classifier method."""
    optional: bool = False
    """Skipped (with a warning) when `module` is not installed."""
    needs_goal: bool = False
    """Started only for a goal-driven scenario (a scripted robot has nothing to steer to)."""
    restart: bool = False
    """``restart = "always"``: the supervisor restarts it when it dies (design §11); otherwise
    ("never", the default) its death is reported, and ends the run if it is on the spine."""

    def installed(self) -> bool:
        try:
            return importlib.util.find_spec(self.module) is not None
        except ModuleNotFoundError:
            return False

    def command_args(self, **values: str) -> list[str]:
        return [a.format(**values) for a in self.args]


@dataclass(frozen=True)
class Graph:
    services: tuple[ServiceSpec, ...]
    source: str = "<memory>"
    methods: tuple[str, ...] = field(default=())

    def service(self, name: str) -> ServiceSpec:
        for s in self.services:
            if s.name == name:
                return s
        raise KeyError(f"no service {name!r} in {self.source}")

    def expand(self, methods: Sequence[str]) -> Graph:
        """Per-method templates instantiated for each of `methods` (in that order)."""
        out: list[ServiceSpec] = []
        for s in self.services:
            if not s.per_method:
                out.append(s)
                continue
            for m in methods:
                keys.perception(m)  # a bad method name fails here, not in a child process

                def sub(port: Port, m: str = m) -> Port:
                    return replace(port, key=port.key.replace("{method}", m))

                out.append(
                    replace(
                        s,
                        name=s.name.replace("{method}", m),
                        doc=s.doc.replace("{method}", m),
                        inputs=tuple(sub(p) for p in s.inputs),
                        outputs=tuple(sub(p) for p in s.outputs),
                        args=tuple(a.replace("{method}", m) for a in s.args),
                        per_method=False,
                    )
                )
        return Graph(tuple(out), self.source, tuple(methods))

    def without(self, names: Iterable[str]) -> Graph:
        drop = set(names)
        return replace(self, services=tuple(s for s in self.services if s.name not in drop))

    def prune(self) -> tuple[Graph, list[str]]:
        """Drop optional services with a required input nobody publishes (e.g. fusion when no
        classifier runs), repeatedly, since dropping one may starve the next; with the names."""
        g: Graph = self
        dropped: list[str] = []
        while True:
            starved = [
                s.name for s in g.services
                if s.optional and any(not p.optional and not g.publishers(p.key) for p in s.inputs)
            ]
            if not starved:
                return g, dropped
            dropped += starved
            g = g.without(starved)

    def publishers(self, key: str) -> list[tuple[ServiceSpec, Port]]:
        """Every (service, output) whose key `key` (possibly a wildcard pattern) covers."""
        return [(s, p) for s in self.services for p in s.outputs if _matches(key, p.key)]

    def check(self) -> list[str]:
        """Problems, empty when every input has a publisher of the same type and every key
        and type is known. Templates must be expanded first."""
        problems: list[str] = []
        names = [s.name for s in self.services]
        for dup in sorted({n for n in names if names.count(n) > 1}):
            problems.append(f"service {dup!r} is defined more than once")
        outputs: dict[str, str] = {}
        for s in self.services:
            if s.per_method:
                problems.append(f"{s.name}: per-method template not expanded")
                continue
            for p in (*s.inputs, *s.outputs):
                if p.type not in MESSAGE_TYPES:
                    problems.append(f"{s.name}: {p.key}: unknown message type {p.type!r}")
                try:
                    resolve_key(p.key)
                except ValueError as exc:
                    problems.append(f"{s.name}: {exc}")
            for p in s.outputs:
                if p.key in outputs:
                    problems.append(f"{p.key}: published by both {outputs[p.key]} and {s.name}")
                outputs[p.key] = s.name
        for s in self.services:
            for p in s.inputs:
                pubs = self.publishers(p.key)
                if not pubs and not p.optional:
                    problems.append(f"{s.name}: input {p.key} ({p.type}) has no publisher")
                for pub, out in pubs:
                    if out.type != p.type:
                        problems.append(
                            f"{s.name}: input {p.key} wants {p.type} but {pub.name} "
                            f"publishes {out.key} as {out.type}"
                        )
        return problems

    def lockstep_keys(self, robot: str = keys.DEFAULT_ROBOT) -> list[str]:
        """Keys the simulator waits on for sample t before stepping t+1 in lockstep: every
        output of every service downstream of it (all of them answer once per sample)."""
        sim = self.service("simulator")
        return [
            resolve_key(p.key, robot)
            for s in self.services
            if s is not sim
            for p in s.outputs
        ]


def _port(raw: Any, where: str) -> Port:
    if not isinstance(raw, Mapping):
        raise GraphError(f"{where}: expected a table {{key, type}}")
    unknown = set(raw) - {"key", "type", "optional"}
    if unknown:
        raise GraphError(f"{where}: unknown field(s) {sorted(unknown)}")
    k, t, opt = raw.get("key"), raw.get("type"), raw.get("optional", False)
    if not isinstance(k, str) or not isinstance(t, str):
        raise GraphError(f"{where}: key and type must be strings")
    if not isinstance(opt, bool):
        raise GraphError(f"{where}.optional: must be true or false")
    return Port(k, t, opt)


_SERVICE_FIELDS = {
    "name", "module", "inputs", "outputs", "args", "doc", "per_method", "optional", "needs_goal",
    "restart",
}
RESTART_POLICIES = ("always", "never")


def parse_graph(data: Mapping[str, Any], source: str = "<memory>") -> Graph:
    unknown_top = set(data) - {"service"}
    if unknown_top:
        raise GraphError(f"{source}: unknown top-level key(s) {sorted(unknown_top)}")
    raw_services = data.get("service", [])
    if not isinstance(raw_services, list) or not raw_services:
        raise GraphError(f"{source}: service: expected at least one [[service]] table")
    services = []
    for i, raw in enumerate(raw_services):
        where = f"{source}: service[{i}]"
        unknown = set(raw) - _SERVICE_FIELDS
        if unknown:
            raise GraphError(f"{where}: unknown field(s) {sorted(unknown)}")
        for req in ("name", "module"):
            if not isinstance(raw.get(req), str) or not raw[req]:
                raise GraphError(f"{where}.{req}: required string")
        args = raw.get("args", [])
        if not isinstance(args, list) or not all(isinstance(a, str) for a in args):
            raise GraphError(f"{where}.args: expected a list of strings")
        for flag in ("per_method", "optional", "needs_goal"):
            if not isinstance(raw.get(flag, False), bool):
                raise GraphError(f"{where}.{flag}: must be true or false")
        restart = raw.get("restart", "never")
        if restart not in RESTART_POLICIES:
            raise GraphError(f"{where}.restart: must be one of {', '.join(RESTART_POLICIES)}, "
                             f"got {restart!r}")
        services.append(
            ServiceSpec(
                name=raw["name"],
                module=raw["module"],
                inputs=tuple(
                    _port(p, f"{where}.inputs[{j}]") for j, p in enumerate(raw.get("inputs", []))
                ),
                outputs=tuple(
                    _port(p, f"{where}.outputs[{j}]") for j, p in enumerate(raw.get("outputs", []))
                ),
                args=tuple(args),
                doc=str(raw.get("doc", "")),
                per_method=raw.get("per_method", False),
                optional=raw.get("optional", False),
                needs_goal=raw.get("needs_goal", False),
                restart=restart == "always",
            )
        )
    return Graph(tuple(services), source)


def load_graph(path: Path | str = DEFAULT_GRAPH) -> Graph:
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise GraphError(f"{p}: {exc}") from exc
    return parse_graph(data, str(p))
