"""``dynobs launch``: the service graph spread over hosts (DESIGN §8), and attaching one service.

``dynobs launch LAUNCH.toml [--host NAME] [--connect ENDPOINT]`` starts one host's share of a
launch file (format: ``docs/deploy.md``; examples in ``deploy/launch/``). The host's router
session opens in this process (profile ``host-router``: listening on the host's endpoints,
connecting to the other hosts' routers, retrying until they are up) and the host's services
start as subprocesses connected to it, exactly as ``dynobs run`` starts them. Without
``--host`` the file must name exactly one host. ``--connect`` (repeatable) adds endpoints of
other routers to connect to, e.g. when a host's address differs from the file's.

A launch file with a ``[tls]`` table (``docs/deploy.md``, "Secure links (TLS)") links the
hosts' routers over ``tls/`` endpoints only, with mutual authentication (profile
``host-router-tls``); each router also listens on ``tls.local``, a loopback ``tcp/``
endpoint, for its own host's services. This host's certificate files are checked before
anything starts. ``dynobs launch [LAUNCH.toml] --make-certs DIR [--hosts NAME[=ADDR],...]``
makes the CA and one certificate per host (:mod:`deploy.tls`) and exits.

Order of events across hosts: each host starts its services and waits for their liveliness
tokens; the host that runs the simulator also waits for every other service of the run
(on whichever host) and, unless scoring is off, its recorder, then starts the simulator. The
other hosts wait for the simulator's status ``done``. Each launcher declares
``alive/launch-{host}`` and serves ``admin/launch-{host}/status``; when the simulator is done
the other hosts stop their services and leave, and the simulator's host, once they are gone
(or after a timeout), reads the final counts, prints them and the score table, and stops its
own. A host whose launcher token vanishes before the run is done (it crashed, or was
stopped) fails the run on every other host.

``dynobs launch --add classifier:METHOD`` attaches one more service to a running pipeline.
The service's command comes from the service graph (``deploy/graph.toml``), exactly as
``dynobs run`` would start it: ``classifier:METHOD`` is the per-method classifier template
instantiated for METHOD; any other name is a graph service (``--scenario`` fills a
``{scenario}`` argument). It connects to ``--connect`` (the pipeline's router) as robot
``--robot``.

Before starting, the method must load (a typo fails here, not as a dead process) and no
service of that name may be alive already (two publishers on one ``perception/{method}``
key would double its votes). After starting, the launcher waits for the service's liveliness
token, which a node declares once it is subscribed.

Foreground (default): the service's output goes to this terminal; Ctrl-C (or SIGTERM) stops
it cleanly, as does ``dynobs stop ROBOT NAME``. ``--detach``: returns once the token is up and
leaves the service running in its own session (``--log FILE`` keeps its output).

Exit status: the service's own (0 after a clean stop) for ``--add``, and 0 for a host share
whose run finished with every one of its services exiting 0; 130 after Ctrl-C, 1 when a
service failed to start or to stop cleanly (or another host went away), 2 for a bad request
or launch file.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import IO, Any

from deploy.graph import DEFAULT_GRAPH, Graph, ServiceSpec, load_graph
from deploy.launcher import (
    Child,
    RunOptions,
    command_for,
    connect_endpoint,
    plan,
    report_end,
    say,
    scored_methods,
    spawn,
    status_line,
    stop_children,
)
from deploy.tls import TlsError, TlsFiles, check_files, make_certs, parse_hosts
from protocol import keys
from transport.config import DEFAULT_ROUTER_ENDPOINT, host_router
from transport.session import client_session, open_session

CLASSIFIER_PREFIX = "classifier:"


@dataclass(frozen=True)
class AddRequest:
    """One ``--add`` resolved against the graph."""

    spec: ServiceSpec
    """The graph's service (a per-method template already instantiated)."""
    argv: tuple[str, ...]
    """The command that starts it."""


