"""Launch files (``dynobs launch LAUNCH.toml``): the schema, checked with errors that name
the file and the key (format: ``docs/deploy.md``; examples in ``deploy/launch/``).

A launch file names a scenario, a robot, a pace and, per ``[host.NAME]`` table, the host's
router endpoints and the services it runs; an optional ``[tls]`` table links the hosts'
routers over ``tls/`` only, with mutual authentication. :mod:`deploy.host_plan` resolves one
host's share against the service graph.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from deploy.graph import DEFAULT_GRAPH, Graph, GraphError, load_graph, parse_params
from protocol import keys
from transport.config import TlsFiles

CLASSIFIER_PREFIX = "classifier:"
"""``classifier:METHOD`` in a host's services (and ``dynobs launch --add``): one classifier."""
LAUNCHER_PREFIX = "launch-"
"""A host's launcher is service ``launch-{host}``: ``alive/launch-{host}``, its admin status."""
SIMULATOR = "simulator"
_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")
# Zenoh locators this project uses: PROTO/ADDRESS:PORT (optionally ?metadata or #config), or a
# unix socket path. Checked here so a typo names the file and key instead of failing inside
# zenoh.open on one host only.
_IP_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws)/(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.\-]+)"
                          r":(\d{1,5})([?#].*)?$")
_WILDCARDS = ("0.0.0.0", "[::]")
_TOP_KEYS = {"name", "description", "scenario", "robot", "pace", "await_timeout_s", "score",
             "host", "tls", "params"}
_HOST_KEYS = {"listen", "connect", "services"}
_TLS_KEYS = {"ca", "cert", "key", "local"}
HOST_PLACEHOLDER = "{host}"
DEFAULT_TLS_LOCAL = "tcp/127.0.0.1:7448"
"""With ``[tls]``: where a host's router listens for its own services (loopback only). Not
7447, which a host's ``tls/0.0.0.0:7447`` would already hold."""
_LOOPBACK = re.compile(r"^tcp/(127\.\d{1,3}\.\d{1,3}\.\d{1,3}|\[::1\]):\d+$")


class LaunchError(ValueError):
    """A launch file that cannot be used: ``FILE: key: reason`` (like the scenario loader)."""


@dataclass(frozen=True)
class TlsSpec:
    """A launch file's ``[tls]`` table: the hosts' routers link over ``tls/`` only, with
    mutual authentication (profile ``host-router-tls``)."""

    ca: Path
    """The CA certificate (relative paths in the file are relative to the file)."""
    cert: str
    """Each host's certificate; ``{host}`` stands for the host's name."""
    key: str
    """Each host's private key; ``{host}`` as in `cert`."""
    local: str
    """The loopback ``tcp/`` endpoint on which each router also listens for its own host's
    services (they never leave the host, so they need no certificate)."""

    def files(self, host: str) -> TlsFiles:
        return TlsFiles(self.ca, Path(self.cert.replace(HOST_PLACEHOLDER, host)),
                        Path(self.key.replace(HOST_PLACEHOLDER, host)))


@dataclass(frozen=True)
class HostSpec:
    """One ``[host.NAME]`` table of a launch file."""

    name: str
    """The host's name in the file; ``--host NAME`` picks it."""
    listen: tuple[str, ...]
    """Endpoints its router listens on: the other hosts connect here, its services too."""
    connect: tuple[str, ...]
    """Other hosts' router endpoints it connects to (default: their non-wildcard listen ones)."""
    services: tuple[str, ...]
    """Graph services it runs (``simulator``, ``fusion`` ...), without the classifiers."""
    methods: tuple[str, ...]
    """Classifier methods it runs, one process each (``classifier:METHOD`` in the file)."""

    @property
    def service_names(self) -> tuple[str, ...]:
        """Every service it runs, by its service id (a classifier's is its method)."""
        return (*self.services, *self.methods)

    @property
    def launcher(self) -> str:
        return LAUNCHER_PREFIX + self.name


