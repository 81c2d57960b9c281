"""The service graph as data (design §9.5): ``graph.toml`` loaded, expanded, type-checked.

Key names in the file are design §4's (``sim/scan``, ``perception/{method}/objects``);
:func:`resolve_key` turns them into full key expressions through :mod:`protocol.keys` only,
so no key string is pasted anywhere else.

Parameters (issue #14, one configuration path): ``[params.SERVICE]`` tables (field -> value,
nested tables for nested fields; :func:`parse_params`) become ``--set FIELD=VALUE`` items on
that service's command line (:mod:`services.params`), and each service's ``run_params``
(config field -> one of :data:`RUN_SETTINGS`) says which of the run's settings the launcher
passes it, so the launcher has no branch on a service's name.
"""

from __future__ import annotations

import importlib.util
import tomllib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from protocol import MESSAGE_TYPES, keys
from services.params import flatten

DEFAULT_GRAPH = Path(__file__).with_name("graph.toml")

RUN_SETTINGS: dict[str, str] = {
    "pacing": '"lockstep" or "realtime": the run\'s pace',
    "await_keys": "lockstep: the full keys of every output downstream of the simulator",
    "await_timeout_s": "lockstep: how long the simulator waits for them per sample",
    "has_controller": "true when a service of the run publishes control/cmd_vel",
    "linger": "always true: the services outlive their last sample until stopped",
    "fusion_deadline_s": "fusion's per-seq deadline: --fusion-deadline-s, else half the "
                         "await timeout in lockstep",
    "fusion_rule": "fusion's vote rule: --fusion-rule",
    "treat_all_static": "true with --treat-all-static",
    "controller_deadline_s": "lockstep: 0.75 x the await timeout, so the controller answers "
                             "before the simulator gives up on the sample",
}
"""What ``run_params`` may name: the run-level settings :func:`deploy.launcher.run_settings`
computes (a setting that is None for a run is not passed)."""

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
    opt_in: bool = False
    """Started only when asked for (``dynobs run --with NAME``, or listed on a launch file's
    host), e.g. the ROS 2 bridge."""
    restart: bool = False
    """``restart = "always"``: the supervisor restarts it when it dies (design §11); otherwise
    ("never", the default) its death is reported, and ends the run if it is on the spine."""
    run_params: tuple[tuple[str, str], ...] = ()
    """(config field, run setting) pairs: the launcher passes ``--set FIELD=VALUE`` with the
    run's value of each setting (one of :data:`RUN_SETTINGS`) that is not None."""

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
    params: Mapping[str, Mapping[str, Any]] = field(default_factory=dict, hash=False)
    """``[params.SERVICE]``: service id -> dotted config field -> value (a per-method
    service's id is its method)."""

    def params_for(self, name: str) -> dict[str, Any]:
        """The ``[params]`` of service `name` (empty when it has none)."""
        return dict(self.params.get(name, {}))

    def with_params(self, params: Mapping[str, Mapping[str, Any]]) -> Graph:
        """This graph with `params` merged over its own, field by field."""
        return replace(self, params=merge_params(self.params, params))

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
        return Graph(tuple(out), self.source, tuple(methods), self.params)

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
    "restart", "run_params", "opt_in",
}


def _run_params(raw: Any, where: str) -> tuple[tuple[str, str], ...]:
    if not isinstance(raw, Mapping):
        raise GraphError(f"{where}: expected a table {{config field = run setting}}")
    pairs = []
    for name, setting in flatten(raw).items():
        if setting not in RUN_SETTINGS:
            raise GraphError(f"{where}.{name}: unknown run setting {setting!r}; one of "
                             f"{', '.join(RUN_SETTINGS)}")
        pairs.append((name, setting))
    return tuple(pairs)


def param_services(graph: Graph) -> set[str]:
    """The service ids a ``[params.SERVICE]`` table may name: every service of `graph`, and
    every registered classifier when the graph has a per-method template."""
    names = {s.name for s in graph.services if not s.per_method}
    if any(s.per_method for s in graph.services):
        from services.classifiers import registry

        names |= set(registry.available()) | set(graph.methods)
    return names


def parse_params(raw: Any, graph: Graph, where: str) -> dict[str, dict[str, Any]]:
    """A ``[params]`` table (``[params.SERVICE]`` tables, nested tables for nested fields) as
    service -> dotted field -> value; GraphError naming `where` and an unknown service.

    The field names and values are checked by the service itself (``--set``, exit status 2
    naming the field), since only it knows its config dataclass.
    """
    if not isinstance(raw, Mapping):
        raise GraphError(f"{where}: expected [params.SERVICE] tables")
    known = param_services(graph)
    out: dict[str, dict[str, Any]] = {}
    for name, table in raw.items():
        if name not in known:
            raise GraphError(f"{where}.{name}: no service {name!r} in {graph.source}; one of "
                             f"{', '.join(sorted(known))}")
        if not isinstance(table, Mapping):
            raise GraphError(f"{where}.{name}: expected a table of FIELD = VALUE")
        out[name] = flatten(table)
    return out


def merge_params(
    base: Mapping[str, Mapping[str, Any]], over: Mapping[str, Mapping[str, Any]]
) -> dict[str, dict[str, Any]]:
    """`over` merged over `base`, service by service and field by field."""
    out = {name: dict(table) for name, table in base.items()}
    for name, table in over.items():
        out.setdefault(name, {}).update(table)
    return out
RESTART_POLICIES = ("always", "never")


def parse_graph(data: Mapping[str, Any], source: str = "<memory>") -> Graph:
    unknown_top = set(data) - {"service", "params"}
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
        for flag in ("per_method", "optional", "needs_goal", "opt_in"):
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
                opt_in=raw.get("opt_in", False),
                restart=restart == "always",
                run_params=_run_params(raw.get("run_params", {}), f"{where}.run_params"),
            )
        )
    graph = Graph(tuple(services), source)
    if "params" in data:
        graph = replace(graph, params=parse_params(data["params"], graph, f"{source}: params"))
    return graph


def load_graph(path: Path | str = DEFAULT_GRAPH) -> Graph:
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise GraphError(f"{p}: {exc}") from exc
    return parse_graph(data, str(p))