def resolve(what: str, connect: str, robot: str, graph_path: Path = DEFAULT_GRAPH,
            scenario: Path | None = None) -> AddRequest:
    """The command for ``--add WHAT``; ValueError naming what is wrong."""
    keys.robot_prefix(robot)
    graph = load_graph(graph_path)
    if what.startswith(CLASSIFIER_PREFIX):
        method = what.removeprefix(CLASSIFIER_PREFIX)
        if not method:
            raise ValueError("--add: classifier:METHOD needs a method name")
        _check_classifier(method)
        templates = [s for s in graph.services if s.per_method]
        if len(templates) != 1:
            raise ValueError(f"{graph.source}: expected one per-method service template, "
                             f"found {len(templates)}")
        spec = graph.without(s.name for s in graph.services if not s.per_method).expand(
            [method]).services[0]
    else:
        try:
            spec = graph.service(what)
        except KeyError as exc:
            names = [s.name for s in graph.services if not s.per_method]
            raise ValueError(f"--add: {exc.args[0]}; use classifier:METHOD or one of "
                             f"{', '.join(names)}") from exc
        if spec.per_method:
            raise ValueError(f"--add: {what} is a template; use classifier:METHOD")
    values = {"scenario": str(scenario)} if scenario is not None else {}
    try:
        extra = spec.command_args(**values)
    except KeyError as exc:
        raise ValueError(f"--add {what}: its arguments need --{exc.args[0]}") from exc
    argv = (sys.executable, "-m", spec.module, "--connect", connect, "--robot", robot, *extra)
    return AddRequest(spec, argv)


def _check_classifier(method: str) -> None:
    from services.classifiers import registry

    # Constructing catches what importing does not (e.g. missing STA weights).
    classifier = registry.create(method)
    if classifier.name != method:
        raise ValueError(f"classifier registered as {method!r} calls itself "
                         f"{classifier.name!r}")


def _alive(session: Any, robot: str, service: str) -> bool:
    replies = session.liveliness().get(keys.alive(service, robot), timeout=1.0)
    return any(r.ok is not None for r in replies)


def _say(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


class _Interrupted(Exception):
    pass


def _raise_interrupted(_signum: int, _frame: FrameType | None) -> None:
    raise _Interrupted


def stop_process(proc: subprocess.Popen[Any], grace_s: float) -> bool:
    """SIGINT `proc` (a node's clean stop), SIGKILL after `grace_s`; True if it exited 0."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            return False
    return proc.returncode == 0


def launch_add(request: AddRequest, connect: str, robot: str, detach: bool = False,
               log_file: Path | None = None, start_timeout_s: float = 60.0,
               grace_s: float = 5.0) -> int:
    """Start `request`'s service; see the module doc for the exit status."""
    name = request.spec.name
    session = client_session(connect)
    proc: subprocess.Popen[Any] | None = None
    log: IO[str] | None = None
    old_term = None
    if threading.current_thread() is threading.main_thread():
        old_term = signal.signal(signal.SIGTERM, _raise_interrupted)
    try:
        if _alive(session, robot, name):
            _say(f"dynobs launch: {name} is already running for robot {robot} "
                 f"(dynobs stop {robot} {name} first)")
            return 1
        if detach:
            log = open(log_file, "a") if log_file is not None else None  # noqa: SIM115
            out: Any = log if log is not None else subprocess.DEVNULL
        else:
            out = None  # the terminal
        proc = subprocess.Popen(
            list(request.argv), stdin=subprocess.DEVNULL, stdout=out,
            stderr=subprocess.STDOUT if log is not None else out,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
            # Own session: a terminal Ctrl-C reaches only us, and we stop it cleanly; with
            # --detach it outlives us.
            start_new_session=True,
        )
        deadline = time.monotonic() + start_timeout_s
        while not _alive(session, robot, name):
            if proc.poll() is not None:
                _say(f"dynobs launch: {name} exited with status {proc.returncode} "
                     "before it came up")
                return 1
            if time.monotonic() > deadline:
                _say(f"dynobs launch: {name} did not come up within {start_timeout_s} s")
                stop_process(proc, grace_s)
                return 1
            time.sleep(0.1)
        session.close()
        session = None
        _say(f"launched {name} (pid {proc.pid}) for robot {robot} at {connect}"
             + ("" if not detach else (f", log {log_file}" if log_file else
                                       ", output discarded (--log FILE keeps it)")))
        if detach:
            return 0
        return proc.wait()
    except (KeyboardInterrupt, _Interrupted):
        if proc is None:
            return 130
        _say(f"dynobs launch: stopping {name}")
        return 130 if stop_process(proc, grace_s) else 1
    finally:
        if session is not None:
            session.close()
        if log is not None:
            log.close()
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)