@dataclass(frozen=True)
class LaunchFile:
    """A parsed launch file: the run (scenario, pace) and which host runs what."""

    source: str
    """The file it came from (in error messages)."""
    name: str
    """The launch's name (default: the file's stem)."""
    description: str
    scenario: Path
    """The scenario every host runs; relative paths in the file are relative to the file."""
    robot: str
    """Robot id (design §4); every host's services use it."""
    realtime: bool
    """``pace = "realtime"``: one sample per sample period; else lockstep (the default)."""
    await_timeout_s: float
    """Lockstep: how long the simulator waits for every output of a sample (across hosts)."""
    score: bool
    """The simulator's host records the run and prints the design §7 score table."""
    hosts: tuple[HostSpec, ...]
    tls: TlsSpec | None = None
    """``[tls]``: mutual TLS between the hosts' routers; None: plain endpoints."""
    params: Mapping[str, Mapping[str, Any]] = field(default_factory=dict, hash=False)
    """``[params.SERVICE]``: service id -> config field -> value, over the graph's."""

    @property
    def methods(self) -> tuple[str, ...]:
        """Every host's classifier methods, in file order."""
        return tuple(m for h in self.hosts for m in h.methods)

    def host(self, name: str | None) -> HostSpec:
        """Host `name`; None = the only host. LaunchError if there is no such (single) host."""
        names = [h.name for h in self.hosts]
        if name is None:
            if len(self.hosts) != 1:
                raise LaunchError(f"{self.source}: host: {len(self.hosts)} hosts "
                                  f"({', '.join(names)}); choose one with --host NAME")
            return self.hosts[0]
        for h in self.hosts:
            if h.name == name:
                return h
        raise LaunchError(f"{self.source}: host.{name}: no such host; "
                          f"the file has {', '.join(names)}")

    def host_of(self, service: str) -> HostSpec:
        """The host that runs `service` (a graph name or a classifier method)."""
        for h in self.hosts:
            if service in h.service_names:
                return h
        raise KeyError(f"no host runs {service!r} in {self.source}")


def _fail(source: str, key: str, reason: str) -> LaunchError:
    return LaunchError(f"{source}: {key}: {reason}")


def check_endpoint(raw: Any, source: str, key: str) -> str:
    if not isinstance(raw, str):
        raise _fail(source, key, f"expected an endpoint string, got {raw!r}")
    m = _IP_ENDPOINT.match(raw)
    if m is None and not raw.startswith("unixsock-stream/"):
        raise _fail(source, key, f"{raw!r} is not a Zenoh endpoint like tcp/192.0.2.1:7447")
    if m is not None and not 0 < int(m.group(3)) < 65536:
        raise _fail(source, key, f"{raw!r}: port must be 1..65535")
    return raw


def _endpoints(raw: Any, source: str, key: str, required: bool) -> tuple[str, ...]:
    if not isinstance(raw, list):
        raise _fail(source, key, "expected a list of endpoint strings")
    if required and not raw:
        raise _fail(source, key, "needs at least one endpoint")
    return tuple(check_endpoint(e, source, f"{key}[{i}]") for i, e in enumerate(raw))


def is_wildcard(endpoint: str) -> bool:
    """Whether `endpoint` listens on every interface (nothing another host can connect to)."""
    _, _, rest = endpoint.partition("/")
    return any(rest.startswith(w + ":") for w in _WILDCARDS)


def proto_port(endpoint: str) -> tuple[str, str]:
    proto, _, rest = endpoint.partition("/")
    return proto, re.split(r"[?#]", rest)[0].rpartition(":")[2]


def endpoint_address(endpoint: str) -> str:
    """The address part of ``PROTO/ADDRESS:PORT[?…]`` (``[::1]`` keeps its brackets)."""
    _, _, rest = endpoint.partition("/")
    return re.split(r"[?#]", rest)[0].rpartition(":")[0]


