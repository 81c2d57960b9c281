"""One host's share of a launch file, resolved against the service graph and the scenario.

:func:`plan_host` checks what can be checked before anything starts (the scenario exists,
this host's classifiers build, its TLS files are usable) and computes the commands of its
services exactly as ``dynobs run`` would (:func:`deploy.launcher.command_for`), connected to
this host's router.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from deploy.graph import DEFAULT_GRAPH, Graph, ServiceSpec, load_graph
from deploy.launch_file import (
    CLASSIFIER_PREFIX,
    SIMULATOR,
    HostSpec,
    LaunchError,
    LaunchFile,
    check_endpoint,
    proto_port,
)
from deploy.run_plan import RunOptions, check_classifier, command_for, connect_endpoint, plan
from deploy.secure import secure_host_router
from deploy.tls import TlsError, check_files
from sim.scenario import load_scenario
from transport.config import TlsFiles, host_router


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


def _opted(graph: Graph, assigned: set[str], with_services: Sequence[str]) -> tuple[str, ...]:
    """The opt-in services (the ROS 2 bridge) a launch runs: those a host names, and this
    host's ``--with``; LaunchError for a ``--with`` that is not one."""
    opt_in = [s.name for s in graph.services if s.opt_in]
    for name in with_services:
        if name not in opt_in:
            raise LaunchError(f"--with: {name!r} is not an opt-in service of {graph.source} "
                              f"(those are: {', '.join(opt_in) or 'none'})")
    return tuple(dict.fromkeys([*(n for n in opt_in if n in assigned), *with_services]))


def plan_host(launch: LaunchFile, host: str | None = None, scenario: Path | None = None,
              connect: Sequence[str] = (), graph_path: Path = DEFAULT_GRAPH,
              check_methods: bool = True, secure: Path | None = None,
              with_services: Sequence[str] = ()) -> HostPlan:
    """Host `host`'s share of `launch`; `scenario` overrides the file's, `connect` adds
    router endpoints. `check_methods`: build this host's classifiers once (a missing weight
    file fails here, not as a dead process); the other hosts' are only named here.
    `secure`: the secrets directory of a secured launch (deploy/secure.py; SecretsError).
    `with_services`: opt-in services (the ROS 2 bridge) this host runs too (``--with``)."""
    spec = launch.host(host)
    extra = tuple(check_endpoint(e, "--connect", "endpoint") for e in connect)
    tls_files: TlsFiles | None = None
    tls_warnings: list[str] = []
    if launch.tls is not None:
        for e in extra:
            if proto_port(e)[0] != "tls":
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
                check_classifier(method)
            except Exception as exc:
                raise LaunchError(f"{launch.source}: host.{spec.name}.services: "
                                  f"{CLASSIFIER_PREFIX}{method}: {exc}") from exc
    graph = load_graph(graph_path)
    assigned = {s for h in launch.hosts for s in h.services}
    unassigned = [s.name for s in graph.services
                  if not s.per_method and not s.opt_in and s.name not in assigned]
    # An opt-in service (the ROS 2 bridge) runs where a host names it, else nowhere, silently.
    opted = _opted(graph, assigned, with_services)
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
        with_services=opted,
        score=launch.score,
        params={name: dict(table) for name, table in launch.params.items()},
        secure=secure,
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
    local = tuple(s for s in g.services
                  if s.name in spec.service_names or s.name in with_services)
    connect_to = tuple(dict.fromkeys((*spec.connect, *extra)))
    listen = (*spec.listen, launch.tls.local) if launch.tls is not None else spec.listen
    router = host_router(listen, connect_to, tls=tls_files)
    if secure is not None:  # identities and the graph's access control (docs/security.md)
        router = secure_host_router(router, opts, g, spec.name, [s.name for s in local],
                                    [h.name for h in launch.hosts if h is not spec],
                                    launch.tls is not None)
    return HostPlan(launch, spec, g, local, opts, router, tuple(warnings))