# ------------------------------------------------------------------- multi-host launch files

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
             "host", "tls"}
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
    """Robot id (DESIGN §4); every host's services use it."""
    realtime: bool
    """``pace = "realtime"``: one sample per sample period; else lockstep (the default)."""
    await_timeout_s: float
    """Lockstep: how long the simulator waits for every output of a sample (across hosts)."""
    score: bool
    """The simulator's host records the run and prints the DESIGN §7 score table."""
    hosts: tuple[HostSpec, ...]
    tls: TlsSpec | None = None
    """``[tls]``: mutual TLS between the hosts' routers; None: plain endpoints."""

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


def _endpoint(raw: Any, source: str, key: str) -> str:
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
    return tuple(_endpoint(e, source, f"{key}[{i}]") for i, e in enumerate(raw))


def is_wildcard(endpoint: str) -> bool:
    """Whether `endpoint` listens on every interface (nothing another host can connect to)."""
    _, _, rest = endpoint.partition("/")
    return any(rest.startswith(w + ":") for w in _WILDCARDS)


def _proto_port(endpoint: str) -> tuple[str, str]:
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
    local = _endpoint(raw.get("local", DEFAULT_TLS_LOCAL), source, "tls.local")
    if not _LOOPBACK.match(local):
        raise _fail(source, "tls.local", f"{local!r} must be tcp/ on loopback (127.0.0.1 or "
                    "[::1]): it carries the host's own traffic without TLS")
    return TlsSpec(Path(paths["ca"]), paths["cert"], paths["key"], local)


def _check_tls_endpoints(hosts: Sequence[HostSpec], tls: TlsSpec | None, source: str) -> None:
    """With ``[tls]`` every link between hosts is ``tls/`` (one plain endpoint would be an
    unauthenticated way in); without it a ``tls/`` endpoint has no certificate to use."""
    _, local_port = _proto_port(tls.local) if tls is not None else ("", "")
    # Listen endpoints first: a wrong one there is also in the others' default connect.
    for kind in ("listen", "connect"):
        for h in hosts:
            for i, e in enumerate(h.listen if kind == "listen" else h.connect):
                where = f"host.{h.name}.{kind}[{i}]"
                proto, port = _proto_port(e)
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


def parse_launch(data: Mapping[str, Any], source: str = "<memory>",
                 base_dir: Path | None = None, graph: Graph | None = None) -> LaunchFile:
    """A launch file's TOML data checked against `graph`; LaunchError naming file and key.

    `base_dir` anchors a relative ``scenario`` (default: the current directory).
    """
    g = graph if graph is not None else load_graph(DEFAULT_GRAPH)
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
    tls = _tls(data["tls"], source, base_dir) if "tls" in data else None

    raw_hosts = data.get("host")
    if not isinstance(raw_hosts, Mapping) or not raw_hosts:
        raise _fail(source, "host", "expected at least one [host.NAME] table")
    parsed: list[tuple[str, tuple[str, ...], tuple[str, ...] | None, tuple[str, ...],
                       tuple[str, ...]]] = []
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

    hosts = []
    for host_name, listen, connect, services, methods in parsed:
        if connect is None:
            # Every host connects to every other: either side coming up links the pair, and
            # the link survives either side restarting.
            connect = tuple(e for other, lst, *_ in parsed if other != host_name
                            for e in lst if not is_wildcard(e))
        hosts.append(HostSpec(host_name, listen, connect, services, methods))
    _check_tls_endpoints(hosts, tls, source)
    if len(hosts) > 1:
        known = {e for h in hosts for e in h.listen}
        for h in hosts:
            # An endpoint that is no host's listen endpoint may still be an address on which
            # a host listens with a wildcard: count it for every wildcard of that protocol
            # and port.
            reached = any(
                e in h.listen or (e not in known and any(
                    is_wildcard(w) and _proto_port(w) == _proto_port(e) for w in h.listen))
                for o in hosts if o is not h for e in o.connect)
            if not h.connect and not reached:
                raise _fail(source, f"host.{h.name}", "isolated: it connects to no other "
                            "router and no other host connects to it (a wildcard listen "
                            "endpoint needs the others to give connect = [...] explicitly)")
    return LaunchFile(source, name, description, scenario, robot, pace == "realtime",
                      float(await_timeout_s), score, tuple(hosts), tls)