def _tls(raw: Any, source: str, base_dir: Path | None) -> TlsSpec:
    if not isinstance(raw, Mapping):
        raise _fail(source, "tls", "expected a table with ca, cert and key")
    unknown = sorted(set(raw) - _TLS_KEYS)
    if unknown:
        raise _fail(source, f"tls.{unknown[0]}",
                    f"unknown key (known: {', '.join(sorted(_TLS_KEYS))})")
    paths: dict[str, str] = {}
    for k in ("ca", "cert", "key"):
        value = raw.get(k)
        if not isinstance(value, str) or not value:
            raise _fail(source, f"tls.{k}", "required: a file path (relative to this file"
                        + ("" if k == "ca" else f"; {HOST_PLACEHOLDER} is the host's name")
                        + ")")
        path = Path(value).expanduser()
        if not path.is_absolute() and base_dir is not None:
            path = base_dir / path
        paths[k] = str(path)
    if HOST_PLACEHOLDER in paths["ca"]:
        raise _fail(source, "tls.ca", f"one CA for every host: no {HOST_PLACEHOLDER} here")
    local = check_endpoint(raw.get("local", DEFAULT_TLS_LOCAL), source, "tls.local")
    if not _LOOPBACK.match(local):
        raise _fail(source, "tls.local", f"{local!r} must be tcp/ on loopback (127.0.0.1 or "
                    "[::1]): it carries the host's own traffic without TLS")
    return TlsSpec(Path(paths["ca"]), paths["cert"], paths["key"], local)


def _check_tls_endpoints(hosts: Sequence[HostSpec], tls: TlsSpec | None, source: str) -> None:
    """With ``[tls]`` every link between hosts is ``tls/`` (one plain endpoint would be an
    unauthenticated way in); without it a ``tls/`` endpoint has no certificate to use."""
    _, local_port = proto_port(tls.local) if tls is not None else ("", "")
    # Listen endpoints first: a wrong one there is also in the others' default connect.
    for kind in ("listen", "connect"):
        for h in hosts:
            for i, e in enumerate(h.listen if kind == "listen" else h.connect):
                where = f"host.{h.name}.{kind}[{i}]"
                proto, port = proto_port(e)
                if tls is None and proto == "tls":
                    raise _fail(source, where, f"{e!r}: tls/ endpoints need a [tls] table "
                                "(ca, cert, key)")
                if tls is not None and proto != "tls":
                    like = f"tls/{endpoint_address(e) or '192.0.2.1'}:{port or 7447}"
                    raise _fail(source, where, f"{e!r}: with [tls] the hosts link over tls/ "
                                f"only (e.g. {like})")
                if (tls is not None and kind == "listen" and port == local_port
                        and (is_wildcard(e) or _LOOPBACK.match("tcp/" + e.partition("/")[2]))):
                    raise _fail(source, where, f"{e!r} takes port {port} of tls.local "
                                f"({tls.local}); give tls.local another port")


def _services(raw: Any, source: str, key: str, graph: Graph
              ) -> tuple[tuple[str, ...], tuple[str, ...]]:
    if not isinstance(raw, list) or not raw:
        raise _fail(source, key, "expected a non-empty list of service names")
    plain = {s.name for s in graph.services if not s.per_method}
    services: list[str] = []
    methods: list[str] = []
    for i, name in enumerate(raw):
        where = f"{key}[{i}]"
        if not isinstance(name, str):
            raise _fail(source, where, f"expected a service name, got {name!r}")
        if name.startswith(CLASSIFIER_PREFIX):
            method = name.removeprefix(CLASSIFIER_PREFIX)
            try:
                keys.perception(method)
            except ValueError as exc:
                raise _fail(source, where, str(exc)) from exc
            methods.append(method)
        elif name in plain:
            services.append(name)
        else:
            raise _fail(source, where, f"no service {name!r} in {graph.source}; use "
                        f"classifier:METHOD or one of {', '.join(sorted(plain))}")
    return tuple(services), tuple(methods)