def load_launch(path: Path | str, graph_path: Path | str = DEFAULT_GRAPH) -> LaunchFile:
    """A launch file from disk (TOML); LaunchError naming the file and key."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise LaunchError(f"{p}: {exc}") from exc
    return parse_launch(data, str(p), p.resolve().parent, load_graph(graph_path))


@dataclass(frozen=True)
class HostPlan:
    """One host's share of a launch, resolved against the graph and the scenario."""

    launch: LaunchFile
    host: HostSpec
    graph: Graph
    """The whole run's graph (every host's services): lockstep waits on all its outputs."""
    local: tuple[ServiceSpec, ...]
    """The services this host starts, in graph order (the simulator last to start)."""
    opts: RunOptions
    """What :func:`deploy.launcher.command_for` reads (``listen`` = where they connect)."""
    router: dict[str, Any]
    """The ``host-router`` session's Zenoh fragments."""
    warnings: tuple[str, ...] = field(default=())

    @property
    def runs_simulator(self) -> bool:
        return any(s.name == SIMULATOR for s in self.local)

    @property
    def local_endpoint(self) -> str:
        """Where this host's services (and its recorder) reach its router."""
        return self.opts.listen

    def command(self, spec: ServiceSpec) -> list[str]:
        return command_for(spec, self.opts, self.graph)

    def remote_services(self) -> dict[str, str]:
        """Every service of the run on another host, with that host's name."""
        mine = {s.name for s in self.local}
        return {s.name: self.launch.host_of(s.name).name for s in self.graph.services
                if s.name not in mine}


def plan_host(launch: LaunchFile, host: str | None = None, scenario: Path | None = None,
              connect: Sequence[str] = (), graph_path: Path = DEFAULT_GRAPH,
              check_methods: bool = True) -> HostPlan:
    """Host `host`'s share of `launch`; `scenario` overrides the file's, `connect` adds
    router endpoints. `check_methods`: build this host's classifiers once (a missing weight
    file fails here, not as a dead process); the other hosts' are only named here."""
    from sim.scenario import load_scenario

    spec = launch.host(host)
    extra = tuple(_endpoint(e, "--connect", "endpoint") for e in connect)
    tls_files: TlsFiles | None = None
    tls_warnings: list[str] = []
    if launch.tls is not None:
        for e in extra:
            if _proto_port(e)[0] != "tls":
                raise LaunchError(f"--connect: endpoint: {e!r}: {launch.source} has [tls], "
                                  "so the hosts link over tls/ only")
        tls_files = launch.tls.files(spec.name)
        try:
            tls_warnings = check_files(tls_files, f"{launch.source} (host {spec.name})")
        except TlsError as exc:
            raise LaunchError(str(exc)) from exc
    scenario_path = scenario if scenario is not None else launch.scenario
    if not scenario_path.is_file():
        where = "--scenario" if scenario is not None else f"{launch.source}: scenario"
        raise LaunchError(f"{where}: no such file {scenario_path}")
    scene = load_scenario(scenario_path)
    if check_methods:
        for method in spec.methods:
            try:
                _check_classifier(method)
            except Exception as exc:
                raise LaunchError(f"{launch.source}: host.{spec.name}.services: "
                                  f"{CLASSIFIER_PREFIX}{method}: {exc}") from exc
    graph = load_graph(graph_path)
    assigned = {s for h in launch.hosts for s in h.services}
    unassigned = [s.name for s in graph.services if not s.per_method and s.name not in assigned]
    opts = RunOptions(
        scenario=scenario_path,
        methods=list(launch.methods),
        realtime=launch.realtime,
        listen=(launch.tls.local if launch.tls is not None
                else connect_endpoint(spec.listen[0])),
        robot=launch.robot,
        graph=graph_path,
        await_timeout_s=launch.await_timeout_s,
        exclude=tuple(unassigned),
        score=launch.score,
    )
    try:
        g, warnings = plan(graph, opts, list(launch.methods), scene)
    except ValueError as exc:
        hint = (f" (on no host: {', '.join(unassigned)})" if unassigned else "")
        raise LaunchError(f"{launch.source}: host: {exc}{hint}") from exc
    warnings.extend(tls_warnings)
    if unassigned:
        warnings.append(f"{launch.source}: on no host, not run: {', '.join(unassigned)}")
    for name in spec.service_names:
        if all(s.name != name for s in g.services):
            warnings.append(f"host.{spec.name}: {name} does not run in this scenario")
    local = tuple(s for s in g.services if s.name in spec.service_names)
    connect_to = tuple(dict.fromkeys((*spec.connect, *extra)))
    listen = (*spec.listen, launch.tls.local) if launch.tls is not None else spec.listen
    return HostPlan(launch, spec, g, local, opts,
                    host_router(listen, connect_to, tls=tls_files), tuple(warnings))


# ------------------------------------------------------------------------ running one host

@dataclass
class _HostState:
    """What ``admin/launch-{host}/status`` answers (read by other hosts and dynobs status)."""

    plan: HostPlan
    state: str = "starting"
    started: float = field(default_factory=time.monotonic)

    def reply(self) -> dict[str, Any]:
        return {
            "service": self.plan.host.launcher,
            "robot": self.plan.launch.robot,
            "pid": os.getpid(),
            "uptime_s": round(time.monotonic() - self.started, 1),
            "host": self.plan.host.name,
            "launch": self.plan.launch.name,
            "state": self.state,
            "services": [s.name for s in self.plan.local],
        }


def _without_launchers(statuses: Mapping[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in statuses.items()
            if not str(v.get("service", "")).startswith(LAUNCHER_PREFIX)}


class _HostFailed(Exception):
    pass


def launch_host(plan_: HostPlan, start_timeout_s: float = 60.0, peer_timeout_s: float = 600.0,
                grace_s: float = 5.0, quit_timeout_s: float = 20.0,
                status_interval_s: float = 1.0) -> int:
    """Run `plan_`'s share of the launch until the simulator is done; see the module doc.

    `start_timeout_s`: this host's services must be up within it. `peer_timeout_s`: the
    simulator's host waits this long for the other hosts' services, the others this long for
    the simulator to start (hosts are started by hand, in any order). `quit_timeout_s`: after
    the run, how long the simulator's host waits for the others to stop theirs first.
    """

    from deploy.recorder import SERVICE as RECORDER
    from deploy.recorder import Recorder, RunAccumulator
    from sim.scenario import load_scenario
    from transport.session import alive_services, query_json

    launch, host, robot = plan_.launch, plan_.host, plan_.launch.robot
    other_hosts = {h.launcher: h.name for h in launch.hosts if h is not host}
    sim_host = launch.host_of(SIMULATOR).name
    width = max(len(s.name) for s in plan_.local) if plan_.local else 8
    state = _HostState(plan_)
    peers = ", ".join(plan_.router["connect/endpoints"]) or "nobody"
    say(f"dynobs launch: {launch.name}, host {host.name} "
        f"({', '.join(s.name for s in plan_.local)}), "
        f"{'realtime' if launch.realtime else 'lockstep'}, router listening on "
        f"{', '.join(plan_.router['listen/endpoints'])}, connecting to {peers}"
        + (" (mutual TLS)" if launch.tls is not None else ""))
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _raise_interrupted)

    session = open_session(plan_.router)
    admin_key = keys.admin(host.launcher, "status", robot)

    def on_query(query: Any) -> None:
        query.reply(admin_key, json.dumps(state.reply()))

    declared: list[Any] = [session.liveliness().declare_token(keys.alive(host.launcher, robot)),
                session.declare_queryable(admin_key, on_query)]
    children: list[Child] = []
    failed: list[str] = []
    seen_hosts: set[str] = set()
    interrupted = finished = False
    recorder: Recorder | None = None
    final: dict[str, Any] = {}

    def alive() -> set[str]:
        names = alive_services(session, robot, timeout_s=0.5)
        seen_hosts.update(names & set(other_hosts))
        return names

    def check(names: set[str] | None = None) -> None:
        for c in children:
            rc = c.proc.poll()
            if rc is not None and not c.stopped_by_us and c.name not in failed:
                failed.append(c.name)
                say(f"error: {c.name} exited with status {rc}", sys.stderr)
        if failed:
            raise _HostFailed(f"{', '.join(failed)} failed")
        if names is not None and not finished:
            gone = sorted(other_hosts[n] for n in seen_hosts - names)
            if gone:
                raise _HostFailed(f"host {', '.join(gone)} went away before the run finished")

    def wait_for(want: set[str], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        next_note = time.monotonic() + 5.0
        while missing := want - (names := alive()):
            check(names)
            now = time.monotonic()
            if now > deadline:
                raise _HostFailed(f"{what} not up after {timeout_s:g} s: {_where(missing)}")
            if now >= next_note:
                say(f"waiting for {_where(missing)}")
                next_note = now + 5.0
            time.sleep(0.1)

    remote = plan_.remote_services()

    def _where(names: set[str]) -> str:
        return ", ".join(f"{n} (host {remote.get(n, other_hosts.get(n, host.name))})"
                         for n in sorted(names))

    try:
        if plan_.runs_simulator and launch.score:
            scene = load_scenario(plan_.opts.scenario)
            accumulator = RunAccumulator(scene.name, scene.samples,
                                         tuple(scored_methods(plan_.graph)),
                                         float(scene.robot.radius))
            recorder = Recorder(accumulator, plan_.local_endpoint, robot)
            recorder.__enter__()
        own = [s for s in plan_.local if s.name != SIMULATOR]
        for s in own:
            children.append(spawn(s.name, plan_.command(s), width))
        wait_for({s.name for s in own}, start_timeout_s, f"host {host.name}'s services")
        if plan_.runs_simulator:
            state.state = "waiting for the other hosts"
            want = set(remote) | ({RECORDER} if recorder is not None else set())
            wait_for(want, peer_timeout_s, "services")
            sim_spec = plan_.graph.service(SIMULATOR)
            children.append(spawn(SIMULATOR, plan_.command(sim_spec), width))
        state.state = "running"
        sim_status_key = keys.admin(SIMULATOR, "status", robot)
        admin_all = keys.admin("*", "status", robot)
        started = time.monotonic()
        next_line = started + status_interval_s
        next_note = started + 5.0
        sim_seen = False

        def sim_done() -> bool:
            st = query_json(session, sim_status_key, 0.5)
            sim_status: dict[str, Any] = next(iter(st.values()), {})
            return bool(sim_status.get("done"))

        while not sim_done():
            names = alive()
            try:
                check(names)
                if SIMULATOR in names:
                    sim_seen = True
                elif sim_seen and not plan_.runs_simulator:
                    raise _HostFailed(f"the simulator (host {sim_host}) went away before it "
                                      "was done")
                elif not plan_.runs_simulator and time.monotonic() - started > peer_timeout_s:
                    raise _HostFailed(f"the simulator (host {sim_host}) did not start within "
                                      f"{peer_timeout_s:g} s")
            except _HostFailed:
                # Another host leaves as soon as it sees the simulator done, which may be
                # just before this host looks: only a run that is not done has failed.
                if failed or not sim_done():
                    raise
                break
            if recorder is not None:
                recorder.drain()
            now = time.monotonic()
            if not sim_seen and now >= next_note:
                say(f"waiting for the simulator (host {sim_host})")
                next_note = now + 5.0
            if sim_seen and now >= next_line:
                statuses = _without_launchers(query_json(session, admin_all, 0.5))
                say(status_line(statuses, now - started))
                next_line = now + status_interval_s
            time.sleep(0.2)
        finished = True
        state.state = "done"
        if launch.realtime:
            time.sleep(0.5)  # let the last sample through the pipeline before the counts
        if plan_.runs_simulator:
            # Every host's counts, read before the other hosts stop theirs.
            final = _without_launchers(query_json(session, admin_all, 1.0))
            if recorder is not None:
                recorder.wait_complete(5.0)
            # The others stop their services on seeing done; the simulator stays up (with its
            # done status) until they have, so none of them can miss the end.
            deadline = time.monotonic() + quit_timeout_s
            while (left := alive() & set(other_hosts)) and time.monotonic() < deadline:
                time.sleep(0.2)
            if left:
                say(f"warning: host {', '.join(sorted(other_hosts[n] for n in left))} still "
                    f"up after {quit_timeout_s:g} s; stopping anyway", sys.stderr)
        else:
            mine = {s.name for s in plan_.local}
            final = {k: v for k, v in query_json(session, admin_all, 1.0).items()
                     if v.get("service") in mine}
    except (KeyboardInterrupt, _Interrupted):
        interrupted = True
        say("interrupted, stopping services", sys.stderr)
    except _HostFailed as exc:
        say(f"error: {exc}", sys.stderr)
        failed.append(str(exc))
    finally:
        state.state = "stopping"
        stop_children(children, grace_s)
        recorded = missing = None
        if recorder is not None:
            recorder.drain()
            if finished:
                recorded = recorder.accumulator.result()
                missing = recorder.accumulator.missing()
            recorder.close()
        for handle in reversed(declared):
            with contextlib.suppress(Exception):
                handle.undeclare()
        session.close()
    report_end(final, recorded, missing, children, failed)
    if interrupted:
        return 130
    if failed:
        say(f"host {host.name} failed: {'; '.join(failed)}", sys.stderr)
        return 1
    return 0


def run_make_certs(directory: Path, hosts_arg: str | None, launch_file: Path | None,
                   graph_path: Path = DEFAULT_GRAPH) -> int:
    """``--make-certs DIR``: a CA and each host's certificate; 0, or 2 naming what is wrong.

    Hosts and their addresses come from ``--hosts`` (``NAME=ADDRESS``, comma-separated) or
    from the launch file's hosts and their non-wildcard listen endpoints."""
    try:
        known: dict[str, list[str]] | None = None
        if launch_file is not None:
            launch = load_launch(launch_file, graph_path)
            known = {h.name: [endpoint_address(e) for e in h.listen if not is_wildcard(e)]
                     for h in launch.hosts}
        items = [i for i in (hosts_arg or "").split(",") if i.strip()]
        hosts = parse_hosts(items, known)
        written = make_certs(directory, hosts)
    except (LaunchError, TlsError) as exc:
        _say(f"dynobs launch --make-certs: {exc}")
        return 2
    for path in written:
        _say(f"wrote {path}")
    for name, addresses in hosts.items():
        _say(f"host {name}: {directory / name}.pem, {directory / name}.key "
             f"(subjectAltName {', '.join(addresses)})")
    _say(f"copy {directory}/ca.pem and a host's own .pem and .key to that host only; "
         f"keep {directory}/ca.key off the hosts (it signs new certificates)")
    return 0


def run(args: argparse.Namespace) -> int:
    if args.make_certs is not None:
        given = [flag for flag, value in (("--add", args.add), ("--host", args.host),
                                          ("--robot", args.robot), ("--detach", args.detach),
                                          ("--connect", args.connect)) if value]
        if given:
            _say(f"dynobs launch --make-certs: {', '.join(given)} do not go with it")
            return 2
        return run_make_certs(args.make_certs, args.hosts, args.launch_file, args.graph)
    if args.hosts is not None:
        _say("dynobs launch: --hosts only goes with --make-certs")
        return 2
    if args.launch_file is not None:
        if args.add is not None:
            _say("dynobs launch: give a launch file or --add, not both")
            return 2
        given = [flag for flag, value in (("--robot", args.robot), ("--detach", args.detach),
                                          ("--log", args.log)) if value]
        if given:
            _say(f"dynobs launch: {', '.join(given)} only go with --add (a launch file names "
                 "its robot; its host runs in the foreground)")
            return 2
        try:
            launch = load_launch(args.launch_file, args.graph)
            host_plan = plan_host(launch, args.host, args.scenario, args.connect or (),
                                  args.graph)
        except Exception as exc:
            _say(f"dynobs launch: {exc}")
            return 2
        for w in host_plan.warnings:
            _say(f"warning: {w}")
        return launch_host(host_plan, start_timeout_s=args.start_timeout_s,
                           peer_timeout_s=args.peer_timeout_s)
    if args.add is None:
        _say("dynobs launch: give a launch file (LAUNCH.toml [--host NAME]) or "
             "--add classifier:METHOD")
        return 2
    if args.host is not None:
        _say("dynobs launch: --host needs a launch file")
        return 2
    connects = args.connect or [DEFAULT_ROUTER_ENDPOINT]
    if len(connects) != 1:
        _say("dynobs launch --add: give one --connect (the pipeline's router)")
        return 2
    connect = connects[0]
    robot = args.robot or keys.DEFAULT_ROBOT
    try:
        request = resolve(args.add, connect, robot, args.graph, args.scenario)
    except Exception as exc:
        _say(f"dynobs launch: {type(exc).__name__}: {exc}")
        return 2
    return launch_add(request, connect, robot, detach=args.detach,
                      log_file=args.log, start_timeout_s=args.start_timeout_s)


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("launch", help="start this host's share of a launch file, or "
                              "attach a service to a running pipeline",
                              description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("launch_file", nargs="?", type=Path, default=None, metavar="LAUNCH.toml",
                   help="the launch file (docs/deploy.md; examples in deploy/launch/)")
    p.add_argument("--host", default=None, metavar="NAME",
                   help="the launch file's host to start (default: its only host)")
    p.add_argument("--add", default=None, metavar="classifier:METHOD",
                   help="the service to start: classifier:METHOD or a graph service name")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="with a launch file: another router to connect to (repeatable); "
                        f"with --add: the pipeline's router (default {DEFAULT_ROUTER_ENDPOINT})")
    p.add_argument("--robot", default=None,
                   help=f"with --add: the robot id (default {keys.DEFAULT_ROBOT})")
    p.add_argument("--detach", action="store_true", help="with --add: return once it is up")
    p.add_argument("--log", type=Path, default=None, metavar="FILE",
                   help="with --detach: append the service's output to FILE")
    p.add_argument("--scenario", type=Path, default=None,
                   help="with a launch file: run this scenario instead of the file's; with "
                        "--add: for graph services whose arguments name {scenario}")
    p.add_argument("--make-certs", type=Path, default=None, metavar="DIR",
                   help="make a CA and a certificate per host in DIR for a launch file's "
                        "[tls] table (with openssl), then exit; hosts from LAUNCH.toml or "
                        "--hosts")
    p.add_argument("--hosts", default=None, metavar="NAME[=ADDRESS],...",
                   help="with --make-certs: the hosts and the addresses the others reach "
                        "them at (subjectAltName); a bare NAME takes LAUNCH.toml's address")
    p.add_argument("--graph", type=Path, default=DEFAULT_GRAPH)
    p.add_argument("--start-timeout-s", type=float, default=60.0,
                   help="how long this host's services may take to come up")
    p.add_argument("--peer-timeout-s", type=float, default=600.0,
                   help="with a launch file: how long to wait for the other hosts")
    p.set_defaults(func=run)