def _top_level(data: Mapping[str, Any], source: str, base_dir: Path | None) -> dict[str, Any]:
    """The launch file's top-level keys, checked: name, description, scenario, robot, pace,
    await_timeout_s, score, tls."""
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise _fail(source, unknown[0], f"unknown key (known: {', '.join(sorted(_TOP_KEYS))})")
    name = data.get("name", Path(source).stem)
    description = data.get("description", "")
    for key, value in (("name", name), ("description", description)):
        if not isinstance(value, str):
            raise _fail(source, key, f"expected a string, got {value!r}")
    raw_scenario = data.get("scenario")
    if not isinstance(raw_scenario, str) or not raw_scenario:
        raise _fail(source, "scenario", "required: the scenario file every host runs")
    scenario = Path(raw_scenario)
    if not scenario.is_absolute() and base_dir is not None:
        scenario = (base_dir / scenario).resolve()
    robot = data.get("robot", keys.DEFAULT_ROBOT)
    try:
        keys.robot_prefix(robot if isinstance(robot, str) else "?")
    except ValueError as exc:
        raise _fail(source, "robot", str(exc)) from exc
    pace = data.get("pace", "lockstep")
    if pace not in ("lockstep", "realtime"):
        raise _fail(source, "pace", f"must be \"lockstep\" or \"realtime\", got {pace!r}")
    await_timeout_s = data.get("await_timeout_s", 10.0)
    if (isinstance(await_timeout_s, bool) or not isinstance(await_timeout_s, int | float)
            or not await_timeout_s > 0):
        raise _fail(source, "await_timeout_s", f"must be a number > 0, got {await_timeout_s!r}")
    score = data.get("score", True)
    if not isinstance(score, bool):
        raise _fail(source, "score", f"must be true or false, got {score!r}")
    return {"name": name, "description": description, "scenario": scenario, "robot": robot,
            "realtime": pace == "realtime", "await_timeout_s": float(await_timeout_s),
            "score": score,
            "tls": _tls(data["tls"], source, base_dir) if "tls" in data else None}


_ParsedHost = tuple[str, tuple[str, ...], tuple[str, ...] | None, tuple[str, ...],
                    tuple[str, ...]]
"""name, listen, connect (None = not given), services, methods."""


def _parse_hosts(raw_hosts: Any, source: str, g: Graph) -> tuple[list[_ParsedHost],
                                                                  dict[str, str]]:
    """The ``[host.NAME]`` tables, and which host runs each service; LaunchError on a bad
    table, a listen endpoint used twice, or a service listed twice."""
    if not isinstance(raw_hosts, Mapping) or not raw_hosts:
        raise _fail(source, "host", "expected at least one [host.NAME] table")
    parsed: list[_ParsedHost] = []
    owner: dict[str, str] = {}
    listen_owner: dict[str, str] = {}
    for host_name, raw in raw_hosts.items():
        where = f"host.{host_name}"
        if not _NAME.match(host_name):
            raise _fail(source, where, "a host name uses letters, digits, '-' and '_' only")
        if not isinstance(raw, Mapping):
            raise _fail(source, where, "expected a table")
        unknown = sorted(set(raw) - _HOST_KEYS)
        if unknown:
            raise _fail(source, f"{where}.{unknown[0]}",
                        f"unknown key (known: {', '.join(sorted(_HOST_KEYS))})")
        if "listen" not in raw:
            raise _fail(source, f"{where}.listen", "required: the endpoints its router listens on")
        listen = _endpoints(raw["listen"], source, f"{where}.listen", required=True)
        for i, e in enumerate(listen):
            if e in listen_owner:
                raise _fail(source, f"{where}.listen[{i}]",
                            f"{e} is also host.{listen_owner[e]}'s endpoint")
            listen_owner[e] = host_name
        connect = (_endpoints(raw["connect"], source, f"{where}.connect", required=False)
                   if "connect" in raw else None)
        if "services" not in raw:
            raise _fail(source, f"{where}.services", "required: the services this host runs")
        services, methods = _services(raw["services"], source, f"{where}.services", g)
        for i, s in enumerate((*services, *methods)):
            if s in owner:
                other = "this host" if owner[s] == host_name else f"host.{owner[s]}"
                raise _fail(source, f"{where}.services",
                            f"{s!r} is listed more than once (also on {other}); "
                            f"item {i} of the list")
            owner[s] = host_name
        parsed.append((host_name, listen, connect, services, methods))
    return parsed, owner


def _check_coverage(owner: Mapping[str, str], g: Graph, source: str) -> None:
    """Some host runs the simulator and every stage of the spine."""
    if SIMULATOR not in owner:
        raise _fail(source, "host", f"no host runs the {SIMULATOR}; add it to one host's "
                    "services")
    # Optional services (fusion, controller) may be left out, as `dynobs run --without` does;
    # the spine may not: without it the classifiers would wait forever for their inputs.
    required = [s.name for s in g.services
                if not s.per_method and not s.optional and s.name not in owner]
    if required:
        optional = [s.name for s in g.services if s.optional]
        raise _fail(source, "host", f"no host runs {', '.join(required)}; only optional "
                    f"services ({', '.join(optional)}) may be left out")


def _linked_hosts(parsed: Sequence[_ParsedHost]) -> list[HostSpec]:
    hosts = []
    for host_name, listen, connect, services, methods in parsed:
        if connect is None:
            # Every host connects to every other: either side coming up links the pair, and
            # the link survives either side restarting.
            connect = tuple(e for other, lst, *_ in parsed if other != host_name
                            for e in lst if not is_wildcard(e))
        hosts.append(HostSpec(host_name, listen, connect, services, methods))
    return hosts


def _check_reachable(hosts: Sequence[HostSpec], source: str) -> None:
    """With several hosts, each connects to another or is connected to."""
    if len(hosts) < 2:
        return
    known = {e for h in hosts for e in h.listen}
    for h in hosts:
        # An endpoint that is no host's listen endpoint may still be an address on which
        # a host listens with a wildcard: count it for every wildcard of that protocol
        # and port.
        reached = any(
            e in h.listen or (e not in known and any(
                is_wildcard(w) and proto_port(w) == proto_port(e) for w in h.listen))
            for o in hosts if o is not h for e in o.connect)
        if not h.connect and not reached:
            raise _fail(source, f"host.{h.name}", "isolated: it connects to no other "
                        "router and no other host connects to it (a wildcard listen "
                        "endpoint needs the others to give connect = [...] explicitly)")


def parse_launch(data: Mapping[str, Any], source: str = "<memory>",
                 base_dir: Path | None = None, graph: Graph | None = None) -> LaunchFile:
    """A launch file's TOML data checked against `graph`; LaunchError naming file and key.

    `base_dir` anchors a relative ``scenario`` (default: the current directory).
    """
    g = graph if graph is not None else load_graph(DEFAULT_GRAPH)
    top = _top_level(data, source, base_dir)
    parsed, owner = _parse_hosts(data.get("host"), source, g)
    _check_coverage(owner, g, source)
    hosts = _linked_hosts(parsed)
    _check_tls_endpoints(hosts, top["tls"], source)
    _check_reachable(hosts, source)
    return LaunchFile(source, top["name"], top["description"], top["scenario"], top["robot"],
                      top["realtime"], top["await_timeout_s"], top["score"], tuple(hosts),
                      top["tls"], launch_params(data, source, g))


def launch_params(data: Mapping[str, Any], source: str, graph: Graph) -> dict[str, dict[str, Any]]:
    """A launch file's ``[params.SERVICE]`` tables (as in the graph, :func:`deploy.graph.
    parse_params`; a classifier by its method, ``classifier:METHOD`` too), which the launch's
    services get over the graph's ``[params]``. LaunchError naming an unknown service."""
    raw = data.get("params", {})
    if isinstance(raw, Mapping):
        raw = {str(k).removeprefix(CLASSIFIER_PREFIX): v for k, v in raw.items()}
    try:
        return parse_params(raw, graph, f"{source}: params")
    except GraphError as exc:
        raise LaunchError(str(exc)) from exc


def load_launch(path: Path | str, graph_path: Path | str = DEFAULT_GRAPH) -> LaunchFile:
    """A launch file from disk (TOML); LaunchError naming the file and key."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise LaunchError(f"{p}: {exc}") from exc
    return parse_launch(data, str(p), p.resolve().parent, load_graph(graph_path))
